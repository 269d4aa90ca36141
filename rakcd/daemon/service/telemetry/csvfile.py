"""Per-run telemetry files, written by the service process from the loop's ring, read by seek.

File format (``STATE_DIR/runs/<run_id>/telemetry.csv``; the names are the vocabulary of
:mod:`rakcd.core.columns`, docs/TELEMETRY.md's table): a header line of column names, then
one line per cycle, comma-separated, numbers in SI units (s, rad, m) except the columns whose
names end in ``_us`` (microseconds). Columns: ``wall_s`` (s since the run started: 0 in the
first row), ``cycle``, ``t`` (trajectory time reached), ``rate``, ``q_cmd_1..N`` and
``q_meas_1..N`` (servo joints, rad), for a job run ``q_ref_1..N`` (the set-point the FEEDBACK
answered) and ``follow_err_1..N`` (the joint following error q_ref - q_meas, rad), then the
motion's diagnostics: the posture rows named by the job, with their SI unit: desired ``xd_``,
actual ``x_`` (the controller's X), the controller's error ``err_cmd_`` (X_d - X) and the arm's
``err_meas_`` (from the measured joints, computed by the service: :mod:`..truth`), e.g.
``xd_x_m, ..., x_x_m, ..., err_cmd_x_m, ..., err_cmd_rx_rad, err_meas_x_m, ...``
(:func:`header_names`; angle rows continuous along the run, :mod:`rakcd.core.continuity`),
``k_norm``, ``beta``, ``w``, ``h_norm``, ``det_j``, ``bound``; then
``compute_us``, ``lateness_us``, ``rtt_us``; last ``time_unix_s``, the absolute time (UTC, s
since the Unix epoch, microseconds): the loop's start instant plus ``wall_s``. A missing value
is ``nan``. Telemetry pages (:func:`read_telemetry`) name the posture columns ``xd_1``,
``x_1``, ``err_cmd_1``, ``err_meas_1``... in row order (:func:`canonical_names`); runs recorded
before the named header (no ``time_unix_s``, no ``q_ref``) and before the measured error (their
controller's error is headed ``e_``) read with the same names.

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
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rakcd.core.columns import (ABS_TIME, ERR_CMD, ERR_MEAS, FOLLOW_ERR, POSTURE_KINDS, Q_CMD, Q_MEAS,
                                Q_REF, numbered, posture_names, row_keys)
from rakcd.daemon.service.telemetry.foxglove import LiveRun
from rakcd.daemon.service.telemetry.mcapfile import McapRun
from rakcd.ipc.shm import ROW_HEAD, ROW_TAIL, ROW_WIDTH

log = logging.getLogger("rakcd.telemetry")

INDEX_NAME = "telemetry.idx"
BINARY_NAME = "telemetry.f64"


def columns_for(n_joints: int, diag_names: Sequence[str],
                computed: Sequence[str] = ()) -> tuple[list[str], np.ndarray]:
    """CSV column names of a run (:mod:`rakcd.core.columns`, posture rows by index) and, for
    each, its position in a ring row extended by the service's ``computed`` columns
    (:attr:`..truth.RunTruth.names`: position ROW_WIDTH + i).

    A job run (``diag_names`` given) also has ``q_ref_1..N``: the set-point that the cycle's
    FEEDBACK answered (nan when none matched), which measured mode corrects X with and
    :mod:`rakcd.replay` feeds back; in the ring they follow the diagnostics. The computed
    ``follow_err_*`` follow ``q_ref``, the ``err_meas_*`` the controller's ``err_cmd_*``."""
    h = len(ROW_HEAD)
    n = n_joints
    ref = numbered(Q_REF, n) if diag_names else []
    tail0 = h + 2 * n
    diag0 = tail0 + len(ROW_TAIL)
    ref0 = diag0 + len(diag_names)
    extra = {c: ROW_WIDTH + i for i, c in enumerate(computed)}
    follow = [c for c in computed if c.startswith(FOLLOW_ERR + "_")]
    meas = [c for c in computed if c.startswith(ERR_MEAS + "_")]
    names = (list(ROW_HEAD[1:]) + numbered(Q_CMD, n) + numbered(Q_MEAS, n) + ref + follow)
    order = ([1, 2, 3, 4] + list(range(h, tail0)) + list(range(ref0, ref0 + len(ref)))
             + [extra[c] for c in follow])
    after = max((i for i, c in enumerate(diag_names) if c.startswith(ERR_CMD + "_")), default=-1)
    for i, c in enumerate(diag_names):
        names.append(c)
        order.append(diag0 + i)
        if i == after:
            names += meas
            order += [extra[c] for c in meas]
    names += list(ROW_TAIL)
    order += list(range(tail0, diag0))
    return names, np.asarray(order, dtype=np.intp)


_POSTURE_RE = re.compile(r"(xd|x|err_cmd|err_meas)_(.+)")
_INDEXED_POSTURE_RE = re.compile(r"(xd|x|err_cmd|err_meas)_(\d+)")


def header_names(columns: Sequence[str], row_names: Sequence[str] | None = None,
                 row_units: Sequence[str] | None = None) -> list[str]:
    """The names a run file's header carries: ``xd_<i>``, ``x_<i>``, ``err_cmd_<i>``,
    ``err_meas_<i>`` become ``xd_<row>_<unit>`` (e.g. ``xd_x_m``, ``err_meas_rx_rad``) from the
    job's row names and SI units (:func:`rakcd.core.columns.row_keys`); the other columns keep
    theirs (rows without a name keep ``_<i>``)."""
    keys = row_keys(list(row_names or []), list(row_units or []))
    out = []
    for c in columns:
        m = _INDEXED_POSTURE_RE.fullmatch(c)
        i = int(m.group(2)) - 1 if m else -1
        out.append(posture_names(m.group(1), [keys[i]])[0] if m and 0 <= i < len(keys) else c)
    return out


