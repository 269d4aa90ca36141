"""Job files: one run of the controller described in YAML (or a CSV of samples), validated.

The format is declared once, in :mod:`rakcd.core.job.schema` (pydantic models: every key, its
unit, default and range; its JSON Schema is docs/job.schema.json, ``rakc schema``); the checks
that need the robot follow it (:mod:`rakcd.core.job.build`). Errors name the file, the line and
the field (``job.yaml:14: controller.alpha: must be positive, got -1``): one per refusal, the
first in document order, lines from the YAML node tree (:func:`_line_map`). The format, every key
with its unit and default, is in ``docs/JOBS.md``. Lengths are mm and angles deg in files;
everything is SI once parsed, in typed frozen specs (:mod:`rakcd.core.job.specs`).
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
from pydantic import ValidationError

from rakcd.core.controller.params import ControllerError, ControllerParams
from rakcd.core.criteria import Criterion
from rakcd.core.job import build
from rakcd.core.job.errors import JobError, Refusal, refusals
from rakcd.core.job.fields import range_text
from rakcd.core.job.schema import MAX_COORD, MAX_DURATION_S, MAX_SAMPLES, Controller, JobFile, Limits
from rakcd.core.job.specs import CriterionSpec, SegmentSpec, TaskSpec
from rakcd.core.motion.trajectory import Trajectory
from rakcd.core.posture import Posture
from rakcd.core.robots import Robot, RobotError
from rakcd.core.robots.descriptions import describe_robot, load_robot, robot_references

__all__ = ["Job", "JobLines", "parse_job", "parse_document", "parse_samples_job", "MAX_JOB_BYTES", "TOP_KEYS",
           "CONTROLLER_KEYS", "LIMIT_KEYS"]

#: largest job file accepted (bytes)
MAX_JOB_BYTES = 4 * 1024 * 1024

TOP_KEYS = set(JobFile.model_fields)
CONTROLLER_KEYS = set(Controller.model_fields)
LIMIT_KEYS = set(Limits.model_fields)


@dataclass
class Job:
    """A validated job: everything needed to build a run, in SI units.

    Build fresh run objects (tasks, criterion, trajectory) with :meth:`posture`,
    :meth:`make_criterion` and :meth:`make_trajectory`: they hold per-run state. The specs they
    are built from are typed and frozen (:mod:`rakcd.core.job.specs`).
    """

    name: str
    robot: Robot
    robot_name: str
    theta0: np.ndarray | None
    task_specs: tuple[TaskSpec, ...]
    criterion_spec: CriterionSpec
    params: ControllerParams
    segment_specs: tuple[SegmentSpec, ...]
    duration: float
    max_error_m: float = 0.025
    max_error_rad: float = math.radians(5.0)
    source: str = "<job>"
    text: str = ""
    row_names: list[str] = field(default_factory=list)
    row_units: list[str] = field(default_factory=list)

    def posture(self) -> Posture:
        return Posture(self.robot, [s.build() for s in self.task_specs])

    def make_criterion(self) -> Criterion:
        return self.criterion_spec.build()

    def make_trajectory(self) -> Trajectory:
        return Trajectory([s.build() for s in self.segment_specs], len(self.row_names),
                          rotation_rows=rotation_rows(self.row_names))


def rotation_rows(names: list[str]) -> tuple[int, ...]:
    """The rows rx, ry, rz of the (first, unnamed) orientation task, or () without one."""
    return tuple(names.index(n) for n in ("rx", "ry", "rz")) if {"rx", "ry", "rz"} <= set(names) else ()


# ----------------------------------------------------------------------------- line numbers
#: most YAML nodes a job may expand to (aliases count each time they are used)
MAX_NODES = 200_000


def _line_map(text: str, source: str = "<job>") -> dict[str, int]:
    """Field path -> 1-based line, from the YAML node tree.

    Raises JobError for a document nested too deeply or expanding to more than MAX_NODES nodes
    (an alias bomb), and for a key given twice in one mapping (naming both lines); returns {}
    when the text is not valid YAML (the loader reports that).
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
            seen: dict[str, int] = {}
            for k, v in node.value:
                key = k.value if isinstance(k, yaml.ScalarNode) else "?"
                p = f"{path}.{key}" if path else str(key)
                line = k.start_mark.line + 1
                if key in seen and key != "<<":   # YAML would keep the last one silently
                    raise JobError(p, f"duplicate key {key!r} (lines {seen[key]} and {line})", source, line)
                seen[key] = line
                lines.setdefault(p, line)
                stack.append((v, p))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                stack.append((v, f"{path}[{i}]"))
    return lines


