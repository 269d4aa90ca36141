"""MCAP telemetry through the real path: rakcd + sim-puma on a pty (rakcd.testing.testbed) run
the paper's Example 1 Case A; the file the service wrote holds one channel per kind with a JSON
schema, one message per cycle on each (= the run record's cycles and the CSV's rows), absolute
nanosecond timestamps within the wall-clock window of the run and never decreasing, the posture
rows named with their units, and the run's start and end on the events channel; ``rakc
telemetry RUN --mcap`` exports the same messages; a daemon without the mcap package records CSV
and logs why, once. The channel layout and the events without a daemon: tests/unit/test_mcap.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("mcap", reason="needs the 'mcap' extra: pip install 'rakcd[mcap]'")
from mcap.reader import make_reader  # noqa: E402

from rakcd.testing.testbed import Testbed  # noqa: E402
from support.mcapread import DATA_TOPICS, FRAME_TOPICS, read_mcap  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
CASE_A_START = "--start-deg=-45,-20,-5,0,50,0"
def test_a_daemon_run_is_an_mcap_file_the_mcap_reader_opens(tmp_path: Path) -> None:
    with Testbed(sim_args=[CASE_A_START], base_dir=tmp_path) as tb:
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        if tb.status()["state"] == "FAULT":
            # this shared VM's host stalls now and then trip the servo's 20 ms watchdog (README,
            # known limits; the defaults stay): the file is what is tested here
            tb.call("reset")
            tb.wait_state("IDLE", timeout=30)
        before = time.time_ns()
        run_id = tb.call("start", job_id=job_id)["run_id"]
        st = tb.wait_state("IDLE", "FAULT", timeout=60)
        after = time.time_ns()
        deadline = time.monotonic() + 10
        while True:
            meta = json.loads((Path(tb.state_dir) / "runs" / run_id / "meta.json").read_text())
            if meta["outcome"] != "running" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        # completed; or, when a host stall trips the servo's watchdog mid-run, a fault: the file
        # must hold every cycle either way, and say how the run ended
        assert meta["outcome"] in ("completed", "fault"), (st, meta)
        done = meta["outcome"] == "completed"
        path = Path(tb.state_dir) / "runs" / run_id / "telemetry.mcap"
        msgs, schemas, counts = read_mcap(path)
        csv_rows = (Path(tb.state_dir) / "runs" / run_id / "telemetry.csv").read_text() \
            .splitlines()
        cycles = meta["cycles"]
        assert cycles == len(csv_rows) - 1 and (cycles == 1500 or not done)
        assert set(msgs) == DATA_TOPICS | FRAME_TOPICS | {"/rakcd/events"}
        for topic in DATA_TOPICS:
            assert counts[topic] == len(msgs[topic]) == cycles, topic
            times = [t for t, _ in msgs[topic]]
            assert all(b >= a for a, b in zip(times, times[1:])), topic
            assert before <= times[0] and times[-1] <= after, (topic, before, times[0], after)
            assert [m["cycle"] for _, m in msgs[topic]] == \
                [int(r.split(",")[1]) for r in csv_rows[1:]]
        span = (msgs["/rakcd/setpoint"][-1][0] - msgs["/rakcd/setpoint"][0][0]) / 1e9
        assert span == pytest.approx(float(csv_rows[-1].split(",")[0])
                                     - float(csv_rows[1].split(",")[0]), abs=1e-6)
        # the set-points are the CSV's, the posture rows named with units
        head = csv_rows[0].split(",")
        q1 = head.index("q_cmd_1")
        assert [m["q_cmd_rad"]["j1"] for _, m in msgs["/rakcd/setpoint"]] == \
            pytest.approx([float(r.split(",")[q1]) for r in csv_rows[1:]], rel=1e-9)
        assert list(schemas["/rakcd/posture"]["properties"]["err_cmd"]["properties"]) == \
            ["x_m", "y_m", "z_m", "h_m"]
        e_max = max(abs(m["err_cmd"]["x_m"]) for _, m in msgs["/rakcd/posture"])
        assert 0 < e_max and (e_max <= 1.5e-3 or not done)
        events = sorted(msgs["/rakcd/events"], key=lambda x: x[0])
        texts = [m["message"] for _, m in events]
        assert "started" in texts[0] and f"ended: {meta['outcome']}, {cycles} cycles" in texts[-1]
        assert "state MOVING (JOB_STARTED)" in texts, texts
        # the start instant is the loop's (its MOVING event), not the service's earlier stamp
        with open(path, "rb") as f:
            md = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        assert md["rakcd.time"]["start_source"] == "loop MOVING event"
        moving = next(t for t, m in events if m["message"] == "state MOVING (JOB_STARTED)")
        assert int(md["rakcd.time"]["start_unix_ns"]) == moving >= meta["started_unix_ns"]
        assert md["rakcd.core.motion.runs"]["run_id"] == run_id
        if done:   # (the loop ends the run before it reports IDLE: the end is the record's)
            assert {m["level"] for _, m in events} == {2}, events      # INFO: nothing failed
        else:   # the fault, with its message, at ERROR (the loop ends the run, then faults)
            assert events[-1][1]["level"] == 4 and meta["detail"] in texts[-1], texts
        assert all(before <= t <= after for t, _ in events)
        assert events[-1][0] >= msgs["/rakcd/setpoint"][-1][0]          # the end comes last
        _check_export(tb, tmp_path / "export.mcap", run_id, msgs, moving - meta["started_unix_ns"])


def _check_export(tb: Testbed, out: Path, run_id: str, msgs: dict, lead: int) -> None:
    """``rakc telemetry RUN --mcap FILE``: the same rows exported from the CSV; ``lead`` is how
    long after the record's 'started' the loop's MOVING came (ns)."""
    cycles = len(msgs["/rakcd/setpoint"])
    env = {k: v for k, v in os.environ.items() if k != "RAKCD_SOCKET"}
    r = subprocess.run([str(Path(sys.executable).parent / "rakc"), "--socket", tb.socket,
                        "telemetry", run_id, "--mcap", str(out)], capture_output=True,
                       text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert f"{cycles} rows" in r.stdout
    xmsgs, _, xcounts = read_mcap(out)
    assert {t: xcounts[t] for t in DATA_TOPICS} == {t: cycles for t in DATA_TOPICS}
    assert xcounts["/rakcd/events"] == 2   # an export knows the record: start and end
    assert [m for _, m in xmsgs["/rakcd/setpoint"]] == [m for _, m in msgs["/rakcd/setpoint"]]
    # whole seconds from the record's 'started' for an export; the live file starts at the
    # loop's MOVING, which comes after 'started' by the start's preparation (any length)
    shift = msgs["/rakcd/timing"][0][0] - xmsgs["/rakcd/timing"][0][0]
    assert lead <= shift < lead + 1_000_000_000, (shift, lead)


@pytest.mark.full_only("make test checks the same without a daemon (tests/unit/test_mcap.py::"
                        "test_without_the_mcap_package_runs_are_csv_only_and_the_log_says_so_once)")
def test_without_mcap_a_daemon_records_csv_and_says_once_why(tmp_path: Path) -> None:
    block = tmp_path / "block" / "mcap"
    block.mkdir(parents=True)
    (block / "__init__.py").write_text("raise ImportError('No module named mcap (test)')\n")
    env = {"PYTHONPATH": os.pathsep.join([str(block.parent), str(REPO)])}
    with Testbed(sim_args=["--start-deg=10,-20,30,5,-5,15"], base_dir=tmp_path,
                 rakcd_env=env) as tb:
        runs = []
        for target in (12.0, 10.0):
            if tb.status()["state"] == "FAULT":   # a host stall (README, known limits)
                tb.call("reset")
                tb.wait_state("IDLE", timeout=30)
            runs.append(tb.call("movej", joints_deg=[target, -20, 30, 5, -5, 15],
                                duration_s=0.5)["run_id"])
            tb.wait_state("IDLE", "FAULT", timeout=30)
        assert tb.stop_rakcd() == 0
        for run_id in runs:
            d = Path(tb.state_dir) / "runs" / run_id
            meta = json.loads((d / "meta.json").read_text())
            assert meta["cycles"] > 0
            assert len((d / "telemetry.csv").read_text().splitlines()) == meta["cycles"] + 1
            assert not (d / "telemetry.mcap").exists()
        why = [x for x in tb.rakcd_log().splitlines() if "no telemetry.mcap" in x]
        assert len(why) == 1 and "WARNING" in why[0] and "rakcd[mcap]" in why[0], why
