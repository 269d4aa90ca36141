"""rakcd end to end: real rakcd and sim-puma processes over a kernel pty (rakcd.testing.testbed).

Tests that only run motions and requests on a default daemon share one bench per start posture
(``tb``: the arm at zero; ``tb_case_a``: where Example 1 starts), reset before each test
(tests/sharedbench.py: idle, no fault, no job, the arm at home). Tests that need their own
daemon options, an emulator fault from its start or a first connect start their own bench in
tmp_path. Both processes are killed on exit. Assertions are about behaviour (states, causes,
positions, records), never about tight timings.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rakcd.jobload import load_job
from rakcd.testing.testbed import Testbed
from sharedbench import SharedBench

REPO = Path(__file__).resolve().parent.parent
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
CASE_A_HOME = [-45.0, -20.0, -5.0, 0.0, 50.0, 0.0]
CASE_A_START = "--start-deg=" + ",".join(f"{x:g}" for x in CASE_A_HOME)

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def _home_bench(tmp_path_factory):
    base = tmp_path_factory.mktemp("daemon-home")
    shared = SharedBench(lambda: Testbed(base_dir=base), [0.0] * 6)
    yield shared
    shared.close()


@pytest.fixture(scope="module")
def _case_a_bench(tmp_path_factory):
    base = tmp_path_factory.mktemp("daemon-case-a")
    shared = SharedBench(lambda: Testbed(sim_args=[CASE_A_START], base_dir=base), CASE_A_HOME)
    yield shared
    shared.close()


@pytest.fixture
def tb(_home_bench: SharedBench) -> Testbed:
    """The module's default bench, reset: IDLE, no job, the arm at zero."""
    return _home_bench.get()


@pytest.fixture
def tb_case_a(_case_a_bench: SharedBench) -> Testbed:
    """The module's bench where Example 1 starts (joint 6 at 0), reset the same way."""
    return _case_a_bench.get()


def _run_meta(tb: Testbed, run_id: str) -> dict:
    return json.loads((Path(tb.state_dir) / "runs" / run_id / "meta.json").read_text())


def _wait_run_outcome(tb: Testbed, run_id: str, timeout: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = _run_meta(tb, run_id)
        if m["outcome"] != "running":
            return m
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} still running after {timeout} s")


def _telemetry(tb: Testbed, run_id: str) -> tuple[list[str], list[list]]:
    rows: list[list] = []
    cols: list[str] = []
    while True:
        r = tb.call("telemetry", run_id=run_id, offset=len(rows), limit=5000)
        cols = r["columns"]
        rows += r["rows"]
        if len(rows) >= r["total"] or not r["rows"]:
            return cols, rows


# ----------------------------------------------------------------------------- connect, status


def test_connects_reads_the_arm_and_holds_it(tmp_path: Path) -> None:
    with Testbed(sim_args=["--start-deg=10,-20,30,5,-5,15"], base_dir=tmp_path) as tb:
        st = tb.status()
        assert st["state"] == "IDLE" and st["state_code"] == 2 and st["cause"] == "CONNECTED"
        assert st["fault"] is None and st["run"] is None
        for got, want in zip(st["joints_deg"], [10, -20, 30, 5, -5, 15]):
            assert got == pytest.approx(want, abs=0.05)
        # IDLE holds exactly where the arm was found: no jump at connect.
        for c, m in zip(st["commanded_deg"], st["joints_deg"]):
            assert c == pytest.approx(m, abs=1e-3)
        assert st["link"]["connected"] and st["link"]["servo_identity"].startswith("sim-puma")
        loop = st["loop"]
        assert loop["cycles"] > 0 and loop["frames_sent"] > 0 and loop["feedback_received"] > 0
        for k in ("median", "p99", "p999", "max"):
            assert k in loop["lateness_us"]
        assert set(loop["rtt_us"]) == {"median", "p99", "max"}
        assert loop["rtt_us"]["median"] > 0
        mode = stat.S_IMODE(os.stat(tb.socket).st_mode)
        assert mode == 0o660
        # The servo keeps being fed: more frames later, no fault.
        time.sleep(0.3)
        st2 = tb.status()
        assert st2["state"] == "IDLE" and st2["loop"]["frames_sent"] > loop["frames_sent"]


