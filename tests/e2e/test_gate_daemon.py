"""The gate (rakcd/daemon/gate/process.py) through real processes: rakcd (service + loop + gate)
and sim-puma on a pty at the protocol's default limits. The strongest check freezes the service
process (SIGSTOP): a ``stop`` is still answered and the arm comes to rest, which no design that
serves ``stop`` in the service can do. The gate's pure parts: tests/unit/test_gate.py.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from rakcd.testing.testbed import JsonLinesClient, Testbed, gate_pid

START = [-45.0, -20.0, -5.0, 0.0, 50.0, 0.0]
START_ARG = "--start-deg=" + ",".join(f"{x:g}" for x in START)


def _ask(path: str, req: bytes, timeout: float = 5.0) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(path)
        s.sendall(req)
        return json.loads(s.makefile("rb").readline())


def _gate_pid(rakcd_pid: int) -> int:
    pid = gate_pid(rakcd_pid)
    if pid is None:
        raise AssertionError("no gate process under rakcd")
    return pid


def _proc_state(pid: int) -> str:
    """The state letter of ``pid`` in /proc (R running, S sleeping, T stopped...)."""
    return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]


def _wait_stopped(pid: int, timeout: float = 5.0) -> None:
    """Wait until ``pid`` shows T after a SIGSTOP: each thread stops once it next runs, so on a
    loaded host a runnable thread shows R for a while (the test then asked too early)."""
    deadline = time.monotonic() + timeout
    while _proc_state(pid) != "T":
        assert time.monotonic() < deadline, f"pid {pid} not stopped {timeout:g} s after SIGSTOP"
        time.sleep(0.005)


@pytest.mark.smoke("stop through the gate while the service is frozen")
def test_stop_is_answered_and_obeyed_while_the_service_is_frozen(tmp_path: Path) -> None:
    with Testbed(sim_args=[START_ARG], base_dir=tmp_path) as tb:
        target = [START[0] + 40, *START[1:]]
        run_id = tb.call("movej", joints_deg=target, duration_s=4.0)["run_id"]
        time.sleep(0.4)
        os.kill(tb.rakcd.pid, signal.SIGSTOP)       # the service's interpreter: frozen
        try:
            _wait_stopped(tb.rakcd.pid)
            resp = _ask(tb.socket, b'{"id": 5, "cmd": "stop"}\n', timeout=5.0)
            still_frozen = _proc_state(tb.rakcd.pid)
            time.sleep(0.7)                          # the stop ramp (stop_time_s 0.5) ends
        finally:
            os.kill(tb.rakcd.pid, signal.SIGCONT)
        assert resp["id"] == 5 and resp["ok"], resp
        assert resp["result"]["state"] in ("STOPPING", "IDLE"), resp
        assert still_frozen == "T", still_frozen     # answered while the service was stopped
        st = tb.wait_state("IDLE", timeout=20)
        run = next(r for r in tb.call("runs")["runs"] if r["run_id"] == run_id)
        assert run["outcome"] == "stopped", run
        assert run["cycles"] < 1200, run             # 4 s would be 2000; it ended near 0.9 s
        q1 = st["joints_deg"][0] if "joints_deg" in st else None
        if q1 is not None:
            assert q1 < target[0] - 10, st           # it did not go on to the target


def test_a_killed_gate_is_started_again_and_requests_are_served(tmp_path: Path) -> None:
    with Testbed(sim_args=[START_ARG], base_dir=tmp_path) as tb:
        pid = _gate_pid(tb.rakcd.pid)
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 10
        new = None
        while time.monotonic() < deadline:
            try:
                new = _gate_pid(tb.rakcd.pid)
                if new != pid:
                    break
            except AssertionError:
                pass
            time.sleep(0.1)
        assert new is not None and new != pid, "the gate was not started again"
        assert _ask(tb.socket, b'{"id": 1, "cmd": "stop"}\n')["ok"]
        st = tb.wait_until(lambda s: s["gate"]["pid"] == new, timeout=10, what="the new gate")
        assert st["state"] == "IDLE"
        assert "the service serves every connection until a new gate is up" in tb.rakcd_log()
        assert st["gate"]["pid"] == new and st["gate"]["restarts"] == 1, st["gate"]


@pytest.mark.smoke("the gate killed mid-motion: a stop sent at once is served by the service")
def test_a_stop_sent_while_the_gate_restarts_is_served_and_stops_the_arm(tmp_path: Path) -> None:
    """kill -9 of the gate, then at once a stop on a new connection: the service, which took
    the listener over when the gate's channel closed, answers it and the run stops; the gate
    comes back (bench/bench_gate_restart.py measures how fast the stop is answered)."""
    with Testbed(sim_args=[START_ARG], base_dir=tmp_path) as tb:
        run_id = tb.call("movej", joints_deg=[-15, -20, -5, 0, 50, 0], duration_s=3.0)["run_id"]
        tb.wait_until(lambda s: s["run"] is not None and s["run"]["t"] > 0.3, what="t > 0.3 s")
        pid = _gate_pid(tb.rakcd.pid)
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.01)                     # the gate is gone; its replacement is starting
        r = _ask(tb.socket, b'{"id": 7, "cmd": "stop"}\n')
        assert r == {"id": 7, "ok": True, "result": r["result"]} and r["result"]["state"] in (
            "STOPPING", "IDLE"), r
        st = tb.wait_state("IDLE", timeout=10)
        assert st["cause"] == "STOPPED"
        runs = {x["run_id"]: x for x in tb.call("runs")["runs"]}
        assert runs[run_id]["outcome"] == "stopped" and runs[run_id]["cycles"] < 1000  # 3 s: 1500
        gate = tb.wait_until(lambda s: s["gate"]["pid"] not in (None, pid), timeout=10,
                             what="a new gate")["gate"]
        assert gate["restarts"] == 1
        assert "the service serves every connection until a new gate is up" in tb.rakcd_log()


def test_requests_on_a_gate_connection_go_on_to_the_service(tmp_path: Path) -> None:
    """stop served by the gate, then status and a hold on the same connection: one client
    sees one daemon (the connection moves to the service with the bytes the gate read)."""
    with Testbed(sim_args=[START_ARG], base_dir=tmp_path) as tb, \
            JsonLinesClient(tb.socket) as c:
        c.send_raw(b'{"id": 1, "cmd": "stop"}\n{"id": 2, "cmd": "status"}\n')
        first, second = c.read(), c.read()
        assert first["id"] == 1 and first["ok"], first
        assert second["id"] == 2 and second["ok"] and "state" in second["result"], second
        r = c.request("hold")
        assert not r["ok"] and r["error"]["code"] == "BAD_STATE", r   # nothing moves
        gate = tb.wait_until(lambda s: s["gate"]["served"] >= 1, timeout=10,
                             what="the gate's counters")["gate"]
        assert gate["handed_over"] >= 1 and gate["scheduling"], gate


def test_without_the_gate_the_service_serves_stop_itself(tmp_path: Path) -> None:
    with Testbed(sim_args=[START_ARG], base_dir=tmp_path, config={"gate": False}) as tb:
        assert _ask(tb.socket, b'{"id": 1, "cmd": "stop"}\n')["ok"]
        with pytest.raises(AssertionError):
            _gate_pid(tb.rakcd.pid)
        assert tb.status()["gate"] is None
