"""The service's link to the real-time process: starting it, asking it, hearing it, noticing its end.

:class:`LoopLink` starts the loop (``python -m rakcd.daemon.loop.process``) with the command
channel and the shared memory (status block, histograms, telemetry ring), and the loop's
settings (:func:`loop_settings`, in the :class:`~rakcd.ipc.messages.Init` message), and runs
the **pump** thread: it waits on the channel for the loop's replies, events and log records
(:mod:`rakcd.ipc.messages`, dispatched on their class), and every :data:`DRAIN_S` drains the
telemetry ring into the runs' files (the same thread, so a run's rows are on disk before its
end is recorded). Commands ask the loop with :meth:`call` (a request and its reply) or
:meth:`send` (a message without a reply).

The loop never waits for this process. If the loop dies (its exit noticed by the main
thread's :meth:`watch`, or its channel closing under the pump), every run ends with the
fault, the view says FAULT (cause LOOP_DIED), waiting requests are answered, and ``reset``
starts a new loop (:meth:`restart`).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import itertools
import logging
import os
import select
import subprocess
import sys
import threading
import time
from typing import Any, Callable

import numpy as np

from rakcd.core.robots import Robot
from rakcd.daemon.config.load import Config
from rakcd.daemon.service.checkerpool import CheckerPool
from rakcd.daemon.service.gatelink import GateLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.store import utc_now
from rakcd.ipc.channel import Channel, ChannelClosed, pair
from rakcd.ipc.codes import Cause, ErrorCode, Phase, RequestError, State
from rakcd.ipc.messages import (Init, JointAbsorbed, LiveCmd, Log, LoopSettings, LoopUp, Reply,
                                Request, RunFinished, ServoLinked, Shutdown, StateChanged)
from rakcd.ipc.shm import F, SharedBlock

log = logging.getLogger("rakcd")

DRAIN_S = 0.02  # ring drain interval (the ring holds 16 s)
LOOP_START_TIMEOUT_S = 60.0  # imports and warm-up


def loop_settings(cfg: Config) -> LoopSettings:
    """The settings of ``cfg`` the real-time loop uses."""
    return LoopSettings(
        port=cfg.port, baud=cfg.baud, period_s=cfg.period_s, spin_us=cfg.spin_us,
        connect_timeout_s=cfg.connect_timeout_s, reconnect_interval_s=cfg.reconnect_interval_s,
        feedback_timeout_s=cfg.feedback_timeout_s, following_error_deg=cfg.following_error_deg,
        following_error_cycles=cfg.following_error_cycles,
        absorb_stuck_joint=cfg.absorb_stuck_joint, stop_time_s=cfg.stop_time_s,
        feedback_mode=cfg.feedback_mode, with_velocity=cfg.with_velocity,
        loop_backend=cfg.loop_backend, sched_fifo=cfg.sched_fifo,
        fifo_priority=cfg.fifo_priority, mlockall=cfg.mlockall, cpu=cfg.cpu)


class LoopLink:
    """The loop process, its channel and shared memory, the pump, the requests waiting."""

    def __init__(self, cfg: Config, robot: Robot, n_servo: int, view: LoopView, runs: Runs,
                 checker: CheckerPool, gate: GateLink | None, nice: int | None) -> None:
        self._cfg, self._robot, self._n_servo = cfg, robot, n_servo
        self._view, self._runs, self._checker, self._gate = view, runs, checker, gate
        self._nice = nice                       # the loop's nice value (the service's own)
        #: the loop's status block and telemetry ring (None before the loop starts)
        self.shm: SharedBlock | None = None
        #: the loop's :class:`LoopUp` message: its pid, scheduling (``rt``) and backend
        self.up: LoopUp | None = None
        #: why the loop is gone (None while it runs)
        self.dead: str | None = None
        self._chan: Channel | None = None
        self._proc: subprocess.Popen | None = None
        self._pump: threading.Thread | None = None
        self._ids = itertools.count(1)
        self._waiting: dict[int, cf.Future[Reply]] = {}
        self._wlock = threading.Lock()
        self._started = threading.Event()
        self._closing = threading.Event()
        #: the pump's handler of each event of the loop
        self._events: dict[type, Callable[[Any], None]] = {
            Reply: self._on_reply, Log: self._on_log, StateChanged: self._on_state,
            ServoLinked: self._on_servo, RunFinished: self._on_run_finished,
            JointAbsorbed: self._on_joint_absorbed, LoopUp: self._on_up,
        }

    # ================================================================== the process

    def start(self) -> None:
        """Start the loop and its pump; wait until the loop runs (RuntimeError when not)."""
        self.shm = SharedBlock.create(self._n_servo)
        ours, theirs = pair()
        self._chan = Channel(ours, blocking=True)
        env = dict(os.environ)
        notify_env = {k: env.pop(k) for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC") if k in env}
        env.pop("WATCHDOG_PID", None)
        cmd = [sys.executable, "-m", "rakcd.daemon.loop.process", "--channel-fd", str(theirs.fileno()),
               "--shm-fd", str(self.shm.fd)]
        fds = [theirs.fileno(), self.shm.fd]
        gate_end = self._gate.new_loop_pair() if self._gate is not None else None
        if gate_end is not None:            # stop / hold / estop from the gate (gatelink.py)
            cmd += ["--gate-fd", str(gate_end.fileno())]
            fds.append(gate_end.fileno())
        self._proc = subprocess.Popen(cmd, pass_fds=fds, env=env, stdin=subprocess.DEVNULL)
        theirs.close()
        if gate_end is not None:
            gate_end.close()
        self.dead = None
        self._started.clear()
        self._chan.send(Init(settings=loop_settings(self._cfg), robot=self._robot,
                             n_servo=self._n_servo, notify_env=notify_env,
                             log_level=logging.getLogger().level, nice=self._nice))
        self._pump = threading.Thread(target=self._pump_main, name="rakcd-pump", daemon=True)
        self._pump.start()
        if not self._started.wait(LOOP_START_TIMEOUT_S):
            raise RuntimeError(f"the real-time loop did not start within "
                               f"{LOOP_START_TIMEOUT_S:g} s")
        log.info("real-time loop running as pid %d", self._proc.pid)
        self._keep_off_loop_cpu()

    def _keep_off_loop_cpu(self) -> None:
        """Move every thread of this process (and the checker) off the loop's CPU."""
        cpu = self.cpu
        if cpu is None:
            return
        try:
            others = set(os.sched_getaffinity(0)) - {cpu}
        except OSError:
            return
        if not others:
            return
        ids = [int(t) for t in os.listdir("/proc/self/task")] + self._checker.pids()
        moved = 0
        for tid in ids:
            try:
                os.sched_setaffinity(tid, others)
                moved += 1
            except OSError:
                pass
        log.info("service threads and checker kept off the loop's CPU %d (%d moved)", cpu, moved)

    @property
    def cpu(self) -> int | None:
        """The CPU the loop is pinned to, or None."""
        return self.up.rt.get("cpu") if self.up is not None else None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None and self.dead is None

    def watch(self) -> None:
        """Main thread, every half second: notice a loop that died."""
        p = self._proc
        if p is None or self.dead is not None:
            return
        code = p.poll()
        if code is None:
            return
        how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
        self._died(f"the real-time loop {how}")

    def _died(self, why: str) -> None:
        if self.dead is not None or self._closing.is_set():
            return
        self.dead = why
        log.error("%s; the servo's watchdog brakes the arm; 'reset' starts a new loop", why)
        self._runs.end_all("fault", why, self.shm)
        fault = {"code": Cause.LOOP_DIED.name, "cause": Cause.LOOP_DIED.name,
                 "message": why, "joint": None, "servo_code": None, "time": utc_now()}
        self._state(State.FAULT, Cause.LOOP_DIED, time.time(), fault)
        self._fail_waiting(RequestError(ErrorCode.INTERNAL, why))

    def restart(self) -> dict[str, Any]:
        """``reset`` after the loop died: a new loop (the arm is held where it is)."""
        old = self._proc
        if old is not None and old.poll() is None:
            old.kill()
            old.wait(5)
        if self._pump is not None:
            self._pump.join(2.0)
        if self._chan is not None:
            self._chan.close()
        if self.shm is not None:
            self.shm.close()
        self._view.clear_fault()
        self.start()
        return {"state": self._view.state.name}

    def closing(self) -> None:
        """A stop was asked for (signal): the loop's exit that follows is not a death."""
        self._closing.set()

    def stop(self, timeout: float) -> int | None:
        """Stop the loop smoothly (it ends any motion and holds) and its pump. Returns the
        loop's exit code (None if it had to be killed, or never ran)."""
        self._closing.set()
        p = self._proc
        code = None
        if p is not None and p.poll() is None:
            try:
                self.call(Shutdown(), timeout=1.0)
            except RequestError:
                p.terminate()
            try:
                code = p.wait(timeout)
            except subprocess.TimeoutExpired:
                log.error("the real-time loop did not stop within %g s; killing it", timeout)
                p.kill()
                p.wait(2.0)
        elif p is not None:
            code = p.returncode
        if self._pump is not None:
            self._pump.join(3.0)
        return code

    def close(self) -> None:
        """Close the channel (after :meth:`stop`)."""
        if self._chan is not None:
            self._chan.close()

    # ================================================================== requests

    def call(self, req: Request, timeout: float = 5.0, fds: list[int] | None = None) -> Any:
        """Send ``req`` to the loop (under a new id) and wait for its reply: the result, or the
        RequestError it was refused with."""
        chan = self._chan
        if not self.alive or chan is None:
            raise RequestError(ErrorCode.INTERNAL, self.dead or
                               "the control loop is not running")
        rid = next(self._ids)
        fut: cf.Future[Reply] = cf.Future()
        with self._wlock:
            self._waiting[rid] = fut
        try:
            chan.send(dataclasses.replace(req, id=rid), fds)
        except ChannelClosed:
            raise RequestError(ErrorCode.INTERNAL, "the control loop is not running") from None
        try:
            rep = fut.result(timeout)
        except cf.TimeoutError:
            raise RequestError(ErrorCode.INTERNAL, "the control loop did not answer in time") \
                from None
        finally:
            with self._wlock:
                self._waiting.pop(rid, None)
        return rep.value()

    def send(self, msg: LiveCmd) -> None:
        """Send the loop a message it does not answer (raises when there is no channel)."""
        chan = self._chan
        if chan is None:
            raise ChannelClosed("the control loop is not running")
        chan.send(msg)

    def _fail_waiting(self, exc: RequestError) -> None:
        with self._wlock:
            waiting = list(self._waiting.values())
        for fut in waiting:
            if not fut.done():
                fut.set_result(Reply.refusal(None, exc))

    # ================================================================== the shared block

    def snapshot(self) -> np.ndarray | None:
        """A consistent copy of the loop's status fields, or None before the loop starts."""
        shm = self.shm
        return None if shm is None or shm.fields is None else shm.snapshot()

    def q_meas(self) -> tuple[float, ...] | None:
        """The servo's measured joints (rad), or None without valid feedback."""
        f = self.snapshot()
        if f is None or not f[F["q_meas_valid"]]:
            return None
        return tuple(float(x) for x in f[len(F):len(F) + self._n_servo])

    def need_ready(self, what: str) -> tuple[float, ...]:
        """The measured joints (rad) when the servo link is READY, else NOT_CONNECTED."""
        f = self.snapshot()
        q = self.q_meas()
        if f is None or self.dead or int(f[F["phase"]]) != Phase.READY or q is None:
            raise RequestError(ErrorCode.NOT_CONNECTED,
                               f"cannot {what}: no joint feedback from the servo at "
                               f"{self._cfg.port} (state {self._view.state.name})")
        return q

    # ================================================================== the pump

    def _pump_main(self) -> None:
        chan = self._chan
        assert chan is not None
        next_drain = time.monotonic()
        try:
            while True:
                r, _, _ = select.select([chan.fileno()], [], [], DRAIN_S)
                if r:
                    got = chan.recv()
                    if got is not None:
                        self._on_message(*got)
                if time.monotonic() >= next_drain:
                    self._runs.drain(self.shm)
                    next_drain = time.monotonic() + DRAIN_S
        except ChannelClosed:
            pass
        except (OSError, ValueError) as exc:
            if not self._closing.is_set():
                log.error("channel to the loop failed: %s", exc)
        self._runs.drain(self.shm)
        if not self._closing.is_set() and self._proc is not None:
            try:
                code = self._proc.wait(3.0)
                how = (f"was killed by signal {-code}" if code < 0
                       else f"exited with code {code}")
            except subprocess.TimeoutExpired:
                how = "closed its channel"
            self._died(f"the real-time loop {how}")

    def _on_message(self, msg: object, fds: list[int]) -> None:
        for fd in fds:
            os.close(fd)
        handler = self._events.get(type(msg))
        if handler is None:
            log.warning("the real-time loop sent an unknown message %s; ignored", type(msg).__name__)
            return
        handler(msg)

    def _on_reply(self, msg: Reply) -> None:
        rid = msg.id
        with self._wlock:
            fut = self._waiting.get(rid) if isinstance(rid, int) else None
        if fut is not None and not fut.done():
            fut.set_result(msg)

    def _on_log(self, msg: Log) -> None:
        logging.getLogger(msg.name or "rakcd").log(msg.level, "%s", msg.text)

    def _on_state(self, msg: StateChanged) -> None:
        self._state(msg.state, msg.cause, msg.since, msg.fault)

    def _on_servo(self, msg: ServoLinked) -> None:
        self._view.servo(msg.identity or "", msg.limits, msg.miss_limit)

    def _on_run_finished(self, msg: RunFinished) -> None:
        self._runs.finished(msg, self.shm)

    def _on_joint_absorbed(self, msg: JointAbsorbed) -> None:
        """Nothing more to do: the loop logged it, and the run's record gets it in the
        :class:`RunFinished` detail."""

    def _on_up(self, msg: LoopUp) -> None:
        self.up = msg
        self._started.set()

    def _state(self, state: State, cause: Cause, since: float | None,
               fault: dict[str, Any] | None) -> None:
        """A state change: on the runs' event channels, then in the view."""
        self._runs.state_event(state, cause, fault, since)
        self._view.update(state, cause, since, fault)
