"""The service's command handlers in the test process: no daemon, no socket, no pty.

A :class:`rakcd.daemon.service.service.Service` is built from a real config and state directory, and its
requests go through :meth:`ControlServer._handle_line`, the function the socket calls with each
line. The loop's view is the real shared status block, written here as the loop writes it
(phase READY, the measured joints); the job checker is the real checker process. What the
handlers decide (codes, the words of each refusal, the store after it) is checked without the
2-3 s of a bench or the real time of a motion; tests/e2e/test_reliability_input.py keeps the same
refusals through a running daemon.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from rakcd.daemon.config import load as C
from rakcd.daemon.service.server import ControlServer
from rakcd.daemon.service.service import Service
from rakcd.ipc.shm import F, SharedBlock
from rakcd.ipc.codes import Cause, Phase, State

START_DEG = (-35.0, -20.0, -5.0, 0.0, 50.0, 0.0)

SMALL_JOB = """name: small
robot: puma562
tasks: [{type: position}, {type: orientation}]
trajectory: [{type: cycloidal, rows: [x], by: [20], duration_s: 1}]
duration_s: 1.2
"""


class InProcess:
    """A service and its request function; :meth:`ready` writes the loop's view."""

    def __init__(self, tmp_path: Path) -> None:
        self.cfg, _ = C.load_config(["--state-dir", str(tmp_path / "state"),
                                     "--port", str(tmp_path / "no-servo"),
                                     "--socket", str(tmp_path / "rakcd.sock")])
        self.svc = Service(self.cfg)
        self.server = ControlServer(self.svc.commands, self.svc.status, self.cfg.period_s,
                                    self.cfg.socket)
        self.ids = 0

    def ready(self, joints_deg: tuple[float, ...] = START_DEG) -> None:
        """The status block as the loop writes it once the servo is READY at ``joints_deg``."""
        shm = self.svc.link.shm = SharedBlock.create(self.svc.n_servo)
        shm.begin()
        shm.fields[F["phase"]] = int(Phase.READY)
        shm.fields[F["q_meas_valid"]] = 1.0
        shm.q_meas[:] = [math.radians(x) for x in joints_deg]
        shm.end()
        self.svc.view.update(State.IDLE, Cause.CONNECTED, None, None)   # the loop's state event

    def request(self, cmd: str | None = None, raw: bytes | None = None, **args) -> dict:
        self.ids += 1
        line = raw if raw is not None else json.dumps({"id": self.ids, "cmd": cmd, **args}).encode()
        reply, _ = self.server._handle_line(line)
        json.dumps(reply)  # every reply is JSON the socket can send
        return reply

    def close(self) -> None:
        self.svc.checker.close()
        if self.svc.link.shm is not None:
            self.svc.link.shm.close()
        self.svc.store.close()


#: the socket's commands (docs/SOCKET.md)
COMMANDS = ("status", "upload", "list", "start", "stop", "estop", "hold", "resume", "reset",
            "movej", "runs", "telemetry", "reset_stats", "metrics", "delete_job", "live_start",
            "live_cmd", "speed")


@pytest.fixture(scope="module")
def _service(tmp_path_factory: pytest.TempPathFactory):
    bench = InProcess(tmp_path_factory.mktemp("inprocess"))
    try:
        yield bench
    finally:
        bench.close()


@pytest.fixture
def ip(_service: InProcess) -> InProcess:
    """The module's service (one checker process for all), back to no servo and no job."""
    for job in _service.svc.store.list_jobs():
        assert _service.request("delete_job", job_id=job["job_id"])["ok"]
    if _service.svc.link.shm is not None:
        _service.svc.link.shm.close()
        _service.svc.link.shm = None
    _service.svc.view.update(State.DISCONNECTED, Cause.STARTUP, None, None)
    return _service


def _error(reply: dict) -> tuple[str, str]:
    assert reply["ok"] is False, reply
    return reply["error"]["code"], reply["error"]["message"]


# ----------------------------------------------------------------------------- requests


