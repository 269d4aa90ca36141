"""Every command in README.md is run as written, or named here with the reason it is not.

The commands are the ``$ `` lines of the README's ``console`` blocks. Each block runs in a
temporary directory that stands for the top of a checkout (``examples/`` and ``bench/`` are links
to the repository's, ``.venv`` to the venv that runs the tests), in one bash, with that venv first
on ``PATH``. A command
passes when it exits 0; a ``CMD; echo $?`` passes when it prints the exit code the README shows.
The output the README shows must be printed, except lines with a digit in them (times, ids, counts,
paths from ``mktemp``) and ``...``. Where the README waits ("wait for ``sim-puma: ready``"), the
block waits for the same thing (:data:`WAIT_AFTER`).

A README command that no test here runs and :data:`NOT_RUN` does not name fails
:func:`test_every_readme_command_is_run_or_named_with_its_reason`.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from rakcd.testing import testbed

#: real processes (bash, rakc, rakcd, sim-puma); the fast tier keeps the tests marked smoke below
pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
BIN = Path(sys.executable).parent

#: README commands no test here runs, and why (the command as written -> the reason)
NOT_RUN: dict[str, str] = {
    "python3 -m venv .venv": "installs into the checkout; the suite runs in the venv `make` made with the same "
                             "commands (Makefile, $(STAMP))",
    ".venv/bin/pip install .": "installs into the checkout's venv; `make` installs '.[test]', which holds the core",
    ".venv/bin/pip install '.[all]'": "installs into the checkout's venv; '.[test]' (what `make` installs) holds '.[all]'",
    "make demo": "runs `rakc demo` after setting up .venv: tests/e2e/test_cli_daemon.py::test_demo runs `rakc demo` "
                 "(a shortened Case A) and test_demo_json_keep the full one",
    "make test": "the suite itself",
}

#: the README's section headings whose console block the tests named run, every command of it
#: (a command added to such a block is run by them as it stands)
BLOCK_TESTS: dict[str, tuple[str, ...]] = {
    "Quick start by hand": ("test_quick_start_runs_as_written",),
    "Offline: the paper's runs": ("test_offline_case_a_runs_as_written", "test_offline_five_paper_runs_as_written"),
    "First day with your arm": ("test_first_day_runs_as_written",),
}

#: after a command run in the background, what the README tells the reader to wait for: the
#: program -> (the option naming what to wait on, the bash function below that waits on it)
WAIT_AFTER: dict[str, tuple[str, str]] = {
    "sim-puma": ("--pty", "__wait_for_path"),    # "sim-puma: ready": the pty link is there
    "rakcd": ("--socket", "__wait_for_idle"),     # "state CONNECTING -> IDLE"
}

#: bash functions the blocks' waits use (each gives up after its timeout and lets the block go on)
WAIT_FUNCTIONS = r"""
__wait_for_path() { local i; for i in $(seq 300); do [ -e "$1" ] && return 0; sleep 0.1; done; return 1; }
__wait_for_idle() {
    local i
    for i in $(seq 600); do
        rakc --socket "$1" --timeout 2 status --json 2>/dev/null | grep -q '"state": "IDLE"' && return 0
        sleep 0.1
    done
    return 1
}
trap 'jobs -p | xargs -r kill 2>/dev/null; wait' EXIT
"""

RC_MARK = "__readme_rc__"


@dataclass
class Command:
    text: str                       # the command as written (continuation lines joined)
    shown: list[str] = field(default_factory=list)   # the output the README shows under it


@dataclass
class Block:
    heading: str
    commands: list[Command]


def readme_blocks(text: str) -> list[Block]:
    """The README's console blocks, each with the ``## `` heading it is under."""
    blocks: list[Block] = []
    heading, inside, cmds = "", False, []
    lines = iter(text.splitlines())
    for line in lines:
        if not inside and line.startswith("## "):
            heading = line[3:].strip()
        elif not inside and line.strip() == "```console":
            inside, cmds = True, []
        elif inside and line.strip() == "```":
            inside = False
            blocks.append(Block(heading, cmds))
        elif inside and line.startswith("$ "):
            cmd = line[2:]
            while cmd.endswith("\\"):
                cmd = cmd[:-1].rstrip() + " " + next(lines).strip()
            cmds.append(Command(cmd.strip()))
        elif inside and cmds:
            cmds[-1].shown.append(line)
    return blocks


