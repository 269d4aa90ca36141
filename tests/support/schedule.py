"""How ``make test`` hands the tests to its two workers (a pytest plugin: tests/conftest.py).

``make test`` runs pytest-xdist with ``--dist loadgroup --no-loadscope-reorder``: a worker takes
a whole group at a time, in the order of the collection.

- A group is a file: its shared bench (tests/support/sharedbench.py) serves all its tests on one
  worker.
- The groups go longest first (longest-processing-time first: no worker is left with one long
  file at the end), by the seconds each file took in ``make test``, in :data:`DURATIONS`.
  ``make durations`` measures them again (``--record-durations``); a file not listed there (a
  new one) goes after the listed ones, as if short: measure again after adding a long one.
  Only the order depends on these figures.
"""

from __future__ import annotations

from pathlib import Path

import pytest

#: seconds per test file in make test ("SECONDS PATH" lines, longest first), from make durations
DURATIONS = Path(__file__).with_name("durations.txt")


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--record-durations", metavar="PATH", default=None,
                     help="write the seconds each test file took (setup, call, teardown) to PATH, "
                          "longest first (tests/support/schedule.py reads tests/support/durations.txt)")


def read_durations(path: Path = DURATIONS) -> dict[str, float]:
    """File (node id path) -> seconds, from a durations file; {} when there is none."""
    out: dict[str, float] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                seconds, name = line.split(None, 1)
                out[name.strip()] = float(seconds)
    return out


def group(item: pytest.Item) -> str:
    """The worker group of a test: its file."""
    return item.nodeid.split("::", 1)[0]


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config,
                                  items: list[pytest.Item]) -> None:
    """Each test's xdist group; the groups longest first (a stable sort: the order within a group,
    and among the groups not measured, is the collection's)."""
    groups: dict[str, str] = {}                         # file -> its group
    for item in items:
        groups[item.nodeid.split("::", 1)[0]] = g = group(item)
        item.add_marker(pytest.mark.xdist_group(g))
    seconds = read_durations()
    total = dict.fromkeys(groups.values(), 0.0)
    for path, g in groups.items():
        total[g] += seconds.get(path, 0.0)
    items.sort(key=lambda item: -total[groups[item.nodeid.split("::", 1)[0]]])


class _Recorder:
    """Sums the reports' durations per file; the controller (not an xdist worker) writes them."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.seconds: dict[str, float] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        f = report.nodeid.split("::", 1)[0]
        self.seconds[f] = self.seconds.get(f, 0.0) + report.duration

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        lines = [f"{s:7.1f} {f}" for f, s in sorted(self.seconds.items(), key=lambda x: -x[1])]
        self.path.write_text("# seconds per test file in make test (setup + call + teardown), longest first;\n"
                             "# written by make durations, read by tests/support/schedule.py (only the order "
                             "of the files depends on them)\n" + "\n".join(lines) + "\n")


def pytest_configure(config: pytest.Config) -> None:
    path = config.getoption("record_durations")
    if path and not hasattr(config, "workerinput"):      # the xdist controller, or a run without xdist
        config.pluginmanager.register(_Recorder(Path(path)), "rakcd-durations")
