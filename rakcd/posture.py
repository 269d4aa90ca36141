"""The posture vector X (eq 4): an ordered stack of task rows, with its Jacobian J (eq 5)."""

from __future__ import annotations

import numpy as np

from .robots.base import Kinematics, Robot
from .tasks.base import Task


class Posture:
    """X = (X_e, X_a): the rows of every task, in order."""

    def __init__(self, robot: Robot, tasks: list[Task]) -> None:
        self.robot = robot
        self.tasks = list(tasks)
        for task in self.tasks:
            task.bind(robot)
        self.m = sum(t.rows for t in self.tasks)
        self.row_names = [name for t in self.tasks for name in t.row_names]
        self.row_units = [u for t in self.tasks for u in t.row_units]
        self._slices = []
        i = 0
        for t in self.tasks:
            self._slices.append(slice(i, i + t.rows))
            i += t.rows

    def value(self, kin: Kinematics, out: np.ndarray | None = None) -> np.ndarray:
        """X (SI), shape (m,)."""
        out = np.empty(self.m) if out is None else out
        for t, s in zip(self.tasks, self._slices):
            out[s] = t.value(kin)
        return out

    def jacobian(self, kin: Kinematics, out: np.ndarray | None = None) -> np.ndarray:
        """J = dX/dq, shape (m, n)."""
        out = np.empty((self.m, self.robot.n)) if out is None else out
        for t, s in zip(self.tasks, self._slices):
            out[s] = t.jacobian(kin)
        return out

    def x(self, q: np.ndarray) -> np.ndarray:
        """X(q) (SI)."""
        return self.value(self.robot.kinematics(q))

    def jac(self, q: np.ndarray) -> np.ndarray:
        """J(q)."""
        return self.jacobian(self.robot.kinematics(q))
