"""The ROS 2 bridge through the real path: rakcd (``--ros2``) driving sim-puma over a kernel pty,
and an independent DDS participant in this process, as a ROS 2 node on rmw_cyclonedds_cpp would
be: its message types are declared here (not the bridge's), it reads the raw CDR of each sample
and decodes it with the rosbags typestore of ROS 2 Humble.

Checked: ``/joint_states`` carries the servo's joint names and, in every message, joints equal
to a FEEDBACK the servo's own record says it sent (the wire's 1 urad grid: one encoder count),
at the configured rate; ``/tf`` composes from ``base_link`` to ``tool0`` into the pose the
model's forward kinematics gives for those joints (a URDF arm: its own file on
``/robot_description``, its own links on ``/tf``); a TwistStamped stream at 100 Hz on
``/servo_node/delta_twist_cmds`` drives live mode as ``live_cmd`` does (tracking error, the
command timeout 200 ms after the last message) and moves nothing with ``ros2_commands: false``.

Each bench takes a DDS domain of its own (two test workers run at once on this host), and the
participants are configured for the loopback without multicast (as the bridge is by default).
"""

# no ``from __future__ import annotations``: cyclonedds resolves the IDL field annotations by
# name in this module
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="needs the 'ros2' extra: pip install 'rakcd[ros2]'")
pytest.importorskip("rosbags", reason="needs the 'ros2' extra: pip install 'rakcd[ros2]'")

from cyclonedds._clayer import ddspy_take  # noqa: E402 - the raw CDR of a sample
from cyclonedds.core import InstanceState, Policy, Qos, SampleState, ViewState  # noqa: E402
from cyclonedds.domain import Domain, DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import float64, int8, int32, sequence, uint8, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from support.daemonruns import CASE_A_HOME, CASE_A_START, wait_run_outcome  # noqa: E402
from support.recordchecks import read_record  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402
from rakcd.testing.testbed import Testbed  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
RATE_HZ = 50.0
#: the joint move of the shared run (deg): every joint turns
TARGET_DEG = [a + d for a, d in zip(CASE_A_HOME, (20.0, -15.0, 10.0, 25.0, -20.0, 30.0))]
LOOPBACK = ("<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
            "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
            "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>31"
            "</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery>"
            "</Domain></CycloneDDS>")


# ---------------------------------------------------------------- this node's own types


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class Int8(IdlStruct, typename="std_msgs::msg::dds_::Int8_"):
    data: int8 = 0


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


# ---------------------------------------------------------------- the node

#: topics a ROS 2 subscriber reads with transient-local durability (as the bridge writes them)
LATCHED_TOPICS = {"robot_description"}


_DOMAINS: dict[int, Domain] = {}
_NEXT = [0]


def _domain_id() -> int:
    """A DDS domain for one bench: this worker's own range (domains 100..227)."""
    _NEXT[0] += 1
    return 100 + (os.getpid() * 7 + _NEXT[0]) % 128


class Node:
    """An independent participant: keeps every sample of the topics it reads as raw CDR, with
    the time it arrived (monotonic s)."""

    def __init__(self, domain_id: int, topics: dict[str, type]) -> None:
        if domain_id not in _DOMAINS:
            _DOMAINS[domain_id] = Domain(domain_id, LOOPBACK)
        self.dp = DomainParticipant(domain_id)
        qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                  Policy.History.KeepLast(100000))
        latched = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                      Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
        self.readers = {name: DataReader(self.dp, Topic(self.dp, "rt/" + name, kind),
                                         qos=latched if name in LATCHED_TOPICS else qos)
                        for name, kind in topics.items()}
        self.raw: dict[str, list[tuple[float, bytes]]] = {name: [] for name in topics}
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._main, daemon=True)
        self._t.start()

    def _main(self) -> None:
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        while not self._stop.wait(0.005):
            for name, r in self.readers.items():
                got = ddspy_take(r._ref, mask, 1000)
                now = time.monotonic()
                self.raw[name] += [(now, data) for data, info in got if info.valid_data]

    def writer(self, name: str, kind: type) -> DataWriter:
        return DataWriter(self.dp, Topic(self.dp, "rt/" + name, kind))

    def decoded(self, name: str, ros_type: str) -> list:
        return [TS.deserialize_cdr(data, ros_type) for _, data in list(self.raw[name])]

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)


