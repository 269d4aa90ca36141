"""The set-points' acceleration bound (rakcd/core/motion/shaping.py) and what it does to the paper's runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rakcd.compiled import backend
from rakcd.core.motion.runs import JobRun
from rakcd.core.motion.shaping import ACCEL_SHARE, AccelLimiter, accel_ratio
from rakcd.io.jobs import load_job
from rakcd.offline.simulate import simulate

EX = Path(__file__).resolve().parents[2] / "examples"
T = 0.002


def test_accel_ratio_is_the_second_difference_over_the_limit():
    q_prev, q, q_next = np.zeros(2), np.array([0.001, 0.0]), np.array([0.003, 0.0])
    # d = 0.003 - 0.002 + 0 = 0.001 rad -> 250 rad/s^2 on joint 1; limit 100 rad/s^2
    assert accel_ratio(q_next, q, q_prev, np.array([100.0, np.inf]), T) == pytest.approx(2.5)


def test_a_step_within_the_bound_is_untouched():
    lim = AccelLimiter(np.array([10.0, 10.0]), T, np.zeros(2))
    q = np.zeros(2)
    q_next = np.array([0.5 * 10.0 * ACCEL_SHARE * T * T, 0.0])
    want = q_next.copy()
    assert not lim.apply(q_next, q)
    assert np.array_equal(q_next, want) and lim.limited == 0


def test_a_velocity_jump_is_scaled_to_the_bound_in_its_own_direction():
    qdd = np.array([10.0, 20.0, np.inf])
    lim = AccelLimiter(qdd, T, np.zeros(3))
    q = np.zeros(3)
    q_next = np.array([1e-3, -1e-3, 5e-3])               # from rest: d = q_next
    assert lim.apply(q_next, q)
    a = np.abs(q_next) / (T * T)
    assert a[0] == pytest.approx(ACCEL_SHARE * qdd[0])   # the binding joint at the bound
    assert a[1] < ACCEL_SHARE * qdd[1]
    np.testing.assert_allclose(q_next / q_next[0], [1.0, -1.0, 5.0])   # one factor on the change
    assert lim.ratio == pytest.approx(1e-3 / (ACCEL_SHARE * 10.0 * T * T))


def test_the_limiter_remembers_the_stream():
    lim = AccelLimiter(np.array([10.0]), T, np.zeros(1))
    bound = ACCEL_SHARE * 10.0 * T * T
    q, qs = np.zeros(1), [np.zeros(1)]
    for _ in range(100):                                  # ask for 1 rad/s at once; get a ramp
        q_next = q + 1.0 * T
        lim.apply(q_next, q)
        qs.append(q_next.copy())
        q = q_next
    d2 = np.diff(np.array(qs)[:, 0], 2)
    assert np.all(np.abs(d2) <= bound * (1 + 1e-12))
    assert np.diff(np.array(qs)[:, 0])[-1] == pytest.approx(1.0 * T)   # reached the speed


def test_restrict_takes_the_lower_limit_and_bad_limits_are_refused():
    lim = AccelLimiter(np.array([10.0, 10.0]), T, np.zeros(2))
    lim.restrict(np.array([5.0, 50.0]), T)
    np.testing.assert_allclose(lim.bound, ACCEL_SHARE * np.array([5.0, 10.0]) * T * T)
    with pytest.raises(ValueError):
        AccelLimiter(np.array([0.0, 1.0]), T, np.zeros(2))
    with pytest.raises(ValueError):
        AccelLimiter(np.array([1.0]), T, np.zeros(2))


@pytest.mark.parametrize("name", ["ex1_case_a_100ms", "ex1_case_b_100ms", "ex2_spiral_circle"])
def test_the_paper_runs_stay_within_the_acceleration_limits_and_keep_their_accuracy(name):
    """Unbounded, the G-hat updates make steps of 2.9-5.7x a joint's limit; bounded, no step
    passes ACCEL_SHARE of it, and no row's max error grows by more than 12 %."""
    job = load_job(EX / f"{name}.yaml")
    qdd = np.asarray(job.robot.qdd_max)
    out = {}
    for shape in (False, True):
        r = simulate(job, diagnostics="basic", fast=False, shape=shape)
        q = r.telemetry["q"]
        ratio = np.abs(np.diff(q, 2, axis=0)) / (T * T) / qdd
        out[shape] = ratio.max(), [c["max_abs_error"] for c in r.summary["components"]]
    assert out[False][0] > 2.5
    assert out[True][0] <= ACCEL_SHARE + 1e-9
    for before, after in zip(out[False][1], out[True][1]):
        assert after <= 1.12 * before + 1e-3


