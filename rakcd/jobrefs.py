"""The files a job refers to: which they are (for a client to send them with an upload) and
building a job's robot from them without touching the disk (the daemon's uploads).

``referenced_files`` lists ``samples: file:`` and the ``robot:`` files of a YAML job as written in
it; ``robot_from_files`` is what :func:`rakcd.job.parse_job` uses, given a ``files`` reader
(reference -> text: the daemon's uploads, rakcd/daemon/jobfiles.py, or the disk through
rakcd/jobload.py), for a ``robot:`` that names a file: a DH ``.yaml`` or a URDF (and its
``joint_limits``) is built from its text. Nothing here opens a file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import yaml

from .robots import BUILTIN, DATA, FramedRobot, Robot, RobotError, frame_from_spec, load_robot
from .robots.dh import dh_from_text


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
        return dh_from_text(files(spec), spec)
    if isinstance(spec, str):
        urdf, sep, links = spec.partition(".urdf:")
        ref = urdf + ".urdf" if sep else spec
        if Path(ref).suffix != ".urdf" or (sep and links.count(":") != 1):
            return load_robot(spec)                      # its error names the unknown robot
        base, _, tip = links.partition(":")
        return _urdf(files, ref, base or None, tip or None, None)
    if "urdf" not in spec or "name" in spec:
        return load_robot(spec)                          # a built-in with frames, or the mapping's error
    load_robot({k: v for k, v in spec.items() if k not in ("urdf", "base", "tip", "joint_limits")}
               | {"name": "puma562"})                    # the mapping's own checks (keys, frames)
    for key in ("urdf", "base", "tip", "joint_limits"):
        if key in spec and not isinstance(spec[key], str):
            raise RobotError(f"robot.{key}: must be a text, got {spec[key]!r}")
    robot = _urdf(files, spec["urdf"], spec.get("base"), spec.get("tip"), spec.get("joint_limits"))
    base = frame_from_spec(spec["base_frame"], "robot.base_frame") if "base_frame" in spec else None
    tool = frame_from_spec(spec["tool"], "robot.tool") if "tool" in spec else None
    return robot if base is None and tool is None else FramedRobot(robot, base=base, tool=tool)


def _urdf(files: Callable[[str], str], ref: str, base: str | None, tip: str | None,
          limits: str | None) -> Robot:
    from .robots.urdf import urdf_from_text

    try:
        text = files(ref)
    except FileNotFoundError:
        raise RobotError(f"{ref}: no such URDF file") from None
    return urdf_from_text(text, ref, base, tip, None if limits is None else files(limits), str(limits))
