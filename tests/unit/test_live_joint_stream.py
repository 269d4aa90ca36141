"""Joint-position targets in the pure live core (rakcd/core/motion/live.py, Mode.JOINT_POSITION,
followed by rakcd/core/motion/jointstream.py) on a fake clock: the limits every cycle, arrival,
continuity when the target moves, the timeout, the stop ramp, mode switches, joint bounds."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rakcd.core.motion.live import LiveCommand, LiveCore, LiveLimits, LiveStatus, Mode
from rakcd.core.robots import Puma562

T = 0.002
T_NS = 2_000_000
N = 3
#: float slack of the checks (rad/s, rad/s^2, rad/s^3): the trajectory itself is within the limits
EPS = 1e-9


def limits(**kw) -> LiveLimits:
    base = dict(q_min=np.full(N, -2.0), q_max=np.full(N, 2.0), qd_max=np.array([2.0, 1.0, 3.0]),
                qdd_max=np.array([10.0, 6.0, 20.0]), timeout_s=0.1)
    base.update(kw)
    return LiveLimits(**base)


class Trace:
    """Each cycle's status, joint positions (rad), velocities and accelerations of a core."""

    def __init__(self, core: LiveCore, q0: np.ndarray) -> None:
        self.core, self.q = core, np.array(q0, float)
        self.now = 0
        self.qs: list[np.ndarray] = []
        self.vs: list[np.ndarray] = []
        self.accs: list[list[float]] = []
        self.sts: list[LiveStatus] = []

    def send(self, target, seq: int) -> None:
        self.core.command(LiveCommand(Mode.JOINT_POSITION, tuple(target), self.now, seq=seq))

    def run(self, cycles: int, rate: float = 1.0, fresh: bool = False) -> None:
        for _ in range(cycles):
            if fresh:
                self.core.cmd.received_ns = self.now
            out = self.core.step(self.now, self.q, rate=rate)
            if out.q is not None:
                self.q = out.q
            elif out.mode == Mode.JOINT:
                self.q = self.q + out.v * T
            self.qs.append(self.q.copy())
            self.vs.append(out.v.copy())
            self.accs.append(list(self.core.stream.acceleration))
            self.sts.append(out.status)
            self.now += T_NS

    def assert_within_limits(self, lim: LiveLimits) -> None:
        v = np.array(self.vs)
        a = np.array(self.accs)
        assert np.all(np.abs(v) <= lim.joint_cap + EPS), np.abs(v).max(axis=0)
        assert np.all(np.abs(a) <= np.array(lim.accel_room_l) + EPS), np.abs(a).max(axis=0)
        # between cycles: the mean acceleration and jerk of each period
        z = np.zeros(v.shape[1])
        dv = np.abs(np.diff(np.vstack([z, v]), axis=0)) / T
        da = np.abs(np.diff(np.vstack([z, a]), axis=0)) / T
        assert np.all(dv <= np.array(lim.accel_room_l) + EPS), dv.max(axis=0)
        assert np.all(da <= np.array(lim.jerk_l) + 1e-6), da.max(axis=0)


def test_the_mode_number_is_stable_and_the_jerk_limit_follows_the_acceleration() -> None:
    assert [(m.name, int(m)) for m in Mode] == [
        ("NONE", 0), ("JOINT", 1), ("TWIST", 2), ("POSE", 3), ("JOINT_POSITION", 4)]
    lim = limits()
    assert np.allclose(lim.jerk_l, [a / 0.08 for a in lim.accel_room_l], rtol=1e-12)
    short = limits(stop_time_s=0.3)  # a sixth of the stop ramp at most
    assert np.allclose(short.jerk_l, [a / 0.05 for a in short.accel_room_l], rtol=1e-12)


def test_from_rest_a_target_is_reached_exactly_within_the_limits_without_overshoot() -> None:
    lim = limits()
    tr = Trace(LiveCore(lim, T, N), np.zeros(N))
    target = (1.2, -0.7, 0.05)
    tr.send(target, 1)
    tr.run(1500, fresh=True)
    q = np.array(tr.qs)
    assert tr.qs[-1].tolist() == list(target)        # exactly, and at rest
    assert not np.any(tr.vs[-1]) and not any(tr.accs[-1])
    assert set(tr.sts) == {LiveStatus.NO_WARNING}
    tr.assert_within_limits(lim)
    for j, x in enumerate(target):                    # monotone toward it, never beyond
        step = np.diff(q[:, j]) * math.copysign(1.0, x)
        assert np.all(step >= -1e-15) and np.all(np.abs(q[:, j]) <= abs(x) + 1e-15)
    # time-synchronized: the joints arrive together (a straight line in joint space)
    arrived = [int(np.argmax(np.abs(q[:, j] - x) < 1e-12)) for j, x in enumerate(target)]
    assert max(arrived) - min(arrived) <= 1, arrived