def canonical_names(header: Sequence[str]) -> list[str]:
    """A run file's header with its posture columns back as ``xd_<i>``, ``x_<i>``,
    ``err_cmd_<i>``, ``err_meas_<i>`` (the names telemetry pages, ``rakc`` and the MCAP channels
    use): the k-th column starting ``xd_`` is ``xd_k``, and so on. Runs recorded before the
    measured error headed the controller's ``e_``: those columns read as ``err_cmd_<i>``."""
    count = dict.fromkeys(POSTURE_KINDS, 0)
    old = not any(c.startswith("err_cmd_") for c in header)
    out = []
    for c in header:
        if old and c.startswith("e_"):
            c = "err_cmd_" + c[2:]
        m = _POSTURE_RE.fullmatch(c)
        if m:
            count[m.group(1)] += 1
            out.append(f"{m.group(1)}_{count[m.group(1)]}")
        else:
            out.append(c)
    return out


class RunFile:
    """One run's telemetry file and its row index; rows arrive as ring rows.

    ``columns`` are the internal names (``xd_1``...; what pages and the MCAP channels use);
    the file's header carries :func:`header_names` and, last, :data:`ABS_TIME`: the run's
    start (``start_unix_ns``: the record's, replaced by the loop's MOVING instant when that
    arrives before the first row, :meth:`loop_started`) plus ``wall_s``."""

    def __init__(self, path: Path, n_joints: int, diag_names: Sequence[str],
                 row_names: Sequence[str] | None = None, row_units: Sequence[str] | None = None,
                 start_unix_ns: int | None = None, computed: Sequence[str] = ()) -> None:
        self.path = Path(path)
        self.columns, self._order = columns_for(n_joints, diag_names, computed)
        self.header = header_names(self.columns, row_names, row_units) + [ABS_TIME]
        self.start_unix_s = (start_unix_ns or 0) / 1e9
        self._fmt = ",".join(["%.10g", "%d"] + ["%.10g"] * (len(self.columns) - 2) + ["%.6f"])
        self.rows = 0
        self.errors = 0
        self.last_error = ""
        self._f: Any = None
        self._bin: Any = None
        self._idx: Any = None
        self._end = 0
        self.mcap: McapRun | None = None  # fed the same rows (the mcap extra), or None
        self.live: LiveRun | None = None  # fed the same rows (the live view), or None

    def ring_index(self, column: str) -> int:
        """The position in a ring row of the file's column ``column`` (an internal name)."""
        return int(self._order[self.columns.index(column)])

    def loop_started(self, since_s: float | None) -> None:
        """The loop's MOVING instant (s since the epoch): the start, if no row is written yet."""
        if since_s and self.rows == 0 and self._f is None:
            self.start_unix_s = float(since_s)

    def _open(self) -> None:
        header = (",".join(self.header) + "\n").encode()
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

    @property
    def mcap_errors(self) -> int:
        """Rows the MCAP beside this file failed to take (0 without one)."""
        return self.mcap.errors if self.mcap is not None else 0

    @property
    def mcap_last_error(self) -> str:
        return self.mcap.last_error if self.mcap is not None else ""

    def append(self, rows: np.ndarray, computed: np.ndarray | None = None) -> None:
        """Append ring rows (already filtered to this run) and the service's ``computed``
        columns of them (shape (k, len(computed)), when the file has some); errors are counted,
        never raised."""
        if not len(rows):
            return
        try:
            if self._f is None:
                self._open()
            full = rows if computed is None or not computed.size else np.hstack([rows, computed])
            vals = full[:, self._order]
            out = np.empty((len(vals), len(self.header)))
            out[:, :-1] = vals
            out[:, -1] = self.start_unix_s + vals[:, 0]
            fmt = self._fmt
            lines = [(fmt % tuple(r) + "\n").encode() for r in out.tolist()]
            ends = self._end + np.cumsum([len(x) for x in lines], dtype=np.int64)
            self._f.write(b"".join(lines))
            self._bin.write(np.ascontiguousarray(out, dtype="<f8").tobytes())
            self._idx.write(ends.astype("<u8").tobytes())
            self._end = int(ends[-1])
            self.rows += len(lines)
            if self.mcap is not None:
                self.mcap.append(vals)
            if self.live is not None:
                self.live.append(vals)
        except (OSError, ValueError, TypeError) as exc:
            self.errors += len(rows)
            text = getattr(exc, "strerror", None) or str(exc)
            if text != self.last_error:
                self.last_error = text
                log.error("telemetry write to %s failed: %s", self.path, exc)

    def close(self, meta: dict[str, Any] | None = None) -> None:
        """Close the files; ``meta`` (the run's final record) ends the MCAP file's events."""
        if self.mcap is not None:
            self.mcap.close(meta)
        if self.live is not None:
            self.live.close(meta)
            self.live = None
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
        columns = canonical_names(header.split(",")) if header else []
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
    columns = canonical_names(complete[0].split(","))
    data = complete[1:]
    return columns, _parse_lines(data[offset:offset + limit]), len(data)
