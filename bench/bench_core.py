#!/usr/bin/env python3
"""Controller compute per cycle on Example 1 Case A, both backends, update cycles shown separately.

1. The real-time loop's cycle: the loop runner's step (``PlanRun.step``,
   rakcd/daemon/loop/runners/plan.py: X_d read from the job's samples as the daemon's loop reads
   them, the controller, the acceleration bound), measured mode (X from the last set-point plus
   a deviation), basic diagnostics, for T_J = 2 ms, 100 ms, never and the event trigger, on the numpy
   and the compiled backend (the C kernels, rakcd/compiled/_kernels.c). "update" rows are the cycles that recompute G-hat (on the numpy
   backend with eq 39's delay: the cycle it is due; its stages run in the next three cycles, which
   count as the other cycles). A noise-floor row times a fixed pure-Python workload of about the same
   median in the same loop: what this machine adds to any code of that length.
2. Offline (``JobRun.step``, X_d evaluated in blocks of 512): the paper's t2 / t100 / t_inf ratios,
   the baseline, and ``rakc sim``'s cost with full diagnostics next to the plain step: the compiled
   whole run (rakcd/compiled/whole_run.py), the numpy reference, and the whole ``rakc sim`` process.
3. The update alone: the posture Jacobian (each task's rows in plain floats, ``Posture.jacobian``),
   numpy det + solve (``rakcd.core.controller.pinv.controller_inverse``) against a hand Cholesky on
   Python floats (the candidate not taken), and the compiled update kernel.

Prints median / p99 / p99.9 / max in microseconds. Usage: bench/bench_core.py [--repeat N]
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rakcd.compiled.backend import available, unavailable  # noqa: E402
from rakcd.core.controller.pinv import controller_inverse  # noqa: E402
from rakcd.io.jobs import load_job  # noqa: E402
from rakcd.core.motion.runs import JobRun  # noqa: E402
from rakcd.daemon.loop.runners.plan import PlanRun  # noqa: E402
from rakcd.ipc.samples import compile_job  # noqa: E402
from rakcd.offline.simulate import simulate  # noqa: E402

SCHEDULES = (("T_J = 2 ms", dict(jacobian_period=0.002)), ("T_J = 100 ms", dict(jacobian_period=0.1)),
             ("T_J = never", dict(jacobian_period=None)),
             ("event trigger", dict(jacobian_period=None, jacobian_update="event")))


def machine() -> str:
    """The host the figures were measured on: CPU model, cores, load, kernel, Python."""
    import os
    import platform
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return (f"machine: {model}, {os.cpu_count()} CPUs, load {load}, Linux {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


def stats(us: np.ndarray) -> str:
    if us.size == 0:
        return f"{'-':>8} {'-':>8} {'-':>8} {'-':>8}"
    p = np.percentile(us, [50, 99, 99.9])
    return f"{p[0]:>8.1f} {p[1]:>8.1f} {p[2]:>8.1f} {us.max():>8.1f}"


def loop_cycles(job, repeat: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(all cycle times, update cycle times) in us, and inversions per run, over ``repeat`` runs:
    the loop runner's step (:class:`PlanRun`, what the loop times as a cycle's compute), X_d read
    from the samples' memfd as in the daemon, measured mode (the FEEDBACK of the last set-point,
    off by a small deviation), the acceleration bound on."""
    n = int(round(job.duration / job.params.period))
    times, upd = [], []
    perf = time.perf_counter
    inv = 0
    for _ in range(repeat):
        plan, fd = compile_job(job, job.theta0, job.params.period)
        run = PlanRun(plan, fd)
        c = run.controller
        q_ref = run.q.copy()
        dev = np.full(q_ref.shape, 1e-6)
        for _i in range(n):
            q_meas = q_ref + dev
            t0 = perf()
            q = run.step(q_meas, 1.0, q_ref)
            dt = (perf() - t0) * 1e6
            times.append(dt)
            if c.diag.updated:
                upd.append(dt)
            q_ref = q
        inv = c.inversions
        run.close()
    return np.array(times), np.array(upd), inv


def noise_floor(target_us: float, cycles: int) -> np.ndarray:
    """The same timing loop around a fixed pure-Python workload of about ``target_us``."""
    def work(k: int) -> float:
        s = 0.0
        for j in range(k):
            s += j
        return s
    k = 100
    for _ in range(3):                           # calibrate k to the target median
        t = []
        for _ in range(300):
            t0 = time.perf_counter()
            work(k)
            t.append(time.perf_counter() - t0)
        k = max(1, int(k * target_us / (np.median(t) * 1e6)))
    perf = time.perf_counter
    out = np.empty(cycles)
    for i in range(cycles):
        t0 = perf()
        work(k)
        out[i] = (perf() - t0) * 1e6
    return out


