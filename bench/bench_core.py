#!/usr/bin/env python3
"""Controller compute per cycle on Example 1 Case A for T_J = 2 ms, 100 ms and never (the paper's
t2, t100, t_inf), and the offline real-time factor, with the baseline law measured in the same process.

Prints median / p99 / p99.9 / max in microseconds. Usage: bench/bench_core.py [--repeat N]
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rakcd.job import load_job  # noqa: E402
from rakcd.run import JobRun  # noqa: E402


def measure(job, diagnostics: str, repeat: int) -> tuple[np.ndarray, float, int]:
    times = []
    wall = 0.0
    cycles = 0
    for _ in range(repeat):
        run = JobRun(job, diagnostics=diagnostics)
        perf = time.perf_counter
        w0 = perf()
        while not run.done:
            t0 = perf()
            run.step()
            times.append(perf() - t0)
        wall += perf() - w0
        cycles += run.cycles
    return np.array(times) * 1e6, wall, cycles


def row(label: str, us: np.ndarray, wall: float, cycles: int, period: float) -> str:
    p = np.percentile(us, [50, 99, 99.9])
    rtf = cycles * period / wall
    return f"{label:<34} {p[0]:>8.1f} {p[1]:>8.1f} {p[2]:>8.1f} {us.max():>8.1f} {rtf:>9.1f}x"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3, help="runs of 3 s per variant")
    args = ap.parse_args()
    base = load_job(ROOT / "examples" / "ex1_case_a_100ms.yaml")
    gc.collect()
    gc.freeze()
    print(f"Example 1 Case A, {base.duration:g} s = {round(base.duration / base.params.period)} cycles per run, x{args.repeat}")
    print(f"{'variant':<34} {'median':>8} {'p99':>8} {'p99.9':>8} {'max':>8} {'offline':>10}   (us per cycle)")
    results = {}
    for diag in ("off", "full"):
        for label, tj in (("T_J = 2 ms (t2)", 0.002), ("T_J = 100 ms (t100)", 0.1), ("T_J = never (t_inf)", None)):
            job = replace(base, params=replace(base.params, jacobian_period=tj))
            us, wall, cyc = measure(job, diag, args.repeat)
            results[(diag, tj)] = np.median(us)
            print(row(f"{label}, diagnostics {diag}", us, wall, cyc, base.params.period))
        job = replace(base, params=replace(base.params, baseline=True))
        us, wall, cyc = measure(job, diag, args.repeat)
        results[(diag, "baseline")] = np.median(us)
        print(row(f"baseline (K = kI, pinv/cycle), {diag}", us, wall, cyc, base.params.period))
    off = results
    print()
    print(f"ratios (median, diagnostics off): t2/t100 = {off[('off', 0.002)] / off[('off', 0.1)]:.2f}, "
          f"t_inf/t100 = {off[('off', None)] / off[('off', 0.1)]:.2f}, baseline/t100 = {off[('off', 'baseline')] / off[('off', 0.1)]:.2f}"
          f"  (paper, 1992 Sun: t2/t100 = 6.1, t_inf/t100 = 0.94)")
    print(f"full diagnostics cost: {off[('full', 0.1)] / off[('off', 0.1)]:.2f}x the plain step at T_J = 100 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
