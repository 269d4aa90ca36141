"""`rakc demo` (what `make demo` runs): a whole run on a throw-away bench.

sim-puma on a pty and rakcd on that link in a temporary directory (rakcd.testing.testbed.Testbed),
the arm started at the job's start joints; then the same steps a user types: upload the job,
start it, follow it live, fetch the telemetry; print the tracking error per posture component
(mm / deg) and the loop statistics; kill both processes and remove the directory. The exit
status is 0 when the run finished, 5 when it faulted, 1 when the bench could not be set up.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from rakcd.cli import render

#: The job `rakc demo` runs by default (relative to the source tree, then the cwd).
DEFAULT_JOB = Path("examples") / "ex1_case_a_100ms.yaml"
#: Missed set-point periods the emulated servo tolerates before COMM_TIMEOUT: the protocol's
#: default (20 ms), as a user gets it.
DEMO_MISS_LIMIT = 10


def _clear_idle_watchdog_fault(c, say) -> None:
    """Before any motion: a 20 ms watchdog fault latched while the arm was held at rest (a host
    stall of this machine) is reset, saying so, as a user would; any other fault stops the demo."""
    st = c.request("status")
    msg = (st.get("fault") or {}).get("message", "")
    if st.get("state") == "FAULT" and ("COMM_TIMEOUT" in msg or "no FEEDBACK" in msg):
        say(f"demo: the arm was idle and the watchdog latched: {msg}; rakc reset")
        c.request("reset")
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and c.request("status").get("state") != "IDLE":
            time.sleep(0.05)


def _find_job(arg: str | None) -> Path:
    from rakcd.cli.common import LocalError
    if arg:
        p = Path(arg)
        if not p.is_file():
            raise LocalError(f"{arg}: no such job file")
        return p
    for base in (Path(__file__).resolve().parents[2], Path.cwd()):
        if (base / DEFAULT_JOB).is_file():
            return base / DEFAULT_JOB
    raise LocalError(f"cannot find {DEFAULT_JOB}: run rakc demo from the source tree or pass --job FILE")


def _start_deg(job: Any, servo_joints: int) -> list[float]:
    """The job's start joints (deg), padded with zeros to the servo's joint count."""
    theta0 = getattr(job, "theta0", None)
    deg = [math.degrees(float(x)) for x in theta0] if theta0 is not None else []
    return (deg + [0.0] * servo_joints)[:servo_joints]


def run_demo(args: argparse.Namespace) -> int:
    """Set up the bench, run the job, report; returns the exit code (see module docstring)."""
    from rakcd.cli.common import ExitCode, LocalError
    from rakcd.cli.follow import _follow, _Screen
    from rakcd.cli.runs import (fetch_telemetry,
                                telemetry_arrays, tracking_components, tracking_summary)
    from rakcd.client import Client
    from rakcd.job import JobError
    from rakcd.jobload import load_job
    from rakcd.testing.testbed import Testbed, TestbedError

    job_path = _find_job(args.job)
    try:
        job = load_job(job_path)
    except JobError as exc:
        raise LocalError(str(exc)) from None
    servo_joints = int(getattr(job.robot, "servo_joints", job.robot.n))
    start = _start_deg(job, servo_joints)
    quiet = bool(args.json)
    say = (lambda *a: print(*a, file=sys.stderr)) if quiet else print

    keep = args.keep is not None
    if keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    sim_args = ["--start-deg=" + ",".join(f"{x:g}" for x in start),
                "--miss-limit", str(DEMO_MISS_LIMIT)]
    say(f"demo: job {job_path} ({job.name}, {job.duration:g} s, robot {job.robot_name})")
    say(f"demo: starting sim-puma (arm at {', '.join(f'{x:g}' for x in start)} deg, "
        f"miss limit {DEMO_MISS_LIMIT} periods) and rakcd in a temporary directory")
    try:
        tb = Testbed(sim_args=sim_args, base_dir=args.keep, keep=keep)
        tb.__enter__()
    except TestbedError as exc:
        raise LocalError(f"the demo bench did not come up: {exc}") from None
    try:
        ns = argparse.Namespace(socket=tb.socket, instance=None, timeout=30.0,
                                json=False, interval=None, no_color=getattr(args, "no_color", False))
        with Client(tb.socket, timeout=60.0) as c:
            up = c.request("upload", name=job_path.stem, format="yaml", content=job_path.read_text())
            say(f"demo: rakc upload {job_path.name} -> job {up['job_id']} (checked offline by the daemon)")
            _clear_idle_watchdog_fault(c, say)
            run_id = c.request("start", job_id=up["job_id"])["run_id"]
            say(f"demo: rakc start {up['job_id']} -> run {run_id}")
        screen = _Screen(ns, sys.stderr if quiet else sys.stdout)
        code = _follow(ns, run_id, screen)
        with Client(tb.socket, timeout=30.0) as c:
            status = c.request("status")
            runs = c.request("runs").get("runs") or []
        entry = next((r for r in runs if r.get("run_id") == run_id), {})
        columns, rows, _ = fetch_telemetry(ns, run_id)
        arrays = telemetry_arrays(columns, rows)
        names, units = list(job.row_names), list(job.row_units)
        loop = status.get("loop") or {}
        if quiet:
            print(json.dumps({"job": str(job_path), "job_id": up["job_id"], "run_id": run_id,
                              "outcome": entry.get("outcome"), "cycles": entry.get("cycles"),
                              "rows": len(rows),
                              "tracking": tracking_components(arrays, names, units),
                              "loop": loop, "state": render.state_name(status),
                              "fault": status.get("fault")}, indent=2, sort_keys=True))
        else:
            print()
            print(f"run {run_id}: {entry.get('outcome', 'unknown')}, {entry.get('cycles', '-')} cycles, "
                  f"{len(rows)} telemetry rows")
            for line in tracking_summary(arrays, names, units):
                print(line)
            print("loop statistics (this machine, this run's daemon):")
            for line in render.loop_lines(loop):
                print("  " + line)
            rt = loop.get("realtime") or {}
            if rt:
                print(f"  real time: SCHED_FIFO {'on' if rt.get('sched_fifo') else 'off'}"
                      f"{' (priority %s)' % rt.get('fifo_priority') if rt.get('sched_fifo') else ''}, "
                      f"mlockall {'on' if rt.get('mlockall') else 'off'}, "
                      f"CPU {rt.get('cpu', '-')}")
            if keep:
                print(f"bench kept in {tb.dir} (state/, rakcd.log, sim-puma-1.log)")
        if code == ExitCode.OK and entry.get("outcome") != "completed":
            code = ExitCode.OTHER            # stopped or interrupted: the demo did not run through
        if code != ExitCode.OK:
            say(f"demo: the run did not finish: {render.fault_text(status.get('fault')) or entry.get('outcome')}")
            say(f"--- rakcd log (last lines) ---\n{tb.rakcd_log()[-2000:]}")
        return int(code)
    finally:
        tb.close()


def cmd_demo(args: argparse.Namespace) -> int:
    """`rakc demo` (see module docstring)."""
    return run_demo(args)
