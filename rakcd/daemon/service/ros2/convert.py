"""The arm's state as ROS 2 messages, and ROS 2 commands as the control socket's requests.

Pure (no DDS, no clock): the bridge (:mod:`.bridge`) and the bag export (:mod:`.bag`) build their
messages here, so a message on the wire and one in a bag are the same bytes for the same row.

State -> messages (SI, the messages' units):

- :func:`joint_state`: sensor_msgs/JointState of the servo's joints, the model's joint names
  (the URDF's for a URDF arm; ``jointK`` for a servo joint the model does not drive);
- :func:`tf_message`: tf2_msgs/TFMessage, one transform per joint of the arm's tree
  (:mod:`rakcd.core.robots.tree`): every link from the base to the tool;
- :func:`moveit_status`: the live status as MoveIt Servo's ``StatusCode`` (std_msgs/Int8).

Commands -> requests (the socket's own arguments, in its user units: mm/s, deg/s, deg), so a
ROS command goes through the same checks, limits and status codes as a socket client's:

- :func:`twist_request`: geometry_msgs/TwistStamped -> ``live_cmd`` ``linear_mm_s`` /
  ``angular_deg_s``; a twist given in the tool frame goes to live mode as ``frame: tool``;
- :func:`jog_request`: control_msgs/JointJog velocities -> ``live_cmd`` ``joints_deg_s``;
- :func:`trajectory_job`: trajectory_msgs/JointTrajectory -> an ``upload`` of a CSV job of
  absolute joint samples (``thetaJ_deg`` columns, docs/JOBS.md), checked like any upload.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from rakcd.core.motion.live import LiveStatus
from rakcd.core.robots.tree import ArmTree, quaternions
from rakcd.daemon.service.ros2 import msgs as M
from rakcd.errors import RakcdError

#: rakcd's live status -> MoveIt Servo's StatusCode (moveit_servo/utils/datatypes.hpp):
#: INVALID -1, NO_WARNING 0, DECELERATE_FOR_APPROACHING_SINGULARITY 1, HALT_FOR_SINGULARITY 2,
#: DECELERATE_FOR_LEAVING_SINGULARITY 3, DECELERATE_FOR_COLLISION 4, HALT_FOR_COLLISION 5,
#: JOINT_BOUND 6. MoveIt has no code for a timeout, a wait or a stop: those are NO_WARNING.
MOVEIT_STATUS = {
    LiveStatus.NO_WARNING: 0,
    LiveStatus.DECELERATE_FOR_SINGULARITY: 1,
    LiveStatus.HALT_FOR_SINGULARITY: 2,
    LiveStatus.DECELERATE_FOR_JOINT_BOUND: 6,
    LiveStatus.JOINT_BOUND: 6,
    LiveStatus.COMMAND_TIMEOUT: 0,
    LiveStatus.WAITING_FOR_COMMAND: 0,
    LiveStatus.STOPPING: 0,
}
MOVEIT_INVALID = -1


class CommandRefused(RakcdError, ValueError):
    """A ROS command the bridge cannot turn into a request (the text says why)."""


def joint_names(model_names: Sequence[str], n_servo: int) -> list[str]:
    """The names of the servo's joints: the model's, then ``jointK`` (1-based) for the rest."""
    names = list(model_names)[:n_servo]
    return names + [f"joint{k + 1}" for k in range(len(names), n_servo)]


def joint_state(t_ns: int, names: Sequence[str], q: Sequence[float]) -> M.JointState:
    """A JointState of positions ``q`` (rad) stamped ``t_ns`` (ns since the epoch)."""
    return M.JointState(header=M.Header(stamp=M.stamp(t_ns), frame_id=""), name=list(names),
                        position=[float(x) for x in q], velocity=[], effort=[])


def tf_message(t_ns: int, tree: ArmTree, q: Sequence[float]) -> M.TFMessage:
    """The TFMessage of one joint vector ``q`` (rad, the model joints), stamped ``t_ns``: every
    joint of ``tree``, parent -> child (the same transforms as :func:`tf_messages`)."""
    st = M.stamp(int(t_ns))
    return M.TFMessage(transforms=[
        M.TransformStamped(header=M.Header(stamp=st, frame_id=j.parent), child_frame_id=j.child,
                           transform=M.Transform(M.Vector3(*p), M.Quaternion(*qu)))
        for j, p, qu in tree.quaternion_transforms(q)])


def tf_messages(t_ns: Sequence[int], tree: ArmTree, qs: np.ndarray) -> list[M.TFMessage]:
    """One TFMessage per joint vector of ``qs`` (rad, (k, n) of the model joints), stamped
    ``t_ns``: every joint of ``tree``, parent -> child."""
    parts = tree.transforms(qs)
    quats = [quaternions(R) for _, R, _ in parts]
    out = []
    for i, t in enumerate(t_ns):
        st = M.stamp(int(t))
        msgs = []
        for (j, _R, p), qu in zip(parts, quats):
            x, y, z = (float(v) for v in p[i])
            qx, qy, qz, qw = (float(v) for v in qu[i])
            msgs.append(M.TransformStamped(
                header=M.Header(stamp=st, frame_id=j.parent), child_frame_id=j.child,
                transform=M.Transform(M.Vector3(x, y, z), M.Quaternion(qx, qy, qz, qw))))
        out.append(M.TFMessage(transforms=msgs))
    return out


def moveit_status(live_status: int | None) -> int:
    """MoveIt Servo's status code of a live status number (None or unknown: INVALID)."""
    if live_status is None:
        return MOVEIT_INVALID
    try:
        return MOVEIT_STATUS[LiveStatus(int(live_status))]
    except ValueError:
        return MOVEIT_INVALID


