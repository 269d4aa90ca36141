"""Checks of sim-puma's ``--record`` (every SETPOINT it received, every FEEDBACK it sent)
against what the daemon recorded sending and receiving (its run telemetry).

Used by the line and process fault tests (tests/e2e/test_reliability_line.py,
test_reliability_process.py, test_live_daemon.py), bench/soak.py and bench/bench_plant.py; the record checks' own
tests are in tests/e2e/test_reliability_line.py. Angles in rad, on the wire's 1 urad grid.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator, Sequence


class RecordError(RuntimeError):
    """A process's /proc entry could not be read."""


def read_record(path: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(rx, tx) lines of a ``sim-puma --record`` file, in file order (the header and a torn last
    line are skipped)."""
    lines = read_lines(path, "rx", "tx")
    return [o for o in lines if o["dir"] == "rx"], [o for o in lines if o["dir"] == "tx"]


def read_lines(path: str | Path, *dirs: str) -> list[dict[str, Any]]:
    """The lines of a ``sim-puma --record`` file whose ``dir`` is one of ``dirs``, in file order
    (``rx`` + ``cmd``: every controller frame as the servo took it; ``fault``: the FAULTs sent)."""
    out: list[dict[str, Any]] = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            if not line.endswith("\n"):
                break
            o = json.loads(line)
            if o["dir"] in dirs:
                out.append(o)
    return out


def frames_too_close(frames: Sequence[dict[str, Any]], period_us: int) -> list[tuple[int, int, int]]:
    """Consecutive controller frames stamped less than half a period apart (the controller's
    clock, PROTOCOL.md 6.1: one frame per period; ESTOP may come in addition): (seq, seq, us)."""
    out = []
    prev = None
    for o in frames:
        if o.get("type") == "ESTOP":
            continue
        if prev is not None:
            d = (o["stamp_us"] - prev["stamp_us"]) & 0xFFFFFFFF
            if d >= 1 << 31:
                d -= 1 << 32
            if d < period_us // 2:
                out.append((prev["seq"], o["seq"], d))
        prev = o
    return out


def sequence_faults(cycles: Sequence[int]) -> dict[str, int]:
    """Lost, duplicated and reordered set-points in a series of SETPOINT cycle numbers."""
    lost = dup = reord = 0
    for a, b in zip(cycles, cycles[1:]):
        if b == a:
            dup += 1
        elif b < a:
            reord += 1
        else:
            lost += b - a - 1
    return {"setpoints": len(cycles), "lost": lost, "duplicated": dup, "reordered": reord}


def telemetry_q_cmd(columns: Sequence[str], rows: Sequence[Sequence[Any]],
                    prefix: str = "q_cmd_") -> list[tuple[float, ...]]:
    """The q_cmd_1..N (or another ``prefix``) columns of telemetry rows (rad)."""
    idx = [i for i, c in enumerate(columns) if c.startswith(prefix)]
    return [tuple(float(r[i]) for i in idx) for r in rows if all(r[i] is not None for i in idx)]


def feedback_not_sent(tx: Sequence[dict[str, Any]], q_meas: Sequence[Sequence[float]]) -> list[int]:
    """Rows of telemetry whose measured joints equal no FEEDBACK the servo sent (its record).

    The daemon's ``q_meas_*`` is the joints of the last FEEDBACK it accepted; a corrupt
    FEEDBACK it acted on would carry joints the servo never reported. Compared on the wire's
    1 urad grid.
    """
    sent = {tuple(int(round(x * 1e6)) for x in t["q"]) for t in tx}
    return [k for k, q in enumerate(q_meas) if tuple(int(round(x * 1e6)) for x in q) not in sent]


def match_setpoints(rx: Sequence[dict[str, Any]], runs: Sequence[Sequence[Sequence[float]]],
                    holds: Sequence[Sequence[float]] = (), tol: float = 1.5e-6) -> dict[str, Any]:
    """Check that every set-point the servo received is one the daemon sent.

    ``rx``: record rx lines of one daemon lifetime (cycle numbers from one counter).
    ``runs``: the q_cmd rows (rad) of each run's telemetry, in the order the runs were
    started: each run's rows were sent as consecutive SETPOINT cycles after the previous run's,
    so a run maps to one cycle offset (the most common ``cycle - row`` among approximate
    matches after the previous run, then checked row by row).
    ``holds``: positions the daemon held between runs besides the first set-point and the
    last row of each run (e.g. the measured joints after a reset).

    A set-point outside every run must equal the last row of the run before it, the first
    set-point, or one of ``holds``, or continue a braking tail after a run that ended at
    speed (each joint's step no larger than the one before, same sign), then equal where the
    tail came to rest.

    Returns counts: ``matched_run`` (set-points equal to their run's row), ``matched_hold``,
    ``matched_brake`` (braking tails),
    ``unmatched`` (cycles of set-points equal to nothing the daemon recorded sending), and
    ``offsets`` (cycle of row 0 per run, None when the run was not found).
    """
    import bisect

    import numpy as np

    if not rx:
        return {"matched_run": 0, "matched_hold": 0, "unmatched": [], "offsets": []}
    cyc = np.array([r["cycle"] for r in rx], dtype=np.int64)
    q = np.array([r["q"] for r in rx], dtype=float)
    by_cycle = {int(c): i for i, c in enumerate(cyc)}
    keys: dict[bytes, list[int]] = {}
    for i, row in enumerate(np.round(q / 1e-5).astype(np.int64)):
        keys.setdefault(row.tobytes(), []).append(i)
    start = 0  # rx index where the next run may begin
    covered = np.zeros(len(rx), dtype=bool)
    bad = np.zeros(len(rx), dtype=bool)
    offsets: list[int | None] = []
    ends: list[tuple[int, tuple[float, ...]]] = []
    for rows in runs:
        if not rows:
            offsets.append(None)
            continue
        R = np.asarray(rows, dtype=float)
        votes: dict[int, int] = {}
        for k, row in enumerate(np.round(R / 1e-5).astype(np.int64)):
            lst = keys.get(row.tobytes(), ())
            j = bisect.bisect_left(lst, start)
            for i in lst[j:j + 4]:
                off = int(cyc[i]) - k
                votes[off] = votes.get(off, 0) + 1
        if not votes:
            offsets.append(None)
            continue
        off = max(votes.items(), key=lambda kv: kv[1])[0]
        offsets.append(off)
        ends.append((off + len(R) - 1, tuple(R[-1])))
        idx = [by_cycle.get(off + k, -1) for k in range(len(R))]
        have = np.array([k for k, i in enumerate(idx) if i >= 0], dtype=np.int64)
        if len(have):
            ii = np.array([idx[k] for k in have], dtype=np.int64)
            covered[ii] = True
            err = np.max(np.abs(q[ii] - R[have]), axis=1)
            bad[ii[err > tol]] = True
            start = int(ii.max()) + 1
    ends.sort()
    end_cycles = [e[0] for e in ends]
    H = np.asarray([tuple(q[0])] + [tuple(h) for h in holds], dtype=float)
    matched_hold = matched_brake = 0
    tail = np.zeros(len(rx), dtype=bool)
    rest: np.ndarray | None = None        # where the last braking tail came to rest
    for i in np.nonzero(~covered)[0]:
        j = bisect.bisect_left(end_cycles, int(cyc[i])) - 1
        if j >= 0 and np.max(np.abs(q[i] - np.asarray(ends[j][1]))) <= tol:
            matched_hold += 1
        elif np.min(np.max(np.abs(H - q[i]), axis=1)) <= tol:
            matched_hold += 1
        elif rest is not None and np.max(np.abs(q[i] - rest)) <= tol:
            matched_hold += 1
        elif _braking(i, cyc, q, covered | tail, tol):
            tail[i] = True
            matched_brake += 1
            rest = q[i]
        else:
            bad[i] = True
    return {"matched_run": int(np.sum(covered & ~bad)), "matched_hold": matched_hold,
            "matched_brake": matched_brake, "unmatched": [int(c) for c in cyc[bad]], "offsets": offsets}


def _braking(i: int, cyc: Any, q: Any, before: Any, tol: float) -> bool:
    """Whether set-point ``i`` continues a braking tail: the two before it are consecutive and
    the daemon's (a run's row or the tail), and no joint's step grew or changed sign."""
    import numpy as np

    if i < 2 or cyc[i] - cyc[i - 1] != 1 or cyc[i - 1] - cyc[i - 2] != 1 or not before[i - 1]:
        return False
    s1, s0 = q[i] - q[i - 1], q[i - 1] - q[i - 2]
    return bool(np.all(np.abs(s1) <= np.abs(s0) + tol) and np.all(s1 * s0 >= -tol * tol))


def rss_kib(pid: int) -> int:
    """Resident set size of a process (KiB), from /proc/PID/status."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RecordError(f"no VmRSS for pid {pid}")


#: the wire's rounding of the three set-points of a second difference (1 urad each), rad
ACCEL_ROUNDING_RAD = 4e-6


def _accel_ratios(rx: Sequence[dict[str, Any]], qdd_max: Sequence[float], period: float,
                  miss_limit: int) -> Iterator[list[float]]:
    """Per counted triple of set-points (see :func:`accel_over_limit`), each joint's
    (|q_k+1 - 2 q_k + q_k-1| - rounding) / (qdd_max T^2)."""
    inv = [1.0 / (a * period * period) for a in qdd_max]
    gap_s = miss_limit * period
    for a, b, c in zip(rx, rx[1:], rx[2:]):
        if (c["cycle"] - a["cycle"] != 2 or b["t"] - a["t"] > gap_s or c["t"] - b["t"] > gap_s
                or any(r.get("why") not in (None, "superseded") for r in (a, b, c))):
            continue
        yield [(abs(qc - 2.0 * qb + qa) - ACCEL_ROUNDING_RAD) * k
               for qa, qb, qc, k in zip(a["q"], b["q"], c["q"], inv)]


def accel_over_limit(rx: Sequence[dict[str, Any]], qdd_max: Sequence[float], period: float,
                     miss_limit: int = 10) -> tuple[float, int, int]:
    """The set-points the servo received against its acceleration limits: (the largest
    |q_k+1 - 2 q_k + q_k-1| / (qdd_max T^2) of any joint, less the wire's rounding; the
    second differences over 1.0; those counted). Three set-points count when their cycle
    numbers are consecutive, none was refused (a set-point the servo ignores, being faulted,
    ends a stream; one superseded in a backlog does not) and they arrived within ``miss_limit``
    periods of each other: a longer gap latched the servo's watchdog, and what follows its
    reset starts a new stream from where the arm stands."""
    worst, over, counted = 0.0, 0, 0
    for ratios in _accel_ratios(rx, qdd_max, period, miss_limit):
        counted += 1
        r = max(ratios)
        worst = max(worst, r)
        over += r > 1.0
    return worst, over, counted


def accel_over_limit_by_joint(rx: Sequence[dict[str, Any]], qdd_max: Sequence[float], period: float,
                              miss_limit: int = 10) -> list[float]:
    """Per joint, the largest second difference of the set-points over its acceleration limit
    (as :func:`accel_over_limit` counts them; 0.0 when none counted)."""
    worst = [0.0] * len(qdd_max)
    for ratios in _accel_ratios(rx, qdd_max, period, miss_limit):
        worst = [max(w, r) for w, r in zip(worst, ratios)]
    return worst
