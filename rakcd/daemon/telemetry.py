"""Per-run telemetry files, written by the service process from the loop's ring, read by seek.

File format (``STATE_DIR/runs/<run_id>/telemetry.csv``): a header line of column names, then
one line per cycle, comma-separated, numbers in SI units (s, rad, m) except the columns whose
names end in ``_us`` (microseconds). Columns: ``wall_s`` (since the run started), ``cycle``,
``t`` (trajectory time reached), ``rate``, ``q_cmd_1..N`` and ``q_meas_1..N`` (servo joints,
rad), for a job run ``q_ref_1..N`` (the set-point the FEEDBACK answered), then the motion's diagnostics (a job's ``xd_*``, ``x_*``, ``e_*``, ``k_norm``, ``beta``,
``w``, ``h_norm``, ``det_j``, ``bound``), then ``compute_us``, ``lateness_us``, ``rtt_us``.
A missing value is ``nan``.

Beside it, ``telemetry.f64`` holds the same rows as little-endian float64, fixed width (the
CSV's columns in order), and ``telemetry.idx`` little-endian uint64 byte offsets: entry 0 is the
end of the CSV header, entry i + 1 the end of row i. Rows are appended CSV first, then the
binary rows, then the index, so after a SIGKILL every index entry that does not point past the
end of the CSV is a complete row in both files, and a page at any offset of a 1-hour run is one
seek into the binary file (:func:`read_telemetry`), not a parse of text.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .shm import ROW_HEAD, ROW_TAIL

log = logging.getLogger("rakcd.telemetry")

INDEX_NAME = "telemetry.idx"
BINARY_NAME = "telemetry.f64"


def columns_for(n_joints: int, diag_names: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """CSV column names of a run and, for each, its position in a ring row.

    A job run (``diag_names`` given) also has ``q_ref_1..N``: the set-point that the cycle's
    FEEDBACK answered (nan when none matched), which measured mode corrects X with and
    :mod:`rakcd.replay` feeds back; in the ring they follow the diagnostics."""
    h = len(ROW_HEAD)
    n = n_joints
    ref = [f"q_ref_{j + 1}" for j in range(n)] if diag_names else []
    names = (["wall_s", "cycle", "t", "rate"] + [f"q_cmd_{j + 1}" for j in range(n)]
             + [f"q_meas_{j + 1}" for j in range(n)] + ref + list(diag_names) + list(ROW_TAIL))
    tail0 = h + 2 * n
    diag0 = tail0 + len(ROW_TAIL)
    ref0 = diag0 + len(diag_names)
    order = ([1, 2, 3, 4] + list(range(h, tail0)) + list(range(ref0, ref0 + len(ref)))
             + list(range(diag0, ref0)) + list(range(tail0, diag0)))
    return names, np.asarray(order, dtype=np.intp)


class RunFile:
    """One run's telemetry file and its row index; rows arrive as ring rows."""

    def __init__(self, path: Path, n_joints: int, diag_names: Sequence[str]) -> None:
        self.path = Path(path)
        self.columns, self._order = columns_for(n_joints, diag_names)
        self._fmt = ",".join(["%.10g", "%d"] + ["%.10g"] * (len(self.columns) - 2))
        self.rows = 0
        self.errors = 0
        self.last_error = ""
        self._f: Any = None
        self._bin: Any = None
        self._idx: Any = None
        self._end = 0
        self.mcap: Any = None  # a .mcapfile.McapRun fed the same rows, or None

    def _open(self) -> None:
        header = (",".join(self.columns) + "\n").encode()
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        fd = os.open(self.path, flags, 0o640)
        self._f = os.fdopen(fd, "wb", buffering=0)
        bfd = os.open(self.path.with_name(BINARY_NAME), flags, 0o640)
        self._bin = os.fdopen(bfd, "wb", buffering=0)
        ifd = os.open(self.path.with_name(INDEX_NAME), flags, 0o640)
        self._idx = os.fdopen(ifd, "wb", buffering=0)
        self._f.write(header)
        self._end = len(header)
        self._idx.write(np.asarray([self._end], dtype="<u8").tobytes())

    def append(self, rows: np.ndarray) -> None:
        """Append ring rows (already filtered to this run); errors are counted, never raised."""
        if not len(rows):
            return
        try:
            if self._f is None:
                self._open()
            vals = rows[:, self._order]
            fmt = self._fmt
            lines = [(fmt % tuple(r) + "\n").encode() for r in vals.tolist()]
            ends = self._end + np.cumsum([len(x) for x in lines], dtype=np.int64)
            self._f.write(b"".join(lines))
            self._bin.write(np.ascontiguousarray(vals, dtype="<f8").tobytes())
            self._idx.write(ends.astype("<u8").tobytes())
            self._end = int(ends[-1])
            self.rows += len(lines)
            if self.mcap is not None:
                self.mcap.append(vals)
        except (OSError, ValueError, TypeError) as exc:
            self.errors += len(rows)
            if str(exc) != self.last_error:
                self.last_error = str(exc)
                log.error("telemetry write to %s failed: %s", self.path, exc)

    def close(self, meta: dict[str, Any] | None = None) -> None:
        """Close the files; ``meta`` (the run's final record) ends the MCAP file's events."""
        if self.mcap is not None:
            self.mcap.close(meta)
        for f in (self._f, self._bin, self._idx):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass
        self._f = self._bin = self._idx = None


