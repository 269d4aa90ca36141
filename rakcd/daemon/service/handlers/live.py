"""The control socket's live-mode commands, served in the service process (docs/SOCKET.md).

``live_start`` builds a :class:`~rakcd.ipc.messages.LivePlan` (the arm's default live posture,
or a stored job's tasks, criterion and controller) and hands it to the loop
(:class:`~rakcd.ipc.messages.LiveStart`); ``live_cmd`` checks a client's live target (units at
the edge: deg/s, mm/s, mm, deg; a joint-position target within the session's joint bounds less
its margin, else refused naming the joint), converts it to SI and sends the loop a
:class:`~rakcd.ipc.messages.LiveCmd` of plain numbers without waiting for it: the answer carries
the live status the loop published in its last cycle. The loop never sees client JSON.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from typing import Any

import numpy as np

from rakcd.core.job.errors import JobError
from rakcd.core.job.fields import fmt_num
from rakcd.core.job.parse import Job
from rakcd.core.job.schema import MAX_COORD, MAX_JOINT_DEG
from rakcd.core.motion.live import LiveLimits, LiveStatus, Mode
from rakcd.core.robots import Robot
from rakcd.daemon.config.load import Config
from rakcd.daemon.service import ranges as R
from rakcd.daemon.service.checker import parse
from rakcd.daemon.service.handlers.refusals import storage_error
from rakcd.daemon.service.jobfiles import StoredFiles
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.store import Store
from rakcd.ipc.codes import ErrorCode, RequestError, State
from rakcd.ipc.messages import LiveCmd, LivePlan, LiveStart
from rakcd.ipc.shm import F, live_diag_names

log = logging.getLogger("rakcd")

#: the live posture when no job is named: the tool's position and orientation (rotation vector)
DEFAULT_LIVE_JOB = """\
name: live
tasks:
  - {type: position}
  - {type: orientation}
trajectory:
  - {type: cycloidal, rows: [x], by: [0], duration_s: 1}
