"""Benchmark of the wire protocol: encode+frame and decode per message, and the link budget.

Run: ``.venv/bin/python bench/bench_protocol.py [--n 20000]``. Each call is timed on its own
with perf_counter_ns (so the figures include ~0.1 us of timer overhead, shown as the "timer"
baseline), after gc.freeze(), as in the daemon's loop. Goal: <= 10 us each for a 6-joint SETPOINT.
Prints median, p99, p99.9 and max in microseconds, then the link-budget table of PROTOCOL.md.
"""

from __future__ import annotations

import argparse
import gc
import struct
import sys
import time
from binascii import crc_hqx
from typing import Callable

import numpy as np

from protocol import (
    Decoder,
    Feedback,
    Heartbeat,
    Setpoint,
    PROTOCOL_VERSION,
    Status,
    check_setpoint,
    encode_frame,
    format_link_budget,
    min_baud,
)

Q6 = (0.1234, -0.785398, 3.141593, -1.570796, 0.000321, -2.5)
QD6 = (0.5, -0.25, 0.0, 1.0, -1.0, 2.0)
# The servo's per-set-point check (PROTOCOL.md 6.5) with the PUMA limits: a step of 1 mrad per
# joint after a step of 0.9 mrad (within every rule).
Q6b = tuple(q + 0.001 for q in Q6)
STEP6 = (0.0009,) * 6
QDD6 = (17.45, 17.45, 17.45, 34.91, 34.91, 34.91)
LIMITS = ((-2.79, -3.89, -0.84, -1.92, -1.75, -4.64), (2.79, 0.75, 4.12, 2.97, 1.75, 4.64),
          (3.14, 3.14, 3.14, 5.24, 5.24, 5.24), 0.002, 1)


def timed(fn: Callable[[], object], n: int) -> np.ndarray:
    """Per-call durations of ``fn`` in microseconds (n calls after 1000 warm-up calls)."""
    for _ in range(1000):
        fn()
    out = np.empty(n, dtype=np.float64)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3


def row(name: str, us: np.ndarray) -> str:
    return (f"{name:<44} {np.median(us):8.2f} {np.percentile(us, 99):8.2f} {np.percentile(us, 99.9):8.2f} "
            f"{us.max():9.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="timed calls per case (default 20000)")
    args = ap.parse_args(argv)
    n = args.n

    sp = Setpoint(seq=1001, stamp_us=2_002_000, cycle=1000, q=Q6)
    spv = Setpoint(seq=1001, stamp_us=2_002_000, cycle=1000, q=Q6, qd=QD6)
    fb = Feedback(seq=1001, stamp_us=2_002_100, applied_cycle=1000, q=Q6,
                  status=int(Status.ENABLED | Status.CONFIGURED), bad_frames=0, missed=0)
    hb = Heartbeat(seq=5, stamp_us=10_000)
    frames = {m: encode_frame(m) for m in (sp, spv, fb, hb)}
    dec = Decoder()

    # Baseline: the least work any encoder must do (pack the same fields + CRC, no COBS/checks).
    pack = struct.Struct("<BBIIIBB6i").pack
    ints = [round(x * 1e6) for x in Q6]

    def baseline() -> bytes:
        b = pack(PROTOCOL_VERSION, 3, 1001, 2_002_000, 1000, 6, 0, *ints)
        return b + crc_hqx(b, 0xFFFF).to_bytes(2, "big")

    cases: list[tuple[str, Callable[[], object]]] = [
        ("timer only (empty call)", lambda: None),
        ("baseline: struct.pack + CRC, SETPOINT 6j", baseline),
        ("encode_frame SETPOINT 6 joints", lambda: encode_frame(sp)),
        ("decode     SETPOINT 6 joints", lambda: dec.feed(frames[sp])),
        ("encode_frame SETPOINT 6 joints + velocity", lambda: encode_frame(spv)),
        ("decode     SETPOINT 6 joints + velocity", lambda: dec.feed(frames[spv])),
        ("encode_frame FEEDBACK 6 joints", lambda: encode_frame(fb)),
        ("decode     FEEDBACK 6 joints", lambda: dec.feed(frames[fb])),
        ("encode_frame HEARTBEAT", lambda: encode_frame(hb)),
        ("decode     HEARTBEAT", lambda: dec.feed(frames[hb])),
        ("check_setpoint 6j: limits, step", lambda: check_setpoint(Q6b, Q6, *LIMITS)),
        ("check_setpoint 6j: + acceleration rule", lambda: check_setpoint(Q6b, Q6, *LIMITS, None, QDD6, STEP6)),
    ]
    assert dec.feed(frames[sp]) == [sp] and dec.feed(frames[fb]) == [fb]
    assert check_setpoint(Q6b, Q6, *LIMITS, None, QDD6, STEP6)[0] == 0  # the case is the accepting path

    gc.collect()
    gc.freeze()
    print(f"protocol bench: {n} timed calls per case, CPython {sys.version.split()[0]}, gc frozen")
    print(f"{'case (microseconds per call)':<44} {'median':>8} {'p99':>8} {'p99.9':>8} {'max':>9}")
    medians: dict[str, float] = {}
    for name, fn in cases:
        us = timed(fn, n)
        medians[name] = float(np.median(us))
        print(row(name, us))

    # Stream throughput: one 20-frame chunk per feed (a read that collected several frames).
    chunk = frames[sp] * 10 + frames[fb] * 10
    reps = max(1, n // 20)
    t0 = time.perf_counter()
    for _ in range(reps):
        dec.feed(chunk)
    dt = time.perf_counter() - t0
    print(f"stream decode: {20 * reps / dt:,.0f} frames/s ({dt / (20 * reps) * 1e6:.2f} us per frame, 20 frames per feed)")
    goal = max(medians["encode_frame SETPOINT 6 joints"], medians["decode     SETPOINT 6 joints"])
    print(f"goal <= 10 us (6-joint SETPOINT, median): {'met' if goal <= 10 else 'NOT met'} ({goal:.2f} us)")
    print()
    print("link budget (8N1, bytes on the wire incl. COBS and delimiter):")
    print(format_link_budget())
    print(f"6 joints at 2 ms: min_baud = {min_baud(6, 0.002)} bit/s (25 % margin), {min_baud(6, 0.002, margin=0)} (none)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