def read_header(path: Path) -> list[str]:
    """The column names of a run file (its first line), or [] when it has none."""
    try:
        with open(path, "rb") as f:
            line = f.readline(1 << 16)
    except OSError:
        return []
    if not line.endswith(b"\n"):
        return []
    text = line.decode().rstrip("\n")
    return text.split(",") if text else []


def _parse_lines(lines: list[str]) -> list[list[Any]]:
    out: list[list[Any]] = []
    for line in lines:
        row: list[Any] = []
        for i, s in enumerate(line.split(",")):
            if s in ("", "nan", "inf", "-inf"):
                row.append(None)  # JSON has no NaN/inf
            elif i == 1:
                row.append(int(float(s)))
            else:
                row.append(float(s))
        out.append(row)
    return out


def read_telemetry(path: Path, offset: int, limit: int) -> tuple[list[str], list[list[Any]], int]:
    """(columns, rows[offset:offset+limit] as numbers, total complete rows) of a run file.

    With the index beside the file this reads only the page; without it (older runs) the whole
    file. A torn last line (daemon killed mid-write) is ignored. Empty fields become None.
    """
    path = Path(path)
    idx_path = path.with_name(INDEX_NAME)
    try:
        size = os.path.getsize(path)
    except OSError:
        return [], [], 0
    if idx_path.exists():
        try:
            return _read_indexed(path, idx_path, size, offset, limit)
        except (OSError, ValueError) as exc:
            log.warning("telemetry index %s unusable (%s); reading the whole file", idx_path, exc)
    return _read_whole(path, offset, limit)


def _read_indexed(path: Path, idx_path: Path, size: int, offset: int,
                  limit: int) -> tuple[list[str], list[list[Any]], int]:
    n_entries = os.path.getsize(idx_path) // 8
    if n_entries == 0:
        return [], [], 0
    idx = np.memmap(idx_path, dtype="<u8", mode="r", shape=(n_entries,))
    total = int(np.searchsorted(idx[1:], size, side="right"))  # rows ending within the file
    header_end = int(idx[0])
    lo, hi = offset, min(offset + limit, total)
    start, end = (int(idx[lo]), int(idx[hi])) if lo < hi else (0, 0)
    del idx
    with open(path, "rb") as f:
        header = f.read(header_end).decode().rstrip("\n")
        columns = header.split(",") if header else []
        if lo >= hi:
            return columns, [], total
        bin_path = path.with_name(BINARY_NAME)
        width = len(columns)
        if width and bin_path.exists() and os.path.getsize(bin_path) >= hi * width * 8:
            return columns, _rows_from_binary(bin_path, width, lo, hi), total
        f.seek(start)
        text = f.read(end - start).decode()
    return columns, _parse_lines(text.split("\n")[:-1]), total


def _rows_from_binary(path: Path, width: int, lo: int, hi: int) -> list[list[Any]]:
    """Rows [lo, hi) of the float64 file as lists (NaN -> None, the cycle column an int)."""
    with open(path, "rb") as f:
        f.seek(lo * width * 8)
        a = np.frombuffer(f.read((hi - lo) * width * 8), dtype="<f8").reshape(hi - lo, width)
    o = a.astype(object)
    o[~np.isfinite(a)] = None  # JSON has no NaN/inf
    if width > 1:
        o[:, 1] = [int(c) for c in a[:, 1]]
    return o.tolist()


def _read_whole(path: Path, offset: int, limit: int) -> tuple[list[str], list[list[Any]], int]:
    try:
        with open(path, "r", encoding="utf-8") as f:
            text = f.read()
    except OSError:
        return [], [], 0
    complete = text.split("\n")[:-1]  # the part after the last newline is torn or empty
    if not complete:
        return [], [], 0
    columns = complete[0].split(",")
    data = complete[1:]
    return columns, _parse_lines(data[offset:offset + limit]), len(data)
