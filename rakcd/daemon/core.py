"""The daemon: the real-time loop thread, its state machine and the commands clients send.

Threads:

- the **loop** (``rakcd-loop``): every period at an absolute deadline it reads what the servo
  sent (non-blocking), advances the state machine and the motion one step, and writes exactly
  one frame (SETPOINT while streaming, HEARTBEAT otherwise). It never waits on anything but
  its deadline. SCHED_FIFO / mlockall / CPU affinity are applied to this thread only.
- the **control server** (:mod:`.server`): one thread per client; requests that change the
  motion are posted to the loop's mailbox and answered when the loop has taken them.
- the **telemetry writer** (:mod:`.telemetry`): formats and writes chunks, run records.
- a **checker process** (:mod:`.checker`) runs the offline simulation of uploads.
- the main thread waits for SIGTERM/SIGINT.

Joint vectors: ``q_*`` are servo joints (rad). A job's robot may drive fewer model joints
(``robot.n``) than the servo has; the remaining joints are held where they were.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import gc
import logging
import math
import multiprocessing
import os
import threading
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Callable

import numpy as np

import protocol as P

from .config import Config, baud_problem
from .link import LinkError, LinkLost, SerialLink
from .notify import Notifier
from .rt import Histogram, RtReport, set_helper_priority, setup_loop_thread, wait_until
from .states import Cause, ErrorCode, RequestError, State
from .store import Store, utc_now
from .telemetry import RunTelemetry, TelemetryWriter

log = logging.getLogger("rakcd")

VERSION = "0.1.0"
IDENTITY = f"rakcd {VERSION}"
SENT_RING = 1024  # remembered set-points (for round trip and following error), cycles
RESET_TIMEOUT_S = 5.0  # the servo may brake to rest before a reset completes


class Phase(IntEnum):
    """Where the link handshake is (internal; the published state is :class:`State`)."""

    DOWN = 0
    HELLO = 1  # HELLO sent, waiting for HELLO_ACK
    JOINTS = 2  # waiting for the first FEEDBACK (the arm's actual joints)
    RESETTING = 3  # RESET sent, waiting for the servo to clear and come to rest
    ENABLING = 4  # ENABLE sent, waiting for Status.ENABLED
    READY = 5  # handshake done; streaming SETPOINT if self.streaming else HEARTBEAT


@dataclass
class RunInfo:
    """A motion being streamed and its record."""

    run_id: str
    job_id: str | None
    name: str
    kind: str  # "job" | "movej"
    motion: Any
    n_model: int
    started: str
    duration: float
    telemetry: RunTelemetry
    t0_ns: int = 0
    cycles: int = 0
    err_max_m: float = 0.0
    err_rows: tuple[int, ...] = ()  # indices of position rows (m) in the diagnostics' e
    meta: dict[str, Any] = field(default_factory=dict)


def _deg(v: Any) -> list[float] | None:
    if v is None:
        return None
    return [round(math.degrees(x), 4) for x in v]


def preload_core() -> list[str]:
    """Import everything a run needs now, before the loop runs under mlockall.

    A first import later (in a client thread) maps shared libraries that MCL_FUTURE must
    populate while the importer holds the GIL: the loop then stalls for tens of ms.
    Returns the modules that could not be imported (optional ones).
    """
    import importlib

    missing = []
    for name in ("rakcd.job", "rakcd.run", "rakcd.controller", "rakcd.fastpath",
                 "scipy.interpolate", "rakcd.daemon.checker", "rakcd.daemon.telemetry",
                 "concurrent.futures.process", "multiprocessing.popen_spawn_posix"):
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    # First LAPACK/BLAS calls initialise lazily (thread pools, dispatch tables): do it now.
    a = np.eye(6) + 0.01 * np.ones((6, 6))
    np.linalg.solve(a, np.ones(6))
    np.linalg.pinv(a[:4])
    np.linalg.svd(a)
    np.linalg.det(a)
    # Compile (or load from numba's cache) the controller's fast path now, not in the first run.
    try:
        from rakcd import fastpath
        if fastpath.HAVE_NUMBA:
            fastpath._compile_once()
    except ImportError:
        pass
    return missing


def controller_path() -> str:
    """One line saying which implementation of the controller cycle runs here."""
    from rakcd import fastpath

    if fastpath.HAVE_NUMBA:
        return "controller: compiled fast path (numba)"
    return f"controller: numpy reference path ({fastpath.JIT_UNAVAILABLE or 'numba unavailable'})"


class Daemon:
    """One arm: one serial link, one loop, one control socket."""

    def __init__(self, cfg: Config, notifier: Notifier | None = None) -> None:
        from rakcd.robots import load_robot

        self.cfg = cfg
        preload_core()
        log.info("%s", controller_path())
        self.robot = load_robot(cfg.robot)
        self.n_servo = int(getattr(self.robot, "servo_joints", self.robot.n))
        self.period_ns = int(round(cfg.period_s * 1e9))
        self.period_us = int(round(cfg.period_s * 1e6))
        self.spin_ns = int(cfg.spin_us * 1000)
        self.store = Store(cfg.state_dir)
        self.tw = TelemetryWriter(cfg.telemetry_chunk_rows)
        self.notifier = notifier if notifier is not None else Notifier()
        self._mail: collections.deque = collections.deque()
        self._stop = threading.Event()  # set by SIGTERM: smooth stop then exit
        self._loop_done = threading.Event()
        self._thread: threading.Thread | None = None
        self.rt = RtReport()
        self.server: Any = None  # set by main: has .alive and .heartbeat_ns
        self._pool: cf.ProcessPoolExecutor | None = None
        self._pool_lock = threading.Lock()
        # -- published state (written by the loop, read by client threads)
        self.state = State.DISCONNECTED
        self.cause = Cause.STARTUP
        self.fault: dict[str, Any] | None = None
        self.state_since = time.time()
        self.q_meas: tuple[float, ...] | None = None
        self.q_meas_ref: tuple[float, ...] | None = None
        self.q_cmd: tuple[float, ...] | None = None
        self.servo_status = 0
        self.servo_identity = ""
        self.servo_limits: dict[str, list[float]] | None = None
        self.servo_miss_limit = 0
        self.run: RunInfo | None = None
        self.rate = 0.0
        self.cycles = 0
        self.last_cycle_ns = 0
        # -- statistics
        self.h_late = Histogram()
        self.h_comp = Histogram()
        self.h_cycle = Histogram()
        self.h_rtt = Histogram()
        self.over_05 = 0
        self.over_1 = 0
        self.deadlines_skipped = 0
        self.frames_sent = 0
        self.feedback_received = 0
        self.missed_feedback = 0
        self.servo_bad_frames = 0
        self.servo_missed = 0
        self.link_losses = 0
        self.stats_since = time.time()
        # -- link (loop thread only)
        self.link: SerialLink | None = None
        self.decoder = P.Decoder()
        self.phase = Phase.DOWN
        self.streaming = False  # servo enabled by us and set-points flowing
        self._phase_deadline = 0
        self._next_open_ns = 0
        self._last_open_error = ""
        self._hello_sent_ns = 0
        self._seq = 0
        self._cycle = 0
        self._sent_ns = [0] * SENT_RING
        self._sent_cyc = [-1] * SENT_RING
        self._sent_q: list[tuple[float, ...] | None] = [None] * SENT_RING
        self._last_fb: P.Feedback | None = None
        self._last_fb_ns = 0
        self._cycles_since_fb = 0
        self._fb_new: list[tuple[P.Feedback, int]] = []
        self._fe_count = 0
        self._q_hold: list[float] | None = None
        self._had_fault_before_link = False
        self._hold_pending = False
        self._ramp: tuple[float, float, int, int] | None = None  # from, to, start cycle, cycles
        self._after_ramp: str | None = None  # "stop" | "hold" | None
        self._wd_next_ns = 0
        self._last_collect_ns = 0
        self._status_text = ""
        self._servo_fault_seen: tuple[int, int] | None = None
        self._last_rtt_us: float | None = None
        self._ever_enabled = False
        self._qd_zero: tuple[float, ...] | None = (
            (0.0,) * self.n_servo if cfg.with_velocity else None)
        self._qd_out = self._qd_zero
        self._open_future: cf.Future | None = None
        self._wd_cycles = 0
        self._wd_skipped = 0
        self._collects = 0
        self.gc_max_us = 0.0
        self._stats_lock = threading.Lock()
        self._stats_cache: tuple[float, dict[str, Any]] | None = None

    # ================================================================== lifecycle

    def start(self) -> None:
        """Start the telemetry writer and the loop thread."""
        self.tw.start()
        # Start the checker process now, before the loop locks memory and runs: a fork later
        # would make the loop thread fault on copy-on-write pages.
        from .checker import warm_up

        with self._pool_lock:
            self._pool = cf.ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            self._pool.submit(warm_up)
        self._thread = threading.Thread(target=self._loop_main, name="rakcd-loop", daemon=True)
        self._thread.start()

    @property
    def loop_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def request_shutdown(self) -> None:
        """SIGTERM: stop any motion smoothly, hold the servo, then let the loop end."""
        self._stop.set()

    def wait_loop(self, timeout: float | None = None) -> bool:
        return self._loop_done.wait(timeout)

    def close(self) -> None:
        """After the loop ended: flush telemetry, stop helpers."""
        self.tw.stop(timeout=3.0)
        with self._pool_lock:
            if self._pool is not None:
                # A check still running must not hold up the exit: end the worker.
                procs = list(getattr(self._pool, "_processes", {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for p in procs:
                    if p.is_alive():
                        p.terminate()
                self._pool = None
        if self.link is not None:
            self.link.close()
            self.link = None

    # ================================================================== loop

    def _loop_main(self) -> None:
        try:
            self.rt = setup_loop_thread(self.cfg.sched_fifo, self.cfg.fifo_priority,
                                        self.cfg.mlockall, self.cfg.cpu)
            self._keep_helpers_off_loop_cpu()
            if self.rt.fifo and self.cfg.helper_priority > 0:
                set_helper_priority(self.cfg.helper_priority)
                log.info("client and telemetry threads run SCHED_FIFO priority %d",
                         self.cfg.helper_priority)
            gc.collect()
            gc.freeze()
            gc.disable()
            self._loop()
        except Exception:  # the loop must never die silently
            log.exception("control loop crashed")
        finally:
            gc.enable()
            self._loop_done.set()

    def _keep_helpers_off_loop_cpu(self) -> None:
        """Move every other thread of the process off the loop's CPU (new threads inherit).

        A helper holding the GIL on the loop's CPU is preempted by the loop, which then
        waits for the GIL that helper can only release once it runs again.
        """
        cpu = self.rt.cpu
        if cpu is None:
            return
        try:
            others = set(os.sched_getaffinity(os.getpid())) - {cpu}
        except OSError:
            return
        if not others:
            return
        me = threading.get_native_id()
        moved = 0
        for t in threading.enumerate():
            tid = getattr(t, "native_id", None)
            if tid is None or tid == me:
                continue
            try:
                os.sched_setaffinity(tid, others)
                moved += 1
            except OSError:
                pass
        log.info("%d helper threads kept off CPU %d (on %s)", moved, cpu,
                 ",".join(map(str, sorted(others))))

    def _loop(self) -> None:
        period = self.period_ns
        clock = time.monotonic_ns
        deadline = clock() + period
        self._wd_next_ns = deadline
        shutdown_deadline = 0
        while True:
            fd = self.link.fileno() if self.link is not None else None
            wait_until(deadline, self.spin_ns, fd, self._on_readable if fd is not None else None)
            t0 = clock()
            late_us = (t0 - deadline) / 1000.0
            self.h_late.add(late_us)
            if late_us > 500:
                self.over_05 += 1
                if late_us > 1000:
                    self.over_1 += 1
            self.cycles += 1
            self.last_cycle_ns = t0
            try:
                comp_us = self._cycle_body(t0, late_us)
            except Exception as exc:  # a bug in one cycle: fault, keep the loop alive
                log.exception("error in control cycle")
                self._fault(Cause.CONTROLLER_ERROR, f"internal error in the control cycle: {exc}")
                comp_us = 0.0
            t1 = clock()
            self.h_cycle.add((t1 - t0) / 1000.0)
            if comp_us:
                self.h_comp.add(comp_us)
            self._watchdog(t1)
            if self._stop.is_set():
                if not shutdown_deadline:
                    shutdown_deadline = t1 + int((self.cfg.stop_time_s + 1.5) * 1e9)
                    self._begin_shutdown()
                if self._shutdown_complete() or t1 > shutdown_deadline:
                    self._end_shutdown()
                    return
            # Next deadline; after an overrun skip to the next one ahead (never burst).
            deadline += period
            if t1 >= deadline:
                missed = (t1 - deadline) // period + 1
                deadline += missed * period
                self.deadlines_skipped += missed
            elif self.state not in (State.MOVING, State.STOPPING, State.HELD):
                self._maybe_collect(t1, deadline)

    def _maybe_collect(self, now: int, deadline: int) -> None:
        """gc.collect only when no motion is streamed, at most once a second, with time left.

        The young generations every second, a full collection every 10th time (the start-up
        heap is frozen, so a full pass only walks what was allocated since).
        """
        if now - self._last_collect_ns > 1_000_000_000 and deadline - now > self.period_ns // 2:
            self._last_collect_ns = now
            self._collects += 1
            t0 = time.monotonic_ns()
            gc.collect(2 if self._collects % 10 == 0 else 1)
            us = (time.monotonic_ns() - t0) / 1000.0
            if us > self.gc_max_us:
                self.gc_max_us = us

    def _on_readable(self, now_ns: int) -> bool:
        """Called from wait_until when the port is readable: read and stamp arrivals.

        Returns False when the link is gone (stop watching its descriptor)."""
        if self.link is None:
            return False
        try:
            data = self.link.read_available()
        except LinkLost as exc:
            self._link_lost(str(exc))
            return False
        if data:
            self._decode(data, now_ns)
        return self.link is not None

    def _decode(self, data: bytes, now_ns: int) -> None:
        for msg in self.decoder.feed(data):
            if isinstance(msg, P.Feedback):
                self._fb_new.append((msg, now_ns))
            elif isinstance(msg, P.HelloAck):
                self._on_hello_ack(msg)
            elif isinstance(msg, P.Fault):
                self._on_servo_fault_frame(msg)

    def _cycle_body(self, now: int, late_us: float) -> float:
        """One control cycle; returns the motion compute time (us, 0 when none)."""
        self._service_mail()
        link = self.link
        if link is None:
            self._try_open(now)
            return 0.0
        # 1. what has arrived (non-blocking)
        try:
            data = link.read_available()
        except LinkLost as exc:
            self._link_lost(str(exc))
            return 0.0
        if data:
            self._decode(data, now)
        if self.link is None:
            return 0.0
        self._take_feedback(now)
        if self.link is None:
            return 0.0
        # 2. state machine and motion step
        comp_us = 0.0
        frame: P.Message | None = None
        ph = self.phase
        if ph == Phase.HELLO:
            # Nothing but HELLO until the servo answers; resend after the timeout.
            if now - self._hello_sent_ns > self.cfg.connect_timeout_s * 1e9:
                self._note_connect_problem(f"no HELLO_ACK from {self.cfg.port} within "
                                           f"{self.cfg.connect_timeout_s:g} s; retrying")
                frame = self._hello(now)
        elif ph in (Phase.JOINTS, Phase.RESETTING, Phase.ENABLING):
            frame = P.Heartbeat()
            if now > self._phase_deadline:
                what = {Phase.JOINTS: "no FEEDBACK after HELLO_ACK",
                        Phase.RESETTING: "the servo did not clear its fault after RESET",
                        Phase.ENABLING: "the servo did not report ENABLED after ENABLE"}[ph]
                self._fault(Cause.HANDSHAKE_FAILED, f"{what} within the timeout")
                if ph == Phase.JOINTS:
                    self._drop_link("handshake timeout", retry=True)
                    return 0.0
        elif ph == Phase.READY:
            if self._hold_pending:
                frame = P.Hold()
                self._hold_pending = False
            elif self.streaming:
                q, comp_us = self._next_setpoint(now, late_us)
                if self.streaming and q is not None:
                    frame = P.Setpoint(cycle=0, q=q, qd=self._qd_out)
                else:  # the step faulted: hold the servo instead of sending it
                    frame = P.Hold() if self._hold_pending else P.Heartbeat()
                    self._hold_pending = False
            else:
                frame = P.Heartbeat()
        if frame is not None:
            self._send(frame, now)
        return comp_us

    # ------------------------------------------------------------------ sending

    def _send(self, msg: P.Message, now: int) -> None:
        """Stamp, encode and write one frame (the cycle's only frame)."""
        link = self.link
        if link is None:
            return
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        stamp = (now // 1000) & 0xFFFFFFFF
        if isinstance(msg, P.Setpoint):
            self._cycle = (self._cycle + 1) & 0xFFFFFFFF
            c = self._cycle
            msg = P.Setpoint(seq=self._seq, stamp_us=stamp, cycle=c, q=msg.q, qd=msg.qd)
            i = c % SENT_RING
            self._sent_cyc[i] = c
            self._sent_ns[i] = now
            self._sent_q[i] = msg.q
            self.q_cmd = msg.q
        elif isinstance(msg, P.Hello):
            msg = P.Hello(seq=self._seq, stamp_us=stamp, version=msg.version,
                          n_joints=msg.n_joints, period_us=msg.period_us, identity=msg.identity)
        else:
            msg = type(msg)(seq=self._seq, stamp_us=stamp)
        try:
            link.write(P.encode_frame(msg))
        except LinkLost as exc:
            self._link_lost(str(exc))
            return
        except P.EncodeError as exc:
            self._fault(Cause.SETPOINT_INVALID, f"cannot encode {type(msg).__name__}: {exc}")
            return
        self.frames_sent += 1

    # ------------------------------------------------------------------ link management

    def _try_open(self, now: int) -> None:
        if now < self._next_open_ns:
            return
        link = SerialLink(self.cfg.port, self.cfg.baud)
        if link.is_url:
            # A network URL connects with a timeout of seconds: never on the loop thread.
            fut = self._open_future
            if fut is None:
                self._open_future = fut = cf.Future()
                threading.Thread(target=self._open_off_loop, args=(link, fut),
                                 name="rakcd-open", daemon=True).start()
                return
            if not fut.done():
                return
            self._open_future = None
            self._next_open_ns = now + int(self.cfg.reconnect_interval_s * 1e9)
            try:
                link = fut.result()
            except LinkError as exc:
                self._note_open_failure(str(exc))
                return
        else:
            self._next_open_ns = now + int(self.cfg.reconnect_interval_s * 1e9)
            try:
                link.open()
            except LinkError as exc:
                self._note_open_failure(str(exc))
                return
        if not link.is_pty and not link.is_url:
            problem = baud_problem(self.cfg.port, self.cfg.baud, self.n_servo, self.cfg.period_s,
                                   self.cfg.with_velocity)
            if problem:
                link.close()
                self._note_open_failure(f"{self.cfg.port}: {problem}", Cause.BAUD_TOO_LOW)
                return
        self.link = link
        self.decoder.reset()
        self._fb_new.clear()
        self._last_open_error = ""
        log.info("opened %s%s", self.cfg.port, " (pty)" if link.is_pty else "")
        if self.fault is None:
            self._set_state(State.CONNECTING, Cause.PORT_OPENED)
        self._send_hello(now)

    def _open_off_loop(self, link: SerialLink, fut: cf.Future) -> None:
        """Helper thread (started by the loop): drop the loop's priority and CPU, open."""
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            if self.rt.cpu is not None:
                others = set(os.sched_getaffinity(os.getpid())) - {self.rt.cpu}
                if others:
                    os.sched_setaffinity(0, others)
        except OSError:
            pass
        try:
            link.open()
            fut.set_result(link)
        except LinkError as exc:
            fut.set_exception(exc)
        except Exception as exc:  # pyserial URL handlers raise a variety of errors
            fut.set_exception(LinkError(f"cannot open {link.port}: {exc}"))

    def _note_open_failure(self, text: str, cause: Cause = Cause.PORT_UNAVAILABLE) -> None:
        if text != self._last_open_error:
            log.warning("%s; retrying every %g s", text, self.cfg.reconnect_interval_s)
            self._last_open_error = text
        if self.fault is None and (self.state != State.DISCONNECTED or self.cause != cause):
            self._set_state(State.DISCONNECTED, cause)

    def _note_connect_problem(self, text: str) -> None:
        if text != self._last_open_error:
            log.warning("%s", text)
            self._last_open_error = text

    def _hello(self, now: int) -> P.Hello:
        self._hello_sent_ns = now
        return P.Hello(version=P.PROTOCOL_VERSION, n_joints=self.n_servo,
                       period_us=self.period_us, identity=IDENTITY)

    def _send_hello(self, now: int) -> None:
        self.phase = Phase.HELLO
        self._send(self._hello(now), now)

    def _drop_link(self, why: str, retry: bool = True) -> None:
        link, self.link = self.link, None
        if link is not None:
            link.close()
        self.phase = Phase.DOWN
        self.streaming = False
        self._last_fb = None
        self._fb_new.clear()
        self._next_open_ns = time.monotonic_ns() + int(self.cfg.reconnect_interval_s * 1e9)

    def _link_lost(self, text: str) -> None:
        """The port vanished: report, stop streaming, latch a fault, retry the port later."""
        was_up = self.phase >= Phase.JOINTS  # the handshake had succeeded
        self.link_losses += 1
        if was_up or text != self._last_open_error:
            log.error("link lost: %s", text)
        self._drop_link(text)
        if was_up:
            self._fault(Cause.LINK_LOST, f"lost the link to the servo: {text}")
        else:  # gone during the handshake: nothing was controlled through it; retry
            self._last_open_error = text
            if self.fault is None:
                self._set_state(State.DISCONNECTED, Cause.LINK_LOST)

    def _on_hello_ack(self, ack: P.HelloAck) -> None:
        if self.phase != Phase.HELLO:
            return
        now = time.monotonic_ns()
        problem = None
        if not ack.accepted:
            try:
                name = P.FaultCode(ack.error).name
            except ValueError:
                name = str(ack.error)
            problem = f"the servo refused HELLO: {name}"
        elif ack.n_joints != self.n_servo:
            problem = (f"joint count mismatch: robot {self.robot.name} has {self.n_servo} "
                       f"servo joints, the servo has {ack.n_joints}")
        elif ack.period_us != self.period_us:
            problem = (f"period mismatch: we stream every {self.period_us} us, the servo "
                       f"expects {ack.period_us} us")
        if problem:
            log.error("handshake failed: %s", problem)
            self._fault(Cause.HANDSHAKE_FAILED, problem)
            self._drop_link(problem)
            return
        self.servo_identity = ack.identity
        self.servo_limits = {"q_min": list(ack.q_min), "q_max": list(ack.q_max),
                             "qd_max": list(ack.qd_max)}
        self.servo_miss_limit = ack.miss_limit
        log.info("handshake with %r: %d joints, period %d us, miss limit %d",
                 ack.identity, ack.n_joints, ack.period_us, ack.miss_limit)
        self._compare_limits(ack)
        self.phase = Phase.JOINTS
        self._phase_deadline = now + int(self.cfg.connect_timeout_s * 1e9)
        self._last_fb_ns = now
        self._cycles_since_fb = 0

    def _compare_limits(self, ack: P.HelloAck) -> None:
        """Log where the servo's limits are tighter than the model's (those then apply)."""
        n = min(int(self.robot.n), len(ack.q_min))
        for j in range(n):
            lo, hi = float(self.robot.q_min[j]), float(self.robot.q_max[j])
            if ack.q_min[j] > lo + 1e-6 or ack.q_max[j] < hi - 1e-6:
                log.warning("servo joint %d limits [%.1f, %.1f] deg are tighter than the "
                            "model's [%.1f, %.1f] deg; the servo's apply", j + 1,
                            math.degrees(ack.q_min[j]), math.degrees(ack.q_max[j]),
                            math.degrees(lo), math.degrees(hi))
            if j < len(ack.qd_max) and ack.qd_max[j] < float(self.robot.qd_max[j]) - 1e-6:
                log.warning("servo joint %d speed limit %.1f deg/s is below the model's "
                            "%.1f deg/s; the servo's applies", j + 1,
                            math.degrees(ack.qd_max[j]), math.degrees(self.robot.qd_max[j]))

    def _on_servo_fault_frame(self, f: P.Fault) -> None:
        if not self.streaming:
            log.warning("servo FAULT frame: %s joint %d %s", self._fault_name(f.code), f.joint,
                        f.detail)
            return
        self._servo_fault(f.code, f.joint, f.detail)

    @staticmethod
    def _fault_name(code: int) -> str:
        try:
            return P.FaultCode(code).name
        except ValueError:
            return f"code {code}"

    def _servo_fault(self, code: int, joint: int, detail: str = "") -> None:
        where = f" on joint {joint + 1}" if joint is not None and joint >= 0 else ""
        extra = f": {detail}" if detail else ""
        self._fault(Cause.SERVO_FAULT, f"servo fault {self._fault_name(code)}{where}{extra}",
                    joint=joint + 1 if joint is not None and joint >= 0 else None,
                    servo_code=int(code), hold=False)

    # ------------------------------------------------------------------ feedback

    def _take_feedback(self, now: int) -> None:
        new = self._fb_new
        if not new:
            self._cycles_since_fb += 1
            if self.phase >= Phase.JOINTS:
                if self.phase == Phase.READY or self.phase >= Phase.RESETTING:
                    self.missed_feedback += 1
                timeout_ns = self.cfg.feedback_timeout_s * 1e9
                min_cycles = max(2, int(self.cfg.feedback_timeout_s / self.cfg.period_s))
                if (now - self._last_fb_ns > timeout_ns and self._cycles_since_fb >= min_cycles
                        and self.phase == Phase.READY):
                    self._feedback_timeout(now)
            return
        self._fb_new = []
        fb, t_arr = new[-1]
        for m, t in new:
            self._rtt(m, t)
        self.feedback_received += len(new)
        self._last_fb = fb
        self._last_fb_ns = t_arr
        self._cycles_since_fb = 0
        self.q_meas = fb.q
        # the set-point this FEEDBACK answers (measured mode compares the two; see JobRun.step)
        ri = fb.applied_cycle % SENT_RING
        self.q_meas_ref = self._sent_q[ri] if self._sent_cyc[ri] == fb.applied_cycle else None
        self.servo_status = fb.status
        self.servo_bad_frames = fb.bad_frames
        self.servo_missed = fb.missed
        st = fb.status
        faulted = bool(st & P.Status.FAULTED) or fb.fault != P.FaultCode.NONE
        ph = self.phase
        if len(fb.q) != self.n_servo:
            self._fault(Cause.HANDSHAKE_FAILED, f"FEEDBACK carries {len(fb.q)} joints, "
                        f"expected {self.n_servo}")
            return
        if ph == Phase.JOINTS:
            log.info("arm at %s deg", _deg(fb.q))
            self.phase = Phase.READY
            self.streaming = False
            if self.fault is not None:
                # A fault is latched (e.g. the link was lost): never move until reset.
                self.cause = Cause.RECONNECTED if self.cause == Cause.LINK_LOST else self.cause
                self._set_state(State.FAULT, self.cause, force=True)
                log.info("link back; fault latched until reset")
            elif (faulted and fb.fault == P.FaultCode.COMM_TIMEOUT and not self._ever_enabled
                  and not st & (P.Status.BRAKING | P.Status.IN_MOTION | P.Status.ESTOPPED)):
                # Left by the previous session going quiet (this daemon was stopped or
                # restarted); the arm is at rest. Clear it; any other fault needs a reset.
                log.info("servo reports COMM_TIMEOUT from an earlier session; clearing it")
                self.phase = Phase.RESETTING
                self._phase_deadline = now + int(RESET_TIMEOUT_S * 1e9)
                self._send(P.Reset(), now)
            elif faulted:
                self._servo_fault(fb.fault, fb.fault_joint, "latched in the servo at connect")
            else:
                self._begin_enable(now)
            return
        if ph == Phase.RESETTING:
            # RESET ends DISABLED: wait for a reply showing it cleared and at rest.
            if not faulted and not st & (P.Status.BRAKING | P.Status.IN_MOTION | P.Status.ENABLED):
                self._begin_enable(now)
            return
        if ph == Phase.ENABLING:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint, "refused ENABLE")
                self.phase = Phase.READY
                return
            if st & P.Status.ENABLED:
                self.phase = Phase.READY
                self.streaming = True
                self._ever_enabled = True
                self._q_hold = list(fb.q)
                self._fe_count = 0
                self._servo_fault_seen = None
                self._set_state(State.IDLE, Cause.CONNECTED if self.cause != Cause.RESET
                                else Cause.RESET)
                log.info("servo enabled; holding at %s deg", _deg(fb.q))
            return
        if ph == Phase.READY and self.streaming:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint)
                return
            if not st & P.Status.ENABLED:
                self._fault(Cause.SERVO_DISABLED, "the servo stopped reporting ENABLED",
                            hold=False)
                return
            self._following_error(fb)

    def _rtt(self, fb: P.Feedback, t_arr: int) -> None:
        c = fb.applied_cycle
        i = c % SENT_RING
        if self._sent_cyc[i] == c and self._sent_ns[i]:
            rtt = (t_arr - self._sent_ns[i]) / 1000.0
            self.h_rtt.add(rtt)
            self._last_rtt_us = rtt
            self._sent_ns[i] = 0  # count each set-point's round trip once

    def _following_error(self, fb: P.Feedback) -> None:
        i = fb.applied_cycle % SENT_RING
        if self._sent_cyc[i] != fb.applied_cycle:
            return
        q_set = self._sent_q[i]
        if q_set is None:
            return
        worst_j, worst = -1, 0.0
        for j, (a, b) in enumerate(zip(q_set, fb.q)):
            d = abs(a - b)
            if d > worst:
                worst, worst_j = d, j
        lim = math.radians(self.cfg.following_error_deg)
        if worst > lim:
            self._fe_count += 1
            if self._fe_count >= self.cfg.following_error_cycles:
                self._fault(Cause.FOLLOWING_ERROR,
                            f"following error on joint {worst_j + 1}: "
                            f"{math.degrees(worst):.1f} deg > {self.cfg.following_error_deg:g} deg",
                            joint=worst_j + 1)
        else:
            self._fe_count = 0

    def _feedback_timeout(self, now: int) -> None:
        gap = (now - self._last_fb_ns) / 1e9
        if self.fault is None or self.fault.get("cause") != Cause.FEEDBACK_TIMEOUT.name:
            self._fault(Cause.FEEDBACK_TIMEOUT,
                        f"no FEEDBACK from the servo for {gap:.3f} s "
                        f"({self._cycles_since_fb} periods; limit {self.cfg.feedback_timeout_s:g} s)")

    def _begin_enable(self, now: int) -> None:
        """Send ENABLE (the servo then holds its measured position) and wait for ENABLED."""
        self.phase = Phase.ENABLING
        self._phase_deadline = now + int(self.cfg.connect_timeout_s * 1e9)
        self._send(P.Enable(), now)

    # ------------------------------------------------------------------ motion

    def _next_setpoint(self, now: int, late_us: float) -> tuple[tuple[float, ...] | None, float]:
        """The set-point of this cycle (servo joints) and the motion's compute time (us)."""
        run = self.run
        hold = self._q_hold
        if hold is None:
            hold = list(self.q_meas) if self.q_meas is not None else None
            self._q_hold = hold
        if hold is None:
            return None, 0.0
        if run is None:
            self._qd_out = self._qd_zero
            return tuple(hold), 0.0
        rate = self._current_rate()
        n = run.n_model
        q_meas = self.q_meas
        q_fb = q_ref = None
        if self.cfg.feedback_mode == "measured" and q_meas is not None and self.q_meas_ref is not None:
            q_fb = np.asarray(q_meas[:n])
            q_ref = np.asarray(self.q_meas_ref[:n])
        t0 = time.perf_counter_ns()
        try:
            q_model = run.motion.step(q_fb, rate, q_ref)
        except Exception as exc:
            log.exception("motion step failed")
            self._fault(Cause.CONTROLLER_ERROR, f"the controller failed at t = "
                        f"{run.motion.t:.3f} s: {exc}")
            return tuple(hold), 0.0
        comp_us = (time.perf_counter_ns() - t0) / 1000.0
        q = list(hold)
        for j in range(n):
            q[j] = float(q_model[j])
        q_t = tuple(q)
        if self.cfg.with_velocity:
            qd = [0.0] * self.n_servo
            mqd = getattr(run.motion, "qd", None)
            if mqd is not None:
                for j in range(n):
                    qd[j] = float(mqd[j])
            self._qd_out = tuple(qd)
        problem = self._check_setpoint(q_t, self._qd_out)
        if problem:
            self._fault(Cause.SETPOINT_INVALID, f"{problem} at t = {run.motion.t:.3f} s "
                        f"of run {run.run_id}; not sent", joint=None)
            return tuple(hold), comp_us
        # telemetry row (raw; formatted by the writer thread)
        try:
            diag = run.motion.row()
        except Exception:
            diag = {}
        self._track_error(run, diag)
        run.cycles += 1
        rtt = self._last_rtt_us
        run.telemetry.append(((now - run.t0_ns) / 1e9, self.cycles, float(run.motion.t), rate,
                              q_t, q_meas, diag, comp_us, late_us, rtt))
        self.rate = rate
        self._advance_ramp()
        if run.motion.done:
            self._q_hold = q
            self._finish_run("completed", Cause.MOTION_DONE)
        elif self._ramp is None and self._after_ramp:
            self._q_hold = q
            what, self._after_ramp = self._after_ramp, None
            if what == "stop":
                self._finish_run("stopped", Cause.STOPPED)
            elif what == "hold":
                pass  # stays HELD at rate 0 until resume/stop
        return q_t, comp_us

    def _track_error(self, run: RunInfo, diag: dict[str, Any]) -> None:
        e = diag.get("e") if diag else None
        if e is None:
            return
        rows = run.err_rows
        try:
            m = max(abs(float(e[i])) for i in rows) if rows else 0.0
        except (IndexError, TypeError, ValueError):
            return
        if m > run.err_max_m:
            run.err_max_m = m

    def _check_setpoint(self, q: tuple[float, ...],
                        qd: tuple[float, ...] | None = None) -> str | None:
        """Our own plausibility check before sending (same rules as the servo's)."""
        for j, x in enumerate(q):
            if not math.isfinite(x):
                return f"set-point of joint {j + 1} is not finite"
        lim = self.servo_limits
        last = self.q_cmd if self.q_cmd is not None else self.q_meas
        if lim is None or last is None:
            return None
        code, j = P.check_setpoint(q, last, lim["q_min"], lim["q_max"], lim["qd_max"],
                                   self.cfg.period_s, 1, qd)
        if code == P.FaultCode.NONE:
            return None
        if code == P.FaultCode.JOINT_LIMIT:
            return (f"set-point of joint {j + 1} ({math.degrees(q[j]):.2f} deg) is outside the "
                    f"servo's limits [{math.degrees(lim['q_min'][j]):.1f}, "
                    f"{math.degrees(lim['q_max'][j]):.1f}] deg")
        if code == P.FaultCode.VELOCITY_LIMIT and qd is not None:
            return (f"velocity feed-forward of joint {j + 1} ({math.degrees(qd[j]):.1f} deg/s) "
                    f"exceeds the servo's limit {math.degrees(lim['qd_max'][j]):.1f} deg/s")
        if code == P.FaultCode.STEP_TOO_LARGE:
            return (f"set-point step of joint {j + 1} "
                    f"({math.degrees(abs(q[j] - last[j])):.3f} deg) exceeds what the joint can "
                    f"move in one period")
        return f"set-point refused by the plausibility check: {code.name} on joint {j + 1}"

    def _current_rate(self) -> float:
        r = self._ramp
        if r is None:
            return self.rate
        r_from, r_to, c0, n = r
        s = min(1.0, (self.cycles - c0 + 1) / n)
        return r_from + (r_to - r_from) * 0.5 * (1.0 - math.cos(math.pi * s))

    def _advance_ramp(self) -> None:
        r = self._ramp
        if r is not None and self.cycles - r[2] + 1 >= r[3]:
            self.rate = r[1]
            self._ramp = None

    def _start_ramp(self, to: float) -> None:
        cur = self._current_rate()
        n = max(1, int(round(self.cfg.stop_time_s / self.cfg.period_s)))
        self._ramp = (cur, to, self.cycles + 1, n)

    def _finish_run(self, outcome: str, cause: Cause, detail: str | None = None,
                    set_state: bool = True) -> None:
        run, self.run = self.run, None
        self._ramp = None
        self._after_ramp = None
        self.rate = 0.0
        if run is not None:
            run.telemetry.close()
            meta = dict(run.meta)
            meta.update(outcome=outcome, cycles=run.cycles, ended=utc_now(),
                        t_reached=float(run.motion.t),
                        error_mm_max=round(run.err_max_m * 1000.0, 4))
            if detail:
                meta["detail"] = detail
            store = self.store
            self.tw.submit_call(lambda: store.write_run_meta(run.run_id, meta))
            log.info("run %s %s after %d cycles (t = %.3f s)", run.run_id, outcome, run.cycles,
                     run.motion.t)
        if set_state and self.state != State.FAULT:
            self._set_state(State.IDLE, cause)

    # ------------------------------------------------------------------ state

    def _set_state(self, state: State, cause: Cause, force: bool = False) -> None:
        if state == self.state and cause == self.cause and not force:
            return
        prev = self.state
        self._stats_cache = None  # a status after a transition shows fresh statistics
        self.state = state
        self.cause = cause
        self.state_since = time.time()
        if prev != state:
            log.info("state %s -> %s (%s)", prev.name, state.name, cause.name)
        self._notify_status()

    def _notify_status(self) -> None:
        text = f"{self.state.name} ({self.cause.name})"
        if self.fault:
            text += f": {self.fault['message']}"
        if text != self._status_text:
            self._status_text = text
            self.notifier.status(text[:200])

    def _fault(self, cause: Cause, message: str, joint: int | None = None,
               servo_code: int | None = None, hold: bool = True) -> None:
        """Latch a fault: end any motion, stop streaming (HOLD the servo), publish FAULT."""
        if self.fault is None:
            self.fault = {"code": cause.name, "cause": cause.name, "message": message,
                          "joint": joint, "servo_code": servo_code, "time": utc_now()}
            log.error("FAULT: %s", message)
        if self.run is not None:
            self._finish_run("fault", cause, detail=message, set_state=False)
        if self.streaming and self.link is not None and hold:
            self._hold_pending = True
        self.streaming = False
        self._ramp = None
        self._after_ramp = None
        self._set_state(State.FAULT, cause)

    # ------------------------------------------------------------------ shutdown

    def _begin_shutdown(self) -> None:
        log.info("shutdown requested")
        if self.run is not None and self.state in (State.MOVING, State.HELD, State.STOPPING):
            if self.state == State.HELD and self.rate == 0.0 and self._ramp is None:
                self._finish_run("stopped", Cause.SHUTDOWN, detail="daemon stopped")
            else:
                self._after_ramp = "stop"
                self._start_ramp(0.0)
                self._set_state(State.STOPPING, Cause.SHUTDOWN)
        self.notifier.stopping(f"stopping ({self.state.name})")

    def _shutdown_complete(self) -> bool:
        return self.run is None

    def _end_shutdown(self) -> None:
        if self.run is not None:
            self._finish_run("stopped", Cause.SHUTDOWN, detail="stop timeout at shutdown")
        if self.link is not None and self.streaming:
            self._send(P.Hold(), time.monotonic_ns())
        log.info("loop ended")

    # ------------------------------------------------------------------ watchdog

    def healthy(self, now: int) -> tuple[bool, str]:
        """Whether the watchdog may be pinged: helper threads alive and not backed up."""
        if not self.tw.alive:
            return False, "telemetry writer thread died"
        if self.tw.backlog() > 200:
            return False, "telemetry writer is falling behind"
        srv = self.server
        if srv is not None and not srv.alive:
            return False, "control server thread died"
        # The loop itself: most of its deadlines since the last ping missed means it cannot
        # keep its period (e.g. starved of CPU); let systemd see it.
        ran = self.cycles - self._wd_cycles
        skipped = self.deadlines_skipped - self._wd_skipped
        self._wd_cycles, self._wd_skipped = self.cycles, self.deadlines_skipped
        if skipped > max(10, ran):
            return False, f"the loop missed {skipped} of {ran + skipped} deadlines"
        return True, ""

    def _watchdog(self, now: int) -> None:
        iv = self.notifier.watchdog_interval_ns
        if not iv or now < self._wd_next_ns:
            return
        self._wd_next_ns = now + iv
        ok, why = self.healthy(now)
        if ok:
            self.notifier.watchdog()
        else:
            log.error("not pinging the watchdog: %s", why)

    # ================================================================== mailbox

    def _service_mail(self) -> None:
        mail = self._mail
        while mail:
            fn, fut = mail.popleft()
            try:
                fut.set_result(fn())
            except RequestError as exc:
                fut.set_exception(exc)
            except Exception as exc:  # never let a command kill the loop
                log.exception("command failed in the loop")
                fut.set_exception(RequestError(ErrorCode.INTERNAL, f"internal error: {exc}"))

    def call_in_loop(self, fn: Callable[[], Any], timeout: float = 5.0) -> Any:
        """Run ``fn`` on the loop thread at the start of its next cycle and return its result."""
        if not self.loop_alive:
            raise RequestError(ErrorCode.INTERNAL, "the control loop is not running")
        fut: cf.Future = cf.Future()
        self._mail.append((fn, fut))
        try:
            return fut.result(timeout)
        except cf.TimeoutError:
            raise RequestError(ErrorCode.INTERNAL, "the control loop did not answer in time") \
                from None

    # ================================================================== commands
    # Called from client threads. Anything that touches the motion goes through call_in_loop.

    def _need_ready(self, what: str) -> tuple[float, ...]:
        if self.phase != Phase.READY or self.q_meas is None:
            raise RequestError(ErrorCode.NOT_CONNECTED,
                               f"cannot {what}: no joint feedback from the servo at "
                               f"{self.cfg.port} (state {self.state.name})")
        return self.q_meas

    def _pool_submit(self, fn: Callable, *args: Any) -> Any:
        with self._pool_lock:
            if self._pool is None:
                self._pool = cf.ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            pool = self._pool
        try:
            return pool.submit(fn, *args).result(timeout=300)
        except cf.process.BrokenProcessPool:
            with self._pool_lock:
                self._pool = None
            raise RequestError(ErrorCode.INTERNAL, "the job checker process died; try again") \
                from None
        except cf.TimeoutError:
            raise RequestError(ErrorCode.INTERNAL, "the job check took longer than 300 s") \
                from None

    def check(self, name: str, fmt: str, content: str, theta0: tuple[float, ...]) -> dict:
        from .checker import check_upload

        lim = self.servo_limits or {}
        return self._pool_submit(check_upload, name, fmt, content, self.cfg.robot, self.n_servo,
                                 list(theta0), lim.get("q_min"), lim.get("q_max"),
                                 lim.get("qd_max"), self.cfg.controller, self.cfg.period_s)

    def cmd_upload(self, args: dict[str, Any]) -> dict[str, Any]:
        name = args.get("name")
        fmt = args.get("format", "yaml")
        content = args.get("content")
        if not isinstance(name, str) or not name.strip() or len(name) > 200:
            raise RequestError(ErrorCode.BAD_REQUEST, "upload needs 'name': a non-empty string "
                               "of at most 200 characters")
        if fmt not in ("yaml", "csv"):
            raise RequestError(ErrorCode.BAD_REQUEST, f"upload 'format' must be yaml or csv, "
                               f"got {fmt!r}")
        if not isinstance(content, str) or not content.strip():
            raise RequestError(ErrorCode.BAD_REQUEST, "upload needs 'content': the file's text")
        theta0 = self._need_ready("check the job")
        if self.store.count_jobs() >= self.cfg.max_jobs:
            raise RequestError(ErrorCode.TOO_LARGE, f"the state directory already holds "
                               f"{self.cfg.max_jobs} jobs (max_jobs)")
        res = self.check(name, fmt, content, theta0)
        if not res["ok"]:
            if res["kind"] == "invalid":
                raise RequestError(ErrorCode.INVALID_JOB, res["message"])
            raise RequestError(ErrorCode.REJECTED, f"rejected: {res['message']}")
        meta = self.store.save_job(name, fmt, content, {
            "duration": res["duration"], "robot": res["robot"], "summary": res["summary"],
            "checked_from_deg": _deg(theta0)})
        log.info("job %s (%s) accepted: %.3f s", meta["job_id"], name, res["duration"])
        return {"job_id": meta["job_id"], "name": name, "duration": res["duration"],
                "summary": res["summary"]}

    def cmd_list(self, args: dict[str, Any]) -> dict[str, Any]:
        jobs = [{k: j.get(k) for k in ("job_id", "name", "uploaded", "duration", "robot",
                                       "format")} for j in self.store.list_jobs()]
        return {"jobs": jobs}

    def cmd_runs(self, args: dict[str, Any]) -> dict[str, Any]:
        out = []
        for m in self.store.list_runs():
            out.append({k: m.get(k) for k in ("run_id", "job_id", "name", "kind", "started",
                                              "ended", "cycles", "outcome", "error_mm_max",
                                              "duration")})
        run = self.run
        for r in out:
            if run is not None and r["run_id"] == run.run_id:
                r["cycles"] = run.cycles
        return {"runs": out}

    def cmd_telemetry(self, args: dict[str, Any]) -> dict[str, Any]:
        from .telemetry import read_telemetry

        run_id = args.get("run_id")
        offset = args.get("offset", 0)
        limit = args.get("limit", 1000)
        if not isinstance(run_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "telemetry needs 'run_id'")
        for k, v in (("offset", offset), ("limit", limit)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise RequestError(ErrorCode.BAD_REQUEST, f"telemetry '{k}' must be an integer "
                                   f">= 0, got {v!r}")
        limit = min(limit, 20000)
        meta = self.store.read_run_meta(run_id)
        if meta is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no run {run_id!r} (see 'runs')")
        cols, rows, total = read_telemetry(self.store.run_dir(run_id) / "telemetry.csv",
                                           offset, limit)
        out = {"run_id": run_id, "columns": cols, "rows": rows, "total": total,
               "offset": offset, "outcome": meta.get("outcome")}
        if meta.get("robot"):
            out["robot"] = meta["robot"]
        if meta.get("row_names") is not None:   # posture rows of a job run (SI units: m, rad)
            out["row_names"], out["row_units"] = meta["row_names"], meta.get("row_units")
        return out

    def _new_run(self, kind: str, name: str, job_id: str | None, motion: Any, n_model: int,
                 duration: float, err_rows: tuple[int, ...], extra: dict[str, Any]) -> RunInfo:
        run_id = self.store.new_run_id()
        meta = {"run_id": run_id, "job_id": job_id, "name": name, "kind": kind,
                "started": utc_now(), "ended": None, "duration": duration, "cycles": 0,
                "outcome": "running", "feedback_mode": self.cfg.feedback_mode,
                "period_s": self.cfg.period_s, "robot": extra.pop("robot", self.robot.name),
                "columns_doc": "docs/SOCKET.md#telemetry-file", **extra}
        self.store.write_run_meta(run_id, meta)
        tele = self.tw.open_run(self.store.run_dir(run_id) / "telemetry.csv", self.n_servo)
        return RunInfo(run_id=run_id, job_id=job_id, name=name, kind=kind, motion=motion,
                       n_model=n_model, started=meta["started"], duration=duration,
                       telemetry=tele, err_rows=err_rows, meta=meta)

    def _install_run(self, run: RunInfo, cause: Cause, theta0: tuple[float, ...]) -> dict:
        """Loop thread: begin streaming ``run`` if still allowed."""
        if self.state != State.IDLE or not self.streaming:
            self._discard_run(run, "not started")
            raise RequestError(ErrorCode.BAD_STATE, f"cannot start: state is {self.state.name}")
        if self.q_meas is not None:
            moved = max(abs(a - b) for a, b in zip(self.q_meas, theta0))
            if moved > math.radians(0.5):
                self._discard_run(run, "not started")
                raise RequestError(ErrorCode.BAD_STATE, "the arm moved while the run was being "
                                   "prepared; start again")
        run.t0_ns = time.monotonic_ns()
        self.run = run
        self._ramp = None
        self._after_ramp = None
        self.rate = 1.0
        self._set_state(State.MOVING, cause)
        log.info("run %s (%s) started", run.run_id, run.name)
        return {"run_id": run.run_id}

    def _discard_run(self, run: RunInfo, why: str) -> None:
        run.telemetry.close()
        meta = dict(run.meta, outcome="not_started", detail=why, ended=utc_now())
        store = self.store
        self.tw.submit_call(lambda: store.write_run_meta(run.run_id, meta))

    def _require_idle(self, what: str) -> None:
        if self.state != State.IDLE:
            extra = ""
            if self.state == State.FAULT and self.fault:
                extra = f" ({self.fault['message']}; reset first)"
            raise RequestError(ErrorCode.BAD_STATE, f"cannot {what}: state is "
                               f"{self.state.name}{extra}")

    def cmd_start(self, args: dict[str, Any]) -> dict[str, Any]:
        from rakcd.run import JobRun

        from .checker import parse

        job_id = args.get("job_id")
        if not isinstance(job_id, str):
            raise RequestError(ErrorCode.BAD_REQUEST, "start needs 'job_id' (see 'list')")
        found = self.store.load_job(job_id)
        if found is None:
            raise RequestError(ErrorCode.NOT_FOUND, f"no job {job_id!r} (see 'list')")
        meta, content = found
        self._require_idle("start")
        theta0 = self._need_ready("start")
        checked = meta.get("checked_from_deg")
        if checked is None or max(abs(a - b) for a, b in zip(_deg(theta0), checked)) > 0.1:
            # The arm is elsewhere than where the upload was checked: check again from here.
            res = self.check(meta["name"], meta.get("format", "yaml"), content, theta0)
            if not res["ok"]:
                code = ErrorCode.INVALID_JOB if res["kind"] == "invalid" else ErrorCode.REJECTED
                raise RequestError(code, f"rejected from the arm's current joints: "
                                   f"{res['message']}")
        from rakcd.job import JobError

        try:
            job = parse(meta["name"], meta.get("format", "yaml"), content, self.cfg.robot,
                        self.cfg.controller)
        except JobError as exc:
            raise RequestError(ErrorCode.INVALID_JOB, str(exc)) from None
        n = int(job.robot.n)
        th = np.asarray(theta0[:n], dtype=float)
        try:
            motion = JobRun(job, theta0=th, period=self.cfg.period_s)
            # Step a throwaway copy first (here, off the loop): first calls are slow.
            warm = JobRun(job, theta0=th, period=self.cfg.period_s)
            for _ in range(3):
                warm.step(None, 1.0)
                warm.row()
        except Exception as exc:  # RunError and friends: the job cannot run from here
            raise RequestError(ErrorCode.REJECTED, f"rejected: {exc}") from None
        err_rows = tuple(i for i, u in enumerate(getattr(job, "row_units", []) or [])
                         if u in ("m", "mm"))
        run = self._new_run("job", meta["name"], job_id, motion, n, float(job.duration),
                            err_rows, {"robot": job.robot_name, "row_names": list(job.row_names),
                                       "row_units": list(job.row_units)})
        return self.call_in_loop(lambda: self._install_run(run, Cause.JOB_STARTED, theta0))

    def cmd_movej(self, args: dict[str, Any]) -> dict[str, Any]:
        from rakcd.run import JointMove

        target = args.get("joints_deg")
        dur = args.get("duration_s")
        if (not isinstance(target, list) or len(target) != self.n_servo
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                           and math.isfinite(x) for x in target)):
            raise RequestError(ErrorCode.BAD_REQUEST, f"movej needs 'joints_deg': a list of "
                               f"{self.n_servo} finite numbers (deg)")
        if isinstance(dur, bool) or not isinstance(dur, (int, float)) or not \
                (math.isfinite(dur) and 0 < dur <= 3600):
            raise RequestError(ErrorCode.BAD_REQUEST, "movej needs 'duration_s': a number of "
                               "seconds in (0, 3600]")
        self._require_idle("move")
        theta0 = self._need_ready("move")
        q_to = np.radians(np.asarray(target, dtype=float))
        lim = self.servo_limits
        lo = np.asarray(lim["q_min"]) if lim else np.asarray(self.robot.q_min)
        hi = np.asarray(lim["q_max"]) if lim else np.asarray(self.robot.q_max)
        vmax = np.asarray(lim["qd_max"]) if lim else np.asarray(self.robot.qd_max)
        for j in range(self.n_servo):
            if not lo[j] <= q_to[j] <= hi[j]:
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} target "
                                   f"{target[j]:g} deg is outside the servo's limits "
                                   f"[{math.degrees(lo[j]):.1f}, {math.degrees(hi[j]):.1f}] deg")
        peak = JointMove.peak_speed(np.asarray(theta0), q_to, float(dur))
        for j in range(self.n_servo):
            if peak[j] > vmax[j]:
                need = 2 * abs(q_to[j] - theta0[j]) / vmax[j]
                raise RequestError(ErrorCode.REJECTED, f"rejected: joint {j + 1} would reach "
                                   f"{math.degrees(peak[j]):.1f} deg/s > "
                                   f"{math.degrees(vmax[j]):.1f} deg/s; use duration_s >= "
                                   f"{need:.2f}")
        motion = JointMove(np.asarray(theta0, dtype=float), q_to, float(dur),
                           period=self.cfg.period_s)
        run = self._new_run("movej", f"movej {', '.join(f'{x:g}' for x in target)} deg", None,
                            motion, self.n_servo, float(dur), (),
                            {"target_deg": list(map(float, target))})
        return self.call_in_loop(lambda: self._install_run(run, Cause.MOVEJ_STARTED, theta0))

    def cmd_stop(self, args: dict[str, Any]) -> dict[str, Any]:
        def do() -> dict:
            st = self.state
            if st in (State.MOVING, State.HELD):
                if st == State.HELD and self._ramp is None and self.rate == 0.0:
                    self._finish_run("stopped", Cause.STOPPED)
                else:
                    self._after_ramp = "stop"
                    self._start_ramp(0.0)
                    self._set_state(State.STOPPING, Cause.STOP_REQUESTED)
            return {"state": self.state.name}

        return self.call_in_loop(do)

    def cmd_hold(self, args: dict[str, Any]) -> dict[str, Any]:
        def do() -> dict:
            if self.state == State.HELD:
                return {"state": self.state.name}
            if self.state != State.MOVING:
                raise RequestError(ErrorCode.BAD_STATE, f"cannot hold: state is "
                                   f"{self.state.name} (nothing is moving)")
            self._after_ramp = "hold"
            self._start_ramp(0.0)
            self._set_state(State.HELD, Cause.HOLD_REQUESTED)
            return {"state": self.state.name}

        return self.call_in_loop(do)

    def cmd_resume(self, args: dict[str, Any]) -> dict[str, Any]:
        def do() -> dict:
            if self.state != State.HELD:
                raise RequestError(ErrorCode.BAD_STATE, f"cannot resume: state is "
                                   f"{self.state.name} (only a held run resumes)")
            self._after_ramp = None
            self._start_ramp(1.0)
            self._set_state(State.MOVING, Cause.RESUMED)
            return {"state": self.state.name}

        return self.call_in_loop(do)

    def cmd_reset(self, args: dict[str, Any]) -> dict[str, Any]:
        def do() -> dict:
            if self.state != State.FAULT:
                raise RequestError(ErrorCode.BAD_STATE, f"nothing to reset: state is "
                                   f"{self.state.name}")
            if self.phase != Phase.READY:
                raise RequestError(ErrorCode.NOT_CONNECTED,
                                   f"cannot reset: the link to the servo at {self.cfg.port} is "
                                   f"down; waiting to reconnect")
            now = time.monotonic_ns()
            log.info("reset: clearing fault %s", self.fault["message"] if self.fault else "")
            self.fault = None
            self._q_hold = None
            self.q_cmd = None
            self.streaming = False
            self.phase = Phase.RESETTING
            self._phase_deadline = now + int(RESET_TIMEOUT_S * 1e9)
            self._set_state(State.CONNECTING, Cause.RESET)
            self._send(P.Reset(), now)
            return {"state": self.state.name}

        return self.call_in_loop(do)

    def cmd_reset_stats(self, args: dict[str, Any]) -> dict[str, Any]:
        def do() -> dict:
            for h in (self.h_late, self.h_comp, self.h_cycle, self.h_rtt):
                h.reset()
            self.over_05 = self.over_1 = self.deadlines_skipped = 0
            self.missed_feedback = 0
            self.stats_since = time.time()
            self._stats_cache = None
            return {"reset": True}

        return self.call_in_loop(do)

    # ------------------------------------------------------------------ status

    def loop_stats(self, max_age_s: float = 0.1) -> dict[str, Any]:
        """Loop statistics; recomputed at most every ``max_age_s`` (shared by all clients,
        so polling clients cost the loop's GIL little)."""
        now = time.monotonic()
        with self._stats_lock:
            cached = self._stats_cache
            if cached is not None and now - cached[0] < max_age_s:
                return cached[1]
            st = self._compute_loop_stats()
            self._stats_cache = (now, st)
            return st

    def _compute_loop_stats(self) -> dict[str, Any]:
        return {
            "cycles": self.h_late.count,
            "period_us": self.period_us,
            "lateness_us": self.h_late.summary(),
            "overruns_over_0_5ms": self.over_05,
            "overruns_over_1ms": self.over_1,
            "deadlines_skipped": self.deadlines_skipped,
            "compute_us": self.h_comp.summary(p999=False),
            "cycle_us": self.h_cycle.summary(p999=False),
            "rtt_us": self.h_rtt.summary(p999=False),
            "frames_sent": self.frames_sent,
            "feedback_received": self.feedback_received,
            "bad_frames": self.decoder.errors,
            "servo_bad_frames": self.servo_bad_frames,
            "servo_missed": self.servo_missed,
            "missed_feedback": self.missed_feedback,
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.stats_since)),
            "gc_collections": self._collects,
            "gc_max_us": round(self.gc_max_us, 1),
            "realtime": self.rt.as_dict(),
        }

    def run_status(self) -> dict[str, Any] | None:
        run = self.run
        if run is None:
            return None
        t = float(run.motion.t)
        return {"run_id": run.run_id, "job_id": run.job_id, "name": run.name, "kind": run.kind,
                "t": round(t, 4), "duration": run.duration,
                "progress": round(min(1.0, t / run.duration), 4) if run.duration else 1.0,
                "error_mm_max": round(run.err_max_m * 1000.0, 4),
                "rate": round(self._current_rate(), 4), "cycles": run.cycles}

    def status(self, with_loop: bool = True) -> dict[str, Any]:
        out = {
            "state": self.state.name,
            "state_code": int(self.state),
            "cause": self.cause.name,
            "cause_code": int(self.cause),
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.state_since)),
            "fault": ({k: self.fault.get(k) for k in ("code", "message", "joint", "servo_code",
                                                      "time")} if self.fault else None),
            "joints_deg": _deg(self.q_meas),
            "commanded_deg": _deg(self.q_cmd),
            "run": self.run_status(),
            "link": {"port": self.cfg.port, "connected": self.phase == Phase.READY,
                     "phase": self.phase.name, "servo_identity": self.servo_identity or None,
                     "servo_status": int(self.servo_status),
                     "servo_status_flags": [f.name for f in P.Status
                                            if self.servo_status & f],
                     "link_losses": self.link_losses},
            "robot": self.robot.name,
            "feedback_mode": self.cfg.feedback_mode,
            "cycle": self.cycles,
        }
        if with_loop:
            out["loop"] = self.loop_stats()
        return out