duration_s: 1
"""
#: largest live numbers accepted (then the live limits cap them)
MAX_JOINT_RATE_DEG_S = 2000.0
MAX_LINEAR_MM_S = 5000.0
MAX_ANGULAR_DEG_S = 2000.0


def live_view(f: np.ndarray) -> dict[str, Any]:
    """The ``live`` block of a live run in ``status`` (from the status block ``f``)."""
    code = int(f[F["live_status"]])
    try:
        name = LiveStatus(code).name
    except ValueError:
        name = None
    return {"status": name, "status_code": code, "mode": Mode(int(f[F["live_mode"]])).name,
            "scale": round(float(f[F["live_scale"]]), 4), "seq": int(f[F["live_seq"]])}


class LiveCommands:
    """``live_start`` and ``live_cmd``."""

    def __init__(self, cfg: Config, robot: Robot, store: Store, view: LoopView, link: LoopLink,
                 runs: Runs) -> None:
        self._cfg, self._robot, self._store = cfg, robot, store
        self._view, self._link, self._runs = view, link, runs
        self._seq = itertools.count(1)   # the live commands' sequence numbers (``seq``)
        self._session: tuple[int, LiveLimits] | None = None   # (run serial, its limits)

    def cmd_live_start(self, args: dict[str, Any]) -> dict[str, Any]:
        """Start live mode from the arm's joints: a run of kind ``live`` (telemetry recorded)."""
        self._view.require_idle("start live mode")
        theta0 = self._link.need_ready("start live mode")
        job_id = args.get("job_id")   # a string when given (the request's schema)
        job, sources, files = self._live_job(job_id)
        posture = job.posture()
        kinds = [type(t).__name__ for t in posture.tasks]
        if kinds != ["PositionTask", "RotationVectorTask"]:
            raise RequestError(ErrorCode.REJECTED, f"rejected: live mode tracks the tool's "
                               f"position and orientation (tasks: position, orientation with "
                               f"the rotation vector); job {job_id} has {', '.join(kinds)}")
        n = int(job.robot.n)
        th = np.asarray(theta0[:n], dtype=float)
        limits = self._live_limits(job.robot, n)
        plan = LivePlan(name=job.name, posture=posture, criterion=job.make_criterion(),
                        params=job.params, theta0=th, period=self._cfg.period_s, limits=limits,
                        row_names=tuple(job.row_names), row_units=tuple(job.row_units))
        try:  # the posture at the start joints (errors surface here; the controller is
            posture.x(th)  # built in the loop: constructing one here would import the
            posture.jac(th)  # compiled path, seconds on a loaded host)
            plan.params.validate()
        except Exception as exc:
            raise RequestError(ErrorCode.REJECTED, f"rejected: {exc}") from None
        try:
            run = self._runs.begin("live", f"live ({job.name})" if job_id else "live",
                                   job_id, 0.0, live_diag_names(plan.m),
                                   {"robot": job.robot_name, "file_sources": sources,
                                    "row_names": list(plan.row_names),
                                    "row_units": list(plan.row_units),
                                    "live_timeout_s": limits.timeout_s},
                                   posture=job.posture(), files=files or None)
        except OSError as exc:
            raise storage_error(exc, "start a run (its record and telemetry)") from None
        try:
            res = self._link.call(LiveStart(plan=plan, serial=run.serial, run_id=run.run_id,
                                            theta0=tuple(theta0)))
        except RequestError as exc:
            self._runs.discard(run, exc.message)
            raise
        self._session = (run.serial, limits)
        log.info("live mode started (run %s)", run.run_id)
        return dict(res or {}, live_timeout_s=limits.timeout_s,
                    joints=n, rows=list(plan.row_names))

    def _live_job(self, job_id: Any) -> tuple[Job, dict[str, str], dict[str, str]]:
        """The live session's job (the default live posture, or a stored job's), where its
        referenced files were read (the stored job's ``file_sources``) and their texts."""
        cfg = self._cfg
        if job_id is None:
            return parse("live", "yaml", DEFAULT_LIVE_JOB, cfg.robot, cfg.controller), {}, {}
        if not isinstance(job_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "live_start 'job_id' must be a job id "
                               "(see 'list') or absent")
        found = self._store.load_job(job_id)
        if found is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no job {fmt_num(job_id)} (see 'list')")
        meta, content, files = found
        try:
            return (parse(meta["name"], meta.get("format", "yaml"), content, cfg.robot,
                          cfg.controller, StoredFiles(files)), dict(meta.get("file_sources") or {}), files)
        except JobError as exc:
            raise RequestError(ErrorCode.INVALID_JOB, str(exc)) from None

    def _live_limits(self, robot: Robot, n: int) -> LiveLimits:
        """The tighter of the model's and the servo's limits, for the model's n joints."""
        lim = self._view.servo_limits or {}

        def tight(key: str, lower: bool) -> np.ndarray:
            model = np.asarray(getattr(robot, key, None) if getattr(robot, key, None) is not None
                               else np.full(n, -np.inf if lower else np.inf), float)[:n]
            servo = lim.get(key)
            if not servo:
                return model
            s = np.asarray(servo, float)[:n]
            return np.maximum(model, s) if lower else np.minimum(model, s)

        cfg = self._cfg
        return LiveLimits(q_min=tight("q_min", True), q_max=tight("q_max", False),
                          qd_max=tight("qd_max", False), qdd_max=tight("qdd_max", False),
                          timeout_s=cfg.live_timeout_s,
                          linear_speed=cfg.live_linear_speed_mm_s / 1000.0,
                          angular_speed=math.radians(cfg.live_angular_speed_deg_s),
                          stop_time_s=cfg.stop_time_s)

    def cmd_live_cmd(self, args: dict[str, Any]) -> dict[str, Any]:
        """One live target (joints_deg_s | linear_mm_s + angular_deg_s | position_mm +
        rotvec_deg | joints_deg), sent to the loop at once; answers the live status of the last
        cycle."""
        rx = time.monotonic_ns()
        f = self._link.snapshot()
        serial = int(f[F["run_serial"]]) if f is not None else 0
        r = self._runs.get(serial) if serial else None
        loop_state = State(int(f[F["state"]])) if f is not None else self._view.state
        if f is None or r is None or r.kind != "live" or loop_state != State.MOVING:
            raise RequestError(ErrorCode.BAD_STATE, f"no live session: state is "
                               f"{loop_state.name}; send live_start first")
        mode, values = self._live_values(args, serial)
        frame = args.get("frame", "base")
        if frame not in ("base", "tool"):
            raise RequestError(ErrorCode.BAD_REQUEST, f"live_cmd 'frame' must be base or tool, got "
                               f"{fmt_num(frame)}")
        if frame == "tool" and mode != Mode.TWIST:
            raise RequestError(ErrorCode.BAD_REQUEST, "live_cmd 'frame': tool is for a twist "
                               "(linear_mm_s / angular_deg_s); joint velocities, pose targets and "
                               "joint-position targets take no frame")
        seq = next(self._seq)
        try:
            self._link.send(LiveCmd(serial=serial, mode=int(mode), values=values, rx_ns=rx,
                                    seq=seq, tool_frame=frame == "tool"))
        except Exception:
            raise RequestError(ErrorCode.INTERNAL, "the control loop is not running") from None
        return {"seq": seq, **live_view(f)}

    def _live_values(self, args: dict[str, Any], serial: int) -> tuple[Mode, tuple[float, ...]]:
        what = "live_cmd"   # one mode at most: the request's schema holds it (rakcd.daemon.requests)
        if "joints_deg" in args:
            return Mode.JOINT_POSITION, self._joint_target(args, serial)
        if "joints_deg_s" in args:
            n = len(self._limits_of(serial).q_min)
            v = R.request_numbers(args, "joints_deg_s", n, -MAX_JOINT_RATE_DEG_S,
                                  MAX_JOINT_RATE_DEG_S, "deg/s", what)
            return Mode.JOINT, tuple(math.radians(x) for x in v)
        if "linear_mm_s" in args or "angular_deg_s" in args:
            lin = (R.request_numbers(args, "linear_mm_s", 3, -MAX_LINEAR_MM_S, MAX_LINEAR_MM_S,
                                     "mm/s", what) if "linear_mm_s" in args else [0.0] * 3)
            ang = (R.request_numbers(args, "angular_deg_s", 3, -MAX_ANGULAR_DEG_S,
                                     MAX_ANGULAR_DEG_S, "deg/s", what)
                   if "angular_deg_s" in args else [0.0] * 3)
            return Mode.TWIST, tuple([x / 1000.0 for x in lin] + [math.radians(x) for x in ang])
        if "position_mm" in args:
            p = R.request_numbers(args, "position_mm", 3, -MAX_COORD, MAX_COORD, "mm", what)
            rv = R.request_numbers(args, "rotvec_deg", 3, -MAX_JOINT_DEG, MAX_JOINT_DEG,
                                   "deg", what)
            return Mode.POSE, tuple([x / 1000.0 for x in p] + [math.radians(x) for x in rv])
        raise RequestError(ErrorCode.BAD_REQUEST, "live_cmd needs one of 'joints_deg_s' (joint "
                           "velocities), 'linear_mm_s' / 'angular_deg_s' (a tool twist in the "
                           "base frame), 'position_mm' + 'rotvec_deg' (a pose target) or "
                           "'joints_deg' (a joint-position target)")

    def _limits_of(self, serial: int) -> LiveLimits:
        """The live session's limits (its model's joints: a job's robot may drive fewer than the
        daemon's), or the daemon robot's when ``serial`` is not the session this service began."""
        if self._session is not None and self._session[0] == serial:
            return self._session[1]
        return self._live_limits(self._robot, int(self._robot.n))

    def _joint_target(self, args: dict[str, Any], serial: int) -> tuple[float, ...]:
        """A joint-position target (rad) within the session's joint bounds less live mode's
        margin; REJECTED naming the joint and its range (deg) otherwise."""
        lim = self._limits_of(serial)
        q = R.request_numbers(args, "joints_deg", len(lim.q_min), -MAX_JOINT_DEG, MAX_JOINT_DEG,
                              "deg", "live_cmd")
        margin = math.degrees(lim.joint_margin_rad)
        for j, x in enumerate(q):
            lo, hi = math.degrees(lim.q_min[j]), math.degrees(lim.q_max[j])
            if not lo + margin <= x <= hi - margin:
                raise RequestError(ErrorCode.REJECTED, f"rejected: live_cmd 'joints_deg'[{j}] = "
                                   f"{x:g} deg: joint {j + 1} may be targeted within "
                                   f"[{lo + margin:.1f}, {hi - margin:.1f}] deg (its limits "
                                   f"[{lo:.1f}, {hi:.1f}] deg less live mode's {margin:g} deg "
                                   f"margin)")
        return tuple(math.radians(x) for x in q)
