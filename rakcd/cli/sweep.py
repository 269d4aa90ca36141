"""`rakc sweep`: a grid or a Monte Carlo of offline runs of one job, on this machine or a Dask cluster.

The points and the rows are rakcd/offline/sweep.py (pure); here: the command line, the executors and the
files. Each point is one ``rakcd.offline.simulate.simulate`` of the job with the point's parameters
(:func:`evaluate`, a module-level function, so a worker process imports it by name).

- ``--workers N`` (default 1): joblib on this machine (loky processes; 1 runs in this process).
- ``--dask ADDRESS``: the points go to a running Dask scheduler (``dask scheduler`` on one machine,
  ``dask worker ADDRESS`` on each of the others, every one with rakcd installed), submitted as
  futures and gathered as they complete; ``--dask local:N`` starts a local cluster of N worker
  processes for the run (``local:0``: threads in this process).

Progress (points done, failed, diverged, the elapsed time) goes to stderr while it runs. The
table: CSV (``--out DIR``: sweep.csv, sweep.parquet when pyarrow is installed, summary.png) or
JSON on stdout (``--json``); without either the CSV is printed. Exit status: 0 done (diverged
points are results, not errors), 1 a local file, 2 usage (or the sweep extra missing), 5 every
point failed to run.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from rakcd.cli.common import ExitCode, LocalError, UsageError
from rakcd.core.job.errors import JobError
from rakcd.io.jobs import load_job
from rakcd.offline.simulate import perturbed_robot, simulate
from rakcd.offline.sweep import (WORST_MM, SweepError, columns, failed_row, job_for, parse_axis, points,
                                 result_row)


def evaluate(job: Any, point: dict[str, float]) -> dict[str, Any]:
    """One point of the sweep: its run offline, as a table row (rakcd.offline.sweep.result_row)."""

    try:
        pjob, theta0 = job_for(job, point)
        plant = None
        if point.get("perturb_mm") or point.get("perturb_deg"):
            plant = perturbed_robot(job.robot, point.get("perturb_mm", 0.0), point.get("perturb_deg", 0.0),
                                    int(point.get("seed", 0)))
        with np.errstate(all="ignore"):           # a diverging point overflows on its way: a result
            res = simulate(pjob, theta0, plant=plant)
    except (SweepError, ValueError) as exc:
        return failed_row(point, str(exc))
    return result_row(point, res.summary)


def run_local(job: Any, pts: list[dict], workers: int) -> Iterator[dict]:
    """The rows as they complete, on this machine (joblib; ``workers`` 1: in this process)."""
    if workers <= 1:
        for p in pts:
            yield evaluate(job, p)
        return
    from joblib import Parallel, delayed

    try:
        yield from Parallel(n_jobs=workers, return_as="generator_unordered")(delayed(evaluate)(job, p) for p in pts)
    finally:                                       # loky keeps its workers for reuse: end them now
        from joblib.externals.loky import get_reusable_executor
        get_reusable_executor().shutdown(wait=True)


def run_dask(job: Any, pts: list[dict], address: str) -> Iterator[dict]:
    """The rows as they complete, on a Dask cluster (``local:N``: a local one for this run)."""
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if address.startswith("local:"):
        n = int(address.split(":", 1)[1] or 1)
        cluster = (LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
                   if n == 0 else LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               dashboard_address=None))
        client = Client(cluster)
    else:
        client = Client(address)
    try:
        jf = client.scatter(job, broadcast=True)
        futures = client.map(evaluate, [jf] * len(pts), pts, pure=False)
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _progress(rows: Iterable[dict], total: int, stream: Any = None) -> list[dict]:
    """Collect the rows, one progress line per row on ``stream`` (stderr; redrawn on a terminal)."""
    stream = sys.stderr if stream is None else stream
    out: list[dict] = []
    t0 = time.monotonic()
    tty = stream.isatty()
    for row in rows:
        out.append(row)
        bad = sum(1 for r in out if str(r.get("diverged_kind", "")).startswith("error"))
        div = sum(1 for r in out if r.get("diverged")) - bad
        line = (f"rakc sweep: {len(out)}/{total} points, {div} diverged, {bad} failed, "
                f"{time.monotonic() - t0:.1f} s")
        print(("\r" + line) if tty else line, end="" if tty else "\n", file=stream, flush=True)
    if tty:
        print(file=stream)
    return out


def _csv_text(rows: list[dict], cols: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k, "")) for k in cols})
    return buf.getvalue()


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def write_out(rows: list[dict], cols: list[str], out: Path, axes: list[str],
              monte_carlo: Iterable[str] = ()) -> list[Path]:
    """sweep.csv, sweep.parquet (when pyarrow is installed) and summary.png in ``out``
    (``axes`` the swept ones, ``monte_carlo`` those of them drawn: :func:`summary_plot`)."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "sweep.csv"]
    files[0].write_text(_csv_text(rows, cols))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        table = pa.table({c: [_parquet_value(r.get(c)) for r in rows] for c in cols})
        pq.write_table(table, out / "sweep.parquet")
        files.append(out / "sweep.parquet")
    fig = summary_plot(rows, axes, out / "summary.png", monte_carlo)
    if fig is not None:
        files.append(fig)
    return files