def test_velocity_feed_forward_stream_is_accepted_by_the_servo(tmp_path: Path) -> None:
    """--with-velocity sends SETPOINT with qd (the servo checks it against its speed limits)."""
    with Testbed(rakcd_args=["--with-velocity"], base_dir=tmp_path) as tb:
        tb.call("movej", joints_deg=[0, 0, 20, 0, 0, 0], duration_s=1.0)
        st = tb.wait_state("IDLE", timeout=15)
        assert st["cause"] == "MOTION_DONE"
        assert st["joints_deg"][2] == pytest.approx(20, abs=0.05)
        assert st["fault"] is None and st["loop"]["servo_bad_frames"] == 0


# ----------------------------------------------------------------------------- faults


# A stuck joint (FOLLOWING_ERROR naming the joint and the 2 deg limit) and a silent servo
# (FEEDBACK_TIMEOUT, latched when it speaks again) are decisions of the supervisor:
# tests/test_supervisor.py checks them in-process on a fake clock; the real path is
# tests/test_reliability_process.py (a stuck joint) and tests/test_reliability_line.py (a 1 s
# stall of the line, reset, the next run).


def test_unreachable_url_port_never_stalls_the_loop(tmp_path: Path) -> None:
    # A loopback TCP port whose listener never accepts nor answers: the URL port is opened
    # off the loop (pyserial's connect may block), HELLO gets no answer, the loop keeps its
    # period. (Loopback only: tests never send traffic to any other address.)
    silent = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    silent.bind(("127.0.0.1", 0))
    silent.listen(1)
    port = silent.getsockname()[1]
    with silent, Testbed(start_sim=False, wait_state=None, base_dir=tmp_path,
                         rakcd_args=["--port", f"socket://127.0.0.1:{port}"]) as tb:
        c0 = tb.status()["cycle"]
        time.sleep(2.0)
        st = tb.status()
        # no servo ever answered: retrying, nothing latched
        assert st["state"] in ("DISCONNECTED", "CONNECTING") and st["fault"] is None
        assert st["cycle"] - c0 > 500  # ~1000 periods in 2 s
        assert st["loop"]["lateness_us"]["max"] < 1_000_000


def test_joint_count_mismatch_is_refused_at_handshake(tmp_path: Path) -> None:
    # A 7-joint robot model against the 6-joint servo: never streams, says why.
    with Testbed(rakcd_args=["--robot", "iiwa14"], wait_state="FAULT",
                 base_dir=tmp_path) as tb:
        st = tb.status()
        assert st["fault"]["code"] == "HANDSHAKE_FAILED"
        assert "JOINT_COUNT" in st["fault"]["message"] or "joint count" in st["fault"]["message"]
        assert tb.request("reset")["error"]["code"] == "NOT_CONNECTED"
        assert st["loop"]["frames_sent"] >= 1 and st["commanded_deg"] is None


# ----------------------------------------------------------------------------- systemd notify


def test_notify_ready_status_and_watchdog(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(path)
    rx.settimeout(10)
    msgs: list[tuple[float, str]] = []
    try:
        env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "300000"}
        with Testbed(rakcd_env=env, base_dir=tmp_path, wait_state=None) as tb:
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                try:
                    msgs.append((time.monotonic(), rx.recv(4096).decode()))
                except socket.timeout:
                    break
            assert tb.stop_rakcd() == 0
            rx.settimeout(1)
            try:
                while True:
                    msgs.append((time.monotonic(), rx.recv(4096).decode()))
            except socket.timeout:
                pass
    finally:
        rx.close()
    texts = [m for _, m in msgs]
    ready = [i for i, m in enumerate(texts) if "READY=1" in m.split("\n")]
    assert len(ready) == 1, texts
    assert any(m.startswith("STATUS=IDLE") for m in texts), texts
    pings = [t for t, m in msgs if m == "WATCHDOG=1"]
    assert len(pings) >= 4  # every 0.1 s (a third of 0.3 s) for ~1.5 s
    assert any("STOPPING=1" in m for m in texts)


