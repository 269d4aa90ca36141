"""The ROS 2 message types of the bridge (rakcd/daemon/service/ros2/msgs.py), one test per type:
a message with every field set is serialised by cyclonedds, and the bytes are decoded by the
rosbags typestore of ROS 2 Humble and Jazzy as that ROS type, field for field."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="needs the 'ros2' extra: pip install 'rakcd[ros2]'")
pytest.importorskip("rosbags", reason="needs the 'ros2' extra: pip install 'rakcd[ros2]'")

from rosbags.typesys import Stores, get_typestore, get_types_from_msg  # noqa: E402

from rakcd.daemon.service.ros2 import msgs as M  # noqa: E402


def _stores():
    out = []
    for store in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY):
        ts = get_typestore(store)
        ts.register(get_types_from_msg(M.JOINT_JOG_MSG, "control_msgs/msg/JointJog"))
        out.append(ts)
    return out


STORES = _stores()
T = M.Time(sec=1_766_000_000, nanosec=123_456_789)
H = M.Header(stamp=T, frame_id="base_link")
TS = M.TransformStamped(header=H, child_frame_id="tool0",
                        transform=M.Transform(M.Vector3(0.1, -0.2, 0.3),
                                              M.Quaternion(0.0, 0.0, math.sin(0.3), math.cos(0.3))))
DS = M.DiagnosticStatus(level=1, name="rakcd: loop", message="late", hardware_id="sim-puma",
                        values=[M.KeyValue("lateness_p99_us", "41"), M.KeyValue("cycles", "9")])
SAMPLES = [
    M.Time(sec=5, nanosec=7),
    M.Duration(sec=-2, nanosec=500),
    H,
    M.String(data="<robot name='x'/>"),
    M.Int8(data=-1),
    M.Vector3(1.5, -2.5, 3.25),
    M.Quaternion(0.1, 0.2, 0.3, 0.9),
    TS.transform,
    TS,
    M.Twist(M.Vector3(0.01, 0.02, 0.03), M.Vector3(0.1, 0.2, 0.3)),
    M.TwistStamped(H, M.Twist(M.Vector3(0.01, 0.0, 0.0), M.Vector3(0.0, 0.0, 0.2))),
    M.JointState(H, ["waist", "shoulder"], [0.5, -1.25], [0.1, 0.2], []),
    M.TFMessage([TS, TS]),
    M.KeyValue("k", "v"),
    DS,
    M.DiagnosticArray(H, [DS, DS]),
    M.JointJog(H, ["waist"], [], [0.2], 0.05),
    M.JointTrajectoryPoint([0.1, 0.2], [0.0, 0.0], [], [], M.Duration(1, 250_000_000)),
    M.JointTrajectory(H, ["a", "b"], [M.JointTrajectoryPoint([0.1, 0.2], [], [], [],
                                                               M.Duration(0, 0)),
                                      M.JointTrajectoryPoint([0.3, 0.4], [], [], [],
                                                             M.Duration(2, 0))]),
]


def _same(ours, theirs, where: str) -> None:
    """Every field of our message equals the decoded one's (nested messages, sequences)."""
    if dataclasses.is_dataclass(ours):
        for f in dataclasses.fields(ours):
            _same(getattr(ours, f.name), getattr(theirs, f.name), f"{where}.{f.name}")
    elif isinstance(ours, list):
        theirs = list(theirs)
        assert len(ours) == len(theirs), where
        for k, (a, b) in enumerate(zip(ours, theirs)):
            _same(a, b, f"{where}[{k}]")
    elif isinstance(ours, float):
        assert float(theirs) == ours, where
    else:
        assert (theirs.item() if isinstance(theirs, np.generic) else theirs) == ours, where


@pytest.mark.parametrize("msg", SAMPLES, ids=[M.ROS_TYPES[type(m)] for m in SAMPLES])
def test_cyclonedds_bytes_decode_as_the_ros_type(msg) -> None:
    data = msg.serialize()
    assert data[:4] == b"\x00\x01\x00\x00"              # CDR, little endian (XCDR1)
    for ts in STORES:
        back = ts.deserialize_cdr(data, M.ROS_TYPES[type(msg)])
        _same(msg, back, M.ROS_TYPES[type(msg)])
        assert ts.serialize_cdr(back, M.ROS_TYPES[type(msg)]) == data   # and the same bytes back


def test_every_type_has_a_sample() -> None:
    assert {type(m) for m in SAMPLES} == set(M.ROS_TYPES)


def test_stamp_splits_nanoseconds() -> None:
    assert M.stamp(1_766_000_000_123_456_789) == M.Time(1_766_000_000, 123_456_789)
