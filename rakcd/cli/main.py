"""`rakc`: the command line of the rakcd robot controller.

Talks to the daemon over its control socket (docs/INTERFACES.md section 4); every command is
documented with an example in `rakc COMMAND --help` and docs/CLI.md.

Exit codes (stable, see `ExitCode`): 0 ok, 1 other error, 2 usage, 3 daemon not reachable,
4 request refused by the daemon (its reason on stderr), 5 fault (the robot or a followed run
faulted), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
"""
from __future__ import annotations

import argparse
import csv
import enum
import importlib.metadata
import io
import json
import math
import os
import re
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

from rakcd.cli import render
from rakcd.cli.client import (DEFAULT_SOCKET, ENV_INSTANCE, ENV_SOCKET, Client, ClientError,
                              DaemonUnreachable, ProtocolError, RequestRefused, resolve_socket)


class ExitCode(enum.IntEnum):
    """The process exit status of `rakc` (stable numbers; scripts rely on them)."""

    OK = 0
    OTHER = 1
    USAGE = 2
    UNREACHABLE = 3
    REFUSED = 4
    FAULT = 5
    INTERRUPTED = 130


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: unwind like Ctrl-C (the live view restores the cursor), exit 143."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


class UsageError(Exception):
    """Arguments that parse but make no sense (exit 2)."""


class LocalError(Exception):
    """Something on this side failed (a file, a missing module); exit 1."""


#: Telemetry rows fetched per request.
TELEMETRY_PAGE = 5000
#: Run outcomes that count as failed (exit 5 when followed).
_FAILED_OUTCOMES = ("fault", "failed", "error", "aborted", "estop")


# ---------------------------------------------------------------------------------------------
# Output helpers
# ---------------------------------------------------------------------------------------------
def _err(msg: str) -> None:
    print(f"rakc: {msg}", file=sys.stderr, flush=True)


def _use_colour(args: argparse.Namespace, stream: TextIO) -> bool:
    return (stream.isatty() and not getattr(args, "no_color", False)
            and "NO_COLOR" not in os.environ and os.environ.get("TERM") != "dumb")


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True))


