"""Process faults through real processes: sim-puma killed and restarted; rakcd SIGTERM, SIGKILL
and restart; a stuck joint. rakcd.testing.testbed runs sim-puma on a pty and rakcd on it.

What is checked after each: the state and its cause, the run records and telemetry on disk,
the jobs still stored, and from sim-puma's ``--record`` that the arm was not moved while
nobody commanded it (every set-point it accepted after a restart is the position it was
holding, until the next command) and that its own watchdog stopped it meanwhile.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import pytest

from support.daemonruns import run_meta as _meta, wait_run_outcome as _wait_outcome
from support.recordchecks import frames_too_close, match_setpoints, read_lines, read_record, sequence_faults
from protocol import FaultCode, Status
from rakcd.testing.testbed import Testbed

REPO = Path(__file__).resolve().parents[2]
CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
CASE_A_START = "--start-deg=-45,-20,-5,0,50,0"
CHUNK = 100  # telemetry_chunk_rows for these benches (the default is 250)
TOL = 1.5e-6  # rad: the wire carries 1 urad


def _rows_on_disk(tb: Testbed, run_id: str) -> tuple[list[str], list[list[str]], str]:
    text = (Path(tb.state_dir) / "runs" / run_id / "telemetry.csv").read_text()
    lines = text.split("\n")
    cols = lines[0].split(",")
    return cols, [ln.split(",") for ln in lines[1:-1]], lines[-1]


def _split_lifetimes(rx: list[dict]) -> list[list[dict]]:
    """rx lines split where the controller's SETPOINT cycle counter restarted (a new rakcd)."""
    out: list[list[dict]] = [[]]
    for r in rx:
        if out[-1] and r["cycle"] <= out[-1][-1]["cycle"]:
            out.append([])
        out[-1].append(r)
    return out


def _deg_to_rad(v: list[float]) -> list[float]:
    return [math.radians(x) for x in v]


def _same(q: list[float], h: list[float], tol: float = TOL) -> bool:
    return max(abs(a - b) for a, b in zip(q, h)) <= tol


# ----------------------------------------------------------------------------- rakcd killed


