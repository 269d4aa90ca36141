"""The checks of a job that need its robot, after the schema's, and the SI specs they give.

Each function takes the validated document (:class:`rakcd.core.job.schema.JobFile`, file units)
and what it needs of the robot or the posture, and raises :class:`Refusal` naming the field;
:mod:`rakcd.core.job.parse` adds the file and the line. Lengths mm -> m, angles deg -> rad here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from rakcd.core.controller.params import ControllerParams
from rakcd.core.posture import Posture
from rakcd.core.robots import Robot
from rakcd.core.tasks import TaskError
from rakcd.core.lie import rot, rotvec_to_matrix
from rakcd.core.motion.blends import BlendedPath
from rakcd.core.motion.timelaw import Limits as PathLimits, TimeLawError, time_optimal
from rakcd.core.motion.trajectory import Sampled, TrajectoryError
from rakcd.core.job import schema as s
from rakcd.core.job.errors import Refusal
from rakcd.core.job.specs import (CriterionSpec, CycloidalSpec, ElbowHeightSpec, JointSpec, OrientationSpec, PositionSpec, RotateSpec, SamplesSpec, SegmentSpec, SpiralCircleSpec, TaskSpec, WaypointsSpec)

#: a CSV of samples (text, its name for errors, the number of value columns) -> (times, values)
SamplesReader = Callable[[str, str, int], tuple[np.ndarray, np.ndarray]]


def start_joints(start_deg: list[float] | None, robot: Robot) -> np.ndarray | None:
    """``start_deg`` -> Theta(0) (rad), one per joint and inside the joint limits."""
    if start_deg is None:
        return None
    if len(start_deg) != robot.n:
        raise Refusal("start_deg", f"must have {robot.n} entries, got {len(start_deg)}")
    theta0 = np.radians(start_deg)
    for j in range(robot.n):
        if not robot.q_min[j] <= theta0[j] <= robot.q_max[j]:
            raise Refusal(f"start_deg[{j}]", f"joint {j + 1} at {start_deg[j]:g} deg is outside its limits "
                          f"[{math.degrees(robot.q_min[j]):g}, {math.degrees(robot.q_max[j]):g}] deg")
    return theta0


def _task_spec(t: s.PositionTask | s.OrientationTask | s.ElbowHeightTask | s.JointTask, robot: Robot) -> TaskSpec:
    if isinstance(t, s.PositionTask):
        point = t.point if t.point is not None else next((p for p in ("tool", "tip") if p in robot.point_names), robot.point_names[-1])
        return PositionSpec(point=point, name=t.name)
    if isinstance(t, s.OrientationTask):
        return OrientationSpec(representation=t.representation, jacobian=t.jacobian, name=t.name)
    if isinstance(t, s.ElbowHeightTask):
        return ElbowHeightSpec(point="elbow" if t.point is None else t.point, name=t.name)
    return JointSpec(joint=t.joint, name=t.name)


def task_specs(tasks: list, robot: Robot) -> tuple[tuple[TaskSpec, ...], Posture]:
    """The tasks' specs (defaults resolved against the robot) and the posture they make."""
    specs = tuple(_task_spec(t, robot) for t in tasks)
    try:
        posture = Posture(robot, [spec.build() for spec in specs])
    except (TaskError, TypeError) as exc:
        raise Refusal("tasks", str(exc)) from None
    if len(set(posture.row_names)) != len(posture.row_names):
        raise Refusal("tasks", f"posture rows must have distinct names, got {posture.row_names} (give tasks a name)")
    if posture.m > robot.n:
        raise Refusal("tasks", f"{posture.m} posture rows for {robot.n} joints: at most {robot.n} rows can be tracked")
    return specs, posture


def criterion_spec(c: s.Criterion) -> CriterionSpec:
    return CriterionSpec(type=c.type, gamma=c.gamma)


