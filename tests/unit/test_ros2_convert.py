"""The bridge's conversions (rakcd/daemon/service/ros2/convert.py): ROS commands into the control
socket's own requests (units at its edge: mm/s, deg/s, deg), the live status as MoveIt Servo's
code, the tf of one row equal to the batch's, the topic names and QoS of ROS 2's profiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="needs the 'ros2' extra: pip install 'rakcd[ros2]'")

from rakcd.core.motion.live import LiveStatus  # noqa: E402
from rakcd.core.robots.tree import tree_of  # noqa: E402
from rakcd.daemon.service.ros2 import convert as C  # noqa: E402
from rakcd.daemon.service.ros2 import dds  # noqa: E402
from rakcd.daemon.service.ros2 import msgs as M  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402


def _twist(frame: str, v=(0.01, 0.0, 0.0), w=(0.0, 0.0, 0.5)) -> M.TwistStamped:
    return M.TwistStamped(M.Header(M.Time(0, 0), frame), M.Twist(M.Vector3(*v), M.Vector3(*w)))


def test_a_base_frame_twist_is_live_cmd_in_the_sockets_units() -> None:
    for frame in ("", "base_link"):
        req = C.twist_request(_twist(frame), "base_link", "tool0")
        assert req["frame"] == "base"
        assert req["linear_mm_s"] == pytest.approx([10.0, 0.0, 0.0])
        assert req["angular_deg_s"] == pytest.approx([0.0, 0.0, math.degrees(0.5)])


def test_a_tool_frame_twist_goes_to_live_mode_in_the_tool_frame() -> None:
    req = C.twist_request(_twist("tool0", w=(0.1, 0.0, 0.0)), "base_link", "tool0")
    assert req["frame"] == "tool"
    assert req["linear_mm_s"] == pytest.approx([10.0, 0.0, 0.0], abs=1e-12)
    assert req["angular_deg_s"] == pytest.approx([math.degrees(0.1), 0.0, 0.0], abs=1e-12)


@pytest.mark.parametrize("msg,why", [
    (_twist("world"), "frame_id 'world'"),
    (_twist("", v=(math.nan, 0.0, 0.0)), "NaN"),
])
def test_a_twist_the_bridge_cannot_take_is_refused(msg, why: str) -> None:
    with pytest.raises(C.CommandRefused, match=why):
        C.twist_request(msg, "base_link", "tool0")


def test_a_joint_jog_is_live_cmd_joints_deg_s() -> None:
    names = ["a1", "a2", "a3"]
    jog = M.JointJog(M.Header(), ["a3", "a1"], [], [0.1, -0.2], 0.0)
    assert C.jog_request(jog, names) == {"joints_deg_s": pytest.approx(
        [math.degrees(-0.2), 0.0, math.degrees(0.1)])}
    for bad, why in ((M.JointJog(M.Header(), ["a9"], [], [0.1], 0.0), "'a9'"),
                     (M.JointJog(M.Header(), ["a1"], [0.1], [], 0.0), "without velocities"),
                     (M.JointJog(M.Header(), ["a1", "a2"], [], [0.1], 0.0), "2 joint names")):
        with pytest.raises(C.CommandRefused, match=why):
            C.jog_request(bad, names)


def test_a_trajectory_is_an_upload_of_absolute_joint_samples() -> None:
    pts = [M.JointTrajectoryPoint([0.0, 0.5], [], [], [], M.Duration(0, 0)),
           M.JointTrajectoryPoint([0.1, 0.4], [], [], [], M.Duration(1, 500_000_000))]
    job = C.trajectory_job(M.JointTrajectory(M.Header(), ["j2", "j1"], pts), ["j1", "j2"], "t")
    assert job["format"] == "csv" and job["name"] == "t"
    lines = job["content"].splitlines()
    assert lines[0] == "# absolute" and lines[1] == "t_s,theta1_deg,theta2_deg"
    t, a, b = map(float, lines[3].split(","))
    assert (t, a, b) == pytest.approx((1.5, math.degrees(0.4), math.degrees(0.1)))
    with pytest.raises(C.CommandRefused, match="lacks joint"):
        C.trajectory_job(M.JointTrajectory(M.Header(), ["j1"], pts), ["j1", "j2"], "t")


def test_the_live_status_as_moveit_servos_code() -> None:
    assert C.moveit_status(None) == -1 and C.moveit_status(99) == -1
    assert C.moveit_status(int(LiveStatus.HALT_FOR_SINGULARITY)) == 2
    assert C.moveit_status(int(LiveStatus.JOINT_BOUND)) == 6
    assert C.moveit_status(int(LiveStatus.COMMAND_TIMEOUT)) == 0
    assert set(C.MOVEIT_STATUS) == set(LiveStatus)


def test_one_rows_tf_is_the_batchs() -> None:
    robot = load_robot("puma562")
    tree = tree_of(robot)
    qs = np.random.default_rng(2).uniform(robot.q_min, robot.q_max, (5, robot.n))
    batch = C.tf_messages([1, 2, 3, 4, 5], tree, qs)
    for k, q in enumerate(qs):
        one = C.tf_message(k + 1, tree, q)
        for a, b in zip(one.transforms, batch[k].transforms):
            assert a.child_frame_id == b.child_frame_id and a.header == b.header
            qa = np.array([a.transform.rotation.x, a.transform.rotation.y, a.transform.rotation.z,
                           a.transform.rotation.w])
            qb = np.array([b.transform.rotation.x, b.transform.rotation.y, b.transform.rotation.z,
                           b.transform.rotation.w])
            assert np.allclose(qa, qb, atol=1e-12) or np.allclose(qa, -qb, atol=1e-12)


def test_joint_names_cover_the_servos_joints() -> None:
    assert C.joint_names(["waist", "shoulder"], 3) == ["waist", "shoulder", "joint3"]


def test_topic_names_and_qos() -> None:
    from cyclonedds.core import Policy

    assert dds.dds_topic("/joint_states") == "rt/joint_states"
    assert dds.under("/servo_node", "status") == "/servo_node/status"
    assert dds.under("/", "status") == "/status"
    assert Policy.Durability.TransientLocal in list(dds.LATCHED)
    assert Policy.Reliability.BestEffort in list(dds.SENSOR_DATA)
    assert Policy.History.KeepLast(10) in list(dds.DEFAULT)