def _norm(line: str) -> str:
    return " ".join(line.split())


def _checkable(line: str) -> bool:
    """A shown output line that must appear as written: no digit in it, not an elision."""
    s = line.strip()
    return bool(s) and not re.search(r"\d", s) and s not in ("...", "…")


def _echoed_code(cmd: Command) -> int | None:
    """For ``CMD; echo $?``: the exit code the README shows (its last output line)."""
    if not cmd.text.endswith("; echo $?"):
        return None
    last = [ln.strip() for ln in cmd.shown if ln.strip()]
    assert last and last[-1].isdigit(), f"{cmd.text!r}: the README shows no exit code under it"
    return int(last[-1])


def _wait_line(cmd: str) -> str | None:
    """The wait to run after a background command (WAIT_AFTER), as a bash line."""
    if not cmd.endswith("&"):
        return None
    words = shlex.split(cmd[:-1], posix=False)
    prog = words[0]
    assert prog in WAIT_AFTER, f"{cmd!r} runs in the background: say in WAIT_AFTER what to wait for"
    option, func = WAIT_AFTER[prog]
    assert option in words, f"{cmd!r}: no {option} to wait on"
    return f'{func} "{words[words.index(option) + 1]}"'


@dataclass
class Ran:
    output: str
    rcs: list[int]
    segments: list[str]


