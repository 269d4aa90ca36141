"""``rakc sim`` of Example 1 Case A as a whole process, against an independent plain-numpy
prototype of the same run (bench/prototype/case_a_numpy.py, which imports nothing of rakcd),
alternating in the same minutes: median, p99, max (s) of each and the ratio of the medians.
Both run with Python's bytecode cache on (PYTHONDONTWRITEBYTECODE unset), as an installed
program does. Goal: ratio <= 1.0 and <= 0.3 s on a quiet machine::

    .venv/bin/python bench/bench_sim_startup.py [--runs 15]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
JOB = REPO / "examples" / "ex1_case_a_100ms.yaml"
PROTOTYPE = REPO / "bench" / "prototype" / "case_a_numpy.py"
RAKC = Path(sys.executable).with_name("rakc")


ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=ENV)
    return time.perf_counter() - t0


def figures(xs: list[float]) -> tuple[float, str]:
    ys = sorted(xs)
    med = ys[len(ys) // 2]
    return med, (f"median {med:.3f}  p99 {ys[min(len(ys) - 1, int(0.99 * len(ys)))]:.3f}  "
                 f"max {ys[-1]:.3f} s ({len(ys)} runs)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=15)
    args = ap.parse_args()
    sim = [str(RAKC), "sim", str(JOB)]
    proto = [sys.executable, str(PROTOTYPE)]
    wall(sim), wall(proto)                       # caches warm for both
    a, b = [], []
    for _ in range(args.runs):
        a.append(wall(sim))
        b.append(wall(proto))
    ma, fa = figures(a)
    mb, fb = figures(b)
    print("rakc sim Case A      ", fa)
    print("numpy prototype      ", fb)
    print(f"ratio (medians)       {ma / mb:.2f}  (goal <= 1.0; {'met' if ma <= mb else 'NOT met'}); "
          f"rakc sim <= 0.3 s: {'met' if ma <= 0.3 else 'NOT met'}")
    print("the prototype's errors:", subprocess.run(proto, capture_output=True, text=True).stdout.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