def _loop_exited(pid: int, timeout: float) -> bool:
    """Whether process ``pid`` ended (gone or a zombie) within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] == "Z":
                return True
        except (OSError, IndexError):
            return True
        time.sleep(0.02)
    return False


@pytest.mark.full_only("open: on this VM the teardown of a SIGKILLed service (its gate and checker "
                       "processes exiting with it) now and then stalls FEEDBACK for 20 ms, and the loop "
                       "then HOLDs at speed (FEEDBACK_TIMEOUT, the servo brakes) instead of ramping: "
                       "5 of 8 CI runs on 2026-12-25; make test covers the loop's own stop and the "
                       "goodbye through SIGTERM (test_sigterm_idle_and_mid_motion_close_the_session_"
                       "without_a_servo_fault, test_daemon_motion's SIGTERM mid-run)")
def test_rakcd_sigkill_mid_run_then_restart(tmp_path: Path) -> None:
    """SIGKILL of rakcd's service process mid-run: the real-time loop stops the motion smoothly
    (the stop ramp), holds, exits; a restart resumes service without a jump."""
    rec = tmp_path / "record.jsonl"
    with Testbed(sim_args=[CASE_A_START, "--record", str(rec)], base_dir=tmp_path) as tb:
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        run_id = tb.call("start", job_id=job_id)["run_id"]
        st = tb.wait_until(lambda s: s["run"] is not None and s["run"]["cycles"] > 330,
                           what="a few drains")
        seen, loop_pid = st["run"]["cycles"], st["loop"]["loop_pid"]
        assert tb.stop_rakcd(sig=signal.SIGKILL) == -signal.SIGKILL
        assert _loop_exited(loop_pid, 5.0), "the loop outlived its service by more than 5 s"
        time.sleep(0.5)  # nobody streams: the loop left the servo disabled (arm at rest)
        # telemetry on disk: every row complete, cycles consecutive
        cols, rows, tail = _rows_on_disk(tb, run_id)
        assert tail == ""  # no torn line
        assert len(rows) >= seen - 2 * CHUNK, (len(rows), seen)
        assert all(len(r) == len(cols) for r in rows)
        ci = cols.index("cycle")
        cyc = [int(r[ci]) for r in rows]
        assert cyc == list(range(cyc[0], cyc[0] + len(cyc)))
        # restart: the job is still there, the run is marked interrupted with its rows
        tb.start_rakcd(wait_state=None)
        st = tb.wait_state("IDLE", "FAULT", timeout=20)
        assert st["state"] == "IDLE", st
        assert job_id in [j["job_id"] for j in tb.call("list")["jobs"]]
        runs = {r["run_id"]: r for r in tb.call("runs")["runs"]}
        assert runs[run_id]["outcome"] == "interrupted" and runs[run_id]["cycles"] == len(rows)
        assert st["run"] is None
        held = st["joints_deg"]
        time.sleep(0.6)
        st2 = tb.status()
        assert st2["state"] == "IDLE" and st2["run"] is None
        for a, b in zip(st2["joints_deg"], held):
            assert a == pytest.approx(b, abs=1e-3)  # not moved until commanded
        tb.call("movej", joints_deg=[-40, -20, -5, 0, 50, 0], duration_s=0.75)
        st = tb.wait_state("IDLE", "FAULT", timeout=15)
        assert st["state"] == "IDLE" and st["joints_deg"][0] == pytest.approx(-40, abs=0.05)
        tb.kill_sim(signal.SIGTERM)
        rx, tx = read_record(rec)
        log_tail = tb.rakcd_log()[-4000:]
    first, second = _split_lifetimes(rx)
    # what the first loop sent and the servo applied, against the telemetry on disk
    q_rows = [tuple(float(r[cols.index(f"q_cmd_{j}")]) for j in range(1, 7)) for r in rows]
    m = match_setpoints(first, [q_rows])
    assert m["offsets"][0] is not None
    sf = sequence_faults([r["cycle"] for r in first])
    assert sf == {"setpoints": len(first), "lost": 0, "duplicated": 0, "reordered": 0}
    # set-points after the last row on disk: the loop's smooth stop after its service died
    # (stop_time_s = 0.5 s = 250 periods) and what the ring held at the kill
    assert len(m["unmatched"]) <= 250 + 2 * CHUNK
    assert all(c > m["offsets"][0] + len(rows) - 1 for c in m["unmatched"])
    steps = [max(abs(a - b) for a, b in zip(r["q"], p["q"])) for p, r in zip(first, first[1:])]
    k_kill = m["offsets"][0] + len(rows) - 1 - first[0]["cycle"]  # index of the last row on disk
    # no jump: the change of step per period (joint acceleration x T^2) after the kill stays
    # within twice the trajectory's own before it, and within PUMA 560 limits (1000 deg/s^2)
    acc = [abs(b - a) for a, b in zip(steps, steps[1:])]
    acc_before, acc_after = max(acc[:k_kill]), max(acc[k_kill:])
    assert acc_after <= max(2 * acc_before, math.radians(1000) * 0.002 ** 2) + TOL, \
        (acc_after, acc_before)
    # at rest when it stopped streaming: the ramp ends at 0; a braking tail (a controlled stop)
    # ends with a step of at most its deceleration per period (0.9 qdd_max T^2, ~3e-5 rad here)
    assert steps[-1] < 5e-5, (steps[-12:], first[-3:], log_tail)
    # the loop closed the session (PROTOCOL.md 6.6): the first FEEDBACK to the new daemon shows
    # the servo disabled with no fault (no COMM_TIMEOUT: a disabled servo runs no watchdog)
    t_end = first[-1]["t"]
    after = [t for t in tx if t["t"] > t_end + 0.3]
    assert after and after[0]["fault"] == FaultCode.NONE, after[:1]
    assert not after[0]["status"] & Status.ENABLED
    assert not [f for f in read_lines(rec, "fault") if f["code"] == FaultCode.COMM_TIMEOUT]
    # the new daemon held the arm where the old loop had stopped it until the movej: no jump
    hold = after[0]["q"]
    assert _same(first[-1]["q"], hold, 2e-4)
    moved = next(i for i, r in enumerate(second) if not _same(r["q"], hold, 2e-5))
    assert moved > 120  # ~0.6 s of set-points at the hold position came first
    assert all(_same(r["q"], hold, 2e-5) for r in second[:moved])
    print(f"[reliability] SIGKILL of the service: {seen} rows seen, {len(rows)} on disk; "
          f"{len(m['unmatched'])} set-points of the loop's smooth stop after it; servo "
          f"disabled at rest, no fault; {moved} set-points at the hold after restart before the movej")


def test_rakcd_sigterm_mid_run_then_restart(tmp_path: Path) -> None:
    rec = tmp_path / "record.jsonl"
    with Testbed(sim_args=[CASE_A_START, "--record", str(rec)], base_dir=tmp_path) as tb:
        job_id = tb.upload_file(CASE_A)["result"]["job_id"]
        run_id = tb.call("start", job_id=job_id)["run_id"]
        tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 1.0, what="t > 1 s")
        assert tb.stop_rakcd(sig=signal.SIGTERM) == 0
        meta = _meta(tb, run_id)
        assert meta["outcome"] == "stopped"
        cols, rows, tail = _rows_on_disk(tb, run_id)
        assert tail == "" and len(rows) == meta["cycles"]  # every row flushed
        ri = cols.index("rate")
        assert float(rows[-1][ri]) == pytest.approx(0.0, abs=1e-9)  # ramped to rest
        tb.start_rakcd()
        st = tb.status()
        assert st["state"] == "IDLE" and st["run"] is None
        assert job_id in [j["job_id"] for j in tb.call("list")["jobs"]]
        time.sleep(0.8)
        # after the restart the stored job runs again from where the arm is (checked there)
        run2 = tb.call("start", job_id=job_id)["run_id"]
        tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3 s")
        tb.call("stop")
        st = tb.wait_state("IDLE", timeout=15)
        assert st["cause"] == "STOPPED" and _wait_outcome(tb, run2)["outcome"] == "stopped"
        tb.kill_sim(signal.SIGTERM)
        rx, tx = read_record(rec)
    first, second = _split_lifetimes(rx)
    q_rows = [tuple(float(r[cols.index(f"q_cmd_{j}")]) for j in range(1, 7)) for r in rows]
    m = match_setpoints(first, [q_rows])
    assert m["unmatched"] == [], m["unmatched"][:5]
    # the old daemon closed the session: the first FEEDBACK to the new one shows the drives
    # disabled and no fault
    t_exit = first[-1]["t"]
    after = [t for t in tx if t["t"] > t_exit + 0.5]
    assert after and after[0]["fault"] == FaultCode.NONE, after[:1]
    assert not after[0]["status"] & Status.ENABLED
    hold = second[0]["q"]
    assert _same(hold, list(q_rows[-1]), 2e-4)  # the new daemon holds where the old one stopped
    n_still = next((i for i, r in enumerate(second) if not _same(r["q"], hold, 2e-5)), len(second))
    assert n_still > 300  # ~0.8 s and more at rest before anything was commanded
    print(f"[reliability] SIGTERM: outcome stopped, {len(rows)} rows == cycles, "
          f"{n_still} set-points at the hold after restart")


def _sessions(frames: list[dict]) -> list[list[dict]]:
    """Controller frames (rx + cmd lines) split at each HELLO: one list per session."""
    out: list[list[dict]] = []
    for f in frames:
        if f.get("type") == "HELLO" or not out:
            out.append([])
        out[-1].append(f)
    return out


@pytest.mark.smoke("rakcd stopped by SIGTERM idle and mid-motion: the servo left disabled, no fault")
def test_sigterm_idle_and_mid_motion_close_the_session_without_a_servo_fault(tmp_path: Path) -> None:
    """PROTOCOL.md 6.6: at shutdown the daemon sends HOLD, RESET once the servo holds at rest,
    and nothing after the FEEDBACK that shows it disabled; the servo records no COMM_TIMEOUT, and
    no two frames of any session are stamped less than half a period apart (6.1)."""
    rec = tmp_path / "record.jsonl"
    with Testbed(sim_args=["--record", str(rec)], base_dir=tmp_path) as tb:
        time.sleep(0.3)                                            # idle, streaming the hold
        assert tb.stop_rakcd(sig=signal.SIGTERM) == 0
        time.sleep(0.1)                                            # 5 x the servo's watchdog
        tb.start_rakcd()
        run_id = tb.call("movej", joints_deg=[30, 0, 40, 0, 0, 0], duration_s=2.0)["run_id"]
        tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.6, what="t > 0.6 s")
        assert tb.stop_rakcd(sig=signal.SIGTERM) == 0
        time.sleep(0.1)
        assert _meta(tb, run_id)["outcome"] == "stopped"
        closed = [ln for ln in tb.rakcd_log().splitlines() if "session closed" in ln]
        tb.kill_sim(signal.SIGTERM)
        frames = read_lines(rec, "rx", "cmd")
        faults = read_lines(rec, "fault")
        _, tx = read_record(rec)
    assert [f for f in faults if f["code"] == FaultCode.COMM_TIMEOUT] == [], faults
    sessions = _sessions(frames)
    assert len(sessions) == 2, [len(x) for x in sessions]
    for frames_of in sessions:
        kinds = [f["type"] for f in frames_of]
        assert kinds[-1] == "RESET", (kinds[-5:], closed)         # the disable is the last frame
        assert "HOLD" in kinds[-40:], kinds[-40:]                  # after a HOLD (at rest)
        assert frames_too_close(frames_of, 2000) == []
        last = frames_of[-1]
        answer = [t for t in tx if t["reply_to"] == last["seq"] and t["t"] >= last["t"]]
        assert answer and not answer[0]["status"] & (Status.ENABLED | Status.BRAKING), answer[:1]
        assert answer[0]["fault"] == FaultCode.NONE
    print(f"[reliability] SIGTERM idle and mid-motion: {len(frames)} controller frames, "
          f"last of each session RESET, no COMM_TIMEOUT, no two frames in one period")


# ----------------------------------------------------------------------------- sim-puma killed


def test_servo_crash_and_restart_arm_not_moved_until_reset(tmp_path: Path) -> None:
    rec1, rec2 = tmp_path / "record1.jsonl", tmp_path / "record2.jsonl"
    with Testbed(sim_args=["--record", str(rec1)], base_dir=tmp_path) as tb:
        run_id = tb.call("movej", joints_deg=[0, 0, 50, 0, 0, 0], duration_s=1.5)["run_id"]
        tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.4, what="t > 0.4 s")
        tb.kill_sim(signal.SIGKILL)
        st = tb.wait_state("FAULT", timeout=10)
        assert st["fault"]["code"] == "LINK_LOST"
        assert _wait_outcome(tb, run_id)["outcome"] == "fault"
        where = st["joints_deg"]
        # a new servo process comes up where the arm is (a real arm does not move when its
        # controller restarts)
        start = "--start-deg=" + ",".join(f"{x:.4f}" for x in where)
        # miss limit 50 for the restarted servo only: it must not latch COMM_TIMEOUT from a host
        # stall before the test checks that it was not moved (the default is held elsewhere)
        tb.start_sim(extra_args=[start, "--record", str(rec2), "--miss-limit=50"])
        st = tb.wait_until(lambda s: s["link"]["connected"] and s["cause"] != "LINK_LOST", timeout=15,
                           what="link back (the cause follows the link's flag by an event)")
        assert st["state"] == "FAULT" and st["cause"] == "RECONNECTED"
        time.sleep(0.5)
        assert tb.status()["state"] == "FAULT"
        tb.call("reset")
        st = tb.wait_state("IDLE", timeout=15)
        hold = _deg_to_rad(st["commanded_deg"])
        time.sleep(0.3)
        tb.call("movej", joints_deg=[0, 0, 10, 0, 0, 0], duration_s=0.75)
        st = tb.wait_state("IDLE", "FAULT", timeout=15)
        assert st["state"] == "IDLE" and st["joints_deg"][2] == pytest.approx(10, abs=0.05)
        tb.kill_sim(signal.SIGTERM)
        rx2, tx2 = read_record(rec2)
    # nothing was accepted before the reset: the first set-point is the hold position
    assert rx2 and _same(rx2[0]["q"], hold)
    assert all(t["status"] & Status.ENABLED == 0 for t in tx2[:5])
    n_still = next(i for i, r in enumerate(rx2) if not _same(r["q"], hold))
    assert n_still > 100
    assert sequence_faults([r["cycle"] for r in rx2])["lost"] == 0


# ----------------------------------------------------------------------------- stuck joint


def test_stuck_joint_is_detected_named_and_streaming_stops(tmp_path: Path) -> None:
    rec = tmp_path / "record.jsonl"
    with Testbed(sim_args=["--stuck-joint", "4", "--record", str(rec)], base_dir=tmp_path) as tb:
        run_id = tb.call("movej", joints_deg=[0, 0, 0, 30, 20, 0], duration_s=2.0)["run_id"]
        st = tb.wait_state("FAULT", timeout=10)
        assert st["fault"]["code"] == "FOLLOWING_ERROR" and st["fault"]["joint"] == 4
        assert st["fault"]["message"].startswith("following error on joint 4: ")
        assert "deg > 2 deg" in st["fault"]["message"]  # rakcd's default limit
        meta = _wait_outcome(tb, run_id)
        assert meta["outcome"] == "fault" and "joint 4" in meta["detail"]
        n_fault = len(read_record(rec)[0]) if rec.exists() else 0
        time.sleep(0.5)
        tb.kill_sim(signal.SIGTERM)
        rx, tx = read_record(rec)
    # joint 4 never moved; the others followed until the fault; then streaming stopped
    assert all(abs(t["q"][3]) < 1e-3 for t in tx)
    # the record is written every 50 ms and the servo may be descheduled a while: allow
    # ~0.25 s of lag; had streaming gone on, the 0.5 s wait would add ~250 more
    assert len(rx) <= n_fault + 120
    assert st["joints_deg"][3] == pytest.approx(0.0, abs=0.01)