def _parquet_value(v: Any) -> Any:
    return None if v == "" else v


def log_axis(values: list[Any]) -> bool:
    """Whether an axis is drawn on a log scale: its distinct values all positive, spanning at least
    a factor 4, and spaced geometrically: their steps more even in log than in linear terms (a grid
    such as alpha 1e7,1e8,..,1e11 or 1,2,5,10,20; two values: a factor 10 or more)."""
    xs = sorted({float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)})
    if len(xs) < 2 or xs[0] <= 0 or xs[-1] < 4 * xs[0]:
        return False
    if len(xs) == 2:
        return xs[1] >= 10 * xs[0]
    lin = np.diff(xs)
    log = np.diff(np.log(xs))
    return float(np.std(log) / np.mean(log)) < float(np.std(lin) / np.mean(lin))


def summary_plot(rows: list[dict], axes: list[str], path: Path,
                 monte_carlo: Iterable[str] = ()) -> Path | None:
    """:func:`summary_figure` written to ``path`` (PNG); None without matplotlib (the plots extra)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig = summary_figure(rows, axes, monte_carlo)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary_figure(rows: list[dict], axes: list[str], monte_carlo: Iterable[str] = ()) -> Any:
    """The worst length error (mm, log scale) against each swept axis, diverged points in red; a
    grid axis spaced geometrically (:func:`log_axis`) on a log scale, a ``monte_carlo`` axis
    (drawn uniformly) on a linear one. A grid of two axes also gets a heatmap of it (a cell per
    grid point, labelled by value; the worst of a point's draws). A matplotlib Figure."""
    import matplotlib.pyplot as plt

    axes = [a for a in axes if a != "seed"] or ["point"]
    drawn = set(monte_carlo)
    grid_axes = [a for a in axes if a not in drawn and a != "point"]
    heat = len(grid_axes) == 2
    panels = len(axes) + (1 if heat else 0)
    fig, ax = plt.subplots(1, panels, figsize=(4.2 * panels, 3.6), squeeze=False)
    for a, name in zip(ax[0], axes):
        xs = [r.get(name, i) if name != "point" else i for i, r in enumerate(rows)]
        ys = [r.get(WORST_MM, math.nan) for r in rows]
        ok = [not r.get("diverged") for r in rows]
        a.scatter([x for x, k in zip(xs, ok) if k], [y for y, k in zip(ys, ok) if k], s=18, label="tracked")
        a.scatter([x for x, k in zip(xs, ok) if not k], [min(y, 1e4) if y == y else 1e4 for y, k in zip(ys, ok) if not k],
                  s=18, c="tab:red", marker="x", label="diverged")
        a.set_yscale("log")
        if name in grid_axes and log_axis(xs):
            a.set_xscale("log")
        a.set_xlabel(name + (" (0 = never)" if name == "tj_ms" else ""))
        a.set_ylabel("max |e| of length rows (mm)")
        a.grid(True, which="both", alpha=0.3)
    if heat:
        _heatmap(ax[0][-1], rows, grid_axes)
    ax[0][0].legend(fontsize=8)
    fig.suptitle(f"rakc sweep: {len(rows)} points")
    fig.tight_layout()
    return fig


def _heatmap(a: Any, rows: list[dict], axes: list[str]) -> None:
    """log10 of the worst length error (mm) over the grid of two axes (the worst of a cell's
    rows; a diverged one counts as 1e4 mm); cells with a diverged row marked x."""
    xa, ya = axes
    xs = sorted({r.get(xa) for r in rows if r.get(xa) is not None})
    ys = sorted({r.get(ya) for r in rows if r.get(ya) is not None})
    grid = np.full((len(ys), len(xs)), np.nan)
    diverged: set[tuple[int, int]] = set()
    for r in rows:
        if r.get(xa) in xs and r.get(ya) in ys:
            v = r.get(WORST_MM, math.nan)
            j, i = xs.index(r[xa]), ys.index(r[ya])
            cell = math.log10(min(v, 1e4)) if v == v and v > 0 else 4.0
            grid[i, j] = cell if np.isnan(grid[i, j]) else max(grid[i, j], cell)
            if r.get("diverged"):
                diverged.add((i, j))
    for i, j in sorted(diverged):
        a.text(j, i, "x", ha="center", va="center", color="tab:red")
    im = a.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    a.set_xticks(range(len(xs)), [f"{v:g}" for v in xs], rotation=45, fontsize=7)
    a.set_yticks(range(len(ys)), [f"{v:g}" for v in ys], fontsize=7)
    a.set_xlabel(xa)
    a.set_ylabel(ya)
    a.figure.colorbar(im, ax=a, label="log10 max |e| (mm)")


def cmd_sweep(args: argparse.Namespace) -> int:
    try:
        grid = dict(parse_axis(s) for s in args.grid)
        mc = dict(parse_axis(s, monte_carlo=True) for s in args.mc)
        pts = points(grid, mc or None, args.samples, args.seed)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    if args.workers < 1:
        raise UsageError("--workers must be >= 1")
    try:
        if args.dask:
            import dask.distributed  # noqa: F401
        elif args.workers > 1:
            import joblib  # noqa: F401
    except ImportError as exc:
        raise UsageError(f"{exc.name} is missing: install the sweep extra (pip install 'rakcd[sweep]')") from None

    try:
        job = load_job(args.job, default_robot=args.robot)
    except (JobError, OSError) as exc:
        raise LocalError(f"{args.job}: {exc}") from None
    source = run_dask(job, pts, args.dask) if args.dask else run_local(job, pts, args.workers)
    rows = _progress(source, len(pts))
    order = {json.dumps(p, sort_keys=True): i for i, p in enumerate(pts)}
    rows.sort(key=lambda r: order.get(json.dumps({k: r[k] for k in pts[0]}, sort_keys=True), 0) if pts[0] else 0)
    cols = columns(rows)
    if args.out:
        try:
            for f in write_out(rows, cols, Path(args.out), [a for a in cols if a in set(grid) | set(mc)], mc):
                print(f, file=sys.stderr if args.json else sys.stdout)
        except OSError as exc:
            raise LocalError(f"cannot write {args.out}: {exc}") from None
    if args.json:
        print(json.dumps([{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
                          for r in rows], indent=2))
    elif not args.out:
        sys.stdout.write(_csv_text(rows, cols))
    if rows and all(str(r.get("diverged_kind", "")).startswith("error") for r in rows):
        return ExitCode.FAULT
    return ExitCode.OK
