"""`rakc telemetry` and `rakc report`: a run's recorded rows, their summary, CSV, MCAP and figures."""
from __future__ import annotations

import argparse
import csv
import io
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rakcd.cli import render
from rakcd.cli.common import TELEMETRY_PAGE, ExitCode, LocalError, _client, _err, _print_json, _request, _run_id_arg
from rakcd.core.job.errors import JobError
from rakcd.core.robots import RobotError
from rakcd.daemon.service.telemetry import mcapfile
from rakcd.daemon.service.telemetry.csvfile import header_names
from rakcd.io.jobs import load_job
from rakcd.io.robots import load_robot
from rakcd.offline.report import write_plots


def fetch_telemetry(args: argparse.Namespace, run_id: Any
                    ) -> tuple[list[str], list[list[Any]], dict[str, Any]]:
    """All telemetry rows of a run, page by page over one connection.

    Returns (columns, rows, info): info is the rest of the daemon's last answer (outcome, and
    `row_names`/`row_units` when the daemon publishes them).
    """
    columns: list[str] = []
    rows: list[list[Any]] = []
    info: dict[str, Any] = {}
    with _client(args) as c:
        offset = 0
        while True:
            res = c.request("telemetry", run_id=run_id, offset=offset, limit=TELEMETRY_PAGE)
            columns = list(res.get("columns") or columns)
            page = res.get("rows") or []
            rows.extend(page)
            offset += len(page)
            info = {k: v for k, v in res.items() if k not in ("columns", "rows")}
            total = res.get("total")
            if not page or (isinstance(total, int) and offset >= total):
                break
    return columns, rows, info


