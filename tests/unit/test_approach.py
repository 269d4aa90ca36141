"""Getting to a job's start (rakcd.core.motion.approach): the first target's distance from the
arm, joints for it, and the approach move's duration within half the limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rakcd.core.job.parse import parse_job
from rakcd.core.motion.approach import (APPROACH_SHARE, MIN_APPROACH_S, approach_duration, approach_joints,
                                        first_target, start_offset)
from rakcd.core.motion.check import check_job

JOB = """name: abs
robot: iiwa14
tasks:
  - {{type: position, point: flange}}
  - {{type: orientation}}
trajectory:
  - {{type: samples, rows: [x, y, z, rx, ry, rz], absolute: true, samples: {samples}}}
duration_s: 2.5
"""
HERE = np.radians([0, 30, 0, -60, 0, 70, 0])
THERE = np.radians([15, 40, -10, -70, 10, 60, 5])


def _job(at: np.ndarray):
    from rakcd.io.robots import load_robot
    from rakcd.core.posture import Posture
    from rakcd.core.tasks import PositionTask, RotationVectorTask
    x = Posture(load_robot("iiwa14"), [PositionTask("flange"), RotationVectorTask()]).x(at)
    p, r = x[:3] * 1000, np.degrees(x[3:])
    rows = [[0.0, *p, *r], [2.0, p[0] + 30, p[1], p[2] - 20, *r]]
    return parse_job(JOB.format(samples=[[round(float(v), 6) for v in row] for row in rows]), "abs.yaml")


def test_the_first_target_far_from_the_arm_is_named_with_its_distance() -> None:
    job = _job(THERE)
    off = start_offset(job.posture(), job.make_trajectory(), HERE, job.row_units, job.row_names,
                       job.max_error_m, job.max_error_rad)
    assert off is not None and off.row in job.row_names and off.error > off.limit
    assert "from where the arm is" in off.text()
    assert start_offset(job.posture(), job.make_trajectory(), THERE, job.row_units, job.row_names,
                        job.max_error_m, job.max_error_rad) is None
    res = check_job(job, HERE)
    assert not res.ok and res.start_offset and "--approach" in res.reason and res.t_fail == 0.0
    assert check_job(job, THERE).ok


def test_the_joints_found_put_the_posture_on_the_first_target() -> None:
    job = _job(THERE)
    post = job.posture()
    xd0 = first_target(job.make_trajectory(), post.x(HERE))
    r = job.robot
    q = approach_joints(post, xd0, HERE, np.asarray(r.q_min), np.asarray(r.q_max))
    assert q is not None
    assert np.abs(post.error(xd0, post.x(q))).max() < 1e-7
    assert np.all(q >= r.q_min) and np.all(q <= r.q_max)


def test_an_unreachable_target_gives_none() -> None:
    job = _job(THERE)
    post = job.posture()
    xd0 = first_target(job.make_trajectory(), post.x(HERE))
    xd0[:3] = [3.0, 0.0, 0.0]                      # 3 m away: beyond the arm
    r = job.robot
    assert approach_joints(post, xd0, HERE, np.asarray(r.q_min), np.asarray(r.q_max), iterations=60) is None


def test_the_approach_keeps_half_the_speed_and_acceleration_limits() -> None:
    q0, q1 = np.zeros(3), np.radians([90.0, -30.0, 5.0])
    vmax, amax = np.radians([90.0, 90.0, 90.0]), np.radians([180.0, 180.0, 180.0])
    t = approach_duration(q0, q1, vmax, amax)
    dq = np.abs(q1 - q0)
    assert np.all(2 * dq / t <= APPROACH_SHARE * vmax + 1e-12)
    assert np.all(2 * math.pi * dq / t ** 2 <= APPROACH_SHARE * amax + 1e-12)
    assert approach_duration(q0, q0 + 1e-4, vmax) == pytest.approx(MIN_APPROACH_S)


def test_a_start_deg_that_disagrees_with_the_first_target_is_refused_before_any_move() -> None:
    """``start_deg`` is where ``--approach`` takes the arm: a job whose first target is beyond its
    tracking limit from the pose of its own start_deg could never start there, so the check
    refuses it wherever the arm is (not the approach's "bring the arm to the start"), and
    ``rakc sim``'s summary warns of it."""
    from dataclasses import replace
    from rakcd.offline.simulate import simulate

    job = _job(THERE)
    wrong = replace(job, theta0=HERE)                      # start_deg: HERE, first target: THERE
    for arm in (HERE, THERE):
        res = check_job(wrong, arm)
        assert not res.ok and not res.start_offset, res
        assert "start_deg and its first target disagree" in res.reason and "from the pose of its start_deg" in res.reason
    assert check_job(replace(job, theta0=THERE), HERE).start_offset    # consistent: the approach's case
    assert any("from the start pose" in w for w in simulate(wrong, diagnostics="basic").summary["warnings"])
    assert not any("start pose" in w for w in simulate(replace(job, theta0=THERE), diagnostics="basic").summary["warnings"])
