"""The posture Jacobian J = dX/dq (eq 5) on plain Python floats, for the numpy path's update cycles.

:meth:`rakcd.posture.Posture.jacobian` asks every task for its rows through small numpy calls
(``np.cross`` per point: ~15 us each); an update cycle of the numpy path spent ~36 us there on
Example 1. :class:`PostureJacobian` computes the same rows from the same
:class:`~rakcd.robots.base.Kinematics` snapshot, with the same formulas, in plain floats for the
paper's task types — position and height of a point (Whitney: column j = a_j x (p - o_j)), the
equivalent-axis orientation (L(phi) J_w, or J_w) and a joint (a unit row) — and asks any other task
for its own rows (:meth:`rakcd.tasks.base.Task.jacobian`), so a new task type needs nothing here.
``tests/test_core_controller.py`` holds it equal to ``Posture.jacobian`` on every robot and task.
"""

from __future__ import annotations

import numpy as np

from .posture import Posture
from .robots.base import Kinematics
from .rotations import equivalent_axis, rotvec_rate_matrix

_POINT, _HEIGHT, _JOINT, _ORIENT, _OTHER = range(5)


class PostureJacobian:
    """``PostureJacobian(posture)(kin)`` -> J, shape (m, n), equal to ``posture.jacobian(kin)``."""

    def __init__(self, posture: Posture) -> None:
        from .tasks import ElbowHeightTask, JointTask, OrientationTask, PositionTask

        self.n, self.m = posture.robot.n, posture.m
        self._spec: list[tuple[int, object]] = []
        for t in posture.tasks:
            kind = type(t)            # exact types: a subclass may change the rows
            if kind is PositionTask:
                self._spec.append((_POINT, t.point))
            elif kind is ElbowHeightTask:
                self._spec.append((_HEIGHT, t.point))
            elif kind is JointTask:
                self._spec.append((_JOINT, t.joint - 1))
            elif kind is OrientationTask:
                self._spec.append((_ORIENT, t.mode == "exact"))
            else:
                self._spec.append((_OTHER, t))

    def __call__(self, kin: Kinematics) -> np.ndarray:
        """J at the snapshot ``kin`` (SI: m/rad and rad/rad rows)."""
        n = self.n
        rows: list[list[float]] = []
        axes = origins = None
        for kind, arg in self._spec:
            if kind == _POINT or kind == _HEIGHT:
                if axes is None:
                    axes, origins = kin.axes.tolist(), kin.origins.tolist()
                p, k = kin.points[arg]
                px, py, pz = p.tolist()
                jx, jy, jz = [0.0] * n, [0.0] * n, [0.0] * n
                for j in range(k):
                    ax, ay, az = axes[j]
                    ox, oy, oz = origins[j]
                    dx, dy, dz = px - ox, py - oy, pz - oz
                    jx[j] = ay * dz - az * dy
                    jy[j] = az * dx - ax * dz
                    jz[j] = ax * dy - ay * dx
                if kind == _POINT:
                    rows += (jx, jy, jz)
                else:
                    rows.append(jz)
            elif kind == _JOINT:
                row = [0.0] * n
                row[arg] = 1.0
                rows.append(row)
            elif kind == _ORIENT:
                jw = kin.angular_jacobian()
                if arg:
                    jw = rotvec_rate_matrix(equivalent_axis(kin.rotation)) @ jw
                rows += jw.tolist()
            else:
                rows += arg.jacobian(kin).tolist()
        return np.array(rows)