def _fmt_time(v: Any) -> str:
    """Epoch seconds or an ISO string as local 'YYYY-mm-dd HH:MM:SS'."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(v))
    return "-" if v is None else str(v)


def _fmt_s(v: Any) -> str:
    return f"{v:.2f} s" if isinstance(v, (int, float)) and not isinstance(v, bool) else "-"


# ---------------------------------------------------------------------------------------------
# The daemon connection
# ---------------------------------------------------------------------------------------------
def _socket_path(args: argparse.Namespace) -> str:
    return resolve_socket(getattr(args, "socket", None), getattr(args, "instance", None))


def _client(args: argparse.Namespace) -> Client:
    return Client(_socket_path(args), timeout=getattr(args, "timeout", 10.0)).connect()


def _request(args: argparse.Namespace, cmd: str, **kw: Any) -> dict[str, Any]:
    with _client(args) as c:
        return c.request(cmd, **kw)


# ---------------------------------------------------------------------------------------------
# Job-file errors: name the line and field
# ---------------------------------------------------------------------------------------------
def _yaml_line_of(text: str, field: str) -> int | None:
    """1-based line of a dotted/indexed field path (`tasks[0].gain`) in a YAML text, if found."""
    try:
        import yaml
    except ImportError:
        return None
    try:
        node = yaml.compose(text)
    except yaml.YAMLError:
        return None
    parts = [p for p in field.replace("]", "").replace("[", ".").split(".") if p]
    line = None
    for part in parts:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == part:
                    line, node = k.start_mark.line + 1, v
                    break
            else:
                return line
        elif isinstance(node, yaml.SequenceNode) and part.isdigit() and int(part) < len(node.value):
            node = node.value[int(part)]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def _job_error_text(path: str, text: str, exc: RequestRefused, name: str | None = None) -> str:
    """`FILE:LINE: field: message` for an INVALID_JOB / REJECTED answer.

    The daemon names the upload (`name`) where the user knows the file: its `NAME:LINE:`
    prefix is replaced by the file's path. A field path without a line is looked up in the YAML.
    """
    d = exc.details
    msg = re.sub(r"( at t = [-\d.]+ s)\1+", r"\1", exc.message)     # said once is enough
    if name and msg.startswith(name + ":"):
        msg = path + msg[len(name):]
    if msg.startswith(path + ":") or msg.startswith(path + " "):
        return msg if exc.code != "REJECTED" else msg.replace(": rejected: ", ": trajectory rejected: ", 1)
    field = d.get("field") or d.get("path")
    line = d.get("line")
    if not isinstance(line, int) and isinstance(field, str) and path.endswith((".yaml", ".yml")):
        line = _yaml_line_of(text, field)
    where = f"{path}:{line}" if isinstance(line, int) else path
    if isinstance(field, str) and field and field not in msg:
        msg = f"{field}: {msg}"
    if exc.code == "REJECTED":
        for prefix in ("rejected: ", "rejected "):
            if msg.startswith(prefix):
                msg = msg[len(prefix):]
        t_fail = d.get("t_fail")
        tail = (f" (at t = {t_fail:.3f} s)" if isinstance(t_fail, (int, float))
                and f"{t_fail:.3f}" not in msg else "")
        return f"{where}: trajectory rejected: {msg}{tail}"
    return f"{where}: {msg}"


# ---------------------------------------------------------------------------------------------
# Following a run (upload --follow, start --follow, movej --follow, watch --until-done)
# ---------------------------------------------------------------------------------------------
class _Screen:
    """Redraws a block of lines in place on a terminal; prints plain lines otherwise."""

    def __init__(self, args: argparse.Namespace, stream: TextIO = sys.stdout) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.colour = _use_colour(args, stream)
        self.json = bool(getattr(args, "json", False))
        self._drawn = 0

    def show(self, ev: dict[str, Any]) -> None:
        if self.json:
            self.stream.write(json.dumps(ev, sort_keys=True) + "\n")
        elif self.tty:
            cols = shutil.get_terminal_size((120, 24)).columns
            lines = render.watch_frame(ev, self.colour, cols)
            out = (f"\x1b[{self._drawn}F\x1b[J" if self._drawn else "\x1b[?25l")
            self.stream.write(out + "\n".join(lines) + "\n")
            self._drawn = len(lines)
        else:
            self.stream.write(render.watch_plain(ev) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._drawn and not self.json:
            self.stream.write("\x1b[?25h")
            self.stream.flush()


def _interval_to_every(interval: float, period_s: float = 0.002) -> int:
    return max(1, int(round(interval / period_s)))


def _run_outcome(args: argparse.Namespace, run_id: Any) -> dict[str, Any] | None:
    """The `runs` entry of `run_id` (None if the daemon does not list it)."""
    runs = _request(args, "runs").get("runs") or []
    for r in runs:
        if isinstance(r, dict) and r.get("run_id") == run_id:
            return r
    return None


def _outcome_failed(outcome: Any) -> bool:
    return isinstance(outcome, str) and any(w in outcome.lower() for w in _FAILED_OUTCOMES)


def _outcome_running(outcome: Any) -> bool:
    return outcome in (None, "", "running", "RUNNING", "moving", "MOVING", "held", "HELD")


def _no_run_going(args: argparse.Namespace) -> int:
    """`watch --until-done` with no run going: say so and exit with the latest run's outcome
    (5 if it faulted: `rakc start J; rakc watch --until-done` then tells a run that faulted at
    once from one that completed)."""
    runs = [r for r in _request(args, "runs").get("runs") or [] if isinstance(r, dict)]
    latest = runs[-1] if runs else None
    if latest is None:
        _err("no run is going, and none has run yet: nothing to wait for")
        return ExitCode.OK
    outcome = latest.get("outcome")
    _err(f"no run is going; the latest, {latest.get('run_id')}, ended: {outcome or 'unknown'}")
    return ExitCode.FAULT if _outcome_failed(outcome) else ExitCode.OK


def _follow(args: argparse.Namespace, run_id: Any, screen: _Screen | None = None) -> int:
    """Show the live view until run `run_id` ends; return the exit code (0 done, 5 fault).

    `run_id` None (`watch --until-done`) follows the run going now; when none is, it returns
    at once with the latest run's outcome (:func:`_no_run_going`).
    """
    screen = screen or _Screen(args)
    interval = getattr(args, "interval", None) or (0.2 if screen.tty else 1.0)
    last: dict[str, Any] = {}
    try:
        with _client(args) as c:
            for ev in c.subscribe(_interval_to_every(interval),
                                  idle_timeout=max(30.0, 4 * interval)):
                last = ev
                screen.show(ev)
                run = ev.get("run") or None
                rid = run.get("run_id") if isinstance(run, dict) else None
                if run_id is None:          # watch --until-done: the run going now, if any
                    if rid is None:
                        if render.state_name(ev) in ("MOVING", "STOPPING", "HELD"):
                            continue        # a run being installed: its id comes next
                        break               # no run is going: nothing to wait for
                    run_id = rid
                if rid == run_id and render.state_name(ev) != "FAULT":
                    continue                # still running (or held)
                break                       # it ended: completed, stopped or faulted
    finally:
        screen.close()
    if run_id is None:
        return _no_run_going(args)
    fault = render.state_name(last) == "FAULT"
    entry = _run_outcome(args, run_id) if run_id is not None else None
    # The daemon writes the run's record just after the state changes: give it a moment.
    deadline = time.monotonic() + 5.0
    while entry is not None and _outcome_running(entry.get("outcome")) and time.monotonic() < deadline:
        time.sleep(0.1)
        entry = _run_outcome(args, run_id)
    outcome = entry.get("outcome") if entry else None
    if entry is not None and not screen.json:
        _err_or_out = sys.stderr if fault or _outcome_failed(outcome) else screen.stream
        print(f"run {run_id} ended: {outcome or 'unknown'}"
              + (f", {entry['cycles']} cycles" if isinstance(entry.get("cycles"), int) else ""),
              file=_err_or_out)
    if fault or _outcome_failed(outcome):
        ftxt = render.fault_text(last.get("fault"))
        if ftxt:
            _err(f"fault: {ftxt}; clear it with rakc reset")
        return ExitCode.FAULT
    return ExitCode.OK


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------
def _read_job_file(path: str, fmt: str | None) -> tuple[str, str]:
    """Read FILE as UTF-8 text; return (format, text)."""
    p = Path(path)
    if fmt is None:
        ext = p.suffix.lower()
        if ext in (".yaml", ".yml"):
            fmt = "yaml"
        elif ext == ".csv":
            fmt = "csv"
        else:
            raise UsageError(f"{path}: cannot tell the format from the extension "
                             f"'{ext or '(none)'}': name it .yaml/.yml or .csv, or pass --format")
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LocalError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LocalError(f"{path}: is a directory, not a job file") from None
    except PermissionError:
        raise LocalError(f"{path}: permission denied") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise LocalError(f"{path}:{line}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    return fmt, text


def cmd_upload(args: argparse.Namespace) -> int:
    fmt, text = _read_job_file(args.file, args.format)
    name = args.name or Path(args.file).stem
    try:
        res = _request(args, "upload", name=name, format=fmt, content=text)
    except RequestRefused as exc:
        if exc.code in ("INVALID_JOB", "REJECTED"):
            _err(_job_error_text(args.file, text, exc, name))
            return ExitCode.REFUSED
        raise
    out: dict[str, Any] = {"upload": res}
    if not (args.start or args.follow):
        if args.json:
            _print_json(res)
        else:
            print(res.get("job_id"))
        return ExitCode.OK
    try:
        started = _request(args, "start", job_id=res.get("job_id"))
    except RequestRefused as exc:
        _err(f"{args.file} uploaded as job {res.get('job_id')}, but not started:")
        if exc.code in ("INVALID_JOB", "REJECTED"):
            _err(_job_error_text(args.file, text, exc, name))
            return ExitCode.REFUSED
        raise
    out["start"] = started
    if args.json and not args.follow:
        _print_json(out)
        return ExitCode.OK
    if not args.json:
        print(started.get("run_id"))
    if args.follow:
        return _follow(args, started.get("run_id"))
    return ExitCode.OK


def _print_listing(args: argparse.Namespace, items: list[dict[str, Any]], id_key: str,
                   header: tuple[str, ...], row: Any, empty: str) -> int:
    """A list answer as JSON (--json), ids only (-q), a table, or a hint when it is empty."""
    if args.json:
        _print_json(items)
    elif args.quiet:
        for it in items:
            print(it.get(id_key))
    elif items:
        print("\n".join(render.table(header, [row(it) for it in items])))
    else:
        _err(empty)
    return ExitCode.OK


def cmd_list(args: argparse.Namespace) -> int:
    jobs = _request(args, "list").get("jobs") or []
    return _print_listing(
        args, jobs, "job_id", ("JOB", "NAME", "UPLOADED", "DURATION", "ROBOT"),
        lambda j: (j.get("job_id"), j.get("name"), _fmt_time(j.get("uploaded")),
                   _fmt_s(j.get("duration")), j.get("robot")),
        "no jobs uploaded yet: send one with rakc upload FILE")


def cmd_jobs(args: argparse.Namespace) -> int:
    """`rakc jobs rm ID...` (or `delete`): remove uploaded jobs; their runs keep their records."""
    out = []
    with _client(args) as c:
        for job_id in args.job_ids:
            res = c.request("delete_job", job_id=job_id)
            out.append(res)
            if not args.json:
                name = f" ({res['name']})" if res.get("name") else ""
                print(f"deleted {res.get('job_id')}{name}")
    if args.json:
        _print_json(out)
    return ExitCode.OK


def _job_id_arg(v: str) -> str:
    """A job id as typed (ids are strings such as 'j3f9a0c1d2e4b')."""
    return v


def _run_id_arg(args: argparse.Namespace, v: str) -> str:
    """A run id as typed; 'last' means the most recently started run."""
    if v != "last":
        return v
    runs = _request(args, "runs").get("runs") or []
    if not runs:
        raise LocalError("there are no runs yet: start one with rakc start JOB or rakc upload FILE --start")
    return str(runs[-1].get("run_id"))


def cmd_start(args: argparse.Namespace) -> int:
    res = _request(args, "start", job_id=_job_id_arg(args.job_id))
    if args.json and not args.follow:
        _print_json(res)
        return ExitCode.OK
    if not args.json:
        print(res.get("run_id"))
    return _follow(args, res.get("run_id")) if args.follow else ExitCode.OK


def _simple(cmd: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        res = _request(args, cmd)
        if args.json:
            _print_json(res)
        return ExitCode.OK
    run.__name__ = f"cmd_{cmd}"
    return run


def cmd_movej(args: argparse.Namespace) -> int:
    for v in args.joints_deg:
        if not math.isfinite(v):
            raise UsageError(f"movej: joint angle {v} is not a finite number of degrees")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"movej: --duration must be a positive number of seconds, not {args.duration}")
    res = _request(args, "movej", joints_deg=list(args.joints_deg), duration_s=args.duration)
    if args.json and not args.follow:
        _print_json(res)
        return ExitCode.OK
    if not args.json:
        print(res.get("run_id"))
    return _follow(args, res.get("run_id")) if args.follow else ExitCode.OK


def cmd_status(args: argparse.Namespace) -> int:
    st = _request(args, "status")
    if args.json:
        _print_json(st)
    else:
        print("\n".join(render.status_lines(st, _use_colour(args, sys.stdout))))
    return ExitCode.FAULT if render.state_name(st) == "FAULT" else ExitCode.OK


def cmd_watch(args: argparse.Namespace) -> int:
    screen = _Screen(args)
    if args.until_done:
        return _follow(args, None, screen)
    interval = args.interval or (0.2 if screen.tty else 1.0)
    try:
        with _client(args) as c:
            for ev in c.subscribe(_interval_to_every(interval), idle_timeout=max(30.0, 4 * interval)):
                screen.show(ev)
    finally:
        screen.close()
    return ExitCode.OK


def cmd_runs(args: argparse.Namespace) -> int:
    runs = _request(args, "runs").get("runs") or []
    return _print_listing(
        args, runs, "run_id", ("RUN", "JOB", "NAME", "STARTED", "CYCLES", "OUTCOME"),
        lambda r: (r.get("run_id"), r.get("job_id"), r.get("name"), _fmt_time(r.get("started")),
                   r.get("cycles"), r.get("outcome")),
        "no runs yet: start one with rakc start JOB, rakc upload FILE --start or rakc movej")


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

    Flattened columns `e_1..e_k` (the daemon's file format) and list-valued cells both become
    one 2-D array `e` (rows x k); `q_cmd` is also published as `q` (what the plots expect).
    Missing values are NaN.
    """
    import numpy as np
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
        from rakcd.job import JobError, load_job
    except ImportError as exc:
        raise LocalError(f"reading {job_file} needs rakcd.job: {exc}") from None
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
        _print_json({"run_id": run_id, "columns": columns, "rows": rows})
        return ExitCode.OK
    if getattr(args, "mcap", None):
        return _export_mcap(args, run_id, columns, rows, info)
    if args.csv:
        head, flat = _flat(columns, rows)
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