def chol_solve_floats(jac: list[list[float]], beta: float) -> list[list[float]]:
    """The candidate the numpy backend did not take: (J J^T + beta I) X = J by a hand Cholesky on
    Python floats (returns X = G-hat^T, m x n)."""
    m, n = len(jac), len(jac[0])
    A = [[sum(jac[r][k] * jac[c][k] for k in range(n)) for c in range(r + 1)] for r in range(m)]
    L = [[0.0] * m for _ in range(m)]
    for r in range(m):
        Lr = L[r]
        for c in range(r + 1):
            Lc = L[c]
            s = A[r][c] + (beta if r == c else 0.0)
            for k in range(c):
                s -= Lr[k] * Lc[k]
            Lr[c] = math.sqrt(s) if r == c else s / Lc[c]
    X = [row[:] for row in jac]
    for r in range(m):
        Xr = X[r]
        for k in range(r):
            Xk, lk = X[k], L[r][k]
            for j in range(n):
                Xr[j] -= lk * Xk[j]
        d = 1.0 / L[r][r]
        for j in range(n):
            Xr[j] *= d
    for r in range(m - 1, -1, -1):
        Xr = X[r]
        for k in range(r + 1, m):
            Xk, lk = X[k], L[k][r]
            for j in range(n):
                Xr[j] -= lk * Xk[j]
        d = 1.0 / L[r][r]
        for j in range(n):
            Xr[j] *= d
    return X


def update_variants() -> None:
    """The update alone, hot loop, median of 2000 calls (us): what each backend does per T_J."""
    print("3. the pseudoinverse update alone (hot loop, median us): Jacobian, then w, beta and G-hat")
    print(f"{'posture (m x n)':<28} {'Posture.jacobian':>17} {'numpy det+solve':>16} "
          f"{'floats Cholesky':>16} {'compiled update':>16}")
    for name in ("ex1_case_a_100ms", "ex2_spiral_circle"):
        job = replace(load_job(ROOT / "examples" / f"{name}.yaml"))
        c = JobRun(job, diagnostics="full").controller
        kin = c.robot.kinematics(c.theta)
        jac = c.posture.jacobian(kin)
        g_ref, _, beta = controller_inverse(jac, c.p)
        g_fl = np.array(chol_solve_floats(jac.tolist(), beta)).T
        assert np.allclose(g_fl, g_ref, atol=1e-9)
        cols = [timeit(lambda: c.posture.jacobian(kin)), timeit(lambda: controller_inverse(jac, c.p)),
                timeit(lambda: np.array(chol_solve_floats(jac.tolist(), 0.0)).T)]
        if available():
            fc = JobRun(replace(job, params=replace(job.params, backend="compiled")), diagnostics="basic").controller
            cols.append(timeit(fc._inverse_compiled))
        print(f"{name + ' (%d x %d)' % jac.shape:<28} " + " ".join(f"{v:>{w}.1f}" for v, w in zip(cols, (17, 16, 16, 16))))


def timeit(fn, n: int = 2000) -> float:
    t = []
    perf = time.perf_counter
    for _ in range(n):
        t0 = perf()
        fn()
        t.append(perf() - t0)
    return float(np.median(t) * 1e6)


def offline(job, diagnostics: str, repeat: int) -> tuple[np.ndarray, float, int]:
    times, wall, cycles = [], 0.0, 0
    perf = time.perf_counter
    for _ in range(repeat):
        run = JobRun(job, diagnostics=diagnostics)
        w0 = perf()
        while not run.done:
            t0 = perf()
            run.step()
            times.append(perf() - t0)
        wall += perf() - w0
        cycles += run.cycles
    return np.array(times) * 1e6, wall, cycles