@pytest.mark.parametrize("line,code,words", [
    (b"not json\n", "BAD_REQUEST", "not JSON"),
    (b"[1, 2]\n", "BAD_REQUEST", "JSON object"),
    (b'{"id": 7}\n', "BAD_REQUEST", "'cmd'"),
    (b'{"id": 7, "cmd": "teleport"}\n', "UNKNOWN_COMMAND", "known: "),
    (b'{"id": 7, "cmd": "subscribe", "every": 0}\n', "BAD_REQUEST", "every"),
    (b"[" * 100000 + b"]" * 100000, "BAD_REQUEST", "nested too deeply"),
    (b'{"id": 7, "cmd": "movej", "joints_deg": [1e999, 0, 0, 0, 0, 0], "duration_s": 1}',
     "BAD_REQUEST", "joints_deg"),
    (b'{"id": 7, "cmd": "movej", "joints_deg": [0, 0, 0], "duration_s": 1}', "BAD_REQUEST", "6"),
    (b'{"id": 7, "cmd": "telemetry"}', "BAD_REQUEST", "run_id"),
    (b'{"id": 7, "cmd": "upload", "name": "a.yaml", "format": "xml", "content": "x"}',
     "BAD_REQUEST", "yaml or csv"),
])
def test_malformed_requests_are_refused_with_their_code(ip: InProcess, line: bytes, code: str,
                                                        words: str) -> None:
    got, message = _error(ip.request(raw=line))
    assert got == code and words in message, message
    assert ip.request("status")["ok"]          # and the service goes on serving


def test_the_socket_serves_one_table_of_the_documented_commands(ip: InProcess) -> None:
    assert ip.server.commands is ip.svc.commands and sorted(ip.svc.commands) == sorted(COMMANDS)
    _, message = _error(ip.request("teleport"))
    assert message == f"unknown command 'teleport'; known: {', '.join(sorted([*COMMANDS, 'subscribe']))}"


def test_the_request_id_comes_back_on_answers_and_refusals(ip: InProcess) -> None:
    ok = ip.request(raw=b'{"id": "abc", "cmd": "list"}')
    bad = ip.request(raw=b'{"id": 3, "cmd": "teleport"}')
    assert ok["id"] == "abc" and ok["ok"] and bad["id"] == 3 and not bad["ok"]


@pytest.mark.parametrize("raw", [b'{"id": NaN, "cmd": "stop"}', b'{"id": Infinity, "cmd": "stop"}',
                                 b'{"id": 1e999, "cmd": "stop"}', b'{"id": [1], "cmd": "list"}',
                                 b'{"id": "' + b"x" * 200 + b'", "cmd": "list"}'])
def test_an_id_that_cannot_be_echoed_is_answered_with_id_null(ip: InProcess, raw: bytes) -> None:
    r = ip.request(raw=raw)
    assert r["id"] is None and r["error"]["code"] == "BAD_REQUEST" and "'id'" in r["error"]["message"]


@pytest.mark.parametrize("raw, says", [
    (b"", "empty request line"), (b"   \t", "empty request line"),
    (b'{"id": 1, "cmd": "status", "cmd": "movej"}', "'cmd' given twice"),
    (b'{"id": 1, "cmd": "live_start", "jobid": "X"}', "live_start does not take 'jobid'"),
    (b'{"id": 1, "cmd": "live_start", "job_id": null}', "live_start 'job_id' is null"),
    (b'{"id": 1, "cmd": "stop", "now": true}', "stop does not take 'now'"),
    (b'{"id": 1, "cmd": "start", "job_id": null}', "start 'job_id' is null"),
    (b'{"id": 1, "cmd": "start"}', "start needs 'job_id'"),
    (b'{"id": 1, "cmd": "movej", "joints_deg": "0,0,0", "duration_s": 1}', "movej 'joints_deg' must be a list"),
    (b'{"id": 1, "cmd": "telemetry", "run_id": "r", "limit": 1.5}', "telemetry 'limit' must be an integer"),
    (b'{"id": 1, "cmd": "live_cmd", "joints_deg_s": [0], "linear_mm_s": [0, 0, 0]}',
     "live_cmd takes exactly one of"),
    (b'{"id": 1, "cmd": "live_cmd", "joints_deg": [0], "position_mm": [0, 0, 0]}',
     "live_cmd takes exactly one of"),
])
def test_nothing_is_guessed(ip: InProcess, raw: bytes, says: str) -> None:
    """An empty line, a duplicate key, an unknown field, a null for a value: BAD_REQUEST naming it."""
    ip.ready()
    r = ip.request(raw=raw)
    assert not r["ok"] and r["error"]["code"] == "BAD_REQUEST" and says in r["error"]["message"], r


