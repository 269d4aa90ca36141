"""`rakc upload`, `list`, `jobs rm`, `start`, `movej` and the one-word motion commands."""
from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any

import yaml

from rakcd.cli.common import (ExitCode, LocalError, UsageError, _client, _err, _fmt_s, _fmt_time, _job_id_arg,
                              _print_json, _print_listing, _request, _socket_path)
from rakcd.cli.follow import _follow
from rakcd.client import Client, RequestRefused
from rakcd.core.job.refs import referenced_files

def _yaml_line_of(text: str, field: str) -> int | None:
    """1-based line of a dotted/indexed field path (`tasks[0].gain`) in a YAML text, if found."""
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


#: the daemon's limits on an upload's ``files`` (rakcd/daemon/service/jobfiles.py), checked here first
MAX_FILES, MAX_FILE_BYTES = 16, 4 * 1024 * 1024


def referenced_texts(path: str, fmt: str, text: str) -> dict[str, str]:
    """The files a YAML job refers to (``samples: file:``, a ``robot:`` DH YAML or URDF), read
    here and sent with the upload: the daemon reads no file of its host but its ``jobs_dir``.

    A reference is resolved against the job file's directory (as ``rakc sim`` does) and keyed
    as the job writes it; one that does not exist here is left to the daemon (its jobs
    directory, or its refusal naming the reference).
    """
    if fmt != "yaml":
        return {}
    base = Path(path).parent
    out: dict[str, str] = {}
    for ref in referenced_files(text):
        p = Path(ref).expanduser()
        p = p if p.is_absolute() else base / p
        if not p.is_file():
            continue
        if len(out) >= MAX_FILES:
            raise LocalError(f"{path}: refers to more than {MAX_FILES} files (the daemon's limit)")
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise LocalError(f"{path}: {ref} is {size} bytes, more than the daemon accepts "
                             f"({MAX_FILE_BYTES} bytes)")
        try:
            out[ref] = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise LocalError(f"{path}: {ref} is not UTF-8 text") from None
        except OSError as exc:
            raise LocalError(f"{path}: cannot read {ref}: {exc.strerror}") from None
    return out


def cmd_upload(args: argparse.Namespace) -> int:
    fmt, text = _read_job_file(args.file, args.format)
    name = args.name or Path(args.file).stem
    files = referenced_texts(args.file, fmt, text)
    try:
        res = _request(args, "upload", name=name, format=fmt, content=text,
                       **({"files": files} if files else {}))
    except RequestRefused as exc:
        if exc.code in ("INVALID_JOB", "REJECTED"):
            _err(_job_error_text(args.file, text, exc, name))
            return ExitCode.REFUSED
        raise
    out: dict[str, Any] = {"upload": res}
    if not args.json:
        for w in res.get("warnings") or []:   # stored, with something to know first
            _err(f"warning: {args.file}: {w}")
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


def _started(args: argparse.Namespace, res: dict[str, Any]) -> int:
    """A run was started (start, movej): its id (or the answer as JSON), then --follow."""
    if args.json and not args.follow:
        _print_json(res)
        return ExitCode.OK
    if not args.json:
        print(res.get("run_id"))
    return _follow(args, res.get("run_id")) if args.follow else ExitCode.OK


#: seconds `rakc start --approach` waits for its answer (the approach runs before it)
APPROACH_WAIT_S = 600.0


def cmd_start(args: argparse.Namespace) -> int:
    if not args.approach:
        return _started(args, _request(args, "start", job_id=_job_id_arg(args.job_id)))
    with Client(_socket_path(args), timeout=APPROACH_WAIT_S).connect() as c:
        res = c.request("start", job_id=_job_id_arg(args.job_id), approach=True)
    ap = res.get("approach")
    if ap and not args.json:
        print(f"approached the job's start: {ap['run_id']}, {ap['duration_s']:g} s to "
              f"{' '.join(f'{v:.2f}' for v in ap['joints_deg'])} deg", file=sys.stderr)
    return _started(args, res)


def cmd_speed(args: argparse.Namespace) -> int:
    """`rakc speed PERCENT`: the speed override of jobs."""
    if not 1.0 <= args.percent <= 100.0:
        raise UsageError(f"speed: PERCENT must be 1-100, not {args.percent:g}")
    res = _request(args, "speed", percent=args.percent)
    if args.json:
        _print_json(res)
    else:
        print(f"speed {res['speed_pct']:g} %")
    return ExitCode.OK


def cmd_simple(args: argparse.Namespace) -> int:
    """`rakc stop|estop|hold|resume|reset`: the request of the command's name, no arguments."""
    res = _request(args, args.command)
    if args.json:
        _print_json(res)
    return ExitCode.OK


def cmd_movej(args: argparse.Namespace) -> int:
    for v in args.joints_deg:
        if not math.isfinite(v):
            raise UsageError(f"movej: joint angle {v} is not a finite number of degrees")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"movej: --duration must be a positive number of seconds, not {args.duration}")
    return _started(args, _request(args, "movej", joints_deg=list(args.joints_deg),
                                   duration_s=args.duration))


