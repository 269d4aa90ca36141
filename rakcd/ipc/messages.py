"""The typed messages between the daemon's processes, declared once.

Three channels, each a ``SOCK_SEQPACKET`` pair between processes of this program, one pickled
message per packet (:mod:`rakcd.ipc.channel`); every receiver dispatches on the message's class:

- **service <-> loop**, the command channel. The service sends :class:`Init` first, then its
  requests: :class:`StartJob` (with the samples' memfd), :class:`MoveJ`, :class:`LiveStart`,
  :class:`Stop`, :class:`Hold`, :class:`Resume`, :class:`Reset`, :class:`Estop`,
  :class:`ResetStats`, :class:`Shutdown`, each answered by a :class:`Reply` with its ``id``, and
  :class:`LiveCmd`, not answered. The loop's events: :class:`LoopUp`, :class:`Log`,
  :class:`StateChanged`, :class:`ServoLinked`, :class:`RunFinished`, :class:`JointAbsorbed`.
- **gate <-> loop**, the priority channel: :class:`Stop`, :class:`Hold`, :class:`Estop` from the
  gate (:data:`PRIORITY_REQUESTS`), a :class:`Reply` from the loop.
- **gate <-> service**: :class:`GateUp`, :class:`GateStats` and :class:`HandOver` (with a client
  connection) from the gate; :class:`LoopChannel` (with the gate's end of a new priority pair)
  from the service.

What crosses with a run is typed here too: the loop's settings (:class:`LoopSettings`) and the
compiled runs, :class:`JobPlan` and :class:`LivePlan`. Units are SI (rad, s, m) unless the name
says otherwise (``_deg``, ``_mm``, ``_ns``, ``_us``). Run-time imports: the standard library and
:mod:`rakcd.ipc.codes`; the core's types are imported for annotations only, so neither the
gate (no numpy) nor the real-time process loads anything more for these messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rakcd.ipc.codes import Cause, ErrorCode, RequestError, State

if TYPE_CHECKING:  # annotations only: nothing here is loaded at run time
    import numpy as np

    from rakcd.core.controller.params import ControllerParams
    from rakcd.core.criteria.base import Criterion
    from rakcd.core.motion.live import LiveLimits
    from rakcd.core.posture import Posture
    from rakcd.core.robots.base import Robot


# ================================================================== what a run carries


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """The daemon's settings the real-time loop uses (docs/CONFIG.md has each one's meaning)."""

    port: str                    # the servo's serial port: a device path (tty, pty) or a pyserial URL
    baud: int                    # bit/s
    period_s: float              # the control period, s
    spin_us: float               # the loop spins this long before each deadline, us
    connect_timeout_s: float     # each handshake step, s
    reconnect_interval_s: float  # between attempts to open the port, s
    feedback_timeout_s: float    # no FEEDBACK this long while streaming: FEEDBACK_TIMEOUT, s
    following_error_deg: float   # |commanded - measured| threshold, deg
    following_error_cycles: int  # ... for this many FEEDBACKs in a row
    absorb_stuck_joint: bool     # absorb a stuck joint instead of faulting FOLLOWING_ERROR
    stop_time_s: float           # the stop / hold ramp, s
    feedback_mode: str           # "commanded" | "measured"
    with_velocity: bool          # SETPOINT carries the joint velocity feed-forward
    loop_backend: str            # "numpy" | "compiled"
    sched_fifo: bool             # run the loop thread at SCHED_FIFO when permitted
    fifo_priority: int           # ... at this priority
    mlockall: bool               # lock the process's memory when permitted
    cpu: int | None              # the CPU the loop is pinned to (None: not pinned)


@dataclass(frozen=True, slots=True, eq=False)
class JobPlan:
    """Everything the loop needs to run a job (its samples travel as a memfd beside the message:
    :mod:`rakcd.ipc.samples`)."""

    name: str
    posture: Posture                 # robot + tasks, fresh
    criterion: Criterion             # the null-space criterion, fresh
    params: ControllerParams
    theta0: np.ndarray               # start joints of the model, rad
    duration: float                  # s
    period: float                    # s
    m: int                           # posture rows
    n_samples: int                   # rows of samples in the memfd
    row_names: tuple[str, ...] = ()  # the posture rows' names and units (x, y, ...; m, rad)
    row_units: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True, eq=False)
class LivePlan:
    """Everything the loop needs to run a live session."""

    name: str
    posture: Posture                 # PositionTask + RotationVectorTask
    criterion: Criterion
    params: ControllerParams
    theta0: np.ndarray               # start joints of the model, rad
    period: float                    # s
    limits: LiveLimits
    row_names: tuple[str, ...] = ()
    row_units: tuple[str, ...] = ()

    @property
    def m(self) -> int:
        """Posture rows."""
        return int(self.posture.m)


# ================================================================== the messages


@dataclass(frozen=True, slots=True)
class Message:
    """What crosses a channel between the daemon's processes (abstract)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Request(Message):
    """A request to the loop, answered by a :class:`Reply` with the same ``id`` (abstract).

    ``id`` is set by the sender's :meth:`~rakcd.daemon.service.looplink.LoopLink.call` (or the
    gate) for each request."""

    id: int = 0


