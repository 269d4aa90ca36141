"""Shared pieces of the `rakc` commands: exit codes, errors, output and the daemon connection."""
from __future__ import annotations

import argparse
import enum
import json
import math
import os
import sys
import time
from typing import Any, NoReturn, TextIO

from rakcd.cli import render
from rakcd.client import Client, resolve_socket
from rakcd.errors import RakcdError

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


class UsageError(RakcdError):
    """Arguments that parse but make no sense (exit 2)."""


class LocalError(RakcdError):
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
