"""A recorded run as a ROS 2 bag (``rakc telemetry RUN --rosbag DIR``): rosbag2's MCAP storage,
CDR messages, written through ``rosbags`` (the ``ros2`` extra), so ``ros2 bag play DIR`` or
Foxglove replays the run on the bridge's topics (:mod:`.bridge`).

One message per telemetry row (one per control cycle) on each of

- ``/joint_states`` (the measured joints; a row without FEEDBACK has none),
- ``<ns>/joint_commands`` (the set-point sent),
- ``/tf`` (every joint of the run's robot's tree, from the measured joints),
- ``<ns>/status`` (a live run's rows only: the live status as MoveIt Servo's code);

and ``/robot_description`` once at the start (transient local), ``/diagnostics`` once per second
of the run (the loop's timing over that second: lateness, compute, round trip, cycles without
FEEDBACK). Timestamps (the bag's and each header's) are the rows' recorded absolute time
(``time_unix_s``; a run recorded before that column: the record's start plus ``wall_s``).

The messages are the bridge's own (:mod:`.convert`, serialised by cyclonedds' IDL types of
:mod:`.msgs`); rosbags' typestore gives each connection its message definition.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rakcd.core.robots import Robot
from rakcd.core.robots.tree import ArmTree
from rakcd.daemon.service.ros2 import convert
from rakcd.daemon.service.ros2 import msgs as M

#: the servo topics' namespace of a bag (the bridge's default ``ros2_namespace``)
NAMESPACE = "/servo_node"


def _qos(latched: bool) -> Any:
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 10,
               reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def typestore() -> Any:
    """The rosbags typestore of ROS 2 Humble, with control_msgs/JointJog registered."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(M.JOINT_JOG_MSG, "control_msgs/msg/JointJog"))
    return ts


def _columns(columns: Sequence[str], prefix: str) -> list[int]:
    idx = sorted((int(c[len(prefix):]), i) for i, c in enumerate(columns)
                 if c.startswith(prefix) and c[len(prefix):].isdigit())
    return [i for _, i in idx]


def export(out: Path, columns: Sequence[str], rows: Sequence[Sequence[Any]], meta: dict[str, Any],
           robot: Robot | None, tree: ArmTree | None, description: str | None,
           namespace: str = NAMESPACE) -> dict[str, int]:
    """Write the bag directory ``out`` (it must not exist; a failed export leaves none) of a
    run's telemetry rows (socket column names, SI, None for a missing value). ``robot``,
    ``tree``, ``description``: the run's robot (None: no /tf and no /robot_description).
    Returns the message count per topic; raises OSError, ImportError or ValueError."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists (a bag is a new directory)")
    a = np.asarray([[np.nan if v is None else v for v in r] for r in rows], dtype=float)
    if not len(a):
        raise ValueError("the run has no telemetry rows")
    ix = {c: i for i, c in enumerate(columns)}
    if "time_unix_s" in ix:
        t_ns = np.round(a[:, ix["time_unix_s"]] * 1e9).astype(np.int64)
    else:
        from rakcd.daemon.service.telemetry.mcapfile import start_ns_of

        t_ns = start_ns_of(meta) + np.round(a[:, ix["wall_s"]] * 1e9).astype(np.int64)
    t_ns = np.maximum.accumulate(t_ns)          # recorded times never go back in a bag
    meas, cmd = a[:, _columns(columns, "q_meas_")], a[:, _columns(columns, "q_cmd_")]
    n_servo = meas.shape[1]
    names = convert.joint_names(robot.joint_names if robot is not None else [], n_servo)
    valid = np.isfinite(meas).all(axis=1)
    ts = typestore()
    counts: dict[str, int] = {}
    tmp = out.with_name(out.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    writer = Writer(tmp, version=8, storage_plugin=StoragePlugin.MCAP)
    try:
        with writer:
            def conn(topic: str, kind: type, latched: bool = False) -> Any:
                counts[topic] = 0
                return writer.add_connection(topic, M.ROS_TYPES[kind], typestore=ts,
                                             offered_qos_profiles=[_qos(latched)])

            def put(c: Any, topic: str, t: int, msg: Any) -> None:
                writer.write(c, int(t), msg.serialize())
                counts[topic] += 1

            under = namespace.rstrip("/") + "/"
            c_js = conn("/joint_states", M.JointState)
            c_cmd = conn(under + "joint_commands", M.JointState)
            c_diag = conn("/diagnostics", M.DiagnosticArray)
            if tree is not None and description is not None:
                put(conn("/robot_description", M.String, latched=True), "/robot_description",
                    t_ns[0], M.String(data=description))
                c_tf = conn("/tf", M.TFMessage)
                n = int(robot.n) if robot is not None else n_servo
                for t, q in zip(t_ns[valid], meas[valid]):
                    put(c_tf, "/tf", t, convert.tf_message(int(t), tree, q[:n]))
            for t, q, ok in zip(t_ns, meas, valid):
                if ok:
                    put(c_js, "/joint_states", t, convert.joint_state(int(t), names, q))
            for t, q in zip(t_ns, cmd):
                if np.isfinite(q).all():
                    put(c_cmd, under + "joint_commands", t, convert.joint_state(int(t), names, q))
            if "live_status" in ix:
                c_st = conn(under + "status", M.Int8)
                for t, s in zip(t_ns, a[:, ix["live_status"]]):
                    code = convert.moveit_status(int(s) if math.isfinite(s) else None)
                    put(c_st, under + "status", t, M.Int8(data=code))
            for t, msg in _diagnostics(t_ns, a, ix, valid, meta):
                put(c_diag, "/diagnostics", t, msg)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    tmp.rename(out)
    return counts


def _diagnostics(t_ns: np.ndarray, a: np.ndarray, ix: dict[str, int], valid: np.ndarray,
                 meta: dict[str, Any]) -> list[tuple[int, M.DiagnosticArray]]:
    """One DiagnosticArray per second of rows: the loop's timing over that second (us)."""
    out = []
    second = (t_ns - t_ns[0]) // 1_000_000_000
    for s in np.unique(second):
        sel = second == s
        vals: dict[str, str] = {"cycles": str(int(sel.sum())),
                                "cycles_without_feedback": str(int((~valid[sel]).sum()))}
        for key in ("lateness_us", "compute_us", "rtt_us"):
            if key in ix:
                col = a[sel, ix[key]]
                col = col[np.isfinite(col)]
                if len(col):
                    vals[f"{key[:-3]}_p50_us"] = f"{float(np.median(col)):.1f}"
                    vals[f"{key[:-3]}_max_us"] = f"{float(col.max()):.1f}"
        t = int(t_ns[sel][-1])
        status = M.DiagnosticStatus(level=0, name="rakcd: loop",
                                    message=f"run {meta.get('run_id', '?')}",
                                    hardware_id=str(meta.get("robot") or ""),
                                    values=[M.KeyValue(k, v) for k, v in vals.items()])
        out.append((t, M.DiagnosticArray(header=M.Header(stamp=M.stamp(t)), status=[status])))
    return out