class JobLines:
    """The lines of a job's fields (:func:`_line_map`) and the JobError naming one of them.

    Made first: it refuses over-deep and alias-bomb documents before anything expands them."""

    def __init__(self, source: str, text: str) -> None:
        self.source = source
        self.lines = _line_map(text, source) if text else {}
        #: path prefix as reported -> as written (a single trajectory mapping is trajectory[0])
        self.aliases: dict[str, str] = {}

    def line_of(self, path: str) -> int | None:
        """The line of ``path``, else of the nearest enclosing field that has one."""
        for alias, written in self.aliases.items():
            if path == alias or path.startswith((alias + ".", alias + "[")):
                path = written + path[len(alias):]
        p = path
        while p:
            if p in self.lines:
                return self.lines[p]
            p = p.rsplit(".", 1)[0] if "." in p else (p.rsplit("[", 1)[0] if "[" in p else "")
        return None

    def err(self, path: str, message: str) -> JobError:
        return JobError(path, message, self.source, self.line_of(path))


def _no_files(ref: str) -> str:
    """The ``files`` reader of a job given without one: every reference is refused."""
    raise FileNotFoundError(errno.ENOENT, "not given with the job (parse_job reads no file: pass files=, "
                            "or load the job with rakcd.io.jobs.load_job)", ref)


def parse_job(text: str, source: str = "<job>", base_dir: Path | None = None,
              default_robot: str | None = None, files: Callable[[str], str] | None = None,
              default_files: Callable[[str], str] | None = None) -> Job:
    """Parse and validate a YAML job. Raises JobError naming the line and field.

    Reads no file: every file the job refers to (``samples: file:``, a ``robot:`` DH ``.yaml``,
    ``.urdf`` or ``joint_limits``) comes through ``files`` (reference as written in the job ->
    text; raises OSError), the shells' reader: the daemon's uploads (rakcd/daemon/service/jobfiles.py)
    or the disk beside the job file (:func:`rakcd.io.jobs.load_job`). Without ``files`` a
    referenced file is refused. ``base_dir`` (the job file's folder) only names a URDF robot.
    ``default_files`` reads the files of ``default_robot`` (the robot of a job that names none;
    default: ``files``): a job's own ``robot:`` file is never read through it.
    """
    if len(text.encode("utf-8", "replace")) > MAX_JOB_BYTES:
        raise JobError("", f"file too large ({len(text)} bytes > {MAX_JOB_BYTES})", source)
    lines = JobLines(source, text)        # refuses over-deep or alias-bomb documents first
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
    return parse_document(doc, lines, text, base_dir, default_robot, files, default_files)


def parse_document(doc: Any, lines: JobLines, text: str = "", base_dir: Path | None = None,
                   default_robot: str | None = None, files: Callable[[str], str] | None = None,
                   default_files: Callable[[str], str] | None = None) -> Job:
    """Validate a loaded job document (see :func:`parse_job`): the schema, then the robot's checks."""
    source = lines.source
    if not isinstance(doc, dict):
        raise lines.err("", "a job file must be a YAML mapping (key: value lines)")
    if isinstance(doc.get("trajectory"), dict):
        lines.aliases["trajectory[0]"] = "trajectory"
    try:
        model = JobFile.model_validate(doc)
    except ValidationError as exc:
        line, path, message = refusals(exc, lines.line_of)[0]
        raise JobError(path, message, source, line) from None
    except RecursionError:
        raise JobError("", "YAML nested too deeply", source) from None
    try:
        files = files or _no_files
        return _build(model, doc, lines, text, base_dir, default_robot, files, default_files or files)
    except Refusal as r:
        raise lines.err(r.path, r.message) from None
    except JobError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError, IndexError, OverflowError, RecursionError) as exc:
        # a shape the checks did not anticipate: still a clear refusal, never a traceback
        raise JobError("", f"invalid job ({type(exc).__name__}: {exc})", source) from None