def twist_request(msg: M.TwistStamped, base_frame: str, tool_frame: str) -> dict[str, Any]:
    """``live_cmd`` arguments of a twist: ``header.frame_id`` empty or the base frame: a base
    twist; the tool frame: live mode's ``frame: tool`` (it turns the twist by the tool's
    orientation every cycle); any other frame: :class:`CommandRefused`."""
    v = np.array([msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z], dtype=float)
    w = np.array([msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z], dtype=float)
    if not (np.isfinite(v).all() and np.isfinite(w).all()):
        raise CommandRefused("a twist with a NaN or infinite component")
    frame = msg.header.frame_id
    tool = bool(frame) and frame == tool_frame
    if not tool and frame not in ("", base_frame):
        raise CommandRefused(f"twist frame_id {frame!r}: the bridge takes {base_frame!r} (or empty) "
                             f"and {tool_frame!r}")
    return {"linear_mm_s": [float(x) * 1000.0 for x in v],
            "angular_deg_s": [math.degrees(float(x)) for x in w], "frame": "tool" if tool else "base"}


def jog_request(msg: M.JointJog, model_names: Sequence[str]) -> dict[str, Any]:
    """``live_cmd`` ``joints_deg_s`` of a joint jog's velocities (rad/s; joints it does not name
    at 0); a jog of displacements only, an unknown joint or mismatched lengths:
    :class:`CommandRefused`."""
    if not msg.velocities:
        raise CommandRefused("a JointJog without velocities (displacements are not taken: "
                             "send velocities)")
    if len(msg.velocities) != len(msg.joint_names):
        raise CommandRefused(f"JointJog has {len(msg.joint_names)} joint names and "
                             f"{len(msg.velocities)} velocities")
    index = {n: k for k, n in enumerate(model_names)}
    rates = [0.0] * len(model_names)
    for name, v in zip(msg.joint_names, msg.velocities):
        if name not in index:
            raise CommandRefused(f"JointJog names joint {name!r}; the arm's are "
                                 f"{', '.join(model_names)}")
        if not math.isfinite(v):
            raise CommandRefused(f"JointJog velocity of {name!r} is not finite")
        rates[index[name]] = math.degrees(float(v))
    return {"joints_deg_s": rates}


def trajectory_job(msg: M.JointTrajectory, model_names: Sequence[str], name: str) -> dict[str, Any]:
    """``upload`` arguments of a joint trajectory: a CSV job of its points' positions as absolute
    joint samples (``# absolute``, ``t_s`` then ``thetaJ_deg`` per model joint, deg at the
    socket's edge); every model joint must be named; :class:`CommandRefused` otherwise."""
    index = {n: k for k, n in enumerate(msg.joint_names)}
    missing = [n for n in model_names if n not in index]
    if missing:
        raise CommandRefused(f"JointTrajectory lacks joint(s) {', '.join(missing)}")
    if len(msg.points) < 2:
        raise CommandRefused("JointTrajectory needs at least 2 points")
    lines = ["# absolute", ",".join(["t_s"] + [f"theta{k + 1}_deg" for k in range(len(model_names))])]
    for p in msg.points:
        if len(p.positions) != len(msg.joint_names):
            raise CommandRefused("a JointTrajectory point's positions do not match joint_names")
        t = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        vals = [math.degrees(p.positions[index[n]]) for n in model_names]
        lines.append(",".join(f"{x:.9g}" for x in [t] + vals))
    return {"name": name, "format": "csv", "content": "\n".join(lines) + "\n"}
