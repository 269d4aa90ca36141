"""Posture tasks: each gives its rows of X (eq 4) and their Jacobian rows (eq 5)."""

from .base import Task, TaskError
from .position import PositionTask
from .orientation import OrientationTask
from .elbow import ElbowHeightTask
from .joint import JointTask

__all__ = ["Task", "TaskError", "PositionTask", "OrientationTask", "ElbowHeightTask", "JointTask", "TASK_TYPES"]

#: job-file ``type`` -> task class
TASK_TYPES = {
    "position": PositionTask,
    "orientation": OrientationTask,
    "elbow_height": ElbowHeightTask,
    "joint": JointTask,
}
