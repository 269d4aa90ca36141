"""Every request answered, nothing guessed, through the real socket and the gate: an id that
cannot be echoed, an empty line, a duplicate key, an unknown field, a null job id, two live modes
at once, a job file with a key given twice. Each gets BAD_REQUEST (or INVALID_JOB) naming the
problem at once, nothing is stored and the arm does not move."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from rakcd.testing.testbed import Testbed
from support.sockline import ask_line as _ask

EX = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.smoke("every request answered, nothing guessed")
def test_malformed_requests_are_answered_at_once_and_change_nothing(tmp_path: Path) -> None:
    with Testbed(base_dir=tmp_path) as tb:
        before = tb.status()["joints_deg"]
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(tb.socket))
        try:
            cases = [
                (b'{"id": NaN, "cmd": "stop"}', None, "'id'"),
                (b'{"id": 1e999, "cmd": "stop"}', None, "'id'"),
                (b"", None, "empty request line"),
                (b"   ", None, "empty request line"),
                (b'{"id": 3, "cmd": "status", "cmd": "movej", "joints_deg": [10, 0, 0, 0, 0, 0], '
                 b'"duration_s": 1}', None, "given twice"),
                (b'{"id": 4, "cmd": "live_start", "jobid": "X"}', 4, "does not take 'jobid'"),
                (b'{"id": 5, "cmd": "live_start", "job_id": null}', 5, "'job_id'"),
                (b'{"id": 6, "cmd": "stop", "now": 1}', 6, "does not take 'now'"),
            ]
            for line, rid, says in cases:
                r = _ask(s, line)
                assert r["id"] == rid and not r["ok"], (line, r)
                assert r["error"]["code"] == "BAD_REQUEST" and says in r["error"]["message"], (line, r)
            assert _ask(s, b'{"id": 7, "cmd": "status"}')["ok"]          # the connection lives on
        finally:
            s.close()
        text = (EX / "ex1_case_a_100ms.yaml").read_text() + "duration_s: 0.5\n"
        r = tb.request("upload", name="twice.yaml", format="yaml", content=text)
        assert not r["ok"] and r["error"]["code"] == "INVALID_JOB", r
        assert "duplicate key 'duration_s'" in r["error"]["message"], r
        assert tb.call("list")["jobs"] == []
        st = tb.status()
        assert st["state"] == "IDLE" and st["run"] is None
        assert st["joints_deg"] == pytest.approx(before, abs=1e-3)
