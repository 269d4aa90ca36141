"""tests/support/hoststall.py: a failure during a host stall's fault (a watchdog fault, or a
following error just after a late wake-up the loop logged) runs again; nothing else does.

Through a real pytest run (a subprocess) on a generated test file: a "fault" is a line added to
rakcd.testing.testbed.WATCHDOG_FAULT_LINES, as a closing Testbed adds its log's watchdog faults.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]

CASES = '''
import pytest

from rakcd.testing import testbed

import time
from datetime import datetime, timezone

FAULT = "rakcd: ERROR rakcd: FAULT: no FEEDBACK from the servo for 22 ms (10 periods; limit 20 ms)"
RUNS = {}


def _stamped(t):
    return datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:23] + "Z " + FAULT


def _count(name):
    RUNS[name] = RUNS.get(name, 0) + 1
    return RUNS[name]


def test_stalled_once():
    if _count("once") == 1:
        testbed.WATCHDOG_FAULT_LINES.append(FAULT)
        raise AssertionError("the arm faulted")


def test_stalled_twice():
    _count("twice")
    testbed.WATCHDOG_FAULT_LINES.append(FAULT)
    raise AssertionError("the arm faulted again")


def test_plain_failure():
    assert _count("plain") == 0, "a real bug"


def test_failure_after_an_older_fault_of_another_bench():
    _count("older")
    testbed.WATCHDOG_FAULT_LINES.append(_stamped(time.time() - 5))   # a bench closed late
    raise AssertionError("a real bug")


def test_passes():
    assert _count("pass") == 1


@pytest.fixture(scope="module")
def bench():
    if _count("bench") == 1:
        testbed.WATCHDOG_FAULT_LINES.append(FAULT)
        raise RuntimeError("the bench did not come up")
    return "up"


def test_a_bench_that_failed_to_come_up_is_set_up_again(bench):
    assert bench == "up"


@pytest.fixture(scope="module")
def shared_run():
    n = _count("shared")
    if n == 1:
        testbed.WATCHDOG_FAULT_LINES.append(FAULT)   # the run came up, and the stall faulted it
    return "fault" if n == 1 else "completed"


def test_a_shared_run_that_a_stall_faulted_is_run_again(shared_run):
    assert shared_run == "completed"


def test_the_next_test_of_the_module_gets_the_new_run(shared_run):
    assert shared_run == "completed" and RUNS["shared"] == 2
'''


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    (tmp_path / "conftest.py").write_text(
        f"import sys\nsys.path.insert(0, {str(TESTS)!r})\n"
        "from support.hoststall import pytest_addoption, pytest_report_teststatus, pytest_runtest_makereport, "
        "pytest_runtest_protocol, pytest_runtest_setup, pytest_terminal_summary, pytest_fixture_setup  # noqa: F401\n")
    (tmp_path / "test_cases.py").write_text(CASES)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:rerunfailures",
                           "-rA", *args, str(tmp_path / "test_cases.py")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)


def test_only_a_failure_during_a_watchdog_fault_runs_once_more(tmp_path: Path) -> None:
    p = _run(tmp_path, "--host-stall-reruns", "1")
    out = p.stdout
    assert p.returncode == 1, out + p.stderr
    assert "3 failed, 5 passed, 4 rerun" in out, out
    assert "PASSED test_cases.py::test_a_shared_run_that_a_stall_faulted_is_run_again" in out
    assert "PASSED test_cases.py::test_the_next_test_of_the_module_gets_the_new_run" in out
    assert "PASSED test_cases.py::test_a_bench_that_failed_to_come_up_is_set_up_again" in out
    assert "PASSED test_cases.py::test_stalled_once" in out
    assert "FAILED test_cases.py::test_stalled_twice" in out and "HostStallFault" in out
    assert "FAILED test_cases.py::test_plain_failure" in out
    assert "RERUN test_cases.py::test_plain_failure" not in out
    assert "RERUN test_cases.py::test_failure_after_an_older_fault_of_another_bench" not in out
    assert "RERUN test_cases.py::test_stalled_once (call): rakcd: ERROR rakcd: FAULT: no FEEDBACK" in out


def test_without_the_option_nothing_runs_again(tmp_path: Path) -> None:
    p = _run(tmp_path)
    assert "6 failed, 1 passed, 1 error in" in p.stdout, p.stdout + p.stderr
    assert "rerun" not in p.stdout.splitlines()[-1]


from rakcd.testing.testbed import watchdog_fault_lines  # noqa: E402

STALL = "2026-12-25T05:36:11.000Z rakcd: WARNING rakcd: the loop woke 15.2 ms late (a host stall): the servo may fall behind"
FOLLOW = "2026-12-25T05:36:11.{ms:03d}Z rakcd: ERROR rakcd: FAULT: following error on joint 5: 2.1 deg > 2 deg"
COMM = "2026-12-25T05:36:12.000Z rakcd: ERROR rakcd: FAULT: servo fault COMM_TIMEOUT: 10 consecutive periods without a set-point (miss limit 10)"


def test_a_watchdog_fault_always_counts():
    assert watchdog_fault_lines(COMM) == [COMM]


def test_a_following_error_counts_only_soon_after_a_logged_stall():
    soon = FOLLOW.format(ms=400)
    assert watchdog_fault_lines("\n".join([STALL, soon])) == [soon]
    assert watchdog_fault_lines(soon) == []                       # no stall logged: a real fault
    late = "2026-12-25T05:36:13.500Z rakcd: ERROR rakcd: FAULT: following error on joint 5: 2.1 deg > 2 deg"
    assert watchdog_fault_lines("\n".join([STALL, late])) == []   # 2.5 s after it: not the stall's
    other = "2026-12-25T05:36:11.300Z rakcd: ERROR rakcd: FAULT: set-point of joint 5 is outside the servo's limits"
    assert watchdog_fault_lines("\n".join([STALL, other])) == []


def test_a_following_error_just_before_a_servo_watchdog_fault_is_the_stalls():
    """A stall the servo had (not the loop) shows only as its COMM_TIMEOUT after the following
    error; a following error with no watchdog fault within a second after it is a real fault."""
    soon = FOLLOW.format(ms=400)
    frame = "2026-12-25T05:36:11.950Z rakcd: WARNING rakcd: servo FAULT frame: COMM_TIMEOUT joint -1 10 consecutive periods without a frame (miss limit 10)"
    assert watchdog_fault_lines("\n".join([soon, frame])) == [soon]
    assert watchdog_fault_lines("\n".join([soon, COMM])) == [COMM, soon]
    much_later = "2026-12-25T05:36:14.000Z rakcd: ERROR rakcd: FAULT: servo fault COMM_TIMEOUT: 10 consecutive periods without a set-point (miss limit 10)"
    assert watchdog_fault_lines("\n".join([soon, much_later])) == [much_later]


def test_a_following_error_the_servo_explains_with_missed_periods_is_the_stalls():
    ln = ("2026-12-25T05:36:11.400Z rakcd: ERROR rakcd: FAULT: following error on joint 5: 2.1 deg > 2 deg; "
          "the servo had just missed 7 periods (a stall of the servo, the line or the host)")
    assert watchdog_fault_lines(ln) == [ln]
