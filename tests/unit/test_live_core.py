"""The pure live-command core (rakcd/core/motion/live.py) on a fake clock: timeouts, bounds, singularities."""

from __future__ import annotations

import math

import numpy as np

from rakcd.core.motion.live import LiveCommand, LiveCore, LiveLimits, LiveStatus, Mode

T = 0.002
T_NS = 2_000_000
N = 3


def limits(**kw) -> LiveLimits:
    base = dict(q_min=np.full(N, -2.0), q_max=np.full(N, 2.0), qd_max=np.full(N, 2.0),
                qdd_max=np.full(N, 10.0), timeout_s=0.1)
    base.update(kw)
    return LiveLimits(**base)


def run(core: LiveCore, q: np.ndarray, cycles: int, t0: int = 0, fresh: bool = False, **kw):
    """Step ``cycles`` times from fake time t0, integrating q; returns (q, velocities, statuses)."""
    vs, sts = [], []
    for k in range(cycles):
        if fresh and core.cmd is not None:
            core.cmd.received_ns = t0 + k * T_NS
        out = core.step(t0 + k * T_NS, q, **kw)
        if out.mode == Mode.JOINT:
            q = q + out.v * T
        vs.append(out.v.copy())
        sts.append(out.status)
    return q, np.array(vs), sts


def test_status_codes_are_stable_numbers() -> None:
    assert [(s.name, int(s)) for s in LiveStatus] == [
        ("NO_WARNING", 0), ("DECELERATE_FOR_SINGULARITY", 1), ("HALT_FOR_SINGULARITY", 2),
        ("DECELERATE_FOR_JOINT_BOUND", 3), ("JOINT_BOUND", 4), ("COMMAND_TIMEOUT", 5),
        ("WAITING_FOR_COMMAND", 6), ("STOPPING", 7)]


def test_no_command_waits_at_rest() -> None:
    core = LiveCore(limits(), T, N)
    out = core.step(0, np.zeros(N))
    assert out.status == LiveStatus.WAITING_FOR_COMMAND and not np.any(out.v)


def test_a_jog_accelerates_within_the_limit_then_holds_its_speed() -> None:
    lim = limits()
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.JOINT, (1.0, -0.5, 0.0), 0, seq=1))
    q, vs, sts = run(core, np.zeros(N), 150, fresh=True)
    dv = np.abs(np.diff(np.vstack([np.zeros(N), vs]), axis=0)) / T
    assert dv.max() <= lim.accel_share * 10.0 + 1e-9
    assert np.allclose(vs[-1], [1.0, -0.5, 0.0])
    assert set(sts) == {LiveStatus.NO_WARNING}


def test_timeout_halts_smoothly_monotone_and_within_the_acceleration_limit() -> None:
    lim = limits(timeout_s=0.1)
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.JOINT, (1.5, -1.0, 0.5), 0, seq=1))
    q, vs, sts = run(core, np.full(N, -1.0), 600)  # 1.2 s, no new command after t = 0
    speed = np.linalg.norm(vs, axis=1)
    k_timeout = int(0.1 / T) + 1
    assert sts[k_timeout + 1] == LiveStatus.COMMAND_TIMEOUT
    after = speed[k_timeout:]
    assert np.all(np.diff(after) <= 1e-12), "speed must fall monotonically after the timeout"
    dv = np.abs(np.diff(vs, axis=0)) / T
    assert dv.max() <= lim.accel_share * 10.0 + 1e-9, "never a jump"
    # at rest within timeout + v / a (1.5 rad/s at 5 rad/s^2: 0.3 s)
    t_rest = (k_timeout + int(np.nonzero(after == 0.0)[0][0])) * T
    assert t_rest <= 0.1 + 1.5 / (lim.accel_share * 10.0) + 2 * T
    # the direction is kept while it slows (uniform factor)
    mid = vs[k_timeout + 20]
    assert np.allclose(mid / np.linalg.norm(mid), vs[k_timeout - 1] / np.linalg.norm(vs[k_timeout - 1]))


def test_a_fresh_command_keeps_it_moving() -> None:
    core = LiveCore(limits(timeout_s=0.1), T, N)
    q = np.zeros(N)
    for k in range(300):
        if k % 5 == 0:  # 100 Hz
            core.command(LiveCommand(Mode.JOINT, (0.5, 0, 0), k * T_NS, seq=k))
        out = core.step(k * T_NS, q)
    assert out.status == LiveStatus.NO_WARNING and out.v[0] == 0.5


def test_a_joint_stops_before_its_limit_margin() -> None:
    lim = limits()
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.JOINT, (2.0, 0, 0), 0, seq=1))
    q = np.array([1.0, 0.0, 0.0])
    seen = set()
    for k in range(2000):
        core.cmd.received_ns = k * T_NS  # keep the command fresh
        out = core.step(k * T_NS, q)
        q = q + out.v * T
        seen.add(out.status)
    assert LiveStatus.DECELERATE_FOR_JOINT_BOUND in seen and LiveStatus.JOINT_BOUND in seen
    assert q[0] <= 2.0 - lim.joint_margin_rad + 1e-3
    assert q[0] > 2.0 - lim.joint_margin_rad - math.radians(1.0)
    # moving away from the limit is not slowed
    core.command(LiveCommand(Mode.JOINT, (-1.0, 0, 0), 2000 * T_NS, seq=2))
    out = core.step(2001 * T_NS, q)
    assert out.status == LiveStatus.NO_WARNING and out.v[0] < 0


