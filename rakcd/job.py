"""Job files: one run of the controller described in YAML (or a CSV of samples), validated.

Errors name the file, the line and the field (``job.yaml:14: controller.alpha: must be a
positive number, got -1``). The full format, every key with its unit and default, is in
``docs/JOBS.md``. Lengths are mm and angles deg in files; everything is SI once parsed.
"""

from __future__ import annotations

import csv
import errno
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from .errors import RakcdError
from .controller import ControllerError, ControllerParams
from .criteria import CRITERIA, Criterion
from .posture import Posture
from .robots import Robot, RobotError, describe_robot, load_robot
from .tasks import DEFAULT_ORIENTATION, ORIENTATION_REPRESENTATIONS, TASK_TYPES, Task, TaskError, make_task
from .trajectory import Cycloidal, Sampled, SpiralCircle, Trajectory, TrajectoryError

#: largest job file accepted (bytes)
MAX_JOB_BYTES = 4 * 1024 * 1024
#: most samples in a sampled trajectory
MAX_SAMPLES = 200_000
#: longest run (s)
MAX_DURATION_S = 3600.0

TOP_KEYS = {"name", "description", "robot", "start_deg", "tasks", "criterion", "controller", "trajectory",
            "duration_s", "limits"}
CONTROLLER_KEYS = {"period_ms", "jacobian_period_ms", "delay", "alpha", "sigma", "kp", "k0", "beta0", "w0",
                   "damping", "sv0", "diagnostics", "baseline", "baseline_k",
                   "jacobian_update", "event_threshold_mm_s", "event_threshold_deg_s", "event_min_cycles"}
LIMIT_KEYS = {"max_error_mm", "max_error_deg"}


class JobError(RakcdError, ValueError):
    """A job file is invalid. ``str()`` gives ``source:line: path: message``."""

    def __init__(self, path: str, message: str, source: str = "<job>", line: int | None = None) -> None:
        self.path, self.message, self.source, self.line = path, message, source, line
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {path + ': ' if path else ''}{message}")


@dataclass
class Job:
    """A validated job: everything needed to build a run, in SI units.

    Build fresh run objects (tasks, criterion, trajectory) with :meth:`posture`,
    :meth:`make_criterion` and :meth:`make_trajectory`: they hold per-run state.
    """

    name: str
    robot: Robot
    robot_name: str
    theta0: np.ndarray | None
    task_specs: list[dict]
    criterion_spec: dict
    params: ControllerParams
    segment_specs: list[dict]
    duration: float
    max_error_m: float = 0.025
    max_error_rad: float = math.radians(5.0)
    source: str = "<job>"
    text: str = ""
    row_names: list[str] = field(default_factory=list)
    row_units: list[str] = field(default_factory=list)

    def posture(self) -> Posture:
        return Posture(self.robot, [_make_task(s) for s in self.task_specs])

    def make_criterion(self) -> Criterion:
        spec = dict(self.criterion_spec)
        kind = spec.pop("type")
        spec.pop("gamma", None)
        return CRITERIA[kind](**spec)

    def make_trajectory(self) -> Trajectory:
        return Trajectory([_make_segment(s) for s in self.segment_specs], len(self.row_names))


# ----------------------------------------------------------------------------- line numbers
#: most YAML nodes a job may expand to (aliases count each time they are used)
MAX_NODES = 200_000


def _line_map(text: str, source: str = "<job>") -> dict[str, int]:
    """Field path -> 1-based line, from the YAML node tree.

    Raises JobError for a document nested too deeply or expanding to more than MAX_NODES nodes
    (an alias bomb); returns {} when the text is not valid YAML (the loader reports that).
    """
    lines: dict[str, int] = {}
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:
        raise JobError("", "YAML nested too deeply", source) from None
    except (yaml.YAMLError, ValueError, TypeError, IndexError):
        return lines
    if root is None:
        return lines
    stack = [(root, "")]
    visits = 0
    while stack:
        node, path = stack.pop()
        visits += 1
        if visits > MAX_NODES:
            raise JobError("", f"the document expands to more than {MAX_NODES} YAML nodes (aliases?)", source)
        lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                key = k.value if isinstance(k, yaml.ScalarNode) else "?"
                p = f"{path}.{key}" if path else str(key)
                lines.setdefault(p, k.start_mark.line + 1)
                stack.append((v, p))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                stack.append((v, f"{path}[{i}]"))
    return lines


