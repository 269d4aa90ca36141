"""Robot models: the paper's PUMA 562 (appendix), Example 1's extra-link arm, DH chains from YAML."""

from __future__ import annotations

from pathlib import Path

from .base import Kinematics, Robot, RobotError
from .dh import DHRobot, load_dh
from .puma562 import Puma562, Puma562ExtraLink

DATA = Path(__file__).parent / "data"

#: built-in model names; a name ending in .yaml is a DH description file.
BUILTIN = {
    "puma562": Puma562,
    "puma562_extra_link": Puma562ExtraLink,
}


def robot_names() -> list[str]:
    """Names load_robot accepts besides file paths."""
    return sorted(BUILTIN) + sorted(p.stem for p in DATA.glob("*.yaml"))


def load_robot(name: str, base_dir: Path | None = None) -> Robot:
    """A robot by built-in name, shipped DH data name (``puma562_dh``, ``iiwa14``) or YAML path."""
    if name in BUILTIN:
        return BUILTIN[name]()
    shipped = DATA / f"{name}.yaml"
    if shipped.exists():
        return load_dh(shipped)
    path = Path(name)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if path.suffix in (".yaml", ".yml") and path.exists():
        return load_dh(path)
    raise RobotError(f"unknown robot {name!r}: use one of {', '.join(robot_names())} or a DH .yaml file")


__all__ = ["Kinematics", "Robot", "RobotError", "DHRobot", "load_dh", "Puma562", "Puma562ExtraLink",
           "load_robot", "robot_names"]
