"""A stateful property-based fuzz of the control socket (hypothesis), through the real socket,
the gate and the service of one rakcd + sim-puma on a pty.

Each step sends one malformed request of a class the strict reading must refuse: an id that
cannot be echoed, an empty or blank line, a duplicate key, a field the command does not take, a
null, a value of the wrong JSON type, a missing required field, two live modes at once, a job
file with a key given twice, a CSV job with a column given twice. Steps run on a few
connections, interleaved with a valid ``status`` on the same connection. Asserted after each
step: exactly one answer line, at once, refusing it with the class's code and naming the field
or problem (id null where the id could not be echoed); the connection still answers; nothing
stored (the job list unchanged); no motion (IDLE, no run, the joints where they were).
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings, strategies as st
from hypothesis.stateful import (RuleBasedStateMachine, initialize, invariant, precondition, rule,
                                 run_state_machine_as_test)

from rakcd.daemon.requests import COMMANDS
from rakcd.testing.testbed import Testbed
from support.sockline import ask_line

EX = Path(__file__).resolve().parents[2] / "examples"
CASE_A = (EX / "ex1_case_a_100ms.yaml").read_text()
EXAMPLES = int(os.environ.get("RAKCD_FUZZ_EXAMPLES_STATEFUL", "25"))
CONNECTIONS = 3

COMMAND_NAMES = sorted(c for c in COMMANDS if c != "subscribe")
FIELD_NAME = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)
BAD_IDS = [b"NaN", b"Infinity", b"-Infinity", b"1e999", b"[1]", b'{"a": 1}',
           b'"' + b"x" * 129 + b'"']
WRONG = {"string": [b"1", b"[]", b"true"], "number": [b'"1"', b"[1]", b"true"],
         "integer": [b"1.5", b'"1"', b"true"], "numbers": [b'"0,0"', b"1", b"{}"],
         "object": [b"[]", b'"x"', b"1"], "boolean": [b"1", b'"true"']}


class Bench:
    """One daemon for the whole test (examples share it; each leaves it as it found it)."""

    tb: Testbed | None = None
    refusals = 0   # malformed requests sent (and refused) over the whole test


def _line(sock: socket.socket, data: bytes) -> dict[str, Any]:
    return ask_line(sock, data, only=True)


class SocketMachine(RuleBasedStateMachine):
    """The socket as hypothesis drives it (see the module docstring)."""

    @initialize()
    def connect(self) -> None:
        tb = Bench.tb
        assert tb is not None
        self.tb = tb
        self.socks = []
        for _ in range(CONNECTIONS):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(tb.socket))
            self.socks.append(s)
        self.jobs = tb.call("list")["jobs"]
        self.joints = tb.status()["joints_deg"]
        self.next_id = 1

    def teardown(self) -> None:
        for s in getattr(self, "socks", []):
            s.close()

    def _refused(self, conn: int, data: bytes, rid: Any, code: str, says: str) -> None:
        Bench.refusals += 1
        r = _line(self.socks[conn], data)
        assert r["ok"] is False, (data[:120], r)
        assert r["id"] == rid, (data[:120], r)
        assert r["error"]["code"] == code and says in r["error"]["message"], (data[:120], r)

    def _id(self) -> int:
        self.next_id += 1
        return self.next_id

    # ------------------------------------------------------------------ the classes

    @rule(conn=st.integers(0, CONNECTIONS - 1), bad=st.sampled_from(BAD_IDS),
          cmd=st.sampled_from(COMMAND_NAMES))
    def id_that_cannot_be_echoed(self, conn: int, bad: bytes, cmd: str) -> None:
        self._refused(conn, b'{"id": ' + bad + b', "cmd": "' + cmd.encode() + b'"}', None,
                      "BAD_REQUEST", "'id'")

    @rule(conn=st.integers(0, CONNECTIONS - 1), blank=st.sampled_from([b"", b" ", b"\t", b"  \t "]))
    def empty_line(self, conn: int, blank: bytes) -> None:
        self._refused(conn, blank, None, "BAD_REQUEST", "empty request line")

    @rule(conn=st.integers(0, CONNECTIONS - 1), cmd=st.sampled_from(COMMAND_NAMES))
    def duplicate_key(self, conn: int, cmd: str) -> None:
        rid = self._id()
        self._refused(conn, f'{{"id": {rid}, "cmd": "status", "cmd": "{cmd}"}}'.encode(), None,
                      "BAD_REQUEST", "given twice")

    @rule(conn=st.integers(0, CONNECTIONS - 1), cmd=st.sampled_from(COMMAND_NAMES), name=FIELD_NAME)
    def unknown_field(self, conn: int, cmd: str, name: str) -> None:
        if name in COMMANDS[cmd].names or name in ("id", "cmd"):
            return
        rid = self._id()
        self._refused(conn, json.dumps({"id": rid, "cmd": cmd, name: 1}).encode(), rid,
                      "BAD_REQUEST", f"does not take {name!r}")

    @rule(conn=st.integers(0, CONNECTIONS - 1), data=st.data())
    def null_or_wrong_type(self, conn: int, data: st.DataObject) -> None:
        cmd = data.draw(st.sampled_from([c for c in COMMAND_NAMES if COMMANDS[c].fields]))
        f = data.draw(st.sampled_from(COMMANDS[cmd].fields))
        value = data.draw(st.sampled_from([b"null", *WRONG[f.kind]]))
        rid = self._id()
        line = f'{{"id": {rid}, "cmd": "{cmd}", "{f.name}": '.encode() + value + b"}"
        self._refused(conn, line, rid, "BAD_REQUEST",
                      f"'{f.name}' is null" if value == b"null" else f"'{f.name}' must be")

    @rule(conn=st.integers(0, CONNECTIONS - 1), cmd=st.sampled_from(
        [c for c in COMMAND_NAMES if any(f.required for f in COMMANDS[c].fields)]))
    def required_field_missing(self, conn: int, cmd: str) -> None:
        rid = self._id()
        need = next(f.name for f in COMMANDS[cmd].fields if f.required)
        self._refused(conn, json.dumps({"id": rid, "cmd": cmd}).encode(), rid, "BAD_REQUEST",
                      f"needs '{need}'")

    @rule(conn=st.integers(0, CONNECTIONS - 1), data=st.data())
    def two_live_modes(self, conn: int, data: st.DataObject) -> None:
        groups = COMMANDS["live_cmd"].exclusive
        a, b = data.draw(st.lists(st.sampled_from(range(len(groups))), min_size=2, max_size=2,
                                  unique=True))
        rid = self._id()
        req = {"id": rid, "cmd": "live_cmd", groups[a][0]: [0, 0, 0], groups[b][-1]: [0, 0, 0]}
        self._refused(conn, json.dumps(req).encode(), rid, "BAD_REQUEST", "exactly one of")

    @rule(key=st.sampled_from(["duration_s", "name", "robot", "tasks"]))
    def job_with_a_key_twice(self, key: str) -> None:
        value = {"duration_s": "0.5", "name": "again", "robot": "puma562",
                 "tasks": "[{type: position}]"}[key]
        r = self.tb.request("upload", name="twice.yaml", format="yaml",
                            content=CASE_A + f"{key}: {value}\n")
        assert not r["ok"] and r["error"]["code"] == "INVALID_JOB", r
        assert f"duplicate key '{key}'" in r["error"]["message"], r

    @rule(col=st.sampled_from(["x_mm", "y_mm", "z_mm"]))
    def csv_with_a_column_twice(self, col: str) -> None:
        text = f"t_s,x_mm,y_mm,z_mm,{col}\n0,0,0,0,0\n0.5,1,0,0,1\n"
        r = self.tb.request("upload", name="twice.csv", format="csv", content=text)
        assert not r["ok"] and r["error"]["code"] in ("INVALID_JOB", "BAD_REQUEST"), r
        assert col in r["error"]["message"], r

    @rule(conn=st.integers(0, CONNECTIONS - 1))
    def status_on_the_same_connection(self, conn: int) -> None:
        rid = self._id()
        r = _line(self.socks[conn], json.dumps({"id": rid, "cmd": "status"}).encode())
        assert r["ok"] and r["id"] == rid and r["result"]["state"] == "IDLE", r

    # ------------------------------------------------------------------ after every step

    @invariant()
    @precondition(lambda self: hasattr(self, "tb"))
    def nothing_stored_and_nothing_moved(self) -> None:
        assert self.tb.call("list")["jobs"] == self.jobs
        s = self.tb.status()
        assert s["state"] == "IDLE" and s["run"] is None, (s["state"], s["run"])
        assert s["joints_deg"] == pytest.approx(self.joints, abs=1e-3)


@pytest.mark.smoke("a stateful fuzz of the socket: one answer a request, nothing stored, no motion")
def test_the_socket_refuses_every_malformed_request_and_changes_nothing(tmp_path: Path) -> None:
    with Testbed(base_dir=tmp_path) as tb:
        Bench.tb = tb
        try:
            run_state_machine_as_test(SocketMachine, settings=settings(
                max_examples=EXAMPLES, stateful_step_count=15, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow]))
        finally:
            Bench.tb = None
        assert tb.status()["state"] == "IDLE"
        assert Bench.refusals >= EXAMPLES, Bench.refusals    # the machine did run its steps
        print(f"[stateful fuzz] {EXAMPLES} examples, {Bench.refusals} malformed requests on "
              f"{CONNECTIONS} connections: each refused at once, nothing stored, no motion")
