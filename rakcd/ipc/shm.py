"""Shared memory between the real-time loop and the service process.

One memfd, mapped by both processes, holds three regions:

- the **status block**: a seqlock-protected array of float64 fields (:data:`FIELDS`), the
  arm's joints and the loop's counters, rewritten by the loop every cycle and read by the
  service for ``status``/``watch``. The loop never waits: a reader that sees the sequence odd or
  changed copies again.
- the **histograms** of lateness, compute, cycle time and round trip (the bins of
  :class:`~rakcd.rtsys.sched.Histogram`, int64), written by the loop, summarised by the service.
- the **telemetry ring**: ``RING_ROWS`` fixed-width float64 rows of per-cycle telemetry with a
  write index (loop) and a read index (service). When the ring is full the loop drops the row
  and counts it (``rows_dropped``); it never waits for the service.

Only the loop writes the status block, the histograms and the ring's write index; only the
service writes the ring's read index. Stores are plain (x86-64 keeps store order; the
indices are published after the data they cover).
"""

from __future__ import annotations

import mmap
import os

import numpy as np

from rakcd.core.columns import CYCLE, DIAGNOSTICS, ERR_CMD, LIVE, RATE, TIMING, WALL, XD, T, X
from rakcd.ipc.histogram import Histogram

#: float64 status fields before the joint vectors (names in the order of the block)
FIELDS = (
    "pid", "state", "cause", "phase", "cycles", "last_cycle_ns", "since_wall",
    "servo_status", "link_losses", "frames_sent", "feedback_received", "missed_feedback",
    "bad_frames", "servo_bad_frames", "servo_missed", "over_05", "over_1",
    "deadlines_skipped", "gc_collections", "gc_max_us", "rows_dropped", "stats_since",
    "q_meas_valid", "q_cmd_valid", "run_serial", "run_t", "run_rate", "run_cycles",
    "run_err_max_m", "fault_serial", "loop_exiting", "fb_age_cycles",
    "live_status", "live_mode", "live_scale", "live_seq",
    "run_accel_ratio", "accel_ratio_max", "speed",
)
F = {name: i for i, name in enumerate(FIELDS)}

#: telemetry ring depth: 8192 rows = 16 s of service-process silence at 2 ms
RING_ROWS = 8192
#: row width (float64); the layout is :func:`row_layout`
ROW_WIDTH = 128
#: the leading columns of every ring row (then q_cmd, q_meas, the tail, the motion's columns)
ROW_HEAD = ("run_serial", WALL, CYCLE, T, RATE)
ROW_TAIL = TIMING
HIST_NAMES = ("late", "comp", "cycle", "rtt", "live")  # live: live command -> its set-point
#: the columns a live run's row adds after a job run's diagnostics
#: the status block's live fields (status, mode, scale, seq) when no live run streams; status -1: none
NO_LIVE_FIELDS = (-1.0, 0.0, 0.0, 0.0)
LIVE_COLUMNS = list(LIVE)


def hist_bins() -> int:
    return Histogram.bin_count()


def diag_names(m: int) -> list[str]:
    """The motion columns of a job run's row (m posture rows): X_d, X, the controller's error
    E = X_d - X (``err_cmd``: from the X it computed, the set-points' with commanded feedback),
    then the controller's figures (|K|, beta, w, |H|, det J, the bound)."""
    return [f"{kind}_{i + 1}" for kind in (XD, X, ERR_CMD) for i in range(m)] + list(DIAGNOSTICS)


def live_diag_names(m: int) -> list[str]:
    """The motion columns of a live run's row: a job run's, then :data:`LIVE_COLUMNS`."""
    return diag_names(m) + LIVE_COLUMNS


def motion_capacity(n_joints: int) -> int:
    """How many motion columns (diagnostics) a ring row has room for (a job run's row also
    holds, after them, the N joints of the set-point its FEEDBACK answered)."""
    return ROW_WIDTH - len(ROW_HEAD) - 3 * n_joints - len(ROW_TAIL)


