"""Session-wide set-up and checks of the test suite.

Plugins of tests/support: ``hoststall`` (a failure during one of this VM's 20 ms watchdog
faults runs again: ``--host-stall-reruns``), ``tiers`` (the folders and markers that make
``make test`` and ``make test-full``: tests/README.md) and ``schedule`` (the xdist groups and
their order: tests/support/durations.txt).

``no_process_left_behind`` (autouse, session scope): every process the tests start (rakcd's
service and loop, its checker and multiprocessing's resource tracker, sim-puma, socat...)
inherits the environment variable :data:`MARK` with this session's id. When the session ends,
any process still carrying the mark is given :data:`GRACE_S` to exit; one still alive after
that fails the session, listed with its pid and command line, and is then killed (by pid), so
one leak is reported, not left running. Processes of other sessions (other checkouts, other
engineers' runs on this machine) carry another id and are not touched.
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

import pytest

pytest_plugins = ("support.hoststall", "support.tiers", "support.schedule")


def _spread_loops_over_cpus() -> None:
    """Under pytest-xdist, worker k's daemons pin their loop to CPU (last - k): by default every
    loop takes the last CPU and every service avoids it, so two workers' real-time loops shared one
    CPU and their services the other (rakcd/testing/testbed.py reads RAKCD_TESTBED_CPU)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw") and worker[2:].isdigit() and "RAKCD_TESTBED_CPU" not in os.environ:
        cpus = sorted(os.sched_getaffinity(0))
        os.environ["RAKCD_TESTBED_CPU"] = str(cpus[-1 - int(worker[2:]) % len(cpus)])


_spread_loops_over_cpus()

MARK = "RAKCD_TEST_SESSION"
GRACE_S = 10.0

os.environ[MARK] = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"   # inherited by every child


def marked_processes(mark: str | None = None) -> dict[int, str]:
    """pid -> command line of the live processes started with this session's mark."""
    token = f"{MARK}={mark or os.environ[MARK]}".encode()
    me = os.getpid()
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        try:
            env = Path(f"/proc/{d}/environ").read_bytes()
            if token not in env.split(b"\0"):
                continue
            fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            if fields[0] == "Z":                        # a zombie: exited, not reaped yet
                continue
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(
                errors="replace").strip()
            if int(fields[1]) == me and "resource_tracker" in cmd:
                continue                    # this pytest's own tracker: it ends with pytest
        except OSError:
            continue
        out[int(d)] = cmd[:200]
    return out


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind():
    yield
    deadline = time.monotonic() + GRACE_S
    left = marked_processes()
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = marked_processes()
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    if left:
        pytest.fail("the test session left processes behind:\n" + "\n".join(
            f"  pid {pid}: {cmd}" for pid, cmd in sorted(left.items())), pytrace=False)