def controller_params(c: s.Controller, gamma: float, m: int) -> ControllerParams:
    """The ``controller:`` mapping (file units) -> ControllerParams (SI); gain lists need m entries."""
    for key in ("kp", "k0"):
        v = getattr(c, key)
        if isinstance(v, list) and len(v) != m:
            raise Refusal(f"controller.{key}", f"must have {m} entries, got {len(v)}")
    return ControllerParams(
        period=c.period_ms / 1000.0,
        jacobian_period=None if c.jacobian_period_ms is None else c.jacobian_period_ms / 1000.0,
        delay=c.delay, alpha=c.alpha, sigma=c.sigma,
        kp=list(c.kp) if isinstance(c.kp, list) else c.kp, k0=list(c.k0) if isinstance(c.k0, list) else c.k0,
        beta0=c.beta0, w0=c.w0, gamma=gamma, damping=c.damping, sv0=c.sv0, diagnostics=c.diagnostics,
        baseline=c.baseline, baseline_k=c.baseline_k, jacobian_update=c.jacobian_update,
        event_threshold_m_s=c.event_threshold_mm_s / 1000.0,
        event_threshold_rad_s=math.radians(c.event_threshold_deg_s),
        event_min_cycles=c.event_min_cycles)


def scale_of(units: list[str]) -> np.ndarray:
    """File unit -> SI factor per row: mm -> m, deg -> rad."""
    return np.array([1e-3 if u == "m" else math.pi / 180.0 for u in units])


def rows_of(value: list, names: list[str], path: str) -> tuple[int, ...]:
    """Posture rows as written (names, ``x1``..., or numbers from 1) -> 0-based indices."""
    out = []
    for i, r in enumerate(value):
        if isinstance(r, int) and not isinstance(r, bool) and 1 <= r <= len(names):
            out.append(r - 1)
        elif isinstance(r, str) and r in names:
            out.append(names.index(r))
        elif isinstance(r, str) and r.startswith("x") and r[1:].isdigit() and 1 <= int(r[1:]) <= len(names):
            out.append(int(r[1:]) - 1)
        else:
            raise Refusal(f"{path}[{i}]", f"unknown posture row {r!r} (rows are {', '.join(names)})")
    if len(set(out)) != len(out):
        raise Refusal(path, "a row is listed twice")
    return tuple(out)


def _rotation_rows(names: list[str], path: str, what: str) -> tuple[int, ...]:
    """The rows rx, ry, rz, or a Refusal saying ``what`` needs an orientation task."""
    if not {"rx", "ry", "rz"} <= set(names):
        raise Refusal(path, f"{what} needs an orientation task (rows rx, ry, rz) to know the tool's "
                            f"orientation; the job's rows are {', '.join(names)}")
    return tuple(names.index(n) for n in ("rx", "ry", "rz"))


def _cycloidal(seg: s.Cycloidal, names: list[str], scale: np.ndarray, path: str) -> CycloidalSpec:
    rows = rows_of(seg.rows, names, f"{path}.rows")
    goal = np.array(seg.to if seg.to is not None else seg.by) * scale[list(rows)]
    tool = None
    if seg.frame == "tool":
        tool = _rotation_rows(names, f"{path}.frame", "frame: tool")
        pos = tuple(names.index(n) for n in ("x", "y", "z") if n in names)
        if rows != pos or len(pos) != 3:
            raise Refusal(f"{path}.rows", "frame: tool moves the position rows x, y, z (in that order)")
    return CycloidalSpec(rows=rows, goal=tuple(goal.tolist()), duration=seg.duration_s, t0=seg.start_s,
                         absolute=seg.to is not None, tool_rows=tool)


def _rotate(seg: s.Rotate, names: list[str], path: str) -> RotateSpec:
    rows = (rows_of(seg.rows, names, f"{path}.rows") if seg.rows is not None
            else _rotation_rows(names, path, "a rotate segment"))
    if len(rows) != 3:
        raise Refusal(f"{path}.rows", "a rotate segment turns the 3 orientation rows (rx, ry, rz)")
    a = np.asarray(seg.axis, dtype=float)
    a = a / np.linalg.norm(a)
    return RotateSpec(rows=rows, axis=(float(a[0]), float(a[1]), float(a[2])), angle=math.radians(seg.deg),
                      duration=seg.duration_s, frame=seg.frame, t0=seg.start_s)