# ----------------------------------------------------------------------------- socket


def test_socket_errors_and_size_cap(tmp_path: Path) -> None:
    with Testbed(rakcd_args=["--max-request-bytes", "2048"], base_dir=tmp_path) as tb:
        c = tb.connect()
        try:
            c.send_raw(b"this is not json\n")
            r = c.read()
            assert r["ok"] is False and r["error"]["code"] == "BAD_REQUEST"
            c.send_raw(b'{"id": 3, "cmd": "fly"}\n')
            r = c.read()
            assert r["id"] == 3 and r["error"]["code"] == "UNKNOWN_COMMAND"
            assert "status" in r["error"]["message"]
            c.send_raw(b"[1, 2]\n")
            assert c.read()["error"]["code"] == "BAD_REQUEST"
            c.send_raw(b'{"id": 4}\n')
            assert c.read()["error"]["code"] == "BAD_REQUEST"
            r = c.request("telemetry", run_id="r-none")
            assert r["error"]["code"] == "NOT_FOUND"
            big = json.dumps({"id": 5, "cmd": "upload", "name": "x", "format": "yaml",
                              "content": "a" * 5000}) + "\n"
            c.send_raw(big.encode())
            r = c.read()
            assert r["error"]["code"] == "TOO_LARGE" and "2048" in r["error"]["message"]
        finally:
            c.close()
        assert tb.status()["state"] == "IDLE"  # nothing else disturbed


