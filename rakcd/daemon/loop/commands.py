"""The service's commands to the real-time loop, carried out between two deadlines.

Each command is a :class:`~rakcd.ipc.messages.Request` (with a descriptor for a job's samples);
:meth:`Commands.answer` carries it out on the supervisor, chosen by the message's class, and
returns its :class:`~rakcd.ipc.messages.Reply`, or None for a
:class:`~rakcd.ipc.messages.LiveCmd` (the service answered its client already). It never
raises: the loop outlives any command. A refused command closes the descriptors it carried.

Runs are built here from what the service compiled: a job's :class:`~rakcd.ipc.messages.JobPlan`
(:class:`~rakcd.ipc.messages.StartJob`), a joint move (:class:`~rakcd.ipc.messages.MoveJ`), a
live session's :class:`~rakcd.ipc.messages.LivePlan` (:class:`~rakcd.ipc.messages.LiveStart`);
the loop parses no client data.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Callable

import numpy as np

from rakcd.core.motion.runs import JointMove
from rakcd.daemon.loop.linkio import LinkSide
from rakcd.daemon.loop.runners.live import LiveRun
from rakcd.daemon.loop.runners.plan import PlanRun
from rakcd.daemon.loop.stats import LoopStats
from rakcd.daemon.loop.supervisor.arm import Run
from rakcd.daemon.loop.supervisor.supervisor import Supervisor
from rakcd.ipc.codes import Cause, ErrorCode, RequestError
from rakcd.ipc.messages import (Estop, Hold, LiveCmd, LiveStart, MoveJ, Reply, Request, Reset, SetSpeed,
                                ResetStats, Resume, Shutdown, StartJob, Stop)

log = logging.getLogger("rakcd")

#: a live run's rows whose error is tracked (the tool's position, m)
LIVE_ERROR_ROWS = (0, 1, 2)


class Commands:
    """The loop's command set over ``sup``; ``link`` sends an ESTOP at once, ``stats`` is reset
    by :class:`ResetStats`, ``stop`` is called for :class:`Shutdown`. ``period_s`` and ``n_servo``
    shape a joint move."""

    def __init__(self, sup: Supervisor, link: LinkSide, stats: LoopStats, stop: Callable[[], None],
                 period_s: float, n_servo: int) -> None:
        self.sup = sup
        self.link = link
        self.stats = stats
        self.stop = stop
        self.period_s = period_s
        self.n = n_servo
        self.live_dropped = 0  # live commands for a session that is no longer running
        #: each request's handler: (message, descriptors, now) -> its result
        self._requests: dict[type[Request], Callable[[Any, list[int], int], Any]] = {
            StartJob: self._start_job, MoveJ: self._movej, LiveStart: self._live_start,
            Stop: lambda m, fds, now: self.sup.stop(),
            Hold: lambda m, fds, now: self.sup.hold(),
            Resume: lambda m, fds, now: self.sup.resume(),
            Reset: lambda m, fds, now: self.sup.reset(now),
            Estop: self._estop, ResetStats: self._reset_stats, Shutdown: self._shutdown,
            SetSpeed: lambda m, fds, now: self.sup.set_speed(m.speed),
        }

    def answer(self, msg: object, fds: list[int], now: int) -> Reply | None:
        """Carry out one command; its reply (None for a :class:`LiveCmd`: the service answers
        those). Never raises: the loop outlives any command."""
        if isinstance(msg, LiveCmd):
            _close_all(fds)
            self._live_cmd(msg)
            return None
        rid = msg.id if isinstance(msg, Request) else None
        try:
            handler = self._requests.get(type(msg))
            if handler is None:
                raise RequestError(ErrorCode.UNKNOWN_COMMAND,
                                   f"the loop has no command {type(msg).__name__}")
            return Reply(id=rid, ok=True, result=handler(msg, fds, now))
        except RequestError as exc:
            _close_all(fds)  # a refused run never took the samples' descriptor
            return Reply.refusal(rid, exc)
        except Exception as exc:  # never let a command kill the loop
            _close_all(fds)
            log.exception("command %s failed in the loop", type(msg).__name__)
            return Reply.refusal(rid, RequestError(ErrorCode.INTERNAL, f"internal error: {exc}"))

    def _start_job(self, msg: StartJob, fds: list[int], now: int) -> Any:
        sup = self.sup
        sup.require_ready("start")
        sup.require_idle("start")
        plan = msg.plan
        err_rows = tuple(i for i, u in enumerate(plan.row_units) if u in ("m", "mm"))
        run = Run(serial=msg.serial, run_id=msg.run_id, kind="job",
                  motion=PlanRun(plan, fds[0]), n_model=len(plan.theta0), err_rows=err_rows)
        return sup.install_run(run, Cause.JOB_STARTED, msg.theta0, now)  # refused: fds closed

    def _movej(self, msg: MoveJ, fds: list[int], now: int) -> Any:
        sup = self.sup
        sup.require_ready("move")
        motion = JointMove(np.asarray(msg.theta0, dtype=float), np.asarray(msg.q_to, float),
                           float(msg.duration), period=self.period_s)
        run = Run(serial=msg.serial, run_id=msg.run_id, kind="movej", motion=motion,
                  n_model=self.n)
        return sup.install_run(run, Cause.MOVEJ_STARTED, msg.theta0, now)

    def _live_start(self, msg: LiveStart, fds: list[int], now: int) -> Any:
        sup = self.sup
        sup.require_ready("start live mode")
        sup.require_idle("start live mode")
        plan = msg.plan
        run = Run(serial=msg.serial, run_id=msg.run_id, kind="live",
                  motion=LiveRun(plan), n_model=len(plan.theta0), err_rows=LIVE_ERROR_ROWS)
        return sup.install_run(run, Cause.LIVE_STARTED, msg.theta0, now)

    def _live_cmd(self, msg: LiveCmd) -> None:
        """The newest target of the live run (dropped, counted, when it is not running)."""
        run = self.sup.run
        if run is None or run.kind != "live" or run.serial != msg.serial:
            self.live_dropped += 1
            return
        try:
            run.motion.command(msg.mode, msg.values, msg.rx_ns, msg.seq, msg.tool_frame)
        except Exception:  # never let a command kill the loop
            log.exception("command LiveCmd failed in the loop")

    def _estop(self, msg: Estop, fds: list[int], now: int) -> Any:
        result = self.sup.estop()
        self.link.estop_if_asked(now)
        return result

    def _reset_stats(self, msg: ResetStats, fds: list[int], now: int) -> Any:
        self.stats.reset()
        self.sup.missed_feedback = 0
        return {"reset": True}

    def _shutdown(self, msg: Shutdown, fds: list[int], now: int) -> Any:
        self.stop()
        return {"state": self.sup.state.name}


def _close_all(fds: list[int]) -> None:
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
