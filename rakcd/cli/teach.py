"""`rakc teach FILE`: jog the arm (as `rakc jog`) and record waypoints at key presses into a
job file that `rakc upload` accepts.

`p` (or Enter) records the arm's measured joints as a waypoint, and the tool's pose there (the
forward kinematics of those joints on the daemon's robot: the position and rotation vector of a
job's position and orientation tasks); the file is rewritten after each one, so a crash keeps
what was taught. ``--form joints`` (the default): the job moves through the waypoints in joint
space (one `joint` task per joint, criterion none: X = the joints), from the joints the teaching
started at, each leg a cycloidal move whose peak joint speed is ``--move-speed-deg-s`` (at least
``--min-leg-s``); the daemon checks it from wherever the arm is then (the first leg goes from
there to the first waypoint). ``--form waypoints``: one `waypoints` segment through the tool's
poses, from the pose the teaching started at, straight legs blended by ``--blend-mm`` at the
inner waypoints (at most half of either leg), timed within ``--move-speed-mm-s``,
``--move-accel-mm-s2`` and ``--move-angular-speed-deg-s``; a waypoint where the tool has not moved
since the one before is left out. Upload it with `rakc upload FILE`.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rakcd.cli.common import LocalError, _request
from rakcd.cli.jog import run_jog
from rakcd.core.job.errors import JobError
from rakcd.core.job.parse import parse_job
from rakcd.core.lie import rotation_error, rotvec_to_matrix
from rakcd.io.robots import disk_files

#: a pose within this of the one before (mm, deg) is the same waypoint
SAME_POSE_MM, SAME_POSE_DEG = 0.01, 0.01
#: the job that gives the tool's pose: the tasks of a waypoints job, on the daemon's robot
POSE_TASKS = "name: pose\ntasks:\n  - {type: position}\n  - {type: orientation}\n"


def teach_job(name: str, start_deg: list[float], waypoints: list[list[float]],
              speed_deg_s: float = 20.0, min_leg_s: float = 0.5) -> str:
    """The job text (YAML) of ``waypoints`` (deg), from ``start_deg``."""
    n = len(start_deg)
    rows = ", ".join(f"theta{j + 1}" for j in range(n))
    lines = [f"# taught with rakc teach: {len(waypoints)} waypoints (joint angles, deg)",
             f"name: {name!r}",
             f"start_deg: [{', '.join(f'{x:.4f}' for x in start_deg)}]",
             "tasks:"]
    lines += [f"  - {{type: joint, joint: {j + 1}}}" for j in range(n)]
    lines += ["criterion: {type: none}", "trajectory:"]
    t = 0.0
    prev = start_deg
    for wp in waypoints:
        dq = max(abs(a - b) for a, b in zip(wp, prev))
        dur = max(min_leg_s, 2.0 * dq / speed_deg_s)  # the cycloid's peak speed is 2 dq / tau
        lines.append(f"  - {{type: cycloidal, rows: [{rows}], to: "
                     f"[{', '.join(f'{x:.4f}' for x in wp)}], duration_s: {dur:.3f}, "
                     f"start_s: {t:.3f}}}")
        t += dur
        prev = wp
    lines.append(f"duration_s: {t + 0.5:.3f}")
    return "\n".join(lines) + "\n"


Pose = tuple[list[float], list[float]]


def _fmt(values: list[float] | np.ndarray) -> str:
    return "[" + ", ".join(f"{float(x):.4f}" for x in values) + "]"


def _distinct(poses: list[Pose]) -> list[Pose]:
    """The poses less each one within SAME_POSE_MM and SAME_POSE_DEG of the one kept before it."""
    out: list[Pose] = []
    for p, r in poses:
        if out:
            q, s = out[-1]
            turn = np.linalg.norm(rotation_error(rotvec_to_matrix(np.radians(r)), rotvec_to_matrix(np.radians(s))))
            if np.linalg.norm(np.subtract(p, q)) < SAME_POSE_MM and math.degrees(turn) < SAME_POSE_DEG:
                continue
        out.append(([round(x, 4) for x in p], [round(x, 4) for x in r]))
    return out


def teach_waypoints_job(name: str, start_deg: list[float], poses: list[Pose], blend_mm: float = 20.0,
                        speed_mm_s: float = 100.0, accel_mm_s2: float = 500.0,
                        angular_speed_deg_s: float = 45.0) -> str:
    """The job text (YAML) of one ``waypoints`` segment through ``poses`` ((position mm,
    rotation vector deg), the first where the teaching started): each inner waypoint blended by
    ``blend_mm``, at most half of either leg (0 next to a leg that only turns the tool)."""
    poses = _distinct(poses)
    lines = [f"# taught with rakc teach: {len(poses)} tool poses (position mm, rotation vector deg)",
             f"name: {name!r}", f"start_deg: {_fmt(start_deg)}", "tasks:", "  - {type: position}",
             "  - {type: orientation}", "trajectory:", "  - type: waypoints",
             f"    speed_mm_s: {speed_mm_s:g}", f"    accel_mm_s2: {accel_mm_s2:g}",
             f"    angular_speed_deg_s: {angular_speed_deg_s:g}", "    points:"]
    legs = [float(np.linalg.norm(np.subtract(b[0], a[0]))) for a, b in zip(poses, poses[1:])]
    for k, (p, r) in enumerate(poses):
        blend = ""
        if 0 < k < len(poses) - 1:
            room = min(legs[k - 1], legs[k]) / 2 if min(legs[k - 1], legs[k]) >= SAME_POSE_MM else 0.0
            blend = f", blend_mm: {math.floor(min(blend_mm, room) * 100) / 100:g}"
        lines.append(f"      - {{position_mm: {_fmt(p)}, rotvec_deg: {_fmt(r)}{blend}}}")
    return "\n".join(lines) + "\n"


def tool_pose(robot: str) -> Callable[[list[float]], Pose]:
    """The tool's pose (position mm, rotation vector deg) at servo joints (deg) on the daemon's
    ``robot`` (its ``status``), as a job's position and orientation tasks give it."""
    try:
        posture = parse_job(POSE_TASKS, "<teach>", default_robot=robot, files=disk_files()).posture()
    except JobError as exc:
        raise LocalError(f"--form waypoints needs the daemon's robot here: {exc}") from None

    def pose(joints_deg: list[float]) -> Pose:
        x = posture.x(np.radians(joints_deg[:posture.robot.n]))
        return [float(v) * 1e3 for v in x[:3]], [math.degrees(float(v)) for v in x[3:6]]
    return pose