# ------------------------------------------------------------------ service -> loop


@dataclass(frozen=True, slots=True, kw_only=True)
class Init(Message):
    """The command channel's first message: what the loop is started with."""

    settings: LoopSettings
    robot: Robot                 # the robot model (the service loaded it)
    n_servo: int                 # the servo's joints
    notify_env: dict[str, str]   # NOTIFY_SOCKET / WATCHDOG_USEC: the loop pings systemd
    log_level: int               # the logging level of the loop's records
    nice: int | None             # the loop's nice value (the service runs niced), None: as started


@dataclass(frozen=True, slots=True, kw_only=True)
class StartJob(Request):
    """Start a compiled job (its samples' memfd travels with the message: one descriptor)."""

    plan: JobPlan
    serial: int                  # the run's number on the telemetry ring
    run_id: str
    theta0: tuple[float, ...]    # the servo's joints the run was prepared from, rad


@dataclass(frozen=True, slots=True, kw_only=True)
class MoveJ(Request):
    """Start a joint move (a cycloid in each joint) from ``theta0`` to ``q_to``."""

    serial: int
    run_id: str
    theta0: tuple[float, ...]    # servo joints, rad
    q_to: tuple[float, ...]      # servo joints, rad
    duration: float              # s


@dataclass(frozen=True, slots=True, kw_only=True)
class LiveStart(Request):
    """Start live mode: a run that tracks :class:`LiveCmd` targets."""

    plan: LivePlan
    serial: int
    run_id: str
    theta0: tuple[float, ...]    # servo joints, rad


@dataclass(frozen=True, slots=True, kw_only=True)
class LiveCmd(Message):
    """A live target for the live run ``serial`` (not answered: the service answered the client)."""

    serial: int
    mode: int                    # rakcd.core.motion.live.Mode
    values: tuple[float, ...]    # JOINT: rad/s per joint; TWIST: m/s, rad/s; POSE: m, rotation vector rad;
                                 # JOINT_POSITION: rad per joint
    rx_ns: int                   # when the service read it (monotonic clock), ns
    seq: int                     # the service's sequence number of live commands
    tool_frame: bool = False     # TWIST: the twist's axes are the tool's (else the base's)


@dataclass(frozen=True, slots=True, kw_only=True)
class Stop(Request):
    """Ramp the motion to rest and end it (the gate sends it too)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Hold(Request):
    """Ramp the motion to rest and keep it, to resume (the gate sends it too)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Resume(Request):
    """Ramp a held motion back to its pace."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Reset(Request):
    """Clear a latched fault (RESET and ENABLE the servo again)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Estop(Request):
    """ESTOP to the servo at once, a fault latched until reset (the gate sends it too)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SetSpeed(Request):
    """The speed override: the share of the trajectory's own speed a job runs at, 0 < speed <= 1."""

    speed: float


