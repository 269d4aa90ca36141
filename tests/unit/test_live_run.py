"""The loop's live runner (rakcd/daemon/loop/runners/live.py) offline, on a fake clock: live commands
integrated into X_d / dX_d and tracked by the adaptive controller (no daemon, no servo)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rakcd.daemon.service.checker import parse
from rakcd.daemon.service.handlers.live import DEFAULT_LIVE_JOB
from rakcd.daemon.loop.runners.live import LiveRun
from rakcd.ipc.messages import LivePlan
from rakcd.ipc.shm import live_diag_names
from rakcd.core.motion.live import LiveLimits, LiveStatus, Mode
from rakcd.core.lie import rotation_error, rotvec_to_matrix

T = 0.002
START = np.radians([-45, -20, -5, 0, 50, 0])


class Clock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def make_run(robot: str = "puma562", theta0: np.ndarray = START, timeout_s: float = 0.2):
    job = parse("live", "yaml", DEFAULT_LIVE_JOB, robot, None)
    r = job.robot
    lim = LiveLimits(q_min=r.q_min, q_max=r.q_max, qd_max=r.qd_max, qdd_max=r.qdd_max,
                     timeout_s=timeout_s)
    plan = LivePlan("live", job.posture(), job.make_criterion(), job.params, theta0, T, lim)
    clock = Clock()
    return LiveRun(plan, clock=clock), clock


def drive(run: LiveRun, clock: Clock, cycles: int, mode: Mode | None = None,
          values: tuple = (), every: int = 5) -> list[float]:
    """Step ``cycles`` times, sending the command every ``every`` cycles; returns |e_pos|."""
    err = []
    for k in range(cycles):
        if mode is not None and k % every == 0:
            run.command(int(mode), values, clock.ns, k + 1)
        run.step(None, 1.0)
        err.append(float(np.linalg.norm(run.controller.diag.e[:3])))
        clock.ns += int(T * 1e9)
    return err


def test_a_twist_moves_the_desired_pose_and_the_arm_tracks_it() -> None:
    run, clock = make_run()
    x0 = run.posture.x(START)
    err = drive(run, clock, 1000, Mode.TWIST, (0.02, 0.0, -0.01, 0.0, 0.0, math.radians(10)))
    x = run.posture.x(run.q)
    assert run.status == LiveStatus.NO_WARNING
    # 2 s at 20 mm/s (less the acceleration ramp: 1 m/s^2 reaches it in 20 ms)
    assert x[0] - x0[0] == pytest.approx(0.04, abs=0.5e-3)
    assert x[2] - x0[2] == pytest.approx(-0.02, abs=0.5e-3)
    assert max(err) < 0.5e-3
    turned = rotation_error(rotvec_to_matrix(x[3:]), rotvec_to_matrix(x0[3:]))
    assert turned[2] == pytest.approx(math.radians(20), abs=math.radians(0.3))
    assert abs(turned[0]) < 1e-3 and abs(turned[1]) < 1e-3


def test_a_joint_jog_moves_that_joint_only() -> None:
    run, clock = make_run()
    drive(run, clock, 500, Mode.JOINT, (0.0, 0.0, math.radians(15), 0.0, 0.0, 0.0))
    dq = np.degrees(run.q - START)
    assert dq[2] == pytest.approx(15.0, abs=0.3)   # 1 s at 15 deg/s
    assert np.all(np.abs(np.delete(dq, 2)) < 0.05)


def test_the_timeout_brings_the_desired_pose_to_rest() -> None:
    run, clock = make_run(timeout_s=0.1)
    drive(run, clock, 200, Mode.TWIST, (0.05, 0.0, 0.0, 0.0, 0.0, 0.0))
    xs = []
    for _ in range(200):  # no new command
        run.step(None, 1.0)
        xs.append(run.xd[:3].copy())
        clock.ns += int(T * 1e9)
    v = [float(np.linalg.norm(b - a)) / T for a, b in zip(xs, xs[1:])]
    assert run.status == LiveStatus.COMMAND_TIMEOUT
    assert all(b <= a + 1e-12 for a, b in zip(v, v[1:]))
    assert v[-1] == 0.0 and max(v) <= 0.05 + 1e-9


def test_a_seven_joint_arm_and_the_diagnostics_row() -> None:
    theta0 = np.radians([0, 30, 0, -60, 0, 90, 0])
    run, clock = make_run("iiwa14", theta0)
    err = drive(run, clock, 500, Mode.TWIST, (0.0, 0.02, 0.0, 0.0, 0.0, 0.0))
    assert max(err) < 0.5e-3
    row = np.zeros(len(live_diag_names(6)))
    assert run.write_diag(row) == len(row)
    assert row[-3] == int(LiveStatus.NO_WARNING) and row[-2] == 1.0


def test_a_joint_jog_passes_the_wrist_singularity_under_joint_rules_only() -> None:
    """Joint 5 jogged at -20 deg/s through the PUMA's wrist singularity (w = 0 at theta5 = 0): a
    joint jog obeys joint-space rules (limits, speed, acceleration), so it is neither slowed nor
    halted by the tool's manipulability (a twist is: test_live_core.py)."""
    run, clock = make_run()  # PUMA wrist: w = 0.029 at theta5 = 50 deg, 0 at theta5 = 0
    seen = []
    for k in range(1500):    # 3 s of joint 5 at -20 deg/s: 50 -> -10 deg
        if k % 5 == 0:
            run.command(int(Mode.JOINT), (0, 0, 0, 0, math.radians(-20), 0), clock.ns, k + 1)
        run.step(None, 1.0)
        seen.append(run.status)
        clock.ns += int(T * 1e9)
    assert LiveStatus.DECELERATE_FOR_SINGULARITY not in seen and LiveStatus.HALT_FOR_SINGULARITY not in seen
    assert math.degrees(run.q[4]) < -5.0, math.degrees(run.q[4])   # through it and beyond


