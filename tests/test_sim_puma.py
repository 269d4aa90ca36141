"""sim-puma through the real path: a real sim-puma process on a kernel pty (or a socat pair),
this test process as the controller with pyserial, speaking the protocol.

Timing is never asserted tightly (a shared 2-core VM): windows are generous, and where a
host stall could change an outcome the miss limit is raised so that only the behaviour under
test decides.
"""

from __future__ import annotations

import json
import math
from collections import Counter
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ptyutil import REPO, SIM_PUMA_CMD, ProtoClient, SimPuma, SimPumaError, socat_pair
from protocol import (
    PROTOCOL_VERSION,
    Decoder,
    Estop,
    Fault,
    FaultCode,
    Feedback,
    Heartbeat,
    Hold,
    Reset,
    Setpoint,
    Status,
    encode_frame,
)
from sim_puma.config import QD_MAX_DEG, Q_LIMITS_DEG
from sim_puma.faults import FaultConfig, FaultInjector

T = 0.002
DEG = math.pi / 180.0
ROBUST = ("--miss-limit", "250")  # 0.5 s: a host stall of the test process cannot time it out


def cycloid(amp: float, dur: float, t: float) -> float:
    """Cycloidal move of ``amp`` (rad) over ``dur`` (s), value at ``t``."""
    t = min(max(t, 0.0), dur)
    return amp * (t / dur - math.sin(2 * math.pi * t / dur) / (2 * math.pi))


def stream(c: ProtoClient, qs: list[tuple[float, ...]], first_cycle: int = 1) -> list[Feedback]:
    """Send ``qs`` as SETPOINTs on a 2 ms grid of absolute deadlines (reading replies in
    between); return the FEEDBACKs received, in order, after a final drain."""
    t0 = time.monotonic()
    for k, q in enumerate(qs):
        c.send(Setpoint(c.next_seq(), c.stamp(), first_cycle + k, tuple(q)))
        deadline = t0 + (k + 1) * T
        while (left := deadline - time.monotonic()) > 0:
            c.poll(left)
    got = c.drain(0.15)
    c.inbox = [m for m in got if not isinstance(m, Feedback)]  # FAULTs stay for the caller
    return [m for m in got if isinstance(m, Feedback)]


def heartbeats(c: ProtoClient, n: int, every: float = T, linger: float = 0.3) -> list[tuple[float, object]]:
    """Send ``n`` HEARTBEATs ``every`` s apart; return (arrival time, message) of all replies
    (the last ones read for ``linger`` s after the last heartbeat)."""
    got: list[tuple[float, object]] = []
    t0 = time.monotonic()
    for k in range(n):
        c.send(Heartbeat(c.next_seq(), c.stamp()))
        deadline = t0 + (k + 1) * every
        while (left := deadline - time.monotonic()) > 0:
            for m in c.poll(left):
                got.append((time.monotonic(), m))
    end = time.monotonic() + linger
    while (left := end - time.monotonic()) > 0:
        for m in c.poll(min(left, 0.05)):
            got.append((time.monotonic(), m))
    c.inbox.clear()
    return got


def session(c: ProtoClient) -> Feedback:
    """HELLO (accepted) + ENABLE; returns the ENABLE's FEEDBACK."""
    assert c.hello().accepted
    fb = c.enable()
    assert fb.status & Status.ENABLED, fb
    return fb


# --------------------------------------------------------------------------- handshake


@pytest.mark.e2e
def test_ready_lines_and_handshake(tmp_path: Path) -> None:
    with SimPuma(tmp_path, "--start-deg", "10,-20,30,0,5,-90") as sim:
        assert sim.stdout_lines[:2] == [f"sim-puma: serving {sim.link}", "sim-puma: ready"]
        assert os.path.islink(sim.link) and os.readlink(sim.link).startswith("/dev/pts/")
        with ProtoClient(sim.link) as c:
            ack = c.hello()
            assert ack.accepted and ack.error == FaultCode.NONE
            assert (ack.n_joints, ack.period_us, ack.miss_limit) == (6, 2000, 10)
            assert ack.identity.startswith("sim-puma")
            for j, (lo, hi) in enumerate(Q_LIMITS_DEG):
                assert ack.q_min[j] == pytest.approx(lo * DEG, abs=1e-6)
                assert ack.q_max[j] == pytest.approx(hi * DEG, abs=1e-6)
                assert ack.qd_max[j] == pytest.approx(QD_MAX_DEG[j] * DEG, abs=1e-6)
            fb = c.command(Heartbeat)
            assert fb.status & Status.CONFIGURED and not fb.status & Status.ENABLED
            start = (10, -20, 30, 0, 5, -90)
            for j in range(6):
                assert fb.q[j] == pytest.approx(start[j] * DEG, abs=6e-5)  # half an encoder count
            assert (fb.fault, fb.fault_joint, fb.bad_frames) == (FaultCode.NONE, -1, 0)


