"""The adaptive law: damped pseudoinverse, eq 32, eq 33, the T_J schedule and delay, the two reductions."""

import math

import numpy as np
import pytest

from rakcd.core.controller.adaptive import AdaptiveController
from rakcd.core.controller.params import ControllerError, ControllerParams
from rakcd.core.controller.pinv import beta_manipulability, beta_singular_value, damped_pseudoinverse, mismatch_norm
from rakcd.core.criteria import JointLimitAvoidance, NoCriterion
from rakcd.core.posture import Posture
from rakcd.core.robots.descriptions import load_robot
from rakcd.core.tasks import ElbowHeightTask, PositionTask

Q0 = np.radians([-45, -20, -5, 0, 50])


def case_a_posture():
    return Posture(load_robot("puma562_extra_link"), [PositionTask("tip"), ElbowHeightTask()])


def test_damped_pseudoinverse_is_eq37_and_eq35_at_zero_beta():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(4, 5))
    np.testing.assert_allclose(damped_pseudoinverse(J, 0.0), np.linalg.pinv(J), atol=1e-12)
    beta = 0.01
    np.testing.assert_allclose(damped_pseudoinverse(J, beta), J.T @ np.linalg.inv(J @ J.T + beta * np.eye(4)), atol=1e-12)
    # eq 36 with squared norms: G u minimises |u - J v|^2 + beta |v|^2
    u = rng.normal(size=4)
    v = damped_pseudoinverse(J, beta) @ u
    grad = -2 * J.T @ (u - J @ v) + 2 * beta * v
    np.testing.assert_allclose(grad, 0, atol=1e-10)


def test_beta_schedules():
    assert beta_manipulability(0.02, 0.007, 0.015) == 0.0
    assert beta_manipulability(0.0, 0.007, 0.015) == pytest.approx(0.007)
    assert beta_manipulability(0.0075, 0.007, 0.015) == pytest.approx(0.007 * 0.25)
    assert beta_singular_value(0.1, 0.01, 0.05) == 0.0
    assert beta_singular_value(0.0, 0.01, 0.05) == pytest.approx(0.01)


def test_mismatch_is_zero_for_the_exact_inverse():
    J = np.random.default_rng(1).normal(size=(3, 5))
    assert mismatch_norm(J, np.linalg.pinv(J)) < 1e-12


def test_adaptive_gain_follows_eq32_which_equals_eq31():
    post = case_a_posture()
    p = ControllerParams(alpha=1e9, sigma=0.7, diagnostics="off")
    c = AdaptiveController(post, p, Q0, NoCriterion())
    rng = np.random.default_rng(2)
    es = []
    x0 = post.x(Q0)
    for _ in range(30):
        xd = x0 + rng.normal(scale=1e-3, size=4)
        c.step(xd, np.zeros(4))
        es.append(c.e_prev.copy())
    # eq 31 (sum form) with K0 = 0
    T = p.period
    K = np.zeros((4, 4))
    KI = [np.zeros((4, 4))]
    for i in range(1, len(es)):
        KI.append(np.zeros((4, 4)))
    # solve the implicit sum recursively: K_i = K_{i-1} + T/2 [alpha(E_{i-1}E_{i-1}' + E_i E_i') - sigma (K_{i-1} + K_i)]
    for i in range(1, len(es)):
        rhs = KI[i - 1] + T / 2 * (p.alpha * (np.outer(es[i - 1], es[i - 1]) + np.outer(es[i], es[i])) - p.sigma * KI[i - 1])
        KI[i] = rhs / (1 + T / 2 * p.sigma)
    np.testing.assert_allclose(c.k_i, KI[-1], rtol=1e-10, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(c.k_i) >= -1e-9)   # stays positive semidefinite


def test_trapezoidal_integration_eq33():
    post = case_a_posture()
    c = AdaptiveController(post, ControllerParams(diagnostics="off"), Q0, JointLimitAvoidance())
    x0 = post.x(Q0)
    xd_dot = np.array([0.1, -0.05, 0.02, 0.0])
    prev_omega = np.zeros(5)
    for i in range(5):
        theta = c.theta.copy()
        nxt = c.step(x0 + xd_dot * i * 0.002, xd_dot)
        np.testing.assert_allclose(nxt, theta + 0.001 * (c.omega + prev_omega), atol=1e-15)
        prev_omega = c.omega.copy()