def test_a_target_moved_mid_motion_keeps_velocity_and_acceleration_continuous() -> None:
    lim = limits()
    tr = Trace(LiveCore(lim, T, N), np.zeros(N))
    tr.send((1.5, 1.0, -1.0), 1)
    tr.run(150, fresh=True)                 # at speed, accelerating
    assert np.all(np.abs(tr.vs[-1]) > 0.1)
    tr.send((-1.0, 0.2, 0.5), 2)            # behind two of the joints: they reverse
    tr.run(1500, fresh=True)
    tr.assert_within_limits(lim)            # the per-cycle change of v and a across the switch too
    assert tr.qs[-1].tolist() == [-1.0, 0.2, 0.5]
    assert float(np.array(tr.qs)[:, 0].max()) < 1.5   # the old target is not reached first


def test_a_streamed_sine_on_the_pumas_limits_is_followed_and_ends_on_the_last_target() -> None:
    """A 100 Hz stream (every 5th cycle) of a 2 s sine of 12 and 15 deg on the PUMA's joints 1
    and 4 for 2.5 s (ending on its peak), then silence; the lag and the acceleration's
    reversals printed (docs/decisions/0018)."""
    robot = Puma562()
    lim = LiveLimits(q_min=robot.q_min, q_max=robot.q_max, qd_max=robot.qd_max,
                     qdd_max=robot.qdd_max, timeout_s=0.2)
    q0 = np.radians([-45.0, -20.0, -5.0, 0.0, 50.0, 0.0])
    amp = np.radians([12.0, 0.0, 0.0, -15.0, 0.0, 0.0])
    tr = Trace(LiveCore(lim, T, 6), q0)
    sine = [q0 + amp * math.sin(2 * math.pi * k * T / 2.0) for k in range(1251)]
    for k in range(0, 1251, 5):
        tr.send(tuple(sine[k]), k + 1)
        tr.run(5)
    tr.run(500)                               # no new target: rest on the last one
    tr.assert_within_limits(lim)
    q = np.array(tr.qs)
    lag = np.degrees(np.abs(q[:1251] - np.array(sine)).max(axis=0))
    acc = np.array(tr.accs)[:1251, 0]
    flips = int(np.sum(acc[1:] * acc[:-1] < 0))
    print(f"[joint stream] PUMA, 2 s sine of 12 / 15 deg on joints 1 / 4 at 100 Hz: lag up to "
          f"{lag[0]:.1f} / {lag[3]:.1f} deg; joint 1's acceleration reversed {flips} times in "
          f"2.5 s")
    assert lag[0] < 6.0 and lag[3] < 8.0, lag     # about the braking distance at 38 / 47 deg/s
    # never past the sine's peaks, and on the last target (the peak) at rest
    assert np.all(np.abs(q - q0) <= np.abs(amp) + 1e-12)
    assert tr.qs[-1].tolist() == sine[1250].tolist()
    assert not np.any(q[:, [1, 2, 4, 5]] - q0[[1, 2, 4, 5]])
    assert tr.sts[-1] == LiveStatus.COMMAND_TIMEOUT


def test_the_timeout_stops_the_motion_jerk_limited_short_of_the_target() -> None:
    lim = limits(timeout_s=0.1)
    tr = Trace(LiveCore(lim, T, N), np.zeros(N))
    tr.send((1.8, -1.8, 1.8), 1)              # sent once, at t = 0
    tr.run(600)
    k_timeout = tr.sts.index(LiveStatus.COMMAND_TIMEOUT)
    assert abs(k_timeout * T - lim.timeout_s) <= 2 * T
    assert set(tr.sts[:k_timeout]) == {LiveStatus.NO_WARNING}
    assert set(tr.sts[k_timeout:]) == {LiveStatus.COMMAND_TIMEOUT}
    tr.assert_within_limits(lim)
    speed = np.abs(np.array(tr.vs))
    k_rest = next(k for k in range(k_timeout, len(tr.vs)) if not tr.vs[k].any())
    assert (k_rest - k_timeout) * T <= lim.stop_time_s
    assert all(not v.any() for v in tr.vs[k_rest:]) and not any(tr.accs[-1])
    assert np.all(np.abs(tr.qs[-1]) < 1.8)    # stopped where it was, not at the target
    # jerk-limited: a joint still accelerating gains at most a t_j / 2 while its acceleration
    # turns, then slows
    gain = np.array(lim.accel_room_l) ** 2 / np.array(lim.jerk_l) / 2
    assert np.all(speed[k_timeout:k_rest].max(axis=0) <= speed[k_timeout - 1] + gain + 1e-12)
    # a new target after the timeout is followed again
    tr.send((0.0, 0.0, 0.0), 2)
    tr.run(1500, fresh=True)
    assert tr.qs[-1].tolist() == [0.0, 0.0, 0.0] and tr.sts[-1] == LiveStatus.NO_WARNING