class _Ctx:
    def __init__(self, source: str, text: str) -> None:
        self.source = source
        self.lines = _line_map(text, source)

    def err(self, path: str, message: str) -> JobError:
        line = None
        p = path
        while p:
            if p in self.lines:
                line = self.lines[p]
                break
            p = p.rsplit(".", 1)[0] if "." in p else (p.rsplit("[", 1)[0] if "[" in p else "")
        return JobError(path, message, self.source, line)

    # typed getters ----------------------------------------------------------------------
    def number(self, value: Any, path: str, *, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(value, str):
            try:  # YAML 1.1 reads 1e9 as text; accept it as the number it plainly is
                value = float(value) if value.strip().lower() not in ("nan", "inf", "-inf", "+inf", "infinity") else value
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.err(path, f"must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.err(path, f"must be a finite number, got {value!r}")
        if positive and v <= 0:
            raise self.err(path, f"must be positive, got {value!r}")
        if nonneg and v < 0:
            raise self.err(path, f"must not be negative, got {value!r}")
        return v

    def numbers(self, value: Any, path: str, length: int | None = None) -> list[float]:
        if not isinstance(value, list):
            raise self.err(path, f"must be a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise self.err(path, f"must have {length} entries, got {len(value)}")
        return [self.number(v, f"{path}[{i}]") for i, v in enumerate(value)]

    def keys(self, d: Any, path: str, allowed: set[str]) -> dict:
        if not isinstance(d, dict):
            raise self.err(path, f"must be a mapping, got {type(d).__name__}")
        unknown = sorted(str(k) for k in d if k not in allowed)
        if unknown:
            raise self.err(f"{path}.{unknown[0]}" if path else unknown[0],
                           f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return d


# ----------------------------------------------------------------------------- builders
def _make_task(spec: dict) -> Task:
    return make_task(spec)


def _make_segment(spec: dict):
    kind = spec["type"]
    if kind == "cycloidal":
        return Cycloidal(rows=spec["rows"], goal=np.array(spec["goal"]), duration=spec["duration"],
                         t0=spec["t0"], absolute=spec["absolute"])
    if kind == "spiral_circle":
        return SpiralCircle(position_rows=spec["position_rows"], orientation_rows=spec["orientation_rows"],
                            radius=spec["radius"], period=spec["period"], phi1=spec["phi1"], phi2=spec["phi2"],
                            direction=spec["direction"],
                            orientation_goal=None if spec["orientation_goal"] is None else np.array(spec["orientation_goal"]),
                            spiral_speed=spec["spiral_speed"], t0=spec["t0"])
    return Sampled(rows=spec["rows"], times=np.array(spec["times"]), values=np.array(spec["values"]),
                   absolute=spec["absolute"])


TASK_KEYS = {
    "position": {"type", "point", "name"},
    "orientation": {"type", "representation", "jacobian", "name"},
    "elbow_height": {"type", "point", "name"},
    "joint": {"type", "joint", "name"},
}
SEGMENT_KEYS = {
    "cycloidal": {"type", "rows", "to", "by", "duration_s", "start_s"},
    "spiral_circle": {"type", "position_rows", "orientation_rows", "radius_mm", "period_s", "phi1_deg", "phi2_deg",
                      "direction", "orientation_to_deg", "spiral_speed", "start_s"},
    "samples": {"type", "rows", "file", "samples", "absolute"},
}


def _no_files(ref: str) -> str:
    """The ``files`` reader of a job given without one: every reference is refused."""
    raise FileNotFoundError(errno.ENOENT, "not given with the job (parse_job reads no file: pass files=, "
                            "or load the job with rakcd.jobload.load_job)", ref)


def _scale(units: list[str]) -> np.ndarray:
    """File unit -> SI factor per row: mm -> m, deg -> rad."""
    return np.array([1e-3 if u == "m" else math.pi / 180.0 for u in units])


def parse_job(text: str, source: str = "<job>", base_dir: Path | None = None,
              default_robot: str | None = None, files: Callable[[str], str] | None = None) -> Job:
    """Parse and validate a YAML job. Raises JobError naming the line and field.

    Reads no file: every file the job refers to (``samples: file:``, a ``robot:`` DH ``.yaml``,
    ``.urdf`` or ``joint_limits``) comes through ``files`` (reference as written in the job ->
    text; raises OSError), the shells' reader: the daemon's uploads (rakcd/daemon/jobfiles.py)
    or the disk beside the job file (:func:`rakcd.jobload.load_job`). Without ``files`` a
    referenced file is refused. ``base_dir`` (the job file's folder) only names a URDF robot.
    """
    if files is None:
        files = _no_files
    if len(text.encode("utf-8", "replace")) > MAX_JOB_BYTES:
        raise JobError("", f"file too large ({len(text)} bytes > {MAX_JOB_BYTES})", source)
    ctx = _Ctx(source, text)        # refuses over-deep or alias-bomb documents first
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise JobError("", f"not valid YAML: {problem}", source, mark.line + 1 if mark else None) from None
    except RecursionError:
        raise JobError("", "YAML nested too deeply", source) from None
    except (ValueError, TypeError, IndexError, OverflowError, AttributeError) as exc:
        # PyYAML's constructors raise these on some malformed scalars (e.g. an empty tagged float)
        raise JobError("", f"not valid YAML: {exc}", source) from None
    try:
        return _parse_doc(doc, ctx, text, source, base_dir, default_robot, files)
    except JobError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, OverflowError, RecursionError) as exc:
        # a shape the checks above did not anticipate: still a clear refusal, never a traceback
        raise JobError("", f"invalid job ({type(exc).__name__}: {exc})", source) from None


def _parse_robot(doc: dict, ctx: "_Ctx", base_dir: Path | None, default_robot: str | None,
                 files: Callable[[str], str] | None = None) -> tuple[Robot, str]:
    """``robot:`` (a name, a file or a mapping, see docs/JOBS.md "Robots") -> (model, robot_name)."""
    robot_spec = doc.get("robot", default_robot)
    if not isinstance(robot_spec, (str, dict)):
        raise ctx.err("robot", "missing: name a robot (puma562, puma562_extra_link, puma562_dh, iiwa14, a DH .yaml, "
                      "a .urdf) or give {urdf: FILE, base: LINK, tip: LINK}")
    try:
        if "robot" not in doc:
            robot = load_robot(robot_spec)               # the default robot: a built-in name
        else:
            from .jobrefs import robot_from_files
            robot = robot_from_files(robot_spec, files)
    except OSError as exc:
        raise ctx.err("robot", f"cannot read the robot's file: {exc.strerror or exc}") from None
    except RobotError as exc:
        field_, _, rest = str(exc).partition(": ")
        if field_.startswith("robot.") and " " not in field_:     # "robot.tool.xyz_mm: ..." names its field
            raise ctx.err(field_, rest) from None
        raise ctx.err("robot", str(exc)) from None
    robot_name = describe_robot(robot_spec, base_dir)
    return robot, robot_name


def _parse_tasks(doc: dict, ctx: "_Ctx", robot: Robot) -> tuple[list[dict], Posture]:
    """``tasks:`` -> (validated specs with their defaults filled in, the posture they make)."""
    tasks_doc = doc.get("tasks")
    if not isinstance(tasks_doc, list) or not tasks_doc:
        raise ctx.err("tasks", "must be a non-empty list of posture tasks (position, orientation, elbow_height, joint)")
    task_specs = []
    for i, t in enumerate(tasks_doc):
        path = f"tasks[{i}]"
        if not isinstance(t, dict) or "type" not in t:
            raise ctx.err(path, "each task needs a type (position, orientation, elbow_height, joint)")
        kind = t["type"]
        if not isinstance(kind, str) or kind not in TASK_TYPES:
            raise ctx.err(f"{path}.type", f"unknown task {kind!r} (known: {', '.join(TASK_TYPES)})")
        ctx.keys(t, path, TASK_KEYS[kind])
        spec = dict(t)
        if kind == "position" and "point" not in spec:
            spec["point"] = next((p for p in ("tool", "tip") if p in robot.point_names), robot.point_names[-1])
        if kind == "orientation":
            rep = spec.setdefault("representation", DEFAULT_ORIENTATION)
            if not isinstance(rep, str) or rep not in ORIENTATION_REPRESENTATIONS:
                raise ctx.err(f"{path}.representation", f"unknown orientation representation {rep!r} "
                              f"(known: {', '.join(ORIENTATION_REPRESENTATIONS)})")
            if rep != "equivalent_axis" and "jacobian" in spec:
                raise ctx.err(f"{path}.jacobian", "jacobian (exact or geometric) is an option of representation: "
                              "equivalent_axis (the paper's); rotation_vector always uses the geometric Jacobian")
        task_specs.append(spec)
    try:
        posture = Posture(robot, [_make_task(s) for s in task_specs])
    except (TaskError, TypeError) as exc:
        raise ctx.err("tasks", str(exc)) from None
    if len(set(posture.row_names)) != len(posture.row_names):
        raise ctx.err("tasks", f"posture rows must have distinct names, got {posture.row_names} (give tasks a name)")
    if posture.m > robot.n:
        raise ctx.err("tasks", f"{posture.m} posture rows for {robot.n} joints: at most {robot.n} rows can be tracked")
    return task_specs, posture


def _parse_doc(doc: Any, ctx: "_Ctx", text: str, source: str, base_dir: Path | None,
               default_robot: str | None, files: Callable[[str], str] | None = None) -> Job:
    """The checks of :func:`parse_job` on the loaded document."""
    if not isinstance(doc, dict):
        raise ctx.err("", "a job file must be a YAML mapping (key: value lines)")
    ctx.keys(doc, "", TOP_KEYS)

    robot, robot_name = _parse_robot(doc, ctx, base_dir, default_robot, files)

    theta0 = None
    if doc.get("start_deg") is not None:
        start = ctx.numbers(doc["start_deg"], "start_deg", robot.n)
        theta0 = np.radians(start)
        for j in range(robot.n):
            if not robot.q_min[j] <= theta0[j] <= robot.q_max[j]:
                raise ctx.err(f"start_deg[{j}]", f"joint {j + 1} at {start[j]:g} deg is outside its limits "
                              f"[{math.degrees(robot.q_min[j]):g}, {math.degrees(robot.q_max[j]):g}] deg")

    task_specs, posture = _parse_tasks(doc, ctx, robot)
    units = posture.row_units
    scale = _scale(units)

    # criterion --------------------------------------------------------------------------
    crit_doc = doc.get("criterion", {"type": "none"})
    if isinstance(crit_doc, str) or crit_doc is None:
        crit_doc = {"type": crit_doc or "none"}
    ctx.keys(crit_doc, "criterion", {"type", "gamma"})
    ckind = crit_doc.get("type", "none")
    if not isinstance(ckind, str) or ckind not in CRITERIA:
        raise ctx.err("criterion.type", f"unknown criterion {ckind!r} (known: {', '.join(CRITERIA)})")
    gamma = ctx.number(crit_doc.get("gamma", 1.0), "criterion.gamma", nonneg=True)
    criterion_spec = {"type": ckind}

    # controller -------------------------------------------------------------------------
    cdoc = ctx.keys(doc.get("controller", {}) or {}, "controller", CONTROLLER_KEYS)
    tj = cdoc.get("jacobian_period_ms", 100)
    if tj == "never" or tj is None:
        tj_s = None
    else:
        tj_s = ctx.number(tj, "controller.jacobian_period_ms", positive=True) / 1000.0

    def gains(key: str) -> float | list[float]:
        v = cdoc.get(key, 0.0)
        if isinstance(v, list):
            return [ctx.number(x, f"controller.{key}[{i}]", nonneg=True) for i, x in enumerate(ctx.numbers(v, f"controller.{key}", posture.m))]
        return ctx.number(v, f"controller.{key}", nonneg=True)

    for key in ("delay", "baseline"):
        if key in cdoc and not isinstance(cdoc[key], bool):
            raise ctx.err(f"controller.{key}", f"must be true or false, got {cdoc[key]!r}")
    params = ControllerParams(
        period=ctx.number(cdoc.get("period_ms", 2), "controller.period_ms", positive=True) / 1000.0,
        jacobian_period=tj_s,
        delay=cdoc.get("delay", True),
        alpha=ctx.number(cdoc.get("alpha", 1e9), "controller.alpha", positive=True),
        sigma=ctx.number(cdoc.get("sigma", 0.7), "controller.sigma", nonneg=True),
        kp=gains("kp"), k0=gains("k0"),
        beta0=ctx.number(cdoc.get("beta0", 0.007), "controller.beta0", nonneg=True),
        w0=ctx.number(cdoc.get("w0", 0.015), "controller.w0", positive=True),
        gamma=gamma,
        damping=cdoc.get("damping", "manipulability"),
        sv0=ctx.number(cdoc.get("sv0", 0.05), "controller.sv0", positive=True),
        diagnostics=cdoc.get("diagnostics", "basic"),
        baseline=cdoc.get("baseline", False),
        baseline_k=ctx.number(cdoc.get("baseline_k", 200.0), "controller.baseline_k", positive=True),
        jacobian_update=cdoc.get("jacobian_update", "periodic"),
        event_threshold_m_s=ctx.number(cdoc.get("event_threshold_mm_s", 35.0), "controller.event_threshold_mm_s", positive=True) / 1000.0,
        event_threshold_rad_s=math.radians(ctx.number(cdoc.get("event_threshold_deg_s", math.degrees(0.05)),
                                                      "controller.event_threshold_deg_s", positive=True)),
        event_min_cycles=cdoc.get("event_min_cycles", 1),
    )
    try:
        params.validate()
    except ControllerError as exc:
        msg = str(exc)
        key = next((k for k in CONTROLLER_KEYS if msg.startswith(k.replace("_ms", "").replace("period_ms", "period"))), "")
        raise ctx.err(f"controller.{key}" if key else "controller", msg) from None

    # trajectory -------------------------------------------------------------------------
    traj_doc = doc.get("trajectory")
    if traj_doc is None:
        traj_doc = []
    if isinstance(traj_doc, dict):
        traj_doc = [traj_doc]
    if not isinstance(traj_doc, list):
        raise ctx.err("trajectory", "must be a list of segments (cycloidal, spiral_circle, samples)")
    names = posture.row_names

    def rows_of(value: Any, path: str) -> list[int]:
        if not isinstance(value, list) or not value:
            raise ctx.err(path, f"must be a non-empty list of posture rows (names {names} or numbers 1..{len(names)})")
        out = []
        for i, r in enumerate(value):
            if isinstance(r, int) and not isinstance(r, bool) and 1 <= r <= len(names):
                out.append(r - 1)
            elif isinstance(r, str) and r in names:
                out.append(names.index(r))
            elif isinstance(r, str) and r.startswith("x") and r[1:].isdigit() and 1 <= int(r[1:]) <= len(names):
                out.append(int(r[1:]) - 1)
            else:
                raise ctx.err(f"{path}[{i}]", f"unknown posture row {r!r} (rows are {', '.join(names)})")
        if len(set(out)) != len(out):
            raise ctx.err(path, "a row is listed twice")
        return out

    segment_specs = []
    for i, s in enumerate(traj_doc):
        path = f"trajectory[{i}]"
        if not isinstance(s, dict) or not isinstance(s.get("type"), str) or s.get("type") not in SEGMENT_KEYS:
            raise ctx.err(f"{path}.type", f"each segment needs a type: {', '.join(SEGMENT_KEYS)}")
        kind = s["type"]
        ctx.keys(s, path, SEGMENT_KEYS[kind])
        t0 = ctx.number(s.get("start_s", 0.0), f"{path}.start_s", nonneg=True)
        if kind == "cycloidal":
            rows = rows_of(s.get("rows"), f"{path}.rows")
            if ("to" in s) == ("by" in s):
                raise ctx.err(path, "give exactly one of to (absolute target) or by (displacement); mm for lengths, deg for angles")
            key = "to" if "to" in s else "by"
            goal = np.array(ctx.numbers(s[key], f"{path}.{key}", len(rows))) * scale[rows]
            if "duration_s" not in s:
                raise ctx.err(path, "missing duration_s")
            dur = ctx.number(s["duration_s"], f"{path}.duration_s", positive=True)
            segment_specs.append(dict(type=kind, rows=rows, goal=goal.tolist(), duration=dur, t0=t0, absolute=key == "to"))
        elif kind == "spiral_circle":
            pos_default = [names.index(n) for n in ("x", "y", "z") if n in names]
            ori_default = [names.index(n) for n in ("rx", "ry", "rz") if n in names]
            prow = rows_of(s["position_rows"], f"{path}.position_rows") if "position_rows" in s else pos_default
            orow = rows_of(s["orientation_rows"], f"{path}.orientation_rows") if "orientation_rows" in s else ori_default
            if len(prow) != 3:
                raise ctx.err(f"{path}.position_rows", "needs 3 position rows (a position task)")
            direction = s.get("direction", -1)
            if direction not in (1, -1):
                raise ctx.err(f"{path}.direction", f"must be 1 or -1, got {direction!r}")
            ogoal = None
            if "orientation_to_deg" in s:
                if len(orow) != 3:
                    raise ctx.err(f"{path}.orientation_rows", "orientation_to_deg needs 3 orientation rows")
                ogoal = np.radians(ctx.numbers(s["orientation_to_deg"], f"{path}.orientation_to_deg", 3)).tolist()
            segment_specs.append(dict(
                type=kind, position_rows=prow, orientation_rows=orow,
                radius=ctx.number(s.get("radius_mm", 300), f"{path}.radius_mm", positive=True) / 1000.0,
                period=ctx.number(s.get("period_s", 5), f"{path}.period_s", positive=True),
                phi1=math.radians(ctx.number(s.get("phi1_deg", -35), f"{path}.phi1_deg")),
                phi2=math.radians(ctx.number(s.get("phi2_deg", 20), f"{path}.phi2_deg")),
                direction=direction, orientation_goal=ogoal,
                spiral_speed=ctx.number(s.get("spiral_speed", 4), f"{path}.spiral_speed", positive=True), t0=t0))
        else:
            rows = rows_of(s.get("rows"), f"{path}.rows")
            absolute = s.get("absolute", False)
            if not isinstance(absolute, bool):
                raise ctx.err(f"{path}.absolute", f"must be true or false, got {absolute!r}")
            if ("file" in s) == ("samples" in s):
                raise ctx.err(path, "give exactly one of file (a CSV: t_s then one column per row) or samples (inline rows [t_s, v...])")
            if "file" in s:
                fpath = Path(str(s["file"]))
                if base_dir is not None and not fpath.is_absolute():
                    fpath = base_dir / fpath                 # names it in errors; files() reads it
                try:
                    ftext = files(str(s["file"]))
                except OSError as exc:
                    raise ctx.err(f"{path}.file", f"cannot read {str(s['file'])[:200]}: {exc.strerror or exc}") from None
                times, vals = _read_samples_csv(ftext, str(fpath)[:200], len(rows))
            else:
                data = s["samples"]
                if not isinstance(data, list) or len(data) < 2:
                    raise ctx.err(f"{path}.samples", "needs at least 2 rows [t_s, values...]")
                if len(data) > MAX_SAMPLES:
                    raise ctx.err(f"{path}.samples", f"too many samples ({len(data)} > {MAX_SAMPLES})")
                arr = [ctx.numbers(r, f"{path}.samples[{k}]", 1 + len(rows)) for k, r in enumerate(data)]
                times = np.array([r[0] for r in arr])
                vals = np.array([r[1:] for r in arr])
            vals = vals * scale[rows]
            try:
                Sampled(rows=rows, times=times, values=vals, absolute=absolute)
            except TrajectoryError as exc:
                raise ctx.err(path, str(exc)) from None
            segment_specs.append(dict(type="samples", rows=rows, times=times.tolist(), values=vals.tolist(),
                                      absolute=absolute))

    traj_end = max([_make_segment(s).end_time() for s in segment_specs], default=0.0)
    if "duration_s" in doc:
        duration = ctx.number(doc["duration_s"], "duration_s", positive=True)
    else:
        duration = traj_end + 1.0
    if duration > MAX_DURATION_S:
        raise ctx.err("duration_s", f"{duration:g} s is longer than the {MAX_DURATION_S:g} s a run may last")

    ldoc = ctx.keys(doc.get("limits", {}) or {}, "limits", LIMIT_KEYS)
    max_err_m = ctx.number(ldoc.get("max_error_mm", 25.0), "limits.max_error_mm", positive=True) / 1000.0
    max_err_rad = math.radians(ctx.number(ldoc.get("max_error_deg", 5.0), "limits.max_error_deg", positive=True))

    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str) or not name.strip():
        raise ctx.err("name", f"must be a non-empty text, got {name!r}")
    return Job(name=name, robot=robot, robot_name=robot_name, theta0=theta0, task_specs=task_specs,
               criterion_spec=criterion_spec, params=params, segment_specs=segment_specs, duration=duration,
               max_error_m=max_err_m, max_error_rad=max_err_rad, source=source, text=text,
               row_names=posture.row_names, row_units=units)


def _read_samples_csv(text: str, source: str, ncols: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read ``t_s, v1, v2, ...`` rows (comment lines start with #; one header line allowed)."""
    times, vals = [], []
    reader = csv.reader(io.StringIO(text))
    for lineno, row in enumerate(reader, start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            nums = [float(x) for x in row]
        except ValueError:
            if not times:
                continue  # header
            col = next(k for k, x in enumerate(row, 1) if not _is_float(x))   # the text is not quoted back
            raise JobError("", f"not a number in column {col}", source, lineno) from None
        if ncols is not None and len(nums) != 1 + ncols:
            raise JobError("", f"expected {1 + ncols} columns (t_s and {ncols} values), got {len(nums)}", source, lineno)
        if not all(math.isfinite(v) for v in nums):
            raise JobError("", "values must be finite numbers", source, lineno)
        times.append(nums[0])
        vals.append(nums[1:])
        if len(times) > MAX_SAMPLES:
            raise JobError("", f"too many samples (> {MAX_SAMPLES})", source, lineno)
    if len(times) < 2:
        raise JobError("", "needs at least 2 samples", source)
    return np.array(times), np.array(vals)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


#: CSV column name -> (task spec, row name); values mm or deg as the suffix says
CSV_COLUMNS = {"x_mm": "x", "y_mm": "y", "z_mm": "z", "h_mm": "h", "rx_deg": "rx", "ry_deg": "ry", "rz_deg": "rz"}


def parse_samples_job(text: str, source: str = "<samples.csv>", robot: str = "puma562_extra_link",
                      defaults: dict | None = None) -> Job:
    """A job from a CSV of time-stamped samples: header ``t_s`` then posture columns.

    Columns: x_mm, y_mm, z_mm (tip/plate position), h_mm (elbow height), rx_deg, ry_deg, rz_deg
    (orientation), thetaJ_deg (joint J held/tracked). Values are displacements from X(0) unless a
    comment line ``# absolute`` comes first. Controller parameters are the defaults (Case A's).
    """
    lines = [ln for ln in text.splitlines() if ln.strip()]
    absolute = any(ln.strip().lower().startswith("# absolute") for ln in lines)
    header_line = next((i for i, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.strip().startswith("#")), None)
    if header_line is None:
        raise JobError("", "empty CSV: expected a header t_s,x_mm,... and samples", source)
    header = [h.strip() for h in text.splitlines()[header_line - 1].split(",")]
    if not header or header[0] != "t_s":
        raise JobError("", f"first column must be t_s, got {header[0]!r}", source, header_line)
    tasks: list[dict] = []
    rows = []
    cols = header[1:]
    if not cols:
        raise JobError("", "no posture columns after t_s", source, header_line)
    pos = [c for c in cols if c in ("x_mm", "y_mm", "z_mm")]
    if pos:
        if len(pos) != 3:
            raise JobError("", "a position needs all of x_mm, y_mm, z_mm", source, header_line)
        tasks.append({"type": "position"})
    if "h_mm" in cols:
        tasks.append({"type": "elbow_height"})
    ori = [c for c in cols if c in ("rx_deg", "ry_deg", "rz_deg")]
    if ori:
        if len(ori) != 3:
            raise JobError("", "an orientation needs all of rx_deg, ry_deg, rz_deg", source, header_line)
        tasks.append({"type": "orientation"})
    for c in cols:
        if c.startswith("theta") and c.endswith("_deg") and c[5:-4].isdigit():
            tasks.append({"type": "joint", "joint": int(c[5:-4])})
        elif c not in CSV_COLUMNS:
            raise JobError("", f"unknown column {c!r} (known: {', '.join(CSV_COLUMNS)}, thetaJ_deg)", source, header_line)
        rows.append(CSV_COLUMNS.get(c, c[:-4]))
    samples_t, samples_v = _read_samples_csv(text, source, len(cols))
    doc = {"name": Path(source).stem, "robot": robot, "tasks": tasks,
           "trajectory": [{"type": "samples", "rows": rows, "absolute": absolute,
                           "samples": [[float(t), *map(float, v)] for t, v in zip(samples_t, samples_v)]}]}
    if defaults:
        doc.update(defaults)
    # validated as a document directly: a YAML round trip of 30k samples took 12 s (pure-Python
    # PyYAML), the CSV's own errors already name their lines
    try:
        job = _parse_doc(doc, _Ctx(source, ""), "", source, None, None, None)
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, OverflowError) as exc:
        if isinstance(exc, JobError):
            raise
        raise JobError("", f"invalid job ({type(exc).__name__}: {exc})", source) from None
    job.text = text
    return job


def __getattr__(name: str):
    """``load_job`` moved to :mod:`rakcd.jobload` (reading files is the shells' work); this
    name stays for its callers."""
    if name == "load_job":
        from .jobload import load_job

        return load_job
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
