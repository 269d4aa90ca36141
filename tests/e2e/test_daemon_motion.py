"""rakcd end to end on shared benches: motions, refusals, hold, stop, faults and Case A.

Real rakcd and sim-puma processes over a kernel pty. Tests that only run motions and requests on a
default daemon share one bench per start posture (``tb``: the arm at zero; ``tb_case_a``: where
Example 1 starts), reset before each test (tests/support/sharedbench.py: idle, no fault, no job, the arm at
home); the tests that need their own bench are in tests/e2e/test_daemon.py. Motions are as short as
what each test asserts needs (the paper's Case A runs whole where its bounds are checked).
Assertions are about behaviour (states, causes, positions, records), never about tight timings.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from support.daemonruns import CASE_A, CASE_A_HOME, CASE_A_START, run_meta, telemetry, wait_run_outcome
from rakcd.testing.testbed import Testbed
from support.sharedbench import SharedBench, module_bench


_home_bench = module_bench("_home_bench", "daemon-home", [0.0] * 6)


_case_a_bench = module_bench("_case_a_bench", "daemon-case-a", CASE_A_HOME, [CASE_A_START])


@pytest.fixture
def tb(_home_bench: SharedBench) -> Testbed:
    """The module's default bench, reset: IDLE, no job, the arm at zero."""
    return _home_bench.get()


@pytest.fixture
def tb_case_a(_case_a_bench: SharedBench) -> Testbed:
    """The module's bench where Example 1 starts (joint 6 at 0), reset the same way."""
    return _case_a_bench.get()



# ----------------------------------------------------------------------------- the shared benches
# Last in the file and one group per bench (tests/support/sharedbench.py keeps one shared bench open at a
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
    meta = wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "completed" and meta["kind"] == "movej"
    runs = tb.call("runs")["runs"]
    assert any(r["run_id"] == run_id and r["outcome"] == "completed" for r in runs)
    cols, rows = telemetry(tb, run_id)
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


@pytest.mark.full_only("make test holds to rest and resumes to MOTION_DONE on the fake clock "
                       "(tests/unit/test_supervisor.py)")
def test_hold_and_resume(tb: Testbed) -> None:
    tb.call("movej", joints_deg=[30, 0, 0, 0, 0, 0], duration_s=1.5)
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3")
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


@pytest.mark.smoke("link loss: the servo killed mid-run, reconnect, reset")
def test_servo_killed_mid_run_faults_then_reconnects_and_resets(tb: Testbed) -> None:
    run_id = tb.call("movej", joints_deg=[40, 0, 0, 0, 0, 0], duration_s=4.0)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3")
    tb.kill_sim()
    st = tb.wait_state("FAULT", timeout=10)
    assert st["fault"]["code"] == "LINK_LOST" and "lost the link" in st["fault"]["message"]
    assert wait_run_outcome(tb, run_id)["outcome"] == "fault"
    st = tb.wait_until(lambda s: not s["link"]["connected"], what="link down")
    r = tb.request("reset")
    assert r["error"]["code"] == "NOT_CONNECTED"
    # the servo comes back (a fresh process, a fresh pty behind the same link name)
    tb.start_sim()
    st = tb.wait_until(lambda s: s["link"]["connected"] and s["cause"] != "LINK_LOST", timeout=15,
                       what="link back (the cause follows the link's flag by an event)")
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
    tb.call("movej", joints_deg=[10, 0, 0, 0, 0, 0], duration_s=0.5)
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


@pytest.mark.smoke("estop: the brake, latched until reset")
def test_estop_brakes_the_arm_and_latches_until_reset(tb: Testbed) -> None:
    run_id = tb.call("movej", joints_deg=[30, 0, 0, 0, 0, 0], duration_s=1.5)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3 s")
    tb.call("estop")
    st = tb.wait_until(lambda s: "ESTOPPED" in s["link"]["servo_status_flags"], what="ESTOPPED",
                       stop_on_fault=False)  # the estop's own fault may show before the flag
    assert st["state"] == "FAULT" and st["cause"] == "ESTOP", st
    assert wait_run_outcome(tb, run_id)["outcome"] == "fault"
    time.sleep(0.5)  # braked to rest: the servo no longer moves
    q1 = tb.status()["joints_deg"]
    time.sleep(0.3)
    assert tb.status()["joints_deg"] == pytest.approx(q1, abs=1e-3)
    assert 0 < q1[0] < 30
    assert tb.request("movej", joints_deg=[0] * 6, duration_s=3.0)["error"]["code"] == "BAD_STATE"
    tb.call("reset")
    st = tb.wait_state("IDLE", timeout=15)
    assert st["joints_deg"][0] == pytest.approx(q1[0], abs=0.01)  # held where it stopped


@pytest.mark.smoke("the paper's Case A through rakcd + sim-puma within its bounds; jobs survive a restart")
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
    meta = wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "completed" and meta["cycles"] == 1500
    assert meta["job_id"] == res["job_id"] and meta["kind"] == "job"
    assert meta["err_cmd_mm_max"] <= 1.5
    cols, rows = telemetry(tb, run_id)
    assert len(rows) == 1500
    # final tracking errors within the offline bounds: max |e| <= 1.5 mm per axis
    for k in range(1, 5):
        i = cols.index(f"err_cmd_{k}")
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


