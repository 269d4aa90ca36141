"""The arm as a tree of frames, as ROS's ``/tf`` and Foxglove's ``FrameTransforms`` carry it.

An :class:`ArmTree` is the list of joints from the base link to the tool frame, each with its
parent and child frame names, its fixed origin (the child's pose in the parent frame at joint
angle 0, a 4 x 4 transform, m) and, for a revolute joint, its unit axis (in the joint frame) and
the model joint that turns it. For joints ``q`` (rad) each joint's transform parent -> child is
``origin Rot(axis, q_j)`` (fixed joints: ``origin``), what ROS's robot_state_publisher
computes from a URDF.

- :func:`tree_of` builds it from a model: a :class:`~rakcd.core.robots.chain.SerialChain`
  (DH descriptions, URDF chains) or a model with DH parameters (the PUMA of the appendix).
  Frame names: ``base_link``, ``link1`` .. ``linkN``, ``tool0`` (ROS-Industrial's names), and the
  chain's constant joint offsets folded into the origins.
- :func:`tree_from_urdf` builds it from a URDF's text with the URDF's own link and joint names
  (the joints on the path from the base link to the tip link; fixed joints kept as fixed
  joints), so the transforms match the file a ROS tool loads.
- :func:`urdf_text` writes a URDF of a tree (links with a cylinder from each joint to the next,
  joints with the model's limits): the robot description of an arm that has no URDF file.

Pure numpy (and yourdfpy for a URDF's text): no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from xml.sax.saxutils import quoteattr

import numpy as np

from rakcd.core.robots.base import Robot, RobotError
from rakcd.core.robots.chain import SerialChain, transform
from rakcd.core.robots.dh import DHRobot

BASE_FRAME = "base_link"
TOOL_FRAME = "tool0"
#: radius of the links drawn in a generated URDF (m)
LINK_RADIUS = 0.03


@dataclass(frozen=True)
class TreeJoint:
    """One joint of the tree: ``origin`` 4 x 4 (m), ``axis`` unit 3-vector in the joint frame
    (zeros for a fixed joint), ``index`` the model joint (0-based) or -1 for a fixed joint."""

    name: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    index: int


@dataclass(frozen=True)
class ArmTree:
    """The joints from ``base`` to ``tool`` in order (each joint's parent is the base or an
    earlier joint's child)."""

    name: str
    base: str
    tool: str
    joints: tuple[TreeJoint, ...]

    @property
    def frames(self) -> list[str]:
        """Every frame: the base, then each joint's child."""
        return [self.base] + [j.child for j in self.joints]

    def transforms(self, qs: np.ndarray) -> list[tuple[TreeJoint, np.ndarray, np.ndarray]]:
        """For joint vectors ``qs`` (rad, shape (k, n)): per joint (joint, rotations (k, 3, 3),
        translations (k, 3) in m) of parent -> child."""
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        k = len(qs)
        out = []
        for j in self.joints:
            R0, p0 = j.origin[:3, :3], j.origin[:3, 3]
            if j.index < 0:
                out.append((j, np.broadcast_to(R0, (k, 3, 3)).copy(), np.broadcast_to(p0, (k, 3)).copy()))
                continue
            out.append((j, R0 @ axis_rotations(j.axis, qs[:, j.index]), np.broadcast_to(p0, (k, 3)).copy()))
        return out

    @cached_property
    def _origins_q(self) -> list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]]:
        """Per joint, in plain floats: the origin's translation and quaternion, and the axis."""
        out = []
        for j in self.joints:
            qx, qy, qz, qw = (float(v) for v in quaternions(j.origin[:3, :3])[0])
            out.append((tuple(float(v) for v in j.origin[:3, 3]), (qx, qy, qz, qw),
                        tuple(float(v) for v in j.axis)))
        return out

    def quaternion_transforms(self, q: np.ndarray
                              ) -> list[tuple[TreeJoint, tuple[float, ...], tuple[float, ...]]]:
        """For one joint vector ``q`` (rad): per joint (joint, translation (m), quaternion
        (x, y, z, w)) of parent -> child, in plain floats (what one tf message needs, ~20 times
        cheaper than :meth:`transforms` for a single row)."""
        qs = [float(v) for v in q]
        out = []
        for j, (p, (ax, ay, az, aw), (ux, uy, uz)) in zip(self.joints, self._origins_q):
            if j.index < 0:
                out.append((j, p, (ax, ay, az, aw)))
                continue
            h = 0.5 * qs[j.index]
            s, c = math.sin(h), math.cos(h)
            bx, by, bz, bw = ux * s, uy * s, uz * s, c    # the joint's rotation about its axis
            out.append((j, p, (aw * bx + ax * bw + ay * bz - az * by,
                               aw * by - ax * bz + ay * bw + az * bx,
                               aw * bz + ax * by - ay * bx + az * bw,
                               aw * bw - ax * bx - ay * by - az * bz)))
        return out

    def poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Every frame's pose in the base frame (4 x 4, m) for one joint vector ``q`` (rad)."""
        world = {self.base: np.eye(4)}
        for j, R, p in self.transforms(np.asarray(q, dtype=float)[None, :]):
            world[j.child] = world[j.parent] @ transform(R[0], p[0])
        return world


def axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotations about one unit ``axis`` by each of ``angles`` (rad): shape (k, 3, 3)
    (Rodrigues: I + sin S + (1 - cos) S^2)."""
    x, y, z = (float(v) for v in axis)
    S = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    a = np.asarray(angles, dtype=float)
    return np.eye(3) + np.sin(a)[:, None, None] * S + (1.0 - np.cos(a))[:, None, None] * (S @ S)


def quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices ``R`` (k, 3, 3), w >= 0."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    q = np.empty((len(R), 4))
    # the largest of w, x, y, z computed from the diagonal, the others from the off-diagonal
    cand = np.stack([tr, m00, m11, m22], axis=1)
    which = np.argmax(cand, axis=1)
    for case in range(4):
        s = which == case
        if not s.any():
            continue
        r = R[s]
        if case == 0:
            t = np.sqrt(1.0 + tr[s]) * 2.0
            q[s] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / t, (r[:, 0, 2] - r[:, 2, 0]) / t,
                             (r[:, 1, 0] - r[:, 0, 1]) / t, 0.25 * t], axis=1)
        elif case == 1:
            t = np.sqrt(1.0 + m00[s] - m11[s] - m22[s]) * 2.0
            q[s] = np.stack([0.25 * t, (r[:, 0, 1] + r[:, 1, 0]) / t, (r[:, 0, 2] + r[:, 2, 0]) / t,
                             (r[:, 2, 1] - r[:, 1, 2]) / t], axis=1)
        elif case == 2:
            t = np.sqrt(1.0 + m11[s] - m00[s] - m22[s]) * 2.0
            q[s] = np.stack([(r[:, 0, 1] + r[:, 1, 0]) / t, 0.25 * t, (r[:, 1, 2] + r[:, 2, 1]) / t,
                             (r[:, 0, 2] - r[:, 2, 0]) / t], axis=1)
        else:
            t = np.sqrt(1.0 + m22[s] - m00[s] - m11[s]) * 2.0
            q[s] = np.stack([(r[:, 0, 2] + r[:, 2, 0]) / t, (r[:, 1, 2] + r[:, 2, 1]) / t, 0.25 * t,
                             (r[:, 1, 0] - r[:, 0, 1]) / t], axis=1)
    q[q[:, 3] < 0] *= -1.0
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _chain_of(robot: Robot) -> SerialChain:
    if isinstance(robot, SerialChain):
        return robot
    dh = robot.dh_params()
    if dh is None:
        raise RobotError(f"{robot.name}: no serial chain or DH parameters to draw its frames from")
    a, alpha, d, offset, points, end_frame = dh
    return DHRobot(name=robot.name, a=a, alpha=alpha, d=d, offset=offset, q_min=robot.q_min,
                   q_max=robot.q_max, qd_max=robot.qd_max, points=points, end_frame=end_frame,
                   joint_names=list(robot.joint_names))


def tree_of(robot: Robot) -> ArmTree:
    """The tree of a model (see the module docstring); the tool frame at the model's
    ``tip_point`` with the end frame's rotation (the frame the orientation task tracks)."""
    chain = _chain_of(robot)
    names = list(robot.joint_names) or [f"joint{k + 1}" for k in range(chain.n)]
    joints = []
    parent = BASE_FRAME
    for k in range(chain.n):
        u = chain.axes_local[k]
        origin = chain.fixed[k] @ transform(axis_rotations(u, [chain.offsets[k]])[0])
        child = f"link{k + 1}"
        joints.append(TreeJoint(names[k], parent, child, origin, u.copy(), k))
        parent = child
    tip = robot.tip_point if robot.tip_point in chain.points else next(reversed(chain.points))
    link, off = chain.points[tip]
    if link != chain.end_link:
        raise RobotError(f"{robot.name}: the tip point {tip!r} is on link {link}, the end frame on "
                         f"link {chain.end_link}: no fixed tool frame")
    joints.append(TreeJoint(f"{TOOL_FRAME}_joint", f"link{chain.end_link}", TOOL_FRAME,
                            transform(chain.end_rotation, off), np.zeros(3), -1))
    return ArmTree(robot.name, BASE_FRAME, TOOL_FRAME, tuple(joints))


