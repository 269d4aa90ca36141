"""`rakc sim`: simulate jobs offline with the controller core (no daemon, no servo).

The command line, the table and the files; the simulation itself is rakcd/offline/simulate.py (pure).
One job prints its figures component by component; several jobs print one table, a row per run.
``--json`` prints the summaries as JSON on stdout instead (a list, one object per run), ``--out
DIR`` writes each run's summary, telemetry and figures under DIR, as everywhere in `rakc`
(docs/CLI.md). Exit status: 0 every run tracked, 1 a local file could not be read or written
(or the job in it is invalid; the other jobs still run), 2 a usage error, 5 a run diverged (the
reason is printed).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from rakcd.cli.common import ExitCode
from rakcd.core import columns as cols
from rakcd.core.controller.params import ControllerError
from rakcd.core.job.errors import JobError
from rakcd.core.motion.runs import RunError
from rakcd.io.jobs import load_job
from rakcd.offline.report import write_plots
from rakcd.offline.simulate import perturbed_robot, simulate

EXAMPLE = """examples:
  $ rakc sim examples/ex1_case_a_100ms.yaml
  $ rakc sim examples/ex*.yaml                    # one table, a row per job
  $ rakc sim examples/ex1_case_a_100ms.yaml --baseline --out out/   # summary, CSV, figures
  $ rakc sim examples/ex2_spiral_circle.yaml --json | jq '.[0].components'
