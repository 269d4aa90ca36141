"""Robot models: the paper's PUMA 562 (appendix), Example 1's extra-link arm, DH chains from YAML,
serial chains from URDF files, and a tool / task base frame around any of them.

``load_robot`` takes a name, a file path (``.yaml`` DH description, ``.urdf``, ``FILE.urdf:BASE:TIP``)
or a mapping::

    {name: NAME | urdf: FILE, base: LINK, tip: LINK, joint_limits: FILE,
     tool: {xyz_mm: [..], rpy_deg: [..]}, base_frame: {xyz_mm: [..], rpy_deg: [..]}}

Importing this package loads no parser: YAML and yourdfpy are imported by the loaders that need them.
"""

from __future__ import annotations

from pathlib import Path

from .base import Kinematics, Robot, RobotError
from .chain import SerialChain
from .dh import DHRobot, dh_from_text
from .frames import FramedRobot, frame_from_spec
from .puma562 import Puma562, Puma562ExtraLink

DATA = Path(__file__).parent / "data"


def load_dh(path: str | Path) -> DHRobot:
    """Read a DH robot description file (YAML, mm and deg) and build it
    (:func:`rakcd.robots.dh.dh_from_text`, which takes the text)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotError(f"{path}: cannot read robot description: {exc}") from None
    return dh_from_text(text, str(path))

#: built-in model names; a name ending in .yaml is a DH description file.
BUILTIN = {
    "puma562": Puma562,
    "puma562_extra_link": Puma562ExtraLink,
}

#: keys of a robot mapping
SPEC_KEYS = {"name", "urdf", "base", "tip", "joint_limits", "tool", "base_frame"}


def robot_names() -> list[str]:
    """Names load_robot accepts besides file paths."""
    return sorted(BUILTIN) + sorted(p.stem for p in DATA.glob("*.yaml"))


def _resolve(name: str, base_dir: Path | None) -> Path:
    path = Path(name)
    return base_dir / path if base_dir is not None and not path.is_absolute() else path


def _load_named(name: str, base_dir: Path | None) -> Robot:
    if name in BUILTIN:
        return BUILTIN[name]()
    shipped = DATA / f"{name}.yaml"
    if shipped.exists():
        return load_dh(shipped)
    path = _resolve(name, base_dir)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return load_dh(path)
    if path.suffix == ".urdf":
        from .urdf import load_urdf
        return load_urdf(path)
    urdf, sep, links = name.partition(".urdf:")
    if sep and links.count(":") == 1:                      # FILE.urdf:BASE:TIP (either may be empty)
        from .urdf import load_urdf
        base, tip = links.split(":")
        return load_urdf(_resolve(urdf + ".urdf", base_dir), base=base or None, tip=tip or None)
    raise RobotError(f"unknown robot {name!r}: use one of {', '.join(robot_names())}, a DH .yaml file, "
                     f"a .urdf file or {{urdf: FILE, base: LINK, tip: LINK}}")


def load_robot(spec: str | dict, base_dir: Path | None = None) -> Robot:
    """A robot by built-in name, shipped DH data name (``puma562_dh``, ``iiwa14``), file path or mapping.

    Relative files are taken from ``base_dir`` (the job file's folder). See the module docstring for
    the mapping; ``tool`` and ``base_frame`` wrap the model in a :class:`FramedRobot`.
    """
    if isinstance(spec, str):
        return _load_named(spec, base_dir)
    if not isinstance(spec, dict):
        raise RobotError(f"a robot is a name or a mapping {{urdf: FILE, base: LINK, tip: LINK}}, got {spec!r}")
    unknown = sorted(str(k) for k in spec if k not in SPEC_KEYS)
    if unknown:
        raise RobotError(f"robot.{unknown[0]}: unknown key (allowed: {', '.join(sorted(SPEC_KEYS))})")
    if ("name" in spec) == ("urdf" in spec):
        raise RobotError("a robot mapping needs exactly one of name (a built-in or DH robot) or urdf (a file)")
    for key in ("name", "urdf", "base", "tip", "joint_limits"):
        if key in spec and not isinstance(spec[key], str):
            raise RobotError(f"robot.{key}: must be a text, got {spec[key]!r}")
    if "urdf" in spec:
        from .urdf import load_urdf
        limits = spec.get("joint_limits")
        robot = load_urdf(_resolve(spec["urdf"], base_dir), base=spec.get("base"), tip=spec.get("tip"),
                          joint_limits=None if limits is None else _resolve(limits, base_dir))
    else:
        for key in ("base", "tip", "joint_limits"):
            if key in spec:
                raise RobotError(f"robot.{key}: applies to a urdf robot only")
        robot = _load_named(spec["name"], base_dir)
    base = frame_from_spec(spec["base_frame"], "robot.base_frame") if "base_frame" in spec else None
    tool = frame_from_spec(spec["tool"], "robot.tool") if "tool" in spec else None
    return robot if base is None and tool is None else FramedRobot(robot, base=base, tool=tool)


def describe_robot(spec: str | dict, base_dir: Path | None = None) -> str:
    """The job's ``robot_name`` for a robot spec: a text ``load_robot`` takes back (without the mapping's
    tool and base frame): the name, or ``/abs/FILE.urdf:BASE:TIP`` for a URDF chain."""
    if isinstance(spec, str):
        return spec
    if "name" in spec:
        return str(spec["name"])
    path = _resolve(str(spec.get("urdf")), base_dir).resolve()
    return f"{path}:{spec.get('base', '')}:{spec.get('tip', '')}"


__all__ = ["Kinematics", "Robot", "RobotError", "SerialChain", "DHRobot", "load_dh", "FramedRobot", "frame_from_spec",
           "Puma562", "Puma562ExtraLink", "load_robot", "robot_names", "describe_robot"]