def _g_history(params, steps=260):
    post = case_a_posture()
    c = AdaptiveController(post, params, Q0, NoCriterion())
    x0 = post.x(Q0)
    xd_dot = np.array([0.2, 0.2, -0.1, 0.0])
    hist, thetas = [], []
    for i in range(steps):
        thetas.append(c.theta.copy())
        c.step(x0 + xd_dot * i * params.period, xd_dot)
        hist.append(c.g_hat.copy())
    return post, hist, thetas


def test_inverse_schedule_with_delay_eq39():
    p = ControllerParams(jacobian_period=0.1, delay=True, diagnostics="off")
    post, hist, thetas = _g_history(p)
    nu = 50
    g_at = lambda i: damped_pseudoinverse(post.jac(thetas[i]), 0.0)  # beta = 0 away from singularities
    # first two intervals use G(Theta_0); [2 T_J, 3 T_J) uses G computed at T_J; [3 T_J, 4 T_J) uses G at 2 T_J
    np.testing.assert_allclose(hist[10], g_at(0), atol=1e-12)
    np.testing.assert_allclose(hist[nu + 10], g_at(0), atol=1e-12)
    np.testing.assert_allclose(hist[2 * nu + 10], g_at(nu), atol=1e-12)
    np.testing.assert_allclose(hist[3 * nu + 10], g_at(2 * nu), atol=1e-12)


def test_inverse_schedule_without_delay_and_never():
    p = ControllerParams(jacobian_period=0.1, delay=False, diagnostics="off")
    post, hist, thetas = _g_history(p)
    np.testing.assert_allclose(hist[50 + 3], damped_pseudoinverse(post.jac(thetas[50]), 0.0), atol=1e-12)
    p = ControllerParams(jacobian_period=None, diagnostics="off")
    post, hist, thetas = _g_history(p)
    for i in (0, 100, 259):
        np.testing.assert_allclose(hist[i], hist[0], atol=0)


def test_reduction_ro_zero_is_the_augmented_jacobian_method():
    """r_o = 0 (no criterion, m = n): Omega = J^-1 (dXd + K E), the augmented Jacobian law."""
    robot = load_robot("puma562_extra_link")
    from rakcd.core.tasks import JointTask
    post = Posture(robot, [PositionTask("tip"), ElbowHeightTask(), JointTask(4)])
    q0 = np.radians([-45, -20, -5, 45, 50])
    c = AdaptiveController(post, ControllerParams(diagnostics="off", beta0=0.0), q0, NoCriterion())
    x0 = post.x(q0)
    xd_dot = np.array([0.1, 0.1, 0.0, -0.05, 0.0])
    c.step(x0, xd_dot)
    J = post.jac(q0)
    np.testing.assert_allclose(c.omega, np.linalg.solve(J, xd_dot), atol=1e-10)


def test_reduction_ra_zero_is_the_pseudoinverse_method():
    """r_a = 0 (end-effector rows only): Omega = G dXd + gamma (I - G J) Z, eq 3, and the null-space
    motion leaves the end effector still to first order."""
    robot = load_robot("puma562_extra_link")
    post = Posture(robot, [PositionTask("tip")])
    crit = JointLimitAvoidance()
    c = AdaptiveController(post, ControllerParams(diagnostics="off", gamma=2.0), Q0, crit)
    x0 = post.x(Q0)
    xd_dot = np.array([0.1, -0.1, 0.05])
    c.step(x0, xd_dot)
    J = post.jac(Q0)
    G = np.linalg.pinv(J)
    z = np.zeros(5)
    crit.gradient(Q0, z)
    np.testing.assert_allclose(c.omega, G @ xd_dot + 2.0 * (np.eye(5) - G @ J) @ z, atol=1e-10)
    np.testing.assert_allclose(J @ (c.omega - G @ xd_dot), 0, atol=1e-10)


def test_diagnostics_full_reports_mismatch_det_and_bound():
    post = case_a_posture()
    c = AdaptiveController(post, ControllerParams(jacobian_period=None, diagnostics="full"), Q0, JointLimitAvoidance())
    x0 = post.x(Q0)
    c.step(x0, np.zeros(4))
    assert c.diag.h_norm == pytest.approx(0.0, abs=1e-9)    # fresh inverse at Theta_0
    assert math.isnan(c.diag.det_j)                          # J is 4 x 5: no determinant
    assert c.diag.w > 0


@pytest.mark.parametrize("field, value", [("period", 0), ("alpha", -1), ("sigma", float("nan")),
                                          ("jacobian_period", 0.003), ("damping", "magic"), ("diagnostics", "all")])
