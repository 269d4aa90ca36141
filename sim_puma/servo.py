"""Servo controller state machine of the emulated PUMA (pure: time is passed in, no I/O).

States (stable numbers, :class:`ServoState`)::

    DISABLED --ENABLE--> ENABLED --HOLD--> HOLDING --SETPOINT--> ENABLED
    ENABLED/HOLDING --fault--> FAULT         any --ESTOP--> ESTOP
    FAULT/ESTOP --RESET--> DISABLED          ENABLED/HOLDING --HELLO--> DISABLED (new session)

- ENABLE needs an accepted HELLO (else NO_HANDSHAKE) and no latched fault (else LATCHED); the
  servo switches on holding the measured angles, which the first set-point must be within one
  period's reach of.
- A SETPOINT is checked with the shared rules of :func:`protocol.check_setpoint` (joint count,
  joint limits, the step from the last accepted set-point over ``protocol.step_cycles``
  periods, the velocity feed-forward) before it is followed. A failing set-point is refused
  with a latched fault (JOINT_COUNT_MISMATCH, JOINT_LIMIT, STEP_TOO_LARGE, VELOCITY_LIMIT) and
  the arm brakes. A set-point whose cycle is not newer than the last applied one (duplicate,
  reordered) is ignored. A SETPOINT before HELLO is refused with NO_HANDSHAKE; one while
  DISABLED with NOT_ENABLED (reported once per episode, not latched).
- Watchdog: in ENABLED a period without a SETPOINT holds the last one (status HOLDING) and
  counts as missed; ``miss_limit`` consecutive missed periods latch COMM_TIMEOUT and brake.
  After HOLD there is no miss counting until the next SETPOINT, but the link itself is still
  watched: ``miss_limit`` periods without any frame at all latch COMM_TIMEOUT.
- A stuck joint is not a fault here: a real joint controller whose motor has failed reports
  the angle it measures; the controller upstream must detect the growing following error.

Faults and refusals are returned as :class:`FaultReport` lists for the shell to send as FAULT
frames. Times are seconds on any monotonic clock; angles rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from protocol import PROTOCOL_VERSION, FaultCode, Status, check_setpoint, cycles_elapsed, step_cycles
from sim_puma.config import ServoConfig
from sim_puma.model import DriveMode, ServoModel

U32 = 1 << 32
# Catch-up bound: after a longer gap in calls to advance() the tick grid is re-based.
MAX_CATCHUP_TICKS = 2000


class ServoState(IntEnum):
    """Servo controller states. Stable numbers."""

    DISABLED = 0
    ENABLED = 1
    HOLDING = 2
    FAULT = 3
    ESTOP = 4


@dataclass(frozen=True)
class FaultReport:
    """A fault or refusal to report to the controller (sent as a FAULT frame)."""

    code: int
    joint: int  # 0-based joint index, -1 for none
    detail: str


@dataclass(frozen=True)
class HelloResult:
    """Outcome of a HELLO: accepted, or refused with a FaultCode and a reason."""

    accepted: bool
    error: int
    detail: str


class ServoController:
    """The joint-level controller: state, plausibility checks, watchdog and the model.

    Args:
        cfg: servo configuration.
        now: start time (s, monotonic); the tick grid starts here.
    """

    def __init__(self, cfg: ServoConfig, now: float) -> None:
        self.cfg = cfg
        self.model = ServoModel(cfg)
        self.state = ServoState.DISABLED
        self.fault = int(FaultCode.NONE)
        self.fault_joint = -1
        self.session = False
        self.applied_cycle = 0
        self._have_cycle = False
        self._last_sp: tuple[float, ...] = tuple(cfg.start)
        self.missed_total = 0
        self._consecutive = 0  # consecutive missed set-point periods (ENABLED)
        self._t_sp = now  # last SETPOINT (or ENABLE) time, for miss counting
        self._t_frame = now  # last frame of any kind, for the link watchdog in HOLDING
        self._next_tick = now + cfg.dt
        self._told_not_enabled = False
        self._stuck_pending: list[tuple[int, float]] = []

    # --- session --------------------------------------------------------------------------
    def hello(self, version: int, n_joints: int, period_us: int, now: float) -> HelloResult:
        """Handle a HELLO; opens a new session when version, joints and period match."""
        cfg = self.cfg
        self._t_frame = now
        if version != PROTOCOL_VERSION:
            return HelloResult(False, int(FaultCode.VERSION_MISMATCH),
                               f"protocol version {version} not supported (servo speaks {PROTOCOL_VERSION})")
        if n_joints != cfg.n_joints:
            return HelloResult(False, int(FaultCode.JOINT_COUNT_MISMATCH),
                               f"controller has {n_joints} joints, servo has {cfg.n_joints}")
        if period_us != cfg.period_us:
            return HelloResult(False, int(FaultCode.PERIOD_MISMATCH),
                               f"period {period_us} us requested, servo runs {cfg.period_us} us")
        if self.state in (ServoState.ENABLED, ServoState.HOLDING):
            # A new controller never inherits a moving arm.
            self.state = ServoState.DISABLED
            self.model.brake()
        self.session = True
        self._have_cycle = False
        self._consecutive = 0
        self._told_not_enabled = False
        return HelloResult(True, int(FaultCode.NONE), "")

    # --- commands -------------------------------------------------------------------------
    def enable(self, now: float) -> list[FaultReport]:
        """ENABLE: power the drives holding the measured angles (from DISABLED)."""
        self._t_frame = now
        if not self.session:
            return [FaultReport(int(FaultCode.NO_HANDSHAKE), -1, "ENABLE refused: no session, send HELLO first")]
        if self.state in (ServoState.FAULT, ServoState.ESTOP):
            return [FaultReport(int(FaultCode.LATCHED), self.fault_joint,
                                f"ENABLE refused: {FaultCode(self.fault).name} latched, send RESET first")]
        if self.state in (ServoState.ENABLED, ServoState.HOLDING):
            return []
        self.model.track_from_here()
        self._last_sp = tuple(self.model.q)
        self._have_cycle = False
        self.state = ServoState.ENABLED
        self._consecutive = 0
        self._t_sp = now
        self._told_not_enabled = False
        return []

    def hold(self, now: float) -> None:
        """HOLD: hold the last set-point; no miss counting until the next SETPOINT."""
        self._t_frame = now
        if self.state == ServoState.ENABLED:
            self.state = ServoState.HOLDING
            self._consecutive = 0
            self.model.hold_target()

    def estop(self, now: float) -> list[FaultReport]:
        """ESTOP: brake to rest and latch ESTOP until RESET (honoured in every state)."""
        self._t_frame = now
        self.model.brake()
        if self.state == ServoState.ESTOP:
            return []
        self.state = ServoState.ESTOP
        self.fault = int(FaultCode.ESTOP)
        self.fault_joint = -1
        return [FaultReport(int(FaultCode.ESTOP), -1, "emergency stop")]

    def reset(self, now: float) -> None:
        """RESET: clear a latched fault or e-stop; the servo ends DISABLED (braking to rest)."""
        self._t_frame = now
        if self.state in (ServoState.FAULT, ServoState.ESTOP):
            self.fault = int(FaultCode.NONE)
            self.fault_joint = -1
        if self.state != ServoState.DISABLED:
            self.state = ServoState.DISABLED
            self.model.brake()
        self._told_not_enabled = False

    def heartbeat(self, now: float) -> None:
        """HEARTBEAT: feeds the link watchdog; set-point miss counting is not affected."""
        self._t_frame = now

    def setpoint(self, cycle: int, q: tuple[float, ...], qd: tuple[float, ...] | None,
                 now: float) -> list[FaultReport]:
        """Check and follow one SETPOINT (angles rad, velocities rad/s)."""
        cfg = self.cfg
        self._t_frame = now
        if not self.session:
            if self._told_not_enabled:
                return []
            self._told_not_enabled = True
            return [FaultReport(int(FaultCode.NO_HANDSHAKE), -1,
                                f"SETPOINT cycle {cycle} ignored: no session, send HELLO first")]
        if self.state not in (ServoState.ENABLED, ServoState.HOLDING):
            if self._told_not_enabled:
                return []
            self._told_not_enabled = True
            return [FaultReport(int(FaultCode.NOT_ENABLED), -1,
                                f"SETPOINT cycle {cycle} ignored: servo is {self.state.name}")]
        period = cfg.period_s
        missed_now = max(self._consecutive, math.floor((now - self._t_sp) / period - 0.5))
        if self.state == ServoState.HOLDING:
            missed_now = 0  # no miss counting while held
        if self._have_cycle:
            cycles = step_cycles(cycle, self.applied_cycle, missed_now)
            if cycles <= 0:
                return []  # stale or duplicate: ignore
        else:
            cycles = 1
        code, joint = check_setpoint(q, self._last_sp, cfg.q_min, cfg.q_max, cfg.qd_max, period, cycles, qd)
        if code != FaultCode.NONE:
            return self._latch(code, joint, self._refusal_text(code, joint, cycle, cycles, q, qd))
        self.state = ServoState.ENABLED
        self._t_sp = now
        self._consecutive = 0
        self.model.set_target(q, period)
        self._last_sp = tuple(q)
        self.applied_cycle = cycle % U32
        self._have_cycle = True
        return []

    def _refusal_text(self, code: int, j: int, cycle: int, cycles: int, q: tuple[float, ...],
                      qd: tuple[float, ...] | None) -> str:
        cfg = self.cfg
        head = f"SETPOINT cycle {cycle} refused: "
        if code == FaultCode.JOINT_LIMIT:
            return head + (f"joint {j + 1} at {math.degrees(q[j]):.3f} deg is outside "
                           f"[{math.degrees(cfg.q_min[j]):.1f}, {math.degrees(cfg.q_max[j]):.1f}] deg")
        if code == FaultCode.STEP_TOO_LARGE:
            step = abs(q[j] - self._last_sp[j])
            return head + (f"joint {j + 1} steps {math.degrees(step):.3f} deg over {cycles} cycle(s), "
                           f"reach is {math.degrees(cfg.qd_max[j] * cfg.period_s * cycles):.3f} deg "
                           f"at {math.degrees(cfg.qd_max[j]):.0f} deg/s")
        if code == FaultCode.VELOCITY_LIMIT and qd is not None:
            return head + (f"joint {j + 1} velocity {math.degrees(qd[j]):.1f} deg/s exceeds "
                           f"{math.degrees(cfg.qd_max[j]):.1f} deg/s")
        return head + f"{len(q)} joints given, servo has {cfg.n_joints}"

    def _latch(self, code: int, joint: int, detail: str) -> list[FaultReport]:
        self.state = ServoState.FAULT
        self.fault = int(code)
        self.fault_joint = joint
        self.model.brake()
        return [FaultReport(int(code), joint, detail)]

    # --- time -----------------------------------------------------------------------------
    def schedule_stuck(self, joint: int, at: float) -> None:
        """Make joint ``joint`` (0-based) stick at time ``at`` (s, same clock as ``now``)."""
        self._stuck_pending.append((joint, at))

    def next_tick(self) -> float:
        """Time (s) of the next model tick."""
        return self._next_tick

    def advance(self, now: float) -> list[FaultReport]:
        """Run the model ticks due up to ``now``, with the watchdog at each tick time."""
        reports: list[FaultReport] = []
        dt = self.cfg.dt
        n = 0
        while self._next_tick <= now:
            t = self._next_tick
            if self._stuck_pending:
                for item in list(self._stuck_pending):
                    if t >= item[1]:
                        self.model.stick(item[0])
                        self._stuck_pending.remove(item)
            self.model.step()
            if self.state == ServoState.ENABLED or self.state == ServoState.HOLDING:
                reports.extend(self._watchdog(t))
            self._next_tick += dt
            n += 1
            if n >= MAX_CATCHUP_TICKS:
                self._next_tick = now + dt
                break
        return reports

    def _watchdog(self, t: float) -> list[FaultReport]:
        period = self.cfg.period_s
        limit = self.cfg.miss_limit
        if self.state == ServoState.HOLDING:
            silent = math.floor((t - self._t_frame) / period - 0.5)
            if silent >= limit:
                return self._latch(FaultCode.COMM_TIMEOUT, -1,
                                   f"no frame for {silent} periods while holding (limit {limit})")
            return []
        missed = math.floor((t - self._t_sp) / period - 0.5)
        if missed > self._consecutive:
            self.missed_total += missed - self._consecutive
            self._consecutive = missed
            if missed >= limit:
                return self._latch(FaultCode.COMM_TIMEOUT, -1,
                                   f"{missed} consecutive set-point periods missed (limit {limit})")
        return []

    def brake(self) -> None:
        """Disable and brake to rest (used on SIGTERM); no fault is latched."""
        if self.state in (ServoState.ENABLED, ServoState.HOLDING):
            self.state = ServoState.DISABLED
        self.model.brake()

    # --- reporting ------------------------------------------------------------------------
    def status(self) -> int:
        """Status bits (protocol Status flags) of the present state."""
        s = 0
        st = self.state
        if self.session:
            s |= Status.CONFIGURED
        if st == ServoState.ENABLED:
            s |= Status.ENABLED
            if self._consecutive > 0:
                s |= Status.HOLDING
        elif st == ServoState.HOLDING:
            s |= Status.ENABLED | Status.HOLDING
        elif st == ServoState.FAULT:
            s |= Status.FAULTED
        elif st == ServoState.ESTOP:
            s |= Status.ESTOPPED
        moving = self.model.in_motion()
        if moving:
            s |= Status.IN_MOTION
            if self.model.mode == DriveMode.BRAKE:
                s |= Status.BRAKING
        return int(s)


__all__ = ["FaultReport", "HelloResult", "ServoController", "ServoState", "cycles_elapsed"]
