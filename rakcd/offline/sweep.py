"""Parameter studies of a job (``rakc sweep``): the points of a grid or a Monte Carlo, a job for
each point, and the table row of each result.

Pure (no files, no processes): the command line, the executors (joblib on this machine, Dask on
a cluster) and the files are rakcd/cli/sweep.py. A sweep varies, around one job, any of the
:data:`AXES` (user units, labelled in the name): the gains, T_J, the event trigger's thresholds,
the start pose and the plant's model error. A grid is the product of each axis's
values; a Monte Carlo draws ``samples`` points, each axis uniform in its [low, high], from
``numpy.random.default_rng(seed)``; both together: every grid point with every draw. A point's
``seed`` (the signs of the start offsets and of the model perturbation) is its draw's index
unless the sweep sets it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np

from rakcd.core import columns as cols
from rakcd.errors import RakcdError

#: the axes a sweep may vary (user units; what each sets: :data:`rakcd.core.columns.SWEEP_AXES`)
AXES: tuple[str, ...] = tuple(c.name for c in cols.SWEEP_AXES)


class SweepError(RakcdError, ValueError):
    """A sweep specification that makes no sense (unknown axis, bad value)."""


def _number(name: str, text: str) -> float:
    if name == "tj_ms" and text.strip().lower() == "never":
        return 0.0
    try:
        v = float(text)
    except ValueError:
        raise SweepError(f"{name}: {text!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise SweepError(f"{name}: {text!r} must be a finite number >= 0")
    return v


def parse_axis(spec: str, monte_carlo: bool = False) -> tuple[str, list[float]]:
    """``NAME=V1,V2,...`` (grid) or ``NAME=LOW:HIGH`` (Monte Carlo) -> (name, values | [low, high])."""
    name, sep, rest = spec.partition("=")
    name = name.strip()
    if not sep or not rest.strip():
        raise SweepError(f"{spec!r}: give NAME={'LOW:HIGH' if monte_carlo else 'V1,V2,...'}")
    if name not in AXES:
        raise SweepError(f"{name!r} is not an axis: {', '.join(AXES)}")
    if monte_carlo:
        lo, sep2, hi = rest.partition(":")
        if not sep2:
            raise SweepError(f"{spec!r}: a Monte Carlo axis is NAME=LOW:HIGH")
        a, b = _number(name, lo), _number(name, hi)
        if b < a:
            raise SweepError(f"{spec!r}: LOW must not exceed HIGH")
        return name, [a, b]
    return name, [_number(name, v) for v in rest.split(",")]


def points(grid: dict[str, list[float]], monte_carlo: dict[str, list[float]] | None = None,
           samples: int = 0, seed: int = 0) -> list[dict[str, float]]:
    """Every point of the sweep: the grid's product, each with every Monte Carlo draw."""
    names = list(grid)
    base = [dict(zip(names, vals)) for vals in itertools.product(*(grid[n] for n in names))] or [{}]
    if not monte_carlo:
        return base
    if samples < 1:
        raise SweepError("a Monte Carlo needs --samples N >= 1")
    rng = np.random.default_rng(seed)
    draws = []
    for k in range(samples):
        d = {n: float(rng.uniform(lo, hi)) for n, (lo, hi) in monte_carlo.items()}
        d.setdefault("seed", float(seed + k))
        draws.append(d)
    return [{**g, **d} for g in base for d in draws]


def job_for(job: Any, point: dict[str, float]) -> tuple[Any, np.ndarray | None]:
    """The job of one point (its controller parameters set) and its start joints (rad; None:
    the job's own). Raises SweepError for a point the job cannot take."""
    kw: dict[str, Any] = {}
    for name in ("kp", "k0", "alpha", "sigma", "gamma"):
        if name in point:
            kw[name] = float(point[name])
    if "tj_ms" in point:
        kw["jacobian_period"] = None if point["tj_ms"] == 0 else point["tj_ms"] / 1000.0
    if "event_mm_s" in point or "event_deg_s" in point:
        kw.update(jacobian_update="event", jacobian_period=None)
        if "event_mm_s" in point:
            kw["event_threshold_m_s"] = point["event_mm_s"] / 1000.0
        if "event_deg_s" in point:
            kw["event_threshold_rad_s"] = math.radians(point["event_deg_s"])
    params = replace(job.params, **kw)
    try:
        params.validate()
    except ValueError as exc:
        raise SweepError(f"point {point}: {exc}") from None
    theta0 = None
    if point.get("start_offset_deg"):
        if job.theta0 is None:
            raise SweepError("start_offset_deg needs a job with start_deg")
        rng = np.random.default_rng(int(point.get("seed", 0)))
        theta0 = job.theta0 + math.radians(point["start_offset_deg"]) * rng.choice([-1.0, 1.0], size=job.theta0.shape)
    return replace(job, params=params), theta0


#: the result columns of every row, after the point's own (then one per posture row)
RESULT_COLUMNS = [c.name for c in cols.SWEEP_RESULTS if "<row>" not in c.name]
#: the column of the worst length error (mm), what the summary figure plots
WORST_MM = "err_cmd_mm_max"


def result_row(point: dict[str, float], summary: dict) -> dict[str, Any]:
    """One table row: the point, then the run's figures (user units), one column per component
    (``err_cmd_<row>_<unit>_max``, :mod:`rakcd.core.columns`)."""
    row: dict[str, Any] = dict(point)
    comps = summary["components"]
    for unit, key in (("mm", WORST_MM), ("deg", "err_cmd_deg_max")):
        cs = [c for c in comps if c["unit"] == unit]
        worst = max(cs, key=lambda c: c["max_abs_error"]) if cs else None
        row[key] = worst["max_abs_error"] if worst else math.nan
        row[key + "_row"] = worst["name"] if worst else ""
    mm = [c["mean_abs_error"] for c in comps if c["unit"] == "mm"]
    row["err_cmd_mm_mean"] = max(mm) if mm else math.nan
    row["inversions"] = summary.get("inversions", 0)
    row["max_h_norm"] = summary["max_h_norm"] if summary["max_h_norm"] is not None else math.nan
    speed = summary["max_joint_speed_deg_s"]
    row["max_joint_speed_deg_s"] = math.nan if speed is None else speed   # diverged: NaN
    row["diverged"] = bool(summary["diverged"])
    reason = summary.get("diverged_reason") or {}
    row["diverged_kind"] = reason.get("kind", "")
    row["diverged_at_s"] = summary["diverged_at_s"] if summary["diverged"] else math.nan
    row[cols.WALL] = summary["wall_s"]
    keys = cols.row_keys([c["name"] for c in comps], [c["unit"] for c in comps])
    for key, c in zip(keys, comps):
        row[f"{cols.ERR_CMD}_{key}_max"] = c["max_abs_error"]
    return row


def failed_row(point: dict[str, float], why: str) -> dict[str, Any]:
    """The row of a point whose run could not be built (the reason in ``diverged_kind``)."""
    row: dict[str, Any] = dict(point)
    row.update({k: math.nan for k in RESULT_COLUMNS})
    row.update(err_cmd_mm_max_row="", err_cmd_deg_max_row="", diverged=True, diverged_kind=f"error: {why}")
    return row


def columns(rows: list[dict[str, Any]]) -> list[str]:
    """The table's columns: the axes swept (in AXES order), the results, then the components."""
    keys = {k for r in rows for k in r}
    axes = [a for a in AXES if a in keys]
    comps = sorted(k for k in keys if k not in AXES and k not in RESULT_COLUMNS)
    return axes + RESULT_COLUMNS + comps
