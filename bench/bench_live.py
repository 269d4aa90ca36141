"""Benchmark of live mode: a live command received by rakcd -> its first set-point on the wire.

One real rakcd + sim-puma (rakcd.testing.testbed, a kernel pty), live mode started, and the
Python client (rakcd.client) streaming a tool twist at ``--rate`` Hz (default 100) for
``--seconds`` (default 30) without waiting for answers. The daemon measures, for each command,
the time from the service reading it off the control socket to the write of the first SETPOINT
computed with it (the loop's ``live`` histogram, 1 us bins; ``status`` -> loop ->
``live_latency_us``). The noise floor is the same loop's wake-up lateness over the same
seconds (``lateness_us``, reset together at the start). The goal is p99 <= 2 periods (4 ms):
a command waits for the next cycle (0-2 ms, uniform if the client is not synchronised to the
loop), then one cycle's work. Each command is sent at a random phase of the period (uniform
0-2 ms after its 10 ms tick), as an unsynchronised client would be.

Also printed: the client's own round trip of a ``live_cmd`` answered (``wait=True``), measured
after the stream on the same connection. Usage::

    .venv/bin/python bench/bench_live.py [--seconds 30] [--rate 100] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rakcd.client import Client, RequestRefused  # noqa: E402
from rakcd.testing.testbed import Testbed  # noqa: E402

START = "--start-deg=-45,-20,-5,0,50,0"
PERIOD_US = 2000.0


def stream(c: Client, seconds: float, rate: float) -> int:
    w = 2 * math.pi / 6.0
    t0 = time.monotonic()
    k = 0
    while True:
        t = k / rate
        if t > seconds:
            break
        # a random phase against the loop's 2 ms deadlines: a client on the same clock at
        # exactly 100 Hz would otherwise always arrive at the same point of the period
        delay = t0 + t + random.uniform(0.0, PERIOD_US * 1e-6) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        v = 30.0 * w
        c.live(wait=False, linear_mm_s=[-v * math.sin(w * t), v * math.cos(w * t), 0.0])
        k += 1
    c.flush_live()
    return k


def run_once(ns: argparse.Namespace) -> tuple[dict, list[float], int]:
    with Testbed(sim_args=[START]) as tb:
        with Client(tb.socket) as c:
            c.live_start()
            c.request("reset_stats")
            try:
                n = stream(c, ns.seconds, ns.rate)
            except RequestRefused:
                try:
                    st = c.status()
                except RequestRefused:  # the other pipelined answers, read: ask again
                    st = c.status()
                raise RuntimeError(f"fault during the stream: {st.get('fault')}") from None
            time.sleep(0.1)
            loop = c.status()["loop"]
            rtt = []
            for _ in range(200):
                t = time.perf_counter()
                c.live(linear_mm_s=[0.0, 0.0, 0.0])
                rtt.append((time.perf_counter() - t) * 1e6)
                time.sleep(0.005)
            c.stop()
            c.wait_idle()
    return loop, rtt, n


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(math.ceil(q * len(s))) - 1)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=100.0, help="live commands per second")
    ap.add_argument("--json", metavar="FILE")
    ns = ap.parse_args()
    faults: list[str] = []
    for attempt in range(3):  # a host stall can trip the 20 ms watchdog: say so, try again
        try:
            loop, rtt, n = run_once(ns)
            break
        except (RequestRefused, RuntimeError) as exc:
            faults.append(str(exc))
            print(f"attempt {attempt + 1}: {exc}", file=sys.stderr)
    else:
        print("three attempts faulted; no figures", file=sys.stderr)
        return 1
    lat, late = loop["live_latency_us"], loop["lateness_us"]
    out = {"seconds": ns.seconds, "rate_hz": ns.rate, "commands": n,
           "live_latency_us": lat, "lateness_us": late, "compute_us": loop["compute_us"],
           "deadlines_skipped": loop["deadlines_skipped"],
           "client_round_trip_us": {"median": statistics.median(rtt), "p99": pct(rtt, 0.99),
                                    "max": max(rtt)},
           "p99_in_periods": lat["p99"] / PERIOD_US, "faulted_attempts": faults}
    print(f"live command -> first set-point on the wire ({lat['count']} of {n} commands, "
          f"{ns.seconds:g} s at {ns.rate:g} Hz):")
    print(f"  median {lat['median']:.0f} us  p99 {lat['p99']:.0f} us  p99.9 "
          f"{lat.get('p999', float('nan')):.0f} us  max {lat['max']:.0f} us   "
          f"p99 = {lat['p99'] / PERIOD_US:.2f} periods (goal <= 2)")
    print(f"noise floor, the same loop's lateness over the same run: median "
          f"{late['median']:.0f} us  p99 {late['p99']:.0f} us  p99.9 {late['p999']:.0f} us  "
          f"max {late['max']:.0f} us;  latency p99 / lateness p99 = "
          f"{lat['p99'] / max(late['p99'], 1.0):.1f}")
    print(f"compute median {loop['compute_us']['median']:.0f} us p99 "
          f"{loop['compute_us']['p99']:.0f} us; deadlines skipped {loop['deadlines_skipped']}")
    r = out["client_round_trip_us"]
    print(f"client round trip of an answered live_cmd: median {r['median']:.0f} us  p99 "
          f"{r['p99']:.0f} us  max {r['max']:.0f} us")
    if faults:
        print(f"({len(faults)} attempt(s) before this one faulted: {faults})")
    if ns.json:
        Path(ns.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
