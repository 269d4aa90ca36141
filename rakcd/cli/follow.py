"""Following a run: the live view of upload/start/movej --follow and watch --until-done."""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from typing import Any, TextIO

from rakcd.cli import render
from rakcd.cli.common import _FAILED_OUTCOMES, ExitCode, _client, _err, _request, _use_colour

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


