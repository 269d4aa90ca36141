"""`rakc jog` and `rakc teach` on a real pty: key bytes typed into the terminal move the arm
through rakcd and sim-puma; the taught file uploads and runs."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from rakcd.testing.testbed import Testbed, stop_process
from support.sharedbench import SharedBench, module_bench

START = "--start-deg=-45,-20,-5,0,50,0"
HOME = [-45.0, -20.0, -5.0, 0.0, 50.0, 0.0]


_cli_bench = module_bench("_cli_bench", "live-cli", HOME, [START])


@pytest.fixture
def bench(_cli_bench: SharedBench) -> Testbed:
    """The module's bench, reset: IDLE, no job, the arm at HOME."""
    return _cli_bench.get()


class Terminal:
    """``rakc ARGS`` with its stdin and stdout on the slave of a pty (a terminal) of ``COLUMNS``
    columns: the status line is cut to the terminal's width, and teach's note is at its end."""

    COLUMNS = 200

    def __init__(self, socket: str, *args: str) -> None:
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, self.COLUMNS, 0, 0))
        # the pty's size, not the one pytest-xdist's workers export (COLUMNS=80 would win)
        env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
        env["NO_COLOR"] = "1"
        self.proc = subprocess.Popen([sys.executable, "-m", "rakcd.cli.main", "--socket", socket,
                                      *args], stdin=slave, stdout=slave, stderr=subprocess.PIPE,
                                     env=env, close_fds=True)
        os.close(slave)
        self.out = b""

    def read(self, seconds: float) -> str:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            r, _, _ = select.select([self.master], [], [], left)
            if r:
                try:
                    self.out += os.read(self.master, 65536)
                except OSError:  # the child closed the terminal
                    break
        return self.out.decode(errors="replace")

    def wait_for(self, text: str, timeout: float = 20.0, tb: Testbed | None = None) -> str:
        end = time.monotonic() + timeout
        while text not in self.out.decode(errors="replace"):
            if time.monotonic() > end or self.proc.poll() is not None:
                fault = tb.status()["fault"] if tb is not None else None
                raise AssertionError(f"{text!r} not shown; terminal: {self.out[-600:]!r}; "
                                     f"stderr: {self.proc.stderr.read() if self.proc.poll() is not None else ''}"
                                     f"; fault: {fault}")
            self.read(0.05)
        return self.out.decode(errors="replace")

    def hold_key(self, key: bytes, seconds: float, repeat_s: float = 0.05) -> None:
        """A key held down: the terminal's key repeat sends it every ``repeat_s``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            os.write(self.master, key)
            self.read(repeat_s)

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)
        self.read(0.1)

    def close(self) -> int | None:
        try:
            code = self.proc.wait(15)
            self.read(0.3)  # what it wrote before exiting
            return code
        finally:
            if self.proc.poll() is None:
                stop_process(self.proc)
            os.close(self.master)


def _status_lines(text: str) -> list[str]:
    return [s for s in re.split(r"[\r\n]", text.replace("\x1b[K", "")) if s.startswith("jog ")]


def test_jog_on_a_pty_moves_joint_1_and_shows_the_live_status(bench: Testbed) -> None:
    tb = bench
    q0 = tb.status()["joints_deg"]
    term = Terminal(tb.socket, "jog", "--speed-deg-s", "10")
    try:
        term.wait_for("live mode (run")
        term.wait_for("NO_WARNING")
        term.hold_key(b"q", 1.0)  # joint 1 + at 10 deg/s for ~1 s
        text = term.read(1.0)     # released: the deadman stops it 70 ms after the last repeat
        q1 = tb.status()["joints_deg"]
        term.type(b"x")
        code = term.close()
    finally:
        if term.proc.poll() is None:
            stop_process(term.proc)
    lines = _status_lines(term.out.decode(errors="replace"))
    assert any("| j1+ |" in s and "NO_WARNING" in s for s in lines), lines[-5:]
    assert code == 0, term.out[-1000:]
    assert 8.0 < q1[0] - q0[0] < 13.0, (q0, q1)  # ~1 s of keys at 10 deg/s, then the deadman
    assert all(abs(a - b) < 0.05 for a, b in zip(q1[1:], q0[1:]))
    st = tb.status()
    assert st["state"] == "IDLE" and st["cause"] == "STOPPED", st
    assert "stopped: state IDLE" in text + term.out.decode(errors="replace")


def _stop_after_release(tb: Testbed, term: Terminal, repeat_delay_s: float, repeat_s: float,
                        held_s: float) -> tuple[float, float]:
    """A key held as a terminal repeats it (the press, ``repeat_delay_s``, then every
    ``repeat_s``) for ``held_s``, released: (seconds from the last key byte to the commanded
    joint 1 coming to rest, joint 1's travel in deg)."""
    q0 = tb.status()["commanded_deg"][0]
    t0 = time.monotonic()
    os.write(term.master, b"q")
    time.sleep(repeat_delay_s)
    while time.monotonic() - t0 < held_s:
        os.write(term.master, b"q")
        time.sleep(repeat_s)
    last = time.monotonic()
    # stopped: joint 1's commanded speed under 0.5 deg/s (5 % of the jog's) for 50 ms; the
    # controller's own convergence onto the halted target moves it by less than that
    prev, t_prev, still_since = None, None, None
    while time.monotonic() - last < 2.0:
        q = tb.status()["commanded_deg"][0]
        now = time.monotonic()
        if prev is not None and abs(q - prev) / (now - t_prev) < 0.5:
            if still_since is None:
                still_since = t_prev
            elif now - still_since > 0.05:
                break
        elif prev is not None:
            still_since = None
        prev, t_prev = q, now
        time.sleep(0.004)
    assert still_since is not None
    return still_since - last, prev - q0


def _jog_and_release(tb: Testbed, *options: str) -> tuple[float, float]:
    """``rakc jog`` on a pty, joint 1 held as a terminal repeats it for 1.5 s, released:
    :func:`_stop_after_release`'s (seconds to rest, travel in deg); then quit."""
    term = Terminal(tb.socket, "jog", "--speed-deg-s", "10", *options)
    try:
        term.wait_for("NO_WARNING")
        got = _stop_after_release(tb, term, 0.5, 1 / 30, 1.5)
        term.type(b"x")
        assert term.close() == 0
    finally:
        if term.proc.poll() is None:
            stop_process(term.proc)
    return got


@pytest.mark.smoke("the deadman jog: real key bytes with a terminal's repeat on a pty, the stop after release")
def test_jog_stops_within_100_ms_of_the_keys_last_repeat(bench: Testbed) -> None:
    """A terminal's repeat (0.5 s delay, then 30 Hz) for 1.5 s, released: the commanded joint is
    still within 100 ms of the last repeat (the deadman's 70 ms, then the deceleration); with
    --latch the jog goes on for --hold (0.6 s) after it."""
    tb = bench
    stop_s, moved = _jog_and_release(tb)
    latch_s, _ = _jog_and_release(tb, "--latch")
    print(f"[jog] deadman: still {stop_s * 1000:.0f} ms after the last repeat ({moved:.2f} deg "
          f"travelled); --latch: {latch_s * 1000:.0f} ms")
    assert 12.0 < moved < 17.0, moved                 # ~1.5 s at 10 deg/s
    assert stop_s < 0.1 + 0.05, stop_s                # 100 ms, and a status poll's age
    assert latch_s > 0.45, latch_s                    # the latch goes on for --hold


def _teach(tb: Testbed, job: Path, keys: tuple[bytes, bytes], *options: str) -> tuple[str, list[float]]:
    """``rakc teach JOB OPTIONS`` on a pty: each of ``keys`` held 0.8 s (a joint's jog), then p
    records a waypoint; then quit. (the file's text, the joints at the last waypoint)."""
    term = Terminal(tb.socket, "teach", str(job), "--speed-deg-s", "20", *options)
    try:
        term.wait_for("NO_WARNING")
        for n, key in enumerate(keys, 1):
            term.hold_key(key, 0.8)
            term.read(1.0)
            term.type(b"p")
            term.wait_for(f"waypoint {n}", tb=tb)
        taught = tb.status()["joints_deg"]
        term.type(b"x")
        code = term.close()
    finally:
        if term.proc.poll() is None:
            stop_process(term.proc)
    assert code == 0, term.out[-1000:]
    return job.read_text(), taught


def _run_from_home(tb: Testbed, text: str) -> dict:
    """Back to HOME (where the teaching started), then ``text`` uploaded and run: its final status."""
    tb.call("movej", joints_deg=HOME, duration_s=2.0)
    tb.wait_state("IDLE", timeout=20)
    up = tb.request("upload", name="taught.yaml", format="yaml", content=text)
    assert up["ok"], up
    started = tb.request("start", job_id=up["result"]["job_id"])
    assert started["ok"], (started, tb.status()["fault"])
    tb.wait_state("MOVING", "IDLE")
    st = tb.wait_state("IDLE", "FAULT", timeout=60)
    assert st["state"] == "IDLE" and st["cause"] == "MOTION_DONE", st
    return st


def test_teach_on_a_pty_writes_a_job_that_uploads_and_runs(bench: Testbed, tmp_path: Path) -> None:
    text, taught = _teach(bench, tmp_path / "taught.yaml", (b"w", b"y"))    # joint 2 +, joint 6 +
    assert text.count("type: cycloidal") == 2, text
    st = _run_from_home(bench, text)                                  # it ends at the second waypoint
    for a, b in zip(st["joints_deg"], taught):
        assert a == pytest.approx(b, abs=0.05)


@pytest.mark.smoke("rakc teach --form waypoints on a pty: the tool's poses as a blended Cartesian job that uploads and runs")
def test_teach_waypoints_on_a_pty_writes_a_cartesian_job_that_uploads_and_runs(bench: Testbed, tmp_path: Path) -> None:
    pytest.importorskip("toppra", reason="needs the 'paths' extra: pip install 'rakcd[paths]'")
    text, taught = _teach(bench, tmp_path / "path.yaml", (b"q", b"w"),   # joint 1 +, joint 2 +
                          "--form", "waypoints", "--blend-mm", "15")
    assert text.count("type: waypoints") == 1 and text.count("position_mm:") == 3, text
    assert "blend_mm: 15" in text, text                               # the inner waypoint, blended
    st = _run_from_home(bench, text)                                  # the path starts where teaching did
    for a, b in zip(st["joints_deg"], taught):                        # the last pose: the taught joints
        assert a == pytest.approx(b, abs=0.1)