def test_a_run_paused_at_once_comes_to_rest_without_winding_up():
    """rate 1 -> 0 in one cycle (the daemon ramps; this is the worst case): the bounded stream
    decelerates, K_I is held while it does (anti-windup), the arm is at rest within 0.6 s."""
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    run = JobRun(job)
    for _ in range(200):
        run.step()
    k0 = run.controller.diag.k_norm
    qs = [run.q.copy()]
    for _ in range(300):
        qs.append(run.step(rate=0.0).copy())
    v = np.abs(np.diff(np.array(qs), axis=0)).max(axis=1) / T
    assert v[-1] < 1e-3 and run.controller.diag.k_norm < 3 * k0
    ratio = np.abs(np.diff(np.array(qs), 2, axis=0)) / (T * T) / np.asarray(job.robot.qdd_max)
    assert ratio.max() <= ACCEL_SHARE + 1e-9


def test_a_limit_declared_within_the_wires_rounding_leaves_the_bound_as_it_was():
    """A servo declaring the model's limits (rounded to 0.01 rad/s^2 on the wire) keeps the
    daemon's stream equal to the offline run's; a lower one tightens it."""
    qdd = np.radians([1000.0, 1000.0])
    lim = AccelLimiter(qdd, T, np.zeros(2))
    before = lim.bound.copy()
    lim.restrict(np.round(qdd, 2), T, resolution=0.01)
    assert np.array_equal(lim.bound, before)
    lim.restrict(np.array([10.0, 100.0]), T, resolution=0.01)
    np.testing.assert_allclose(lim.bound, [ACCEL_SHARE * 10.0 * T * T, before[1]])


def test_the_upload_check_bounds_the_set_points_by_the_servos_declared_limits():
    """A servo declaring 5 % of the PUMA's acceleration limits: Case A is refused at upload with
    the time (the loop would have stopped it 0.4 s into the motion); the model's own limits,
    rounded as the wire rounds them, pass."""
    from rakcd.core.motion.check import check_job
    job = load_job(EX / "ex1_case_a_100ms.yaml")
    qdd = np.asarray(job.robot.qdd_max)
    low = check_job(job, qdd_max=0.05 * qdd)
    assert not low.ok and "too fast" in low.reason and 0.1 < low.t_fail < 1.0
    assert check_job(job, qdd_max=np.round(qdd, 2)).ok


def test_a_joint_driven_at_its_limit_stops_on_it_within_the_bound():
    """Asked for 2 rad/s straight at a limit 0.3 rad away: the stream decelerates on the braking
    curve (at most BRAKE_SHARE x qdd_max) and stops at the limit, never past it."""
    from rakcd.core.motion.shaping import BRAKE_SHARE
    qdd = np.array([20.0])
    lim = AccelLimiter(qdd, T, np.zeros(1), q_min=np.array([-1.0]), q_max=np.array([0.3]))
    q, qs = np.zeros(1), [np.zeros(1)]
    for _ in range(600):
        q_next = q + 2.0 * T
        lim.apply(q_next, q)
        qs.append(q_next.copy())
        q = q_next
    x = np.array(qs)[:, 0]
    assert x.max() <= 0.3 + 1e-12 and x[-1] == pytest.approx(0.3, abs=1e-3)
    a = np.abs(np.diff(x, 2)) / (T * T)
    assert a.max() <= ACCEL_SHARE * qdd[0] * (1 + 1e-9)
    decel = -np.diff(x, 2)[np.diff(x, 2) < 0] / (T * T)
    assert decel.max() <= max(BRAKE_SHARE, ACCEL_SHARE) * qdd[0] * (1 + 1e-9)


@pytest.mark.skipif(not backend.available(), reason="the C kernels are not built")
def test_the_compiled_bound_is_the_python_one_bit_for_bit() -> None:
    """AccelLimiter on the compiled path (rakcd.compiled._kernels.shape_step) and on the Python
    one: the same set-points, the same ratio and the same count of limited steps, over random
    streams that hit the bound and the braking curve toward both joint limits."""
    rng = np.random.default_rng(7)
    n = 6
    qdd = np.array([8.0, 8.0, 10.0, 30.0, 30.0, np.inf])
    lo, hi = np.full(n, -1.0), np.full(n, 1.0)
    lo[4], hi[4] = -np.inf, np.inf
    for trial in range(20):
        q0 = rng.uniform(-0.9, 0.9, n)
        ref = AccelLimiter(qdd, 0.002, q0, q_min=lo, q_max=hi)
        fast = AccelLimiter(qdd, 0.002, q0, q_min=lo, q_max=hi, compiled=True)
        assert fast._kernel is not None and ref._kernel is None
        if trial % 3 == 0:   # the servo's tighter limits
            for s in (ref, fast):
                s.restrict(qdd * 0.5, 0.002, q_min=lo * 0.9, q_max=hi * 0.9)
        q = q0.copy()
        v = rng.normal(0, 0.004, n)
        for _ in range(300):
            v += rng.normal(0, 0.002, n)
            a, b = q + v, q + v
            la, lb = ref.apply(a, q), fast.apply(b, q)
            assert la == lb and ref.ratio == fast.ratio
            assert np.array_equal(a, b), (a, b)
            assert np.array_equal(ref.q_prev, fast.q_prev)
            v = a - q
            q = a
        assert ref.limited == fast.limited and ref.limited > 0
