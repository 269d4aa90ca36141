"""A test that fails during one of this VM's host stalls runs again (a pytest plugin:
tests/conftest.py).

``HostStallFault``: a test that fails (or whose bench fixture fails to come up) while rakcd's
log shows a host stall's fault (a 20 ms watchdog fault: the servo's COMM_TIMEOUT, or our
FEEDBACK_TIMEOUT at the servo's miss limit; or a following-error fault within 1 s after the loop
logged a wake-up 10 ms or more late: the arm fell behind while the host held the stream back)
gets that log line attached as the failure's cause (:func:`rakcd.testing.testbed.watchdog_fault_lines`). With
``--host-stall-reruns 8`` (what ``make test`` passes) such a test runs up to eight times more; any
other failure, or a ninth watchdog fault, fails; the summary counts the reruns ("N rerun"). This VM's
hypervisor stalls a process now and then for 20-60 ms, as long as the protocol's default
watchdog; tests keep that default (bench/bench_isolation.py counts these faults per phase).

Written here rather than taken from pytest-rerunfailures: under pytest-xdist that plugin asks
the controller over a socket, a byte per ``recv`` on a thread that waits for the GIL, twice per
test. That cost ~40 ms per test here, ~20 s of a 2-minute ``make test``.
"""

from __future__ import annotations

import time
from datetime import datetime, timezone

import pytest
from _pytest.runner import runtestprotocol

from rakcd.testing import testbed as _testbed


class HostStallFault(Exception):
    """A test failure that coincided with a 20 ms watchdog fault in rakcd's log."""


#: seconds before the n-th rerun: n x this, at most RERUN_PAUSE_MAX_S
RERUN_PAUSE_S = 3.0
RERUN_PAUSE_MAX_S = 15.0


def pytest_addoption(parser) -> None:
    parser.addoption("--host-stall-reruns", type=int, default=0, metavar="N",
                     help="run a test that failed during a 20 ms watchdog fault (HostStallFault) "
                          "up to N times more (tests/support/hoststall.py)")


#: (fixturedef, request) of the fixtures set up during the current attempt of a test
_SET_UP: list = []


@pytest.hookimpl(hookwrapper=True)
def pytest_fixture_setup(fixturedef, request):
    yield
    _SET_UP.append((fixturedef, request))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item) -> None:
    _SET_UP.clear()
    item._watchdog_mark = len(_testbed.WATCHDOG_FAULT_LINES)
    item._watchdog_live = {id(tb): len(tb.watchdog_faults()) for tb in list(_testbed.LIVE)}
    item._watchdog_t0 = time.time()


def _since(lines: list[str], t0: float) -> list[str]:
    """The fault lines logged at or after ``t0`` (a bench a fixture closes after the test began
    adds its older faults; they are not this test's). A line without its timestamp is kept."""
    out = []
    for line in lines:
        try:
            t = datetime.strptime(line[:23], "%Y-%m-%dT%H:%M:%S.%f").replace(tzinfo=timezone.utc).timestamp()
        except ValueError:
            t = t0
        if t >= t0 - 0.001:
            out.append(line)
    return out


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    lines: list[str] = []
    if call.when in ("setup", "call") and call.excinfo is not None and not call.excinfo.errisinstance(
            pytest.skip.Exception):
        lines = _testbed.WATCHDOG_FAULT_LINES[getattr(item, "_watchdog_mark", 0):]
        seen = getattr(item, "_watchdog_live", {})
        for tb in list(_testbed.LIVE):  # open ones (fixtures): the lines since this test began
            lines = lines + tb.watchdog_faults()[seen.get(id(tb), 0):]
        lines = _since(lines, getattr(item, "_watchdog_t0", 0.0))
        if lines:
            root = call.excinfo.value
            while root.__cause__ is not None:
                root = root.__cause__
            root.__cause__ = HostStallFault("; ".join(dict.fromkeys(lines))[:500])
    outcome = yield
    if lines:
        outcome.get_result().host_stall = "; ".join(dict.fromkeys(lines))[:300]


def _forget_failed_fixtures(item) -> None:
    """Before a rerun: fixtures whose set-up failed (a bench that did not come up) are set up
    again, not answered from their cached error; so are the module- and class-scoped fixtures set
    up during the failed attempt (a module's shared run that the stall faulted: the next tests of
    the module get the new run; session fixtures stay). Each is finished first, its finalizers
    run (a bench half started is stopped, not leaked; a finalizer's error is printed, the rerun
    goes on); the item gets fresh function arguments."""
    done = set()
    for fixturedef, request in list(_SET_UP):
        cached = fixturedef.cached_result
        if cached is not None and (fixturedef.scope in ("module", "class") or cached[2] is not None):
            _finish(fixturedef, request)
            done.add(id(fixturedef))
    _SET_UP.clear()
    info = getattr(item, "_fixtureinfo", None)
    for defs in (info.name2fixturedefs.values() if info is not None else ()):
        for fixturedef in defs:
            cached = getattr(fixturedef, "cached_result", None)
            if cached is not None and cached[2] is not None and id(fixturedef) not in done:
                _finish(fixturedef, item._request)
    stack = item.session._setupstate.stack
    if item in stack:
        del stack[item]
    item._initrequest()


def _finish(fixturedef, request) -> None:
    """Tear a fixture down (its finalizers run, its cached value goes)."""
    try:
        fixturedef.finish(request)
    except (Exception, pytest.fail.Exception) as exc:  # noqa: BLE001 - reported; set up again
        fixturedef.cached_result = None
        print(f"\nhost-stall rerun: tearing down fixture {fixturedef.argname!r} failed: {exc!r}")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    reruns = item.config.getoption("host_stall_reruns")
    if not reruns:
        return None
    item.ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
    for attempt in range(reruns + 1):
        reports = runtestprotocol(item, nextitem=nextitem, log=False)
        again = attempt < reruns and any(r.failed and getattr(r, "host_stall", False) for r in reports)
        for r in reports:
            if again and r.failed:
                r.outcome = "rerun"
            item.ihook.pytest_runtest_logreport(report=r)
        if not again:
            break
        _forget_failed_fixtures(item)
        # the stalls come in bursts of a minute or so, every few seconds: the later attempts
        # wait longer, so that the last ones run after the burst
        time.sleep(min(RERUN_PAUSE_S * attempt, RERUN_PAUSE_MAX_S))
    item.ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
    return True


def pytest_report_teststatus(report):
    if report.outcome == "rerun":
        return "rerun", "R", ("RERUN", {"yellow": True})
    return None


def pytest_terminal_summary(terminalreporter) -> None:
    """Each rerun with the watchdog fault that caused it (also in CI's log)."""
    reports = terminalreporter.stats.get("rerun", [])
    if reports:
        terminalreporter.section("host-stall reruns")
        for r in reports:
            terminalreporter.line(f"RERUN {r.nodeid} ({r.when}): {getattr(r, 'host_stall', '?')}")
