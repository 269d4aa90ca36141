"""Every task's Jacobian against central differences of its value, on every shipped robot."""

import numpy as np
import pytest

from rakcd.criteria import JointLimitAvoidance, Manipulability, MinimalMotion
from rakcd.posture import Posture
from rakcd.robots import load_robot
from rakcd.rotations import equivalent_axis
from rakcd.tasks import ElbowHeightTask, JointTask, OrientationTask, PositionTask, TaskError


def fd_jacobian(f, q, h=1e-6):
    cols = []
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = h
        cols.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.array(cols).T


CASES = [
    ("puma562", lambda: PositionTask("plate")),
    ("puma562", lambda: OrientationTask("exact")),
    ("puma562", lambda: ElbowHeightTask()),
    ("puma562", lambda: JointTask(4)),
    ("puma562_extra_link", lambda: PositionTask("tip")),
    ("puma562_extra_link", lambda: PositionTask("wrist")),
    ("puma562_extra_link", lambda: ElbowHeightTask()),
    ("puma562_extra_link", lambda: JointTask(4)),
    ("puma562_dh", lambda: PositionTask("tip")),
    ("puma562_dh", lambda: OrientationTask("exact")),
    ("iiwa14", lambda: PositionTask("flange")),
    ("iiwa14", lambda: PositionTask("elbow")),
    ("iiwa14", lambda: OrientationTask("exact")),
    ("iiwa14", lambda: ElbowHeightTask()),
]


@pytest.mark.parametrize("robot_name, make", CASES)
def test_task_jacobian_matches_central_differences(robot_name, make):
    robot = load_robot(robot_name)
    task = make()
    task.bind(robot)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(robot.q_min * 0.8, robot.q_max * 0.8)
        kin = robot.kinematics(q)
        if isinstance(task, OrientationTask) and np.linalg.norm(equivalent_axis(kin.rotation)) > 3.0:
            continue  # FD across the pi wrap is meaningless
        num = fd_jacobian(lambda x: task.value(robot.kinematics(x)), q)
        np.testing.assert_allclose(task.jacobian(kin), num, atol=1e-6)


def test_geometric_orientation_jacobian_is_the_angular_velocity():
    robot = load_robot("puma562")
    task = OrientationTask("geometric")
    q = np.radians([10, -30, 40, 20, 35, -15])
    jw = task.jacobian(robot.kinematics(q))
    h = 1e-7
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        R0 = robot.kinematics(q).rotation
        R1 = robot.kinematics(q + dq).rotation
        W = (R1 - R0) @ R0.T / h          # skew(omega)
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], jw[:, j], atol=1e-5)


def test_posture_stacks_rows_in_order():
    robot = load_robot("puma562_extra_link")
    p = Posture(robot, [PositionTask("tip"), ElbowHeightTask(), JointTask(4)])
    assert p.row_names == ["x", "y", "z", "h", "theta4"]
    assert p.row_units == ["m", "m", "m", "m", "rad"]
    q = np.radians([-45, -20, -5, 45, 50])
    np.testing.assert_allclose(p.jac(q), fd_jacobian(p.x, q), atol=1e-6)


def test_bad_tasks_are_refused():
    robot = load_robot("puma562_extra_link")
    with pytest.raises(TaskError, match="no point"):
        PositionTask("knee").bind(robot)
    with pytest.raises(TaskError, match="does not exist"):
        JointTask(6).bind(robot)
    with pytest.raises(TaskError):
        OrientationTask("approximate")


@pytest.mark.parametrize("crit", [JointLimitAvoidance, MinimalMotion, Manipulability])
def test_criterion_gradient_matches_central_differences(crit):
    robot = load_robot("puma562_extra_link")
    c = crit()
    q0 = np.radians([-45, -20, -5, 0, 50])
    c.bind(robot, q0)
    if isinstance(c, Manipulability):
        post = Posture(robot, [PositionTask("tip"), ElbowHeightTask()])
        c.jacobian_fn = post.jac
    q = q0 + np.radians([5, -3, 7, 10, -4])
    z = np.zeros(5)
    c.gradient(q, z)
    num = fd_jacobian(lambda x: np.array([c.value(x)]), q, h=1e-5)[0]
    np.testing.assert_allclose(z, num, rtol=1e-4, atol=1e-8)


def test_joint_limit_criterion_is_eq44():
    robot = load_robot("puma562_extra_link")
    c = JointLimitAvoidance()
    c.bind(robot, np.zeros(5))
    centre = (robot.q_max + robot.q_min) / 2
    assert c.value(centre) == 0.0
    span = (robot.q_max - robot.q_min) / 2
    assert c.value(centre + span * np.array([1, 0, 0, 0, 0])) == pytest.approx(-1.0)