def test_a_joint_jog_on_a_7_joint_arm_moves_that_joint_not_the_others() -> None:
    """The tool pose leaves the 7th degree of freedom free: with no criterion of the job's,
    the live runner's null-space pull (JogPull) makes the free joints follow the jog."""
    theta0 = np.radians([0, 30, 0, -60, 0, 90, 0])
    run, clock = make_run("iiwa14", theta0)
    assert run.pull is not None
    drive(run, clock, 500, Mode.JOINT, (0, 0, math.radians(15), 0, 0, 0, 0))
    dq = np.degrees(run.q - theta0)
    assert 12.0 < dq[2] < 16.0, dq  # 1 s at 15 deg/s, the free joints' pull lags 0.1 s
    assert np.all(np.abs(np.delete(dq, 2)) < 1.0), dq


def test_a_joint_position_target_on_a_7_joint_arm_is_reached_by_the_arms_joints() -> None:
    """q_d is the live core's jerk-limited trajectory itself (its positions, not integrated);
    the controller tracks its tool pose and the null-space pull its free joint."""
    theta0 = np.radians([0, 30, 0, -60, 0, 90, 0])
    run, clock = make_run("iiwa14", theta0)
    target = theta0 + np.radians([10.0, 0.0, 0.0, -15.0, 0.0, 0.0, 5.0])
    run.command(int(Mode.JOINT_POSITION), tuple(target), clock.ns, 1)
    qd_path = []
    for _ in range(1000):   # 2 s, the command refreshed (no timeout)
        run.core.cmd.received_ns = clock.ns
        run.step(None, 1.0)
        qd_path.append(run.q_d.copy())
        clock.ns += int(T * 1e9)
    assert run.status == LiveStatus.NO_WARNING and run.core.mode == Mode.JOINT_POSITION
    assert run.q_d.tolist() == target.tolist()
    assert np.degrees(np.abs(run.q - target)).max() < 0.01
    step = np.abs(np.diff(np.array(qd_path), axis=0)) / T
    assert np.all(step <= run.core.limits.joint_cap + 1e-9)


def test_a_twist_then_a_joint_jog_on_a_7_joint_arm_switches_once_at_rest() -> None:
    """A joint jog sent while a twist moves a 7-joint arm: the twist decelerates to rest, then the
    jog takes over in a cycle that uses the joint-space rules (no G-hat as its joint map: that
    cycle had failed on a 7-joint arm), and the jogged joint moves."""
    theta0 = np.radians([0, 30, 0, -60, 0, 90, 0])
    run, clock = make_run("iiwa14", theta0, timeout_s=2.0)
    drive(run, clock, 200, Mode.TWIST, (0.02, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert run.core.mode == Mode.TWIST and np.any(run.core.v)
    q_before = run.q.copy()
    run.command(int(Mode.JOINT), (0, 0, math.radians(10), 0, 0, 0, 0), clock.ns, 1000)  # once:
    drive(run, clock, 400)            # the switch comes inside a cycle, when the twist is at rest
    assert run.core.mode == Mode.JOINT
    assert math.degrees(run.q[2] - q_before[2]) > 2.0
