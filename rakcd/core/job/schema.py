"""The job file's schema, declared once: every key, its unit (in its name), default and range.

File units (mm, deg, s, ms as the key says); :mod:`rakcd.core.job.build` adds the checks that
need the robot (joint count and limits, row names, sample files) and turns a validated document
into the SI specs of :mod:`rakcd.core.job.specs`. Each field's description is docs/JOBS.md's text, so the JSON Schema
(:func:`json_schema`, ``rakc schema``, docs/job.schema.json) completes and explains job files
in an editor. Unknown keys are refused (``extra="forbid"``, in our words by :func:`_known_keys`).

Every number's range is declared here, on its field (:mod:`rakcd.core.job.fields`: ``Field(ge, le)``
bounds): the parser refuses a number outside it naming the field and the line, the daemon's
upload check is that parser, and the JSON Schema shows the same bounds as ``minimum``/``maximum``.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, ConfigDict, Discriminator, Field, Tag, model_validator

from rakcd.core.job.fields import (Flag, Name, NonNeg, Number, Numbers, Positive, Rows, Text, TextAtMost, Vec3, Whole,
                                  fail, one_of, range_text, whole)
from rakcd.core.job.mapping import TAG, JobMapping, tagged, typed

#: longest run (s), and the longest time a trajectory segment may name
MAX_DURATION_S = 3600.0
#: most samples in a sampled trajectory
MAX_SAMPLES = 200_000
#: largest |joint angle| a job may name (deg); the servo's limits apply after this
MAX_JOINT_DEG = 720.0
#: largest |position or angle| of a trajectory sample or target (mm or deg)
MAX_COORD = 1e5
#: most poses of a waypoints segment
MAX_WAYPOINTS = 1000
#: longest job ``name:`` (characters)
MAX_NAME_CHARS = 200
#: longest job ``description:`` (characters)
MAX_DESCRIPTION_CHARS = 10_000
#: the keys that take one of a few words (or numbers), each refusing others in its own words
Representation = one_of("rotation_vector", "equivalent_axis",
                        message="unknown orientation representation {got} (known: rotation_vector, equivalent_axis)")
OriJacobian = one_of("exact", "geometric", message="must be exact or geometric, got {got}")
Damping = one_of("manipulability", "singular_value", "none",
                 message="must be manipulability, singular_value or none, got {got}")
#: YAML 1.1 (PyYAML) reads an unquoted ``off`` as false; accept it as the word it plainly is (as 1e9)
Diagnostics = Annotated[one_of("full", "basic", "off", message="must be full, basic or off, got {got}"),
                        BeforeValidator(lambda v: "off" if v is False else v)]
JacobianUpdate = one_of("periodic", "event", message="must be periodic or event, got {got}")
#: 1.0 and -1.0 are the numbers 1 and -1 (as the JSON Schema's enum reads them; accepted before the schema)
Direction = Annotated[one_of(1, -1, message="must be 1 or -1, got {got}"),
                      BeforeValidator(lambda v: int(v) if isinstance(v, float) and v in (1.0, -1.0) else v)]


# ----------------------------------------------------------------------------- robot
class Frame(JobMapping):
    """A frame: translation then roll-pitch-yaw (URDF's, R = Rz(yaw) Ry(pitch) Rx(roll))."""

    xyz_mm: Vec3 = Field([0.0, 0.0, 0.0], description="translation (mm)")
    rpy_deg: Vec3 = Field([0.0, 0.0, 0.0], description="roll, pitch, yaw (deg)")


class RobotMapping(JobMapping):
    """A robot with a tool or base frame, or a URDF chain (docs/JOBS.md "Robots")."""

    urdf: Text = Field(None, description="a URDF file, relative to the job file (read with yourdfpy: "
                              "pip install 'rakcd[urdf]'); the joints on the path from base to tip become the model's joints")
    name: Text = Field(None, description="instead of urdf: a built-in or DH robot (to give it a tool or a base frame)")
    base: Text = Field(None, description="URDF link the chain runs from (default: the root link)")
    tip: Text = Field(None, description="URDF link the chain runs to (default: the end of an unbranched chain)")
    joint_limits: Text = Field(None, description="a ROS joint_limits.yaml (SI): acceleration limits; its velocity "
                                      "and position limits apply only where tighter than the URDF's")
    tool: Frame = Field(None, description="the tool frame relative to the tip: adds the point 'tool'; orientation "
                               "tasks track it and position tasks default to it")
    base_frame: Frame = Field(None, description="the pose of the robot's base in the frame the tasks are written in")

    @model_validator(mode="after")
    def _one_robot(self) -> "RobotMapping":
        if (self.name is None) == (self.urdf is None):
            raise fail("a robot mapping needs exactly one of name (a built-in or DH robot) or urdf (a file)")
        for key in ("base", "tip", "joint_limits"):
            if self.name is not None and getattr(self, key) is not None:
                raise fail("applies to a urdf robot only", f".{key}")
        return self


def _robot(v: Any) -> Any:
    if not isinstance(v, (str, dict)):
        raise fail("must be a robot name or file (puma562, puma562_extra_link, puma562_dh, iiwa14, a DH .yaml, "
                   f"a .urdf) or a mapping {{urdf: FILE, base: LINK, tip: LINK}}, got {v!r}")
    return v


RobotField = Annotated[
    Annotated[Text, Tag(TAG + "name")] | Annotated[RobotMapping, Tag(TAG + "mapping")],
    Discriminator(lambda v: TAG + ("mapping" if isinstance(v, (dict, RobotMapping)) else "name")),
    BeforeValidator(_robot)]


# ----------------------------------------------------------------------------- tasks
class PositionTask(JobMapping):
    """Rows x, y, z (mm): the world position of a named point (eqs 52, 53)."""

    type: Literal["position"]
    point: Text = Field(None, description="a named point (default: tool when the robot has a tool, else tip, "
                               "else the last named point)")
    name: Text | None = Field(None, description="prefixes the rows: NAME.x, NAME.y, NAME.z")


class OrientationTask(JobMapping):
    """Rows rx, ry, rz (deg): the rotation vector theta k of the end frame."""

    type: Literal["orientation"]
    representation: Representation = \
        Field("rotation_vector", description="rotation_vector (every pose; the default) or equivalent_axis (the paper's "
              "eqs 55-57: rotations below 180 deg)")
    jacobian: OriJacobian = Field(
        None, description="with equivalent_axis only: exact (default: d(phi)/dq) or geometric (angular velocity)")
    name: Text | None = Field(None, description="prefixes the rows: NAME.rx, ...")

    @model_validator(mode="after")
    def _jacobian_of_equivalent_axis(self) -> "OrientationTask":
        if self.representation != "equivalent_axis" and self.jacobian is not None:
            raise fail("jacobian (exact or geometric) is an option of representation: equivalent_axis (the paper's); "
                       "rotation_vector always uses the geometric Jacobian", ".jacobian")
        return self


class ElbowHeightTask(JobMapping):
    """Row h (mm): world z of the elbow joint axis, h = -l2 s2 on the PUMA."""

    type: Literal["elbow_height"]
    point: Text = Field(None, description="the named point whose height is tracked (default elbow)")
    name: Text | None = Field(None, description="the row's name (default h)")


class JointTask(JobMapping):
    """Row thetaJ (deg): a joint angle, tracked or frozen (Case B)."""

    type: Literal["joint"]
    joint: Annotated[int, Field(ge=1), BeforeValidator(whole(1))] = Field(
        ..., description="the joint, counted from 1")
    name: Text | None = Field(None, description="the row's name (default thetaJ)")


TASK_KINDS = ("position", "orientation", "elbow_height", "joint")
TaskItem = Annotated[tagged(PositionTask, OrientationTask, ElbowHeightTask, JointTask),
                     typed(TASK_KINDS, f"each task needs a type ({', '.join(TASK_KINDS)})", False,
                            "unknown task {got} (known: " + ", ".join(TASK_KINDS) + ")")]


def _tasks(v: Any) -> Any:
    if not isinstance(v, list) or not v:
        raise fail(f"must be a non-empty list of posture tasks ({', '.join(TASK_KINDS)})")
    return v


# ----------------------------------------------------------------------------- criterion
CRITERION_KINDS = ("none", "joint_limits", "manipulability", "minimal_motion")
CriterionKind = one_of(*CRITERION_KINDS, message="unknown criterion {got} (known: " + ", ".join(CRITERION_KINDS) + ")")


class Criterion(JobMapping):
    """The null-space criterion Psi: Z = dPsi/dtheta (eqs 6-7)."""

    type: CriterionKind = \
        Field("none", description="joint_limits (eq 44, the robot's limits), manipulability (w = sqrt(det J J^T), "
              "gradient refreshed every T_J), minimal_motion (stay near the start joints), none")
    gamma: NonNeg(1e6) = Field(1.0, description="null-space weight gamma of eq 7")


def _criterion(v: Any) -> Any:
    return {"type": v or "none"} if isinstance(v, str) or v is None else v


# ----------------------------------------------------------------------------- controller
Gain = NonNeg(1e9, "1/s")
Gains = Annotated[Annotated[Gain, Tag(TAG + "number")] | Annotated[list[Gain], Tag(TAG + "list")],
                  Discriminator(lambda v: TAG + ("list" if isinstance(v, list) else "number"))]
#: T_J (ms)
JacobianPeriod = Positive(0.5, 3.6e6, "ms")


def _tj(v: Any) -> Any:
    return None if v is None or v == "never" else v


class Controller(JobMapping):
    """Controller parameters (defaults: Case A's values). ControllerParams holds them in SI."""

    period_ms: Positive(0.5, 100.0, "ms") = Field(
        2.0, description="control period T_c (ms); must equal the daemon's period for uploads")
    jacobian_period_ms: Annotated[JacobianPeriod | None, BeforeValidator(
        _tj, json_schema_input_type=JacobianPeriod | Literal["never"])] = Field(
        100.0, description="T_J (ms): the Jacobian and its damped pseudoinverse are recomputed every T_J (a multiple "
        "of T_c); never = computed once at Theta(0)")
    delay: Flag = Field(True, description="use the pseudoinverse one T_J late (eq 39)")
    alpha: Positive(1e-9, 1e15) = Field(1e9, description="integral adaptation coefficient alpha (eq 13), SI error units")
    sigma: NonNeg(1e6) = Field(0.7, description="leakage sigma (eq 13), 1/s")
    kp: Gains = Field(0.0, description="diagonal of K_P (eq 12), 1/s: a number or a list of m")
    k0: Gains = Field(0.0, description="diagonal of K_0 (eq 13), 1/s: a number or a list of m")
    beta0: NonNeg(1e3) = Field(0.007, description="damping beta0 of eq 38")
    w0: Positive(1e-12, 1e3) = Field(0.015, description="manipulability threshold w0 of eq 38")
    damping: Damping = Field(
        "manipulability", description="manipulability (eq 38), singular_value (beta = beta0 (1 - (s_min/sv0)^2) "
        "below sv0), none (eq 35)")
    sv0: Positive(1e-12, 1e3) = Field(0.05, description="threshold of the singular-value damping")
    diagnostics: Diagnostics = Field(
        "basic", description="in the daemon: basic (E, beta, w, ||K||: the compiled fast path), full (also ||H||, "
        "det J, the bound q/k every cycle, ~20x the compute), off. rakc sim always computes full")
    baseline: Flag = Field(False, description="run the comparison law instead: fixed K = baseline_k I, exact "
                           "pseudoinverse every cycle")
    baseline_k: Positive(1e-9, 1e9, "1/s") = Field(200.0, description="the baseline gain (1/s)")
    jacobian_update: JacobianUpdate = Field(
        "periodic", description="periodic: J-hat and G-hat every T_J, used one T_J late (eq 39); event: recomputed "
        "when the task motion J-hat failed to predict reaches a threshold, used at once; jacobian_period_ms is "
        "then the longest interval")
    event_threshold_mm_s: Positive(1e-9, 1e9, "mm/s") = Field(
        35.0, description="event trigger: threshold for length rows (mm/s)")
    event_threshold_deg_s: Positive(1e-9, 1e9, "deg/s") = Field(
        math.degrees(0.05), description="event trigger: threshold for angle rows (deg/s; 0.05 rad/s)")
    event_min_cycles: Whole(1, 1_000_000, "cycles") = Field(
        1, description="event trigger: least spacing of two updates (cycles)")

    @model_validator(mode="after")
    def _whole_multiple(self) -> "Controller":
        tj, tc = self.jacobian_period_ms, self.period_ms
        if tj is not None:
            nu = tj / tc
            if abs(nu - round(nu)) > 1e-6 or round(nu) < 1:
                raise fail(f"jacobian_period ({tj:g} ms) must be a whole multiple of the period ({tc:g} ms)",
                           ".jacobian_period_ms")
        return self


# ----------------------------------------------------------------------------- trajectory
#: the frame a segment's numbers are given in
SegmentFrame = Literal["base", "tool"]
#: a target, displacement or sample value: mm for lengths, deg for angles
Coords = Numbers(-MAX_COORD, MAX_COORD, "mm or deg")
#: a segment's start time (s)
StartTime = NonNeg(MAX_DURATION_S, "s")


class Cycloidal(JobMapping):
    """A point-to-point cycloidal move (eqs 40-42); segments on one row chain."""

    type: Literal["cycloidal"]
    rows: Rows = Field(..., description="the rows it moves: names (x, h, theta4, ...) or numbers from 1")
    to: Coords = Field(None, description="absolute target, one per row: mm for lengths, deg for angles")
    by: Coords = Field(None, description="displacement, one per row: mm for lengths, deg for angles")
    duration_s: Positive(0.001, MAX_DURATION_S, "s") = Field(..., description="tau of eq 41 (s)")
    start_s: StartTime = Field(0.0, description="start time (s)")
    frame: SegmentFrame = Field("base", description="base (default) or tool: with tool, rows x, y, z and by: a "
                                "displacement along the tool's axes at the segment's start (needs an orientation task)")

    @model_validator(mode="after")
    def _one_goal(self) -> "Cycloidal":
        if (self.to is None) == (self.by is None):
            raise fail("give exactly one of to (absolute target) or by (displacement); mm for lengths, deg for angles")
        key = "to" if self.to is not None else "by"
        if len(getattr(self, key)) != len(self.rows):
            raise fail(f"must have {len(self.rows)} entries, got {len(getattr(self, key))}", f".{key}")
        if self.frame == "tool" and self.to is not None:
            raise fail("frame: tool takes by (a displacement along the tool's axes), not to", ".to")
        return self


class Rotate(JobMapping):
    """A turn about a fixed axis of the base or of the tool, along the shortest rotation (SLERP),
    with the cycloidal profile (eq 41), of the orientation rows (a rotation-vector orientation task)."""

    type: Literal["rotate"]
    axis: Numbers(-1e6, 1e6) = Field(..., description="the axis, 3 numbers (any length but 0)")
    frame: SegmentFrame = Field("base", description="base (default): the axis is fixed in the base; tool: in the tool")
    deg: Number(-3600.0, 3600.0, "deg") = Field(..., description="the angle (deg, right-handed about the axis)")
    duration_s: Positive(0.001, MAX_DURATION_S, "s") = Field(..., description="tau of eq 41 (s)")
    start_s: StartTime = Field(0.0, description="start time (s)")
    rows: Rows = Field(None, description="the orientation rows (default rx, ry, rz)")

    @model_validator(mode="after")
    def _axis(self) -> "Rotate":
        if len(self.axis) != 3:
            raise fail(f"must have 3 entries, got {len(self.axis)}", ".axis")
        if sum(a * a for a in self.axis) < 1e-18:
            raise fail("must not be the zero vector", ".axis")
        return self


class SpiralCircle(JobMapping):
    """The tilted spiral-circle of Example 2 (eqs 45-47)."""

    type: Literal["spiral_circle"]
    position_rows: Rows = Field(None, description="the 3 position rows (default x, y, z)")
    orientation_rows: Rows = Field(None, description="the orientation rows (default rx, ry, rz)")
    radius_mm: Positive(1e-3, MAX_COORD, "mm") = Field(300.0, description="radius r (mm)")
    period_s: Positive(0.01, MAX_DURATION_S, "s") = Field(5.0, description="tau (s)")
    phi1_deg: Number(-360.0, 360.0, "deg") = Field(-35.0, description="tilt phi1 (deg; the sign of docs/PAPER_NOTES.md)")
    phi2_deg: Number(-360.0, 360.0, "deg") = Field(20.0, description="tilt phi2 (deg)")
    direction: Direction = Field(-1, description="d = -1 or 1")
    orientation_to_deg: Numbers(-360.0, 360.0, "deg") = Field(
        None, description="X_o(inf), absolute (deg); omitted = keep X_o(0)")
    spiral_speed: Positive(1e-6, 1e3) = Field(4.0, description="the 4 of g(4t)")
    start_s: StartTime = Field(0.0, description="start time (s)")

    @model_validator(mode="after")
    def _three_angles(self) -> "SpiralCircle":
        if self.orientation_to_deg is not None and len(self.orientation_to_deg) != 3:
            raise fail(f"must have 3 entries, got {len(self.orientation_to_deg)}", ".orientation_to_deg")
        return self


def _sample_rows(v: Any) -> Any:
    if not isinstance(v, list) or len(v) < 2:
        raise fail("needs at least 2 rows [t_s, values...]")
    if len(v) > MAX_SAMPLES:
        raise fail(f"too many samples ({len(v)} > {MAX_SAMPLES})")
    return v


class Samples(JobMapping):
    """Time-stamped samples interpolated by a clamped C2 cubic spline (zero slope at both ends)."""

    type: Literal["samples"]
    rows: Rows = Field(..., description="the rows it drives: names or numbers from 1")
    file: Text = Field(None, description="a CSV: t_s then one column per row (mm or deg), # comments and one "
                              "header line allowed; relative to the job file")
    samples: Annotated[list[Numbers(-MAX_COORD, MAX_COORD, "s, mm or deg")], Field(min_length=2, max_length=MAX_SAMPLES),
                       BeforeValidator(_sample_rows)] = Field(
        None, description="inline rows [t_s, v1, ...] (s, then mm or deg)")
    absolute: Flag = Field(False, description="values are absolute (else displacements from X(0))")

    @model_validator(mode="after")
    def _one_source(self) -> "Samples":
        if (self.file is None) == (self.samples is None):
            raise fail("give exactly one of file (a CSV: t_s then one column per row) or samples (inline rows [t_s, v...])")
        for k, row in enumerate(self.samples or ()):
            if len(row) != 1 + len(self.rows):
                raise fail(f"must have {1 + len(self.rows)} entries, got {len(row)}", f".samples[{k}]")
            if not 0.0 <= row[0] <= MAX_DURATION_S:
                raise fail(f"t_s must be {range_text(0, MAX_DURATION_S, 's')}, got {row[0]:g}", f".samples[{k}][0]")
        return self


class Waypoint(JobMapping):
    """A pose of a waypoints path: the tool's position (base frame), its orientation or none (kept
    from the waypoint before), and the blend radius there."""

    position_mm: Numbers(-MAX_COORD, MAX_COORD, "mm") = Field(..., description="the tool's position, 3 numbers (mm)")
    rotvec_deg: Numbers(-MAX_COORD, MAX_COORD, "deg") = Field(
        None, description="its orientation as a rotation vector (deg; the rows rx, ry, rz); or axis and deg; "
        "neither: the orientation of the waypoint before")
    axis: Numbers(-1e6, 1e6) = Field(None, description="its orientation as a turn about this axis (3 numbers, any "
                                     "length but 0) from the base's axes, with deg")
    deg: Number(-3600.0, 3600.0, "deg") = Field(None, description="the angle of that turn (deg, right-handed)")
    blend_mm: NonNeg(MAX_COORD, "mm") = Field(
        None, description="inner waypoints: the blend radius here (mm; default the segment's blend_mm): the "
        "path leaves the straight legs this far from the waypoint and does not stop; 0 stops here")

    @model_validator(mode="after")
    def _pose(self) -> "Waypoint":
        if len(self.position_mm) != 3:
            raise fail(f"must have 3 entries, got {len(self.position_mm)}", ".position_mm")
        if self.rotvec_deg is not None and (self.axis is not None or self.deg is not None):
            raise fail("give one orientation: rotvec_deg, or axis and deg")
        if (self.axis is None) != (self.deg is None):
            raise fail("an orientation as a turn needs both axis and deg", ".axis" if self.axis is None else ".deg")
        for key in ("rotvec_deg", "axis"):
            if getattr(self, key) is not None and len(getattr(self, key)) != 3:
                raise fail(f"must have 3 entries, got {len(getattr(self, key))}", f".{key}")
        if self.axis is not None and sum(a * a for a in self.axis) < 1e-18:
            raise fail("must not be the zero vector", ".axis")
        return self


def _waypoint_list(v: Any) -> Any:
    if not isinstance(v, list) or len(v) < 2:
        raise fail("needs at least 2 waypoints (where the path starts and where it ends)")
    if len(v) > MAX_WAYPOINTS:
        raise fail(f"too many waypoints ({len(v)} > {MAX_WAYPOINTS})")
    return v


class Waypoints(JobMapping):
    """The tool through absolute poses along straight legs (the orientation along the shortest
    rotation), blended at the inner waypoints, as fast as its speed and acceleration limits allow
    from rest to rest (toppra: pip install 'rakcd[paths]')."""

    type: Literal["waypoints"]
    points: Annotated[list[Waypoint], Field(min_length=2, max_length=MAX_WAYPOINTS),
                      BeforeValidator(_waypoint_list)] = Field(
        ..., description="the poses, from where the path starts to where it ends: position_mm, and rotvec_deg or "
        "axis + deg (or neither: kept), blend_mm")
    blend_mm: NonNeg(MAX_COORD, "mm") = Field(
        0.0, description="the blend radius at every inner waypoint that gives none (mm; 0: the path stops there); "
        "at most half of either leg")
    speed_mm_s: Positive(0.01, 5000.0, "mm/s") = Field(100.0, description="the tool's largest speed (mm/s)")
    accel_mm_s2: Positive(0.01, 1e5, "mm/s^2") = Field(
        500.0, description="the tool's largest acceleration, the blends' centripetal one included (mm/s^2)")
    angular_speed_deg_s: Positive(0.01, 2000.0, "deg/s") = Field(
        45.0, description="the tool's largest angular speed (deg/s)")
    angular_accel_deg_s2: Positive(0.01, 1e5, "deg/s^2") = Field(
        180.0, description="the tool's largest angular acceleration (deg/s^2)")
    start_s: StartTime = Field(0.0, description="start time (s)")
    rows: Rows = Field(None, description="the rows it drives: x, y, z, then rx, ry, rz (default: those, the "
                       "orientation rows when a waypoint gives an orientation)")

    @model_validator(mode="after")
    def _ends_at_rest(self) -> "Waypoints":
        for k in (0, len(self.points) - 1):
            if self.points[k].blend_mm is not None:
                raise fail("the first and the last waypoint have no blend: the path starts and ends there at rest",
                           f".points[{k}].blend_mm")
        return self


SEGMENT_KINDS = ("cycloidal", "spiral_circle", "samples", "rotate", "waypoints")
SegmentItem = Annotated[tagged(Cycloidal, SpiralCircle, Samples, Rotate, Waypoints),
                        typed(SEGMENT_KINDS, f"each segment needs a type: {', '.join(SEGMENT_KINDS)}", True,
                               f"each segment needs a type: {', '.join(SEGMENT_KINDS)}")]


def _segments(v: Any) -> Any:
    if v is None:
        return []
    if isinstance(v, dict):
        return [v]
    if not isinstance(v, list):
        raise fail(f"must be a list of segments ({', '.join(SEGMENT_KINDS)})")
    return v


# ----------------------------------------------------------------------------- the job
class Limits(JobMapping):
    """When a run counts as diverged (the upload check refuses such a job)."""

    max_error_mm: Positive(1e-6, 1e5, "mm") = Field(
        25.0, description="a length row whose tracking error exceeds this (mm) is diverged")
    max_error_deg: Positive(1e-6, 360.0, "deg") = Field(5.0, description="the same for angle rows (deg)")


class JobFile(JobMapping):
    """A job file: one run of the adaptive kinematic controller (docs/JOBS.md). Lengths mm, angles deg."""

    model_config = ConfigDict(title="rakcd job")

    name: Name(MAX_NAME_CHARS) = Field(None, description="shown in listings and reports (default: the file stem)")
    description: TextAtMost(MAX_DESCRIPTION_CHARS) | None = Field(None, description="free text")
    robot: RobotField = Field(None, description="puma562, puma562_extra_link, puma562_dh, iiwa14, a DH "
                                     "description .yaml, a .urdf (FILE.urdf:BASE:TIP), or a mapping (urdf or name, "
                                     "tool, base_frame); required unless the daemon's robot is meant")
    start_deg: Numbers(-MAX_JOINT_DEG, MAX_JOINT_DEG, "deg") | None = Field(
        None, description="start joints for offline simulation (deg), one per joint; "
                                      "the daemon always starts from the arm's measured joints")
    tasks: Annotated[list[TaskItem], BeforeValidator(_tasks), Field(min_length=1)] = Field(
        ..., description="the posture tasks that make up X (eq 4), in order")
    criterion: Annotated[Criterion, BeforeValidator(
        _criterion, json_schema_input_type=Criterion | Literal[CRITERION_KINDS] | None)] = Field(
        Criterion(), description="the null-space criterion: a mapping or its type's name")
    controller: Annotated[Controller, BeforeValidator(lambda v: {} if v is None else v,
                                                        json_schema_input_type=Controller | None)] = Field(
        Controller(), description="controller parameters")
    trajectory: Annotated[list[SegmentItem], BeforeValidator(
        _segments, json_schema_input_type=list[SegmentItem] | SegmentItem | None)] = Field(
        [], description="desired motion: segments (one mapping = a one-segment list); rows not driven hold X(0)")
    duration_s: Positive(0.01, MAX_DURATION_S, "s") = Field(
        None, description=f"length of the run (s; default: the end of the trajectory + 1 s; at most {MAX_DURATION_S:g} s)")
    limits: Annotated[Limits, BeforeValidator(lambda v: {} if v is None else v, json_schema_input_type=Limits | None)] = Field(
        Limits(), description="divergence limits")


def _no_null_defaults(node: Any) -> Any:
    """Drop ``"default": null`` where null is not a valid value (an optional key that must not be
    null: absent means the default, which the description tells)."""
    if isinstance(node, dict):
        out = {k: _no_null_defaults(v) for k, v in node.items()}
        nullable = any(a.get("type") == "null" for a in out.get("anyOf", ()) if isinstance(a, dict))
        if "default" in out and out["default"] is None and not nullable:
            del out["default"]
        return out
    if isinstance(node, list):
        return [_no_null_defaults(v) for v in node]
    return node


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a job file, for editors (``rakc schema``)."""
    schema = _no_null_defaults(JobFile.model_json_schema(mode="validation"))
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