def _export_mcap(args: argparse.Namespace, run_id: str, columns: list[str],
                 rows: list[list[Any]], info: dict[str, Any]) -> int:
    """`rakc telemetry RUN --mcap FILE`: the run's rows (from its CSV, via the daemon) as MCAP."""
    try:
        from rakcd.daemon import mcapfile
    except ImportError as exc:
        raise LocalError(f"--mcap needs the mcap package (pip install 'rakcd[mcap]'): {exc}") \
            from None
    meta = next((r for r in _request(args, "runs").get("runs") or []
                 if r.get("run_id") == run_id), {})
    meta = {**meta, **{k: info[k] for k in ("robot", "row_names", "row_units") if k in info}}
    if not columns:
        raise LocalError(f"run {run_id} has no telemetry to export")
    try:
        n = mcapfile.export(Path(args.mcap), columns, rows, meta)
    except ImportError as exc:
        raise LocalError(f"--mcap needs the mcap package (pip install 'rakcd[mcap]'): {exc}") \
            from None
    except OSError as exc:
        raise LocalError(f"cannot write {args.mcap}: {exc.strerror or exc}") from None
    print(f"{args.mcap}: {n} rows of run {run_id} as MCAP (open it in Foxglove or PlotJuggler)")
    return ExitCode.OK