def _waypoint_rotations(seg: s.Waypoints, path: str) -> np.ndarray | None:
    """Each waypoint's orientation (rotation matrices), the one before where a waypoint gives
    none; None when no waypoint gives one."""
    given = [p.rotvec_deg is not None or p.axis is not None for p in seg.points]
    if not any(given):
        return None
    if not given[0]:
        k = given.index(True)
        raise Refusal(f"{path}.points[0]", f"needs an orientation (rotvec_deg, or axis and deg): points[{k}] gives "
                      "one, and the path's orientation starts from the first waypoint's")
    out = []
    for p in seg.points:
        if p.rotvec_deg is not None:
            out.append(rotvec_to_matrix(np.radians(p.rotvec_deg)))
        elif p.axis is not None:
            a = np.asarray(p.axis, dtype=float)
            out.append(rot(math.radians(p.deg), a / np.linalg.norm(a)))
        else:
            out.append(out[-1])
    return np.array(out)


def _waypoint_pieces(seg: s.Waypoints, P: np.ndarray, R: np.ndarray, path: str) -> list[BlendedPath]:
    """The waypoints as blended paths, split where the path stops (an inner blend of 0): each
    blend at most half of either leg, and only between legs that move the tool's position."""
    radii = [(p.blend_mm if p.blend_mm is not None else seg.blend_mm) / 1000.0 for p in seg.points]
    dist = np.linalg.norm(np.diff(P, axis=0), axis=1)
    for k in range(1, len(P)):
        if dist[k - 1] <= 1e-9 and np.allclose(R[k], R[k - 1], atol=1e-12):
            raise Refusal(f"{path}.points[{k}]", f"is the same pose as points[{k - 1}]")
    pieces, first = [], 0
    for k in range(1, len(P)):
        r = radii[k] if k < len(P) - 1 else 0.0
        if r > 0.0:
            field = f"{path}.points[{k}].blend_mm" if seg.points[k].blend_mm is not None else f"{path}.blend_mm"
            for leg, other in ((k - 1, k - 1), (k, k + 1)):
                if dist[leg] <= 1e-9:
                    raise Refusal(field, f"a blend needs the legs on both sides to move the tool: the leg from "
                                  f"points[{leg}] to points[{leg + 1}] only turns it (blend 0 there: it stops)")
                if r > 0.5 * dist[leg] * (1.0 + 1e-9):
                    raise Refusal(field, f"{r * 1e3:g} mm at points[{k}] is more than half the leg to "
                                  f"points[{other}] ({dist[leg] * 1e3:g} mm): at most {dist[leg] * 500:g} mm")
            continue
        pieces.append(BlendedPath(P[first:k + 1], R[first:k + 1], np.array(radii[first + 1:k])))
        first = k
    return pieces


def _waypoints(seg: s.Waypoints, names: list[str], path: str) -> WaypointsSpec:
    R = _waypoint_rotations(seg, path)
    position = tuple(names.index(n) for n in ("x", "y", "z") if n in names)
    if seg.rows is not None:
        rows = rows_of(seg.rows, names, f"{path}.rows")
        tool = position + (_rotation_rows(names, f"{path}.rows", "a waypoint's orientation")
                           if len(rows) == 6 else ())
        if len(position) != 3 or rows != tool:
            raise Refusal(f"{path}.rows", "a waypoints segment drives the tool's position rows x, y, z, and then "
                          "its orientation rows rx, ry, rz, in that order")
    else:
        if len(position) != 3:
            raise Refusal(path, "a waypoints segment needs a position task (rows x, y, z)")
        rows = position + (() if R is None else _rotation_rows(names, path, "a waypoint's orientation"))
    if R is None and len(rows) == 6:
        raise Refusal(f"{path}.points[0]", "needs an orientation (rotvec_deg, or axis and deg): the segment drives "
                      "the orientation rows")
    if R is not None and len(rows) == 3:
        raise Refusal(f"{path}.rows", "the waypoints give orientations: add the orientation rows rx, ry, rz")
    P = np.array([p.position_mm for p in seg.points]) / 1000.0
    R = R if R is not None else np.tile(np.eye(3), (len(P), 1, 1))
    limits = PathLimits(speed=seg.speed_mm_s / 1000.0, accel=seg.accel_mm_s2 / 1000.0,
                        angular_speed=math.radians(seg.angular_speed_deg_s),
                        angular_accel=math.radians(seg.angular_accel_deg_s2))
    pieces = _waypoint_pieces(seg, P, R, path)
    try:
        laws = tuple(time_optimal(piece, limits) for piece in pieces)
    except TimeLawError as exc:
        raise Refusal(path, str(exc)) from None
    return WaypointsSpec(rows=rows, paths=tuple(pieces), laws=laws, t0=seg.start_s)