def test_bad_parameters_are_refused(field, value):
    p = ControllerParams(**{field: value})
    with pytest.raises(ControllerError, match=field.split("_")[0]):
        p.validate()


# -- the numpy path's Jacobian -----------------------------------------------------------------------

def _numpy_rows(task, kin):
    """A task's rows of J by the numpy formulas: Whitney's a_j x (p - o_j) by np.cross, J_w = the axes,
    L(phi) J_w by matrix products, a unit row for a joint."""
    from rakcd.core.lie import equivalent_axis, rotvec_rate_matrix
    from rakcd.core.tasks import JointTask, OrientationTask
    from rakcd.core.tasks.rotation_vector import RotationVectorTask
    n = len(kin.q)
    jw = np.zeros((3, n))
    jw[:, :kin.rotation_joints] = kin.axes[:kin.rotation_joints].T
    if isinstance(task, JointTask):
        return np.eye(n)[task.joint - 1: task.joint]
    if isinstance(task, RotationVectorTask) or (isinstance(task, OrientationTask) and task.mode == "geometric"):
        return jw
    if isinstance(task, OrientationTask):
        return rotvec_rate_matrix(equivalent_axis(kin.rotation)) @ jw
    p, k = kin.points[task.point]
    jp = np.zeros((3, n))
    jp[:, :k] = np.cross(kin.axes[:k], p - kin.origins[:k]).T
    return jp if isinstance(task, PositionTask) else jp[2:3]


@pytest.mark.parametrize("robot_name", ["puma562", "puma562_extra_link", "puma562_dh", "iiwa14"])
def test_posture_jacobian_in_plain_floats_equals_the_numpy_formulas(robot_name):
    """Posture.jacobian (each task's rows in plain floats, stacked) = the same rows by numpy's
    cross and matrix products, every task type; each task's jacobian() is its rows."""
    from rakcd.core.tasks import JointTask, OrientationTask
    from rakcd.core.tasks.rotation_vector import RotationVectorTask
    robot = load_robot(robot_name)
    pts = robot.point_names
    tasks = [PositionTask(pts[-1]), OrientationTask(), OrientationTask(jacobian="geometric", name="g"),
             RotationVectorTask(name="rv"), JointTask(2)]
    if "elbow" in pts:
        tasks.append(ElbowHeightTask())
    post = Posture(robot, tasks)
    rng = np.random.default_rng(3)
    for _ in range(20):
        kin = robot.kinematics(rng.uniform(robot.q_min, robot.q_max))
        reference = np.vstack([_numpy_rows(t, kin) for t in tasks])
        np.testing.assert_allclose(post.jacobian(kin), reference, atol=1e-14)
        np.testing.assert_array_equal(post.jacobian(kin), np.vstack([t.jacobian(kin) for t in tasks]))


# -- the event trigger (rakcd.core.controller.trigger), pure functions -----------------------------------------------

def test_mismatch_rate_is_the_unpredicted_motion_in_thresholds():
    from rakcd.compiled._kernels import observe as compiled_observe
    from rakcd.core.controller.trigger import mismatch_rate, mismatch_rate_numpy, observe, row_inv_scale
    rng = np.random.default_rng(4)
    j_hat = rng.normal(size=(4, 5))
    dq = rng.normal(scale=1e-3, size=5)
    inv = row_inv_scale(["m", "m", "m", "rad"], 0.002, 0.035, 0.05)
    np.testing.assert_allclose(inv, 1 / (0.002 * np.array([0.035, 0.035, 0.035, 0.05])))
    assert mismatch_rate(j_hat @ dq, j_hat, dq, inv) == pytest.approx(0.0, abs=1e-12)   # J-hat predicted it all
    dx = j_hat @ dq + np.array([0.0, -0.002 * 0.07, 0.0, 0.0])    # row y moved 70 mm/s more than predicted
    assert mismatch_rate(dx, j_hat, dq, inv) == pytest.approx(2.0)
    dx = j_hat @ dq + np.array([0.0, 0.0, 0.0, 0.002 * 0.025])    # angle row at half its threshold
    assert mismatch_rate(dx, j_hat, dq, inv) == pytest.approx(0.5)
    assert mismatch_rate_numpy(dx, j_hat, dq, inv) == pytest.approx(0.5, rel=1e-12)
    # observe: the same estimate between two snapshots, and the snapshot moves on
    for fn in (observe, compiled_observe):
        x_prev, q_prev = np.zeros(4), np.zeros(5)
        assert fn(dx, x_prev, dq, q_prev, j_hat, inv) == pytest.approx(0.5, rel=1e-12)
        np.testing.assert_array_equal(x_prev, dx)
        np.testing.assert_array_equal(q_prev, dq)