def tracking_components(arrays: dict[str, Any], names: Sequence[str] = (),
                        units: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Max and mean |e| per posture component in user units (mm for m rows, deg for rad rows).

    `arrays["e"]` holds the posture error per cycle in SI. Without `units` the values stay in
    SI (unit "m|rad"). Returns [] when there is no `e`.
    """
    import numpy as np
    e = arrays.get("e")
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
        out.append({"name": names[r] if r < len(names) else f"e_{r + 1}", "unit": label,
                    "max_abs_error": float(col.max()) if col.size else None,
                    "mean_abs_error": float(col.mean()) if col.size else None})
    return out


def tracking_summary(arrays: dict[str, Any], names: Sequence[str] = (),
                     units: Sequence[str] = ()) -> list[str]:
    """The tracking table printed by `rakc telemetry` and `rakc demo` (see tracking_components)."""
    comps = tracking_components(arrays, names, units)
    if not comps:
        return []
    rows = [(f"{c['name']} ({c['unit']})", _fmt_num(c["max_abs_error"]),
             _fmt_num(c["mean_abs_error"])) for c in comps]
    return ["tracking error per posture component:"] + [
        "  " + line for line in render.table(("component", "max |e|", "mean |e|"), rows)]


def _fmt_num(v: Any) -> str:
    return "-" if v is None else (f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3e}")


def cmd_report(args: argparse.Namespace) -> int:
    run_id = _run_id_arg(args, args.run_id)
    try:
        from rakcd.plots import write_plots
    except ImportError as exc:
        raise LocalError(f"report needs rakcd.plots (matplotlib): {exc}") from None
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
    if "e" in arrays and not units:
        k = arrays["e"].shape[1]
        _err(f"no --job FILE given: the error plots need the job's posture rows; "
             f"plotting joints and norms only ({k} error rows skipped)")
    if units:
        arrays["row_names"], arrays["row_units"] = names, units
    robot = None
    if info.get("robot"):
        try:
            from rakcd.robots import RobotError, load_robot
            robot = load_robot(str(info["robot"]))
        except (RobotError, OSError):
            robot = None                      # no arm trace, the other figures still
    for p in write_plots(arrays, out, robot=robot):
        print(p)
    return ExitCode.OK


def cmd_sim(args: argparse.Namespace) -> int:
    try:
        from rakcd.simulate import sim_main
    except ImportError as exc:
        raise LocalError(f"sim needs rakcd.simulate: {exc}") from None
    return int(sim_main(list(args.sim_args)))


def cmd_demo(args: argparse.Namespace) -> int:
    from rakcd.cli.demo import run_demo
    return run_demo(args)


# ---------------------------------------------------------------------------------------------
# The parser
# ---------------------------------------------------------------------------------------------
_DESCRIPTION = """\
Drive the rakcd robot controller: upload jobs, start and stop runs, watch the arm, fetch
telemetry. rakc talks to the daemon over its control socket.

The socket is chosen by, in order: --socket PATH, -i NAME (/run/rakcd/NAME/rakcd.sock, the
socket of rakcd@NAME.service), $RAKCD_SOCKET, $RAKCD_INSTANCE, else /run/rakcd/rakcd.sock or,
when only one instance runs, that instance's socket.
"""

_EXIT_CODES = """\
exit status:
  0  success
  1  other error (a local file, an unexpected answer)
  2  usage error (bad arguments)
  3  rakcd is not reachable (not running, wrong socket, no permission, not answering)
  4  the daemon refused the request (its reason is printed on stderr)
  5  fault: the robot is in FAULT (status) or a followed run faulted
  130 interrupted (Ctrl-C; the robot keeps doing what it was told)

Run 'rakc COMMAND --help' for a command's options and an example. Manual: docs/CLI.md.
"""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors say how to get help (exit 2)."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        self.exit(ExitCode.USAGE, f"{self.prog}: error: {message}\n"
                                  f"Try '{self.prog} --help' for more information.\n")


def _finite_float(v: str) -> float:
    try:
        f = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{v}' is not a number") from None
    if not math.isfinite(f):
        raise argparse.ArgumentTypeError(f"'{v}' is not a finite number")
    return f


def _positive_float(v: str) -> float:
    f = _finite_float(v)
    if f <= 0:
        raise argparse.ArgumentTypeError(f"'{v}' must be greater than 0")
    return f


def build_parser() -> argparse.ArgumentParser:
    """The whole `rakc` argument parser (also used to generate docs and completions)."""
    try:
        version = importlib.metadata.version("rakcd")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("daemon selection")
    g.add_argument("--socket", metavar="PATH", default=argparse.SUPPRESS,
                   help=f"control socket of rakcd (env {ENV_SOCKET}; default {DEFAULT_SOCKET})")
    g.add_argument("-i", "--instance", metavar="NAME", default=argparse.SUPPRESS,
                   help=f"service instance: use /run/rakcd/NAME/rakcd.sock (env {ENV_INSTANCE})")
    g.add_argument("--timeout", metavar="S", type=_positive_float, default=argparse.SUPPRESS,
                   help="seconds to wait for each answer of the daemon (default 10)")
    g.add_argument("--no-color", action="store_true", default=argparse.SUPPRESS,
                   help="no ANSI colours (also: env NO_COLOR)")
    js = argparse.ArgumentParser(add_help=False)
    js.add_argument("--json", action="store_true", help="print the daemon's answer as JSON")
    follow = argparse.ArgumentParser(add_help=False)
    follow.add_argument("--follow", "-f", action="store_true",
                        help="show the live view until the run ends; exit 5 if it faults")
    follow.add_argument("--interval", metavar="S", type=_positive_float, default=None,
                        help="seconds between live-view updates (default 0.2 on a terminal, 1 when piped)")

    p = _Parser(prog="rakc", description=_DESCRIPTION, epilog=_EXIT_CODES,
                formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    p.add_argument("--version", action="version", version=f"rakc {version}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def add(name: str, help_: str, example: str, parents: Sequence[argparse.ArgumentParser] = (),
            func: Callable[[argparse.Namespace], int] | None = None, **kw: Any) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                            epilog="example:\n" + example,
                            formatter_class=argparse.RawDescriptionHelpFormatter,
                            parents=[common, *parents], **kw)
        sp.set_defaults(func=func)
        return sp

    sp = add("upload", "send a job file (YAML job or CSV of time-stamped samples) to the daemon",
             "  $ rakc upload examples/ex1_case_a_100ms.yaml\n  1\n"
             "  $ rakc upload examples/ex1_case_a_100ms.yaml --start --follow   # run it and watch\n"
             "  The daemon validates the file; an error names the line and field:\n"
             "  rakc: bad.yaml:7: tasks[0].gain: must be > 0\n"
             "  Prints the job id (with --start: the run id). --follow implies --start.",
             (js, follow), cmd_upload)
    sp.add_argument("file", metavar="FILE", help="job file: .yaml/.yml (job) or .csv (samples)")
    sp.add_argument("--name", help="name of the job (default: the file name without extension)")
    sp.add_argument("--format", choices=("yaml", "csv"), help="file format (default: from the extension)")
    sp.add_argument("--start", action="store_true", help="start the job right after the upload")

    sp = add("list", "list the uploaded jobs", "  $ rakc list\n  JOB  NAME              UPLOADED             DURATION  ROBOT\n"
             "  1    ex1_case_a_100ms  2026-12-14 19:02:11  4.00 s    puma562\n  $ rakc list -q   # ids only",
             (js,), cmd_list)
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the job ids")

    sp = add("jobs", "manage uploaded jobs: 'rakc jobs rm ID...' deletes them (runs keep their "
             "records)", "  $ rakc jobs rm jc38b1ff1b9c\n  deleted jc38b1ff1b9c (ex1_case_a_100ms.yaml)",
             (js,), cmd_jobs)
    sp.add_argument("action", choices=("rm", "delete"), help="rm (or delete): remove the jobs")
    sp.add_argument("job_ids", metavar="JOB", nargs="+", help="job id from 'rakc list'")

    sp = add("start", "start an uploaded job (the arm moves)",
             "  $ rakc start 1\n  1\n  $ rakc start 1 --follow    # and watch it to the end",
             (js, follow), cmd_start)
    sp.add_argument("job_id", metavar="JOB", help="job id from 'rakc upload' or 'rakc list'")

    add("stop", "end the running motion smoothly (the rate ramps to 0, then the run ends)",
        "  $ rakc stop", (js,), _simple("stop"))
    add("estop", "emergency stop: ESTOP to the servo at once (its brakes stop the arm), a fault "
        "latched until reset", "  $ rakc estop\n  $ rakc reset", (js,), _simple("estop"))
    add("hold", "pause the running motion smoothly (resume continues it)", "  $ rakc hold\n  $ rakc resume",
        (js,), _simple("hold"))
    add("resume", "continue a held motion", "  $ rakc resume", (js,), _simple("resume"))
    add("reset", "clear a latched FAULT (the servo is reset and re-enabled; the daemon goes IDLE)",
        "  $ rakc status\n  state:      FAULT  (cause: servo_fault)\n  ...\n  $ rakc reset",
        (js,), _simple("reset"))

    sp = add("movej", "move the joints to DEG... (degrees) with a smooth (cycloidal) joint move",
             "  $ rakc movej 0 -45 180 0 45 90 --duration 3\n  2\n"
             "  $ rakc movej 0 0 0 0 0 0 --duration 3 --follow   # back home, watch it",
             (js, follow), cmd_movej)
    sp.add_argument("joints_deg", metavar="DEG", nargs="+", type=_finite_float,
                    help="target angle of each joint, degrees")
    sp.add_argument("--duration", "-d", metavar="S", type=_positive_float, required=True,
                    help="duration of the move, seconds")

    add("status", "show the daemon's state, the arm's joints, the run and loop statistics",
        "  $ rakc status\n  state:      IDLE  (cause: run_done)\n  link:       /dev/ttyUSB0  connected  servo: sim-puma\n"
        "  ...\n  $ rakc status --json | jq .state\n  Exit status 5 when the daemon is in FAULT.",
        (js,), cmd_status)

    sp = add("watch", "live view: state, progress bar, tracking error and loop statistics",
             "  $ rakc watch                  # redraws in place; Ctrl-C to quit\n"
             "  $ rakc watch --until-done     # quit when the current run ends (at once: none)\n"
             "  $ rakc watch | tee log.txt    # plain key=value lines when piped",
             (), cmd_watch)
    sp.add_argument("--until-done", action="store_true",
                    help="exit when the current run ends, 5 if it faults; with no run going, "
                    "at once with the latest run's outcome")
    sp.add_argument("--interval", metavar="S", type=_positive_float, default=None,
                    help="seconds between updates (default 0.2 on a terminal, 1 when piped)")
    sp.add_argument("--json", action="store_true", help="one JSON object per update")

    sp = add("runs", "list the runs (finished and current) with their outcome",
             "  $ rakc runs\n  RUN  JOB  NAME              STARTED              CYCLES  OUTCOME\n"
             "  1    1    ex1_case_a_100ms  2026-12-14 19:02:12  2000    done",
             (js,), cmd_runs)
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the run ids")

    sp = add("telemetry", "fetch a run's telemetry: a summary, or every row as CSV",
             "  $ rakc telemetry 1               # summary with the tracking error per component\n"
             "  $ rakc telemetry 1 --csv run1.csv\n  $ rakc telemetry 1 --csv - | head",
             (js,), cmd_telemetry)
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last'")
    sp.add_argument("--csv", metavar="FILE", help="write every row as CSV to FILE ('-' for stdout)")
    sp.add_argument("--mcap", metavar="FILE", help="write every row as MCAP to FILE (channels "
                    "for Foxglove and PlotJuggler; needs the mcap extra)")
    sp.add_argument("--job", metavar="FILE", help="the run's job file: names the posture rows "
                    "and gives their units (mm, deg) in the summary")

    sp = add("report", "make the report figures of a run (the plots of 'rakc sim --plot')",
             "  $ rakc report last --job examples/ex1_case_a_100ms.yaml --out report\n"
             "  report/errors.png\n  report/desired_actual.png\n  ...",
             (), cmd_report)
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last'")
    sp.add_argument("--out", "-o", metavar="DIR", required=True, help="directory for the figures")
    sp.add_argument("--job", metavar="FILE", help="the run's job file: names and units of the "
                    "posture rows for the error plots")

    sp = sub.add_parser("sim", help="simulate a job offline (no daemon); 'rakc sim --help' for options",
                        description="Simulate a job offline with the controller core (no daemon, no servo).",
                        epilog="example:\n  $ rakc sim examples/ex1_case_a_100ms.yaml --plot out/",
                        formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False)
    sp.add_argument("sim_args", nargs=argparse.REMAINDER, metavar="JOB [options]",
                    help="passed to the simulator")
    sp.set_defaults(func=cmd_sim)

    sp = add("demo", "start sim-puma and rakcd in a temporary directory, run an example job, report",
             "  $ rakc demo\n  (what 'make demo' runs; prints the tracking error per posture component in mm\n"
             "   and the loop statistics; exit status non-zero if the run fails)",
             (), cmd_demo)
    sp.add_argument("--job", metavar="FILE", default=None,
                    help="job file to run (default: examples/ex1_case_a_100ms.yaml)")
    sp.add_argument("--keep", metavar="DIR", default=None,
                    help="keep the daemon's state (uploads, telemetry, logs) in DIR")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `rakc` console script; returns the exit status (see ExitCode)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    rest = _sim_args(argv)
    if rest is not None:               # `rakc sim ...`: every argument belongs to the simulator
        ns = argparse.Namespace(command="sim", sim_args=rest, func=cmd_sim)
        argv_ns: argparse.Namespace | None = ns
    else:
        argv_ns = None
    parser = build_parser()
    try:
        args = argv_ns or parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else ExitCode.USAGE
    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:                 # not the main thread (embedded use): keep the default
        pass
    try:
        return int(args.func(args))
    except UsageError as exc:
        _err(str(exc))
        return ExitCode.USAGE
    except DaemonUnreachable as exc:
        _err(str(exc))
        return ExitCode.UNREACHABLE
    except RequestRefused as exc:
        _err(str(exc) + _refusal_hint(exc))
        return ExitCode.REFUSED
    except (ProtocolError, LocalError) as exc:
        _err(str(exc))
        return ExitCode.OTHER
    except ClientError as exc:
        _err(str(exc))
        return ExitCode.OTHER
    except KeyboardInterrupt as exc:
        if args.command == "watch" and not getattr(args, "until_done", False):
            return ExitCode.OK
        if isinstance(exc, Terminated):
            return 128 + signal.SIGTERM
        print(file=sys.stderr)
        _err("interrupted; the daemon carries on (rakc stop ends a run, rakc status shows it)")
        return ExitCode.INTERRUPTED
    except BrokenPipeError:
        # stdout closed early (e.g. `| head`): nothing left to say.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return ExitCode.OK
    except Exception as exc:  # noqa: BLE001 - the user never sees a traceback
        if os.environ.get("RAKC_DEBUG"):
            raise
        _err(f"internal error: {type(exc).__name__}: {exc} (please report it; "
             f"RAKC_DEBUG=1 shows the traceback)")
        return ExitCode.OTHER


def _sim_args(argv: Sequence[str]) -> list[str] | None:
    """The arguments after `sim` when `sim` is the command (global options may precede it)."""
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in ("--socket", "-i", "--instance", "--timeout"):
            i += 2
        elif a.startswith("-"):
            i += 1
        else:
            return list(argv[i + 1:]) if a == "sim" else None
    return None


def _refusal_hint(exc: RequestRefused) -> str:
    """What to do next after a refusal, when it is obvious (from the state the daemon names)."""
    if exc.code == "BAD_STATE":
        m = re.search(r"state is ([A-Z]+)", exc.message)
        state = m.group(1) if m else ""
        hint = {"FAULT": "the daemon is in FAULT: see rakc status, then clear it with rakc reset",
                "MOVING": "a run is active: wait for it (rakc watch --until-done) or end it with rakc stop",
                "STOPPING": "the run is stopping: wait for IDLE (rakc watch --until-done)",
                "HELD": "the run is held: rakc resume continues it, rakc stop ends it",
                "DISCONNECTED": "the servo link is down: check the serial device (rakc status)",
                "CONNECTING": "the daemon is connecting to the servo: try again in a moment",
                }.get(state, "")
        return f"\n  {hint}" if hint else ""
    if exc.code == "NOT_CONNECTED":
        return "\n  the servo link is down: check the serial device and rakc status"
    if exc.code == "NOT_FOUND":
        return "\n  list what exists with rakc list / rakc runs"
    return ""


if __name__ == "__main__":
    sys.exit(main())
