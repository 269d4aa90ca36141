#!/usr/bin/env python3
"""Robot-model and orientation-task costs: forward kinematics per call, and one controller cycle.

1. ``robot.kinematics(q)`` (the snapshot every task reads) for the closed-form PUMA, the DH chains
   (puma562_dh, iiwa14: a SerialChain underneath), URDF chains (Panda, iiwa 14 from the test
   extra's packages, when installed) and the Panda with a tool and a base frame (FramedRobot).
2. ``JobRun.step`` on the iiwa14 tool-down job of tests/unit/test_core_orientation_poses.py (a 100 mm
   move holding a 180 deg orientation), basic diagnostics: the rotation-vector orientation (the
   default; numpy cycle, the compiled path declines it) beside the paper's equivalent-axis one
   on a job where that one does not diverge (the same move from a tilted start), compiled and numpy.

Prints median / p99 / p99.9 / max in microseconds. Usage: bench/bench_robots.py [--calls N]
"""

from __future__ import annotations

import argparse
import gc
import importlib.metadata
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rakcd.core.job.parse import parse_job  # noqa: E402
from rakcd.io.robots import load_robot  # noqa: E402
from rakcd.core.motion.runs import JobRun  # noqa: E402


def stats(samples_s: list[float]) -> str:
    us = np.array(samples_s) * 1e6
    return (f"median {np.median(us):7.1f}  p99 {np.percentile(us, 99):7.1f}  p99.9 {np.percentile(us, 99.9):7.1f}"
            f"  max {np.max(us):8.1f} us")


def time_calls(fn, calls: int) -> list[float]:
    out = []
    perf = time.perf_counter
    gc.disable()
    try:
        for _ in range(calls):
            t0 = perf()
            fn()
            out.append(perf() - t0)
    finally:
        gc.enable()
    return out


def urdf_robots() -> list[tuple[str, object]]:
    """Third-party URDF chains, if the test extra's packages are installed."""
    out = []
    try:
        erd = Path(importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots"))
        panda = str(erd / "panda_description/urdf/panda.urdf")
        out.append(("panda (URDF)", load_robot({"urdf": panda, "base": "panda_link0", "tip": "panda_link8"})))
        out.append(("panda (URDF) + tool + base frame", load_robot(
            {"urdf": panda, "base": "panda_link0", "tip": "panda_link8",
             "tool": {"xyz_mm": [0, 0, 103.4], "rpy_deg": [0, 0, -45]}, "base_frame": {"xyz_mm": [0, 0, 750]}})))
    except (importlib.metadata.PackageNotFoundError, Exception) as exc:  # noqa: BLE001 - a bench reports and goes on
        print(f"(no Panda URDF: {exc})")
    try:
        import rtbdata
        iiwa = Path(rtbdata.__file__).parent / "xacro/kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf"
        out.append(("iiwa 14 (URDF)", load_robot({"urdf": str(iiwa), "base": "base_link", "tip": "tool0"})))
    except Exception as exc:  # noqa: BLE001
        print(f"(no iiwa URDF: {exc})")
    return out


JOB = """
robot: iiwa14
start_deg: {start}
tasks:
  - {{type: position, point: flange}}
  - {{type: orientation, representation: {rep}}}
criterion: joint_limits
trajectory:
  - {{type: cycloidal, rows: [x, y, z], by: [100, 100, -100], duration_s: 2}}
duration_s: 2
"""


def cycle_rows(repeat: int) -> None:
    cases = [("rotation_vector, tool down (numpy cycle)", "rotation_vector", [0, 30, 0, -60, 0, 90, 0], False),
             ("equivalent_axis, tilted start, numpy cycle", "equivalent_axis", [0, 30, 0, -60, 0, 45, 0], True),
             ("equivalent_axis, tilted start, compiled", "equivalent_axis", [0, 30, 0, -60, 0, 45, 0], False)]
    for label, rep, start, numpy_only in cases:
        samples = []
        for _ in range(repeat):
            run = JobRun(parse_job(JOB.format(start=start, rep=rep)), diagnostics="basic")
            if numpy_only:
                run.controller._plan = None       # the reference numpy step (what loop_backend numpy runs)
            samples += time_calls(run.step, 1000)
        print(f"  {label:<46} {stats(samples)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000, help="kinematics calls per model (default 5000)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of 1000 cycles per controller case (default 3)")
    args = ap.parse_args()
    print(f"robot.kinematics(q), {args.calls} calls each (random joints), pid {os.getpid()}")
    rng = np.random.default_rng(0)
    models = [(name, load_robot(name)) for name in ("puma562", "puma562_dh", "iiwa14")] + urdf_robots()
    for label, robot in models:
        qs = [rng.uniform(robot.q_min, robot.q_max) for _ in range(64)]
        it = iter(range(10 ** 9))
        samples = time_calls(lambda: robot.kinematics(qs[next(it) % 64]), args.calls)
        print(f"  {label:<46} {stats(samples)}")
    print("JobRun.step, iiwa14 100 mm move holding the orientation, basic diagnostics")
    cycle_rows(args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
