"""Unit tests of the rakc CLI's pure parts, and its failure paths that need no daemon.

The commands against a real rakcd + sim-puma are in tests/e2e/test_cli_daemon.py.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from rakcd.cli import render
from rakcd.client import RequestRefused, resolve_socket
from rakcd.cli.common import ExitCode
from rakcd.cli.jobs import _job_error_text, _yaml_line_of
from rakcd.cli.main import main
from rakcd.cli.parser import build_parser
from rakcd.cli.telemetry import telemetry_arrays, tracking_summary

REPO = Path(__file__).resolve().parents[2]
COMMANDS = ("upload", "list", "jobs", "start", "stop", "estop", "hold", "resume", "reset", "speed", "movej",
            "metrics", "status",
            "watch", "runs", "telemetry", "report", "sim", "demo", "replay", "jog", "teach", "sweep", "schema")


# -- socket choice ----------------------------------------------------------------------------
def test_socket_precedence(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "arm1").mkdir(parents=True)
    env = {"RAKCD_SOCKET": "/x/env.sock", "RAKCD_INSTANCE": "arm2"}
    assert resolve_socket("/x/arg.sock", "arm1", env, str(run)) == "/x/arg.sock"
    assert resolve_socket(None, "arm1", env, str(run)) == str(run / "arm1" / "rakcd.sock")
    assert resolve_socket(None, None, env, str(run)) == "/x/env.sock"
    assert resolve_socket(None, "arm1", {"RAKCD_INSTANCE": "arm2"}, str(run)) == str(run / "arm1" / "rakcd.sock")
    assert resolve_socket(None, None, {"RAKCD_INSTANCE": "arm2"}, str(run)) == str(run / "arm2" / "rakcd.sock")
    # Nothing given, nothing running: the contract default (under run_dir).
    assert resolve_socket(None, None, {}, str(run)) == str(run / "rakcd.sock")
    # Exactly one instance socket: that one.
    (run / "arm1" / "rakcd.sock").touch()
    assert resolve_socket(None, None, {}, str(run)) == str(run / "arm1" / "rakcd.sock")
    # Two: ambiguous, back to the default (whose error lists the instances).
    (run / "arm2").mkdir()
    (run / "arm2" / "rakcd.sock").touch()
    assert resolve_socket(None, None, {}, str(run)) == str(run / "rakcd.sock")
    (run / "rakcd.sock").touch()
    assert resolve_socket(None, None, {}, str(run)) == str(run / "rakcd.sock")


def _run_cli(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """rakc as a user runs it: a separate process (`python -m rakcd.cli.main`)."""
    e = dict(os.environ)
    e.pop("RAKCD_SOCKET", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "rakcd.cli.main", *argv], capture_output=True,
                          text=True, timeout=60, env=e)


def test_daemon_not_running_exit_3_with_advice(tmp_path: Path) -> None:
    sock = tmp_path / "none.sock"
    r = _run_cli("--socket", str(sock), "status")
    assert r.returncode == ExitCode.UNREACHABLE == 3
    assert f"rakcd is not running at {sock}" in r.stderr
    assert "systemctl start rakcd@NAME" in r.stderr and "--socket" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    # The environment variable works the same way, after the subcommand too.
    r = _run_cli("list", env={"RAKCD_SOCKET": str(sock)})
    assert r.returncode == 3 and str(sock) in r.stderr


def test_stale_socket_file_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()                                   # the file stays, nobody listens
    r = _run_cli("status", "--socket", str(path))
    assert r.returncode == 3
    assert "left over" in r.stderr and "Traceback" not in r.stderr


def test_not_a_socket(tmp_path: Path) -> None:
    path = tmp_path / "file.txt"
    path.write_text("x")
    r = _run_cli("--socket", str(path), "runs")
    assert r.returncode == 3 and str(path) in r.stderr and "Traceback" not in r.stderr


def test_daemon_that_hangs_times_out(tmp_path: Path) -> None:
    """A listener that never answers: exit 3 after --timeout, no traceback."""
    path = tmp_path / "mute.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    srv.listen(4)
    try:
        r = _run_cli("--socket", str(path), "--timeout", "0.5", "status")
    finally:
        srv.close()
    assert r.returncode == 3
    assert "did not answer 'status'" in r.stderr and "Traceback" not in r.stderr


def test_usage_errors_exit_2() -> None:
    for argv in (["bogus"], ["movej", "10", "20"], ["movej", "x", "-d", "1"],
                 ["movej", "1", "-d", "-3"], ["movej", "nan", "-d", "1"], ["report", "1"],
                 ["--timeout", "0", "status"], []):
        r = _run_cli(*argv)
        assert r.returncode == ExitCode.USAGE, (argv, r.stderr)
        assert "Traceback" not in r.stderr
        assert "--help" in r.stderr or "usage" in r.stderr.lower()


def test_upload_local_file_errors(tmp_path: Path) -> None:
    sock = str(tmp_path / "none.sock")
    r = _run_cli("--socket", sock, "upload", str(tmp_path / "missing.yaml"))
    assert r.returncode == 1 and "missing.yaml: no such file" in r.stderr
    odd = tmp_path / "job.txt"
    odd.write_text("a: 1\n")
    r = _run_cli("--socket", sock, "upload", str(odd))
    assert r.returncode == 2 and "--format" in r.stderr
    bad = tmp_path / "bin.yaml"
    bad.write_bytes(b"name: x\nrobot: \xff\xfe\n")
    r = _run_cli("--socket", sock, "upload", str(bad))
    assert r.returncode == 1 and "bin.yaml:2: not UTF-8" in r.stderr


def test_every_command_has_help_with_an_example() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert tuple(sub.choices) == COMMANDS
    for name, sp in sub.choices.items():
        assert sp.epilog and "example:" in sp.epilog and "$ rakc " + name in sp.epilog, name
    for name in COMMANDS:
        if name == "sim":
            continue
        r = _run_cli(name, "--help")
        assert r.returncode == 0 and "example:" in r.stdout, name
    r = _run_cli("--help")
    assert r.returncode == 0 and "exit status" in r.stdout


def test_query_commands_take_json() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in ("status", "list", "runs", "telemetry", "watch", "upload", "start", "movej",
                 "stop", "hold", "resume", "reset", "demo"):
        assert any("--json" in a.option_strings for a in sub.choices[name]._actions), name


def test_movej_negative_angles_parse() -> None:
    a = build_parser().parse_args(["movej", "0", "-45", "180", "0", "45", "-90", "-d", "3"])
    assert a.joints_deg == [0.0, -45.0, 180.0, 0.0, 45.0, -90.0] and a.duration == 3.0


def test_refusal_hints_follow_the_state() -> None:
    from rakcd.cli.main import _refusal_hint
    def hint(msg: str) -> str:
        return _refusal_hint(RequestRefused("x", "BAD_STATE", msg))
    assert "rakc reset" in hint("cannot move: state is FAULT (servo fault; reset first)")
    assert "rakc stop" in hint("cannot start: state is MOVING")
    assert "rakc resume" in hint("cannot start: state is HELD")
    assert hint("cannot hold: state is IDLE (nothing is moving)") == ""


def test_exit_codes_are_stable() -> None:
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4, 5, 130]


# -- job error text ---------------------------------------------------------------------------
YAML = """\
name: demo
robot: puma562
tasks:
  - kind: position
    gain: 1.0
  - kind: orientation
    gain: -2