def rakc_sim_speed(job, repeat: int) -> list[tuple[str, float]]:
    """``rakc sim``'s cost on ``job`` (full diagnostics): the compiled whole run (rakcd/compiled/whole_run.py)
    and the numpy reference stepped cycle by cycle, in this process (median of ``repeat`` + 2 runs,
    the compiled code loaded by a first one), then the whole ``rakc sim`` process (import, job,
    the compiled code's load from its cache, the run, the table; median of 3)."""
    rows = []
    for label, fast in (("rakc sim, compiled whole run + diagnostics (in process)", True),
                        ("rakc sim, numpy reference + diagnostics (in process)", False)):
        simulate(job, fast=fast)
        walls = []
        for _ in range(repeat + 2 if fast else 1):
            t0 = time.perf_counter()
            simulate(job, fast=fast)
            walls.append(time.perf_counter() - t0)
        rows.append((label, statistics.median(walls)))
    exe = Path(sys.executable).with_name("rakc")
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([str(exe), "sim", str(ROOT / "examples" / "ex1_case_a_100ms.yaml")], check=True,
                       capture_output=True)
        walls.append(time.perf_counter() - t0)
    rows.append(("whole `rakc sim examples/ex1_case_a_100ms.yaml` process", statistics.median(walls)))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs of 3 s (1500 cycles) per variant")
    args = ap.parse_args()
    base = load_job(ROOT / "examples" / "ex1_case_a_100ms.yaml")
    period = base.params.period
    gc.collect()
    gc.freeze()
    gc.disable()                                 # as in the daemon's loop
    backends = ["numpy"] + (["compiled"] if available() else [])
    print(machine())
    print(f"1. the loop's cycle: Example 1 Case A, measured mode, basic diagnostics, {args.repeat} x 1500 cycles per row (us)")
    print(f"{'backend / schedule':<30} {'inv/run':>7} | {'all cycles: median':>18} {'p99':>8} {'p99.9':>8} {'max':>8} "
          f"| {'update cycles: median':>21} {'p99':>8} {'p99.9':>8} {'max':>8}")
    medians, t100 = {}, {}
    for backend in backends:
        for label, kw in SCHEDULES:
            job = replace(base, params=replace(base.params, backend=backend, **kw))
            us, upd, inv = loop_cycles(job, args.repeat)
            if kw.get("jacobian_period") == 0.1:
                medians[backend] = float(np.median(us))
                t100[backend] = us
            print(f"{backend + ', ' + label:<30} {inv:>7} | {stats(us):>45} | {stats(upd):>48}")
    for backend, med in medians.items():
        fl = noise_floor(med, 1500 * args.repeat)
        print(f"{'noise floor ~ ' + backend + ' t100':<30} {'':>7} | {stats(fl):>45} |")
    if "compiled" in t100:
        ref = np.percentile(t100["numpy"], [50, 99, 99.9]).tolist() + [float(t100["numpy"].max())]
        got = np.percentile(t100["compiled"], [50, 99, 99.9]).tolist() + [float(t100["compiled"].max())]
        print(f"{'compiled / numpy, T_J = 100 ms':<30} {'':>7} | "
              + " ".join(f"{g / r:>{w}.3f}" for g, r, w in zip(got, ref, (18, 8, 8, 8))) + " |")
    else:
        print(f"(compiled backend unavailable here: {unavailable()})")
    gc.enable()

    print()
    print(f"2. offline (JobRun.step, X_d in blocks of 512, auto backend), {args.repeat} x 1500 cycles per row (us)")
    print(f"{'variant':<42} {'median':>8} {'p99':>8} {'p99.9':>8} {'max':>8} {'offline':>10}")
    med = {}
    for diag in ("off", "full"):
        for label, tj in (("T_J = 2 ms (t2)", 0.002), ("T_J = 100 ms (t100)", 0.1), ("T_J = never (t_inf)", None)):
            job = replace(base, params=replace(base.params, jacobian_period=tj))
            us, wall, cyc = offline(job, diag, args.repeat)
            med[(diag, tj)] = np.median(us)
            print(f"{label + ', diagnostics ' + diag:<42} {stats(us)} {cyc * period / wall:>9.1f}x")
        job = replace(base, params=replace(base.params, baseline=True))
        us, wall, cyc = offline(job, diag, args.repeat)
        med[(diag, "baseline")] = np.median(us)
        print(f"{'baseline (K = kI, pinv/cycle), ' + diag:<42} {stats(us)} {cyc * period / wall:>9.1f}x")
    sim_rows = rakc_sim_speed(base, args.repeat)
    print()
    print(f"ratios (median, diagnostics off): t2/t100 = {med[('off', 0.002)] / med[('off', 0.1)]:.2f}, "
          f"t_inf/t100 = {med[('off', None)] / med[('off', 0.1)]:.2f}, baseline/t100 = {med[('off', 'baseline')] / med[('off', 0.1)]:.2f}"
          f"  (paper, 1992 Sun: t2/t100 = 6.1, t_inf/t100 = 0.94)")
    print(f"full diagnostics cost: {med[('full', 0.1)] / med[('off', 0.1)]:.2f}x the plain step at T_J = 100 ms")
    plain = med[('off', 0.1)] * 1e-6 * round(base.duration / period)
    for label, wall in sim_rows:
        print(f"  {label:<58} {wall * 1e3:>8.1f} ms  {base.duration / wall:>7.0f}x real time  "
              f"({wall / plain:.2f}x the plain step's run)")
    print()
    update_variants()
    return 0


if __name__ == "__main__":
    sys.exit(main())