def test_every_command_declares_its_fields(ip: InProcess) -> None:
    from rakcd.daemon.requests import COMMANDS
    assert set(COMMANDS) == set(ip.svc.commands) | {"subscribe"}


# ----------------------------------------------------------------------------- no servo yet


def test_without_joint_feedback_nothing_is_checked_or_moved(ip: InProcess) -> None:
    st = ip.request("status")["result"]
    assert st["state"] == "DISCONNECTED" and st["joints_deg"] is None
    code, message = _error(ip.request("upload", name="s.yaml", content=SMALL_JOB))
    assert code == "NOT_CONNECTED" and "no joint feedback from the servo at" in message
    assert str(ip.cfg.port) in message
    code, message = _error(ip.request("movej", joints_deg=list(START_DEG), duration_s=1.0))
    assert code == "BAD_STATE" and "cannot move: state is DISCONNECTED" in message, message
    assert ip.request("list")["result"]["jobs"] == [] and ip.request("runs")["result"]["runs"] == []


# ----------------------------------------------------------------------------- jobs


def test_upload_checks_stores_lists_and_deletes_a_job(ip: InProcess) -> None:
    ip.ready()
    up = ip.request("upload", name="small.yaml", content=SMALL_JOB)
    assert up["ok"], up
    job = up["result"]
    assert job["name"] == "small.yaml" and job["duration"] == pytest.approx(1.2)
    listed = ip.request("list")["result"]["jobs"]
    assert [j["job_id"] for j in listed] == [job["job_id"]] and listed[0]["robot"]
    assert list(ip.svc.store.jobs_dir.glob("*"))          # where the refusals below look
    assert ip.request("delete_job", job_id=job["job_id"])["ok"]
    assert ip.request("list")["result"]["jobs"] == []
    code, message = _error(ip.request("delete_job", job_id=job["job_id"]))
    assert code == "NOT_FOUND", message


@pytest.mark.parametrize("content,code,words", [
    ("tasks: [ {type: position\n", "INVALID_JOB", "not valid YAML"),
    (SMALL_JOB.replace("duration_s: 1.2", "duration_s: true"), "INVALID_JOB", "duration_s"),
    (SMALL_JOB + "controller: {sigmma: 0.7}\n", "INVALID_JOB", "controller.sigmma"),
    (SMALL_JOB.replace("type: orientation", "type: teleport"), "INVALID_JOB", "tasks[1].type"),
    (SMALL_JOB + "start_deg: [1, 2, 3]\n", "INVALID_JOB", "start_deg"),
    (SMALL_JOB.replace("robot: puma562", "robot: iiwa14"), "REJECTED", "7"),
    (SMALL_JOB.replace("by: [20]", "by: [3000]"), "REJECTED", ""),
])
def test_a_bad_job_is_refused_naming_what_and_nothing_is_stored(ip: InProcess, content: str,
                                                                code: str, words: str) -> None:
    ip.ready()
    got, message = _error(ip.request("upload", name="bad.yaml", content=content))
    assert got == code and words in message, message
    assert "Traceback" not in message
    assert ip.request("list")["result"]["jobs"] == []
    assert not list(ip.svc.store.jobs_dir.glob("*"))       # nothing half-written