def _spiral(seg: s.SpiralCircle, names: list[str], path: str) -> SpiralCircleSpec:
    prow = (rows_of(seg.position_rows, names, f"{path}.position_rows") if seg.position_rows is not None
            else tuple(names.index(n) for n in ("x", "y", "z") if n in names))
    orow = (rows_of(seg.orientation_rows, names, f"{path}.orientation_rows") if seg.orientation_rows is not None
            else tuple(names.index(n) for n in ("rx", "ry", "rz") if n in names))
    if len(prow) != 3:
        raise Refusal(f"{path}.position_rows", "needs 3 position rows (a position task)")
    if seg.orientation_to_deg is not None and len(orow) != 3:
        raise Refusal(f"{path}.orientation_rows", "orientation_to_deg needs 3 orientation rows")
    ogoal = None if seg.orientation_to_deg is None else tuple(np.radians(seg.orientation_to_deg).tolist())
    return SpiralCircleSpec(position_rows=prow, orientation_rows=orow, radius=seg.radius_mm / 1000.0,
                            period=seg.period_s, phi1=math.radians(seg.phi1_deg), phi2=math.radians(seg.phi2_deg),
                            direction=seg.direction, orientation_goal=ogoal, spiral_speed=seg.spiral_speed,
                            t0=seg.start_s)


def _samples(seg: s.Samples, names: list[str], scale: np.ndarray, path: str, files: Callable[[str], str],
             base_dir: Path | None, read_csv: SamplesReader) -> SamplesSpec:
    rows = rows_of(seg.rows, names, f"{path}.rows")
    if seg.file is not None:
        fpath = Path(seg.file)
        if base_dir is not None and not fpath.is_absolute():
            fpath = base_dir / fpath                 # names it in errors; files() reads it
        try:
            ftext = files(seg.file)
        except OSError as exc:
            raise Refusal(f"{path}.file", f"cannot read {seg.file[:200]}: {exc.strerror or exc}") from None
        times, vals = read_csv(ftext, str(fpath)[:200], len(rows))
    else:
        arr = np.array(seg.samples, dtype=float)
        times, vals = arr[:, 0], arr[:, 1:]
    vals = vals * scale[list(rows)]
    try:
        Sampled(rows=list(rows), times=times, values=vals, absolute=seg.absolute)
    except TrajectoryError as exc:
        raise Refusal(path, str(exc)) from None
    return SamplesSpec(rows=rows, times=times, values=vals, absolute=seg.absolute)


def segment_specs(segments: list, posture: Posture, files: Callable[[str], str], base_dir: Path | None,
                  read_csv: SamplesReader) -> tuple[SegmentSpec, ...]:
    """The trajectory's segments with their rows resolved and their values in SI."""
    names, scale = posture.row_names, scale_of(posture.row_units)
    out: list[SegmentSpec] = []
    for i, seg in enumerate(segments):
        path = f"trajectory[{i}]"
        if isinstance(seg, s.Cycloidal):
            out.append(_cycloidal(seg, names, scale, path))
        elif isinstance(seg, s.SpiralCircle):
            out.append(_spiral(seg, names, path))
        elif isinstance(seg, s.Rotate):
            out.append(_rotate(seg, names, path))
        elif isinstance(seg, s.Waypoints):
            out.append(_waypoints(seg, names, path))
        else:
            out.append(_samples(seg, names, scale, path, files, base_dir, read_csv))
    return tuple(out)


def duration_of(duration_s: float | None, segments: tuple[SegmentSpec, ...]) -> float:
    """The run's length (s): ``duration_s``, else the trajectory's end + 1 s; at most MAX_DURATION_S."""
    duration = duration_s if duration_s is not None else max((g.end_time() for g in segments), default=0.0) + 1.0
    if duration > s.MAX_DURATION_S:
        raise Refusal("duration_s", f"{duration:g} s is longer than the {s.MAX_DURATION_S:g} s a run may last")
    return duration
