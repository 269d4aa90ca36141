"""Joint-position streaming in live mode through the real path: the Python client streams
``live_cmd {"joints_deg": [...]}`` at 100 Hz (a slow sine on two joints) into rakcd driving
sim-puma (the PUMA 560) over a kernel pty, then falls silent.

Checked from the servo's own record (every set-point it received) and the run's telemetry:
every set-point within the servo's declared speed and acceleration limits, none lost; the
measured joints end on the last target within about an encoder count; COMMAND_TIMEOUT after the
last target, no fault; a target outside a joint's bounds refused naming the joint.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from support.daemonruns import telemetry
from support.recordchecks import accel_over_limit, read_record, sequence_faults
from rakcd.client import Client, RequestRefused
from rakcd.testing.testbed import Testbed

START_DEG = [-45.0, -20.0, -5.0, 0.0, 50.0, 0.0]  # the paper's Case A start
T = 0.002
RATE_HZ = 100.0
STREAM_S = 2.5           # s: ends on the sine's peak (period 2 s)
PERIOD_S = 2.0
AMP_DEG = (12.0, -15.0)  # joints 1 and 4
#: sim-puma's PUMA limits, as its HELLO_ACK declares them (rad/s, rad/s^2)
PUMA_QD = [math.radians(v) for v in (180.0, 180.0, 180.0, 300.0, 300.0, 300.0)]
PUMA_QDD = [math.radians(a) for a in (1000.0, 1000.0, 1000.0, 2000.0, 2000.0, 2000.0)]
#: deg: sim-puma's PUMA encoder counts (joint side), the largest of the joints'
ENCODER_DEG = 0.0067


def _target(t: float) -> list[float]:
    s = math.sin(2 * math.pi * t / PERIOD_S)
    q = list(START_DEG)
    q[0] += AMP_DEG[0] * s
    q[3] += AMP_DEG[1] * s
    return q


@pytest.mark.smoke("live mode: a joint-position stream through the daemon")
def test_a_streamed_joint_sine_stays_within_the_servos_limits_and_ends_on_the_last_target(
        tmp_path: Path) -> None:
    rec = tmp_path / f"record-{time.monotonic_ns()}.jsonl"   # a host-stall rerun: its own record
    start = "--start-deg=" + ",".join(f"{x:g}" for x in START_DEG)
    with Testbed(sim_args=[start, "--record", str(rec)], base_dir=tmp_path) as tb:
        with Client(tb.socket) as c:
            started = c.live_start()
            run_id, timeout_s = started["run_id"], started["live_timeout_s"]
            out = list(START_DEG)
            out[4] = 99.0   # joint 5's limit is 100 deg, less the 2 deg margin
            with pytest.raises(RequestRefused) as exc:
                c.live(joints_deg=out)
            assert exc.value.code == "REJECTED" and "joint 5" in exc.value.message, exc.value
            assert "98.0" in exc.value.message, exc.value.message
            t0 = time.monotonic()
            k = 0
            try:
                while k / RATE_HZ <= STREAM_S:
                    delay = t0 + k / RATE_HZ - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    c.live(wait=False, joints_deg=_target(k / RATE_HZ))
                    k += 1
                last = _target((k - 1) / RATE_HZ)
                c.flush_live()
            except RequestRefused as exc:  # a fault mid-stream: say which
                time.sleep(0.2)
                raise AssertionError(f"{exc}; fault {tb.status()['fault']}\n"
                                     f"{tb.rakcd_log()[-3000:]}") from None
            st = tb.wait_until(lambda s: (s.get("run") or {}).get("live", {}).get("status")
                               == "COMMAND_TIMEOUT", timeout=5)
            assert st["run"]["live"]["mode"] == "JOINT_POSITION", st["run"]
            time.sleep(1.0)          # the arm settles the controller's residual error
            st = c.status()
            assert st["state"] == "MOVING" and st["fault"] is None, st
            q_end = st["joints_deg"]
            c.stop()
            assert c.wait_idle()["cause"] == "STOPPED"
        cols, rows = telemetry(tb, run_id)
        tb.kill_sim()
    err = [abs(a - b) for a, b in zip(q_end, last)]
    ci = {name: i for i, name in enumerate(cols)}
    seq = [int(r[ci["live_seq"]]) for r in rows]
    status = [int(r[ci["live_status"]]) for r in rows]
    k_last = seq.index(max(seq))
    k_timeout = status.index(5, k_last)
    rx, _tx = read_record(rec)
    assert sequence_faults([r["cycle"] for r in rx])["lost"] == 0
    speed = [0.0] * 6
    for p, r in zip(rx, rx[1:]):
        if r["cycle"] - p["cycle"] == 1:
            speed = [max(s, abs(b - a) / T) for s, a, b in zip(speed, p["q"], r["q"])]
    accel, _over, counted = accel_over_limit(rx, PUMA_QDD, T)
    print(f"[joint stream] {k} targets at {RATE_HZ:g} Hz: peak set-point speed "
          f"{math.degrees(speed[0]):.1f} / {math.degrees(speed[3]):.1f} deg/s (joints 1 / 4; "
          f"limits 180 / 300), largest set-point acceleration {accel:.3f} of the servo's limit "
          f"({counted} counted); COMMAND_TIMEOUT {(k_timeout - k_last) * T * 1e3:.0f} ms after "
          f"the last target; final error {max(err):.5f} deg (an encoder count: {ENCODER_DEG} deg)")
    assert all(s <= v for s, v in zip(speed, PUMA_QD)), speed
    assert accel <= 1.0 and counted > len(rx) - 10
    assert (k_timeout - k_last) * T == pytest.approx(timeout_s, abs=0.05 + 5 * T)
    assert set(status[k_last:k_timeout]) <= {0}, set(status[k_last:k_timeout])
    assert max(err) <= 2 * ENCODER_DEG, (q_end, last)
    # the sine was driven: its joints' peak speed 2 pi A / P
    for j, amp in ((0, AMP_DEG[0]), (3, AMP_DEG[1])):
        assert math.degrees(speed[j]) > 0.9 * 2 * math.pi * abs(amp) / PERIOD_S, speed