def cmd_teach(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise LocalError(f"{path} exists: give another FILE or --force to overwrite it")
    waypoints: list[list[float]] = []
    st0 = _request(args, "status")
    start = [float(x) for x in (st0.get("joints_deg") or [])]
    pose = tool_pose(str(st0.get("robot"))) if args.form == "waypoints" else None
    poses: list[Pose] = [pose(start)] if pose is not None and start else []

    def text() -> str:
        if pose is None:
            return teach_job(path.stem, start or waypoints[0], waypoints, args.move_speed_deg_s, args.min_leg_s)
        return teach_waypoints_job(path.stem, start or waypoints[0], poses, args.blend_mm, args.move_speed_mm_s,
                                   args.move_accel_mm_s2, args.move_angular_speed_deg_s)

    def on_key(ch: str, client: Any, st: dict[str, Any]) -> str | None:
        if ch not in ("p", "\n", "\r"):
            return None
        q = client.status().get("joints_deg")
        if not q:
            return "no joints to record"
        waypoints.append([float(x) for x in q])
        if pose is not None:
            poses.append(pose(waypoints[-1]))
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text())
        tmp.replace(path)                 # the whole file or the one before, never half of one
        return f"waypoint {len(waypoints)} -> {path}"

    code = run_jog(args, on_key)
    print(f"{len(waypoints)} waypoints written to {path}" if waypoints
          else "no waypoint recorded (press p to record one); no file written")
    return code