"""


def test_yaml_field_to_line() -> None:
    assert _yaml_line_of(YAML, "robot") == 2
    assert _yaml_line_of(YAML, "tasks[1].gain") == 7
    assert _yaml_line_of(YAML, "tasks.1.kind") == 6
    assert _yaml_line_of(YAML, "tasks[5].gain") == 3       # the deepest part that exists
    assert _yaml_line_of("a: [", "a") is None


def test_job_error_text_names_line_and_field() -> None:
    # The daemon names the upload; the user sees the file.
    exc = RequestRefused("upload", "INVALID_JOB", "job:7: tasks[1].gain: must be > 0")
    assert _job_error_text("dir/job.yaml", YAML, exc, "job") == "dir/job.yaml:7: tasks[1].gain: must be > 0"
    exc = RequestRefused("upload", "REJECTED", "rejected: joint 2 leaves its limits at t = 0.500 s", {"t_fail": 0.5})
    assert _job_error_text("j.yaml", YAML, exc, "j") == \
        "j.yaml: trajectory rejected: joint 2 leaves its limits at t = 0.500 s"
    exc = RequestRefused("upload", "INVALID_JOB", "must be > 0", {"field": "tasks[1].gain"})
    assert _job_error_text("job.yaml", YAML, exc) == "job.yaml:7: tasks[1].gain: must be > 0"
    exc = RequestRefused("upload", "INVALID_JOB", "bad number", {"line": 12, "field": "t"})
    assert _job_error_text("s.csv", "", exc) == "s.csv:12: t: bad number"
    exc = RequestRefused("upload", "REJECTED", "joint 3 leaves its limits", {"t_fail": 1.25})
    assert _job_error_text("j.yaml", YAML, exc) == \
        "j.yaml: trajectory rejected: joint 3 leaves its limits (at t = 1.250 s)"


# -- rendering --------------------------------------------------------------------------------
STATUS = {"state": "MOVING", "state_code": 3, "cause": "JOB_STARTED", "fault": None,
          "joints_deg": [0, -45.5, 180, 0, 45, 90], "commanded_deg": [0, -45, 180, 0, 45, 90],
          "run": {"run_id": 4, "job_id": 2, "name": "ex1", "t": 1.0, "duration": 4.0,
                  "progress": 0.25, "err_cmd_mm_max": 0.1234, "rate": 1.0},
          "loop": {"cycles": 500, "lateness_us": {"median": 12, "p99": 80, "p999": 700, "max": 1500},
                   "overruns_over_0_5ms": 3, "overruns_over_1ms": 1,
                   "compute_us": {"median": 90, "p99": 200, "max": 400},
                   "rtt_us": {"median": 210, "p99": 450, "max": 900}, "frames_sent": 500,
                   "bad_frames": 0, "missed_feedback": 0},
          "link": {"port": "/dev/pts/3", "connected": True, "servo_identity": "sim-puma"}}


def test_progress_bar() -> None:
    assert render.progress_bar(0.5, 10) == "[#####.....]"
    assert render.progress_bar(2.0, 4) == "[####]"
    assert render.progress_bar(None, 4) == "[....]"
    assert render.progress_bar(float("nan"), 4) == "[....]"


def test_status_lines() -> None:
    text = "\n".join(render.status_lines(STATUS))
    assert "MOVING" in text and "JOB_STARTED" in text and "sim-puma" in text
    assert "[#######" in text and "25%" in text and "0.123 mm" in text
    assert "p99 80 us" in text and "max 1.50 ms" in text and "-45.50" in text
    assert "\x1b[" not in text
    assert "\x1b[" in "\n".join(render.status_lines(STATUS, tty=True))
    fault = dict(STATUS, state="FAULT", fault={"code": "COMM_TIMEOUT", "message": "no feedback", "joint": -1})
    assert "COMM_TIMEOUT: no feedback" in "\n".join(render.status_lines(fault))
    assert render.status_lines({})[0].startswith("state:      ?")     # defensive on missing fields


def test_watch_plain_and_frame_width() -> None:
    line = render.watch_plain(STATUS)
    assert "state=MOVING" in line and "progress_pct=25.0" in line and "err_cmd_max_mm=0.123" in line
    assert "\x1b" not in line
    assert all(len(x) <= 60 for x in render.watch_frame(STATUS, tty=False, columns=60))


def test_telemetry_arrays_and_summary() -> None:
    import numpy as np
    cols = ["wall_s", "t", "q_cmd_1", "q_cmd_2", "err_cmd_1", "err_cmd_2", "err_cmd_3", "compute_us"]
    rows = [[0.0, 0.0, 0.1, 0.2, 0.001, -0.002, 0.01, 50],
            [0.002, 0.002, 0.1, 0.2, 0.0005, 0.001, None, 60]]
    arrays = telemetry_arrays(cols, rows)
    assert arrays["err_cmd"].shape == (2, 3) and arrays["q"].shape == (2, 2)
    assert np.isnan(arrays["err_cmd"][1, 2]) and arrays["compute_us"].tolist() == [50, 60]
    lines = tracking_summary(arrays, ["x", "y", "phi"], ["m", "m", "rad"])
    assert lines[0].startswith("tracking error")
    assert lines[2].split() == ["x", "(mm)", "1.000", "0.750"]
    assert lines[3].split() == ["y", "(mm)", "2.000", "1.500"]
    assert lines[4].split()[:2] == ["phi", "(deg)"] and abs(float(lines[4].split()[2]) - 0.573) < 1e-3
    # Without the job's units the values stay in SI and say so.
    assert "(m|rad)" in tracking_summary(arrays)[2]
    # List-valued cells work as well as flattened columns.
    assert telemetry_arrays(["err_cmd"], [[[1, 2]], [[3, 4]]])["err_cmd"].shape == (2, 2)
    assert tracking_summary({"t": np.zeros(3)}) == []


# -- completion -------------------------------------------------------------------------------
def _complete(line: str) -> list[str]:
    script = REPO / "completions" / "rakc.bash"
    words = line.split(" ")
    prog = (f"source {script}; COMP_WORDS=({' '.join(repr(w) for w in words)}); "
            f"COMP_CWORD={len(words) - 1}; COMP_LINE={line!r}; _rakc; printf '%s\\n' \"${{COMPREPLY[@]}}\"")
    r = subprocess.run(["bash", "-c", prog], capture_output=True, text=True, timeout=30,
                       env={**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
                            "RAKCD_SOCKET": "/nonexistent/rakcd.sock"})
    assert r.returncode == 0, r.stderr
    return [w for w in r.stdout.split("\n") if w]


def test_bash_completion() -> None:
    assert set(_complete("rakc ")) >= set(COMMANDS)
    assert _complete("rakc st") == ["start", "stop", "status"]
    assert "--until-done" in _complete("rakc watch --")
    assert "--duration" in _complete("rakc movej --")
    assert _complete("rakc upload --format ") == ["yaml", "csv"]
    assert _complete("rakc start ") == []      # no daemon: no ids, no error output


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("setpriv"),
                    reason="needs root to run rakc as another user")
def test_permission_denied_says_which_group(tmp_path: Path) -> None:
    tmp_path.chmod(0o755)
    path = tmp_path / "rakcd.sock"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    path.chmod(0o660)                           # root:root 0660, like the daemon's socket
    srv.listen(1)
    try:
        r = subprocess.run(["setpriv", "--reuid=nobody", "--regid=nogroup", "--clear-groups",
                            sys.executable, "-m", "rakcd.cli.main", "--socket", str(path), "status"],
                           capture_output=True, text=True, timeout=60,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
    finally:
        srv.close()
    assert r.returncode == 3, r.stderr
    assert f"permission denied on {path}" in r.stderr and "usermod -aG rakcd" in r.stderr


def test_docs_cover_every_command() -> None:
    text = (REPO / "docs" / "CLI.md").read_text()
    for name in COMMANDS:
        assert f"### `rakc {name}" in text or f"`rakc {name}`" in text.split("## Commands")[1], name
    for code in ExitCode:
        assert f"| {int(code)} |" in text, code


def test_the_tracking_summary_titles_the_controllers_and_the_arms_errors() -> None:
    import numpy as np
    cols = ["wall_s", "err_cmd_1", "err_meas_1"]
    arrays = telemetry_arrays(cols, [[0.0, 0.001, 0.004], [0.002, 0.0005, 0.002]])
    lines = tracking_summary(arrays, ["x"], ["m"])
    assert "the controller's (err_cmd" in lines[0] and lines[2].split() == ["x", "(mm)", "1.000", "0.750"]
    assert "the arm's (err_meas" in lines[3] and lines[5].split() == ["x", "(mm)", "4.000", "3.000"]
    assert lines[4].split() == ["component", "max", "|e|", "mean", "|e|"]     # README's header
    assert np.isnan(telemetry_arrays(cols, [[0.0, 0.001, None]])["err_meas"]).all()
