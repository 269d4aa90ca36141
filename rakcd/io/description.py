"""The robot description of a robot spec: its tree of frames and its URDF text, for ROS 2's
``/robot_description`` and ``/tf`` and Foxglove's 3D panel.

A URDF arm (``FILE.urdf[:BASE:TIP]``) is described by its own file, read here from the disk,
and its tree has the file's link and joint names (the chain from BASE to TIP), so a ROS tool that
loads the same URDF draws the transforms onto its links. Any other arm (a built-in model, a DH
``.yaml``) gets a generated URDF (:func:`rakcd.core.robots.tree.urdf_text`: ``base_link``,
``link1`` .. ``linkN``, ``tool0``, a cylinder per link, the model's limits).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from rakcd.core.robots import Robot
from rakcd.core.robots.tree import ArmTree, tree_from_urdf, tree_of, urdf_text


def urdf_reference(spec: str) -> tuple[str, str | None, str | None] | None:
    """(path, base, tip) of a ``FILE.urdf[:BASE:TIP]`` spec, or None for another robot."""
    if Path(spec).suffix == ".urdf":
        return spec, None, None
    path, sep, links = spec.partition(".urdf:")
    if not sep or links.count(":") != 1:
        return None
    base, tip = links.split(":")
    return path + ".urdf", base or None, tip or None


def describe(spec: str, robot: Robot, base_dir: str | Path | None = None,
             files: Mapping[str, str] | None = None) -> tuple[ArmTree, str]:
    """(tree, URDF text) of the robot ``spec`` (the daemon's ``robot`` setting, or a job's) whose
    model is ``robot``; a URDF file is the text ``files`` holds for its reference (a job's stored
    files), else read relative to ``base_dir`` (default: the working directory). Raises OSError
    when the file cannot be read, RobotError when it cannot be parsed."""
    ref = urdf_reference(str(spec))
    if ref is None:
        tree = tree_of(robot)
        return tree, urdf_text(tree, robot)
    if files is not None and ref[0] in files:
        return tree_from_urdf(files[ref[0]], ref[1], ref[2], ref[0]), files[ref[0]]
    path = Path(ref[0])
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    text = path.read_text(encoding="utf-8")
    return tree_from_urdf(text, ref[1], ref[2], str(path)), text
