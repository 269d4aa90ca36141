"""Per-run telemetry: the loop appends raw rows, a writer thread formats and writes chunks.

The loop thread only appends a tuple per cycle to a list and, every ``chunk_rows`` rows,
hands the list to the writer's queue (O(1), no I/O, no formatting). The writer thread turns
each chunk into CSV text and appends it with a single ``write`` + flush, so a SIGKILL loses at
most the rows not yet handed over (one chunk) plus the chunk being written.

File format (``STATE_DIR/runs/<run_id>/telemetry.csv``): a header line of column names, then
one line per cycle, comma-separated, numbers in SI units (s, rad, m) except the columns whose
names end in ``_us`` (microseconds). Columns: ``wall_s`` (since the run started), ``cycle``,
``t`` (trajectory time reached), ``rate``, ``q_cmd_1..N`` and ``q_meas_1..N`` (servo joints,
rad), then the motion's diagnostics flattened (a list ``e`` becomes ``e_1..e_k``: e.g. ``xd``,
``x``, ``e``, ``k_norm``, ``beta``, ``w``, ``h_norm``, ``det_j``), then ``compute_us``,
``lateness_us``, ``rtt_us``. A missing value is ``nan``.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from pathlib import Path
from typing import Any, Sequence

log = logging.getLogger("rakcd.telemetry")

# Raw row layout handed over by the loop (positions in the tuple).
RAW_FIELDS = ("wall_s", "cycle", "t", "rate", "q_cmd", "q_meas", "diag", "compute_us",
              "lateness_us", "rtt_us")
TAIL_COLUMNS = ("compute_us", "lateness_us", "rtt_us")


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return ""
    if not math.isfinite(f):
        return "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf")
    return f"{f:.10g}"


def diag_columns(diag: dict[str, Any]) -> list[tuple[str, str, int]]:
    """(column name, key, index or -1) for a diagnostics dict; lists are flattened."""
    cols: list[tuple[str, str, int]] = []
    for k, v in diag.items():
        if k == "t":
            continue
        if isinstance(v, (list, tuple)) or (hasattr(v, "__len__") and not isinstance(v, str)):
            for i in range(len(v)):
                cols.append((f"{k}_{i + 1}", k, i))
        else:
            cols.append((k, k, -1))
    return cols


class RunTelemetry:
    """Telemetry of one run: the loop calls :meth:`append`; :meth:`close` ends it."""

    def __init__(self, writer: "TelemetryWriter", path: Path, n_joints: int) -> None:
        self.path = path
        self.n_joints = n_joints
        self.rows: list[tuple] = []
        self.count = 0
        self._writer = writer
        self._chunk = writer.chunk_rows
        self._columns: list[str] | None = None
        self._diag_cols: list[tuple[str, str, int]] | None = None
        self._fmt = ""

    def append(self, row: tuple) -> None:
        """Loop thread: add one raw row (layout RAW_FIELDS); hands over full chunks."""
        self.rows.append(row)
        self.count += 1
        if len(self.rows) >= self._chunk:
            self.flush()

    def flush(self) -> None:
        if self.rows:
            chunk, self.rows = self.rows, []
            self._writer.submit(self, chunk)

    def close(self) -> None:
        """Hand over the last rows; the writer closes the file after writing them."""
        self.flush()
        self._writer.submit(self, None)

    # -- writer thread side

    def format_chunk(self, chunk: Sequence[tuple]) -> str:
        """CSV text of raw rows (one %-format call per row; a missing value is ``nan``)."""
        out: list[str] = []
        if self._columns is None:
            diag = chunk[0][6] or {}
            self._diag_cols = diag_columns(diag)
            n = self.n_joints
            self._columns = (["wall_s", "cycle", "t", "rate"]
                             + [f"q_cmd_{j + 1}" for j in range(n)]
                             + [f"q_meas_{j + 1}" for j in range(n)]
                             + [c for c, _, _ in self._diag_cols] + list(TAIL_COLUMNS))
            out.append(",".join(self._columns))
            self._fmt = ",".join(["%.10g", "%d"] + ["%.10g"] * (len(self._columns) - 2))
        dcols = self._diag_cols or []
        n = self.n_joints
        nan = math.nan
        nan_q = [nan] * n
        fmt = self._fmt
        for r in chunk:
            wall, cycle, t, rate, qc, qm, diag, comp, late, rtt = r
            vals = [wall, cycle, t, rate]
            vals += qc if qc is not None else nan_q
            vals += qm if qm is not None else nan_q
            diag = diag or {}
            for _, k, i in dcols:
                v = diag.get(k)
                if i >= 0 and v is not None:
                    try:
                        v = v[i]
                    except (TypeError, IndexError, KeyError):
                        v = None
                vals.append(nan if v is None else v)
            vals += (nan if comp is None else comp, nan if late is None else late,
                     nan if rtt is None else rtt)
            try:
                out.append(fmt % tuple(vals))
            except TypeError:  # an odd value: format one by one
                out.append(",".join(_fmt(v) for v in vals))
        return "\n".join(out) + "\n"


class TelemetryWriter:
    """The writer thread: formats chunks and appends them to their run files."""

    def __init__(self, chunk_rows: int = 250) -> None:
        self.chunk_rows = chunk_rows
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._files: dict[int, Any] = {}
        self._thread = threading.Thread(target=self._run, name="rakcd-telemetry", daemon=True)
        self.chunks_written = 0
        self.rows_written = 0
        self.errors = 0
        self._idle = threading.Event()
        self._idle.set()

    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def backlog(self) -> int:
        return self._q.qsize()

    def open_run(self, path: Path, n_joints: int) -> RunTelemetry:
        return RunTelemetry(self, path, n_joints)

    def submit(self, run: RunTelemetry, chunk: list[tuple] | None) -> None:
        self._idle.clear()
        self._q.put((run, chunk))

    def submit_call(self, fn: Any) -> None:
        """Run ``fn()`` on the writer thread, in order with the chunks (run records)."""
        self._idle.clear()
        self._q.put(fn)

    def stop(self, timeout: float = 3.0) -> None:
        """Write everything queued, then end the thread."""
        self._q.put(None)
        self._thread.join(timeout)

    def wait_idle(self, timeout: float = 3.0) -> bool:
        """Block until every submitted chunk is on disk (tests, shutdown)."""
        return self._idle.wait(timeout)

    def _run(self) -> None:
        from .rt import boost_helper

        while True:
            item = self._q.get()
            boost_helper()  # once the loop has said whether helpers run SCHED_FIFO
            if item is None:
                break
            if callable(item):
                try:
                    item()
                except Exception as exc:
                    self.errors += 1
                    log.error("telemetry writer task failed: %s", exc)
                if self._q.empty():
                    self._idle.set()
                continue
            run, chunk = item
            try:
                f = self._files.get(id(run))
                if chunk is None:
                    if f is not None:
                        f.close()
                        del self._files[id(run)]
                elif chunk:
                    text = run.format_chunk(chunk)
                    if f is None:
                        run.path.parent.mkdir(parents=True, exist_ok=True)
                        f = open(run.path, "a", encoding="utf-8", buffering=1 << 20)
                        self._files[id(run)] = f
                    f.write(text)
                    f.flush()
                    self.chunks_written += 1
                    self.rows_written += len(chunk)
            except Exception as exc:  # keep the writer alive; count and log
                self.errors += 1
                log.error("telemetry write to %s failed: %s", run.path, exc)
            if self._q.empty():
                self._idle.set()
        for f in self._files.values():
            try:
                f.close()
            except OSError:
                pass
        self._files.clear()
        self._idle.set()


def read_telemetry(path: Path, offset: int, limit: int) -> tuple[list[str], list[list[Any]], int]:
    """(columns, rows[offset:offset+limit] as numbers, total complete rows) of a run file.

    A torn last line (daemon killed mid-write) is ignored. Empty fields become None.
    """
    try:
        with open(path, "r", encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        return [], [], 0
    if not text:
        return [], [], 0
    lines = text.split("\n")
    complete = lines[:-1]  # the part after the last newline is torn or empty
    if not complete:
        return [], [], 0
    columns = complete[0].split(",")
    data = complete[1:]
    total = len(data)
    out: list[list[Any]] = []
    for line in data[offset:offset + limit]:
        row: list[Any] = []
        for i, s in enumerate(line.split(",")):
            if s in ("", "nan", "inf", "-inf"):
                row.append(None)  # JSON has no NaN/inf
            elif i == 1:
                row.append(int(s))
            else:
                row.append(float(s))
        out.append(row)
    return columns, out, total
