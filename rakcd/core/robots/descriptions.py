"""Robot models by name, description text or mapping: :func:`load_robot`, and what a job's
``robot:`` names.

``load_robot`` takes a built-in name (``puma562``, ``puma562_extra_link``), a shipped DH
description's name (``puma562_dh``, ``iiwa14``), a file reference (a DH ``.yaml``, a ``.urdf``,
``FILE.urdf:BASE:TIP``) or a mapping::

    {name: NAME | FILE.yaml | urdf: FILE, base: LINK, tip: LINK, joint_limits: FILE,
     tool: {xyz_mm: [..], rpy_deg: [..]}, base_frame: {xyz_mm: [..], rpy_deg: [..]}}

It reads no file: the text of a file reference comes through ``files`` (the reference as written
-> its text; raises OSError), a shell's reader: the disk in :mod:`rakcd.io.robots` (the daemon's
``robot`` setting, ``sim-puma --robot``, ``rakc``), the job loader's or the daemon's uploads for a
job's ``robot:`` (:func:`rakcd.core.job.parse.parse_job`). Without ``files`` a file reference is
refused. The shipped descriptions are the package's own data, read through the import system
(:func:`pkgutil.get_data`), never a path of the host.

The parsers (YAML, and yourdfpy for URDF: the ``urdf`` extra) are imported here, not by the models
(:mod:`rakcd.core.robots`): the real-time process imports the models and never builds one from text.
"""

from __future__ import annotations

import pkgutil

from pathlib import Path
from typing import Callable

import yaml

from rakcd.core.robots.base import Robot, RobotError
from rakcd.core.robots.dh import DHRobot, dh_from_dict
from rakcd.core.robots.frames import FramedRobot, frame_from_spec
from rakcd.core.robots.puma562 import Puma562, Puma562ExtraLink
from rakcd.core.robots.urdf import urdf_from_text

#: a reader of the files a robot refers to: reference as written -> text (raises OSError)
Files = Callable[[str], str]

#: built-in model names
BUILTIN = {
    "puma562": Puma562,
    "puma562_extra_link": Puma562ExtraLink,
}

#: the DH descriptions shipped with the package (rakcd/core/robots/data/NAME.yaml; a test keeps the
#: list equal to the folder)
SHIPPED = ("iiwa14", "puma562_dh")

#: keys of a robot mapping
SPEC_KEYS = {"name", "urdf", "base", "tip", "joint_limits", "tool", "base_frame"}

_DH_SUFFIXES = (".yaml", ".yml")


def dh_from_text(text: str, source: str = "<robot>") -> DHRobot:
    """Build a :class:`DHRobot` from the text of a description (YAML, mm and deg); errors name
    ``source`` and the field. Reads no file."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RobotError(f"{source}: not a robot description: {getattr(exc, 'problem', None) or 'YAML error'}") from None
    return dh_from_dict(doc, source)


def robot_names() -> list[str]:
    """Names load_robot accepts besides file references."""
    return sorted(BUILTIN) + sorted(SHIPPED)


def shipped_text(name: str) -> str:
    """The text of a shipped DH description (``SHIPPED``), from the package's data."""
    data = pkgutil.get_data(__package__ or "rakcd.core.robots", f"data/{name}.yaml")
    if data is None:  # pragma: no cover - a loader without resource access
        raise RobotError(f"{name}: the shipped robot description is not readable here")
    return data.decode("utf-8")


def robot_references(spec: object) -> list[str]:
    """The files a robot spec names, as written in it: a DH ``.yaml``, a ``.urdf`` (of
    ``FILE.urdf:BASE:TIP`` too), a mapping's ``urdf``, ``joint_limits`` and ``.yaml`` ``name``.
    Built-in and shipped names name none."""
    if isinstance(spec, str):
        if spec in BUILTIN or spec in SHIPPED:
            return []
        urdf, sep, _ = spec.partition(".urdf:")
        ref = urdf + ".urdf" if sep else spec
        return [ref] if Path(ref).suffix in (*_DH_SUFFIXES, ".urdf") else []
    if isinstance(spec, dict):
        out = [v for k in ("urdf", "joint_limits", "name") if isinstance(v := spec.get(k), str)
               and (k != "name" or Path(v).suffix in _DH_SUFFIXES)]
        return list(dict.fromkeys(out))
    return []


def _no_files(ref: str) -> str:
    raise RobotError(f"{ref}: a robot file is read by a shell, not by the models: load it with "
                     f"rakcd.io.robots.load_robot (the disk) or pass files= (reference -> text)")


