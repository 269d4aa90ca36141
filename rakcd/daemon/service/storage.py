"""Whether the state directory takes what the daemon writes: the ``storage`` block of ``status``.

The writers (a run's telemetry CSV and MCAP, its record, an upload) report here; a motion never
waits for the disk, so a full or failing disk costs telemetry, and this is where that shows:
``ok``, or ``degraded`` with the OS error, what failed, since when, and the telemetry rows lost.
A write of the same kind that goes through again ends the degraded state (the rows lost stay
counted). While degraded, ``status`` carries the warning ``STORAGE_DEGRADED``.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

#: what can fail, as ``status`` names it
KINDS = ("telemetry", "mcap", "run_record", "upload")


class StorageHealth:
    """The state directory's health; ``root`` the state directory (for its free space)."""

    def __init__(self, root: Path, clock: Callable[[], float] = time.time) -> None:
        self.root = root
        self._clock = clock
        self._lock = threading.Lock()
        self.rows_lost = 0
        self._failing: dict[str, tuple[str, float]] = {}  # kind -> (error, since)

    def lost_rows(self, rows: int, error: str) -> None:
        """``rows`` telemetry rows could not be written (``error``: the OS's words)."""
        with self._lock:
            self.rows_lost += rows
            self._fail("telemetry", error)

    def failed(self, kind: str, error: str) -> None:
        """A write of ``kind`` (one of :data:`KINDS`) failed."""
        with self._lock:
            self._fail(kind, error)

    def wrote(self, kind: str) -> None:
        """A write of ``kind`` went through: that kind is healthy again."""
        if kind in self._failing:
            with self._lock:
                self._failing.pop(kind, None)

    @property
    def degraded(self) -> bool:
        return bool(self._failing)

    def view(self) -> dict[str, Any]:
        """The ``storage`` block: state, the failing writes (what, OS error, since: ISO UTC),
        telemetry rows lost since the start, free space of the state directory (MB)."""
        with self._lock:
            failing = sorted(self._failing.items(), key=lambda kv: kv[1][1])
            lost = self.rows_lost
        try:
            st = os.statvfs(self.root)
            free_mb: float | None = round(st.f_bavail * st.f_frsize / 1e6, 1)
        except OSError:
            free_mb = None
        return {"state": "degraded" if failing else "ok",
                "failing": [{"what": k, "error": e, "since": _iso(t)} for k, (e, t) in failing],
                "rows_lost": lost, "free_mb": free_mb}

    def warnings(self) -> list[dict[str, str]]:
        """``status`` warnings: STORAGE_DEGRADED while a write is failing."""
        with self._lock:
            if not self._failing:
                return []
            kinds = ", ".join(sorted(self._failing))
            err = next(iter(self._failing.values()))[0]
            lost = self.rows_lost
        return [{"code": "STORAGE_DEGRADED",
                 "message": f"the state directory {self.root} is not taking writes ({kinds}: "
                            f"{err}); {lost} telemetry rows lost so far; free space, then the "
                            f"next write recovers"}]

    def _fail(self, kind: str, error: str) -> None:
        if kind not in self._failing:
            self._failing[kind] = (error, self._clock())


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))
