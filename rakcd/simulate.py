"""Offline simulation of a job: the controller against a perfect joint follower, as fast as possible.

``rakc sim JOB.yaml`` runs this and prints, per posture component (in X order, mm or deg), the
maximum and mean |error|, the maximum joint speed, max ||H||, sign changes of det J, whether it
diverged, cycles, compute time per cycle and the real-time factor. ``--baseline`` runs the
comparison law (fixed K = k I, exact pseudoinverse every cycle) on the same job beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .job import Job, JobError, load_job
from .run import JobRun, RunError

#: a component whose |error| exceeds this many times the job's error limit, or a non-finite value, is "diverged"
DIVERGED_FACTOR = 1.0


@dataclass
class SimResult:
    """Per-cycle telemetry of an offline run (SI) and its summary."""

    job: Job
    label: str
    telemetry: dict[str, np.ndarray]
    summary: dict = field(default_factory=dict)


def _user_scale(units: list[str]) -> tuple[np.ndarray, list[str]]:
    scale = np.array([1e3 if u == "m" else 180.0 / math.pi for u in units])
    return scale, ["mm" if u == "m" else "deg" for u in units]


def simulate(job: Job, theta0: np.ndarray | None = None, baseline: bool = False,
             diagnostics: str = "full", baseline_k: float | None = None) -> SimResult:
    """Run ``job`` offline; every cycle is recorded."""
    if baseline:
        params = replace(job.params, baseline=True,
                         baseline_k=baseline_k if baseline_k is not None else job.params.baseline_k)
        job = replace(job, params=params)
    run = JobRun(job, theta0, diagnostics=diagnostics)
    steps = int(math.ceil(job.duration / run.period - 1e-9))
    n, m = job.robot.n, run.posture.m
    tel = {
        "t": np.zeros(steps), "q": np.zeros((steps + 1, n)), "qd": np.zeros((steps, n)),
        "xd": np.zeros((steps, m)), "x": np.zeros((steps, m)), "e": np.zeros((steps, m)),
        "k_norm": np.zeros(steps), "beta": np.zeros(steps), "w": np.zeros(steps),
        "h_norm": np.zeros(steps), "det_j": np.zeros(steps), "bound": np.zeros(steps),
        "compute_us": np.zeros(steps),
    }
    tel["q"][0] = run.q
    ctrl = run.controller
    diverged_at = None
    perf = time.perf_counter
    wall0 = perf()
    for i in range(steps):
        tel["t"][i] = run.t
        c0 = perf()
        q = run.step()
        tel["compute_us"][i] = (perf() - c0) * 1e6
        d = ctrl.diag
        tel["q"][i + 1] = q
        tel["qd"][i] = (q - tel["q"][i]) / run.period
        tel["xd"][i] = run.xd
        tel["x"][i] = d.x
        tel["e"][i] = d.e
        tel["k_norm"][i], tel["beta"][i], tel["w"][i] = d.k_norm, d.beta, d.w
        tel["h_norm"][i], tel["det_j"][i], tel["bound"][i] = d.h_norm, d.det_j, d.bound
        if diverged_at is None and not (np.all(np.isfinite(q)) and np.all(np.isfinite(d.e))):
            diverged_at = run.t
            for k in tel:
                tel[k] = tel[k][: i + 2] if k == "q" else tel[k][: i + 1]
            break
    wall = perf() - wall0
    res = SimResult(job=job, label="baseline" if baseline else "adaptive", telemetry=tel)
    res.summary = summarize(job, tel, run, wall, diverged_at)
    return res


def summarize(job: Job, tel: dict[str, np.ndarray], run: JobRun, wall: float, diverged_at: float | None) -> dict:
    """The figures ``rakc sim`` prints and writes with --json (user units: mm, deg)."""
    scale, uunits = _user_scale(job.row_units)
    e = np.abs(tel["e"])
    limit = np.array([job.max_error_m if u == "m" else job.max_error_rad for u in job.row_units])
    over = np.nonzero(np.any(e > limit * DIVERGED_FACTOR, axis=1))[0]
    diverged = diverged_at is not None or over.size > 0
    t_div = diverged_at if diverged_at is not None else (float(tel["t"][over[0]]) if over.size else None)
    components = []
    for r, name in enumerate(job.row_names):
        col = e[:, r] * scale[r]
        components.append({"name": name, "unit": uunits[r],
                           "max_abs_error": float(np.max(col)) if col.size else 0.0,
                           "mean_abs_error": float(np.mean(col)) if col.size else 0.0})
    det = tel["det_j"][np.isfinite(tel["det_j"])]
    sign = np.sign(det[det != 0])
    changes = int(np.sum(sign[1:] != sign[:-1])) if sign.size > 1 else 0
    cu = tel["compute_us"]
    cycles = int(len(tel["t"]))
    sim_time = cycles * run.period
    x0 = run.x0 * scale
    h = tel["h_norm"][np.isfinite(tel["h_norm"])]
    b = tel["bound"]
    fin = np.isfinite(b) & (b > 0)
    enorm = np.linalg.norm(tel["e"], axis=1)
    bound = {"cycles_with_guarantee_pct": float(100 * fin.mean()) if cycles else 0.0,
             "within_bound_pct": float(100 * np.mean(enorm[fin] <= b[fin])) if fin.any() else None,
             "median_bound": float(np.median(b[fin])) if fin.any() else None}
    return {
        "job": job.name,
        "robot": job.robot_name,
        "components": components,
        "max_joint_speed_deg_s": float(np.degrees(np.max(np.abs(tel["qd"])))) if tel["qd"].size else 0.0,
        "max_joint_speed_per_joint_deg_s": [float(v) for v in np.degrees(np.max(np.abs(tel["qd"]), axis=0))] if tel["qd"].size else [],
        "max_h_norm": float(np.max(h)) if h.size else None,
        "max_k_norm": float(np.nanmax(tel["k_norm"])) if cycles else None,
        "det_j_sign_changes": changes if det.size else None,
        "error_bound": bound,
        "diverged": bool(diverged),
        "diverged_at_s": t_div,
        "cycles": cycles,
        "compute_us": {"median": float(np.median(cu)), "p99": float(np.percentile(cu, 99)),
                       "p999": float(np.percentile(cu, 99.9)), "max": float(np.max(cu))} if cycles else {},
        "wall_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else math.inf,
        "initial_posture": [{"name": n, "unit": u, "value": float(v)} for n, u, v in zip(job.row_names, uunits, x0)],
        "final_joints_deg": [float(v) for v in np.degrees(tel["q"][-1])],
    }


def format_table(results: list[SimResult]) -> str:
    """Plain-text summary table (one column block per result)."""
    out = []
    for res in results:
        s = res.summary
        out.append(f"{s['job']}  [{res.label}]  robot {s['robot']}")
        out.append(f"  {'component':<12} {'max |e|':>10} {'mean |e|':>10}")
        for c in s["components"]:
            out.append(f"  {c['name'] + ' (' + c['unit'] + ')':<12} {c['max_abs_error']:>10.3f} {c['mean_abs_error']:>10.3f}")
        cu = s["compute_us"]
        out.append(f"  max joint speed        {s['max_joint_speed_deg_s']:.1f} deg/s")
        if s["max_h_norm"] is not None:
            out.append(f"  max ||H||              {s['max_h_norm']:.3f}")
        if s["det_j_sign_changes"] is not None:
            out.append(f"  det J sign changes     {s['det_j_sign_changes']}")
        eb = s.get("error_bound") or {}
        if eb and eb.get("within_bound_pct") is None:
            out.append("  error bound q/k (eq 30) premise k > 0 held in no cycle (mismatch beyond the proof's limit)")
        elif eb:
            out.append(f"  error bound q/k (eq 30) premise k > 0 in {eb['cycles_with_guarantee_pct']:.0f} % of cycles; "
                       f"||E|| <= q/k in {eb['within_bound_pct']:.1f} % of those (median q/k {eb['median_bound'] * 1e3:.3f} e-3 SI)")
        out.append(f"  diverged               {'yes at t = %.3f s' % s['diverged_at_s'] if s['diverged'] else 'no'}")
        out.append(f"  cycles                 {s['cycles']}")
        if cu:
            out.append(f"  compute per cycle      median {cu['median']:.1f} us, p99 {cu['p99']:.1f} us")
        out.append(f"  wall time              {s['wall_s']:.3f} s  (real-time factor {s['real_time_factor']:.1f}x)")
        out.append("")
    return "\n".join(out)


def write_telemetry(res: SimResult, path: Path) -> None:
    """Every cycle, CSV (columns t, q1.., xd_.., x_.., e_.., ...) or NPZ by suffix."""
    tel = res.telemetry
    names = res.job.row_names
    if path.suffix == ".npz":
        np.savez_compressed(path, row_names=np.array(names), row_units=np.array(res.job.row_units), **tel)
        return
    n = tel["q"].shape[1]
    cols = (["t"] + [f"q{j + 1}" for j in range(n)] + [f"qd{j + 1}" for j in range(n)]
            + [f"xd_{r}" for r in names] + [f"x_{r}" for r in names] + [f"e_{r}" for r in names]
            + ["k_norm", "beta", "w", "h_norm", "det_j", "bound", "compute_us"])
    data = np.column_stack([tel["t"], tel["q"][1:], tel["qd"], tel["xd"], tel["x"], tel["e"], tel["k_norm"],
                            tel["beta"], tel["w"], tel["h_norm"], tel["det_j"], tel["bound"], tel["compute_us"]])
    header = "# SI units: s, rad, rad/s, m (length rows), rad (angle rows); q is the set-point after each cycle\n" + ",".join(cols)
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.9g")


def sim_main(argv: list[str] | None = None) -> int:
    """``rakc sim JOB [--json F] [--telemetry F] [--plot DIR] [--baseline]``; returns an exit code."""
    ap = argparse.ArgumentParser(
        prog="rakc sim", description="Run a job offline (no daemon, no arm) and print its tracking figures.",
        epilog="example:\n  rakc sim examples/ex1_case_a_100ms.yaml --baseline --plot out/\n",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("job", help="job file (.yaml, or .csv of samples)")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    ap.add_argument("--telemetry", metavar="FILE", help="write every cycle (.csv or .npz)")
    ap.add_argument("--plot", metavar="DIR", help="write PNG figures like the paper's")
    ap.add_argument("--baseline", action="store_true", help="also run fixed K = k I with an exact pseudoinverse every cycle")
    ap.add_argument("--baseline-k", type=float, default=None, metavar="K", help="baseline gain k (1/s), default 200")
    ap.add_argument("--start-deg", type=float, nargs="+", metavar="DEG", help="start joints (deg), overriding start_deg")
    ap.add_argument("--robot", help="robot for a CSV job (default puma562_extra_link)")
    args = ap.parse_args(argv)
    try:
        job = load_job(args.job, default_robot=args.robot)
        theta0 = np.radians(args.start_deg) if args.start_deg else None
        results = [simulate(job, theta0)]
        if args.baseline:
            results.append(simulate(job, theta0, baseline=True, baseline_k=args.baseline_k))
    except (JobError, RunError) as exc:
        print(f"rakc sim: {exc}", file=sys.stderr)
        return 4
    print(format_table(results))
    if args.json:
        doc = results[0].summary if len(results) == 1 else {r.label: r.summary for r in results}
        Path(args.json).write_text(json.dumps(doc, indent=2))
    if args.telemetry:
        write_telemetry(results[0], Path(args.telemetry))
    if args.plot:
        from .plots import write_plots
        tel = dict(results[0].telemetry)
        tel["row_names"], tel["row_units"] = job.row_names, job.row_units
        files = write_plots(tel, Path(args.plot), robot=job.robot, title=job.name)
        print(f"wrote {len(files)} figures to {args.plot}")
    return 1 if any(r.summary["diverged"] for r in results[:1]) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(sim_main())