def _named(name: str, files: Files) -> Robot:
    """A robot by name or file reference (``FILE.yaml``, ``FILE.urdf``, ``FILE.urdf:BASE:TIP``)."""
    if name in BUILTIN:
        return BUILTIN[name]()
    if name in SHIPPED:
        return dh_from_text(shipped_text(name), name)
    if Path(name).suffix in _DH_SUFFIXES:
        return dh_from_text(files(name), name)
    if Path(name).suffix == ".urdf":
        return _urdf(files, name, None, None, None)
    urdf, sep, links = name.partition(".urdf:")
    if sep and links.count(":") == 1:                      # FILE.urdf:BASE:TIP (either may be empty)
        base, tip = links.split(":")
        return _urdf(files, urdf + ".urdf", base or None, tip or None, None)
    raise RobotError(f"unknown robot {name!r}: use one of {', '.join(robot_names())}, a DH .yaml file, "
                     f"a .urdf file or {{urdf: FILE, base: LINK, tip: LINK}}")


def _urdf(files: Files, ref: str, base: str | None, tip: str | None, limits: str | None) -> Robot:
    """A URDF chain from the text of ``ref`` (and of the ``joint_limits`` file ``limits``)."""
    try:
        text = files(ref)
    except FileNotFoundError:
        raise RobotError(f"{ref}: no such URDF file") from None
    limits_text = None if limits is None else files(limits)
    return urdf_from_text(text, ref, base, tip, limits_text, str(limits))


def _check_mapping(spec: dict) -> None:
    """A robot mapping's own rules: known keys, exactly one of name / urdf, texts, urdf-only keys."""
    unknown = sorted(str(k) for k in spec if k not in SPEC_KEYS)
    if unknown:
        raise RobotError(f"robot.{unknown[0]}: unknown key (allowed: {', '.join(sorted(SPEC_KEYS))})")
    if ("name" in spec) == ("urdf" in spec):
        raise RobotError("a robot mapping needs exactly one of name (a built-in or DH robot) or urdf (a file)")
    for key in ("name", "urdf", "base", "tip", "joint_limits"):
        if key in spec and not isinstance(spec[key], str):
            raise RobotError(f"robot.{key}: must be a text, got {spec[key]!r}")
    if "name" in spec:
        for key in ("base", "tip", "joint_limits"):
            if key in spec:
                raise RobotError(f"robot.{key}: applies to a urdf robot only")


def load_robot(spec: str | dict, files: Files | None = None) -> Robot:
    """A robot by built-in name, shipped DH name (``puma562_dh``, ``iiwa14``), file reference or
    mapping (see the module docstring); ``tool`` and ``base_frame`` wrap the model in a
    :class:`FramedRobot`.

    A file reference's text comes through ``files`` (reference as written -> text; its OSError
    propagates, a missing URDF is a RobotError); without ``files`` it is refused, naming the
    shell that reads files (:func:`rakcd.io.robots.load_robot`).
    """
    files = files if files is not None else _no_files
    if isinstance(spec, str):
        return _named(spec, files)
    if not isinstance(spec, dict):
        raise RobotError(f"a robot is a name or a mapping {{urdf: FILE, base: LINK, tip: LINK}}, got {spec!r}")
    _check_mapping(spec)
    base = frame_from_spec(spec["base_frame"], "robot.base_frame") if "base_frame" in spec else None
    tool = frame_from_spec(spec["tool"], "robot.tool") if "tool" in spec else None
    if "urdf" in spec:
        robot = _urdf(files, spec["urdf"], spec.get("base"), spec.get("tip"), spec.get("joint_limits"))
    else:
        robot = _named(spec["name"], files)
    return robot if base is None and tool is None else FramedRobot(robot, base=base, tool=tool)


def describe_robot(spec: str | dict) -> str:
    """The job's ``robot_name`` for a robot spec, its files named as the job writes them (a shell
    resolves them, relative to the job's file or to where the daemon read it): the name, the file
    reference, or ``FILE.urdf:BASE:TIP`` for a URDF mapping (without its tool and base frame)."""
    if isinstance(spec, str):
        return spec
    if "name" in spec:
        return str(spec["name"])
    return f"{spec.get('urdf')}:{spec.get('base', '')}:{spec.get('tip', '')}"


__all__ = ["Files", "BUILTIN", "SHIPPED", "SPEC_KEYS", "load_robot", "robot_names", "robot_references",
           "describe_robot", "shipped_text", "dh_from_text"]
