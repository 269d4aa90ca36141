"""Live commands (servo mode): the latest command in, this cycle's commanded velocity out.

Pure: no clock, no I/O; the caller passes the time (ns) and the arm's figures each cycle. The
real-time loop's runner (:mod:`rakcd.daemon.loop.runners.live`) integrates the velocity this module gives
into X_d / dX_d for the adaptive controller (or into joint targets for a joint jog).

A command is one of (:class:`Mode`):

- ``JOINT``: joint velocities (rad/s), one per model joint;
- ``TWIST``: a tool twist in the base frame, (v_x, v_y, v_z) m/s then (w_x, w_y, w_z) rad/s;
- ``POSE``: a pose target, position (m) and rotation vector (rad) in the base frame; the
  velocity toward it is ``pose_gain`` times the error, capped by the speeds and by the speed
  from which the acceleration limit can still stop at the target (no overshoot);
- ``JOINT_POSITION``: a joint-position target (rad), one per model joint, followed by a
  jerk-limited online trajectory (:mod:`rakcd.core.motion.jointstream`, ruckig) from the
  joints' position, velocity and acceleration to the newest target, arriving at rest; its
  output carries the joint positions as well as their velocities.

Each cycle :meth:`LiveCore.step` turns the latest command into a target velocity ``u`` in the
command's space (n joint rates, or the 6 twist rows), then

1. **timeout**: no new command for ``timeout_s`` -> ``u = 0`` (status ``COMMAND_TIMEOUT``);
2. **singularity**: below ``w_slow`` the speed scales linearly down (to at least 10 %) toward
   ``w_halt``, where it halts
   (``w`` the manipulability sqrt(det J J^T) the controller computes, eq 38), but only
   while the motion lowers it (``w_ahead < w``): moving out of a singularity is never slowed;
3. **joint bounds**: each joint moving toward a limit may go at most sqrt(2 a_b d) (d its
   distance to ``limit - joint_margin_rad``, a_b half the acceleration the rate limit allows),
   so it can always stop before the margin; at the margin it halts (``JOINT_BOUND``);
   joint speeds are held below ``speed_share`` of ``qd_max`` and below the speed the daemon's
   stop ramp (``stop_time_s``, half-cosine) can slow within the acceleration limit;
4. **acceleration**: the velocity moves toward the scaled target by at most ``accel_share`` of
   each joint's ``qdd_max`` per second (through ``jmap``, the joint velocity of a unit command:
   the identity for joints, the controller's G-hat for a twist) and at most ``linear_accel`` /
   ``angular_accel`` for a twist. The step is one uniform factor on the whole change, so the
   direction of a decelerating motion is kept and its speed falls monotonically: a timeout or a
   halt is a ramp within the acceleration limits, never a jump.

A ``JOINT_POSITION`` target goes through none of the steps above: a target beyond a joint's
bound less ``joint_margin_rad`` is clamped to it (``JOINT_BOUND``; the socket refuses such a
target before it gets here), and the trajectory keeps the speed, acceleration and jerk limits
(``joint_cap``, ``accel_share`` of ``qdd_max``, :attr:`LiveLimits.jerk_l`); a timeout, a
stop/hold ramp (``rate`` < 1) and a pending mode switch each stop it along ruckig's
jerk-limited stop from its current state (``COMMAND_TIMEOUT``, ``STOPPING``), which ends
within the stop ramp's ``stop_time_s``.

A new mode (joint -> twist) is taken once the old motion is at rest (it decelerates first).

The status codes (:class:`LiveStatus`) are stable numbers, published every cycle; the names
follow MoveIt Servo's ``StatusCode`` where the meaning is the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from rakcd.core.motion.jointstream import JointStream


#: the smallest speed scale while decelerating for a singularity (then the halt at w_halt)
SINGULAR_CREEP = 0.1


class LiveStatus(IntEnum):
    """Why the live velocity is what it is this cycle (docs/SOCKET.md: never renumber)."""

    NO_WARNING = 0
    DECELERATE_FOR_SINGULARITY = 1  # manipulability below w_slow and falling: slowed
    HALT_FOR_SINGULARITY = 2  # manipulability at or below w_halt and falling: halted
    DECELERATE_FOR_JOINT_BOUND = 3  # a joint near its limit: slowed to stop before it
    JOINT_BOUND = 4  # a joint at its limit margin: motion toward it halted
    COMMAND_TIMEOUT = 5  # no new command within timeout_s: decelerating to rest / at rest
    WAITING_FOR_COMMAND = 6  # live mode started, no command received yet
    STOPPING = 7  # stop / hold ramp of the daemon


class Mode(IntEnum):
    """The kind of a live command (stable numbers, carried over the command channel)."""

    NONE = 0
    JOINT = 1
    TWIST = 2
    POSE = 3
    JOINT_POSITION = 4


#: the modes whose command is in joint space (the velocity has n components, not 6)
JOINT_MODES = (Mode.JOINT, Mode.JOINT_POSITION)


@dataclass
class LiveCommand:
    """One live command: ``values`` in SI (see :class:`Mode`), stamped when it was received."""

    mode: Mode
    values: tuple[float, ...]
    received_ns: int
    seq: int = 0
    tool_frame: bool = False   # TWIST: along the tool's axes (the desired orientation's), not the base's


@dataclass
class LiveLimits:
    """The limits of a live session (SI). Arrays are per model joint."""

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    timeout_s: float = 0.1
    linear_speed: float = 0.25  # m/s
    angular_speed: float = 1.0  # rad/s
    linear_accel: float = 1.0  # m/s^2
    angular_accel: float = 4.0  # rad/s^2
    accel_share: float = 0.5  # of qdd_max the live velocity may change by
    speed_share: float = 0.9  # of qd_max a joint may reach
    joint_margin_rad: float = math.radians(2.0)  # halt this far from a joint limit
    w_slow: float = 0.02  # manipulability below which a motion that lowers it slows
    w_halt: float = 0.005  # ... and at which it halts
    pose_gain: float = 4.0  # 1/s: velocity toward a pose target per unit of its error
    unbounded_accel: float = 20.0  # rad/s^2 used where a joint has no acceleration limit
    stop_time_s: float = 0.5  # the daemon's stop ramp (half-cosine): speeds it can follow
    jerk_time_s: float = 0.08  # s: a joint-position stream's acceleration from 0 to its limit

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "qd_max", "qdd_max"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float).copy())
        a = self.qdd_max
        a[~np.isfinite(a)] = self.unbounded_accel
        # a half-cosine ramp over stop_time_s slows a speed v at up to v pi / (2 stop_time_s):
        # speeds are capped so that the stop ramp stays within the acceleration the rate
        # limit allows (the velocity then follows the ramp exactly and ends at rest with it)
        k = 2.0 * self.stop_time_s / math.pi
        self.joint_cap = np.minimum(self.speed_share * self.qd_max, self.accel_share * a * k)
        self.linear_speed = min(self.linear_speed, self.linear_accel * k)
        self.angular_speed = min(self.angular_speed, self.angular_accel * k)
        # plain-float copies for the per-cycle work
        self.joint_cap_l = self.joint_cap.tolist()
        self.q_min_l, self.q_max_l = self.q_min.tolist(), self.q_max.tolist()
        self.brake_l = (0.5 * self.accel_share * a).tolist()  # rad/s^2: stopping before a bound
        self.accel_room_l = (self.accel_share * a).tolist()   # rad/s^2: the rate limit
        # rad/s^3: a joint-position stream's jerk limit, the acceleration limit reached in
        # jerk_time_s, and in at most a sixth of the stop ramp: a stop from any state within
        # the limits (speed <= joint_cap) then takes at most v/a + 2 a/j <= 0.64 + 0.33 of
        # stop_time_s, and ends at rest within the ramp
        t_j = min(self.jerk_time_s, self.stop_time_s / 6.0)
        self.jerk_l = [x / t_j for x in self.accel_room_l]


@dataclass
class LiveOutput:
    """One cycle's result: the velocity (command space), its status and the scale applied."""

    v: np.ndarray
    status: LiveStatus
    scale: float
    mode: Mode
    cmd_seq: int = 0
    fresh: bool = False  # the first cycle that used the newest command
    q: np.ndarray | None = None  # JOINT_POSITION: this cycle's joint positions (rad)


