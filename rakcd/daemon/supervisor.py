"""The arm's supervisor: link handshake, states, faults, ramps and the motion, one step a cycle.

Pure: no clock, no I/O. The real-time loop (:mod:`.loop`) calls, each period,
:meth:`Supervisor.on_message` for every decoded frame (with its arrival time), then
:meth:`Supervisor.cycle` with the deadline's time, which returns the one frame to send this
period (or None) and the motion's compute time. Commands from the service arrive through
:meth:`Supervisor.command`; what clients must learn (state changes, handshake results, runs
finished) is appended to :attr:`Supervisor.events`. Link I/O is requested through
:attr:`Supervisor.drop_request` and answered by :meth:`link_opened` / :meth:`link_lost`.

Joint vectors ``q_*`` are servo joints (rad). A job may drive fewer model joints than the
servo has; the rest are held where they were.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Callable

import numpy as np

import protocol as P

from .states import Cause, ErrorCode, RequestError, State

log = logging.getLogger("rakcd")

SENT_RING = 1024  # remembered set-points (for round trip and following error), cycles
RESET_TIMEOUT_S = 5.0  # the servo may brake to rest before a reset completes
IDENTITY = "rakcd 0.1.0"
HELLO_RETRY_NS = 100_000_000  # PROTOCOL.md 6.2
STALE_FEEDBACKS = 3  # consecutive FEEDBACKs answering too old / foreign cycles before a fault


class Phase(IntEnum):
    """Where the link handshake is (internal; the published state is :class:`State`)."""

    DOWN = 0
    HELLO = 1  # HELLO sent, waiting for HELLO_ACK
    JOINTS = 2  # waiting for the first FEEDBACK (the arm's actual joints)
    RESETTING = 3  # RESET sent, waiting for the servo to clear and come to rest
    ENABLING = 4  # ENABLE sent, waiting for Status.ENABLED
    READY = 5  # handshake done; streaming SETPOINT if streaming else HEARTBEAT


@dataclass
class Run:
    """A motion being streamed."""

    serial: int
    run_id: str
    kind: str  # "job" | "movej"
    motion: Any  # PlanRun | JointMove
    n_model: int
    t0_ns: int = 0
    cycles: int = 0
    err_max_m: float = 0.0
    err_rows: tuple[int, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)


def deg(v: Any) -> list[float] | None:
    return None if v is None else [round(math.degrees(x), 4) for x in v]


def fault_name(code: int) -> str:
    try:
        return P.FaultCode(code).name
    except ValueError:
        return f"code {code}"


class Supervisor:
    """One arm's state machine. ``cfg`` has the loop's settings (see :mod:`.loop`)."""

    def __init__(self, cfg: Any, robot: Any, n_servo: int,
                 row_sink: Callable[..., None] | None = None) -> None:
        self.cfg = cfg
        self.robot = robot
        self.n_servo = n_servo
        self.period_us = int(round(cfg.period_s * 1e6))
        self.row_sink = row_sink  # called with (run, now, rate, q, q_meas, comp_us, late_us, rtt)
        self.events: list[dict[str, Any]] = []
        self.drop_request: tuple[str, bool] | None = None  # (why, retry): close the port
        self.state = State.DISCONNECTED
        self.cause = Cause.STARTUP
        self.fault: dict[str, Any] | None = None
        self.fault_serial = 0
        self.phase = Phase.DOWN
        self.streaming = False
        self.run: Run | None = None
        self.rate = 0.0
        self.cycles = 0
        self.q_meas: tuple[float, ...] | None = None
        self.q_meas_ref: tuple[float, ...] | None = None
        self.q_cmd: tuple[float, ...] | None = None
        self.servo_status = 0
        self.servo_limits: dict[str, list[float]] | None = None
        self.servo_miss_limit = 0
        self.servo_bad_frames = self.servo_missed = 0
        self.feedback_received = self.missed_feedback = 0
        self.rtt_sink: Callable[[float], None] | None = None
        self._pending: P.Message | None = None  # a frame that replaces this period's one
        self._phase_deadline = 0
        self._hello_sent_ns = 0
        self._cycle = 0
        self._sent_ns = [0] * SENT_RING
        self._sent_cyc = [-1] * SENT_RING
        self._sent_q: list[tuple[float, ...] | None] = [None] * SENT_RING
        self._last_fb_ns = 0
        self._cycles_since_fb = 0
        self._fb_new: list[tuple[P.Feedback, int]] = []
        self._fe_count = 0
        self._q_hold: list[float] | None = None
        self._ramp: tuple[float, float, int, int] | None = None  # from, to, start cycle, cycles
        self._after_ramp: str | None = None  # "stop" | "hold" | None
        self._ever_enabled = False
        self.last_rtt_us: float | None = None
        self._prev_cmd: tuple[float, ...] | None = None  # the set-point before q_cmd
        self._stale_count = 0
        self._fb_matched = False
        self._hello_first_ns = 0
        self._qd_zero = (0.0,) * n_servo if cfg.with_velocity else None
        self._qd_out = self._qd_zero
        self.last_problem = ""
        self.estop_pending = False  # the loop sends ESTOP at once, besides the period's frame

    # ================================================================== link

    def link_opened(self, now: int) -> P.Message:
        """The port is open: the HELLO to send (the loop sends it now)."""
        self._fb_new.clear()
        if self.fault is None:
            self._set_state(State.CONNECTING, Cause.PORT_OPENED)
        self.phase = Phase.HELLO
        self._hello_first_ns = now
        return self._hello(now)

    def link_down(self) -> None:
        """The port was closed (by request or lost): forget the link's state."""
        self.phase = Phase.DOWN
        self.streaming = False
        self._pending = None
        self._fb_new.clear()

    def link_lost(self, text: str) -> None:
        """The port vanished: stop streaming and latch a fault if the handshake had succeeded."""
        was_up = self.phase >= Phase.JOINTS
        self.link_down()
        if was_up:
            self._fault(Cause.LINK_LOST, f"lost the link to the servo: {text}")
        elif self.fault is None:
            self._set_state(State.DISCONNECTED, Cause.LINK_LOST)

    def open_failed(self, cause: Cause) -> None:
        if self.fault is None and (self.state != State.DISCONNECTED or self.cause != cause):
            self._set_state(State.DISCONNECTED, cause)

    def _hello(self, now: int) -> P.Hello:
        self._hello_sent_ns = now
        return P.Hello(version=P.PROTOCOL_VERSION, n_joints=self.n_servo,
                       period_us=self.period_us, identity=IDENTITY)

    def _drop(self, why: str, retry: bool = True) -> None:
        self.drop_request = (why, retry)
        self.link_down()

    # ================================================================== inbound

    def on_message(self, msg: P.Message, now: int) -> None:
        """A decoded frame from the servo, stamped with its arrival time."""
        if isinstance(msg, P.Feedback):
            self._fb_new.append((msg, now))
        elif isinstance(msg, P.HelloAck):
            self._on_hello_ack(msg, now)
        elif isinstance(msg, P.Fault):
            if not self.streaming:
                log.warning("servo FAULT frame: %s joint %d %s", fault_name(msg.code),
                            msg.joint, msg.detail)
            else:
                self._servo_fault(msg.code, msg.joint, msg.detail)

    def _on_hello_ack(self, ack: P.HelloAck, now: int) -> None:
        if self.phase != Phase.HELLO:
            return
        problem = None
        if not ack.accepted:
            problem = P.describe_refusal(self._hello(self._hello_sent_ns), ack)
        elif ack.n_joints != self.n_servo:
            problem = (f"joint count mismatch: robot {self.robot.name} has {self.n_servo} "
                       f"servo joints, the servo has {ack.n_joints}")
        elif ack.period_us != self.period_us:
            problem = (f"period mismatch: we stream every {self.period_us} us, the servo "
                       f"expects {ack.period_us} us")
        if problem:
            log.error("handshake failed: %s", problem)
            self._fault(Cause.HANDSHAKE_FAILED, problem)
            self._drop(problem)
            return
        self.servo_limits = {"q_min": list(ack.q_min), "q_max": list(ack.q_max),
                             "qd_max": list(ack.qd_max),
                             "qdd_max": list(ack.qdd_max) if ack.qdd_max else None}
        self.servo_miss_limit = ack.miss_limit
        log.info("handshake with %r: %d joints, period %d us, miss limit %d",
                 ack.identity, ack.n_joints, ack.period_us, ack.miss_limit)
        self.events.append({"op": "link", "identity": ack.identity,
                            "limits": self.servo_limits, "miss_limit": ack.miss_limit})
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

    def _servo_fault(self, code: int, joint: int, detail: str = "") -> None:
        where = f" on joint {joint + 1}" if joint is not None and joint >= 0 else ""
        extra = f": {detail}" if detail else ""
        # HOLD in the same period even so (PROTOCOL.md: a faulted servo ignores it; a servo
        # that reported the fault but still follows set-points stops following ours)
        self._fault(Cause.SERVO_FAULT, f"servo fault {fault_name(code)}{where}{extra}",
                    joint=joint + 1 if joint is not None and joint >= 0 else None,
                    servo_code=int(code))

    # ================================================================== one cycle

    def cycle(self, now: int, late_us: float) -> tuple[P.Message | None, float]:
        """This period's frame (or None) and the motion's compute time (us)."""
        self.cycles += 1
        if self.phase == Phase.DOWN:
            return None, 0.0
        self._take_feedback(now)
        if self.phase == Phase.DOWN:
            return None, 0.0
        frame: P.Message | None = None
        comp_us = 0.0
        ph = self.phase
        if ph == Phase.HELLO:  # HELLO every 100 ms until answered, nothing between (6.2)
            if now - self._hello_sent_ns >= HELLO_RETRY_NS:
                frame = self._hello(now)
            if now - self._hello_first_ns > self.cfg.connect_timeout_s * 1e9:
                self._problem(f"no HELLO_ACK from {self.cfg.port} within "
                              f"{self.cfg.connect_timeout_s:g} s; retrying every 100 ms")
        elif ph in (Phase.JOINTS, Phase.RESETTING, Phase.ENABLING):
            frame = P.Heartbeat()
            if now > self._phase_deadline:
                what = {Phase.JOINTS: "no FEEDBACK after HELLO_ACK",
                        Phase.RESETTING: "the servo did not clear its fault after RESET",
                        Phase.ENABLING: "the servo did not report ENABLED after ENABLE"}[ph]
                self._fault(Cause.HANDSHAKE_FAILED, f"{what} within the timeout")
                if ph == Phase.JOINTS:
                    self._drop("handshake timeout", retry=True)
                    return None, 0.0
        elif ph == Phase.READY:
            if self.streaming and self._pending is None:
                q, comp_us = self._next_setpoint(now, late_us)
                if self.streaming and q is not None:
                    frame = P.Setpoint(cycle=0, q=q, qd=self._qd_out)
            if frame is None:
                frame = P.Heartbeat()
        if self._pending is not None and self.phase != Phase.DOWN:
            frame, self._pending = self._pending, None
        return frame, comp_us

    def stamp(self, msg: P.Message, now: int) -> P.Message:
        """Number a SETPOINT and remember it (round trip, following error); the loop sends it.

        The cycle number counts SETPOINTs, the motion's own time base: the trajectory advances
        one period per set-point, also after an overrun (it is delayed, never skipped), so the
        servo's velocity and acceleration rules (cycle difference x period) see the speeds the
        controller commands. Numbering wall periods instead (PROTOCOL.md R14) would halve the
        apparent speed of the set-point after a skipped deadline and trip ACCEL_LIMIT.
        """
        if isinstance(msg, P.Setpoint):
            self._cycle = c = (self._cycle + 1) & 0xFFFFFFFF
            i = c % SENT_RING
            self._sent_cyc[i] = c
            self._sent_ns[i] = now
            self._sent_q[i] = msg.q
            self._prev_cmd = self.q_cmd
            self.q_cmd = msg.q
            return P.Setpoint(cycle=c, q=msg.q, qd=msg.qd)
        return msg

    def _problem(self, text: str) -> None:
        if text != self.last_problem:
            log.warning("%s", text)
            self.last_problem = text

    # ------------------------------------------------------------------ feedback

    def _take_feedback(self, now: int) -> None:
        new = self._fb_new
        if not new:
            self._no_feedback(now)
            return
        self._fb_new = []
        fb, t_arr = new[-1]
        for m, t in new:
            self._rtt(m, t)
        self.feedback_received += len(new)
        self._last_fb_ns = t_arr
        self._cycles_since_fb = 0
        self.q_meas = fb.q
        ri = fb.applied_cycle % SENT_RING
        self.q_meas_ref = self._sent_q[ri] if self._sent_cyc[ri] == fb.applied_cycle else None
        self.servo_status = fb.status
        self.servo_bad_frames = fb.bad_frames
        self.servo_missed = fb.missed
        if len(fb.q) != self.n_servo:
            self._fault(Cause.HANDSHAKE_FAILED, f"FEEDBACK carries {len(fb.q)} joints, "
                        f"expected {self.n_servo}")
            return
        st = fb.status
        faulted = bool(st & P.Status.FAULTED) or fb.fault != P.FaultCode.NONE
        ph = self.phase
        if ph == Phase.JOINTS:
            self._first_feedback(fb, faulted, now)
        elif ph == Phase.RESETTING:
            # RESET ends DISABLED: wait for a reply showing it cleared and at rest.
            if not faulted and not st & (P.Status.BRAKING | P.Status.IN_MOTION | P.Status.ENABLED):
                self._begin_enable(now)
        elif ph == Phase.ENABLING:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint, "refused ENABLE")
                self.phase = Phase.READY
            elif st & P.Status.ENABLED:
                self.phase = Phase.READY
                self.streaming = True
                self._ever_enabled = True
                self._q_hold = list(fb.q)
                self._fe_count = self._stale_count = 0
                self._fb_matched = False
                self._set_state(State.IDLE, Cause.CONNECTED if self.cause != Cause.RESET
                                else Cause.RESET)
                log.info("servo enabled; holding at %s deg", deg(fb.q))
        elif ph == Phase.READY and self.streaming:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint)
            elif not st & P.Status.ENABLED:
                self._fault(Cause.SERVO_DISABLED, "the servo stopped reporting ENABLED")
            elif self._feedback_fresh(fb):
                self._following_error(fb)

    def _feedback_fresh(self, fb: P.Feedback) -> bool:
        """The FEEDBACK answers a set-point we sent, at most the servo's miss limit periods
        before the newest one; STALE_FEEDBACKS in a row that do not fault FEEDBACK_STALE."""
        c = fb.applied_cycle
        sent = self._sent_cyc[c % SENT_RING] == c
        age = P.cycles_elapsed(self._cycle, c)
        limit = max(self.servo_miss_limit or 10, 10)
        if self.q_cmd is None or (sent and 0 <= age <= limit):
            self._stale_count = 0
            self._fb_matched = self.q_cmd is not None
            return True
        if not self._fb_matched:  # the servo has not answered a set-point of this stream yet
            return False
        self._stale_count += 1
        if self._stale_count >= STALE_FEEDBACKS:
            why = (f"{age} periods behind the newest (limit {limit}): the link is too slow "
                   f"or set-points are not applied" if sent and age > limit else
                   "which this controller never sent (a forged or corrupted frame)")
            self._fault(Cause.FEEDBACK_STALE, f"the servo reports applying set-point cycle {c}, "
                        f"{why}")
        return False

    def _no_feedback(self, now: int) -> None:
        self._cycles_since_fb += 1
        if self.phase < Phase.JOINTS:
            return
        if self.phase == Phase.READY or self.phase >= Phase.RESETTING:
            self.missed_feedback += 1
        timeout_s = self.cfg.feedback_timeout_s
        if self.servo_miss_limit:  # PROTOCOL.md 6.4: stop commanding after miss_limit periods
            timeout_s = min(timeout_s, self.servo_miss_limit * self.cfg.period_s)
        min_cycles = max(2, int(round(timeout_s / self.cfg.period_s)))
        if (now - self._last_fb_ns > timeout_s * 1e9 and self._cycles_since_fb >= min_cycles
                and self.phase == Phase.READY):
            gap = (now - self._last_fb_ns) / 1e9
            if self.fault is None or self.fault.get("cause") != Cause.FEEDBACK_TIMEOUT.name:
                self._fault(Cause.FEEDBACK_TIMEOUT,
                            f"no FEEDBACK from the servo for {gap * 1e3:.0f} ms "
                            f"({self._cycles_since_fb} periods; limit {timeout_s * 1e3:g} ms, "
                            f"the servo's miss limit)")

    def _first_feedback(self, fb: P.Feedback, faulted: bool, now: int) -> None:
        st = fb.status
        log.info("arm at %s deg", deg(fb.q))
        self.phase = Phase.READY
        self.streaming = False
        if self.fault is not None:
            # A fault is latched (e.g. the link was lost): never move until reset.
            cause = Cause.RECONNECTED if self.cause == Cause.LINK_LOST else self.cause
            self._set_state(State.FAULT, cause, force=True)
            log.info("link back; fault latched until reset")
        elif (faulted and fb.fault == P.FaultCode.COMM_TIMEOUT and not self._ever_enabled
              and not st & (P.Status.BRAKING | P.Status.IN_MOTION | P.Status.ESTOPPED)):
            # Left by the previous session going quiet (the daemon was stopped or restarted);
            # the arm is at rest. Clear it; any other fault needs a reset.
            log.info("servo reports COMM_TIMEOUT from an earlier session; clearing it")
            self.phase = Phase.RESETTING
            self._phase_deadline = now + int(RESET_TIMEOUT_S * 1e9)
            self._pending = P.Reset()
        elif faulted:
            self._servo_fault(fb.fault, fb.fault_joint, "latched in the servo at connect")
        else:
            self._begin_enable(now)

    def _begin_enable(self, now: int) -> None:
        """Send ENABLE (the servo then holds its measured position) and wait for ENABLED."""
        self.phase = Phase.ENABLING
        self._phase_deadline = now + int(self.cfg.connect_timeout_s * 1e9)
        self._pending = P.Enable()

    def _rtt(self, fb: P.Feedback, t_arr: int) -> None:
        c = fb.applied_cycle
        i = c % SENT_RING
        if self._sent_cyc[i] == c and self._sent_ns[i]:
            rtt = (t_arr - self._sent_ns[i]) / 1000.0
            if self.rtt_sink is not None:
                self.rtt_sink(rtt)
            self.last_rtt_us = rtt
            self._sent_ns[i] = 0  # count each set-point's round trip once

    def _following_error(self, fb: P.Feedback) -> None:
        i = fb.applied_cycle % SENT_RING
        if self._sent_cyc[i] != fb.applied_cycle or self._sent_q[i] is None:
            return
        worst_j, worst = -1, 0.0
        for j, (a, b) in enumerate(zip(self._sent_q[i], fb.q)):
            d = abs(a - b)
            if d > worst:
                worst, worst_j = d, j
        if worst > math.radians(self.cfg.following_error_deg):
            self._fe_count += 1
            if self._fe_count >= self.cfg.following_error_cycles:
                self._fault(Cause.FOLLOWING_ERROR,
                            f"following error on joint {worst_j + 1}: "
                            f"{math.degrees(worst):.1f} deg > {self.cfg.following_error_deg:g} deg",
                            joint=worst_j + 1)
        else:
            self._fe_count = 0

    # ------------------------------------------------------------------ motion

    def _next_setpoint(self, now: int, late_us: float) -> tuple[tuple[float, ...] | None, float]:
        """The set-point of this cycle (servo joints) and the motion's compute time (us)."""
        run = self.run
        hold = self._q_hold
        if hold is None:
            hold = self._q_hold = list(self.q_meas) if self.q_meas is not None else None
        if hold is None:
            return None, 0.0
        if run is None:
            self._qd_out = self._qd_zero
            return tuple(hold), 0.0
        rate = self.current_rate()
        n = run.n_model
        q_fb = q_ref = None
        if (self.cfg.feedback_mode == "measured" and self.q_meas is not None
                and self.q_meas_ref is not None):
            q_fb = np.asarray(self.q_meas[:n])
            q_ref = np.asarray(self.q_meas_ref[:n])
        t0 = time.perf_counter_ns()  # compute time only: not part of the state machine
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
        problem = self.check_setpoint(q_t, self._qd_out)
        if problem:
            self._fault(Cause.SETPOINT_INVALID, f"{problem} at t = {run.motion.t:.3f} s "
                        f"of run {run.run_id}; not sent")
            return tuple(hold), comp_us
        self._track_error(run)
        run.cycles += 1
        if self.row_sink is not None:
            self.row_sink(run, now, rate, q_t, self.q_meas, comp_us, late_us, self.last_rtt_us)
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
        return q_t, comp_us

    def _track_error(self, run: Run) -> None:
        rows = run.err_rows
        if not rows:
            return
        e = run.motion.controller.diag.e
        m = max(abs(float(e[i])) for i in rows)
        if m > run.err_max_m:
            run.err_max_m = m

    def check_setpoint(self, q: tuple[float, ...], qd: tuple[float, ...] | None = None) -> str | None:
        """Our own plausibility check before sending (same rules as the servo's)."""
        for j, x in enumerate(q):
            if not math.isfinite(x):
                return f"set-point of joint {j + 1} is not finite"
        lim = self.servo_limits
        last = self.q_cmd if self.q_cmd is not None else self.q_meas
        if lim is None or last is None:
            return None
        step = None
        if lim.get("qdd_max") and self.q_cmd is not None:
            prev = self._prev_cmd
            step = [0.0] * len(q) if prev is None else [a - b for a, b in zip(self.q_cmd, prev)]
        code, j = P.check_setpoint(q, last, lim["q_min"], lim["q_max"], lim["qd_max"],
                                   self.cfg.period_s, 1, qd,
                                   qdd_max=lim.get("qdd_max") if step is not None else None,
                                   last_step=step)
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
        if code == P.FaultCode.ACCEL_LIMIT:
            return (f"set-point of joint {j + 1} changes its speed faster than the servo's "
                    f"acceleration limit {math.degrees(lim['qdd_max'][j]):.0f} deg/s^2")
        return f"set-point refused by the plausibility check: {code.name} on joint {j + 1}"

    # ------------------------------------------------------------------ ramps

    def current_rate(self) -> float:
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
        cur = self.current_rate()
        n = max(1, int(round(self.cfg.stop_time_s / self.cfg.period_s)))
        self._ramp = (cur, to, self.cycles + 1, n)

    # ------------------------------------------------------------------ runs and state

    def _finish_run(self, outcome: str, cause: Cause, detail: str | None = None,
                    set_state: bool = True) -> None:
        run, self.run = self.run, None
        self._ramp = None
        self._after_ramp = None
        self.rate = 0.0
        if run is not None:
            close = getattr(run.motion, "close", None)
            if close is not None:
                close()
            self.events.append({"op": "run_finished", "serial": run.serial,
                                "run_id": run.run_id, "outcome": outcome, "cause": cause.name,
                                "detail": detail, "cycles": run.cycles,
                                "t_reached": float(run.motion.t),
                                "error_mm_max": round(run.err_max_m * 1000.0, 4)})
            log.info("run %s %s after %d cycles (t = %.3f s)", run.run_id, outcome, run.cycles,
                     run.motion.t)
        if set_state and self.state != State.FAULT:
            self._set_state(State.IDLE, cause)

    def _set_state(self, state: State, cause: Cause, force: bool = False) -> None:
        if state == self.state and cause == self.cause and not force:
            return
        prev = self.state
        self.state = state
        self.cause = cause
        if prev != state:
            log.info("state %s -> %s (%s)", prev.name, state.name, cause.name)
        self.events.append({"op": "state", "state": int(state), "cause": int(cause),
                            "fault": dict(self.fault) if self.fault else None,
                            "since": time.time()})

    def _fault(self, cause: Cause, message: str, joint: int | None = None,
               servo_code: int | None = None, hold: bool = True) -> None:
        """Latch a fault: end any motion, stop streaming (HOLD the servo), publish FAULT."""
        if self.fault is None:
            self.fault = {"code": cause.name, "cause": cause.name, "message": message,
                          "joint": joint, "servo_code": servo_code,
                          "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            self.fault_serial += 1
            log.error("FAULT: %s", message)
        if self.run is not None:
            self._finish_run("fault", cause, detail=message, set_state=False)
        if self.streaming and self.phase == Phase.READY and hold:
            self._pending = P.Hold()
        self.streaming = False
        self._ramp = None
        self._after_ramp = None
        self._set_state(State.FAULT, cause)

    # ------------------------------------------------------------------ commands

    def require_ready(self, what: str) -> tuple[float, ...]:
        if self.phase != Phase.READY or self.q_meas is None:
            raise RequestError(ErrorCode.NOT_CONNECTED,
                               f"cannot {what}: no joint feedback from the servo at "
                               f"{self.cfg.port} (state {self.state.name})")
        return self.q_meas

    def install_run(self, run: Run, cause: Cause, theta0: tuple[float, ...], now: int) -> dict:
        """Begin streaming ``run`` if still allowed (state IDLE, arm where it was checked)."""
        if self.state != State.IDLE or not self.streaming:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot start: state is {self.state.name}")
        if self.q_meas is not None:
            moved = max(abs(a - b) for a, b in zip(self.q_meas, theta0))
            if moved > math.radians(0.5):
                raise RequestError(ErrorCode.BAD_STATE, "the arm moved while the run was being "
                                   "prepared; start again")
        run.t0_ns = now
        self.run = run
        self._ramp = None
        self._after_ramp = None
        self.rate = 1.0
        self._set_state(State.MOVING, cause)
        log.info("run %s started", run.run_id)
        return {"run_id": run.run_id}

    def stop(self, cause: Cause = Cause.STOP_REQUESTED) -> dict:
        st = self.state
        if st in (State.MOVING, State.HELD):
            if st == State.HELD and self._ramp is None and self.rate == 0.0:
                self._finish_run("stopped", Cause.STOPPED if cause == Cause.STOP_REQUESTED
                                 else cause)
            else:
                self._after_ramp = "stop"
                self._start_ramp(0.0)
                self._set_state(State.STOPPING, cause)
        return {"state": self.state.name}

    def hold(self) -> dict:
        if self.state == State.HELD:
            return {"state": self.state.name}
        if self.state != State.MOVING:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot hold: state is "
                               f"{self.state.name} (nothing is moving)")
        self._after_ramp = "hold"
        self._start_ramp(0.0)
        self._set_state(State.HELD, Cause.HOLD_REQUESTED)
        return {"state": self.state.name}

    def resume(self) -> dict:
        if self.state != State.HELD:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot resume: state is "
                               f"{self.state.name} (only a held run resumes)")
        self._after_ramp = None
        self._start_ramp(1.0)
        self._set_state(State.MOVING, Cause.RESUMED)
        return {"state": self.state.name}

    def reset(self, now: int) -> dict:
        if self.state != State.FAULT:
            raise RequestError(ErrorCode.BAD_STATE, f"nothing to reset: state is "
                               f"{self.state.name}")
        if self.phase != Phase.READY:
            raise RequestError(ErrorCode.NOT_CONNECTED,
                               f"cannot reset: the link to the servo at {self.cfg.port} is "
                               f"down; waiting to reconnect")
        log.info("reset: clearing fault %s", self.fault["message"] if self.fault else "")
        self.fault = None
        self._q_hold = None
        self.q_cmd = self._prev_cmd = None
        self.streaming = False
        self.phase = Phase.RESETTING
        self._phase_deadline = now + int(RESET_TIMEOUT_S * 1e9)
        self._set_state(State.CONNECTING, Cause.RESET)
        self._pending = P.Reset()
        return {"state": self.state.name}

    def estop(self) -> dict:
        """ESTOP now (in addition to this period's frame, PROTOCOL.md 6.1) and latch a fault."""
        if self.phase < Phase.JOINTS:
            raise RequestError(ErrorCode.NOT_CONNECTED, f"cannot send ESTOP: no link to the "
                               f"servo at {self.cfg.port} (the servo's watchdog holds the arm)")
        self.estop_pending = True
        self._fault(Cause.ESTOP, "emergency stop requested (rakc estop); reset to continue",
                    hold=False)
        return {"state": self.state.name}

    # ------------------------------------------------------------------ shutdown

    def begin_shutdown(self, cause: Cause = Cause.SHUTDOWN, detail: str = "daemon stopped") -> None:
        """Stop any motion smoothly (the loop ends once :attr:`run` is None)."""
        if self.run is not None and self.state in (State.MOVING, State.HELD, State.STOPPING):
            if self.state == State.HELD and self.rate == 0.0 and self._ramp is None:
                self._finish_run("stopped", cause, detail=detail)
            elif self.state != State.STOPPING:
                self._after_ramp = "stop"
                self._start_ramp(0.0)
                self._set_state(State.STOPPING, cause)

    def end_shutdown(self) -> P.Message | None:
        """The last frame to send before the loop exits (HOLD while streaming)."""
        if self.run is not None:
            self._finish_run("stopped", Cause.SHUTDOWN, detail="stop timeout at shutdown")
        return P.Hold() if self.streaming and self.phase == Phase.READY else None