class SharedBlock:
    """The mapped regions over one file descriptor (create with :meth:`create`)."""
    def __init__(self, fd: int, n_joints: int) -> None:
        self.fd = fd
        self.n = n_joints
        nb = hist_bins()
        nf = len(FIELDS) + 2 * n_joints
        # layout in bytes: [seq u64][fields f64 * nf] [hist 4 x (count,max,total) f64]
        # [hist bins 4 x nb i64] [ring write u64, read u64] [ring rows]
        self._o_fields = 8
        self._o_hmeta = self._o_fields + 8 * nf
        self._o_hbins = self._o_hmeta + 8 * 3 * len(HIST_NAMES)
        self._o_ring_idx = self._o_hbins + 8 * nb * len(HIST_NAMES)
        self._o_ring = self._o_ring_idx + 16
        self.size = self._o_ring + 8 * RING_ROWS * ROW_WIDTH
        if os.fstat(fd).st_size < self.size:
            os.ftruncate(fd, self.size)
        self.mm = mmap.mmap(fd, self.size, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
        buf = self.mm
        self.seq = np.frombuffer(buf, np.uint64, 1, 0)
        self.fields = np.frombuffer(buf, np.float64, nf, self._o_fields)
        self.hmeta = np.frombuffer(buf, np.float64, 3 * len(HIST_NAMES),
                                   self._o_hmeta).reshape(len(HIST_NAMES), 3)
        self.hbins = np.frombuffer(buf, np.int64, nb * len(HIST_NAMES),
                                   self._o_hbins).reshape(len(HIST_NAMES), nb)
        self.ring_idx = np.frombuffer(buf, np.uint64, 2, self._o_ring_idx)
        self.ring = np.frombuffer(buf, np.float64, RING_ROWS * ROW_WIDTH,
                                  self._o_ring).reshape(RING_ROWS, ROW_WIDTH)
        self.q_meas = self.fields[len(FIELDS):len(FIELDS) + n_joints]
        self.q_cmd = self.fields[len(FIELDS) + n_joints:]

    @classmethod
    def create(cls, n_joints: int) -> "SharedBlock":
        fd = os.memfd_create("rakcd-shm", 0)  # not CLOEXEC: the loop inherits it
        return cls(fd, n_joints)

    def prefault(self) -> None:
        """Touch every page now (before the loop runs), so no cycle takes a first-touch fault."""
        self.ring[:, 0] = 0.0
        self.hbins[:] = 0

    # ---------------------------------------------------------------- loop side (writer)

    def begin(self) -> None:
        self.seq[0] += 1  # odd: being written

    def end(self) -> None:
        self.seq[0] += 1  # even: consistent

    def ring_push(self) -> np.ndarray | None:
        """The row to fill next, or None when the ring is full (the caller counts a drop).

        Call :meth:`ring_commit` once the row is filled."""
        w = int(self.ring_idx[0])
        if w - int(self.ring_idx[1]) >= RING_ROWS:
            return None
        return self.ring[w % RING_ROWS]

    def ring_commit(self) -> None:
        self.ring_idx[0] += 1

    # ---------------------------------------------------------------- service side (reader)

    def snapshot(self, tries: int = 100) -> np.ndarray:
        """A consistent copy of the status fields (retried while the loop writes)."""
        for _ in range(tries):
            s1 = int(self.seq[0])
            if s1 & 1:
                continue
            out = self.fields.copy()
            if int(self.seq[0]) == s1:
                return out
        return self.fields.copy()  # the loop died mid-write: the last values are all there is

    def ring_take(self, most: int = RING_ROWS) -> np.ndarray:
        """Copy the rows written since the last call (oldest first) and release them."""
        r = int(self.ring_idx[1])
        w = int(self.ring_idx[0])
        k = min(w - r, most)
        if k <= 0:
            return self.ring[:0].copy()
        i0 = r % RING_ROWS
        first = min(k, RING_ROWS - i0)
        rows = self.ring[i0:i0 + first].copy()
        if first < k:
            rows = np.concatenate([rows, self.ring[:k - first]])
        self.ring_idx[1] = r + k
        return rows

    def close(self) -> None:
        for name in ("seq", "fields", "hmeta", "hbins", "ring_idx", "ring", "q_meas", "q_cmd"):
            setattr(self, name, None)
        try:
            self.mm.close()
        except BufferError:  # a view still exported somewhere: leave the mapping to exit
            pass
