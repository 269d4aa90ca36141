"""System calls of the real-time loop per cycle: a real rakcd driving a real sim-puma over a
pty, the loop process traced with ``strace -c -f`` for a few seconds idle and while the paper's
Case A streams; per phase the calls per cycle by name (cycles from the daemon's own counter).

strace stops the traced thread at every call, so the loop runs slower while traced: the counts
are what it does, not how long it takes. Needs strace (Debian's package)::

    .venv/bin/python bench/bench_loop_syscalls.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rakcd.testing.testbed import Testbed  # noqa: E402

CASE_A = REPO / "examples" / "ex1_case_a_100ms.yaml"
START = "--start-deg=-45,-20,-5,0,50,0"


def trace(tb: Testbed, seconds: float) -> tuple[dict[str, int], int]:
    """(calls by name, cycles) of the loop process over ``seconds``."""
    st = tb.status()
    pid, c0 = st["loop"]["loop_pid"], st["loop"]["cycles"]
    p = subprocess.Popen(["strace", "-c", "-f", "-q", "-p", str(pid)], stderr=subprocess.PIPE,
                         text=True)
    time.sleep(seconds)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=20)
    c1 = tb.status()["loop"]["cycles"]
    calls: dict[str, int] = {}
    for line in err.splitlines():
        m = re.match(r"\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)\s+(?:\d+\s+)?(\w+)$", line)
        if m and m.group(2) != "total":
            calls[m.group(2)] = int(m.group(1))
    return calls, c1 - c0


def show(name: str, calls: dict[str, int], cycles: int) -> None:
    total = sum(calls.values())
    per = {k: v / max(cycles, 1) for k, v in sorted(calls.items(), key=lambda kv: -kv[1])}
    top = ", ".join(f"{k} {v:.2f}" for k, v in per.items() if v >= 0.01)
    print(f"{name:8s} {cycles:6d} cycles: {total / max(cycles, 1):6.2f} calls per cycle ({top})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    if shutil.which("strace") is None:
        print("strace is not installed (apt-get install strace)")
        return 2
    # strace stops the loop at every call: with the 20 ms default the servo would time out; this
    # bench counts calls and judges no timing (the e2e tests hold the default)
    with Testbed(sim_args=[START], miss_limit=250) as tb:  # wider on purpose: traced, see above
        idle = trace(tb, args.seconds)
        tb.upload_file(CASE_A)
        job_id = tb.call("list")["jobs"][0]["job_id"]
        tb.call("start", job_id=job_id)
        tb.wait_until(lambda s: s["state"] == "MOVING", timeout=10)
        moving = trace(tb, min(args.seconds, 1.5))
        show("idle", *idle)
        show("moving", *moving)
    return 0


if __name__ == "__main__":
    sys.exit(main())
