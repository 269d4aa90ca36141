"""What a validated job holds: typed, SI, frozen specs, each building its fresh run object.

A run's tasks, criterion and trajectory segments keep per-run state (a posture's caches, a
criterion bound to its start joints, a trajectory's start values), so a :class:`rakcd.core.job.parse.Job`
keeps these specs and builds new objects per run (:meth:`build`). Lengths m, angles rad, s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rakcd.core.arrays import read_only
from rakcd.core.criteria import CRITERIA, Criterion
from rakcd.core.tasks import (ElbowHeightTask, JointTask, OrientationTask, PositionTask, RotationVectorTask, Task)
from rakcd.core.motion.blends import BlendedPath
from rakcd.core.motion.timelaw import TimeLaw
from rakcd.core.motion.trajectory import Cycloidal, Rotation, Sampled, SpiralCircle, WaypointPath


@dataclass(frozen=True)
class _PointTaskSpec:
    """Rows of a named point of the arm (``point``): the task class ``task`` builds them."""

    task: ClassVar[type[PositionTask] | type[ElbowHeightTask]]
    point: str
    name: str | None = None

    def build(self) -> Task:
        return self.task(point=self.point, name=self.name)


@dataclass(frozen=True)
class PositionSpec(_PointTaskSpec):
    """Rows x, y, z of a named point (eqs 52, 53)."""

    type: ClassVar[str] = "position"
    task: ClassVar[type[PositionTask]] = PositionTask


@dataclass(frozen=True)
class OrientationSpec:
    """Rows rx, ry, rz of the end frame; ``jacobian`` is None unless ``equivalent_axis``."""

    type: ClassVar[str] = "orientation"
    representation: str = "rotation_vector"
    jacobian: str | None = None
    name: str | None = None

    def build(self) -> Task:
        if self.representation == "equivalent_axis":
            return OrientationTask(jacobian=self.jacobian or "exact", name=self.name)
        return RotationVectorTask(name=self.name)


@dataclass(frozen=True)
class ElbowHeightSpec(_PointTaskSpec):
    """Row h: world z of a named point (default the elbow)."""

    type: ClassVar[str] = "elbow_height"
    task: ClassVar[type[ElbowHeightTask]] = ElbowHeightTask
    point: str = "elbow"


@dataclass(frozen=True)
class JointSpec:
    """Row thetaJ: joint ``joint`` (from 1)."""

    type: ClassVar[str] = "joint"
    joint: int
    name: str | None = None

    def build(self) -> Task:
        return JointTask(joint=self.joint, name=self.name)


TaskSpec = PositionSpec | OrientationSpec | ElbowHeightSpec | JointSpec


@dataclass(frozen=True)
class CriterionSpec:
    """The null-space criterion (eqs 6-7); gamma goes to ControllerParams.gamma."""

    type: str = "none"
    gamma: float = 1.0

    def build(self) -> Criterion:
        return CRITERIA[self.type]()


@dataclass(frozen=True, kw_only=True)
class _TimedSpec:
    """A segment that starts at ``t0`` (s) and lasts :meth:`length` (s)."""

    t0: float = 0.0

    def length(self) -> float:
        raise NotImplementedError

    def end_time(self) -> float:
        return self.t0 + self.length()


@dataclass(frozen=True, kw_only=True)
class CycloidalSpec(_TimedSpec):
    """A cycloidal move (eqs 40-42) of ``rows`` (0-based): ``goal`` SI, absolute or a displacement."""

    type: ClassVar[str] = "cycloidal"
    rows: tuple[int, ...]
    goal: tuple[float, ...]
    duration: float
    absolute: bool = True
    tool_rows: tuple[int, ...] | None = None   # frame: tool (the tool's rotation-vector rows)

    def build(self) -> Cycloidal:
        return Cycloidal(rows=list(self.rows), goal=np.array(self.goal), duration=self.duration, t0=self.t0,
                         absolute=self.absolute,
                         tool_rows=list(self.tool_rows) if self.tool_rows is not None else None)

    def length(self) -> float:
        return self.duration


@dataclass(frozen=True, kw_only=True)
class SpiralCircleSpec(_TimedSpec):
    """Example 2's spiral-circle (eqs 45-47): radius m, period s, angles rad; one turn of the
    spiral takes period / spiral_speed."""

    type: ClassVar[str] = "spiral_circle"
    position_rows: tuple[int, ...]
    orientation_rows: tuple[int, ...]
    radius: float
    period: float
    phi1: float
    phi2: float
    direction: int
    orientation_goal: tuple[float, ...] | None
    spiral_speed: float

    def build(self) -> SpiralCircle:
        goal = None if self.orientation_goal is None else np.array(self.orientation_goal)
        return SpiralCircle(position_rows=list(self.position_rows), orientation_rows=list(self.orientation_rows),
                            radius=self.radius, period=self.period, phi1=self.phi1, phi2=self.phi2,
                            direction=self.direction, spiral_speed=self.spiral_speed, t0=self.t0,
                            orientation_goal=goal)

    def length(self) -> float:
        return self.period / self.spiral_speed


@dataclass(frozen=True, eq=False)
class SamplesSpec:
    """Samples of ``rows``: ``times`` (s, k) and ``values`` (SI, k x rows), read-only arrays."""

    type: ClassVar[str] = "samples"
    rows: tuple[int, ...]
    times: np.ndarray
    values: np.ndarray
    absolute: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "times", read_only(self.times))
        object.__setattr__(self, "values", read_only(self.values))

    def build(self) -> Sampled:
        return Sampled(rows=list(self.rows), times=self.times, values=self.values, absolute=self.absolute)

    def end_time(self) -> float:
        return float(self.times[-1])


@dataclass(frozen=True, kw_only=True)
class RotateSpec(_TimedSpec):
    """A turn of ``angle`` (rad) about the unit ``axis`` of the base or the tool (``frame``),
    along the geodesic, of the rotation-vector rows ``rows``."""

    type: ClassVar[str] = "rotate"
    rows: tuple[int, ...]
    axis: tuple[float, float, float]
    angle: float
    duration: float
    frame: str = "base"

    def build(self) -> Rotation:
        return Rotation(rows=list(self.rows), axis=np.array(self.axis), angle=self.angle,
                        duration=self.duration, frame=self.frame, t0=self.t0)

    def length(self) -> float:
        return self.duration


@dataclass(frozen=True, kw_only=True, eq=False)
class WaypointsSpec(_TimedSpec):
    """The tool through absolute poses: ``paths`` (blended legs, m and rotations, read-only)
    timed by ``laws`` (toppra's, found when the job is read), one after the other, on the
    position rows and, with 6 ``rows``, the rotation-vector rows."""

    type: ClassVar[str] = "waypoints"
    rows: tuple[int, ...]
    paths: tuple[BlendedPath, ...]
    laws: tuple[TimeLaw, ...]

    def build(self) -> WaypointPath:
        return WaypointPath(rows=list(self.rows), paths=list(self.paths), laws=list(self.laws), t0=self.t0)

    def length(self) -> float:
        return sum(law.duration for law in self.laws)


SegmentSpec = CycloidalSpec | SpiralCircleSpec | SamplesSpec | RotateSpec | WaypointsSpec