def tree_from_urdf(text: str, base: str | None = None, tip: str | None = None,
                   source: str = "<urdf>") -> ArmTree:
    """The tree of the URDF chain from link ``base`` to link ``tip`` (defaults as
    :func:`rakcd.core.robots.urdf.urdf_from_text`), with the file's names; the tool frame is the
    tip link."""
    import io

    from rakcd.core.robots.urdf import _path_joints, _yourdfpy

    try:
        model = _yourdfpy().URDF.load(io.BytesIO(text.encode("utf-8")), build_scene_graph=False,
                                      build_collision_scene_graph=False, load_meshes=False,
                                      load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises ValueError, lxml errors, AttributeError
        raise RobotError(f"{source}: cannot read URDF: {exc}") from None
    path, base, tip = _path_joints(model.robot, base, tip, source)
    joints = []
    k = 0
    for j in path:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)
        if j.type == "fixed":
            joints.append(TreeJoint(j.name, j.parent, j.child, origin, np.zeros(3), -1))
            continue
        axis = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, dtype=float)
        joints.append(TreeJoint(j.name, j.parent, j.child, origin, axis / np.linalg.norm(axis), k))
        k += 1
    return ArmTree(str(model.robot.name or "robot"), base, tip, tuple(joints))


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """URDF's roll, pitch, yaw (rad) of a rotation matrix (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    if abs(R[2, 0]) < 1.0 - 1e-12:
        pitch = math.asin(-R[2, 0])
        return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])
    pitch = math.copysign(math.pi / 2, -R[2, 0])
    return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])


def _f(x: float) -> str:
    return f"{x:.9g}"


def urdf_text(tree: ArmTree, robot: Robot) -> str:
    """A URDF of ``tree`` (its frames as links, its joints with ``robot``'s limits: rad, rad/s),
    each link drawn as a cylinder (radius :data:`LINK_RADIUS`, m) to the next joint's origin."""
    out = ['<?xml version="1.0"?>', f"<robot name={quoteattr(tree.name)}>"]
    segments: dict[str, list[np.ndarray]] = {}
    for j in tree.joints:
        segments.setdefault(j.parent, []).append(j.origin[:3, 3])
    for frame in tree.frames:
        out.append(f"  <link name={quoteattr(frame)}>")
        for p in segments.get(frame, []):
            length = float(np.linalg.norm(p))
            if length < 1e-6:
                continue
            z = p / length           # the cylinder's axis (z) along the segment
            roll, pitch, yaw = rpy_of(_rotation_onto(z))
            out += ["    <visual>",
                    f'      <origin xyz="{" ".join(_f(v) for v in p / 2)}" '
                    f'rpy="{_f(roll)} {_f(pitch)} {_f(yaw)}"/>',
                    f'      <geometry><cylinder radius="{_f(LINK_RADIUS)}" length="{_f(length)}"/></geometry>',
                    "    </visual>"]
        out.append("  </link>")
    for j in tree.joints:
        roll, pitch, yaw = rpy_of(j.origin[:3, :3])
        kind = "fixed" if j.index < 0 else "revolute"
        out.append(f"  <joint name={quoteattr(j.name)} type=\"{kind}\">")
        out.append(f"    <parent link={quoteattr(j.parent)}/>")
        out.append(f"    <child link={quoteattr(j.child)}/>")
        out.append(f'    <origin xyz="{" ".join(_f(v) for v in j.origin[:3, 3])}" '
                   f'rpy="{_f(roll)} {_f(pitch)} {_f(yaw)}"/>')
        if j.index >= 0:
            i = j.index
            out.append(f'    <axis xyz="{" ".join(_f(v) for v in j.axis)}"/>')
            out.append(f'    <limit lower="{_f(robot.q_min[i])}" upper="{_f(robot.q_max[i])}" '
                       f'velocity="{_f(robot.qd_max[i])}" effort="0"/>')
        out.append("  </joint>")
    out.append("</robot>")
    return "\n".join(out) + "\n"


def _rotation_onto(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z``."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])