@pytest.mark.parametrize("kw, code, word", [
    ({"version": PROTOCOL_VERSION + 1}, FaultCode.VERSION_MISMATCH, "version"),
    ({"n_joints": 7}, FaultCode.JOINT_COUNT_MISMATCH, "joints"),
    ({"period_us": 1000}, FaultCode.PERIOD_MISMATCH, "period"),
])
@pytest.mark.e2e
def test_handshake_refusal(tmp_path: Path, kw: dict, code: int, word: str) -> None:
    with SimPuma(tmp_path) as sim, ProtoClient(sim.link) as c:
        ack = c.hello(**kw)
        assert not ack.accepted and ack.error == code
        f = c.recv(Fault)
        assert f.code == code and word in f.detail
        # No session: ENABLE is refused, and a good HELLO still opens one.
        fb = c.enable()
        assert not fb.status & Status.ENABLED
        assert c.recv(Fault).code == FaultCode.NO_HANDSHAKE
        assert c.hello().accepted
        assert c.enable().status & Status.ENABLED


# --------------------------------------------------------------------------- following


@pytest.mark.e2e
def test_follows_a_2ms_stream_and_records_it(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    amp, dur = 90 * DEG, 1.0  # peak 180 deg/s... scaled per joint below
    scale = (0.6, -0.75, 0.75, 1.0, 0.9, 1.0)  # joint 1-3: <= 135 deg/s, 4-6: <= 180 deg/s
    n = int(dur / T) + 50
    qs = [tuple(s * cycloid(amp, dur, (k + 1) * T) for s in scale) for k in range(n)]
    with SimPuma(tmp_path, "--record", str(rec), *ROBUST) as sim:
        with ProtoClient(sim.link) as c:
            session(c)
            fbs = stream(c, qs)
            assert not c.faults(), c.faults()
            final = c.command(Heartbeat)
        assert sim.terminate() == 0
    # One FEEDBACK per SETPOINT, in order, naming the cycle it applied; except that set-points
    # bunched up by a host stall of this process arrive after a gap as a backlog, answered once
    # and acted on by its newest set-point only (PROTOCOL.md 6.4).
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    rx = [x for x in lines if x["dir"] == "rx"]
    tx = [x for x in lines if x["dir"] == "tx"]
    superseded = [x for x in rx if x.get("why") == "superseded"]
    why = Counter(x.get("why") for x in rx)
    assert len(fbs) + len(superseded) == n, (len(fbs), why)
    applied = [fb.applied_cycle for fb in fbs]
    assert applied == sorted(set(applied)) and applied[-1] == n
    assert all(fb.status & Status.ENABLED and fb.fault == FaultCode.NONE for fb in fbs)
    # Following error (measured vs the set-point answered) well below a degree on most
    # cycles of steady streaming: the 10 set-points before it applied in order and read about
    # one period apart (host stalls bunch set-points up: after a backlog the arm catches up
    # with a jump, PROTOCOL.md 6.4, and after a burst read in order it lags the burst).
    ok = [x["applied"] and (i == 0 or 0.001 <= x["t"] - rx[i - 1]["t"] <= 0.003) for i, x in enumerate(rx)]
    steady = {x["cycle"] for i, x in enumerate(rx) if i >= 10 and all(ok[i - 10:i + 1])}
    errs = sorted(max(abs(a - b) for a, b in zip(fb.q, qs[fb.applied_cycle - 1]))
                  for fb in fbs if fb.applied_cycle in steady)
    assert len(errs) > 50 and errs[int(0.9 * len(errs))] < 0.5 * DEG
    # Converged to the end point.
    for j in range(6):
        assert final.q[j] == pytest.approx(scale[j] * amp, abs=0.01 * DEG)
    # The record: every set-point received once, in order, with its angles; every feedback.
    assert [x["cycle"] for x in rx] == list(range(1, n + 1))
    assert all(x["type"] == "SETPOINT" for x in rx)
    read_at = [x["t"] for x in rx]
    for i, x in enumerate(rx):  # each one not applied was followed by a newer one in its drain
        assert x["applied"] or (i + 1 < n and read_at[i + 1] == x["t"]), x
    assert all(x["type"] == "FEEDBACK" for x in tx)
    for x, q in zip(rx, qs):
        assert x["q"] == pytest.approx(list(q), abs=1e-6)
    seqs = [x["seq"] for x in rx]
    assert seqs == sorted(seqs) and len(set(seqs)) == n
    # Feedbacks to the stream: reply_to names each answered set-point's seq once; cycles and
    # seqs rise.
    answered = [x["seq"] for x in rx if x["applied"]]
    tx_stream = [x for x in tx if x["reply_to"] in set(seqs)]
    assert [x["reply_to"] for x in tx_stream] == answered
    assert [x["cycle"] for x in tx_stream] == applied
    assert [x["seq"] for x in tx_stream] == [fb.seq for fb in fbs]
    # Times: rx when the read returned, tx when written; each reply after its set-point.
    for side in (rx, tx):
        ts = [x["t"] for x in side]
        assert ts == sorted(ts)
    rx_t = {x["seq"]: x["t"] for x in rx}
    assert all(x["t"] >= rx_t[x["reply_to"]] for x in tx_stream)


@pytest.mark.e2e
def test_setpoint_velocity_feedforward_is_accepted(tmp_path: Path) -> None:
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        a = 500 * DEG  # accelerate at 500 deg/s^2 to 50 deg/s (the acceleration rule, 6.5)
        for k in range(1, 51):
            t = k * T
            fb = c.setpoint(k, (0.5 * a * t * t,) + (0.0,) * 5, (a * t,) + (0.0,) * 5)
            assert fb.applied_cycle == k and fb.fault == FaultCode.NONE


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("joint, value_deg, code", [
    (1, 44.0, FaultCode.JOINT_LIMIT),      # joint 2 limit is 43 deg
    (4, -100.5, FaultCode.JOINT_LIMIT),    # joint 5 limit is -100 deg
    (2, 1.0, FaultCode.STEP_TOO_LARGE),    # 1 deg in one 2 ms cycle > 180 deg/s * 1.25
])
@pytest.mark.e2e
def test_refuses_implausible_setpoint_with_fault(tmp_path: Path, joint: int, value_deg: float, code: int) -> None:
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        fb0 = session(c)
        q = [0.0] * 6
        q[joint] = value_deg * DEG
        fb = c.setpoint(1, tuple(q))
        f = c.recv(Fault)
        assert (f.code, f.joint) == (code, joint) and f"joint {joint + 1}" in f.detail
        assert fb.status & Status.FAULTED and not fb.status & Status.ENABLED
        assert (fb.fault, fb.fault_joint, fb.applied_cycle) == (code, joint, fb0.applied_cycle)
        time.sleep(0.1)
        fb = c.command(Heartbeat)
        assert max(abs(x) for x in fb.q) < 1e-5  # not followed
        # Latched: ENABLE refused until RESET.
        fb = c.enable()
        assert fb.fault == code and c.recv(Fault).code == FaultCode.LATCHED
        fb = c.command(Reset)
        assert fb.fault == FaultCode.NONE and not fb.status & (Status.FAULTED | Status.ENABLED)
        assert c.enable().status & Status.ENABLED
        assert c.setpoint(2, (0.0,) * 6).applied_cycle == 2


@pytest.mark.e2e
def test_velocity_limit_refused(tmp_path: Path) -> None:
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        fb = c.setpoint(1, (0.0,) * 6, (0.0, 0.0, 0.0, 400 * DEG, 0.0, 0.0))
        assert fb.fault == FaultCode.VELOCITY_LIMIT and fb.fault_joint == 3
        assert c.recv(Fault).code == FaultCode.VELOCITY_LIMIT


@pytest.mark.e2e
def test_setpoint_before_enable_and_before_hello(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    with SimPuma(tmp_path, "--record", str(rec), *ROBUST) as sim:
        with ProtoClient(sim.link) as c:
            fb = c.setpoint(1, (0.01,) + (0.0,) * 5)
            assert c.recv(Fault).code == FaultCode.NO_HANDSHAKE and fb.applied_cycle == 0
            assert c.hello().accepted
            fb = c.setpoint(2, (0.01,) + (0.0,) * 5)
            assert c.recv(Fault).code == FaultCode.NOT_ENABLED and fb.applied_cycle == 0
            session(c)
            assert c.setpoint(3, (0.0004,) + (0.0,) * 5).applied_cycle == 3
            c.setpoint(3, (0.0008,) + (0.0,) * 5)  # duplicate cycle: ignored
            c.setpoint(4, (0.2,) + (0.0,) * 5)  # too large a step: refused
        assert sim.terminate() == 0
    rx = [json.loads(x) for x in rec.read_text().splitlines() if '"rx"' in x]
    assert [(x["cycle"], x["applied"]) for x in rx] == [(1, False), (2, False), (3, True), (3, False), (4, False)]
    assert [x.get("why") for x in rx] == ["no_session", "not_enabled", None, "stale", "refused"]


# --------------------------------------------------------------------------- watchdog


@pytest.mark.e2e
def test_watchdog_faults_after_missed_periods_and_recovers(tmp_path: Path) -> None:
    with SimPuma(tmp_path, "--miss-limit", "25") as sim, ProtoClient(sim.link) as c:
        session(c)
        assert c.setpoint(1, (0.0,) * 6).applied_cycle == 1
        f = c.recv(Fault, timeout=3.0)  # sent unprompted when the watchdog fires
        assert f.code == FaultCode.COMM_TIMEOUT and "25" in f.detail
        fb = c.command(Heartbeat)
        assert fb.status & Status.FAULTED and fb.fault == FaultCode.COMM_TIMEOUT
        assert fb.missed >= 25
        fb = c.command(Reset)
        assert fb.fault == FaultCode.NONE
        assert c.enable().status & Status.ENABLED
        fb = c.setpoint(2, (0.0004,) + (0.0,) * 5)
        assert fb.applied_cycle == 2 and fb.status & Status.ENABLED and fb.fault == FaultCode.NONE


@pytest.mark.e2e
def test_short_gap_holds_and_counts_missed_without_fault(tmp_path: Path) -> None:
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        c.setpoint(1, (0.0004,) + (0.0,) * 5)
        time.sleep(0.05)  # ~25 periods without a set-point, limit 250
        fb = c.command(Heartbeat)
        assert fb.status & Status.HOLDING and fb.status & Status.ENABLED
        assert fb.missed >= 10 and fb.fault == FaultCode.NONE
        assert fb.q[0] == pytest.approx(0.0004, abs=1e-4)  # held the last set-point


@pytest.mark.e2e
def test_hold_then_resume(tmp_path: Path) -> None:
    with SimPuma(tmp_path, "--miss-limit", "25") as sim, ProtoClient(sim.link) as c:
        session(c)
        c.setpoint(1, (0.0004,) + (0.0,) * 5)
        fb = c.command(Hold)
        assert fb.status & Status.HOLDING
        hb = heartbeats(c, 40, linger=0.01)  # 80 ms > the miss limit: heartbeats keep it alive
        fbs = [m for _, m in hb if isinstance(m, Feedback)]
        assert 30 <= len(fbs) <= 40  # heartbeats bunched up by a host stall are answered once
        assert all(m.fault == FaultCode.NONE and m.status & Status.HOLDING for m in fbs)
        fb = c.setpoint(2, (0.0008,) + (0.0,) * 5)
        assert fb.applied_cycle == 2 and not fb.status & Status.HOLDING
        assert fb.status & Status.ENABLED and fb.fault == FaultCode.NONE


@pytest.mark.e2e
def test_estop_brakes_latches_and_resets(tmp_path: Path) -> None:
    qs = [(cycloid(60 * DEG, 0.6, (k + 1) * T),) + (0.0,) * 5 for k in range(150)]
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        stream(c, qs)  # mid-move at the end (peak speed)
        fb = c.command(Estop)
        assert c.recv(Fault).code == FaultCode.ESTOP
        assert fb.status & Status.ESTOPPED and fb.fault == FaultCode.ESTOP
        assert fb.status & Status.IN_MOTION and fb.status & Status.BRAKING
        time.sleep(0.4)
        fb2 = c.command(Heartbeat)
        assert not fb2.status & Status.IN_MOTION
        assert fb2.q[0] >= fb.q[0]  # braked to rest, not snapped back
        c.command(Reset)
        assert c.enable().status & Status.ENABLED


# --------------------------------------------------------------------------- fault flags


@pytest.mark.e2e
def test_drop_rx_drops_the_seeded_fraction_of_frames(tmp_path: Path) -> None:
    n = 200
    expect = FaultInjector(FaultConfig(drop_rx=0.3, seed=5), 0.0)
    answered = n - sum(expect.drop() for _ in range(n))
    with SimPuma(tmp_path, "--drop-rx", "0.3", "--seed", "5") as sim, ProtoClient(sim.link) as c:
        got = heartbeats(c, n)
    fbs = [m for _, m in got if isinstance(m, Feedback)]
    assert len(fbs) == answered and 0.55 * n < answered < 0.85 * n


@pytest.mark.e2e
def test_corrupt_rx_is_counted_in_bad_frames(tmp_path: Path) -> None:
    n = 200
    with SimPuma(tmp_path, "--corrupt-rx", "0.03", "--seed", "2") as sim, ProtoClient(sim.link) as c:
        got = heartbeats(c, n)
    fbs = [m for _, m in got if isinstance(m, Feedback)]
    bad = max(fb.bad_frames for fb in fbs)
    lost = n - len(fbs)
    assert lost > 0 and len(fbs) > n // 4
    # Every lost frame shows up as bad: a flip is caught by the CRC (1 count), a flip that
    # makes a 0x00 splits a frame in two (2), a flipped delimiter merges two frames (1 for 2).
    assert lost / 2 <= bad <= 3 * lost


@pytest.mark.e2e
def test_corrupt_tx_reaches_the_controller_as_bad_frames(tmp_path: Path) -> None:
    n = 200
    with SimPuma(tmp_path, "--corrupt-tx", "0.01", "--seed", "3") as sim, ProtoClient(sim.link) as c:
        got = heartbeats(c, n)
        errors = c.decoder.errors
    fbs = [m for _, m in got if isinstance(m, Feedback)]
    assert errors > 0 and len(fbs) < n and len(fbs) > n // 4
    assert all(fb.bad_frames == 0 for fb in fbs)  # the servo's own input was clean


@pytest.mark.e2e
def test_latency_delays_every_reply(tmp_path: Path) -> None:
    with SimPuma(tmp_path, "--latency-ms", "40") as sim, ProtoClient(sim.link) as c:
        for _ in range(5):
            t0 = time.monotonic()
            c.command(Heartbeat)
            assert time.monotonic() - t0 >= 0.039


@pytest.mark.e2e
def test_stall_stops_answering_for_a_while_then_answers_everything(tmp_path: Path) -> None:
    n = 100  # heartbeats every 10 ms for 1 s; stall 0.3 .. 0.7 s after ready
    with SimPuma(tmp_path, "--stall-at", "0.3", "--stall-for", "0.4") as sim, ProtoClient(sim.link) as c:
        got = heartbeats(c, n, every=0.01)
    fbs = [(t, m) for t, m in got if isinstance(m, Feedback)]
    assert len(fbs) == n  # nothing lost: the backlog is answered after the stall
    times = [t for t, _ in fbs]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert max(gaps) >= 0.25  # heartbeats went out every 10 ms, replies stopped for the stall
    assert [m.seq for _, m in fbs] == sorted(m.seq for _, m in fbs)


@pytest.mark.e2e
def test_exit_after(tmp_path: Path) -> None:
    with SimPuma(tmp_path, "--exit-after", "0.3") as sim:
        assert sim.proc.wait(10) == 0
        assert not os.path.lexists(sim.link)
        assert "exit-after" in sim.stderr()


@pytest.mark.e2e
def test_stuck_joint_stops_moving_without_a_servo_fault(tmp_path: Path) -> None:
    dur = 1.2
    qs = [(cycloid(30 * DEG, dur, (k + 1) * T), -cycloid(30 * DEG, dur, (k + 1) * T)) + (0.0,) * 4
          for k in range(int(dur / T) + 25)]
    with SimPuma(tmp_path, "--stuck-joint", "2", "--stuck-at", "0.3", *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        fbs = stream(c, qs)
        final = c.command(Heartbeat)
    assert final.q[0] == pytest.approx(30 * DEG, abs=0.01 * DEG)  # joint 1 arrived
    assert final.q[1] > -25 * DEG  # joint 2 stopped on the way (-30 commanded)
    late = [fb.q[1] for fb in fbs[len(fbs) // 2:]]
    assert max(late) - min(late) < 1e-9  # not moving at all
    assert all(fb.fault == FaultCode.NONE and fb.status & Status.ENABLED for fb in fbs)


# --------------------------------------------------------------------------- lifecycle


@pytest.mark.e2e
def test_sigterm_while_moving_brakes_flushes_record_and_exits_0(tmp_path: Path) -> None:
    rec = tmp_path / "rec.jsonl"
    qs = [(cycloid(45 * DEG, 0.5, (k + 1) * T),) + (0.0,) * 5 for k in range(120)]
    with SimPuma(tmp_path, "--record", str(rec), *ROBUST) as sim, ProtoClient(sim.link) as c:
        session(c)
        fbs = stream(c, qs)
        assert fbs[-1].status & Status.IN_MOTION
        assert sim.terminate() == 0
        assert "braked" in sim.stderr()
        assert not os.path.lexists(sim.link)
    lines = [json.loads(x) for x in rec.read_text().splitlines()]
    assert [x["cycle"] for x in lines if x["dir"] == "rx"] == list(range(1, 121))
    superseded = sum(x["dir"] == "rx" and not x["applied"] for x in lines)  # in a backlog (host stall)
    assert sum(x["dir"] == "tx" for x in lines) >= 120 - superseded


@pytest.mark.e2e
def test_peer_close_is_not_fatal_and_a_new_hello_opens_a_new_session(tmp_path: Path) -> None:
    with SimPuma(tmp_path) as sim:
        with ProtoClient(sim.link) as c:
            session(c)
            c.setpoint(1, (0.0,) * 6)
        time.sleep(0.3)  # the peer is gone: silence -> COMM_TIMEOUT, but sim-puma keeps serving
        assert sim.alive()
        with ProtoClient(sim.link) as c2:
            assert c2.hello(identity="second").accepted
            fb = c2.command(Heartbeat)
            assert fb.fault == FaultCode.COMM_TIMEOUT  # latched across sessions
            c2.command(Reset)
            session(c2)
            fb = c2.setpoint(7, (0.0004,) + (0.0,) * 5)
            assert fb.applied_cycle == 7 and fb.fault == FaultCode.NONE
        assert "second" in sim.stderr()


@pytest.mark.e2e
def test_garbage_on_the_line_is_counted_not_fatal(tmp_path: Path) -> None:
    with SimPuma(tmp_path) as sim, ProtoClient(sim.link) as c:
        c.send_raw(bytes(range(1, 256)) * 3 + b"\x00" + b"\x05\x01\x02\x00" + b"\x13\x03\x04\x11\x00")
        fb = c.command(Heartbeat)
        assert fb.bad_frames >= 2
        assert c.hello().accepted
        # Servo-to-controller types sent to the servo are counted too.
        c.send(Feedback(c.next_seq(), 0, 0, (0.0,) * 6))
        assert c.command(Heartbeat).bad_frames == fb.bad_frames + 1


@pytest.mark.e2e
def test_socat_pair_port_mode_survives_socat_restart(tmp_path: Path) -> None:
    try:
        pair = socat_pair(tmp_path)
    except SimPumaError as e:
        pytest.fail(str(e))
    try:
        with SimPuma(tmp_path, "--port", pair.a, *ROBUST, port=pair.a) as sim:
            assert sim.stdout_lines[0] == f"sim-puma: serving {pair.a}"
            with ProtoClient(pair.b) as c:
                session(c)
                qs = [(cycloid(10 * DEG, 0.4, (k + 1) * T),) + (0.0,) * 5 for k in range(220)]
                fbs = stream(c, qs)
                applied = [fb.applied_cycle for fb in fbs]  # a host stall may fold a few into a backlog
                assert applied == sorted(set(applied)) and applied[-1] == 220
                assert c.command(Heartbeat).q[0] == pytest.approx(10 * DEG, abs=0.01 * DEG)
            pair.stop()  # the device disappears under sim-puma
            time.sleep(0.5)
            assert sim.alive()
            pair = socat_pair(tmp_path)
            deadline = time.monotonic() + 10
            while "reattached" not in sim.stderr():
                assert time.monotonic() < deadline, sim.stderr()
                time.sleep(0.05)
            with ProtoClient(pair.b) as c:
                assert c.hello(identity="after-restart").accepted
            assert "link lost" in sim.stderr()
    finally:
        pair.stop()


# --------------------------------------------------------------------------- CLI errors


@pytest.mark.parametrize("args, words", [
    (["--start-deg", "1,2"], ["--start-deg", "6"]),
    (["--start-deg", "0,50,0,0,0,0"], ["--start-deg", "joint 2"]),
    (["--stuck-joint", "7"], ["--stuck-joint"]),
    (["--stuck-at", "1"], ["--stuck-at", "--stuck-joint"]),
    (["--rt-priority", "120"], ["--rt-priority"]),
    (["--interpolation", "cubic"], ["--interpolation"]),
    (["--miss-limit", "0"], ["--miss-limit"]),
    (["--drop-rx", "1.5"], ["--drop-rx"]),
    (["--stall-for", "1"], ["--stall-for"]),
    (["--bandwidth-hz", "900"], ["--bandwidth-hz"]),
])
@pytest.mark.e2e
def test_bad_options_give_a_clear_error(tmp_path: Path, args: list[str], words: list[str]) -> None:
    r = subprocess.run(SIM_PUMA_CMD + ["--pty", str(tmp_path / "l")] + args, capture_output=True, text=True,
                       cwd=REPO, timeout=30, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in r.stderr
    assert not (tmp_path / "l").exists()


@pytest.mark.e2e
def test_bad_link_paths_give_a_clear_error(tmp_path: Path) -> None:
    regular = tmp_path / "file"
    regular.write_text("keep me")
    for args, word in ((["--pty", str(regular)], "not a symlink"),
                       (["--pty", str(tmp_path / "no" / "dir")], "does not exist"),
                       (["--port", str(tmp_path / "nodev")], "cannot open"),
                       (["--pty", str(tmp_path / "l"), "--record", str(tmp_path / "no" / "r.jsonl")], "--record")):
        r = subprocess.run(SIM_PUMA_CMD + args, capture_output=True, text=True, cwd=REPO, timeout=30,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
        assert r.returncode == 2 and word in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert regular.read_text() == "keep me"
    assert not os.path.lexists(tmp_path / "l")  # the pty link is removed again


@pytest.mark.e2e
def test_protocol_imports_nothing_from_sim_puma() -> None:
    r = subprocess.run([sys.executable, "-c", "import protocol, sys; print(any(m.startswith('sim_puma') for m in sys.modules))"],
                       capture_output=True, text=True, cwd=REPO, timeout=30)
    assert r.stdout.strip() == "False"


@pytest.mark.e2e
def test_encode_frame_roundtrip_through_pty_with_all_byte_values(tmp_path: Path) -> None:
    # Angles whose fixed-point bytes contain 0x03, 0x04, 0x11, 0x13, 0x0a: a cooked pty would mangle them.
    fast = ("--accel-limit-deg", ",".join(["30000"] * 6))  # a 1.1 mrad step from rest is allowed
    with SimPuma(tmp_path, *ROBUST, "--no-quantise", *fast) as sim, ProtoClient(sim.link) as c:
        session(c)
        q = (0x0A1304 * 1e-9, 0x110403 * 1e-9, 0.0, 0.0, 0.0, 0.0)
        c.setpoint(1, q)
        time.sleep(0.05)
        fb = c.command(Heartbeat)
        d = Decoder()
        assert d.feed(encode_frame(fb)) == [fb]
        assert fb.q[0] == pytest.approx(q[0], abs=2e-6) and fb.q[1] == pytest.approx(q[1], abs=2e-6)


@pytest.mark.e2e
def test_random_frames_each_get_exactly_one_answer_and_consistent_status(tmp_path: Path) -> None:
    """Fuzz through the pty: 400 random frames (sessions, commands, plausible and implausible
    set-points). Each HELLO gets exactly one HELLO_ACK, every other frame exactly one FEEDBACK
    (FAULT frames may come besides), in order, and status bits agree with the fault code."""
    import random

    from protocol import Enable, Hello, HelloAck

    rng = random.Random(4)
    with SimPuma(tmp_path, *ROBUST) as sim, ProtoClient(sim.link) as c:
        cycle = 0
        q = [0.0] * 6
        last_seq = 0
        applied: set[int] = set()
        faults: set[int] = set()
        last_status = 0
        for i in range(400):
            op = rng.choices(["hello", "bad_hello", "hold", "estop", "heartbeat", "enable", "reset", "setpoint"],
                             weights=[3, 1, 2, 1, 2, 4, 3, 30])[0]
            if not last_status & Status.ENABLED and rng.random() < 0.5:  # steer towards streaming
                op = ("hello" if not last_status & Status.CONFIGURED else
                      "reset" if last_status & Status.FAULTED else "enable")
            if op in ("hello", "bad_hello"):
                period = 2000 if op == "hello" else rng.choice([1000, 4000])
                c.send(Hello(c.next_seq(), c.stamp(), PROTOCOL_VERSION, 6, period, "fuzz"))
                ack = c.recv(HelloAck)
                assert ack.accepted == (op == "hello"), (i, ack)
                answer = ack
            else:
                if op == "setpoint":
                    cycle += rng.choice([1, 1, 1, 0, 2, -1])
                    j = rng.randrange(6)
                    # 0.05: too large a step; otherwise small enough for the acceleration rule
                    q[j] += 0.05 if rng.random() < 0.03 else rng.uniform(-0.0004, 0.0004)
                    c.send(Setpoint(c.next_seq(), c.stamp(), cycle & 0xFFFFFFFF, tuple(q)))
                else:
                    kind = {"enable": Enable, "hold": Hold, "estop": Estop, "reset": Reset,
                            "heartbeat": Heartbeat}[op]
                    c.send(kind(c.next_seq(), c.stamp()))
                fb = c.recv(Feedback)
                st = fb.status
                assert bool(st & Status.FAULTED) == (fb.fault != FaultCode.NONE), (i, op, fb)
                assert not (st & Status.ENABLED and st & Status.FAULTED), (i, op, fb)
                assert bool(st & Status.ESTOPPED) == (fb.fault == FaultCode.ESTOP), (i, op, fb)
                if st & Status.HOLDING:
                    assert st & Status.ENABLED
                answer = fb
                applied.add(fb.applied_cycle)
                faults.add(fb.fault)
                last_status = st
                q = list(fb.q) if not st & Status.ENABLED else q  # restart from measured
            assert answer.seq > last_seq  # the servo's frames come in order
            last_seq = answer.seq
            c.take(Fault)
        # The fuzz reached streaming and the interesting faults.
        assert len(applied) > 20
        assert {FaultCode.STEP_TOO_LARGE, FaultCode.ESTOP} <= faults
        # Nothing extra arrived: no duplicate answers.
        assert not [m for m in c.drain(0.1) if isinstance(m, (Feedback, HelloAck))]
        assert sim.alive()


@pytest.mark.e2e
def test_rt_priority_runs_under_sched_fifo_or_says_why_not(tmp_path: Path) -> None:
    try:
        sim = SimPuma(tmp_path, "--rt-priority", "10")
    except SimPumaError as e:  # not permitted here: it must say so clearly, exit 2
        assert "cannot switch to SCHED_FIFO" in str(e), e
        return
    with sim, ProtoClient(sim.link) as c:
        assert os.sched_getscheduler(sim.proc.pid) == os.SCHED_FIFO
        assert os.sched_getparam(sim.proc.pid).sched_priority == 10
        assert c.hello().accepted


@pytest.mark.e2e
def test_a_partial_frame_left_by_a_previous_peer_does_not_eat_the_next_frame(tmp_path: Path) -> None:
    with SimPuma(tmp_path) as sim:
        with ProtoClient(sim.link) as c:
            c.send_raw(encode_frame(Heartbeat(1, 0))[:6])  # closes mid-frame
        time.sleep(0.7)
        with ProtoClient(sim.link) as c2:
            fb = c2.command(Heartbeat)  # answered: the stale half frame was discarded
            assert fb.bad_frames == 1
