"""The arm's frames for Foxglove's 3D panel, on the run's MCAP file and the live view.

Two channels beside the run's data channels (:mod:`.mcapfile`), JSON with a ``jsonschema``:

- ``/tf``: ``foxglove.FrameTransforms``, one message per telemetry row: every joint of the run
  robot's tree (:mod:`rakcd.core.robots.tree`, parent -> child, translation m, rotation
  quaternion) from the row's measured joints (a row without FEEDBACK has none), stamped with
  the row's time;
- ``/robot_description``: ``std_msgs/String`` once at the start: the robot's URDF (its own file
  for a URDF arm, a generated one otherwise: :mod:`rakcd.io.description`), the text Foxglove's
  URDF layer reads from a topic, so the 3D panel draws the links on the transforms.

The run's robot is the run record's ``robot`` (a name, a DH file or ``FILE.urdf:BASE:TIP``), its
files read from those stored with the job (``files``: a URDF uploaded with it, or read from
``jobs_dir`` when it was checked), else from this host's disk (the daemon's own ``robot``). A
robot that cannot be loaded gives no frame channels (logged once); the data channels are
unchanged.
"""

from __future__ import annotations

import functools
import json
import logging
from typing import Any, Sequence

import numpy as np

from rakcd.core.robots.tree import ArmTree

log = logging.getLogger("rakcd.telemetry")

TF_TOPIC = "/tf"
DESCRIPTION_TOPIC = "/robot_description"
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms", "type": "object",
    "properties": {"transforms": {"type": "array", "items": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0}}},
            "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
            "translation": dict(_VEC, title="foxglove.Vector3",
                                description="the child's origin in the parent frame, m"),
            "rotation": {"title": "foxglove.Quaternion", "type": "object",
                         "properties": {k: {"type": "number"} for k in "xyzw"}}}}}}}
STRING_SCHEMA = {"title": "std_msgs/String", "type": "object",
                 "properties": {"data": {"type": "string", "description": "the robot's URDF"}}}

_failed_robots: set[str] = set()


class ArmFrames:
    """A run's frame messages: the tree and URDF of its robot, its measured-joint columns."""

    def __init__(self, tree: ArmTree, urdf: str, columns: Sequence[str], n: int) -> None:
        self.tree, self.urdf = tree, urdf
        ix = {c: i for i, c in enumerate(columns)}
        self._q = [ix[f"q_meas_{j + 1}"] for j in range(n) if f"q_meas_{j + 1}" in ix]
        if len(self._q) != n:
            raise ValueError(f"the telemetry has {len(self._q)} measured joints, the robot {n}")
        # one %-template per joint (the JSON text of a FrameTransform): json.dumps of the nested
        # dicts cost ~100 us a row, 5 % of a core at 500 rows/s
        self._templates = [
            '{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":' + json.dumps(j.parent)
            + ',"child_frame_id":' + json.dumps(j.child)
            + ',"translation":{"x":%.17g,"y":%.17g,"z":%.17g},'
            '"rotation":{"x":%.17g,"y":%.17g,"z":%.17g,"w":%.17g}}' for j in tree.joints]

    def description(self) -> bytes:
        """The ``/robot_description`` message."""
        return json.dumps({"data": self.urdf}).encode()

    def message(self, row: Sequence[float], t_ns: int) -> bytes | None:
        """The ``/tf`` message of one row (CSV column order, SI), or None without FEEDBACK."""
        q = [row[i] for i in self._q]
        if not np.isfinite(q).all():
            return None
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        parts = [tm % (sec, nsec, *p, *r) for tm, (_j, p, r)
                 in zip(self._templates, self.tree.quaternion_transforms(q))]
        return ('{"transforms":[' + ",".join(parts) + "]}").encode()


@functools.lru_cache(maxsize=8)
def _described(spec: str, files: tuple[tuple[str, str], ...] = ()) -> tuple[ArmTree, str, int]:
    """(tree, URDF, model joints) of a robot spec whose files are ``files`` ((reference, text)
    pairs; none: this host's disk), once per spec and files (a URDF is parsed once, not at every
    run's start)."""
    from rakcd.core.robots.descriptions import load_robot as load_from
    from rakcd.io.description import describe
    from rakcd.io.robots import load_robot

    stored = dict(files)
    robot = load_from(spec, stored.__getitem__) if stored else load_robot(spec)
    tree, text = describe(spec, robot, files=stored or None)
    return tree, text, int(robot.n)


def for_run(meta: dict[str, Any], columns: Sequence[str],
            files: dict[str, str] | None = None) -> ArmFrames | None:
    """The frames of a run (its record ``meta``, its telemetry ``columns``; ``files``: the
    files stored with its job, reference -> text), or None when its robot cannot be described
    (logged once per robot)."""
    spec = meta.get("robot")
    if not spec:
        return None
    try:
        tree, text, n = _described(str(spec), tuple(sorted((files or {}).items())))
        return ArmFrames(tree, text, columns, n)
    except Exception as exc:  # noqa: BLE001 - the frames never stop a run's telemetry
        if str(spec) not in _failed_robots:
            _failed_robots.add(str(spec))
            log.warning("no 3D frames for robot %s in the runs' MCAP and live view: %s", spec, exc)
        return None
