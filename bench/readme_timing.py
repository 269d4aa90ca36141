"""The README's loop-timing table, measured now: the controller step of Example 1 Case A at
T_J = 100 ms in a hot loop on both backends (bench/bench_core.py's loop), and the daemon's own
compute histogram of the same run through rakcd + sim-puma (``rakc demo --json``, what ``make demo``
prints as "compute"). ``--write README.md`` replaces the table between its markers; ``make bench``
does that last::

    .venv/bin/python bench/readme_timing.py [--write README.md] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_core import loop_cycles, machine  # noqa: E402
from rakcd.compiled.backend import available  # noqa: E402
from rakcd.io.jobs import load_job  # noqa: E402

JOB = REPO / "examples" / "ex1_case_a_100ms.yaml"
BEGIN, END = "<!-- loop-timing:begin -->", "<!-- loop-timing:end -->"
HEADER = ("| Case A, T_J = 100 ms (us) | median | p99 | p99.9 | max |\n"
          "|---|---|---|---|---|")


def row(name: str, us: np.ndarray) -> str:
    p = np.percentile(us, [50, 99, 99.9])
    return f"| {name} | {p[0]:.1f} | {p[1]:.1f} | {p[2]:.1f} | {us.max():.1f} |"


def table(repeat: int) -> str:
    job = load_job(JOB)
    rows = []
    for backend in (("compiled",) if available() else ()) + ("numpy",):
        j = replace(job, params=replace(job.params, backend=backend))
        times, _, _ = loop_cycles(j, repeat)
        rows.append(row(f"step, hot loop, {backend} (`bench/bench_core.py`)", times))
    out = subprocess.run([str(Path(sys.executable).with_name("rakc")), "demo", "--json"],
                         capture_output=True, text=True, timeout=300)
    loop = json.loads(out.stdout)["loop"] if out.returncode == 0 else {}
    comp = loop.get("compute_us") or {}
    if comp:
        rows.append(f"| step in the daemon's loop, compiled (`make demo` \"compute\") | "
                    f"{comp['median']:.1f} | {comp['p99']:.1f} | - | {comp['max']:.1f} |")
    else:
        rows.append(f"| step in the daemon's loop (`make demo`) | failed: {out.stderr.strip()[-120:]} | | | |")
    return "\n".join([HEADER, *rows, "", f"Measured by `make bench` on {machine()[9:]}."])


def write(path: Path, text: str) -> None:
    doc = path.read_text()
    pat = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    if not pat.search(doc):
        raise SystemExit(f"{path}: no {BEGIN} ... {END} section")
    path.write_text(pat.sub(lambda _: f"{BEGIN}\n{text}\n{END}", doc))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", metavar="FILE", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    text = table(args.repeat)
    print(text)
    if args.write:
        write(args.write, text)
        print(f"wrote the table into {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