"""


def build_sim_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="rakc sim", description="Run jobs offline (no daemon, no arm) and print their tracking figures.",
        epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("jobs", nargs="+", metavar="JOB", help="job files (.yaml, or .csv of samples)")
    ap.add_argument("--json", action="store_true", help="print the summaries as JSON (a list, one per run) instead of the table")
    ap.add_argument("--out", metavar="DIR", help="write each run's summary.json, telemetry.csv and figures under DIR/JOB[-baseline]/")
    ap.add_argument("--telemetry", metavar="FILE", help="one job: write every cycle to FILE (.csv or .npz)")
    ap.add_argument("--baseline", action="store_true", help="also run fixed K = k I with an exact pseudoinverse every cycle")
    ap.add_argument("--no-accel-limit", action="store_true",
                    help="the paper's law as written: set-points not bounded by the joints' acceleration "
                         "limits (the daemon always bounds them)")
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
    return ap


def cmd_sim(args: argparse.Namespace) -> int:
    return sim_main(list(args.sim_args))


def _with_overrides(job, args: argparse.Namespace):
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


def _err(msg: str) -> None:
    print(f"rakc sim: {msg}", file=sys.stderr)


def sim_main(argv: list[str] | None = None) -> int:
    """``rakc sim JOB... [options]``; returns the exit status (docs/CLI.md)."""
    ap = build_sim_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else ExitCode.USAGE
    if args.perturb_mm < 0 or args.perturb_deg < 0:
        _err("--perturb-mm and --perturb-deg are tolerances: give them >= 0")
        return ExitCode.USAGE
    if args.telemetry and (len(args.jobs) > 1 or args.baseline):
        _err("--telemetry writes one run: give one job without --baseline (or use --out DIR)")
        return ExitCode.USAGE


    results, failed = [], 0
    for path in args.jobs:
        try:
            job = _with_overrides(load_job(path, default_robot=args.robot), args)
            theta0 = np.radians(args.start_deg) if args.start_deg else None
            plant = perturbed_robot(job.robot, args.perturb_mm, args.perturb_deg, args.seed) \
                if (args.perturb_mm or args.perturb_deg) else None
            shape = not args.no_accel_limit
            runs = [simulate(job, theta0, plant=plant, shape=shape)]
            if args.baseline:
                runs.append(simulate(job, theta0, baseline=True, baseline_k=args.baseline_k, plant=plant,
                                     shape=shape))
        except (JobError, RunError, ControllerError, OSError) as exc:
            _err(f"{path}: {exc}")                  # the other jobs still run; exit status 1
            failed += 1
            continue
        for r in runs:
            r.summary["file"] = str(path)
        results += runs
    if not results:
        return ExitCode.OTHER
    if args.json:
        print(json.dumps([r.summary for r in results], indent=2))
    elif len(args.jobs) == 1:
        print(format_details(results))
    else:
        print(format_table(results))
    try:
        if args.telemetry:
            write_telemetry(results[0], Path(args.telemetry))
        if args.out:
            for f in write_out(results, Path(args.out)):
                print(f, file=sys.stderr if args.json else sys.stdout)
    except OSError as exc:
        _err(f"cannot write: {exc}")
        return ExitCode.OTHER
    if failed:
        return ExitCode.OTHER
    return ExitCode.FAULT if any(r.summary["diverged"] for r in results) else ExitCode.OK


def _diverged_text(s: dict) -> str:
    if not s["diverged"]:
        return "no"
    why = (s.get("diverged_reason") or {}).get("text", "")
    return f"yes at t = {s['diverged_at_s']:.3f} s" + (f": {why}" if why else "")


def format_details(results: list) -> str:
    """One job (and its baseline): the figures component by component."""
    out = []
    for res in results:
        s = res.summary
        out.append(f"{s['job']}  [{res.label}]  robot {s['robot']}")
        x0 = ", ".join(f"{p['name']} {p['value']:.2f} {p['unit']}" for p in s.get("initial_posture") or [])
        if x0:
            out.append(f"  initial posture X(0)   {x0}")
        for w in s.get("warnings") or []:
            out.append(f"  warning: {w}")
        out.append(f"  {'component':<12} {'max |e|':>10} {'mean |e|':>10}")
        for c in s["components"]:
            out.append(f"  {c['name'] + ' (' + c['unit'] + ')':<12} {c['max_abs_error']:>10.3f} {c['mean_abs_error']:>10.3f}")
        speed = s["max_joint_speed_deg_s"]
        out.append(f"  max joint speed        {'-' if speed is None else f'{speed:.1f}'} deg/s")
        if s.get("max_accel_ratio") is not None:
            out.append(f"  max set-point accel    {s['max_accel_ratio']:.2f} x the joint's limit")
        elif s.get("model_accel_limits") is False:   # offline unbounded; the daemon bounds it
            out.append("  max set-point accel    - (the robot model has no acceleration limits: not "
                       "bounded offline; the daemon bounds the stream by the servo's declared ones)")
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
        out.append(f"  diverged               {_diverged_text(s)}")
        out.append(f"  cycles                 {s['cycles']}")
        cu = s["compute_us"]
        if cu:
            what = "mean (one compiled call)" if s.get("path") else f"median {cu['median']:.1f} us, p99"
            out.append(f"  compute per cycle      {what} {cu['p99']:.1f} us")
        out.append(f"  wall time              {s['wall_s']:.3f} s  (real-time factor {s['real_time_factor']:.1f}x)")
        out.append("")
    return "\n".join(out)


def _speed(s: dict) -> str:
    """The run's largest joint speed (deg/s), "-" for a diverged run."""
    v = s.get("max_joint_speed_deg_s")
    return "-" if v is None else f"{v:.1f}"


def _worst(s: dict, unit: str) -> str:
    comps = [c for c in s["components"] if c["unit"] == unit]
    if not comps:
        return "-"
    c = max(comps, key=lambda c: c["max_abs_error"])
    return f"{c['max_abs_error']:.3f} ({c['name']})"


