"""Real-time helpers for the control loop: scheduling, memory locking, deadlines, statistics.

- :func:`setup_loop_thread` applies SCHED_FIFO, mlockall and CPU affinity to the *calling*
  thread (Linux applies sched_setscheduler/sched_setaffinity with pid 0 to the caller), each
  with one log line saying what happened or why it was not permitted.
- :func:`wait_until` sleeps to ``deadline - spin`` (optionally waking early when a file
  descriptor becomes readable, so replies are stamped when they arrive), then spins.
- :class:`Histogram` keeps microsecond histograms so percentiles over a whole run cost O(1)
  per cycle in the loop and a cumulative sum when asked.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import select
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

log = logging.getLogger("rakcd.rt")

MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4  # lock pages as they are touched, not every mapping whole


@dataclass
class RtReport:
    """What real-time measures were obtained for the loop thread."""

    fifo: bool = False
    fifo_priority: int = 0
    mlocked: bool = False
    cpu: int | None = None
    messages: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, object]:
        return {"sched_fifo": self.fifo, "fifo_priority": self.fifo_priority,
                "mlockall": self.mlocked, "cpu": self.cpu}


def _mlockall() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) via ctypes; an error text or None.

    With MCL_ONFAULT only the pages the process has touched (and touches) are locked, not every
    mapped library whole: the loop prefaults its working set before it calls this."""
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
    except OSError as exc:
        return f"cannot load libc: {exc}"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        err = ctypes.get_errno()
        return f"{os.strerror(err)} (errno {err})"
    return None


def setup_loop_thread(fifo: bool, priority: int, mlock: bool, cpu: int | None) -> RtReport:
    """Apply real-time measures to the calling thread; log one line for each.

    ``cpu``: None = the last CPU of the process's affinity set, -1 = no pinning.
    """
    rep = RtReport()
    msgs: list[str] = []
    if mlock:
        err = _mlockall()
        if err is None:
            rep.mlocked = True
            msgs.append("mlockall: memory locked")
        else:
            msgs.append(f"mlockall not permitted: {err}; page faults may delay the loop")
    else:
        msgs.append("mlockall: disabled by config")
    if cpu != -1:
        try:
            allowed = sorted(os.sched_getaffinity(0))
            target = allowed[-1] if cpu is None else cpu
            os.sched_setaffinity(0, {target})
            rep.cpu = target
            msgs.append(f"loop thread pinned to CPU {target}")
        except (OSError, ValueError, IndexError) as exc:
            msgs.append(f"CPU affinity not applied: {exc}")
    else:
        msgs.append("CPU affinity: disabled by config")
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            rep.fifo = True
            rep.fifo_priority = priority
            msgs.append(f"loop thread runs SCHED_FIFO priority {priority}")
        except (PermissionError, OSError) as exc:
            msgs.append(f"SCHED_FIFO not permitted ({exc.strerror or exc}); the loop runs "
                        f"under SCHED_OTHER and its tail latency will be worse")
    else:
        msgs.append("SCHED_FIFO: disabled by config")
    rep.messages = tuple(msgs)
    for m in msgs:
        log.info("%s", m)
    return rep


def wait_until(deadline_ns: int, spin_ns: int, fd: int | None = None,
               on_readable: Callable[[int], bool] | None = None) -> None:
    """Block until the monotonic clock reaches ``deadline_ns`` (absolute, ns).

    Sleeps (in select() when ``fd`` is given, calling ``on_readable(now_ns)`` each time it
    becomes readable; it returns False to stop watching the fd) until ``deadline_ns -
    spin_ns``, then spins on the clock. The spin is short (default 200 us) so a SCHED_FIFO
    thread never hogs a CPU.
    """
    clock = time.monotonic_ns
    wake = deadline_ns - spin_ns
    now = clock()
    while now < wake:
        timeout = (wake - now) / 1e9
        if fd is not None and on_readable is not None:
            try:
                r, _, _ = select.select((fd,), (), (), timeout)
            except (OSError, ValueError):
                r = ()
                fd = None  # the port went away; the cycle's read will notice
                time.sleep(max(0.0, (wake - clock()) / 1e9))
            if r and not on_readable(clock()):
                fd = None  # e.g. the port closed: sleep plainly for the rest
        else:
            time.sleep(timeout)
        now = clock()
    while clock() < deadline_ns:
        pass


FINE_US = 1024  # 1 us bins below this
COARSE_US = 16  # bin width above it


class Histogram:
    """Microsecond histogram: 1 us bins below 1024 us, 16 us bins up to ``max_us``, larger
    values in the last bin; the exact maximum is kept separately.

    ``add`` is O(1); ``summary`` computes median/p99/p99.9 (nearest rank, to bin resolution)
    with one cumulative sum over ~2200 bins. Written by the loop thread, read by others (the
    GIL makes each update atomic enough for statistics).
    """

    __slots__ = ("_bins", "_last", "count", "max", "total")

    def __init__(self, max_us: int = 20000, bins: np.ndarray | None = None) -> None:
        self._last = self._index(max_us)
        # ``bins``: an int64 buffer to count into (shared memory), else a private array
        self._bins = np.zeros(self._last + 1, dtype=np.int64) if bins is None else bins
        self.count = 0
        self.max = 0.0
        self.total = 0.0

    @staticmethod
    def _index(value_us: float) -> int:
        i = int(value_us)
        if i < FINE_US:
            return i if i > 0 else 0
        return FINE_US + (i - FINE_US) // COARSE_US

    @staticmethod
    def _value(k: int) -> float:
        """Lower edge (us) of bin k."""
        return float(k if k < FINE_US else FINE_US + (k - FINE_US) * COARSE_US)

    def add(self, value_us: float) -> None:
        i = int(value_us)
        if i < FINE_US:
            if i < 0:
                i = 0
        else:
            i = FINE_US + (i - FINE_US) // COARSE_US
            if i > self._last:
                i = self._last
        self._bins[i] += 1
        self.count += 1
        self.total += value_us
        if value_us > self.max:
            self.max = value_us

    def reset(self) -> None:
        self._bins[:] = 0
        self.count = 0
        self.max = 0.0
        self.total = 0.0

    def count_over(self, threshold_us: float) -> int:
        """Samples in bins above the one holding ``threshold_us``."""
        return int(self._bins[self._index(threshold_us) + 1:].sum())

    def summary(self, p999: bool = True) -> dict[str, float]:
        """median, p99, (p999), max in us (nearest rank; capped at the exact max)."""
        if self.count == 0:
            out = {"median": 0.0, "p99": 0.0, "max": 0.0}
            if p999:
                out["p999"] = 0.0
            return out
        cum = np.cumsum(self._bins)
        n = int(cum[-1])
        mx = float(round(self.max))
        qs = (0.5, 0.99, 0.999) if p999 else (0.5, 0.99)
        ks = np.searchsorted(cum, [q * n for q in qs], side="left")
        vals = [min(self._value(int(k)), mx) if k < self._last else mx for k in ks]
        out = {"median": vals[0], "p99": vals[1]}
        if p999:
            out["p999"] = vals[2]
        out["max"] = mx
        return out
