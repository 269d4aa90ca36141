"""Offline simulation of a job: the controller against a perfect joint follower, as fast as possible.

``rakc sim JOB.yaml`` runs this and prints, per posture component (in X order, mm or deg), the
maximum and mean |error|, the maximum joint speed, max ||H||, sign changes of det J, the number of
pseudoinverse updates, whether it diverged, cycles, compute time per cycle and the real-time
factor. ``--baseline`` runs the comparison law (fixed K = k I, exact pseudoinverse every cycle) on
the same job beside it; ``--jacobian-update event`` the event-triggered update (rakcd/trigger.py).

Robustness to model error (issue 16 §3): ``--perturb-mm L --perturb-deg A --seed N`` gives the
plant a model of its own (:func:`perturbed_robot`): every link length of the controller's DH
description (each nonzero a_i, d_i and point offset component) off by L mm and every joint offset
by A deg, each with a random sign. X then comes from the plant at the joints the controller
commands, J-hat and G-hat from the controller's model, and X_d starts at the plant's X(Theta_0)
(E(0) = 0: what is measured is how the model error disturbs tracking, not the static offset).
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

from .controller import ControllerError
from .job import Job, JobError, load_job
from .robots.base import Robot
from .run import JobRun, RunError
from .simfast import fast_applicable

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


def perturbed_robot(robot: Robot, perturb_mm: float, perturb_deg: float, seed: int = 0) -> Robot:
    """A plant model of ``robot``: its DH description with every link length (each nonzero a_i, d_i
    and point offset component) off by ``perturb_mm`` mm and every joint offset by ``perturb_deg``
    deg, each with a random sign (``numpy.random.default_rng(seed)``). Zero perturbation gives the
    same kinematics as ``robot``. Raises RunError for a robot without a DH description."""
    from .robots.dh import DHRobot

    dh = robot.dh_params()
    if dh is None:
        raise RunError(f"robot {robot.name} has no DH description: it cannot be perturbed")
    a, alpha, d, off, points, end_frame = dh
    rng = np.random.default_rng(seed)
    dl, dq = perturb_mm / 1000.0, math.radians(perturb_deg)

    def shift(v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return v + dl * rng.choice([-1.0, 1.0], size=v.shape) * (v != 0)

    a2, d2 = shift(a), shift(d)
    off2 = np.asarray(off, dtype=float) + dq * rng.choice([-1.0, 1.0], size=len(a))
    pts = {name: (frame, shift(o)) for name, (frame, o) in sorted(points.items())}
    return DHRobot(name=f"{robot.name} (plant: {perturb_mm:g} mm, {perturb_deg:g} deg, seed {seed})", a=a2,
                   alpha=np.asarray(alpha, dtype=float), d=d2, offset=off2, q_min=robot.q_min, q_max=robot.q_max,
                   qd_max=robot.qd_max, points=pts, end_frame=end_frame, servo_joints=robot.servo_joints,
                   joint_names=list(robot.joint_names))


def simulate(job: Job, theta0: np.ndarray | None = None, baseline: bool = False,
             diagnostics: str = "full", baseline_k: float | None = None, plant: Robot | None = None,
             fast: bool = True) -> SimResult:
    """Run ``job`` offline; every cycle is recorded. ``plant``: the arm's own model (see module docstring).
    ``fast``: with full diagnostics, run the whole job in one compiled call where it applies
    (:mod:`rakcd.simfast`); False always steps the numpy reference."""
    if baseline:
        params = replace(job.params, baseline=True,
                         baseline_k=baseline_k if baseline_k is not None else job.params.baseline_k)
        job = replace(job, params=params)
    if diagnostics == "full" and job.params.backend == "compiled":
        job = replace(job, params=replace(job.params, backend="auto"))
    run = JobRun(job, theta0, diagnostics=diagnostics)
    if plant is not None:
        plant_posture = replace(job, robot=plant).posture()
        run.controller.use_plant(plant_posture)
        run.x0 = plant_posture.x(run.q)
        run.trajectory.bind(run.x0)
    steps = int(math.ceil(job.duration / run.period - 1e-9))
    if fast and plant is None and diagnostics == "full" and fast_applicable(job):
        res = _simulate_fast(job, run, steps, baseline)
        if res is not None:
            return res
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
    res.summary["inversions"] = ctrl.inversions
    res.summary["jacobian_update"] = job.params.jacobian_update
    if plant is not None:
        res.summary["plant"] = plant.name
        res.summary["plant_offset_at_start"] = [float(v) for v in (run.x0 - ctrl.x0) * _user_scale(job.row_units)[0]]
    return res


def _simulate_fast(job: Job, run: JobRun, steps: int, baseline: bool) -> SimResult | None:
    """The whole run compiled, diagnostics vectorised afterwards (:mod:`rakcd.simfast`)."""
    from .simfast import run_fast

    wall0 = time.perf_counter()
    out = run_fast(run, steps)
    if out is None:
        return None
    tel, inversions, diverged = out
    wall = time.perf_counter() - wall0
    cycles = len(tel["t"])
    tel["compute_us"] = np.full(cycles, wall * 1e6 / max(cycles, 1))   # the run's mean: no per-cycle clock
    res = SimResult(job=job, label="baseline" if baseline else "adaptive", telemetry=tel)
    res.summary = summarize(job, tel, run, wall, float(tel["t"][-1]) if diverged else None)
    res.summary["inversions"] = inversions
    res.summary["jacobian_update"] = job.params.jacobian_update
    res.summary["path"] = "compiled run, vectorised diagnostics"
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
        if "inversions" in s:
            out.append(f"  pseudoinverse updates  {s['inversions']} ({s['jacobian_update']})")
        if "plant" in s:
            off = ", ".join(f"{v:.2f}" for v in s["plant_offset_at_start"])
            out.append(f"  plant                  {s['plant']}; X(0) plant - model: {off} (mm / deg)")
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


def _with_overrides(job: Job, args: argparse.Namespace) -> Job:
    """The job with the controller options given on the command line (user units -> SI)."""
    kw: dict = {}
    if args.jacobian_update:
        kw["jacobian_update"] = args.jacobian_update
    if args.event_threshold_mm_s is not None:
        kw["event_threshold_m_s"] = args.event_threshold_mm_s / 1000.0
    if args.event_threshold_deg_s is not None:
        kw["event_threshold_rad_s"] = math.radians(args.event_threshold_deg_s)
    if not kw:
        return job
    params = replace(job.params, **kw)
    params.validate()
    return replace(job, params=params)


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
    ap.add_argument("--jacobian-update", choices=("periodic", "event"), help="override the job's controller.jacobian_update")
    ap.add_argument("--event-threshold-mm-s", type=float, metavar="V", help="event trigger threshold, length rows (mm/s)")
    ap.add_argument("--event-threshold-deg-s", type=float, metavar="V", help="event trigger threshold, angle rows (deg/s)")
    ap.add_argument("--perturb-mm", type=float, default=0.0, metavar="L",
                    help="plant model: every link length off by L mm (random sign)")
    ap.add_argument("--perturb-deg", type=float, default=0.0, metavar="A",
                    help="plant model: every joint offset off by A deg (random sign)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the perturbation's signs (default 0)")
    args = ap.parse_args(argv)
    try:
        job = load_job(args.job, default_robot=args.robot)
        job = _with_overrides(job, args)
        theta0 = np.radians(args.start_deg) if args.start_deg else None
        plant = None
        if args.perturb_mm or args.perturb_deg:
            if args.perturb_mm < 0 or args.perturb_deg < 0:
                raise RunError("--perturb-mm and --perturb-deg are tolerances: give them >= 0")
            plant = perturbed_robot(job.robot, args.perturb_mm, args.perturb_deg, args.seed)
        results = [simulate(job, theta0, plant=plant)]
        if args.baseline:
            results.append(simulate(job, theta0, baseline=True, baseline_k=args.baseline_k, plant=plant))
    except (JobError, RunError, ControllerError) as exc:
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
