#!/usr/bin/env python3
"""Live mode's cycle cost with a streamed joint-position target (ruckig), against a joint-velocity
jog (the same core, no ruckig) in the same run: ``LiveCore.step`` on 7 joints, a new command every
5th cycle (a 100 Hz stream at the 2 ms period), the core alone (no loop, no I/O). Prints median,
p99, p99.9 and max (us) of each and the ratio of the medians::

    .venv/bin/python bench/bench_joint_stream.py [--cycles 20000]
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rakcd.core.motion.live import LiveCommand, LiveCore, LiveLimits, Mode  # noqa: E402

T, T_NS, N = 0.002, 2_000_000, 7


def costs(mode: Mode, cycles: int) -> np.ndarray:
    lim = LiveLimits(q_min=np.full(N, -3.0), q_max=np.full(N, 3.0), qd_max=np.full(N, 2.0),
                     qdd_max=np.full(N, 10.0), timeout_s=10.0)
    core = LiveCore(lim, T, N)
    q = np.zeros(N)
    out = np.empty(cycles)
    for k in range(cycles):
        if k % 5 == 0:
            x = 0.5 * math.sin(k * T)
            values = (x, -x, x, 0.0, x, -x, 0.0) if mode == Mode.JOINT_POSITION else (0.2 * math.cos(k * T),) * N
            core.command(LiveCommand(mode, values, k * T_NS, seq=k))
        t0 = time.perf_counter_ns()
        step = core.step(k * T_NS, q)
        out[k] = (time.perf_counter_ns() - t0) / 1e3
        q = step.q if mode == Mode.JOINT_POSITION else q + step.v * T
    return out


def figures(us: np.ndarray) -> str:
    p = np.percentile(us, [50, 99, 99.9])
    return f"median {p[0]:6.1f}  p99 {p[1]:6.1f}  p99.9 {p[2]:6.1f}  max {us.max():7.1f} us"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=20000)
    args = ap.parse_args()
    gc.disable()
    jog = costs(Mode.JOINT, args.cycles)            # the baseline, then the stream, then again
    stream = costs(Mode.JOINT_POSITION, args.cycles)
    jog2 = costs(Mode.JOINT, args.cycles)
    base = np.concatenate([jog, jog2])
    print(f"joint-velocity jog (baseline)   {figures(base)}")
    print(f"joint-position stream (ruckig)  {figures(stream)}")
    print(f"ratio of the medians            {np.median(stream) / np.median(base):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