def test_singularity_slows_then_halts_only_when_approaching() -> None:
    lim = limits()
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.TWIST, (0.1, 0, 0, 0, 0, 0), 0, seq=1))
    out = core.step(0, np.zeros(N), w=1.0, w_ahead=0.9)
    assert out.status == LiveStatus.NO_WARNING
    out = core.step(T_NS, np.zeros(N), w=0.01, w_ahead=0.009)
    assert out.status == LiveStatus.DECELERATE_FOR_SINGULARITY and 0 < out.scale < 1
    out = core.step(2 * T_NS, np.zeros(N), w=0.004, w_ahead=0.003)
    assert out.status == LiveStatus.HALT_FOR_SINGULARITY and out.scale == 0.0
    out = core.step(3 * T_NS, np.zeros(N), w=0.004, w_ahead=0.006)  # leaving: full speed
    assert out.status == LiveStatus.NO_WARNING and out.scale == 1.0


def test_twist_is_capped_and_accelerates_within_linear_and_joint_limits() -> None:
    lim = limits(linear_speed=0.2, linear_accel=1.0)
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.TWIST, (1.0, 0, 0, 0, 0, 0), 0, seq=1))
    jmap = np.zeros((N, 6))
    jmap[0, 0] = 5.0  # 1 m/s of tool is 5 rad/s of joint 1
    vs = []
    for k in range(200):
        core.cmd.received_ns = k * T_NS
        vs.append(core.step(k * T_NS, np.zeros(N), jmap=jmap).v.copy())
    vs = np.array(vs)
    assert abs(vs[-1, 0] - 0.2) < 1e-12  # speed cap
    dv = np.diff(np.vstack([np.zeros(6), vs]), axis=0)
    assert np.abs(dv[:, 0]).max() / T <= min(1.0, lim.accel_share * 10.0 / 5.0) + 1e-9


def test_pose_target_is_reached_without_overshoot() -> None:
    lim = limits()
    core = LiveCore(lim, T, N)
    core.command(LiveCommand(Mode.POSE, (0.05, 0, 0, 0, 0, 0), 0, seq=1))
    x = 0.0
    xs = []
    for k in range(3000):
        core.cmd.received_ns = k * T_NS
        out = core.step(k * T_NS, np.zeros(N), pose_error=np.array([0.05 - x, 0, 0, 0, 0, 0]))
        x += out.v[0] * T
        xs.append(x)
    assert max(xs) <= 0.05 + 1e-4
    assert abs(xs[-1] - 0.05) < 1e-5


def test_another_mode_waits_until_the_old_motion_is_at_rest() -> None:
    core = LiveCore(limits(), T, N)
    core.command(LiveCommand(Mode.JOINT, (1.0, 0, 0), 0, seq=1))
    q, vs, _ = run(core, np.zeros(N), 50)
    core.command(LiveCommand(Mode.TWIST, (0.1, 0, 0, 0, 0, 0), 50 * T_NS, seq=2))
    out = core.step(51 * T_NS, q)
    assert out.mode == Mode.JOINT and 0 < out.v[0] < vs[-1][0]
    for k in range(52, 400):
        out = core.step(k * T_NS, q)
        if out.mode == Mode.TWIST:
            break
    assert out.mode == Mode.TWIST


def test_rate_ramp_scales_the_target_and_says_stopping() -> None:
    core = LiveCore(limits(), T, N)
    core.command(LiveCommand(Mode.JOINT, (1.0, 0, 0), 0, seq=1))
    run(core, np.zeros(N), 40)
    out = core.step(41 * T_NS, np.zeros(N), rate=0.5)
    assert out.status == LiveStatus.STOPPING and out.v[0] < 1.0


def test_a_joint_jog_is_not_scaled_by_the_tools_manipulability() -> None:
    core = LiveCore(limits(), T, N)
    core.command(LiveCommand(Mode.JOINT, (0.1, 0, 0), 0, seq=1))
    out = core.step(0, np.zeros(N), w=0.004, w_ahead=0.003)   # a twist would halt here
    assert out.status == LiveStatus.NO_WARNING and out.scale == 1.0


def test_a_tool_frame_twist_is_turned_into_the_base_frame_by_the_tools_orientation() -> None:
    """v_base = R v_tool and w_base = R w_tool, with R the tool's orientation given each cycle."""
    from rakcd.core.lie import rot
    lim = limits()
    core = LiveCore(lim, T, N)
    R = rot(math.radians(90), np.array([0.0, 0.0, 1.0]))   # tool x along base y
    cmd = LiveCommand(Mode.TWIST, (0.01, 0, 0, 0, 0.1, 0), 0, seq=1, tool_frame=True)
    u = core.target(cmd, None, R)
    assert np.allclose(u, [0, 0.01, 0, -0.1, 0, 0], atol=1e-15)
    base = LiveCommand(Mode.TWIST, (0.01, 0, 0, 0, 0.1, 0), 0, seq=2)
    assert np.allclose(core.target(base, None, R), [0.01, 0, 0, 0, 0.1, 0])
