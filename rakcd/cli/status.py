"""`rakc status`, `watch` and `runs`: what the daemon knows now and which runs it recorded."""
from __future__ import annotations

import argparse
import sys

from rakcd.cli import render
from rakcd.cli.common import ExitCode, _client, _fmt_time, _print_json, _print_listing, _request, _use_colour
from rakcd.cli.follow import _follow, _interval_to_every, _Screen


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


def cmd_metrics(args: argparse.Namespace) -> int:
    """`rakc metrics`: the Prometheus text of the daemon (its ``metrics`` command)."""
    sys.stdout.write(_request(args, "metrics")["text"])
    return ExitCode.OK


def cmd_runs(args: argparse.Namespace) -> int:
    runs = _request(args, "runs").get("runs") or []
    return _print_listing(
        args, runs, "run_id", ("RUN", "JOB", "NAME", "STARTED", "CYCLES", "OUTCOME"),
        lambda r: (r.get("run_id"), r.get("job_id"), r.get("name"), _fmt_time(r.get("started")),
                   r.get("cycles"), r.get("outcome")),
        "no runs yet: start one with rakc start JOB, rakc upload FILE --start or rakc movej")
