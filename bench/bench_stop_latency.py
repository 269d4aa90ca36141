"""Time to an answered ``stop`` on a fresh connection, with every client slot held.

A real rakcd drives a real sim-puma over a pty, at the default limits (16 client slots). The
phases, each ``--probes`` probes of ``stop`` on a new connection (connect, send, read the
answer):

- **free**: no other client;
- **slots held**: 12 slow clients (a byte a second of a never-ending request), 3 clients that
  poll ``status``, page telemetry and upload a small job without pause, and the bench's own
  hold all 16 slots, so each probe is served by the over-limit path
  (``rakcd/daemon/service/overflow.py``);
- **gate killed**: ``--restarts`` times, kill -9 of the gate and at once a probe, timed from
  the kill: the service serves it while a new gate starts (target 50 ms).

Prints median, p99, p99.9 and max (ms) per phase, against its target::

    .venv/bin/python bench/bench_stop_latency.py [--probes 300] [--restarts 20]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rakcd.testing.testbed import JsonLinesClient, Testbed, gate_pid  # noqa: E402

SMALL = """name: small
robot: puma562
tasks: [{type: position}, {type: orientation}]
trajectory: [{type: cycloidal, rows: [x], by: [5], duration_s: 0.5}]
duration_s: 0.8
"""


def probe(path: str) -> float:
    """ms from connect to the answer of one ``stop``; raises if it is not ok."""
    t0 = time.perf_counter()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(10)
        s.connect(path)
        s.sendall(b'{"id": 1, "cmd": "stop"}\n')
        resp = json.loads(s.makefile("rb").readline())
    if not resp.get("ok"):
        raise RuntimeError(f"stop refused: {resp}")
    return (time.perf_counter() - t0) * 1000


def figures(ms: list[float], target: float = 100.0, base: list[float] | None = None) -> str:
    ys = sorted(ms)
    at = lambda q: ys[min(len(ys) - 1, int(q * len(ys)))]  # noqa: E731
    ratio = ""
    if base:
        b = sorted(base)
        ratio = f"; median x{at(0.5) / b[len(b) // 2]:.1f} of free"
    return (f"median {at(0.5):7.2f}  p99 {at(0.99):7.2f}  p99.9 {at(0.999):7.2f}  "
            f"max {ys[-1]:7.2f} ms  ({len(ys)} probes; target {target:g} ms "
            f"{'met' if ys[-1] <= target else 'NOT met'}{ratio})")


def killed_gate_probe(tb: Testbed) -> float:
    """ms from kill -9 of the gate to the answer of a stop on a new connection; then waits for
    the new gate."""
    assert tb.rakcd is not None
    pid = gate_pid(tb.rakcd.pid)
    if pid is None:
        raise RuntimeError("no gate process")
    t0 = time.perf_counter()
    os.kill(pid, signal.SIGKILL)
    probe(tb.socket)
    ms = (time.perf_counter() - t0) * 1000
    tb.wait_until(lambda s: s["gate"] is not None and s["gate"]["pid"] not in (None, pid),
                  timeout=20, what="a new gate")
    return ms


def slow_client(path: str, stop: threading.Event) -> None:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(path)
    s.sendall(b'{"id": 1, "cmd": "status", "x": "')
    while not stop.wait(1.0):
        try:
            s.sendall(b"x")
        except OSError:
            break
    s.close()


def load_client(path: str, kind: str, stop: threading.Event, run_id: str) -> None:
    c = JsonLinesClient(path)
    while not stop.is_set():
        if kind == "status":
            c.request("status")
        elif kind == "telemetry":
            c.request("telemetry", run_id=run_id, limit=2000)
        else:
            c.request("upload", name="s.yaml", format="yaml", content=SMALL)
    c.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--probes", type=int, default=300)
    ap.add_argument("--service-nice", type=int, default=None,
                    help="the daemon's service_nice setting (default: the daemon's default)")
    ap.add_argument("--restarts", type=int, default=20, help="gate kills in the last phase")
    ap.add_argument("--no-gate", action="store_true",
                    help="gate: false (the service accepts and serves stop itself): the baseline")
    args = ap.parse_args()
    config: dict = {} if args.service_nice is None else {"service_nice": args.service_nice}
    if args.no_gate:
        config["gate"] = False
    with Testbed(sim_args=["--start-deg=-45,-20,-5,0,50,0"], config=config) as tb:
        run_id = tb.call("movej", joints_deg=[-40, -20, -5, 0, 50, 0], duration_s=2)["run_id"]
        tb.wait_until(lambda s: s["state"] == "IDLE" and s["run"] is None, timeout=20)
        free = [probe(tb.socket) for _ in range(args.probes)]
        print("free        ", figures(free))
        stop = threading.Event()
        threads = [threading.Thread(target=slow_client, args=(tb.socket, stop), daemon=True)
                   for _ in range(12)]
        threads += [threading.Thread(target=load_client, args=(tb.socket, k, stop, run_id),
                                     daemon=True) for k in ("status", "telemetry", "upload")]
        for t in threads:
            t.start()
        time.sleep(1.0)
        held = []
        for _ in range(args.probes):
            held.append(probe(tb.socket))
            time.sleep(0.01)
        stop.set()
        for t in threads:
            t.join(5)
        print("slots held  ", figures(held, base=free))
        if not args.no_gate and args.restarts:
            killed = [killed_gate_probe(tb) for _ in range(args.restarts)]
            print("gate killed ", figures(killed, target=50.0, base=free))
        loop = tb.status()["loop"]
        print(f"loop lateness over the bench: {loop['lateness_us']}")
        gate = [ln for ln in tb.rakcd_log().splitlines() if "gate running" in ln]
        print("gate:", gate[0].split("gate running", 1)[1].strip() if gate else "off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