def _matrix(tr) -> np.ndarray:
    x, y, z, w = tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
    return T


def _stamp_ns(h) -> int:
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


# ---------------------------------------------------------------- a job run, seen over DDS


@dataclass
class JobRun:
    """What the shared run left: the node's samples, the run's record and telemetry, the servo's
    record, the run's MCAP file and the bag ``rakc telemetry RUN --rosbag`` wrote of it."""
    node: Node
    run_id: str
    meta: dict
    record: Path
    columns: list
    rows: list
    mcap: Path
    bag: Path
    rakc_out: str


@pytest.fixture(scope="module")
def job_run(tmp_path_factory: pytest.TempPathFactory) -> JobRun:
    """One bench (``--ros2``, 50 Hz) making a 1.5 s joint move with the node subscribed, then
    the run exported as a bag through rakc; the bench is closed (the servo's record complete)."""
    tmp = tmp_path_factory.mktemp("ros2")
    rec = tmp / "record.jsonl"
    dom = _domain_id()
    node = Node(dom, {"joint_states": JointState, "tf": TFMessage,
                      "servo_node/joint_commands": JointState, "servo_node/status": Int8,
                      "diagnostics": DiagnosticArray})
    with Testbed(sim_args=[CASE_A_START, "--record", str(rec)], base_dir=tmp, timeout=60,
                 rakcd_args=["--ros2", f"--ros2-domain-id={dom}", f"--ros2-rate-hz={RATE_HZ:g}"]) as tb:
        assert f"ROS 2 bridge: domain {dom} (loopback default)" in tb.rakcd_log()
        late = Node(dom, {"robot_description": String})   # joins after the bridge wrote it
        run_id = tb.call("movej", joints_deg=TARGET_DEG, duration_s=1.5)["run_id"]
        tb.wait_state("IDLE", "FAULT", timeout=60)
        meta = wait_run_outcome(tb, run_id)
        time.sleep(0.3)
        node.close()
        late.close()
        node.raw["robot_description"] = late.raw["robot_description"]
        cols, rows = _telemetry(tb, run_id)
        mcap = tmp / "telemetry.mcap"
        shutil.copy(Path(tb.state_dir) / "runs" / run_id / "telemetry.mcap", mcap)
        bag = tmp / "bag"
        out = subprocess.run([str(Path(sys.executable).parent / "rakc"), "--socket", tb.socket,
                              "telemetry", run_id, "--rosbag", str(bag)],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
    return JobRun(node, run_id, meta, rec, cols, rows, mcap, bag, out.stdout)


@pytest.mark.smoke("the ROS 2 bridge: rakcd --ros2 + sim-puma, an independent DDS participant "
                   "reading /joint_states and /tf")
def test_joint_states_and_tf_are_the_servos_joints_and_the_models_pose(job_run: JobRun) -> None:
    node, rec = job_run.node, job_run.record
    assert job_run.meta["outcome"] == "completed", job_run.meta
    robot = load_robot("puma562")
    states = node.decoded("joint_states", "sensor_msgs/msg/JointState")
    assert len(states) > 75
    assert all(list(m.name) == robot.joint_names for m in states)
    # every message's joints are a FEEDBACK the servo sent (its record, the wire's 1 urad grid)
    _rx, tx = read_record(rec)
    grid = np.array([t["q"] for t in tx])
    worst = 0.0
    for m in states:
        worst = max(worst, float(np.abs(grid - m.position).max(axis=1).min()))
    assert worst <= 1e-6, f"{worst} rad from the nearest FEEDBACK"
    moved = max(float(np.abs(np.asarray(m.position) - states[0].position).max()) for m in states)
    assert moved > math.radians(5)           # the run's motion is in the stream
    # the rate: stamps 1/50 s apart on average, none duplicated
    stamps = np.array([_stamp_ns(m.header) for m in states]) * 1e-9
    assert np.all(np.diff(stamps) > 0)
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    gaps = np.diff(stamps)
    print(f"[ros2] /joint_states: {len(states)} messages at {rate:.2f} Hz (configured "
          f"{RATE_HZ:g}); gaps p50 {np.median(gaps) * 1e3:.1f} ms, max {gaps.max() * 1e3:.1f} ms; "
          f"largest distance to a FEEDBACK the servo sent {worst:.1e} rad")
    # the publisher keeps a 1/rate grid and skips a tick it missed (as a ROS timer does): the
    # typical gap is the period; a loaded host (the service runs at nice 10) lowers the mean
    assert np.median(gaps) == pytest.approx(1.0 / RATE_HZ, abs=0.001)
    assert rate == pytest.approx(RATE_HZ, rel=0.1)
    # /tf: base_link -> tool0 through every link, the model's forward kinematics of the joints
    by_stamp = {_stamp_ns(m.header): np.asarray(m.position) for m in states}
    tfs = node.decoded("tf", "tf2_msgs/msg/TFMessage")
    assert len(tfs) == pytest.approx(len(states), abs=3)
    err = 0.0
    checked = 0
    for msg in tfs:
        parents = {t.child_frame_id: t for t in msg.transforms}
        assert set(parents) == {f"link{k}" for k in range(1, 7)} | {"tool0"}
        T = np.eye(4)
        frame = "tool0"
        while frame != "base_link":
            t = parents[frame]
            T = _matrix(t.transform) @ T
            frame = t.header.frame_id
        q = by_stamp.get(_stamp_ns(msg.transforms[0].header))
        if q is None:
            continue
        kin = robot.kinematics(q)
        err = max(err, float(np.abs(T[:3, 3] - kin.point("plate")).max()),
                  float(np.abs(T[:3, :3] - kin.rotation).max()))
        checked += 1
    assert checked > 75 and err < 1e-9, (checked, err)


@pytest.mark.smoke("the ROS 2 bridge's other topics, from the same run as the joint states")
def test_commands_status_diagnostics_and_the_latched_description(job_run: JobRun) -> None:
    from rakcd.core.robots.tree import tree_from_urdf

    node = job_run.node
    robot = load_robot("puma562")
    cmd = node.decoded("servo_node/joint_commands", "sensor_msgs/msg/JointState")
    assert len(cmd) > 75 and all(list(m.name) == robot.joint_names for m in cmd)
    assert np.degrees(cmd[-1].position).tolist() == pytest.approx(TARGET_DEG, abs=1e-3)
    status = node.decoded("servo_node/status", "std_msgs/msg/Int8")
    assert len(status) > 75 and {m.data for m in status} == {-1}    # no live session: INVALID
    diags = node.decoded("diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
    assert len(diags) >= 2
    by_name = {s.name: s for s in diags[-1].status}
    assert set(by_name) == {"rakcd: loop", "rakcd: servo link", "rakcd: storage",
                            "rakcd: ros2 bridge"}
    assert by_name["rakcd: servo link"].level == 0 and by_name["rakcd: storage"].level == 0
    loop = {kv.key: kv.value for kv in by_name["rakcd: loop"].values}
    assert int(loop["period_us"]) == 2000
    cycles = [int({kv.key: kv.value for kv in d.status[0].values}["cycles"]) for d in diags]
    assert cycles == sorted(cycles) and cycles[-1] >= 400       # 1 s apart, the loop at 500 Hz
    # the description, to a reader that joined after the bridge wrote it (transient local)
    (desc,) = node.decoded("robot_description", "std_msgs/msg/String")
    tree = tree_from_urdf(desc.data)
    q = np.radians(TARGET_DEG)
    assert np.allclose(tree.poses(q)["tool0"][:3, 3], robot.kinematics(q).point("plate"), atol=1e-8)


# ---------------------------------------------------------------- MoveIt Servo's twist topic

TWIST_HZ = 100.0
RADIUS_MM = 30.0
LAP_S = 6.0


def _stream_twists(w: DataWriter, seconds: float, frame: str = "base_link",
                   rotate: np.ndarray | None = None) -> tuple[int, float]:
    """A tool twist along a 30 mm circle in the base x-y plane, at 100 Hz on an absolute
    schedule (``rotate``: base -> ``frame`` rotation applied to each twist, so the motion is the
    same whatever frame it is given in); returns (messages, the last one's monotonic time)."""
    om = 2 * math.pi / LAP_S
    v = RADIUS_MM * 1e-3 * om
    t0 = time.monotonic()
    k = 0
    while True:
        t = k / TWIST_HZ
        if t > seconds:
            break
        delay = t0 + t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        lin = np.array([-v * math.sin(om * t), v * math.cos(om * t), 0.0])
        ang = np.array([0.0, 0.0, math.radians(10.0) * math.cos(om * t)])
        if rotate is not None:
            lin, ang = rotate @ lin, rotate @ ang
        now = time.time_ns()
        w.write(TwistStamped(Header(Time(now // 10**9, now % 10**9), frame),
                             Twist(Vector3(*map(float, lin)), Vector3(*map(float, ang)))))
        k += 1
    return k, time.monotonic()


def _ros2_bench(tmp: Path, commands: bool) -> tuple[Testbed, Node, int]:
    dom = _domain_id()
    node = Node(dom, {})
    args = ["--ros2", f"--ros2-domain-id={dom}"] + (["--ros2-commands"] if commands else [])
    tb = Testbed(sim_args=[CASE_A_START], base_dir=tmp, timeout=60, rakcd_args=args)
    return tb, node, dom


def test_a_twist_stream_drives_live_mode_as_live_cmd_does(tmp_path: Path) -> None:
    tb, node, _dom = _ros2_bench(tmp_path, commands=True)
    with tb:
        w = node.writer("servo_node/delta_twist_cmds", TwistStamped)
        time.sleep(0.5)                                     # discovery on the loopback
        # zero twists (as a teleop node streams while idle) start live mode; then the circle
        zeros = 0
        while (tb.status()["run"] or {}).get("kind") != "live" and zeros < 1000:
            w.write(TwistStamped(Header(Time(0, 0), "base_link"), Twist()))
            zeros += 1
            time.sleep(0.01)
        sent, _t_last = _stream_twists(w, 3.0)
        deadline = time.monotonic() + 5.0
        while True:
            st = tb.status()
            if (st["run"] or {}).get("live", {}).get("status") == "COMMAND_TIMEOUT" \
                    or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert st["state"] == "MOVING" and st["fault"] is None, (st["state"], st["fault"])
        assert st["run"]["kind"] == "live" and st["run"]["live"]["status"] == "COMMAND_TIMEOUT"
        run_id = st["run"]["run_id"]
        # then 1 s at 20 mm/s along the base's x, given in the tool frame (tool0): the bridge
        # turns it into the base frame with the tool's rotation from the measured joints
        time.sleep(0.6)
        R = load_robot("puma562").kinematics(np.radians(tb.status()["joints_deg"])).rotation
        k_tool = len(_telemetry(tb, run_id)[1])
        _stream_linear(w, R.T @ np.array([0.02, 0.0, 0.0]), 1.0, "tool0")
        time.sleep(0.8)
        tb.call("stop")
        tb.wait_state("IDLE", timeout=10)
        cols, rows = _telemetry(tb, run_id)
        tb.stop_rakcd()
        log = tb.rakcd_log()
    node.close()
    assert "live mode started for the ROS 2 commands" in log
    taken, superseded = map(int, re.search(r"(\d+) commands taken \((\d+) superseded", log).groups())
    m = re.search(r"refused \{'twist': (\d+)\}", log)
    refused = int(m.group(1)) if m else 0
    ci = {c: i for i, c in enumerate(cols)}
    seq = [int(r[ci["live_seq"]]) for r in rows]
    status = [int(r[ci["live_status"]]) for r in rows]
    k_last = seq.index(max(seq))
    commands = len(set(seq[:k_tool]) - {0})
    pos = [math.sqrt(sum(float(r[ci[f"err_cmd_{j}"]]) ** 2 for j in (1, 2, 3))) for r in rows[:k_last]]
    x0 = [float(rows[0][ci[f"x_{j}"]]) for j in (1, 2, 3)]
    moved = max(math.dist([float(r[ci[f"x_{j}"]]) for j in (1, 2, 3)], x0) for r in rows[:k_last])
    k_timeout = status.index(5, k_last)
    T = 0.002
    print(f"[ros2] {zeros + sent + int(TWIST_HZ) + 1} twists sent, the bridge took {taken} "
          f"({superseded} superseded by a newer one in its queue, {refused} refused); of the "
          f"{zeros} zero twists and the circle's {sent}, {commands} were used by a loop cycle; "
          f"position error "
          f"while streaming max {max(pos) * 1e3:.4f} mm; the tool moved up to {moved * 1e3:.1f} mm; "
          f"COMMAND_TIMEOUT {(k_timeout - k_last) * T * 1e3:.0f} ms after the last command")
    # on the loopback a best-effort reader (keep last 5) may still lose one when the bridge's
    # thread is late by 50 ms: nearly all are accounted for
    assert taken + superseded + refused >= 0.98 * (sent + int(TWIST_HZ) + 1)
    assert commands >= 0.8 * sent, (commands, sent)   # a newer one replaces the older
    assert moved > 0.9 * 2 * RADIUS_MM * 1e-3 * math.sin(math.pi * 3.0 / LAP_S)
    assert max(pos) <= 0.2e-3
    assert (k_timeout - k_last) * T == pytest.approx(0.2, abs=0.05 + 5 * T)
    xs = np.array([[float(r[ci[f"x_{j}"]]) for j in (1, 2, 3)] for r in rows[k_tool:]])
    d = xs[-1] - xs[0]
    print(f"[ros2] tool-frame twist: the tool moved {np.round(d * 1e3, 2).tolist()} mm in the base "
          f"frame (asked: 20 mm/s along x for 1 s, then the 0.2 s timeout at that speed)")
    assert 0.020 < d[0] < 0.026 and np.hypot(d[1], d[2]) < 0.5e-3


def _stream_linear(w: DataWriter, v: np.ndarray, seconds: float, frame: str) -> None:
    """A constant linear twist ``v`` (m/s, in ``frame``) at 100 Hz for ``seconds``."""
    t0 = time.monotonic()
    for k in range(int(seconds * TWIST_HZ) + 1):
        delay = t0 + k / TWIST_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        w.write(TwistStamped(Header(Time(0, 0), frame), Twist(Vector3(*map(float, v)), Vector3())))


def test_without_ros2_commands_a_twist_moves_nothing(tmp_path: Path) -> None:
    tb, node, _dom = _ros2_bench(tmp_path, commands=False)
    with tb:
        before = tb.status()["joints_deg"]
        w = node.writer("servo_node/delta_twist_cmds", TwistStamped)
        time.sleep(0.5)
        _stream_twists(w, 1.0)
        time.sleep(0.3)
        st = tb.status()
        runs = tb.call("runs")["runs"]
    node.close()
    assert st["state"] == "IDLE" and st["run"] is None and runs == []
    assert max(abs(a - b) for a, b in zip(st["joints_deg"], before)) < 1e-3


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectoryPoint_"):
    positions: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    accelerations: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)
    time_from_start: Duration = field(default_factory=Duration)


@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectory_"):
    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    points: sequence[JointTrajectoryPoint] = field(default_factory=list)


@dataclass
class JointJog(IdlStruct, typename="control_msgs::msg::dds_::JointJog_"):
    header: Header = field(default_factory=Header)
    joint_names: sequence[str] = field(default_factory=list)
    displacements: sequence[float64] = field(default_factory=list)
    velocities: sequence[float64] = field(default_factory=list)
    duration: float64 = 0.0


def test_a_joint_jog_then_a_joint_trajectory_as_a_checked_job(tmp_path: Path) -> None:
    tb, node, _dom = _ros2_bench(tmp_path, commands=True)
    names = load_robot("puma562").joint_names
    with tb:
        jog = node.writer("servo_node/delta_joint_cmds", JointJog)
        w = node.writer("servo_node/joint_trajectory", JointTrajectory)
        time.sleep(0.5)
        # 0.5 s of wrist3 at 0.2 rad/s (live mode), then the command timeout halts it
        before = np.radians(tb.status()["joints_deg"])
        t0 = time.monotonic()
        for k in range(51):
            time.sleep(max(0.0, t0 + k / TWIST_HZ - time.monotonic()))
            jog.write(JointJog(Header(), ["wrist3"], [], [0.2], 0.0))
        tb.wait_until(lambda s: (s["run"] or {}).get("live", {}).get("status") == "COMMAND_TIMEOUT",
                      timeout=10)
        time.sleep(0.6)
        jogged = np.radians(tb.status()["joints_deg"]) - before
        tb.call("stop")
        tb.wait_state("IDLE", timeout=10)
        home = np.radians(tb.status()["joints_deg"])
        goal = home + np.radians([10.0, -8.0, 6.0, 12.0, -10.0, 15.0])
        # joint_names in another order than the arm's: the bridge maps them by name
        order = list(reversed(range(6)))
        pts = [JointTrajectoryPoint([float(q[k]) for k in order], [], [], [], Duration(s, ns))
               for q, (s, ns) in ((home, (0, 0)), ((home + goal) / 2, (0, 750_000_000)),
                                  (goal, (1, 500_000_000)))]
        bad = JointTrajectory(Header(), ["waist"], pts[:2])       # joints missing: refused
        w.write(bad)
        w.write(JointTrajectory(Header(), [names[k] for k in order], pts))
        st = tb.wait_until(lambda s: s["run"] is not None, timeout=30)
        run = st["run"]
        st = tb.wait_state("IDLE", timeout=30)
        jobs = tb.call("list")["jobs"]
        tb.stop_rakcd()
        log = tb.rakcd_log()
    node.close()
    print(f"[ros2] joint jog: wrist3 moved {np.degrees(jogged[5]):.2f} deg (0.2 rad/s for 0.5 s "
          f"and the 0.2 s timeout at that speed: about {np.degrees(0.2 * 0.7):.1f}), the other "
          f"joints at most {np.degrees(np.abs(jogged[:5]).max()):.3f} deg")
    assert 0.8 * 0.2 * 0.5 < jogged[5] < 1.1 * 0.2 * 0.71
    assert np.abs(jogged[:5]).max() < math.radians(0.05)
    assert run["kind"] == "job" and run["name"] == "ros2 joint_trajectory", run
    assert [j["name"] for j in jobs] == ["ros2 joint_trajectory"]    # uploaded, checked, stored
    assert "trajectory command refused (1 so far): JointTrajectory lacks joint(s)" in log
    reached = np.radians(st["joints_deg"])
    print(f"[ros2] joint_trajectory: the arm ended within "
          f"{np.degrees(np.abs(reached - goal)).max():.4f} deg of the last point")
    assert np.degrees(np.abs(reached - goal)).max() < 0.05


def _telemetry(tb: Testbed, run_id: str) -> tuple[list[str], list[list]]:
    rows: list[list] = []
    while True:
        r = tb.call("telemetry", run_id=run_id, offset=len(rows), limit=20000)
        cols, rows = r["columns"], rows + r["rows"]
        if len(rows) >= r["total"] or not r["rows"]:
            return cols, rows


# ---------------------------------------------------------------- the run as a ROS 2 bag


def test_the_runs_bag_reads_back_with_rosbags(job_run: JobRun) -> None:
    from rosbags.rosbag2 import Reader

    cols, rows = job_run.columns, job_run.rows
    ci = {c: i for i, c in enumerate(cols)}
    with_fb = [r for r in rows if all(r[ci[f"q_meas_{j}"]] is not None for j in range(1, 7))]
    stamps: dict[str, list[int]] = {}
    first_js = None
    with Reader(job_run.bag) as reader:
        assert list(Path(job_run.bag).glob("*.mcap"))              # MCAP storage
        for conn, t, data in reader.messages():
            stamps.setdefault(conn.topic, []).append(t)
            msg = TS.deserialize_cdr(data, conn.msgtype)
            if conn.topic == "/joint_states" and first_js is None:
                first_js = msg
                assert _stamp_ns(msg.header) == t
    print(f"[ros2] bag: {job_run.rakc_out.strip()}")
    assert len(rows) == job_run.meta["cycles"]
    assert len(stamps["/joint_states"]) == len(with_fb) > 700        # one per cycle with FEEDBACK
    assert len(stamps["/servo_node/joint_commands"]) == len(rows)
    assert len(stamps["/tf"]) == len(with_fb)
    assert len(stamps["/robot_description"]) == 1
    span_s = (rows[-1][ci["time_unix_s"]] - rows[0][ci["time_unix_s"]])
    assert len(stamps["/diagnostics"]) == math.floor(span_s) + 1
    for topic, ts in stamps.items():
        assert all(b >= a for a, b in zip(ts, ts[1:])), topic              # monotonic
    assert first_js.position.tolist() == pytest.approx([with_fb[0][ci[f"q_meas_{j}"]]
                                                        for j in range(1, 7)], abs=1e-12)
    assert _stamp_ns(first_js.header) == round(with_fb[0][ci["time_unix_s"]] * 1e9)


# ---------------------------------------------------------------- Foxglove's 3D panel: the MCAP


def test_the_runs_mcap_carries_the_urdf_and_the_frames_of_the_forward_kinematics(
        job_run: JobRun) -> None:
    import json

    from mcap.reader import make_reader

    from rakcd.core.robots.tree import tree_from_urdf

    tfs: list[tuple[int, dict]] = []
    feedback: dict[int, dict] = {}
    urdf = None
    schemas = {}
    with open(job_run.mcap, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            schemas[channel.topic] = schema.name
            doc = json.loads(message.data)
            if channel.topic == "/tf":
                tfs.append((message.log_time, doc))
            elif channel.topic == "/rakcd/feedback":
                feedback[message.log_time] = doc
            elif channel.topic == "/robot_description":
                urdf = doc["data"]
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    assert schemas["/robot_description"] == "std_msgs/String"
    robot = load_robot("puma562")
    # the URDF read back (yourdfpy) is the arm: its tool frame at the model's pose
    tree = tree_from_urdf(urdf)
    q_home = np.radians(CASE_A_HOME)
    assert np.allclose(tree.poses(q_home)["tool0"][:3, 3], robot.kinematics(q_home).point("plate"),
                       atol=1e-8)
    with_fb = [d for d in feedback.values() if d["q_meas_rad"]["j1"] is not None]
    assert len(tfs) == len(with_fb) > 700                        # one per row with FEEDBACK
    err = 0.0
    for t, doc in tfs:
        q = np.array([feedback[t]["q_meas_rad"][f"j{j}"] for j in range(1, 7)])
        parents = {}
        for tr in doc["transforms"]:
            assert tr["timestamp"]["sec"] * 10**9 + tr["timestamp"]["nsec"] == t
            parents[tr["child_frame_id"]] = tr
        T = np.eye(4)
        frame = "tool0"
        while frame != "base_link":
            tr = parents[frame]
            x, y, z, w = (tr["rotation"][k] for k in "xyzw")
            M = np.eye(4)
            M[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
            M[:3, 3] = [tr["translation"][k] for k in "xyz"]
            T = M @ T
            frame = tr["parent_frame_id"]
        kin = robot.kinematics(q)
        err = max(err, float(np.abs(T[:3, 3] - kin.point("plate")).max()),
                  float(np.abs(T[:3, :3] - kin.rotation).max()))
    print(f"[ros2] MCAP: {len(tfs)} foxglove.FrameTransforms, the tool frame within {err:.1e} of "
          f"the forward kinematics of the measured joints")
    assert err < 1e-9


# ---------------------------------------------------------------- a URDF arm: its own links


def test_a_urdf_arm_publishes_its_own_file_and_every_link(tmp_path: Path) -> None:
    pytest.importorskip("yourdfpy", reason="needs the 'urdf' extra")
    import importlib.metadata

    try:
        erd = Path(importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots"))
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("needs example-robot-data (the test extra)")
    urdf = erd / "ur_description/urdf/ur5_robot.urdf"
    spec = f"{urdf}:base_link:tool0"
    dom = _domain_id()
    node = Node(dom, {"joint_states": JointState, "tf": TFMessage})
    with Testbed(base_dir=tmp_path, config={"robot": spec}, timeout=60,
                 sim_args=["--start-deg=0,-90,90,-90,-90,0"],
                 rakcd_args=["--ros2", f"--ros2-domain-id={dom}"]) as tb:
        late = Node(dom, {"robot_description": String})
        time.sleep(1.5)
        node.close()
        late.close()
    robot = load_robot(spec)
    (desc,) = late.decoded("robot_description", "std_msgs/msg/String")
    assert desc.data == urdf.read_text()                              # the arm's own file
    states = node.decoded("joint_states", "sensor_msgs/msg/JointState")
    assert list(states[-1].name) == robot.joint_names == [
        "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
        "wrist_2_joint", "wrist_3_joint"]
    by_stamp = {_stamp_ns(m.header): np.asarray(m.position) for m in states}
    checked = 0
    for msg in node.decoded("tf", "tf2_msgs/msg/TFMessage"):
        parents = {t.child_frame_id: t for t in msg.transforms}
        assert {"shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
                "wrist_2_link", "wrist_3_link", "tool0"} <= set(parents)
        q = by_stamp.get(_stamp_ns(msg.transforms[0].header))
        if q is None:
            continue
        T = np.eye(4)
        frame = "tool0"
        while frame != "base_link":
            t = parents[frame]
            T = _matrix(t.transform) @ T
            frame = t.header.frame_id
        kin = robot.kinematics(q)
        assert np.allclose(T[:3, 3], kin.point("tip"), atol=1e-9)
        assert np.allclose(T[:3, :3], kin.rotation, atol=1e-9)
        checked += 1
    assert checked > 50