@dataclass
class LiveCore:
    """The live command state of one session (see the module docstring)."""

    limits: LiveLimits
    period: float
    n: int
    cmd: LiveCommand | None = None
    mode: Mode = Mode.NONE
    v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _used_seq: int = -1
    _pending: LiveCommand | None = None
    stream: JointStream = field(init=False)
    _stream_from_q: bool = False  # JOINT_POSITION just taken: start the stream at the next q

    def __post_init__(self) -> None:
        self.v = np.zeros(0)
        lim, n = self.limits, self.n
        self.stream = JointStream(lim.joint_cap_l[:n], lim.accel_room_l[:n], lim.jerk_l[:n],
                                  self.period)
        lo = [x + lim.joint_margin_rad for x in lim.q_min_l[:n]]
        hi = [x - lim.joint_margin_rad for x in lim.q_max_l[:n]]
        #: rad: the bounds of a joint-position target (the limits less the margin)
        self.target_lo = [min(a, b) for a, b in zip(lo, hi)]
        self.target_hi = [max(a, b) for a, b in zip(lo, hi)]

    def command(self, cmd: LiveCommand) -> None:
        """The newest command (replaces any earlier one)."""
        if self.mode in (Mode.NONE, cmd.mode) or not np.any(self.v):
            self.cmd, self._pending = cmd, None
            self._switch(cmd.mode)
        else:  # another mode while moving: decelerate the old motion first
            self._pending = cmd

    def _switch(self, mode: Mode) -> None:
        if mode != self.mode:
            self.mode = mode
            self.v = np.zeros(self.n if mode in JOINT_MODES else 6)
            self._stream_from_q = mode == Mode.JOINT_POSITION

    # ---------------------------------------------------------------- one cycle

    def begin_cycle(self) -> Mode:
        """This cycle's mode: a command of another mode that waited for the old motion to come
        to rest takes over once it has. The caller reads :attr:`mode` after this to pick the
        joints and the joint map it passes to :meth:`step` (which calls it too)."""
        if self._pending is not None and not np.any(self.v):
            self.cmd, self._pending = self._pending, None
            self._switch(self.cmd.mode)
        return self.mode

    def step(self, now_ns: int, q: np.ndarray, jmap: np.ndarray | None = None,
             w: float = math.nan, w_ahead: float = math.nan,
             pose_error: np.ndarray | None = None, rate: float = 1.0,
             tool_rotation: np.ndarray | None = None) -> LiveOutput:
        """This cycle's velocity (rad/s per joint, or m/s + rad/s for a twist).

        ``q``: the commanded model joints (rad); ``jmap``: joint velocity per unit command
        (n x k; None = identity for joints, no joint-space limit for a twist); ``w``,
        ``w_ahead``: manipulability now and a little along the commanded direction (NaN:
        unknown, no singularity scaling); ``pose_error``: target - desired pose (m, rad) for a
        POSE command; ``rate``: the daemon's stop/hold ramp (scales the target velocity);
        ``tool_rotation``: the tool's orientation (3 x 3), for a twist in the tool's frame.
        """
        lim = self.limits
        self.begin_cycle()
        cmd = self.cmd
        status = LiveStatus.NO_WARNING
        fresh = False
        if cmd is None:
            return LiveOutput(np.zeros(self.n), LiveStatus.WAITING_FOR_COMMAND, 0.0, Mode.NONE)
        if self.mode == Mode.JOINT_POSITION:
            return self._step_position(now_ns, q, rate)
        if self.mode == Mode.JOINT and jmap is None:
            jmap = np.eye(self.n)
        if self._pending is not None:
            u = np.zeros_like(self.v)  # a new mode waits for rest
        elif now_ns - cmd.received_ns > lim.timeout_s * 1e9:
            u = np.zeros_like(self.v)
            status = LiveStatus.COMMAND_TIMEOUT
        else:
            u = self.target(cmd, pose_error, tool_rotation)
            fresh = cmd.seq != self._used_seq
            self._used_seq = cmd.seq
        if rate < 1.0:
            u = u * rate
            if status == LiveStatus.NO_WARNING:
                status = LiveStatus.STOPPING
        scale, why = self._scale(u, q, jmap, w, w_ahead)
        if why is not None and status in (LiveStatus.NO_WARNING, LiveStatus.STOPPING):
            status = why
        self.v = self._accelerate(self.v, scale * u, jmap)
        return LiveOutput(self.v, status, scale, self.mode, cmd.seq, fresh)

    def _step_position(self, now_ns: int, q: np.ndarray, rate: float) -> LiveOutput:
        """One cycle of a joint-position target (see the module docstring); ``q``: the commanded
        model joints (rad), where a new stream starts at rest."""
        lim, stream, cmd = self.limits, self.stream, self.cmd
        assert cmd is not None
        if self._stream_from_q:
            stream.reset(q.tolist())
            self._stream_from_q = False
        status, fresh = LiveStatus.NO_WARNING, False
        if self._pending is not None:
            stream.brake()   # a new mode waits for rest
        elif now_ns - cmd.received_ns > lim.timeout_s * 1e9:
            stream.brake()
            status = LiveStatus.COMMAND_TIMEOUT
        elif rate < 1.0:
            stream.brake()
            status = LiveStatus.STOPPING
        else:
            lo, hi = self.target_lo, self.target_hi
            target = [min(h, max(l, float(x))) for x, l, h in zip(cmd.values[:self.n], lo, hi)]
            if target != [float(x) for x in cmd.values[:self.n]]:
                status = LiveStatus.JOINT_BOUND
            stream.follow(target)
            fresh = cmd.seq != self._used_seq
            self._used_seq = cmd.seq
        self.v = np.array(stream.velocity)
        return LiveOutput(self.v, status, 1.0, self.mode, cmd.seq, fresh, np.array(stream.position))

    # The per-cycle work below is in plain floats: numpy's per-call overhead on 3- and
    # 6-vectors cost ~0.2 ms a cycle in the loop (numpy path, a loaded host).

    def target(self, cmd: LiveCommand, pose_error: np.ndarray | None,
               tool_rotation: np.ndarray | None = None) -> np.ndarray:
        """The velocity ``cmd`` asks for before the scaling and the acceleration limit (command
        space, SI): joint rates capped, a twist capped (in the tool's frame turned into the
        base's by ``tool_rotation``: v_base = R v_tool, w_base = R w_tool), a pose target's gain
        times its error."""
        lim = self.limits
        vals = cmd.values
        if cmd.mode == Mode.JOINT:
            cap = lim.joint_cap_l
            return np.array([min(c, max(-c, float(x))) for x, c in zip(vals[:self.n], cap)])
        if cmd.mode == Mode.POSE:
            if pose_error is None:
                return np.zeros(6)
            e = [float(x) for x in pose_error[:6]]
            u = [lim.pose_gain * x for x in e]
            for i0, a in ((0, lim.linear_accel), (3, lim.angular_accel)):
                d = _norm3(e, i0)  # the speed from which half of a stops at the target
                _cap3(u, i0, math.sqrt(2.0 * 0.5 * a * d))
        else:
            u = [float(x) for x in vals[:6]]
            if cmd.tool_frame and tool_rotation is not None:
                r = tool_rotation
                u = [sum(float(r[i, k]) * u[i0 + k] for k in range(3)) for i0 in (0, 3) for i in range(3)]
        _cap3(u, 0, lim.linear_speed)
        _cap3(u, 3, lim.angular_speed)
        return np.array(u)

    def _scale(self, u: np.ndarray, q: np.ndarray, jmap: np.ndarray | None, w: float,
               w_ahead: float) -> tuple[float, LiveStatus | None]:
        """The factor on the target velocity for singularities and joint bounds, and why."""
        lim = self.limits
        scale, why = 1.0, None
        if not u.any():
            return scale, why
        # joint jogs are governed by joint-space rules only (limits, speed, acceleration): the
        # tool's manipulability says nothing about a joint moving on its own
        if (self.mode != Mode.JOINT and math.isfinite(w) and math.isfinite(w_ahead)
                and w_ahead < w and w < lim.w_slow):
            if w <= lim.w_halt:
                return 0.0, LiveStatus.HALT_FOR_SINGULARITY
            # linear to w_halt, with a floor so that w_halt is reached (a scale going to 0
            # with the distance would only approach it) and the halt is said
            scale = max(SINGULAR_CREEP, (w - lim.w_halt) / (lim.w_slow - lim.w_halt))
            why = LiveStatus.DECELERATE_FOR_SINGULARITY
        if jmap is None:
            return scale, why
        qd = (jmap @ u).tolist()
        ql = q.tolist()
        a_b, lo, hi, caps = lim.brake_l, lim.q_min_l, lim.q_max_l, lim.joint_cap_l
        margin = lim.joint_margin_rad
        for j in range(min(self.n, len(qd))):
            s = qd[j] * scale
            if s == 0.0:
                continue
            d = (hi[j] - ql[j] if s > 0 else ql[j] - lo[j]) - margin
            if d <= 0.0:
                return 0.0, LiveStatus.JOINT_BOUND
            vmax = math.sqrt(2.0 * a_b[j] * d)
            if abs(s) > vmax:
                scale *= vmax / abs(s)
                s = qd[j] * scale
                why = LiveStatus.DECELERATE_FOR_JOINT_BOUND
            if abs(s) > caps[j]:  # a twist asking a joint for more than its speed
                scale *= caps[j] / abs(s)
        return scale, why

    def _accelerate(self, v: np.ndarray, target: np.ndarray, jmap: np.ndarray | None) -> np.ndarray:
        """v moved toward ``target`` by one uniformly scaled step within the acceleration limits."""
        lim, T = self.limits, self.period
        dv = target - v
        if not dv.any():
            return target.copy()
        f = 1.0
        if self.mode != Mode.JOINT:
            dl = dv.tolist()
            for i0, a in ((0, lim.linear_accel), (3, lim.angular_accel)):
                dn = _norm3(dl, i0)
                if dn > a * T:
                    f = min(f, a * T / dn)
        if jmap is not None:
            room = lim.accel_room_l
            for j, x in enumerate((jmap @ dv).tolist()):
                x = abs(x) / T
                if x > room[j]:
                    f = min(f, room[j] / x)
        return v + f * dv


def _norm3(x: list[float], i0: int) -> float:
    return math.sqrt(x[i0] * x[i0] + x[i0 + 1] * x[i0 + 1] + x[i0 + 2] * x[i0 + 2])


def _cap3(x: list[float], i0: int, cap: float) -> None:
    """Scale x[i0:i0+3] down to length ``cap`` if longer (in place)."""
    n = _norm3(x, i0)
    if n > cap:
        f = cap / n
        x[i0] *= f
        x[i0 + 1] *= f
        x[i0 + 2] *= f
