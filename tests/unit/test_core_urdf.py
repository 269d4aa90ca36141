"""URDF robots on URDFs nobody here wrote: Panda, UR5 and Kinova Jaco 2 (example-robot-data),
the KUKA iiwa 14 (rtb-data). Forward kinematics and every task Jacobian cross-checked against
Pinocchio to 1e-9 over random joints, and against central differences; limits, refusals, tool and
base frames, pickling, the lean import, and Panda jobs run offline."""

import importlib.metadata
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra: pip install 'rakcd[urdf]'")
pin = pytest.importorskip("pinocchio", reason="needs the test extra's URDF reference (pin)")
rtbdata = pytest.importorskip("rtbdata", reason="needs the test extra's URDF reference (rtb-data)")

from rakcd.core.posture import Posture  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402 (reads the URDF files of the tests)
from rakcd.core.robots import FramedRobot, RobotError, SerialChain  # noqa: E402
from rakcd.core.robots.frames import frame_from_spec  # noqa: E402
from rakcd.core.lie import equivalent_axis, rotvec_to_matrix  # noqa: E402
from rakcd.core.tasks import ElbowHeightTask, JointTask, OrientationTask, PositionTask, RotationVectorTask  # noqa: E402

try:
    ERD = Path(importlib.metadata.distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots"))
except importlib.metadata.PackageNotFoundError:
    pytest.skip("example-robot-data (test extra) is not installed", allow_module_level=True)
PANDA = ERD / "panda_description/urdf/panda.urdf"
UR5 = ERD / "ur_description/urdf/ur5_robot.urdf"
JACO = ERD / "kinova_description/robots/kinova.urdf"
IIWA = Path(rtbdata.__file__).parent / "xacro/kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf"

#: (id, file, base link, tip link, a mid-chain link for the point and height tasks)
ARMS = [
    ("panda", PANDA, "panda_link0", "panda_link8", "panda_link4"),
    ("ur5", UR5, "base_link", "tool0", "forearm_link"),
    ("iiwa14", IIWA, "base_link", "tool0", "link_4"),
    ("jaco2", JACO, "base", "j2s6s200_end_effector", "j2s6s200_link_3"),     # continuous joints 1, 4, 6
]
ATOL = 1e-9


def fd_jacobian(f, q, h=1e-6):
    cols = []
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = h
        cols.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.array(cols).T


class Pin:
    """Pinocchio's model of the same file: placements and frame Jacobians relative to our base link."""

    def __init__(self, path: Path, robot, base: str) -> None:
        self.m = pin.buildModelFromUrdf(str(path))
        self.d = self.m.createData()
        self.idx = [self.m.joints[self.m.getJointId(name)].idx_q for name in robot.joint_names]
        self.unbounded = [self.m.joints[self.m.getJointId(name)].nq == 2 for name in robot.joint_names]  # (cos, sin)
        self.cols = [self.m.joints[self.m.getJointId(name)].idx_v for name in robot.joint_names]
        self.base = base

    def at(self, q: np.ndarray) -> None:
        qp = pin.neutral(self.m)
        for i, v, unbounded in zip(self.idx, q, self.unbounded):
            if unbounded:
                qp[i], qp[i + 1] = math.cos(v), math.sin(v)
            else:
                qp[i] = v
        pin.computeJointJacobians(self.m, self.d, qp)
        pin.updateFramePlacements(self.m, self.d)
        self._bMo = self.d.oMf[self.m.getFrameId(self.base)].inverse()

    def placement(self, link: str):
        return self._bMo * self.d.oMf[self.m.getFrameId(link)]

    def jacobian(self, link: str) -> np.ndarray:
        """6 x n: linear velocity of the link origin and angular velocity, in our base frame."""
        J = pin.getFrameJacobian(self.m, self.d, self.m.getFrameId(link), pin.LOCAL_WORLD_ALIGNED)[:, self.cols]
        R = self._bMo.rotation
        return np.vstack([R @ J[:3], R @ J[3:]])


def load(path, base, tip, **extra):
    return load_robot({"urdf": str(path), "base": base, "tip": tip, **extra})


def random_joints(robot, rng, k=25):
    return [rng.uniform(robot.q_min, robot.q_max) for _ in range(k)]


@pytest.mark.parametrize("arm, path, base, tip, mid", ARMS, ids=[a[0] for a in ARMS])
def test_forward_kinematics_equals_pinocchio(arm, path, base, tip, mid):
    robot = load(path, base, tip)
    assert isinstance(robot, SerialChain) and robot.dh_params() is None
    ref = Pin(path, robot, base)
    rng = np.random.default_rng(1)
    links = [p for p in robot.point_names if p != "tip"]
    for q in random_joints(robot, rng):
        kin = robot.kinematics(q)
        ref.at(q)
        for link in links:
            np.testing.assert_allclose(kin.point(link), ref.placement(link).translation, atol=ATOL)
        np.testing.assert_allclose(kin.point("tip"), ref.placement(tip).translation, atol=ATOL)
        np.testing.assert_allclose(kin.rotation, ref.placement(tip).rotation, atol=ATOL)


@pytest.mark.parametrize("arm, path, base, tip, mid", ARMS, ids=[a[0] for a in ARMS])
def test_every_task_jacobian_equals_pinocchio(arm, path, base, tip, mid):
    robot = load(path, base, tip)
    ref = Pin(path, robot, base)
    tasks = {"tip": PositionTask("tip"), "mid": PositionTask(mid, name="mid"), "height": ElbowHeightTask(mid),
             "rotvec": RotationVectorTask(), "exact": OrientationTask("exact"), "geometric": OrientationTask("geometric"),
             "joint": JointTask(3)}
    for t in tasks.values():
        t.bind(robot)
    rng = np.random.default_rng(2)
    for q in random_joints(robot, rng):
        kin = robot.kinematics(q)
        ref.at(q)
        j_tip, j_mid = ref.jacobian(tip), ref.jacobian(mid)
        R = ref.placement(tip).rotation
        np.testing.assert_allclose(tasks["tip"].jacobian(kin), j_tip[:3], atol=ATOL)
        np.testing.assert_allclose(tasks["mid"].jacobian(kin), j_mid[:3], atol=ATOL)
        np.testing.assert_allclose(tasks["height"].jacobian(kin), j_mid[2:3], atol=ATOL)
        np.testing.assert_allclose(tasks["rotvec"].jacobian(kin), j_tip[3:], atol=ATOL)
        np.testing.assert_allclose(tasks["geometric"].jacobian(kin), j_tip[3:], atol=ATOL)
        np.testing.assert_allclose(tasks["joint"].jacobian(kin), np.eye(robot.n)[2:3], atol=0)
        # rotation vector: Pinocchio's log3 names the same rotation
        np.testing.assert_allclose(rotvec_to_matrix(tasks["rotvec"].value(kin)), rotvec_to_matrix(pin.log3(R)), atol=ATOL)
        phi = equivalent_axis(kin.rotation)
        if np.linalg.norm(phi) < 3.0:     # eqs 55-57's exact Jacobian: d log(R)/dq = Jlog3(R) R^T J_w
            np.testing.assert_allclose(tasks["exact"].jacobian(kin), pin.Jlog3(R) @ R.T @ j_tip[3:], atol=1e-8)


@pytest.mark.parametrize("arm, path, base, tip, mid", ARMS, ids=[a[0] for a in ARMS])
def test_task_jacobians_match_central_differences(arm, path, base, tip, mid):
    robot = load(path, base, tip)
    rng = np.random.default_rng(3)
    for task in (PositionTask("tip"), PositionTask(mid, name="mid"), ElbowHeightTask(mid), OrientationTask("exact")):
        task.bind(robot)
        for q in random_joints(robot, rng, 8):
            kin = robot.kinematics(q)
            if isinstance(task, OrientationTask) and np.linalg.norm(equivalent_axis(kin.rotation)) > 3.0:
                continue
            num = fd_jacobian(lambda x: task.value(robot.kinematics(x)), q)
            np.testing.assert_allclose(task.jacobian(kin), num, atol=1e-6)
    # rotation-vector task: the error log(R_d R^T) moves by -J dq at zero error
    task = RotationVectorTask()
    for q in random_joints(robot, rng, 8):
        Rd = robot.kinematics(q).rotation
        num = fd_jacobian(lambda x: task.error(task.value(robot.kinematics(q)), task.value(robot.kinematics(x))), q)
        np.testing.assert_allclose(num, -task.jacobian(robot.kinematics(q)), atol=1e-6)
        assert np.allclose(rotvec_to_matrix(task.value(robot.kinematics(q))), Rd, atol=1e-12)


def test_tool_and_base_frames_equal_pinocchio_with_an_added_frame():
    base_spec = {"xyz_mm": [200, -100, 750], "rpy_deg": [0, 0, 90]}
    tool_spec = {"xyz_mm": [0, 0, 103.4], "rpy_deg": [0, 0, -45]}          # Franka hand TCP
    robot = load(PANDA, "panda_link0", "panda_link8", tool=tool_spec, base_frame=base_spec)
    assert isinstance(robot, FramedRobot) and "tool" in robot.point_names and robot.tip_point == "tool"
    plain = load(PANDA, "panda_link0", "panda_link8")
    ref = Pin(PANDA, plain, "panda_link0")
    T_b, T_t = frame_from_spec(base_spec, "b"), frame_from_spec(tool_spec, "t")
    f8 = ref.m.getFrameId("panda_link8")
    fr = ref.m.frames[f8]
    ref.m.addFrame(pin.Frame("tcp", fr.parentJoint, f8, fr.placement * pin.SE3(T_t[:3, :3], T_t[:3, 3]), pin.FrameType.OP_FRAME))
    ref.d = ref.m.createData()
    Rb = T_b[:3, :3]
    rng = np.random.default_rng(4)
    for q in random_joints(plain, rng, 15):
        kin = robot.kinematics(q)
        ref.at(q)
        tcp = ref.placement("tcp")
        np.testing.assert_allclose(kin.point("tool"), Rb @ tcp.translation + T_b[:3, 3], atol=ATOL)
        np.testing.assert_allclose(kin.rotation, Rb @ tcp.rotation, atol=ATOL)
        J = ref.jacobian("tcp")
        np.testing.assert_allclose(PositionTask("tool").jacobian(kin), Rb @ J[:3], atol=ATOL)
        np.testing.assert_allclose(RotationVectorTask().jacobian(kin), Rb @ J[3:], atol=ATOL)
        # the point tasks still differentiate their values
        num = fd_jacobian(lambda x: robot.kinematics(x).point("tool"), q)
        np.testing.assert_allclose(PositionTask("tool").jacobian(kin), num, atol=1e-6)


def test_limits_come_from_the_urdf_and_joint_limits_yaml_only_tightens(tmp_path):
    robot = load(PANDA, "panda_link0", "panda_link8")
    assert robot.n == 7 and robot.joint_names[0] == "panda_joint1"
    np.testing.assert_allclose(robot.q_min[[0, 3, 5]], [-2.8973, -3.0718, -0.0175])
    np.testing.assert_allclose(robot.q_max[[0, 3, 5]], [2.8973, -0.0698, 3.7525])
    np.testing.assert_allclose(robot.qd_max, [2.175] * 4 + [2.61] * 3)
    assert np.all(np.isinf(robot.qdd_max))                      # a URDF has no acceleration field
    (tmp_path / "joint_limits.yaml").write_text(
        "joint_limits:\n"
        + "".join(f"  panda_joint{j}: {{has_acceleration_limits: true, max_acceleration: {a}}}\n"
                  for j, a in zip(range(1, 8), [15, 7.5, 10, 12.5, 15, 20, 20]))
        + "  panda_joint1: {has_acceleration_limits: true, max_acceleration: 15, has_velocity_limits: true, max_velocity: 1.0,"
          " has_position_limits: true, min_position: -5.0, max_position: 2.0}\n")
    limited = load(PANDA, "panda_link0", "panda_link8", joint_limits=str(tmp_path / "joint_limits.yaml"))
    np.testing.assert_allclose(limited.qdd_max, [15, 7.5, 10, 12.5, 15, 20, 20])
    assert limited.qd_max[0] == 1.0 and limited.q_max[0] == 2.0 and limited.q_min[0] == pytest.approx(-2.8973)


def test_continuous_joints_get_bounded_limits():
    jaco = load(JACO, "base", "j2s6s200_end_effector")
    np.testing.assert_allclose(np.degrees(jaco.q_min[[0, 3, 5]]), -360.0)
    np.testing.assert_allclose(np.degrees(jaco.q_max[[0, 3, 5]]), 360.0)
    assert jaco.q_min[1] == pytest.approx(0.820304748437)


def test_what_cannot_be_a_chain_is_refused_by_name(tmp_path):
    with pytest.raises(RobotError, match="prismatic"):
        load(PANDA, "panda_link0", "panda_leftfinger")
    with pytest.raises(RobotError, match="no link 'panda_link9'"):
        load(PANDA, "panda_link0", "panda_link9")
    with pytest.raises(RobotError, match="is not below"):
        load(PANDA, "panda_link5", "panda_link2")
    with pytest.raises(RobotError, match="branches at link 'panda_hand'.*name tip"):
        load_robot({"urdf": str(PANDA)})
    with pytest.raises(RobotError, match="no such URDF"):
        load_robot({"urdf": str(tmp_path / "nothing.urdf")})
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(RobotError, match="cannot read URDF"):
        load_robot({"urdf": str(tmp_path / "bad.urdf")})
    with pytest.raises(RobotError, match="robot.tool.xyz_mm"):
        load(PANDA, "panda_link0", "panda_link8", tool={"xyz_mm": [0, 0]})
    with pytest.raises(RobotError, match="robot.colour"):
        load_robot({"urdf": str(PANDA), "colour": "red"})


def test_urdf_robot_pickles_and_the_fast_path_declines_it():
    from rakcd.core.criteria import NoCriterion
    from rakcd.compiled.backend import make_plan
    robot = load(PANDA, "panda_link0", "panda_link8", tool={"xyz_mm": [0, 0, 100]})
    back = pickle.loads(pickle.dumps(robot))
    q = np.radians([0, -30, 0, -120, 0, 90, 45])
    np.testing.assert_array_equal(back.kinematics(q).point("tool"), robot.kinematics(q).point("tool"))
    assert make_plan(Posture(robot, [PositionTask("tool")]), NoCriterion()) is None


def test_importing_the_models_loads_no_parser():
    code = ("import sys, pickle, rakcd.core.robots, rakcd.core.tasks, rakcd.core.posture; robot = pickle.loads(sys.stdin.buffer.read()); "
            "robot.kinematics([0.1] * robot.n); "
            "print(sorted(m for m in ('yaml', 'scipy', 'yourdfpy', 'lxml', 'pinocchio', 'trimesh') if m in sys.modules))")
    data = pickle.dumps(load(IIWA, "base_link", "tool0"))
    out = subprocess.run([sys.executable, "-c", code], input=data, capture_output=True, timeout=120)
    assert out.returncode == 0, out.stderr.decode()
    assert out.stdout.decode().strip() == "[]"


def test_dh_and_urdf_give_one_chain_type():
    from rakcd.core.robots import DHRobot
    dh, urdf = load_robot("iiwa14"), load(IIWA, "base_link", "tool0")
    assert isinstance(dh, DHRobot) and isinstance(dh, SerialChain) and type(urdf) is SerialChain
    # the same arm, two descriptions: the published DH table and KUKA's URDF agree at the flange within
    # the URDF's 0.44 mm joint-axis offsets, for zero joints (their zero poses coincide: arm straight up)
    np.testing.assert_allclose(dh.kinematics(np.zeros(7)).point("flange"), urdf.kinematics(np.zeros(7)).point("tip"), atol=1e-9)


PANDA_JOB = """
name: panda tool-down
robot:
  urdf: {urdf}
  base: panda_link0
  tip: panda_link8
  tool: {{xyz_mm: [0, 0, 103.4], rpy_deg: [0, 0, -45]}}
  base_frame: {{xyz_mm: [0, 0, 750]}}
start_deg: [0, -30, 0, -150, 0, 120, 45]
tasks:
  - {{type: position}}
  - {{type: orientation}}
criterion: joint_limits
trajectory:
  - {{type: cycloidal, rows: [x, y, z], by: [100, 150, -100], duration_s: 2}}
duration_s: 2.5
"""


def test_a_panda_job_from_its_urdf_runs_offline(tmp_path):
    from rakcd.io.jobs import load_job
    from rakcd.offline.simulate import simulate
    link = tmp_path / "panda.urdf"
    link.symlink_to(PANDA)
    (tmp_path / "job.yaml").write_text(PANDA_JOB.format(urdf="panda.urdf"))       # relative to the job file
    job = load_job(tmp_path / "job.yaml")
    assert job.robot.n == 7 and job.row_names == ["x", "y", "z", "rx", "ry", "rz"]
    assert job.task_specs[0].point == "tool"
    assert job.robot_name == "panda.urdf:panda_link0:panda_link8"            # as the job names it
    back = load_robot(job.robot_name, base_dir=tmp_path)                      # relative to the job file
    np.testing.assert_array_equal(back.kinematics(job.theta0).point("tip"), load(PANDA, "panda_link0", "panda_link8").kinematics(job.theta0).point("tip"))
    res = simulate(job)
    assert not res.summary["diverged"]
    e = res.telemetry["err_cmd"]
    assert np.max(np.linalg.norm(e[:, :3], axis=1)) * 1e3 < 0.5
    assert np.degrees(np.max(np.linalg.norm(e[:, 3:], axis=1))) < 0.1
    x0 = res.telemetry["x"][0]
    assert x0[2] > 0.75                                       # the base frame lifts the arm onto a 750 mm table
    z_tool = rotvec_to_matrix(x0[3:])[:, 2]
    assert math.degrees(math.acos(-z_tool[2])) < 1.0           # this start points the hand down


def test_bad_joint_limits_files_are_refused_without_echoing_them(tmp_path):
    bad = tmp_path / "limits.yaml"
    bad.write_text("secret: [unclosed\n")
    with pytest.raises(RobotError, match="not a joint_limits YAML file") as info:
        load(PANDA, "panda_link0", "panda_link8", joint_limits=str(bad))
    assert "secret" not in str(info.value)
    bad.write_text("joint_limits: {panda_joint9: {max_acceleration: 3}}\n")
    with pytest.raises(RobotError, match="not on the chain: panda_joint9"):
        load(PANDA, "panda_link0", "panda_link8", joint_limits=str(bad))
    bad.write_text("joint_limits: {panda_joint1: {has_acceleration_limits: true, max_acceleration: -3}}\n")
    with pytest.raises(RobotError, match="must be positive"):
        load(PANDA, "panda_link0", "panda_link8", joint_limits=str(bad))