def test_update_due_threshold_spacing_and_ceiling():
    from rakcd.core.controller.trigger import update_due
    assert not update_due(5, 0.99, 1, None)
    assert update_due(5, 1.0, 1, None)
    assert not update_due(3, 5.0, 4, None)           # too soon after the last one
    assert update_due(4, 5.0, 4, None)
    assert update_due(50, 0.0, 1, 50)                 # T_J is the ceiling
    assert not update_due(49, 0.0, 1, 50)


def _count(params, steps=1500):
    post = case_a_posture()
    c = AdaptiveController(post, params, Q0, JointLimitAvoidance())
    x0 = post.x(Q0)
    v = np.array([0.2, 0.2, -0.1, 0.0])
    spacing, last = [], 0
    for i in range(steps):
        c.step(x0 + v * min(i, 500) * params.period, v if i < 500 else 0 * v)
        if c.diag.updated and i:
            spacing.append(i - last)
            last = i
    return c, spacing


def test_periodic_schedule_counts_its_inversions():
    c, spacing = _count(ControllerParams(jacobian_period=0.1, diagnostics="basic"))
    assert c.inversions == 30 and set(spacing) == {50}
    c, _ = _count(ControllerParams(jacobian_period=None, diagnostics="basic"))
    assert c.inversions == 1


def test_event_schedule_updates_while_moving_and_not_at_rest():
    """A 1 s motion at 300 mm/s then rest: the trigger fires during the motion, the ceiling T_J at rest."""
    c, spacing = _count(ControllerParams(jacobian_period=None, jacobian_update="event", diagnostics="basic"))
    assert 3 <= c.inversions < 100
    assert c.diag.mismatch < 1.0                     # at rest nothing is unpredicted
    c2, spacing2 = _count(ControllerParams(jacobian_period=0.5, jacobian_update="event", diagnostics="basic"))
    assert max(spacing2) <= 250 and c2.inversions >= c.inversions
    c3, _ = _count(ControllerParams(jacobian_period=None, jacobian_update="event", event_threshold_m_s=0.005,
                                    diagnostics="basic"))
    assert c3.inversions > c.inversions               # a lower threshold updates more often


def test_event_update_is_used_at_once():
    """In event mode the new G-hat is the one in use from the cycle it is computed in (no eq 39 delay)."""
    post = case_a_posture()
    c = AdaptiveController(post, ControllerParams(jacobian_update="event", jacobian_period=0.01, diagnostics="basic"),
                           Q0, NoCriterion())
    x0 = post.x(Q0)
    v = np.array([0.2, 0.2, -0.1, 0.0])
    for i in range(12):
        theta = c.theta.copy()
        c.step(x0 + v * i * 0.002, v)
        if i == 5:                                    # the ceiling: 10 ms = 5 cycles
            assert c.diag.updated
            np.testing.assert_allclose(c.g_hat, damped_pseudoinverse(post.jac(theta), 0.0), atol=1e-12)


@pytest.mark.parametrize("field, value", [("jacobian_update", "sometimes"), ("event_threshold_m_s", 0),
                                          ("event_min_cycles", 0), ("backend", "gpu")])
def test_bad_event_and_backend_parameters_are_refused(field, value):
    with pytest.raises(ControllerError, match=field):
        ControllerParams(**{field: value}).validate()


def test_staged_numpy_update_is_bit_for_bit_the_one_shot_update():
    """The numpy backend spreads a delayed update over 3 cycles: the set-points do not change at all."""
    from rakcd.io.jobs import load_job
    from rakcd.core.motion.runs import JobRun
    from dataclasses import replace
    from pathlib import Path
    job = load_job(Path(__file__).resolve().parents[2] / "examples" / "ex1_case_a_100ms.yaml")
    job = replace(job, params=replace(job.params, backend="numpy"))
    a, b = JobRun(job, diagnostics="basic"), JobRun(job, diagnostics="basic")
    assert a.controller._staged
    b.controller._staged = False
    q = a.q.copy()
    while not a.done:
        qf = q + 1e-6                                   # measured mode: the stages include the kinematics
        q = a.step(qf)
        assert np.array_equal(q, b.step(qf))
    assert a.controller.inversions == b.controller.inversions == 30
