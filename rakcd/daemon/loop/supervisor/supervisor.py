"""The arm's supervisor: states, faults and the motion, one step a cycle.

Pure: no clock, no I/O. The real-time loop (:mod:`rakcd.daemon.loop.loop`) calls, each period,
:meth:`Supervisor.on_message` for every decoded frame (with its arrival time), then
:meth:`Supervisor.cycle` with the deadline's time, which returns the one frame to send this
period (or None) and the motion's compute time; :meth:`Supervisor.stamp` numbers the frame the
loop writes. Commands from the service arrive as calls (:meth:`install_run`, :meth:`stop`,
:meth:`hold`, :meth:`resume`, :meth:`reset`, :meth:`estop`, :meth:`begin_shutdown`); each raises
RequestError with a sentence when refused. What clients must learn (state changes, handshake
results, runs finished, joints absorbed) is appended to :attr:`Supervisor.events`, as the
messages of :mod:`rakcd.ipc.messages` the loop sends the service. Link I/O is
requested through :attr:`Supervisor.drop_request` and answered by :meth:`link_opened` /
:meth:`link_lost`.

The supervisor holds one collaborator per concept, each owning its state: the link handshake
(:class:`~.handshake.Handshake`: phases and their timers), the set-points sent
(:class:`~.sent.SentRecord`), the feedback checks (:class:`~.checks.FeedbackChecks`: silence,
age, following error), the rate and its ramps (:class:`~.ramp.RateRamp`) and the stuck-joint
policy (:class:`~.stuck.StuckJointPolicy`). It keeps what ties them together: the published
state and cause, the latched fault, the run and the held joints. The service's requests are
methods here: each is a transition of that state, so they are the supervisor's API rather than
an object of their own (which would have to reach into it). At about 600 lines and 40 methods
it is still one concept, the arm's state machine: every transition, the cycle's and the
requests', acts on that one state; what can stand alone is in the collaborators.

Joint vectors ``q_*`` are servo joints (rad). A job may drive fewer model joints than the
servo has; the rest are held where they were.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable

import numpy as np

import protocol as P

from rakcd.daemon.loop.supervisor.arm import ARRIVE_TOLERANCE_RAD, SETTLE_TIMEOUT_NS, Run, fault_name
from rakcd.daemon.loop.supervisor.braking import brake_step, needs_brake
from rakcd.daemon.loop.supervisor.checks import FeedbackChecks, setpoint_problem
from rakcd.daemon.loop.supervisor.closing import SessionClose
from rakcd.daemon.loop.supervisor.handshake import Handshake, compare_limits, servo_limits
from rakcd.daemon.loop.supervisor.ramp import RateRamp
from rakcd.daemon.loop.supervisor.sent import SentRecord
from rakcd.daemon.loop.supervisor.stuck import StuckJointPolicy, absorbed_detail
from rakcd.ipc.codes import Cause, ErrorCode, Phase, RequestError, State, deg
from rakcd.ipc.messages import LoopSettings, Message, RunFinished, ServoLinked, StateChanged

log = logging.getLogger("rakcd")

#: a run is refused when the arm moved more than this since it was prepared (rad)
MOVED_LIMIT_RAD = math.radians(0.5)
#: a following error this soon (ns) after the servo reported missed periods names them
SERVO_MISSED_RECENT_NS = 500_000_000
#: faults of rakcd's own stream: a moving arm is braked to rest by the set-points, then held
CONTROLLED_STOP_CAUSES = frozenset({Cause.SETPOINT_INVALID, Cause.CONTROLLER_ERROR,
                                    Cause.FOLLOWING_ERROR})


class Supervisor:
    """One arm's state machine, with the loop's settings ``cfg``."""

    def __init__(self, cfg: LoopSettings, robot: Any, n_servo: int,
                 row_sink: Callable[..., None] | None = None) -> None:
        self.cfg = cfg
        self.robot = robot
        self.n_servo = n_servo
        self.row_sink = row_sink  # called with (run, now, rate, q, q_meas, comp_us, late_us, rtt)
        self.rtt_sink: Callable[[float], None] | None = None
        self.handshake = Handshake(n_servo, int(round(cfg.period_s * 1e6)), cfg.connect_timeout_s)
        self.sent = SentRecord()
        self.checks = FeedbackChecks(math.radians(cfg.following_error_deg),
                                     cfg.following_error_cycles, cfg.feedback_timeout_s,
                                     cfg.period_s)
        self.ramp = RateRamp(int(round(cfg.stop_time_s / cfg.period_s)))
        self.stuck = StuckJointPolicy(cfg.absorb_stuck_joint)
        self.closing = SessionClose()
        self.events: list[Message] = []
        self.drop_request: tuple[str, bool] | None = None  # (why, retry): close the port
        self.estop_pending = False  # the loop sends ESTOP at once, besides the period's frame
        self.state = State.DISCONNECTED
        self.cause = Cause.STARTUP
        self.fault: dict[str, Any] | None = None
        self.fault_serial = 0
        self.streaming = False
        self.run: Run | None = None
        self.cycles = 0
        self.q_meas: tuple[float, ...] | None = None
        self.q_meas_ref: tuple[float, ...] | None = None  # the set-point the newest FEEDBACK answers
        self.servo_status = 0
        self.servo_limits: dict[str, list[float] | None] | None = None
        self.servo_miss_limit = 0
        self.servo_bad_frames = self.servo_missed = 0
        self.feedback_received = self.missed_feedback = 0
        self.last_rtt_us: float | None = None
        self.last_problem = ""
        self._pending: P.Message | None = None  # a frame that replaces this period's one
        self._fb_new: list[tuple[P.Feedback, int]] = []
        self._q_hold: list[float] | None = None
        self._ever_enabled = False
        self._qd_zero = (0.0,) * n_servo if cfg.with_velocity else None
        self._qd_out = self._qd_zero
        #: the largest set-point acceleration over the joint's limit since start (1.0: at it)
        self.accel_ratio_max = 0.0
        self._accel_inv: tuple[object, list[float]] | None = None  # (servo limits, 1 / (qdd T^2))
        self._tail_v: list[float] | None = None  # rad per period: braking after a motion at speed
        #: the speed override: the share of its own speed a run moves at (the rate it ramps to)
        self.speed = 1.0
        self._servo_missed_recent: tuple[int, int] = (0, 0)   # (periods, when: ns) the servo last missed

    # ================================================================== what it shows

    @property
    def phase(self) -> Phase:
        """Where the link handshake is."""
        return self.handshake.phase

    @property
    def q_cmd(self) -> tuple[float, ...] | None:
        """The newest set-point sent (rad)."""
        return self.sent.last

    @property
    def periods_since_feedback(self) -> int:
        return self.checks.periods_since_feedback

    def current_rate(self) -> float:
        """The trajectory's time scale now (1 moving, 0 at rest, between on a ramp)."""
        return self.ramp.now(self.cycles)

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

    def _servo_fault(self, code: int, joint: int, detail: str = "") -> None:
        where = f" on joint {joint + 1}" if joint is not None and joint >= 0 else ""
        extra = f": {detail}" if detail else ""
        # HOLD in the same period even so (PROTOCOL.md: a faulted servo ignores it; a servo
        # that reported the fault but still follows set-points stops following ours)
        self.latch_fault(Cause.SERVO_FAULT, f"servo fault {fault_name(code)}{where}{extra}",
                         joint=joint + 1 if joint is not None and joint >= 0 else None,
                         servo_code=int(code))

    # ================================================================== the link

    def link_opened(self, now: int) -> P.Message:
        """The port is open: the HELLO to send (the loop sends it now)."""
        self._fb_new.clear()
        if self.fault is None:
            self._set_state(State.CONNECTING, Cause.PORT_OPENED)
        return self.handshake.open(now)

    def link_down(self) -> None:
        """The port was closed (by request or lost): forget the link's state."""
        self.handshake.down()
        self.closing.link_gone()
        self.streaming = False
        self._pending = None
        self._fb_new.clear()

    def link_lost(self, text: str) -> None:
        """The port vanished: stop streaming and latch a fault if the handshake had succeeded."""
        was_up = self.phase >= Phase.JOINTS
        self.link_down()
        if was_up:
            self.latch_fault(Cause.LINK_LOST, f"lost the link to the servo: {text}")
        elif self.fault is None:
            self._set_state(State.DISCONNECTED, Cause.LINK_LOST)

    def open_failed(self, cause: Cause) -> None:
        """The port could not be opened (``cause`` says why); the loop retries."""
        if self.fault is None and (self.state != State.DISCONNECTED or self.cause != cause):
            self._set_state(State.DISCONNECTED, cause)

    def tick(self) -> None:
        """A period while the port is down: the period count goes on."""
        self.cycles += 1

    def _drop(self, why: str, retry: bool = True) -> None:
        self.drop_request = (why, retry)
        self.link_down()

    def _on_hello_ack(self, ack: P.HelloAck, now: int) -> None:
        if self.phase != Phase.HELLO:
            return
        problem = self.handshake.refusal(ack, self.robot.name)
        if problem:
            log.error("handshake failed: %s", problem)
            self.latch_fault(Cause.HANDSHAKE_FAILED, problem)
            self._drop(problem)
            return
        self.servo_limits = servo_limits(ack)
        self.servo_miss_limit = ack.miss_limit
        log.info("handshake with %r: %d joints, period %d us, miss limit %d",
                 ack.identity, ack.n_joints, ack.period_us, ack.miss_limit)
        self.events.append(ServoLinked(identity=ack.identity, limits=self.servo_limits,
                                       miss_limit=ack.miss_limit))
        compare_limits(ack, self.robot)
        self.handshake.acknowledged(now)
        self.checks.arrived(now)

    def _first_feedback(self, fb: P.Feedback, faulted: bool, now: int) -> None:
        st = fb.status
        log.info("arm at %s deg", deg(fb.q))
        self.handshake.ready()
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
            self._pending = self.handshake.reset(now)
        elif faulted:
            self._servo_fault(fb.fault, fb.fault_joint, "latched in the servo at connect")
        else:
            self._pending = self.handshake.enable(now)

    # ================================================================== one cycle

    def cycle(self, now: int, late_us: float) -> tuple[P.Message | None, float]:
        """This period's frame (or None) and the motion's compute time (us)."""
        self.cycles += 1
        if self.phase == Phase.DOWN:
            return None, 0.0
        self._take_feedback(now)
        if self.phase == Phase.DOWN:
            return None, 0.0
        if self.closing.step is not None:  # the goodbye: one frame a period, then none
            pending, self._pending = self._pending, None
            if self.closing.done:
                return None, 0.0
            if isinstance(pending, P.Hold):  # the end of a stream that ran out of time
                return pending, 0.0
            return self.closing.frame(now, self.servo_status, self.feedback_received), 0.0
        frame: P.Message | None = None
        comp_us = 0.0
        hs = self.handshake
        ph = hs.phase
        if ph == Phase.HELLO:  # HELLO every 100 ms until answered, nothing between (6.2)
            if hs.hello_due(now):
                frame = hs.hello(now)
            if hs.unanswered(now):
                self._problem(f"no HELLO_ACK from {self.cfg.port} within "
                              f"{self.cfg.connect_timeout_s:g} s; retrying every 100 ms")
        elif ph in (Phase.JOINTS, Phase.RESETTING, Phase.ENABLING):
            frame = P.Heartbeat()
            what = hs.timed_out(now)
            if what is not None:
                self.latch_fault(Cause.HANDSHAKE_FAILED, f"{what} within the timeout")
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
            self._measure_accel(msg.q)
            return P.Setpoint(cycle=self.sent.record(msg.q, now), q=msg.q, qd=msg.qd)
        return msg

    def _measure_accel(self, q: tuple[float, ...]) -> None:
        """The set-point's acceleration (second difference over the period) over each joint's
        limit, the largest of the joints: into :attr:`accel_ratio_max` and the run's."""
        last, prev = self.sent.last, self.sent.before_last
        if last is None or prev is None:
            return
        if self._accel_inv is None or self._accel_inv[0] is not self.servo_limits:
            t2 = self.cfg.period_s ** 2
            self._accel_inv = (self.servo_limits, [1.0 / (a * t2) if a > 0 else 0.0 for a in self._qdd_max()])
        r = max(abs(a - 2.0 * b + c) * k for a, b, c, k in zip(q, last, prev, self._accel_inv[1]))
        if r > self.accel_ratio_max:
            self.accel_ratio_max = r
        run = self.run
        if run is not None and r > run.accel_ratio_max:
            run.accel_ratio_max = r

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
            rtt = self.sent.round_trip_us(m.applied_cycle, t)
            if rtt is not None:
                if self.rtt_sink is not None:
                    self.rtt_sink(rtt)
                self.last_rtt_us = rtt
        self.feedback_received += len(new)
        self.checks.arrived(t_arr)
        self.q_meas = fb.q
        self.q_meas_ref = self.sent.q_of(fb.applied_cycle)
        self.servo_status = fb.status
        self.servo_bad_frames = fb.bad_frames
        if self.feedback_received > len(new) and (fb.missed - self.servo_missed) & 0xFFFFFFFF:
            # the servo counted periods without the frame it expected (its watchdog, 6.4)
            self._servo_missed_recent = ((fb.missed - self.servo_missed) & 0xFFFFFFFF, t_arr)
        self.servo_missed = fb.missed
        if len(fb.q) != self.n_servo:
            self.latch_fault(Cause.HANDSHAKE_FAILED, f"FEEDBACK carries {len(fb.q)} joints, "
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
                self._pending = self.handshake.enable(now)
        elif ph == Phase.ENABLING:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint, "refused ENABLE")
                self.handshake.ready()
            elif st & P.Status.ENABLED:
                self.handshake.ready()
                self.streaming = True
                self._ever_enabled = True
                self._q_hold = list(fb.q)
                self.checks.restart()
                self._set_state(State.IDLE, Cause.CONNECTED if self.cause != Cause.RESET
                                else Cause.RESET)
                log.info("servo enabled; holding at %s deg", deg(fb.q))
        elif ph == Phase.READY and self.streaming:
            if faulted:
                self._servo_fault(fb.fault, fb.fault_joint)
            elif not st & P.Status.ENABLED:
                self.latch_fault(Cause.SERVO_DISABLED, "the servo stopped reporting ENABLED")
            else:
                fresh, stale = self.checks.fresh(fb, self.sent, self.servo_miss_limit)
                if stale is not None:
                    self.latch_fault(Cause.FEEDBACK_STALE, stale)
                if fresh:
                    self._following_error(fb)

    def _no_feedback(self, now: int) -> None:
        self.checks.silent_period()
        ph = self.phase
        if ph < Phase.JOINTS:
            return
        if ph == Phase.READY or ph >= Phase.RESETTING:
            self.missed_feedback += 1
        if ph == Phase.READY:
            why = self.checks.timed_out(now, self.servo_miss_limit)
            if why is not None and (self.fault is None
                                    or self.fault.get("cause") != Cause.FEEDBACK_TIMEOUT.name):
                self.latch_fault(Cause.FEEDBACK_TIMEOUT, why)

    def _following_error(self, fb: P.Feedback) -> None:
        ex = self.checks.following_error(fb, self.sent, self._tolerated)
        if ex is None:
            return
        self.stuck.window(ex.joint, ex.q_meas, ex.first)
        if not ex.persistent:
            return
        event = self.stuck.absorb(self.run, ex.joint, ex.q_meas, ex.deviation)
        if event is not None:
            self.events.append(event)
            self.checks.forgive()
            return
        missed, when = self._servo_missed_recent
        why = ""
        if missed and self.checks.last_arrival - when < SERVO_MISSED_RECENT_NS:
            # the servo (or the line, or the host) stalled: it says so in its missed count
            why = (f"; the servo had just missed {missed} period{'s' if missed > 1 else ''} "
                   f"(a stall of the servo, the line or the host)")
        self.latch_fault(Cause.FOLLOWING_ERROR,
                         f"following error on joint {ex.joint + 1}: "
                         f"{math.degrees(ex.deviation):.1f} deg > "
                         f"{self.cfg.following_error_deg:g} deg{why}", joint=ex.joint + 1)

    def _tolerated(self, j: int, dev: float) -> bool:
        """An absorbed joint on its ramp, within its margin: left out of the following error."""
        return self.stuck.on_ramp_ok(self.run, j, dev) is True

    # ------------------------------------------------------------------ motion

    def _next_setpoint(self, now: int, late_us: float) -> tuple[tuple[float, ...] | None, float]:
        """The set-point of this cycle (servo joints) and the motion's compute time (us)."""
        run = self.run
        hold = self._q_hold
        if hold is None:
            hold = self._q_hold = list(self.q_meas) if self.q_meas is not None else None
        if hold is None:
            return None, 0.0
        if run is None or run.settle_since:
            self._qd_out = self._qd_zero
            if self._tail_v is not None:
                at_rest = brake_step(self._tail_v, hold, self._qdd_max(), self.cfg.period_s)
                if at_rest:
                    self._tail_v = None
                problem = self._setpoint_problem(tuple(hold))
                if problem:
                    self._tail_v = None
                    self.latch_fault(Cause.SETPOINT_INVALID, f"{problem} while braking to rest "
                                     f"after a motion; not sent")
                    self._hold_servo()
                    return None, 0.0
                if at_rest and self.state == State.FAULT:  # the controlled stop is done: HOLD
                    self._hold_servo()
            elif run is not None:
                self._settle(run, now)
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
            self.latch_fault(Cause.CONTROLLER_ERROR, f"the controller failed at t = "
                             f"{run.motion.t:.3f} s: {exc}")
            return self._after_own_fault(now, late_us)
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
        problem = self._setpoint_problem(q_t, self._qd_out)
        if problem:
            self.latch_fault(Cause.SETPOINT_INVALID, f"{problem} at t = {run.motion.t:.3f} s "
                             f"of run {run.run_id}; not sent")
            return self._after_own_fault(now, late_us)
        self._track_error(run)
        run.cycles += 1
        if self.row_sink is not None:
            self.row_sink(run, now, rate, q_t, self.q_meas, comp_us, late_us, self.last_rtt_us)
        self.ramp.applied(rate, self.cycles)
        if run.motion.done:
            self._q_hold = q
            run.settle_since = now  # completed once the arm has arrived (_settle)
            self._brake_from(q_t)   # a trajectory that ends at speed brakes first
        else:
            what = self.ramp.take_after()
            if what is not None:
                self._q_hold = q
                if what == "stop":
                    self._brake_from(q_t)
                    self._finish_run("stopped", Cause.STOPPED)
        return q_t, comp_us

    def _brake_from(self, q: tuple[float, ...]) -> None:
        """The motion's last set-point ``q``: if stopping there in one period would pass a
        joint's acceleration bound, brake to rest along the joints' last velocity first."""
        if self.q_cmd is not None:
            v = [a - b for a, b in zip(q, self.q_cmd)]
            if needs_brake(v, self._qdd_max(), self.cfg.period_s):
                self._tail_v = v

    @property
    def braking(self) -> bool:
        """The set-point is braking to rest after a motion that ended at speed."""
        return self._tail_v is not None

    def _setpoint_problem(self, q: tuple[float, ...], qd: tuple[float, ...] | None = None) -> str | None:
        return setpoint_problem(q, qd, self.sent, self.q_meas, self.servo_limits, self.cfg.period_s)

    def _qdd_max(self) -> list[float]:
        """The acceleration limits that apply (rad/s^2): the servo's, else the model's."""
        return (self.servo_limits or {}).get("qdd_max") or list(self.robot.qdd_max)

    def _settle(self, run: Run, now: int) -> None:
        """After the last set-point: ``completed`` when every joint has arrived within
        ARRIVE_TOLERANCE_RAD, a NOT_ARRIVED fault when it has not within SETTLE_TIMEOUT_NS."""
        hold, q = self._q_hold, self.q_meas
        if hold is None or q is None:
            return
        worst_j, worst = max(enumerate(abs(a - b) for a, b in zip(q, hold)), key=lambda x: x[1])
        if worst <= ARRIVE_TOLERANCE_RAD:
            self._finish_run("completed", Cause.MOTION_DONE)
        elif now - run.settle_since > SETTLE_TIMEOUT_NS:
            self.latch_fault(Cause.NOT_ARRIVED, f"joint {worst_j + 1} is "
                             f"{math.degrees(worst):.2f} deg from its last set-point "
                             f"{SETTLE_TIMEOUT_NS / 1e9:g} s after the motion ended (tolerance "
                             f"{math.degrees(ARRIVE_TOLERANCE_RAD):g} deg)", joint=worst_j + 1)

    @staticmethod
    def _track_error(run: Run) -> None:
        rows = run.err_rows
        if not rows:
            return
        e = run.motion.controller.diag.e
        m = max(abs(float(e[i])) for i in rows)
        if m > run.err_max_m:
            run.err_max_m = m

    # ------------------------------------------------------------------ runs, state, faults

    def _finish_run(self, outcome: str, cause: Cause, detail: str | None = None,
                    set_state: bool = True) -> None:
        run, self.run = self.run, None
        self.ramp.set(0.0)
        if run is not None:
            absorbed = absorbed_detail(run)
            if absorbed:
                detail = f"{detail}; {absorbed}" if detail else absorbed
            close = getattr(run.motion, "close", None)
            if close is not None:
                close()
            self.events.append(RunFinished(serial=run.serial, run_id=run.run_id, outcome=outcome,
                                           cause=cause.name, detail=detail, cycles=run.cycles,
                                           t_reached=float(run.motion.t),
                                           error_mm_max=round(run.err_max_m * 1000.0, 4),
                                           accel_ratio_max=round(run.accel_ratio_max, 4)))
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
        self.events.append(StateChanged(state=state, cause=cause,
                                        fault=dict(self.fault) if self.fault else None,
                                        since=time.time()))

    def latch_fault(self, cause: Cause, message: str, joint: int | None = None,
                    servo_code: int | None = None, hold: bool = True) -> None:
        """Latch a fault: end any motion, publish FAULT, and stop the arm.

        A fault of rakcd's own stream (:data:`CONTROLLED_STOP_CAUSES`) while the joints move is a
        category-1 stop (IEC 60204-1): the set-point brakes every joint to rest along its last
        velocity within the acceleration bound (the braking tail, each step checked), then the
        servo is held. Any other fault (the servo's, the link's), or one at rest: HOLD at once,
        the servo brakes."""
        own = cause in CONTROLLED_STOP_CAUSES
        if not own:
            self._tail_v = None
        if self.fault is None:
            self.fault = {"code": cause.name, "cause": cause.name, "message": message,
                          "joint": joint, "servo_code": servo_code,
                          "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            self.fault_serial += 1
            log.error("FAULT: %s", message)
        if self.run is not None:
            self._finish_run("fault", cause, detail=message, set_state=False)
        self.ramp.cancel()
        if own and self.streaming and self.phase == Phase.READY and hold and self.q_cmd is not None:
            if self._tail_v is None:
                self._q_hold = list(self.q_cmd)
                last, prev = self.sent.last, self.sent.before_last
                if prev is not None:
                    v = [a - b for a, b in zip(last, prev)]
                    if needs_brake(v, self._qdd_max(), self.cfg.period_s):
                        self._tail_v = v
                        log.warning("controlled stop: braking every joint to rest, then HOLD")
            if self._tail_v is not None:
                self._set_state(State.FAULT, cause)
                return
        if self.streaming and self.phase == Phase.READY and hold:
            self._pending = P.Hold()
        self.streaming = False
        self._set_state(State.FAULT, cause)

    def _hold_servo(self) -> None:
        """End the stream: HOLD the servo (instead of this period's frame)."""
        if self.streaming and self.phase == Phase.READY:
            self._pending = P.Hold()
        self.streaming = False

    def _after_own_fault(self, now: int, late_us: float) -> tuple[tuple[float, ...] | None, float]:
        """This period's set-point after a fault of the motion: the controlled stop's first
        braking step, or none (HOLD)."""
        if self.streaming:
            return self._next_setpoint(now, late_us)
        return None, 0.0

    # ================================================================== the service's requests

    def require_ready(self, what: str) -> tuple[float, ...]:
        """The measured joints, or RequestError NOT_CONNECTED when the handshake is not done."""
        if self.phase != Phase.READY or self.q_meas is None:
            raise RequestError(ErrorCode.NOT_CONNECTED,
                               f"cannot {what}: no joint feedback from the servo at "
                               f"{self.cfg.port} (state {self.state.name})")
        return self.q_meas

    def require_idle(self, what: str) -> None:
        """RequestError BAD_STATE unless IDLE and streaming (a run may start)."""
        if self.state != State.IDLE or not self.streaming:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot {what}: state is {self.state.name}")

    def install_run(self, run: Run, cause: Cause, theta0: tuple[float, ...], now: int) -> dict:
        """Begin streaming ``run`` if still allowed (state IDLE, arm where it was checked)."""
        self.require_idle("start")
        if self._tail_v is not None:
            raise RequestError(ErrorCode.BAD_STATE, "the arm is still braking to rest after the "
                               "last motion; start again")
        if self.q_meas is not None:
            moved = max(abs(a - b) for a, b in zip(self.q_meas, theta0))
            if moved > MOVED_LIMIT_RAD:
                raise RequestError(ErrorCode.BAD_STATE, "the arm moved while the run was being "
                                   "prepared; start again")
        shaper = getattr(run.motion, "shaper", None)
        if shaper is not None:  # the servo's declared limits, where lower than the model's
            lim = self.servo_limits or {}
            n = run.n_model
            shaper.restrict(np.asarray(self._qdd_max()[:n], float), self.cfg.period_s,
                            resolution=P.ACCEL_LSB_RAD_S2,
                            q_min=None if lim.get("q_min") is None else np.asarray(lim["q_min"][:n], float),
                            q_max=None if lim.get("q_max") is None else np.asarray(lim["q_max"][:n], float))
        run.t0_ns = now
        self.run = run
        self.ramp.set(self._full(run))
        self._set_state(State.MOVING, cause)
        log.info("run %s started", run.run_id)
        return {"run_id": run.run_id}

    def stop(self, cause: Cause = Cause.STOP_REQUESTED) -> dict:
        st = self.state
        if st in (State.MOVING, State.HELD):
            if st == State.HELD and self.ramp.at_rest:
                self._finish_run("stopped", Cause.STOPPED if cause == Cause.STOP_REQUESTED
                                 else cause)
            else:
                self.ramp.start(0.0, self.cycles, then="stop")
                self._set_state(State.STOPPING, cause)
        return {"state": self.state.name}

    def hold(self) -> dict:
        if self.state == State.HELD:
            return {"state": self.state.name}
        if self.state != State.MOVING:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot hold: state is "
                               f"{self.state.name} (nothing is moving)")
        self.ramp.start(0.0, self.cycles, then="hold")
        self._set_state(State.HELD, Cause.HOLD_REQUESTED)
        return {"state": self.state.name}

    def resume(self) -> dict:
        if self.state != State.HELD:
            raise RequestError(ErrorCode.BAD_STATE, f"cannot resume: state is "
                               f"{self.state.name} (only a held run resumes)")
        self.ramp.start(self._full(self.run), self.cycles)
        self._set_state(State.MOVING, Cause.RESUMED)
        return {"state": self.state.name}

    def set_speed(self, speed: float) -> dict:
        """The speed override (0 < ``speed`` <= 1) of jobs: a moving job ramps to it over
        stop_time_s; every later job and resume moves at it (a movej or live run at its own). The set-points stay within the acceleration
        bound (a slower trajectory time is a gentler stream)."""
        if not 0.0 < speed <= 1.0:
            raise RequestError(ErrorCode.BAD_REQUEST, f"speed must be in (0, 1], got {speed:g}")
        self.speed = float(speed)
        if self.state == State.MOVING and self.run is not None and self.run.kind == "job":
            self.ramp.start(self.speed, self.cycles)
        return {"speed_pct": round(self.speed * 100.0, 3), "state": self.state.name}

    def _full(self, run: Run | None) -> float:
        """The rate a run moves at: a job's the speed override, other runs' (movej, live) 1."""
        return self.speed if run is not None and run.kind == "job" else 1.0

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
        self._tail_v = None
        self.sent.forget_last()
        self.streaming = False
        self._pending = self.handshake.reset(now)
        self._set_state(State.CONNECTING, Cause.RESET)
        return {"state": self.state.name}

    def estop(self) -> dict:
        """ESTOP now (in addition to this period's frame, PROTOCOL.md 6.1) and latch a fault."""
        if self.phase < Phase.JOINTS:
            raise RequestError(ErrorCode.NOT_CONNECTED, f"cannot send ESTOP: no link to the "
                               f"servo at {self.cfg.port} (the servo's watchdog holds the arm)")
        self.estop_pending = True
        self.latch_fault(Cause.ESTOP, "emergency stop requested (rakc estop); reset to continue",
                         hold=False)
        return {"state": self.state.name}

    def begin_shutdown(self, cause: Cause = Cause.SHUTDOWN, detail: str = "daemon stopped") -> None:
        """Stop any motion smoothly; then :meth:`close_session` (the loop ends once
        :attr:`session_closed`)."""
        if self.run is not None and self.state in (State.MOVING, State.HELD, State.STOPPING):
            if self.state == State.HELD and self.ramp.at_rest:
                self._finish_run("stopped", cause, detail=detail)
            elif self.state != State.STOPPING:
                self.ramp.start(0.0, self.cycles, then="stop")
                self._set_state(State.STOPPING, cause)

    def end_motion(self) -> None:
        """The shutdown's stop ramp ran out of time: end the run and HOLD the servo now."""
        self._tail_v = None
        if self.run is not None:
            self._finish_run("stopped", Cause.SHUTDOWN, detail="stop timeout at shutdown")
        self._hold_servo()

    def close_session(self, now: int) -> None:
        """Begin the goodbye (PROTOCOL.md 6.6): from the next period, HOLD, RESET once at rest,
        then nothing once the servo is disabled. Call once the motion is at rest."""
        if self.closing.step is not None:
            return
        streaming = self.streaming and self.phase == Phase.READY and self._pending is None
        self.closing.begin(now, self.servo_status if self.phase >= Phase.JOINTS else 0,
                           streaming=streaming, enabling=self.phase == Phase.ENABLING,
                           feedbacks=self.feedback_received)
        if streaming:
            self.streaming = False  # the goodbye's HOLD ends the stream

    @property
    def session_closed(self) -> bool:
        """The goodbye is done: the servo is disabled (or needed none); send nothing more."""
        return self.closing.done
