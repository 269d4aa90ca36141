"""The motion commands: ``movej``, ``stop``, ``hold``, ``resume``, ``reset``, ``estop`` and
``reset_stats`` (docs/SOCKET.md).

``movej`` is checked here against the servo's limits (the robot model's when the servo sent
none): the target within the joint limits, the cycloid's peak speed and acceleration within
the joint's; the loop receives from, to and the duration. The others are the loop's own
requests, passed on; ``reset`` after the loop died starts a new loop instead.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from rakcd.core.job.schema import MAX_JOINT_DEG
from rakcd.core.motion.runs import JointMove
from rakcd.core.robots import Robot
from rakcd.daemon.service import ranges as R
from rakcd.daemon.service.handlers.refusals import storage_error
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.ipc.codes import ErrorCode, RequestError
from rakcd.ipc.messages import Estop, Hold, MoveJ, Reset, ResetStats, Resume, SetSpeed, Stop

log = logging.getLogger("rakcd")


class MotionCommands:
    """``movej`` and the loop's requests (stop, hold, resume, reset, estop, reset_stats)."""

    def __init__(self, robot: Robot, n_servo: int, view: LoopView, link: LoopLink,
                 runs: Runs) -> None:
        self._robot, self._n_servo = robot, n_servo
        self._view, self._link, self._runs = view, link, runs

    def cmd_movej(self, args: dict[str, Any]) -> dict[str, Any]:
        n_servo = self._n_servo
        target = R.request_numbers(args, "joints_deg", n_servo, -MAX_JOINT_DEG,
                                   MAX_JOINT_DEG, "deg", "movej")
        dur = R.request_number(args, "duration_s", *R.MOVEJ_DURATION_S, "s", "movej")
        self._view.require_idle("move")
        theta0 = self._link.need_ready("move")
        q_to = np.radians(np.asarray(target, dtype=float))
        lim = self._view.servo_limits
        robot = self._robot
        lo = np.asarray(lim["q_min"]) if lim else np.asarray(robot.q_min)
        hi = np.asarray(lim["q_max"]) if lim else np.asarray(robot.q_max)
        vmax = np.asarray(lim["qd_max"]) if lim else np.asarray(robot.qd_max)
        for j in range(n_servo):
            if not lo[j] <= q_to[j] <= hi[j]:
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} target "
                                   f"{target[j]:g} deg is outside the servo's limits "
                                   f"[{math.degrees(lo[j]):.1f}, {math.degrees(hi[j]):.1f}] deg")
        peak = JointMove.peak_speed(np.asarray(theta0), q_to, float(dur))
        for j in range(n_servo):
            if peak[j] > vmax[j]:
                need = 2 * abs(q_to[j] - theta0[j]) / vmax[j]
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} would reach "
                                   f"{math.degrees(peak[j]):.4g} deg/s > "
                                   f"{math.degrees(vmax[j]):.4g} deg/s; use duration_s >= "
                                   f"{need:.3g}")
        amax = (lim or {}).get("qdd_max") or robot.qdd_max
        if amax is not None:  # the cycloid's peak acceleration is 2 pi |dq| / duration^2
            for j in range(n_servo):
                acc = 2 * math.pi * abs(q_to[j] - theta0[j]) / float(dur) ** 2
                if np.isfinite(amax[j]) and acc > amax[j]:
                    need = math.sqrt(2 * math.pi * abs(q_to[j] - theta0[j]) / amax[j])
                    raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} would "
                                       f"accelerate at {math.degrees(acc):.4g} deg/s^2 > "
                                       f"{math.degrees(amax[j]):.4g} deg/s^2; use duration_s >= "
                                       f"{need:.3g}")
        try:
            run = self._runs.begin("movej", f"movej {', '.join(f'{x:g}' for x in target)} deg",
                                   None, float(dur), [], {"target_deg": list(map(float, target))})
        except OSError as exc:
            raise storage_error(exc, "start a run (its record and telemetry)") from None
        try:
            return self._link.call(MoveJ(serial=run.serial, run_id=run.run_id, theta0=tuple(theta0),
                                         q_to=tuple(q_to.tolist()), duration=float(dur)))
        except RequestError as exc:
            self._runs.discard(run, exc.message)
            raise

    def cmd_stop(self, args: dict[str, Any]) -> dict[str, Any]:
        return self._link.call(Stop())

    def cmd_hold(self, args: dict[str, Any]) -> dict[str, Any]:
        return self._link.call(Hold())

    def cmd_resume(self, args: dict[str, Any]) -> dict[str, Any]:
        return self._link.call(Resume())

    def cmd_reset(self, args: dict[str, Any]) -> dict[str, Any]:
        if self._link.dead is not None:
            log.info("reset: starting a new real-time loop")
            return self._link.restart()
        return self._link.call(Reset())

    def cmd_estop(self, args: dict[str, Any]) -> dict[str, Any]:
        """ESTOP to the servo at once (its brakes stop the arm), a fault latched until reset.

        A loop without the :class:`Estop` command (UNKNOWN_COMMAND) gets ``stop`` instead, and the
        result says so (``"estop": "sent as stop"``)."""
        try:
            return self._link.call(Estop())
        except RequestError as exc:
            if exc.code != ErrorCode.UNKNOWN_COMMAND:
                raise
        log.warning("estop: the real-time loop has no estop command; sent stop instead")
        res = self._link.call(Stop())
        return dict(res or {}, estop="sent as stop")

    def cmd_reset_stats(self, args: dict[str, Any]) -> dict[str, Any]:
        return self._link.call(ResetStats())

    def cmd_speed(self, args: dict[str, Any]) -> dict[str, Any]:
        """``{percent}`` (1-100): the speed override of jobs -> ``{speed_pct, state}``."""
        pct = R.request_number(args, "percent", 1.0, 100.0, "%", "speed")
        return self._link.call(SetSpeed(speed=pct / 100.0))