def format_table(results: list) -> str:
    """Several jobs: one row per run (worst length and angle component), then why any diverged."""
    head = (f"{'job':<28} {'law':<8} {'max|e| mm (row)':>16} {'max|e| deg (row)':>17} {'joint deg/s':>11} "
            f"{'||H|| max':>9} {'inv':>4} {'diverged':>9} {'real time':>10}")
    lines = [head]
    notes = []
    for res in results:
        s = res.summary
        name = Path(s["file"]).stem if s.get("file") else s["job"]
        h = f"{s['max_h_norm']:.3f}" if s["max_h_norm"] is not None else "-"
        div = f"{s['diverged_at_s']:.3f} s" if s["diverged"] else "no"
        lines.append(f"{name[:28]:<28} {res.label:<8} {_worst(s, 'mm'):>16} {_worst(s, 'deg'):>17} "
                     f"{_speed(s):>11} {h:>9} {s.get('inversions', 0):>4} {div:>9} "
                     f"{s['real_time_factor']:>9.0f}x")
        if s["diverged"]:
            notes.append(f"{name} [{res.label}] diverged at t = {s['diverged_at_s']:.3f} s: "
                         f"{(s.get('diverged_reason') or {}).get('text', '')}")
    return "\n".join(lines + ([""] + notes if notes else []))


def telemetry_table(res) -> tuple[list[str], np.ndarray]:
    """A run's cycles as the CSV's (header, rows): the columns of a run's telemetry
    (:mod:`rakcd.core.columns`) that an offline run has, SI units, one row per cycle."""
    tel = res.telemetry
    n = tel["q"].shape[1]
    keys = cols.row_keys(res.job.row_names, res.job.row_units)
    cycle = np.arange(1, len(tel["t"]) + 1)
    head = ([cols.CYCLE, cols.T] + cols.numbered(cols.Q_CMD, n) + cols.numbered(cols.QD_CMD, n)
            + [name for kind in (cols.XD, cols.X, cols.ERR_CMD) for name in cols.posture_names(kind, keys)]
            + list(cols.DIAGNOSTICS) + [cols.COMPUTE])
    # t reached after the cycle, as the loop writes it: an offline run is never time-scaled
    data = np.column_stack([cycle, cycle * res.job.params.period, tel["q"][1:], tel["qd"],
                            tel["xd"], tel["x"], tel["err_cmd"]]
                           + [tel[k] for k in cols.DIAGNOSTICS] + [tel[cols.COMPUTE]])
    return head, data


def write_telemetry(res, path: Path) -> None:
    """Every cycle, CSV (:func:`telemetry_table`) or NPZ (the run's arrays) by suffix (SI)."""
    if path.suffix == ".npz":
        tel = res.telemetry
        np.savez_compressed(path, row_names=np.array(res.job.row_names), row_units=np.array(res.job.row_units),
                            **tel)
        return
    head, data = telemetry_table(res)
    fmt = ["%d"] + ["%.9g"] * (len(head) - 1)
    np.savetxt(path, data, delimiter=",", header=",".join(head), comments="", fmt=fmt)


def write_out(results: list, out: Path) -> list[Path]:
    """Per run, DIR/JOB[-baseline]/: summary.json, telemetry.csv and the figures (rakcd.offline.report;
    without the 'plots' extra the figures are left out, saying so)."""
    files: list[Path] = []
    plots = True
    for res in results:
        stem = Path(res.summary.get("file") or res.job.name).stem + ("-baseline" if res.label == "baseline" else "")
        d = out / stem
        d.mkdir(parents=True, exist_ok=True)
        (d / "summary.json").write_text(json.dumps(res.summary, indent=2))
        write_telemetry(res, d / "telemetry.csv")
        tel = dict(res.telemetry)
        tel["row_names"], tel["row_units"] = res.job.row_names, res.job.row_units
        figs: list = []
        if plots:
            try:
                figs = write_plots(tel, d, robot=res.job.robot, title=res.job.name)
            except ImportError as exc:           # the plots extra (matplotlib) is not installed
                print(f"rakc sim: no figures: {exc}", file=sys.stderr)
                plots = False
        files += [d / "summary.json", d / "telemetry.csv"] + [Path(f) for f in figs]
    return files


if __name__ == "__main__":  # pragma: no cover
    sys.exit(sim_main())