def test_bad_config_exits_2_naming_the_setting(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("feedback_mode: telepathic\n")
    p = subprocess.run([sys.executable, "-m", "rakcd.daemon.main", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    assert "feedback_mode" in p.stderr and "Traceback" not in p.stderr


def test_measured_feedback_mode_runs_case_a_within_bounds(tmp_path: Path) -> None:
    """Measured mode: X from the servo's FEEDBACK (corrected by the set-point it answers)."""
    with Testbed(sim_args=[CASE_A_START], rakcd_args=["--feedback-mode", "measured"],
                 base_dir=tmp_path) as tb:
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        run_id = tb.call("start", job_id=job_id)["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=30)
        assert st["state"] == "IDLE" and st["cause"] == "MOTION_DONE", st["fault"]
        meta = _wait_run_outcome(tb, run_id)
        assert meta["feedback_mode"] == "measured" and meta["outcome"] == "completed"
        cols, rows = _telemetry(tb, run_id)
        for k in range(1, 5):
            i = cols.index(f"e_{k}")
            # 3 mm, not commanded mode's 1.5: X carries the servo's low-passed deviation from the
            # set-point it answers, and e_2 reached 1.83 mm in a run at load 3 (issue 17: this
            # test failed now and then); what it guards against is ff914cb's divergence
            assert max(abs(r[i]) for r in rows) <= 3.0e-3, cols[i]


def test_idle_clients_are_disconnected_and_open_modes_refused(tmp_path: Path) -> None:
    """A connection that never sends is closed after client_idle_timeout_s (so idle clients cannot
    hold every slot); a world-accessible socket mode is refused at start."""
    from rakcd.testing.testbed import JsonLinesClient

    with Testbed(rakcd_args=["--client-idle-timeout-s", "0.5", "--max-clients", "3"], base_dir=tmp_path) as tb:
        idle = []
        for _ in range(2):                              # + the testbed's own client = 3
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(tb.socket)
            idle.append(s)
        time.sleep(1.5)
        for s in idle:
            s.settimeout(5)
            data = s.recv(4096)
            assert b"client_idle_timeout_s" in data
            s.close()
        with JsonLinesClient(tb.socket) as c:          # every slot is free again
            assert c.request("status")["ok"]
    p = subprocess.run([sys.executable, "-m", "rakcd.daemon.main", "--check-config", "--socket-mode", "0777"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "socket_mode" in p.stderr and "every local user" in p.stderr


def test_testbed_client_survives_an_idle_disconnect(tmp_path: Path) -> None:
    with Testbed(rakcd_args=["--client-idle-timeout-s", "0.3"], base_dir=tmp_path) as tb:
        time.sleep(1.0)
        assert tb.call("status")["state"] == "IDLE"


def test_example2_which_ends_at_speed_completes_through_the_servo(tmp_path: Path) -> None:
    """The paper's Example 2 ends on the circle, moving: the daemon brakes each joint within
    its acceleration limit after the last trajectory set-point (the protocol-2 servo refuses
    a stop in one period), then reports completed."""
    job = load_job(REPO / "examples" / "ex2_spiral_circle.yaml")
    start = "--start-deg=" + ",".join(f"{x:g}" for x in np.degrees(job.theta0))
    with Testbed(sim_args=[start], base_dir=tmp_path) as tb:
        job_id = tb.upload_file(REPO / "examples" / "ex2_spiral_circle.yaml")["result"]["job_id"]
        run_id = tb.call("start", job_id=job_id)["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        assert st["state"] == "IDLE" and st["cause"] == "MOTION_DONE", st
        meta = _wait_run_outcome(tb, run_id)
        assert meta["outcome"] == "completed" and meta["cycles"] == 5000


def test_a_lagging_link_faults_with_its_cause_and_never_moves(tmp_path: Path) -> None:
    """FEEDBACK 30 ms late (15 periods, a slow or throttled link): a fault naming the cause
    before any motion. Which end notices first depends on the handshake's timing: the daemon
    (FEEDBACK_STALE: the servo answers set-points older than its miss limit), or the servo
    (COMM_TIMEOUT: once enabled it expects set-points, and ENABLED reaches the daemon 30 ms
    late). Either way no run starts on such a link."""
    with Testbed(sim_args=["--latency-ms", "30"], base_dir=tmp_path, wait_state=None) as tb:
        st = tb.wait_state("FAULT", timeout=20)
        msg = st["fault"]["message"]
        assert (st["cause"] == "FEEDBACK_STALE" and "periods behind" in msg) or \
            (st["cause"] == "SERVO_FAULT" and "COMM_TIMEOUT" in msg), st["fault"]
        assert tb.request("movej", joints_deg=[10, 0, 0, 0, 0, 0],
                          duration_s=2.0)["error"]["code"] == "BAD_STATE"


# ----------------------------------------------------------------------------- the shared benches
# Last in the file and one group per bench (tests/sharedbench.py keeps one shared bench open at a
# time), so no idle bench runs beside the tests that bring up their own.

def test_realtime_measures_are_options_and_logged(tmp_path: Path, request) -> None:
    with Testbed(rakcd_args=["--no-sched-fifo", "--no-mlockall", "--cpu", "-1"],
                 base_dir=tmp_path) as tb:
        rt = tb.status()["loop"]["realtime"]
        assert rt == {"sched_fifo": False, "fifo_priority": 0, "mlockall": False, "cpu": None}
        log = tb.rakcd_log()
        for line in ("SCHED_FIFO: disabled by config", "mlockall: disabled by config",
                     "CPU affinity: disabled by config"):
            assert line in log
        tb.call("movej", joints_deg=[3, 0, 0, 0, 0, 0], duration_s=0.5)
        assert tb.wait_state("IDLE", timeout=10)["cause"] == "MOTION_DONE"
    # defaults (the shared bench, taken once the bench above is gone): each measure is granted,
    # or the log says it is not permitted
    tb = request.getfixturevalue("tb")
    rt = tb.status()["loop"]["realtime"]
    log = tb.rakcd_log()
    assert rt["sched_fifo"] == ("loop thread runs SCHED_FIFO priority 50" in log)
    assert rt["sched_fifo"] != ("SCHED_FIFO not permitted" in log)
    assert rt["mlockall"] == ("mlockall: memory locked" in log)
    assert rt["mlockall"] != ("mlockall not permitted" in log)
    assert (rt["cpu"] is not None) == (f"loop thread pinned to CPU {rt['cpu']}" in log)
    if os.geteuid() == 0:  # root here: all are granted
        assert rt["sched_fifo"] and rt["mlockall"] and rt["cpu"] is not None


def test_movej_reaches_target_and_records_run(tb: Testbed) -> None:
    target = [20.0, -30.0, 40.0, 10.0, -15.0, 25.0]
    run_id = tb.call("movej", joints_deg=target, duration_s=1.0)["run_id"]
    st = tb.status()
    assert st["state"] == "MOVING" and st["run"]["run_id"] == run_id, st
    st = tb.wait_state("IDLE", timeout=15)
    assert st["cause"] == "MOTION_DONE"
    for got, want in zip(st["joints_deg"], target):
        assert got == pytest.approx(want, abs=0.05)
    meta = _wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "completed" and meta["kind"] == "movej"
    runs = tb.call("runs")["runs"]
    assert any(r["run_id"] == run_id and r["outcome"] == "completed" for r in runs)
    cols, rows = _telemetry(tb, run_id)
    assert len(rows) == meta["cycles"] >= 500
    i_cmd = cols.index("q_cmd_3")
    assert rows[-1][i_cmd] == pytest.approx(math.radians(40.0), abs=1e-6)
    # Never a jump: the commanded joints change smoothly from the measured start.
    steps = [abs(b[i_cmd] - a[i_cmd]) for a, b in zip(rows, rows[1:])]
    assert max(steps) < math.radians(180) * 0.002 * 1.25


def test_movej_refusals_name_the_problem(tb: Testbed) -> None:
    r = tb.request("movej", joints_deg=[0, 0, 0, 0, 170, 0], duration_s=5)
    assert not r["ok"] and r["error"]["code"] == "REJECTED"
    assert "joint 5" in r["error"]["message"] and "limits" in r["error"]["message"]
    r = tb.request("movej", joints_deg=[150, 0, 0, 0, 0, 0], duration_s=0.5)
    assert r["error"]["code"] == "REJECTED" and "deg/s" in r["error"]["message"]
    r = tb.request("movej", joints_deg=[0, 0, 0], duration_s=1)
    assert r["error"]["code"] == "BAD_REQUEST" and "6" in r["error"]["message"]
    r = tb.request("movej", joints_deg=[0] * 6, duration_s=-1)
    assert r["error"]["code"] == "BAD_REQUEST" and "duration_s" in r["error"]["message"]
    tb.call("movej", joints_deg=[5, 0, 0, 0, 0, 0], duration_s=2.0)
    r = tb.request("movej", joints_deg=[0] * 6, duration_s=1)
    assert r["error"]["code"] == "BAD_STATE" and "MOVING" in r["error"]["message"]
    assert tb.status()["state"] == "MOVING"


def test_rejected_uploads_say_why(tb: Testbed) -> None:
    r = tb.request("upload", name="broken.yaml", format="yaml", content="name: x\nrobot: [1\n")
    assert r["error"]["code"] == "INVALID_JOB" and "broken.yaml" in r["error"]["message"]
    doc = yaml.safe_load(CASE_A.read_text())
    doc["controller"]["sigma"] = "lots"
    r = tb.request("upload", name="sigma.yaml", format="yaml", content=yaml.safe_dump(doc))
    assert r["error"]["code"] == "INVALID_JOB" and "sigma" in r["error"]["message"]
    # From the arm's actual joints (all zero here) the extra-link PUMA cannot follow Case A's
    # path: the offline check from the current joints refuses it with the time of failure.
    doc = yaml.safe_load(CASE_A.read_text())
    doc["trajectory"][0]["to"] = [3000, 3000, 3000]
    r = tb.request("upload", name="far.yaml", format="yaml", content=yaml.safe_dump(doc))
    assert r["error"]["code"] == "REJECTED", r
    assert "at t = " in r["error"]["message"]
    r = tb.request("upload", name="x", format="json", content="{}")
    assert r["error"]["code"] == "BAD_REQUEST"
    r = tb.request("start", job_id="jnothere")
    assert r["error"]["code"] == "NOT_FOUND"
    assert tb.call("list")["jobs"] == []
    assert tb.status()["state"] == "IDLE"


def test_hold_and_resume(tb: Testbed) -> None:
    tb.call("movej", joints_deg=[30, 0, 0, 0, 0, 0], duration_s=3.0)
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.5, what="t > 0.5")
    assert tb.call("hold")["state"] == "HELD"
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["rate"] == 0.0, what="rate 0")
    t1 = tb.status()["run"]["t"]
    time.sleep(0.3)
    st = tb.status()
    assert st["state"] == "HELD" and st["run"]["t"] == t1
    r = tb.request("hold")
    assert r["ok"]
    assert tb.call("resume")["state"] == "MOVING"
    st = tb.wait_state("IDLE", timeout=15)
    assert st["cause"] == "MOTION_DONE"
    assert st["joints_deg"][0] == pytest.approx(30, abs=0.05)
    r = tb.request("resume")
    assert r["error"]["code"] == "BAD_STATE"


def test_servo_killed_mid_run_faults_then_reconnects_and_resets(tb: Testbed) -> None:
    run_id = tb.call("movej", joints_deg=[40, 0, 0, 0, 0, 0], duration_s=4.0)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.5, what="t > 0.5")
    tb.kill_sim()
    st = tb.wait_state("FAULT", timeout=10)
    assert st["fault"]["code"] == "LINK_LOST" and "lost the link" in st["fault"]["message"]
    assert _wait_run_outcome(tb, run_id)["outcome"] == "fault"
    st = tb.wait_until(lambda s: not s["link"]["connected"], what="link down")
    r = tb.request("reset")
    assert r["error"]["code"] == "NOT_CONNECTED"
    # the servo comes back (a fresh process, a fresh pty behind the same link name)
    tb.start_sim()
    st = tb.wait_until(lambda s: s["link"]["connected"], timeout=15, what="link back")
    assert st["state"] == "FAULT" and st["cause"] == "RECONNECTED"
    time.sleep(0.3)
    assert tb.status()["state"] == "FAULT"  # latched: never moves until told to
    r = tb.request("movej", joints_deg=[0] * 6, duration_s=2)
    assert r["error"]["code"] == "BAD_STATE" and "reset first" in r["error"]["message"]
    assert tb.call("reset")["state"] == "CONNECTING"
    st = tb.wait_state("IDLE", timeout=15)
    assert st["fault"] is None
    held = st["commanded_deg"]
    for c, m in zip(held, st["joints_deg"]):
        assert c == pytest.approx(m, abs=1e-3)  # holds the measured joints
    tb.call("movej", joints_deg=[10, 0, 0, 0, 0, 0], duration_s=1.0)
    st = tb.wait_state("IDLE", timeout=15)
    assert st["joints_deg"][0] == pytest.approx(10, abs=0.05)


def test_a_client_that_never_reads_blocks_nothing(tb: Testbed) -> None:
    stuck = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stuck.connect(tb.socket)
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    try:
        stuck.sendall(b'{"id": 1, "cmd": "subscribe", "every": 1}\n')
        for _ in range(200):  # and a pile of status requests it never reads
            stuck.sendall(b'{"id": 2, "cmd": "status"}\n')
        cycles0 = tb.status()["cycle"]
        t0 = time.monotonic()
        answered = 0
        while time.monotonic() - t0 < 1.5:
            assert tb.status()["state"] == "IDLE"
            answered += 1
        assert answered > 10
        tb.call("movej", joints_deg=[5, 0, 0, 0, 0, 0], duration_s=0.5)
        st = tb.wait_state("IDLE", timeout=10)
        assert st["joints_deg"][0] == pytest.approx(5, abs=0.05)
        assert st["cycle"] > cycles0 + 500  # the loop kept running throughout
    finally:
        stuck.close()


def test_subscribe_streams_events(tb: Testbed) -> None:
    events = []
    for ev in tb.subscribe(every=10):
        events.append(ev)
        if len(events) == 5:
            break
    assert all(e["event"] == "telemetry" and e["state"] == "IDLE" for e in events)
    cyc = [e["cycle"] for e in events]
    assert cyc == sorted(cyc) and cyc[-1] > cyc[0]
    assert "lateness_us" in events[-1]["loop"]


def test_second_daemon_on_same_socket_is_refused(tb: Testbed) -> None:
    p = subprocess.run([sys.executable, "-m", "rakcd.daemon.main", "--port", tb.link,
                        "--socket", tb.socket, "--state-dir", tb.state_dir + "2"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    assert "already serving" in p.stderr
    assert tb.status()["state"] == "IDLE"


def test_estop_brakes_the_arm_and_latches_until_reset(tb: Testbed) -> None:
    run_id = tb.call("movej", joints_deg=[30, 0, 0, 0, 0, 0], duration_s=3.0)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.5, what="t > 0.5 s")
    tb.call("estop")
    st = tb.wait_until(lambda s: "ESTOPPED" in s["link"]["servo_status_flags"], what="ESTOPPED")
    assert st["state"] == "FAULT" and st["cause"] == "ESTOP", st
    assert _wait_run_outcome(tb, run_id)["outcome"] == "fault"
    time.sleep(0.5)  # braked to rest: the servo no longer moves
    q1 = tb.status()["joints_deg"]
    time.sleep(0.3)
    assert tb.status()["joints_deg"] == pytest.approx(q1, abs=1e-3)
    assert 0 < q1[0] < 30
    assert tb.request("movej", joints_deg=[0] * 6, duration_s=3.0)["error"]["code"] == "BAD_STATE"
    tb.call("reset")
    st = tb.wait_state("IDLE", timeout=15)
    assert st["joints_deg"][0] == pytest.approx(q1[0], abs=0.01)  # held where it stopped


def test_example1_case_a_runs_within_bounds_and_jobs_survive_restart(tb_case_a: Testbed) -> None:
    tb = tb_case_a
    up = tb.upload_file(CASE_A)
    assert up["ok"], up
    res = up["result"]
    assert res["duration"] == pytest.approx(3.0) and res["job_id"]
    run_id = tb.call("start", job_id=res["job_id"])["run_id"]
    st = tb.status()
    assert st["state"] == "MOVING" and st["run"]["job_id"] == res["job_id"], st
    st = tb.wait_state("IDLE", timeout=30)
    assert st["cause"] == "MOTION_DONE", st
    meta = _wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "completed" and meta["cycles"] == 1500
    assert meta["job_id"] == res["job_id"] and meta["kind"] == "job"
    assert meta["error_mm_max"] <= 1.5
    cols, rows = _telemetry(tb, run_id)
    assert len(rows) == 1500
    # final tracking errors within the offline bounds: max |e| <= 1.5 mm per axis
    for k in range(1, 5):
        i = cols.index(f"e_{k}")
        assert max(abs(r[i]) for r in rows) <= 1.5e-3, cols[i]
    for name in ("xd_1", "x_1", "k_norm", "beta", "w", "compute_us", "lateness_us",
                 "q_meas_1", "q_cmd_6"):
        assert name in cols
    # joint 6 is not in the model (puma562_extra_link, n=5): it is held where it was
    i6 = cols.index("q_cmd_6")
    assert {r[i6] for r in rows} == {rows[0][i6]}
    # restart the daemon: the job is still there and can run again
    assert tb.stop_rakcd() == 0
    tb.start_rakcd()
    jobs = tb.call("list")["jobs"]
    assert [j["job_id"] for j in jobs] == [res["job_id"]]
    assert any(r["run_id"] == run_id for r in tb.call("runs")["runs"])


def test_stop_mid_run_ramps_down_then_idle(tb_case_a: Testbed) -> None:
    tb = tb_case_a
    job_id = tb.upload_file(CASE_A)["result"]["job_id"]
    run_id = tb.call("start", job_id=job_id)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.8, what="t > 0.8 s")
    assert tb.call("stop")["state"] == "STOPPING"
    st = tb.wait_state("IDLE", timeout=10)
    assert st["cause"] == "STOPPED"
    meta = _wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "stopped" and meta["t_reached"] < 3.0
    cols, rows = _telemetry(tb, run_id)
    rate = [r[cols.index("rate")] for r in rows]
    assert rate[0] == 1.0 and rate[-1] < 0.01
    k = next(i for i, v in enumerate(rate) if v < 1.0)
    tail = rate[k:]
    assert all(b <= a + 1e-12 for a, b in zip(tail, tail[1:]))  # monotone ramp
    assert len(tail) == pytest.approx(0.5 / 0.002, abs=3)  # over stop_time_s
    # after the stop the set-point stays where the ramp ended
    time.sleep(0.2)
    st2 = tb.status()
    assert st2["commanded_deg"] == st["commanded_deg"]


def test_sigterm_mid_run_stops_smoothly_and_exits_zero(tb_case_a: Testbed) -> None:
    tb = tb_case_a
    job_id = tb.upload_file(CASE_A)["result"]["job_id"]
    run_id = tb.call("start", job_id=job_id)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.5, what="t > 0.5")
    t0 = time.monotonic()
    code = tb.stop_rakcd(signal.SIGTERM, timeout=10)
    elapsed = time.monotonic() - t0
    assert code == 0
    assert elapsed < 5.0
    meta = _run_meta(tb, run_id)
    assert meta["outcome"] == "stopped"
    rows = (Path(tb.state_dir) / "runs" / run_id / "telemetry.csv").read_text().splitlines()
    assert len(rows) - 1 == meta["cycles"]  # every cycle flushed
    # smoothly: the run's rate ramps down monotonically to rest before the exit
    i_rate = rows[0].split(",").index("rate")
    rate = [float(r.split(",")[i_rate]) for r in rows[1:]]
    k = next(i for i, v in enumerate(rate) if v < 1.0)
    assert rate[k - 1] == 1.0 and rate[-1] < 0.01
    assert all(b <= a + 1e-12 for a, b in zip(rate[k:], rate[k + 1:]))
    assert "received SIGTERM" in tb.rakcd_log()


def test_telemetry_names_the_posture_rows_and_the_log_names_the_controller_path(
        tb_case_a: Testbed) -> None:
    tb = tb_case_a
    job_id = tb.upload_file(CASE_A)["result"]["job_id"]
    run_id = tb.call("start", job_id=job_id)["run_id"]
    tb.wait_state("IDLE", "FAULT", timeout=30)
    _wait_run_outcome(tb, run_id)
    res = tb.call("telemetry", run_id=run_id, offset=0, limit=5)
    assert res["row_names"] == ["x", "y", "z", "h"] and res["row_units"] == ["m", "m", "m", "m"]
    # the default loop_backend is numpy: the log names that path and why, never the compiled one
    log = tb.rakcd_log()
    assert "controller: numpy reference path (loop_backend numpy)" in log
    assert "controller: compiled fast path" not in log


def test_an_acceleration_the_servo_cannot_follow_is_refused_at_upload(tb_case_a: Testbed) -> None:
    """A 0.2 deg, 6 ms half-period square wave on joint 1 (issue 12: it streamed 63,747
    deg/s^2 against the servo's 1000): refused at upload, naming the joint and the time."""
    segs = "\n".join(f"  - {{type: cycloidal, rows: [theta1], by: [{0.2 if k % 2 == 0 else -0.2}], "
                     f"duration_s: 0.006}}" for k in range(20))
    job = ("name: square wave\nrobot: puma562_extra_link\nstart_deg: [-45, -20, -5, 0, 50]\n"
           f"tasks: [{{type: joint, joint: 1}}]\ntrajectory:\n{segs}\n")
    r = tb_case_a.request("upload", name="square.yaml", format="yaml", content=job)
    assert r["ok"] is False and r["error"]["code"] == "REJECTED", r
    msg = r["error"]["message"]
    assert "joint 1" in msg and "acceleration limit 1000 deg/s^2" in msg and "at t = " in msg, msg
    # 2 deg in 0.1 s: 40 deg/s is fine, 1257 deg/s^2 is not
    r = tb_case_a.request("movej", joints_deg=[-43, -20, -5, 0, 50, 0], duration_s=0.1)
    assert r["error"]["code"] == "REJECTED" and "deg/s^2" in r["error"]["message"], r
