"""Watchdog faults with one bench at a time vs two at once (what `pytest -n 2` would run).

Each bench is a real rakcd + sim-puma on a pty at the protocol's default limits (servo miss limit
10 periods = 20 ms, following error 2 deg). A phase runs ``--moves`` joint moves of 1 s back and
forth on each of its benches; a ``single`` phase has one bench, a ``pair`` phase two benches
moving at the same time (one thread each). Phases alternate (single, pair, single, pair...) so
both see the same minutes of the host's load. A fault (the 20 ms watchdogs: the servo's
COMM_TIMEOUT or rakcd's FEEDBACK_TIMEOUT; or any other) is counted, reset, and the moves go on.
Printed per kind of phase: moves, faults, faults per 100 moves, the loop's lateness (median,
p99, p99.9, max over the phase's benches), and the ratio pair/single of the fault rates::

    .venv/bin/python bench/bench_parallel_benches.py [--moves 10] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rakcd.testing.testbed import Testbed, TestbedError  # noqa: E402

START = [-45.0, -20.0, -5.0, 0.0, 50.0, 0.0]
START_ARG = "--start-deg=" + ",".join(f"{x:g}" for x in START)


def moves(tb: Testbed, n: int, out: dict) -> None:
    """``n`` joint moves of 1 s (joint 1 +-10 deg); a fault is counted, reset, and skipped."""
    tb.call("reset_stats")
    for i in range(n):
        target = [START[0] + (10.0 if i % 2 == 0 else 0.0), *START[1:]]
        try:
            if tb.status()["state"] == "FAULT":
                tb.call("reset")
                tb.wait_state("IDLE", timeout=20)
            tb.call("movej", joints_deg=target, duration_s=1.0)
            st = tb.wait_state("IDLE", "FAULT", timeout=30)
        except TestbedError as exc:
            out["errors"].append(str(exc).splitlines()[0])
            continue
        out["moves"] += 1
        if st["state"] == "FAULT":
            msg = (st["fault"] or {}).get("message", "")
            watchdog = st["cause"] == "FEEDBACK_TIMEOUT" or "COMM_TIMEOUT" in msg
            out["watchdog" if watchdog else "other"] += 1
    lat = tb.status()["loop"]["lateness_us"]
    out["lateness"].append(lat)


def phase(benches: list[Testbed], n: int) -> dict:
    out = {"moves": 0, "watchdog": 0, "other": 0, "errors": [], "lateness": []}
    threads = [threading.Thread(target=moves, args=(tb, n, out)) for tb in benches]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", type=int, default=10, help="moves per bench per phase")
    ap.add_argument("--rounds", type=int, default=2, help="single+pair rounds")
    args = ap.parse_args()
    load0 = os.getloadavg()
    total = {k: {"moves": 0, "watchdog": 0, "other": 0, "errors": [], "lateness": []}
             for k in ("single", "pair")}
    with Testbed(sim_args=[START_ARG]) as a, Testbed(sim_args=[START_ARG]) as b:
        for _ in range(args.rounds):
            for kind, benches in (("single", [a]), ("pair", [a, b])):
                r = phase(benches, args.moves)
                for k in ("moves", "watchdog", "other"):
                    total[kind][k] += r[k]
                total[kind]["errors"] += r["errors"]
                total[kind]["lateness"] += r["lateness"]
    load1 = os.getloadavg()
    print(f"load average at start {load0[0]:.2f}, at end {load1[0]:.2f} (1 min)")
    rate = {}
    for kind, t in total.items():
        rate[kind] = 100.0 * (t["watchdog"] + t["other"]) / max(1, t["moves"])
        lat = t["lateness"]
        worst = {k: max(x[k] for x in lat) for k in ("median", "p99", "p999", "max")} if lat else {}
        print(f"{kind:6s}: {t['moves']} moves, watchdog faults {t['watchdog']}, other faults "
              f"{t['other']}, {rate[kind]:.1f} faults per 100 moves; lateness us (worst bench) "
              f"median {worst.get('median')} p99 {worst.get('p99')} p99.9 {worst.get('p999')} "
              f"max {worst.get('max')}; errors {len(t['errors'])}")
    if rate["single"] > 0:
        print(f"ratio pair/single fault rate: {rate['pair'] / rate['single']:.2f}")
    else:
        print(f"ratio pair/single fault rate: single had none (pair {rate['pair']:.1f} per 100)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