def test_an_invalid_job_names_its_file_and_line(ip: InProcess) -> None:
    ip.ready()
    text = SMALL_JOB + "controller:\n  alpha: -1\n"
    _, message = _error(ip.request("upload", name="bad.yaml", content=text))
    assert message.startswith("bad.yaml:7: controller.alpha: "), message


def test_start_of_an_unknown_job_and_telemetry_of_an_unknown_run_are_not_found(
        ip: InProcess) -> None:
    ip.ready()
    for cmd, args in (("start", {"job_id": "j-nope"}), ("telemetry", {"run_id": "r-nope"})):
        code, message = _error(ip.request(cmd, **args))
        assert code == "NOT_FOUND" and "nope" in message, message


# ----------------------------------------------------------------------------- motion


@pytest.mark.parametrize("target,duration,words", [
    ((400.0, *START_DEG[1:]), 5.0, "outside the servo's limits"),
    ((START_DEG[0] + 90, *START_DEG[1:]), 0.2, "deg/s"),
])
def test_movej_beyond_the_arm_is_rejected_before_anything_moves(
        ip: InProcess, target: tuple, duration: float, words: str) -> None:
    ip.ready()
    code, message = _error(ip.request("movej", joints_deg=list(target), duration_s=duration))
    assert code in ("REJECTED", "BAD_REQUEST") and words in message, message
    assert ip.request("runs")["result"]["runs"] == []     # no run record was begun


def test_metrics_without_a_loop_parse_and_name_the_state(ip: InProcess) -> None:
    parser = pytest.importorskip("prometheus_client.parser", reason="the metrics extra")
    text = ip.request("metrics")["result"]
    text = text["text"] if isinstance(text, dict) else text
    names = {f.name for f in parser.text_string_to_metric_families(text)}
    assert any(n.startswith("rakcd_") for n in names), names


# ----------------------------------------------------------------------------- the input matrix
# tests/e2e/test_reliability_input.py's cases, here without a daemon (make test runs these; the
# daemon's run of the same lists is marked full_only)

from support.inputcases import CSV_CASES, JOB_CASES, SOCKET_CASES  # noqa: E402

#: cases whose answer comes from the loop (its state): refused by the supervisor on the fake
#: clock in tests/unit/test_supervisor.py
LOOP_ANSWERS = {"resume when idle", "reset when idle"}
BENCH_START = (-45.0, -20.0, -5.0, 0.0, 50.0, 0.0)


@pytest.mark.parametrize("name,content,code,words", JOB_CASES, ids=[c[0] for c in JOB_CASES])
def test_every_bad_job_of_the_input_matrix(ip: InProcess, name: str, content: str,
                                           code: str | None, words: str) -> None:
    ip.ready(BENCH_START)
    got, message = _error(ip.request("upload", name=f"{name}.yaml", format="yaml", content=content))
    assert got == code if code else got in ("INVALID_JOB", "REJECTED"), (got, message)
    assert words in message and "Traceback" not in message, message
    assert ip.request("list")["result"]["jobs"] == []


@pytest.mark.parametrize("name,content", CSV_CASES, ids=[c[0] for c in CSV_CASES])
def test_every_bad_csv_of_the_input_matrix(ip: InProcess, name: str, content: str) -> None:
    ip.ready(BENCH_START)
    got, message = _error(ip.request("upload", name=f"{name}.csv", format="csv", content=content))
    assert got in ("INVALID_JOB", "REJECTED") and (f"{name}.csv" in message or got == "REJECTED")
    assert ip.request("list")["result"]["jobs"] == []


@pytest.mark.parametrize("name,line,code", [c for c in SOCKET_CASES if c[0] not in LOOP_ANSWERS],
                         ids=[c[0] for c in SOCKET_CASES if c[0] not in LOOP_ANSWERS])
def test_every_bad_request_of_the_input_matrix(ip: InProcess, name: str, line: bytes,
                                               code: str) -> None:
    ip.ready(BENCH_START)
    got, message = _error(ip.request(raw=line))
    assert got == code and message, (got, message)
    assert ip.request("status")["ok"]