def test_the_stop_ramp_brings_it_to_rest_within_the_ramp_from_full_speed() -> None:
    lim = limits()
    tr = Trace(LiveCore(lim, T, N), np.full(N, -1.9))
    tr.send((1.9, 1.9, 1.9), 1)
    k = 0
    while True:   # until the fastest-limited joint is at its speed cap, still accelerating hard
        tr.run(1, fresh=True)
        k += 1
        if abs(tr.vs[-1][1]) >= lim.joint_cap[1] - 1e-9:
            break
    n_ramp = int(lim.stop_time_s / T)
    for i in range(n_ramp):          # the daemon's half-cosine from 1 to 0
        tr.run(1, rate=0.5 * (1 + math.cos(math.pi * (i + 1) / n_ramp)), fresh=True)
    assert not tr.vs[-1].any() and not any(tr.accs[-1]), "at rest when the ramp ends"
    assert set(tr.sts[k:]) == {LiveStatus.STOPPING}
    tr.assert_within_limits(lim)
    held = tr.qs[-1].copy()
    tr.run(100, rate=0.0, fresh=True)  # held: at rest
    assert tr.qs[-1].tolist() == held.tolist()
    tr.run(3000, fresh=True)           # resumed: on to the target
    assert tr.qs[-1].tolist() == [1.9, 1.9, 1.9]


def test_a_target_beyond_a_joint_bound_is_clamped_to_the_margin() -> None:
    lim = limits()
    tr = Trace(LiveCore(lim, T, N), np.zeros(N))
    tr.send((2.5, -0.3, -9.0), 1)   # the socket refuses these; the core holds the bound anyway
    tr.run(2000, fresh=True)
    m = lim.joint_margin_rad
    assert tr.qs[-1].tolist() == [2.0 - m, -0.3, -2.0 + m]
    assert set(tr.sts) == {LiveStatus.JOINT_BOUND}


def test_another_mode_waits_until_the_stream_is_at_rest_and_back() -> None:
    lim = limits()
    core = LiveCore(lim, T, N)
    tr = Trace(core, np.zeros(N))
    tr.send((1.0, 1.0, 1.0), 1)
    tr.run(100, fresh=True)
    core.command(LiveCommand(Mode.JOINT, (0.0, -0.5, 0.0), tr.now, seq=2))
    tr.run(1)
    assert core.mode == Mode.JOINT_POSITION and core._pending is not None
    k0 = len(tr.vs)
    while core.mode == Mode.JOINT_POSITION:
        tr.run(1, fresh=True)
    k_switch = len(tr.vs)
    assert not tr.vs[k_switch - 2].any(), "the stream came to rest first"
    tr.run(100, fresh=True)
    assert tr.vs[-1].tolist() == [0.0, -0.5, 0.0]    # now jogging
    tr.assert_within_limits(lim)
    assert (k_switch - k0) * T <= lim.stop_time_s
    # and back: the stream starts from the jog's joints, at rest
    q_jog = tr.q.copy()
    tr.send((0.5, 0.5, 0.5), 3)
    tr.run(1)
    while core.mode == Mode.JOINT:
        tr.run(1)
    start = tr.qs[-1]
    assert np.allclose(start, tr.qs[-2], atol=1e-4) and np.all(np.abs(start - q_jog) < 0.1)
    tr.run(1500, fresh=True)
    assert tr.qs[-1].tolist() == [0.5, 0.5, 0.5]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.lists(st.floats(-2.5, 2.5), min_size=N, max_size=N),
                          st.integers(1, 120)), min_size=1, max_size=8))
def test_any_target_sequence_stays_within_the_limits_and_the_bounds(seq) -> None:
    """Targets anywhere (clamped to the bounds less the margin), each held for 1-120 cycles:
    the joints never pass the margin, and speed, acceleration and jerk stay within limits."""
    lim = limits(timeout_s=10.0)
    tr = Trace(LiveCore(lim, T, N), np.zeros(N))
    for i, (target, cycles) in enumerate(seq):
        tr.send(target, i + 1)
        tr.run(cycles, fresh=True)
    tr.run(700)
    tr.assert_within_limits(lim)
    q = np.array(tr.qs)
    m = lim.joint_margin_rad
    assert np.all(q <= 2.0 - m + 1e-12) and np.all(q >= -2.0 + m - 1e-12)