@pytest.mark.smoke("stop's ramp")
def test_stop_mid_run_ramps_down_then_idle(tb_case_a: Testbed) -> None:
    tb = tb_case_a
    job_id = tb.upload_file(CASE_A)["result"]["job_id"]
    run_id = tb.call("start", job_id=job_id)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3 s")
    assert tb.call("stop")["state"] == "STOPPING"
    st = tb.wait_state("IDLE", timeout=10)
    assert st["cause"] == "STOPPED"
    meta = wait_run_outcome(tb, run_id)
    assert meta["outcome"] == "stopped" and meta["t_reached"] < 3.0
    cols, rows = telemetry(tb, run_id)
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


@pytest.mark.smoke("SIGTERM mid-run: a smooth stop")
def test_sigterm_mid_run_stops_smoothly_and_exits_zero(tb_case_a: Testbed) -> None:
    tb = tb_case_a
    job_id = tb.upload_file(CASE_A)["result"]["job_id"]
    run_id = tb.call("start", job_id=job_id)["run_id"]
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3")
    t0 = time.monotonic()
    code = tb.stop_rakcd(signal.SIGTERM, timeout=10)
    elapsed = time.monotonic() - t0
    assert code == 0
    assert elapsed < 5.0
    meta = run_meta(tb, run_id)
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
    # a part of the run is enough: the names come from the job, the log line from its start
    tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.1, what="t > 0.1 s")
    tb.call("stop")
    tb.wait_state("IDLE", "FAULT", timeout=30)
    wait_run_outcome(tb, run_id)
    res = tb.call("telemetry", run_id=run_id, offset=0, limit=5)
    assert res["row_names"] == ["x", "y", "z", "h"] and res["row_units"] == ["m", "m", "m", "m"]
    # the default loop_backend is compiled: the log names the C kernels, never the numpy fallback
    log = tb.rakcd_log()
    assert "controller: compiled fast path (C kernels)" in log
    assert "controller: numpy reference path" not in log


def test_an_acceleration_the_servo_cannot_follow_is_bounded_and_the_tracking_limit_decides(tb_case_a: Testbed) -> None:
    """A 0.2 deg, 6 ms half-period square wave on joint 1 (its X_d asks up to 20,675 deg/s^2 of a
    servo that allows 1000): the set-points are bounded within the servo's acceleration limit
    (docs/decisions/0015), so the upload check judges what the arm will be told by its tracking
    error: accepted at the default limit (5 deg), naming the error; refused by its tracking
    error below it; and run, no set-point step beyond the limit."""
    segs = "\n".join(f"  - {{type: cycloidal, rows: [theta1], by: [{0.2 if k % 2 == 0 else -0.2}], "
                     f"duration_s: 0.006, start_s: {0.006 * k:.3f}}}" for k in range(20))
    job = ("name: square wave\nrobot: puma562_extra_link\nstart_deg: [-45, -20, -5, 0, 50]\n"
           f"tasks: [{{type: joint, joint: 1}}]\ntrajectory:\n{segs}\n")
    r = tb_case_a.request("upload", name="square.yaml", format="yaml", content=job)
    assert r["ok"], r
    err_deg = math.degrees(r["result"]["summary"]["max_abs_error"][0])
    assert 0.2 < err_deg < 0.5, r        # the arm cannot follow the wave: about its amplitude
    tight = job.replace("tasks:", "limits: {max_error_deg: 0.1}\ntasks:")
    refused = tb_case_a.request("upload", name="square-tight.yaml", format="yaml", content=tight)
    assert refused["ok"] is False and refused["error"]["code"] == "REJECTED", refused
    msg = refused["error"]["message"]
    assert "tracking error of theta1" in msg and "limit 0.1 deg" in msg, refused
    run_id = tb_case_a.call("start", job_id=r["result"]["job_id"])["run_id"]
    tb_case_a.wait_state("IDLE", "FAULT", timeout=30)
    assert wait_run_outcome(tb_case_a, run_id)["outcome"] == "completed"
    cols, rows = telemetry(tb_case_a, run_id)
    q1 = [row[cols.index("q_cmd_1")] for row in rows]
    acc = max(abs(c - 2 * b + a) for a, b, c in zip(q1, q1[1:], q1[2:])) / 0.002 ** 2
    assert math.degrees(acc) <= 1000.0 * 0.9 * 1.01, math.degrees(acc)   # ACCEL_SHARE of the limit
    # 2 deg in 0.1 s: 40 deg/s is fine, 1257 deg/s^2 is not
    r = tb_case_a.request("movej", joints_deg=[-43, -20, -5, 0, 50, 0], duration_s=0.1)
    assert r["error"]["code"] == "REJECTED" and "deg/s^2" in r["error"]["message"], r