def _row_labels(args: argparse.Namespace, info: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Posture row names and units: from --job FILE, else from the daemon's answer, else none."""
    if getattr(args, "job", None):
        return _job_rows(args.job)
    names, units = info.get("row_names"), info.get("row_units")
    if isinstance(names, list) and isinstance(units, list) and len(names) == len(units):
        return [str(n) for n in names], [str(u) for u in units]
    return [], []


def _flat(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> tuple[list[str], list[list[Any]]]:
    """Expand list-valued cells into `name[i]` columns (for CSV)."""
    if not rows:
        return list(columns), []
    widths = [len(c) if isinstance(c, list) else 0 for c in rows[0]]
    head: list[str] = []
    for name, w in zip(columns, widths):
        head += [f"{name}[{i}]" for i in range(w)] if w else [name]
    out = []
    for r in rows:
        flat: list[Any] = []
        for cell, w in zip(r, widths):
            if w:
                cell = list(cell) if isinstance(cell, list) else [cell]
                flat += (cell + [None] * w)[:w]
            else:
                flat.append(cell)
        out.append(flat)
    return head, out


_INDEXED = re.compile(r"^(?P<base>.+?)_(?P<i>\d+)$")


def telemetry_arrays(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> dict[str, Any]:
    """Telemetry as {name: numpy array}, SI units as stored, for summaries and plots.

    Flattened columns `<name>_1..<name>_k` (the daemon's file format: `err_cmd_1..`,
    `err_meas_1..`, `q_cmd_1..`) and list-valued cells both become one 2-D array `<name>` (rows
    x k); `q_cmd` is also published as `q` (what the plots expect).
    Missing values are NaN.
    """
    out: dict[str, Any] = {}
    groups: dict[str, list[tuple[int, int]]] = {}
    for i, name in enumerate(columns):
        m = _INDEXED.match(name)
        if m:
            groups.setdefault(m.group("base"), []).append((int(m.group("i")), i))
            continue
        col = [r[i] if i < len(r) else None for r in rows]
        if col and isinstance(col[0], list):
            out[name] = np.asarray(col, dtype=float)
            continue
        try:
            out[name] = np.asarray([np.nan if v is None else v for v in col], dtype=float)
        except (TypeError, ValueError):
            out[name] = np.asarray(col, dtype=object)
    for base, members in groups.items():
        members.sort()
        cols = []
        for _, i in members:
            cols.append([np.nan if (i >= len(r) or r[i] is None) else r[i] for r in rows])
        out[base] = np.asarray(cols, dtype=float).T.reshape(len(rows), len(members))
    if "q_cmd" in out and "q" not in out:
        out["q"] = out["q_cmd"]
    return out


def _job_rows(job_file: str | None) -> tuple[list[str], list[str]]:
    """Posture row names and units (m or rad) of a local job file, or ([], [])."""
    if not job_file:
        return [], []
    try:
        job = load_job(job_file)
    except JobError as exc:
        raise LocalError(str(exc)) from None
    except OSError as exc:
        raise LocalError(f"cannot read {job_file}: {exc.strerror}") from None
    return list(job.row_names), list(job.row_units)


def cmd_telemetry(args: argparse.Namespace) -> int:
    run_id = _run_id_arg(args, args.run_id)
    columns, rows, info = fetch_telemetry(args, run_id)
    if args.json:
        named = header_names(columns, info.get("row_names"), info.get("row_units"))
        _print_json({"run_id": run_id, "columns": named, "rows": rows})
        return ExitCode.OK
    if getattr(args, "mcap", None):
        return _export_mcap(args, run_id, columns, rows, info)
    if getattr(args, "rosbag", None):
        return _export_rosbag(args, run_id, columns, rows, info)
    if args.csv:
        head, flat = _flat(columns, rows)       # the posture rows by name, as in the run file
        head = header_names(head, info.get("row_names"), info.get("row_units"))
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(head)
        w.writerows(flat)
        if args.csv == "-":
            sys.stdout.write(buf.getvalue())
        else:
            try:
                Path(args.csv).write_text(buf.getvalue())
            except OSError as exc:
                raise LocalError(f"cannot write {args.csv}: {exc.strerror}") from None
        return ExitCode.OK
    # A summary: rows, time span and the largest tracking error per component.
    arrays = telemetry_arrays(columns, rows)
    print(f"run {run_id}: {len(rows)} rows, {len(columns)} columns")
    t = arrays.get("t")
    if t is not None and len(t):
        print(f"time:    {float(t[0]):.3f} .. {float(t[-1]):.3f} s")
    print(f"columns: {', '.join(columns)}")
    names, units = _row_labels(args, info)
    for line in tracking_summary(arrays, names, units):
        print(line)
    print(f"(write every row with: rakc telemetry {run_id} --csv FILE)")
    return ExitCode.OK


def _export_meta(args: argparse.Namespace, run_id: str, columns: list[str],
                 info: dict[str, Any]) -> dict[str, Any]:
    """The run's record (from the daemon) with the telemetry's robot and row names, for an
    export; LocalError when the run has no telemetry."""
    if not columns:
        raise LocalError(f"run {run_id} has no telemetry to export")
    meta = next((r for r in _request(args, "runs").get("runs") or []
                 if r.get("run_id") == run_id), {})
    return {**meta, **{k: info[k] for k in ("robot", "row_names", "row_units") if k in info}}


def _export_mcap(args: argparse.Namespace, run_id: str, columns: list[str],
                 rows: list[list[Any]], info: dict[str, Any]) -> int:
    """`rakc telemetry RUN --mcap FILE`: the run's rows (from its CSV, via the daemon) as MCAP."""
    meta = _export_meta(args, run_id, columns, info)
    try:
        n = mcapfile.export(Path(args.mcap), columns, rows, meta)
    except ImportError as exc:
        raise LocalError(f"--mcap needs the mcap package (pip install 'rakcd[mcap]'): {exc}") \
            from None
    except OSError as exc:
        raise LocalError(f"cannot write {args.mcap}: {exc.strerror or exc}") from None
    print(f"{args.mcap}: {n} rows of run {run_id} as MCAP (open it in Foxglove or PlotJuggler)")
    return ExitCode.OK


def _export_rosbag(args: argparse.Namespace, run_id: str, columns: list[str],
                   rows: list[list[Any]], info: dict[str, Any]) -> int:
    """`rakc telemetry RUN --rosbag DIR`: the run's rows (via the daemon) as a ROS 2 bag."""
    meta = _export_meta(args, run_id, columns, info)
    try:
        from rakcd.daemon.service.ros2 import bag
        from rakcd.io.description import describe
    except ImportError as exc:
        raise LocalError(f"--rosbag needs the ros2 extra (pip install 'rakcd[ros2]'): {exc}") \
            from None
    robot = tree = text = None
    spec = meta.get("robot")
    if spec:
        try:
            robot = load_robot(str(spec))
            tree, text = describe(str(spec), robot)
        except (RobotError, OSError) as exc:
            _err(f"robot {spec!r} cannot be loaded here ({exc}): the bag has no /tf and no "
                 f"/robot_description")
    try:
        counts = bag.export(Path(args.rosbag), columns, rows, meta, robot, tree, text)
    except ImportError as exc:
        raise LocalError(f"--rosbag needs the ros2 extra (pip install 'rakcd[ros2]'): {exc}") \
            from None
    except (OSError, ValueError) as exc:
        raise LocalError(f"cannot write {args.rosbag}: {getattr(exc, 'strerror', None) or exc}") \
            from None
    per = ", ".join(f"{t} {n}" for t, n in counts.items())
    print(f"{args.rosbag}: run {run_id} as a ROS 2 bag (MCAP storage): {per}")
    return ExitCode.OK


def tracking_components(arrays: dict[str, Any], names: Sequence[str] = (),
                        units: Sequence[str] = (), key: str = "err_cmd") -> list[dict[str, Any]]:
    """Max and mean |e| per posture component in user units (mm for m rows, deg for rad rows).

    `arrays[key]` holds the posture error per cycle in SI: `err_cmd` the controller's (from the
    set-points), `err_meas` the arm's (from the measured joints). Without `units` the values stay
    in SI (unit "m|rad"). Returns [] when there is no such error.
    """
    e = arrays.get(key)
    if e is None:
        return []
    e = np.asarray(e, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    if not len(e):
        return []
    out = []
    for r in range(e.shape[1]):
        u = units[r] if r < len(units) else None
        scale, label = {"m": (1e3, "mm"), "rad": (180 / math.pi, "deg")}.get(u or "", (1.0, "m|rad"))
        col = np.abs(e[:, r]) * scale
        col = col[np.isfinite(col)]
        out.append({"name": names[r] if r < len(names) else f"err_cmd_{r + 1}", "unit": label,
                    "max_abs_error": float(col.max()) if col.size else None,
                    "mean_abs_error": float(col.mean()) if col.size else None})
    return out


def tracking_summary(arrays: dict[str, Any], names: Sequence[str] = (),
                     units: Sequence[str] = ()) -> list[str]:
    """The tracking table printed by `rakc telemetry` and `rakc demo` (see tracking_components):
    the controller's error and, when the telemetry has it, a second table of the arm's error from
    the measured joints, each titled with what it is."""
    comps = tracking_components(arrays, names, units)
    if not comps:
        return []
    meas = tracking_components(arrays, names, units, key="err_meas")
    tables = [("tracking error per posture component:", comps)]
    if meas and any(c["max_abs_error"] is not None for c in meas):
        tables = [("tracking error per posture component, the controller's (err_cmd, from the "
                   "set-points):", comps),
                  ("tracking error per posture component, the arm's (err_meas, from the measured "
                   "joints):", meas)]
    out: list[str] = []
    for title, cs in tables:
        rows = [(f"{c['name']} ({c['unit']})", _fmt_num(c["max_abs_error"]),
                 _fmt_num(c["mean_abs_error"])) for c in cs]
        out += [title] + ["  " + line for line in render.table(("component", "max |e|", "mean |e|"), rows)]
    return out


def _fmt_num(v: Any) -> str:
    return "-" if v is None else (f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3e}")


def cmd_report(args: argparse.Namespace) -> int:
    run_id = _run_id_arg(args, args.run_id)
    columns, rows, info = fetch_telemetry(args, run_id)
    if not rows:
        raise LocalError(f"run {run_id} has no telemetry rows to plot")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LocalError(f"cannot create {out}: {exc.strerror}") from None
    arrays = telemetry_arrays(columns, rows)
    names, units = _row_labels(args, info)
    if "err_cmd" in arrays and not units:
        k = arrays["err_cmd"].shape[1]
        _err(f"no --job FILE given: the error plots need the job's posture rows; "
             f"plotting joints and norms only ({k} error rows skipped)")
    if units:
        arrays["row_names"], arrays["row_units"] = names, units
    robot = None
    if info.get("robot"):
        try:
            robot = load_robot(str(info["robot"]))
        except (RobotError, OSError):
            robot = None                      # no arm trace, the other figures still
    rec = next((r for r in _request(args, "runs").get("runs") or []
                if r.get("run_id") == run_id), {})
    stamp = {"run_id": run_id, "job": rec.get("name") or rec.get("job_id"),
             "date": str(rec.get("started") or "").replace("T", " ").replace("Z", " UTC") or None}
    try:
        written = write_plots(arrays, out, robot=robot, stamp=stamp)
    except ImportError as exc:
        raise LocalError(f"report needs matplotlib (the plots extra: pip install 'rakcd[plots]'): {exc}") from None
    for p in written:
        print(p)
    return ExitCode.OK
