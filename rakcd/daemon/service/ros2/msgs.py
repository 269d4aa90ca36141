"""The ROS 2 messages the bridge and the bag speak, declared once as Cyclone DDS IDL types.

ROS 2 over Cyclone DDS (rmw_cyclonedds_cpp) is plain DDS: a ROS message ``pkg/msg/Type`` is the
IDL struct ``pkg::msg::dds_::Type_`` with the fields of its ``.msg`` definition in order, CDR
encoded (XCDR1, little endian, the 4-byte encapsulation header first). Each class below is one
such struct, field for field from the ROS 2 (Humble / Jazzy) definitions: ``float64`` is
``float64``, ``string`` ``str``, ``T[]`` ``sequence[T]``, ``byte`` ``uint8``, ``int8`` ``int8``.
tests/unit/test_ros2_msgs.py serialises each and decodes the bytes with the rosbags typestore.

Units are the messages' own: SI (m, rad, m/s, rad/s, s).
"""

# no ``from __future__ import annotations``: cyclonedds resolves the field annotations by name in
# this module, and a string "str" is not found there

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int8, int32, sequence, uint8, uint32

#: control_msgs/msg/JointJog's definition (control_msgs is not in rosbags' ROS 2 stores: the
#: bag and the tests register it from this text)
JOINT_JOG_MSG = """\
std_msgs/Header header
string[] joint_names
float64[] displacements
float64[] velocities
float64 duration
"""


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """builtin_interfaces/msg/Time: seconds and nanoseconds since the Unix epoch."""
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    """builtin_interfaces/msg/Duration: seconds and nanoseconds."""
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """std_msgs/msg/Header: the stamp and the frame the data is in."""
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    """std_msgs/msg/String."""
    data: str = ""


@dataclass
class Int8(IdlStruct, typename="std_msgs::msg::dds_::Int8_"):
    """std_msgs/msg/Int8."""
    data: int8 = 0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """geometry_msgs/msg/Vector3."""
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """geometry_msgs/msg/Quaternion (x, y, z, w)."""
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    """geometry_msgs/msg/Transform: translation (m) and rotation."""
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    """geometry_msgs/msg/TransformStamped: ``child_frame_id``'s pose in ``header.frame_id``."""
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """geometry_msgs/msg/Twist: linear (m/s) and angular (rad/s) velocity."""
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """geometry_msgs/msg/TwistStamped."""
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    """sensor_msgs/msg/JointState: per joint name, position (rad), velocity, effort."""
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    """tf2_msgs/msg/TFMessage."""
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    """diagnostic_msgs/msg/KeyValue."""
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    """diagnostic_msgs/msg/DiagnosticStatus: ``level`` OK 0, WARN 1, ERROR 2, STALE 3."""
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    """diagnostic_msgs/msg/DiagnosticArray."""
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


@dataclass
class JointJog(IdlStruct, typename="control_msgs::msg::dds_::JointJog_"):
    """control_msgs/msg/JointJog: per joint name a displacement (rad) or velocity (rad/s)."""
    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    displacements: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    duration: float64 = 0.0


@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectoryPoint_"):
    """trajectory_msgs/msg/JointTrajectoryPoint: positions (rad) at ``time_from_start``."""
    positions: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    accelerations: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectory_"):
    """trajectory_msgs/msg/JointTrajectory."""
    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    points: sequence[JointTrajectoryPoint] = field(default_factory=list)


#: the ROS type name of each message class (``pkg/msg/Type``)
ROS_TYPES: dict[type, str] = {
    cls: cls.__idl_typename__.replace("::msg::dds_::", "/msg/").rstrip("_")
    for cls in (Time, Duration, Header, String, Int8, Vector3, Quaternion, Transform,
                TransformStamped, Twist, TwistStamped, JointState, TFMessage, KeyValue,
                DiagnosticStatus, DiagnosticArray, JointJog, JointTrajectoryPoint,
                JointTrajectory)
}


def stamp(t_ns: int) -> Time:
    """A Time of ``t_ns`` nanoseconds since the Unix epoch."""
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