@dataclass(frozen=True, slots=True, kw_only=True)
class ResetStats(Request):
    """Start the loop's timing histograms and lateness counters again."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Shutdown(Request):
    """Stop any motion smoothly, hold the servo, end the loop."""


#: the socket's priority commands (:data:`rakcd.ipc.codes.PRIORITY_COMMANDS`) as the gate asks
#: the loop for them
PRIORITY_REQUESTS: dict[str, type[Request]] = {"stop": Stop, "hold": Hold, "estop": Estop}


# ------------------------------------------------------------------ loop -> service (and gate)


@dataclass(frozen=True, slots=True, kw_only=True)
class Reply(Message):
    """The loop's answer to the :class:`Request` ``id`` (None: a request without one)."""

    id: int | None
    ok: bool
    result: Any = None                    # the request's result (JSON-able; the client sees it)
    error: dict[str, str] | None = None   # {"code": ErrorCode name, "message": the sentence}

    @classmethod
    def refusal(cls, rid: int | None, exc: RequestError) -> Reply:
        """The reply of a request refused with ``exc``."""
        return cls(id=rid, ok=False, error=exc.as_dict())

    def value(self) -> Any:
        """The result, or the refusal raised as the :class:`RequestError` it was."""
        if self.ok:
            return self.result
        err = self.error or {}
        raise RequestError(ErrorCode[err.get("code", "INTERNAL")], err.get("message", ""))


@dataclass(frozen=True, slots=True, kw_only=True)
class LoopUp(Message):
    """The loop runs (sent once, after its real-time set-up)."""

    pid: int
    rt: dict[str, Any]           # the scheduling in effect (rakcd.rtsys.sched.RtReport.as_dict)
    controller_path: str         # which controller path runs (compiled / numpy), for the log


@dataclass(frozen=True, slots=True, kw_only=True)
class Log(Message):
    """A log record of the loop (the service logs it)."""

    level: int                   # logging level
    name: str                    # logger name
    text: str                    # the formatted message (with its traceback, if any)


@dataclass(frozen=True, slots=True, kw_only=True)
class StateChanged(Message):
    """The loop's state machine entered ``state`` because of ``cause``."""

    state: State
    cause: Cause
    fault: dict[str, Any] | None  # the latched fault: code, cause, message, joint, servo_code, time
    since: float                  # when, s since the epoch


@dataclass(frozen=True, slots=True, kw_only=True)
class ServoLinked(Message):
    """The servo's HELLO_ACK accepted: who it is and its limits."""

    identity: str
    limits: dict[str, list[float] | None]  # q_min, q_max (rad), qd_max (rad/s), qdd_max (rad/s^2 or None)
    miss_limit: int                        # the servo's watchdog, periods


@dataclass(frozen=True, slots=True, kw_only=True)
class RunFinished(Message):
    """A run ended (its telemetry rows are on the ring before this event)."""

    serial: int
    run_id: str
    outcome: str                 # "completed" | "stopped" | "fault"
    cause: str                   # the Cause name
    detail: str | None           # why, when not completed (and joints absorbed)
    cycles: int                  # set-points streamed (= telemetry rows written)
    t_reached: float             # the trajectory time reached, s
    error_mm_max: float          # the largest tracking error of the position rows, mm
    accel_ratio_max: float = 0.0  # the largest set-point acceleration over the joint's limit


@dataclass(frozen=True, slots=True, kw_only=True)
class JointAbsorbed(Message):
    """A stuck joint was absorbed with a frozen-joint task (the run's record says so at its end)."""

    run_id: str
    joint: int                   # 1-based
    angle_deg: float             # where it is stuck, deg
    t_s: float                   # the trajectory time, s
    text: str                    # the sentence logged and recorded


# ------------------------------------------------------------------ gate <-> service


@dataclass(frozen=True, slots=True, kw_only=True)
class GateUp(Message):
    """The gate runs (its first message to the service)."""

    pid: int
    rt: str                      # the scheduling in effect, in words


@dataclass(frozen=True, slots=True, kw_only=True)
class GateStats(Message):
    """The gate's counters (sent when they changed, at most once a second)."""

    served: int                  # priority requests the gate answered
    handed: int                  # connections handed to the service


@dataclass(frozen=True, slots=True, kw_only=True)
class HandOver(Message):
    """A client connection for the service (its descriptor travels with the message)."""

    buf: bytes                   # what the gate read from it so far


@dataclass(frozen=True, slots=True, kw_only=True)
class LoopChannel(Message):
    """The gate's end of a new loop's priority channel (its descriptor travels with the message)."""
