"""The files a job refers to: which they are (for a client to send them with an upload) and
building a job's robot from them without touching the disk (the daemon's uploads).

``referenced_files`` lists ``samples: file:`` and the ``robot:`` files of a YAML job as written in
it; ``robot_from_files`` is what :func:`rakcd.job.parse_job` uses, given a ``files`` reader
(reference -> text, rakcd/daemon/jobfiles.py), for a ``robot:`` that names a file: a DH ``.yaml``
is built from its text, a URDF (and its ``joint_limits``) through a private temporary directory
(the URDF parser reads a path).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable

import yaml

from .robots import BUILTIN, DATA, FramedRobot, Robot, RobotError, frame_from_spec, load_robot
from .robots.dh import dh_from_dict


def referenced_files(text: str) -> list[str]:
    """The files a YAML job refers to, as written in it: ``samples`` segments' ``file``, a
    ``robot:`` DH ``.yaml`` / ``.urdf`` (``FILE.urdf:BASE:TIP`` too) or a mapping's ``urdf``,
    ``joint_limits`` and ``.yaml`` ``name``. A client sends these with an upload (the daemon
    reads no other file of its host, rakcd/daemon/jobfiles.py). Unparsable text: []."""
    try:
        doc = yaml.safe_load(text)
    except Exception:  # noqa: BLE001 - the daemon reports the YAML error itself
        return []
    if not isinstance(doc, dict):
        return []
    out: list[str] = []
    robot = doc.get("robot")
    if isinstance(robot, str):
        urdf, sep, _ = robot.partition(".urdf:")
        ref = urdf + ".urdf" if sep else robot
        if Path(ref).suffix in (".yaml", ".yml", ".urdf"):
            out.append(ref)
    elif isinstance(robot, dict):
        for key in ("urdf", "joint_limits", "name"):
            v = robot.get(key)
            if isinstance(v, str) and (key != "name" or Path(v).suffix in (".yaml", ".yml")):
                out.append(v)
    traj = doc.get("trajectory")
    for seg in traj if isinstance(traj, list) else [traj]:
        if isinstance(seg, dict) and seg.get("type") == "samples" and isinstance(seg.get("file"), str):
            out.append(seg["file"])
    return list(dict.fromkeys(out))


def robot_from_files(spec: str | dict, files: Callable[[str], str]) -> Robot:
    """A job's robot with every file it names read through ``files`` (see parse_job)."""
    if isinstance(spec, str) and (spec in BUILTIN or (DATA / f"{spec}.yaml").exists()):
        return load_robot(spec)
    if isinstance(spec, dict) and isinstance(spec.get("name"), str) and Path(spec["name"]).suffix in (".yaml", ".yml"):
        load_robot({**spec, "name": "puma562"})                  # the mapping's own checks (keys, frames)
        inner = robot_from_files(spec["name"], files)
        base = frame_from_spec(spec["base_frame"], "robot.base_frame") if "base_frame" in spec else None
        tool = frame_from_spec(spec["tool"], "robot.tool") if "tool" in spec else None
        return inner if base is None and tool is None else FramedRobot(inner, base=base, tool=tool)
    if isinstance(spec, str) and Path(spec).suffix in (".yaml", ".yml"):
        try:
            doc = yaml.safe_load(files(spec))
        except yaml.YAMLError as exc:
            raise RobotError(f"{spec}: not a robot description: {getattr(exc, 'problem', None) or 'YAML error'}") from None
        return dh_from_dict(doc, spec)
    with tempfile.TemporaryDirectory(prefix="rakcd-robot-") as tmp:   # URDF: the parser reads a path
        def local(ref: str, suffix: str) -> str:
            p = Path(tmp) / f"f{len(list(Path(tmp).iterdir()))}{suffix}"
            p.write_text(files(ref))
            return str(p)
        if isinstance(spec, str):
            urdf, sep, links = spec.partition(".urdf:")
            ref = urdf + ".urdf" if sep else spec
            if Path(ref).suffix != ".urdf":
                return load_robot(spec)                  # its error names the unknown robot
            return load_robot(local(ref, ".urdf") + (":" + links if sep else ""))
        spec = dict(spec)
        if isinstance(spec.get("urdf"), str):
            spec["urdf"] = local(spec["urdf"], ".urdf")
        if isinstance(spec.get("joint_limits"), str):
            spec["joint_limits"] = local(spec["joint_limits"], ".yaml")
        return load_robot(spec)