def _robot(doc: dict, default_robot: str | None,
           files: Callable[[str], str], default_files: Callable[[str], str]) -> tuple[Robot, str]:
    """``robot:`` (a name, a file or a mapping, see docs/JOBS.md "Robots") -> (model, robot_name)."""
    robot_spec = doc.get("robot", default_robot)
    if not isinstance(robot_spec, (str, dict)):
        raise Refusal("robot", "missing: name a robot (puma562, puma562_extra_link, puma562_dh, iiwa14, a DH .yaml, "
                      "a .urdf) or give {urdf: FILE, base: LINK, tip: LINK}")
    try:
        # the default robot's files through its reader; a job's own robot: every file through the job's
        robot = load_robot(robot_spec, default_files if "robot" not in doc else files)
    except OSError as exc:
        refs = robot_references(robot_spec)       # named as written in the job (not the reader's path)
        ref = next((r for r in refs if str(exc.filename or "").endswith(r)), " / ".join(refs))
        raise Refusal("robot", f"cannot read the robot's file {ref[:200]}: {exc.strerror or exc}") from None
    except RobotError as exc:
        field_, _, rest = str(exc).partition(": ")
        if field_.startswith("robot.") and " " not in field_:     # "robot.tool.xyz_mm: ..." names its field
            raise Refusal(field_, rest) from None
        raise Refusal("robot", str(exc)) from None
    return robot, describe_robot(robot_spec)


def _params(model: JobFile, m: int) -> ControllerParams:
    """ControllerParams of the job; its own validate() stays the last word (programmatic checks)."""
    params = build.controller_params(model.controller, model.criterion.gamma, m)
    try:
        params.validate()
    except ControllerError as exc:
        raise Refusal("controller", str(exc)) from None
    return params


def _build(model: JobFile, doc: dict, lines: JobLines, text: str, base_dir: Path | None,
           default_robot: str | None, files: Callable[[str], str],
           default_files: Callable[[str], str]) -> Job:
    """The checks that need the robot, on the validated document, and the Job they give."""
    robot, robot_name = _robot(doc, default_robot, files, default_files)
    theta0 = build.start_joints(model.start_deg, robot)
    task_specs, posture = build.task_specs(model.tasks, robot)
    params = _params(model, posture.m)
    segments = build.segment_specs(model.trajectory, posture, files, base_dir, _read_samples_csv)
    return Job(name=model.name or Path(lines.source).stem, robot=robot, robot_name=robot_name, theta0=theta0,
               task_specs=task_specs, criterion_spec=build.criterion_spec(model.criterion), params=params,
               segment_specs=segments, duration=build.duration_of(model.duration_s, segments),
               max_error_m=model.limits.max_error_mm / 1000.0,
               max_error_rad=math.radians(model.limits.max_error_deg), source=lines.source, text=text,
               row_names=posture.row_names, row_units=posture.row_units)


def _read_samples_csv(text: str, source: str, ncols: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read ``t_s, v1, v2, ...`` rows (comment lines start with #; one header line allowed), file
    units: t_s in [0, MAX_DURATION_S] s, values in [-MAX_COORD, MAX_COORD] mm or deg (the ranges of
    inline samples, :class:`rakcd.core.job.schema.Samples`)."""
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
        if not 0.0 <= nums[0] <= MAX_DURATION_S:
            raise JobError("", f"t_s must be {range_text(0, MAX_DURATION_S, 's')}, got {nums[0]:g}", source, lineno)
        far = next((k for k, v in enumerate(nums[1:], 2) if abs(v) > MAX_COORD), None)
        if far is not None:
            raise JobError("", f"column {far}: must be {range_text(-MAX_COORD, MAX_COORD, 'mm or deg')}, "
                           f"got {nums[far - 1]:g}", source, lineno)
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
                      defaults: dict | None = None, files: Callable[[str], str] | None = None) -> Job:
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
    twice = next((c for i, c in enumerate(header) if c in header[:i]), None)
    if twice is not None:
        raise JobError("", f"column {twice!r} given twice in the header (columns "
                       f"{header.index(twice) + 1} and {header.index(twice, header.index(twice) + 1) + 1})",
                       source, header_line)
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
    return parse_document(doc, JobLines(source, ""), text, files=files)   # files: a robot that names a file