def run_block(block: Block, cwd: Path, timeout: float) -> Ran:
    """Run a console block's commands in order in one bash in ``cwd``; each command's exit code
    and the output printed up to it."""
    script = [WAIT_FUNCTIONS]
    for i, cmd in enumerate(block.commands):
        script.append(cmd.text)
        script.append(f'printf "\\n{RC_MARK} {i} %d\\n" $?')
        wait = _wait_line(cmd.text)
        if wait:
            script.append(wait)
    env = {k: v for k, v in os.environ.items() if k not in ("RAKCD_SOCKET", "RAKCD_INSTANCE")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["TMPDIR"] = str(cwd)
    proc = subprocess.Popen(["bash", "--noprofile", "--norc", "-c", "\n".join(script)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)      # the block's own session: its bash and background jobs
        out, _ = proc.communicate(timeout=30)
        out += f"\n(the block did not finish within {timeout:g} s)"
    testbed.WATCHDOG_FAULT_LINES.extend(testbed.watchdog_fault_lines(out))   # a host stall: run once more
    rcs: list[int] = [-1] * len(block.commands)
    segments: list[str] = [""] * len(block.commands)
    seg: list[str] = []
    for line in out.splitlines():
        m = re.fullmatch(rf"{RC_MARK} (\d+) (-?\d+)", line)
        if m:
            i = int(m.group(1))
            rcs[i], segments[i], seg = int(m.group(2)), "\n".join(seg), []
        else:
            seg.append(line)
    return Ran(out, rcs, segments)


def check_ran_as_written(block: Block, ran: Ran) -> None:
    """Every command exited 0 (or printed the code the README shows); every shown line without a
    digit was printed."""
    printed = {_norm(ln) for ln in ran.output.splitlines()}
    for i, cmd in enumerate(block.commands):
        assert ran.rcs[i] == 0, f"{cmd.text!r} exited {ran.rcs[i]}:\n{ran.segments[i][-3000:]}\n---\n{ran.output[-3000:]}"
        code = _echoed_code(cmd)
        if code is not None:
            got = [ln.strip() for ln in ran.segments[i].splitlines() if ln.strip().isdigit()]
            assert got and int(got[-1]) == code, f"{cmd.text!r}: the README shows exit code {code}, got {got}"
        missing = [ln for ln in cmd.shown if _checkable(ln) and _norm(ln) not in printed]
        assert not missing, f"{cmd.text!r}: the README shows {missing}, not printed:\n{ran.output[-4000:]}"


def _block(heading: str) -> Block:
    [block] = [b for b in readme_blocks(README.read_text()) if b.heading == heading]
    return block


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """A directory standing for the top of a checkout: the README's commands name examples/,
    bench/ and .venv/ (here the venv that runs the tests)."""
    for name in ("examples", "bench"):
        (tmp_path / name).symlink_to(REPO / name, target_is_directory=True)
    (tmp_path / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    return tmp_path


def _may_use_sched_fifo() -> bool:
    r = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"],
                       capture_output=True)
    return r.returncode == 0


# ---------------------------------------------------------------------------------------- the tests


@pytest.mark.smoke("the guard: a README command that no test runs and NOT_RUN does not name fails here")
def test_every_readme_command_is_run_or_named_with_its_reason() -> None:
    blocks = readme_blocks(README.read_text())
    assert blocks, "README.md has no console block"
    this = Path(__file__).read_text()
    unclaimed, run = [], set()
    for block in blocks:
        tests = BLOCK_TESTS.get(block.heading)
        if tests is not None:
            for test in tests:
                assert f"def {test}(" in this, f"BLOCK_TESTS names {test}, which is not in this file"
            run.update(c.text for c in block.commands)
            continue
        unclaimed += [c.text for c in block.commands if c.text not in NOT_RUN]
    assert not unclaimed, f"README commands no test runs (run them here, or say in NOT_RUN why not): {unclaimed}"
    headings = {b.heading for b in blocks}
    assert set(BLOCK_TESTS) <= headings, f"BLOCK_TESTS names sections without a console block: {set(BLOCK_TESTS) - headings}"
    commands = {c.text for b in blocks for c in b.commands}
    stale = sorted(set(NOT_RUN) - commands)
    assert not stale, f"NOT_RUN names commands the README no longer has: {stale}"
    assert not set(NOT_RUN) & run, "a command is both run and named in NOT_RUN"


@pytest.mark.smoke("the extraction the guard relies on, on a sample text (in process, a few ms)")
def test_readme_block_parsing() -> None:
    """The extraction itself: headings, continuation lines, shown output, echoed codes, waits."""
    text = ("## A\n```console\n$ echo one \\\n   two\none two\n$ false; echo $?\n1\n```\n"
            "## B\n```text\n$ not a command\n```\n```console\n$ sim-puma --pty $QS/servo &\n```\n")
    a, b = readme_blocks(text)
    assert (a.heading, [c.text for c in a.commands]) == ("A", ["echo one two", "false; echo $?"])
    assert a.commands[0].shown == ["one two"] and _echoed_code(a.commands[1]) == 1
    assert b.heading == "B" and _wait_line(b.commands[0].text) == '__wait_for_path "$QS/servo"'
    assert _checkable("state:      IDLE  (cause: CONNECTED)") and not _checkable("jc38b1ff1b9c")
    assert not _checkable("...")


@pytest.mark.full_only("35-60 s: sim-puma and rakcd on a pty, the paper's Case A uploaded, started, watched, "
                       "a movej, a refusal, SIGTERM, an offline replay; make test's smoke tests run each step "
                       "(test_cli_daemon, test_daemon_motion, test_replay)")
def test_quick_start_runs_as_written(checkout: Path) -> None:
    """The quick start: sim-puma on a pty, rakcd on it, rakc status, upload, start, watch,
    telemetry, movej, a refused start, SIGTERM, rakc replay, each command as the README writes it."""
    if not _may_use_sched_fifo():
        pytest.skip("the quick start's sim-puma runs SCHED_FIFO (root or CAP_SYS_NICE); without it it may starve")
    block = _block("Quick start by hand")
    ran = run_block(block, checkout, timeout=240)
    check_ran_as_written(block, ran)
    assert re.search(r"run \S+ ended: completed, 1500 cycles", ran.output), ran.output[-3000:]
    assert "set-points identical bit for bit" in ran.output


@pytest.mark.full_only("30-50 s: sim-puma and rakcd on a pty, an approach, a job at full and at half speed, a blended path; "
                       "make test's smoke tests run each step (test_approach_daemon, test_supervisor's "
                       "speed override, test_rotate_daemon)")
def test_first_day_runs_as_written(checkout: Path) -> None:
    """The first-day block: upload, start with --approach, the speed override, a movej away and
    the approach again, then the blended waypoints path, each command as the README writes it."""
    if not _may_use_sched_fifo():
        pytest.skip("sim-puma runs SCHED_FIFO (root or CAP_SYS_NICE); without it it may starve")
    block = _block("First day with your arm")
    ran = run_block(block, checkout, timeout=240)
    check_ran_as_written(block, ran)
    ends = re.findall(r"run \S+ ended: completed, (\d+) cycles", ran.output)
    assert len(ends) == 4, ran.output[-3000:]        # the job, the movej away, the job, the path
    assert int(ends[2]) > 1.5 * int(ends[0])          # the second time at half speed
    assert int(ends[3]) > 1000                        # the blended path, at full speed again


@pytest.mark.smoke("rakc sim on the paper's Case A as the README shows it, its figures compared line by line")
def test_offline_case_a_runs_as_written(checkout: Path) -> None:
    """rakc sim prints the tracking errors the README quotes for Case A, to the digit."""
    block = _block("Offline: the paper's runs")
    first = block.commands[0]
    assert first.text == "rakc sim examples/ex1_case_a_100ms.yaml"
    ran = run_block(Block(block.heading, [first]), checkout, timeout=240)
    check_ran_as_written(Block(block.heading, [first]), ran)
    printed = {_norm(ln) for ln in ran.output.splitlines()}
    figures = [ln for ln in first.shown if re.match(r"\s+[xyzh] \(mm\)|\s+max (joint speed|\|\|H\|\|)", ln)]
    assert len(figures) == 6, first.shown
    wrong = [ln for ln in figures if _norm(ln) not in printed]
    assert not wrong, f"the README quotes {wrong}; rakc sim printed:\n{ran.output}"


@pytest.mark.full_only("the five paper runs offline, one rakc sim process; "
                       "tests/unit/test_core_simulate.py holds each run to its bounds in make test")
def test_offline_five_paper_runs_as_written(checkout: Path) -> None:
    """The README's second offline command: one table row per paper run, none diverged."""
    block = _block("Offline: the paper's runs")
    rest = Block(block.heading, block.commands[1:])
    assert rest.commands, "the offline block has one command only"
    ran = run_block(rest, checkout, timeout=300)
    check_ran_as_written(rest, ran)
    rows = [ln.split() for ln in ran.output.splitlines() if ln.startswith(("ex1_", "ex2_"))]
    assert len(rows) == 5 and all("no" in r for r in rows), ran.output


@pytest.mark.smoke("the README's loop-timing table is the one bench/readme_timing.py writes")
def test_the_loop_timing_table_is_the_generated_one() -> None:
    """README.md's loop-timing section holds the table ``make bench`` writes (bench/readme_timing.py:
    the hot-loop step on both backends and the daemon's own compute figure, the one ``make demo``
    prints), between its markers; the figures themselves vary with the host."""
    text = README.read_text()
    section = text.split("<!-- loop-timing:begin -->", 1)[1].split("<!-- loop-timing:end -->", 1)[0]
    lines = section.strip().splitlines()
    assert lines[0] == "| Case A, T_J = 100 ms (us) | median | p99 | p99.9 | max |", lines[:1]
    rows = [ln.split("|")[1].strip() for ln in lines[2:] if ln.startswith("|")]
    assert rows == ["step, hot loop, compiled (`bench/bench_core.py`)",
                    "step, hot loop, numpy (`bench/bench_core.py`)",
                    "step in the daemon's loop, compiled (`make demo` \"compute\")"], rows
    assert lines[-1].startswith("Measured by `make bench` on ")


@pytest.mark.smoke("the README's extras table against pyproject.toml")
def test_the_readme_names_every_extra_and_the_core() -> None:
    """Every extra of pyproject.toml has its row in the README's extras table (what it installs),
    and the core dependencies are named where the README says what the core is."""
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    text = README.read_text()
    rows = set(re.findall(r"^\| `([a-z0-9-]+)` \|", text, flags=re.M))
    assert set(project["optional-dependencies"]) <= rows, set(project["optional-dependencies"]) - rows
    core = text.split("That is the core (", 1)[1].split(")", 1)[0].lower()
    for dep in project["dependencies"]:
        name = re.split(r"[<>=\[ ]", dep, 1)[0].lower()
        assert name in core, (name, core)
