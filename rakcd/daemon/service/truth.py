"""The arm's truth beside the controller's intent, computed from the telemetry rows the service drains.

The loop's controller writes, per cycle, X_d, X and its error E = X_d - X (``err_cmd``): with the
default commanded feedback X is f(set-point), so that error is what the controller asked for, not
where the arm went. Here, in the service process and off the real-time loop, every drained row of
a job or live run also gets

- ``err_meas``: each posture row's error from the **measured** joints, E(X_d, f(q_meas)) (the
  task's own error: the difference, log(R_d R^T) for a rotation vector), SI;
- ``follow_err``: the joint following error q_ref - q_meas (rad), the set-point the cycle's
  FEEDBACK answered minus the joints it reported (NaN when none matched);

and the angle rows of X_d and X are made continuous along the run (:mod:`rakcd.core.continuity`:
X_d unwrapped in time, X and f(q_meas) on X_d's branch). The ring row layout is
:mod:`rakcd.ipc.shm`'s; the run's largest errors so far are kept for ``status``, the metrics and
the run record (:class:`RunTruth`).
"""

from __future__ import annotations

import math

import numpy as np

from rakcd.core.columns import ERR_MEAS, FOLLOW_ERR, numbered
from rakcd.core.continuity import ContinuousRows
from rakcd.core.posture import Posture
from rakcd.ipc.shm import ROW_HEAD, ROW_TAIL


def measured_error(posture: Posture, xd: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """E(X_d, f(q_meas)) per row (SI, shape (k, m)) for desired rows ``xd`` (k, m) and measured
    joints ``q_meas`` (rad, (k, >= n)); NaN where a joint is NaN."""
    return posture.errors(xd, posture.values(q_meas))


def following_error(q_ref: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """q_ref - q_meas (rad, shape (k, N)): the set-point each FEEDBACK answered minus the joints
    it reported."""
    return np.asarray(q_ref, dtype=float) - np.asarray(q_meas, dtype=float)


def _max_abs(a: np.ndarray) -> float | None:
    """max |a| over the finite values, or None."""
    a = np.abs(a[np.isfinite(a)])
    return float(a.max()) if a.size else None


def _last_max_abs(a: np.ndarray) -> float | None:
    """max |a| of the last row with a finite value, or None."""
    for row in a[::-1]:
        v = _max_abs(row)
        if v is not None:
            return v
    return None


class ErrorSummary:
    """The latest and largest |error| of one kind (``err_cmd`` or ``err_meas``): over the length
    rows (m) and over the angle rows (rad)."""

    def __init__(self, units: list[str]) -> None:
        self._pos = [i for i, u in enumerate(units) if u == "m"]
        self._ang = [i for i, u in enumerate(units) if u == "rad"]
        self.has_length_rows = bool(self._pos)
        self.pos_now_m: float | None = None
        self.pos_max_m: float | None = None
        self.ang_now_rad: float | None = None
        self.ang_max_rad: float | None = None

    def add(self, e: np.ndarray) -> None:
        """A block of error rows (SI, shape (k, m))."""
        if self._pos:
            self.pos_now_m = _last_max_abs(e[:, self._pos]) if len(e) else self.pos_now_m
            self.pos_max_m = _larger(self.pos_max_m, _max_abs(e[:, self._pos]))
        if self._ang:
            self.ang_now_rad = _last_max_abs(e[:, self._ang]) if len(e) else self.ang_now_rad
            self.ang_max_rad = _larger(self.ang_max_rad, _max_abs(e[:, self._ang]))


def _larger(a: float | None, b: float | None) -> float | None:
    return b if a is None else a if b is None else max(a, b)


def _mm(v: float | None) -> float | None:
    """m -> mm rounded for the user, or None."""
    return None if v is None or v != v else round(v * 1000.0, 4)


def _deg(v: float | None) -> float | None:
    """rad -> deg rounded for the user, or None."""
    return None if v is None or v != v else round(math.degrees(v), 4)


class RunTruth:
    """One run's measured truth: the columns it adds to the run's rows (:attr:`names`), its
    branch state and its error summaries. ``n_joints``: the servo's joints (the ring row's q
    vectors); ``n_diag``: the run's motion columns in the ring row (:func:`rakcd.ipc.shm.diag_names`)."""

    def __init__(self, posture: Posture, n_joints: int, n_diag: int) -> None:
        m, n, h = posture.m, n_joints, len(ROW_HEAD)
        self.posture = posture
        self.m, self.n = m, n
        self._cmd = slice(h, h + n)
        self._meas = slice(h + n, h + 2 * n)
        d0 = h + 2 * n + len(ROW_TAIL)
        self._xd = slice(d0, d0 + m)
        self._x = slice(d0 + m, d0 + 2 * m)
        self._e = slice(d0 + 2 * m, d0 + 3 * m)
        self._ref = slice(d0 + n_diag, d0 + n_diag + n)
        #: the computed columns, in the order :meth:`block` returns them (internal names)
        self.names = numbered(ERR_MEAS, m) + numbered(FOLLOW_ERR, n)
        self.branches = ContinuousRows(posture)
        self.err_cmd = ErrorSummary(list(posture.row_units))
        self.err_meas = ErrorSummary(list(posture.row_units))
        self.follow_now_rad: list[float | None] = [None] * n
        self.follow_max_rad: list[float | None] = [None] * n

    def block(self, rows: np.ndarray) -> np.ndarray:
        """Ring rows of this run (shape (k, ROW_WIDTH), oldest first; their X_d and X columns are
        put on continuous branches in place) -> the computed columns (shape (k, m + N))."""
        if not len(rows):
            return np.empty((0, len(self.names)))
        xd = self.branches.desired(rows[:, self._xd])
        rows[:, self._xd] = xd
        rows[:, self._x] = self.branches.actual(rows[:, self._x], xd)
        q_meas = rows[:, self._meas]
        x_meas = self.branches.actual(self.posture.values(q_meas), xd)
        e_meas = self.posture.errors(xd, x_meas)
        follow = following_error(rows[:, self._ref], q_meas)
        self.err_cmd.add(rows[:, self._e])
        self.err_meas.add(e_meas)
        for j in range(self.n):
            col = follow[:, j]
            now = _last_max_abs(col[:, None])
            if now is not None:
                self.follow_now_rad[j] = now
            self.follow_max_rad[j] = _larger(self.follow_max_rad[j], _max_abs(col))
        return np.hstack([e_meas, follow])

    def status(self, err_cmd_max_m: float | None = None) -> dict[str, object]:
        """The run's errors for ``status`` (mm, deg): latest drained row and largest so far;
        ``err_cmd_max_m``: the loop's own largest controller error (every cycle, m), if known."""
        c, me = self.err_cmd, self.err_meas
        return {
            "err_cmd_mm": _mm(c.pos_now_m),
            "err_cmd_mm_max": _mm(_larger(c.pos_max_m, err_cmd_max_m) if c.has_length_rows else None),
            "err_meas_mm": _mm(me.pos_now_m), "err_meas_mm_max": _mm(me.pos_max_m),
            "err_cmd_deg": _deg(c.ang_now_rad), "err_cmd_deg_max": _deg(c.ang_max_rad),
            "err_meas_deg": _deg(me.ang_now_rad), "err_meas_deg_max": _deg(me.ang_max_rad),
            "follow_err_deg": [_deg(v) for v in self.follow_now_rad],
            "follow_err_deg_max": [_deg(v) for v in self.follow_max_rad]}

    def record(self, err_cmd_mm_max: float | None = None) -> dict[str, object]:
        """The run record's maxima (mm, deg); ``err_cmd_mm_max``: the loop's (mm), if reported."""
        c, me = self.err_cmd, self.err_meas
        cmd_m = _larger(c.pos_max_m, None if err_cmd_mm_max is None else err_cmd_mm_max / 1000.0)
        return {"err_cmd_mm_max": _mm(cmd_m) if c.has_length_rows else None,
                "err_meas_mm_max": _mm(me.pos_max_m),
                "err_cmd_deg_max": _deg(c.ang_max_rad), "err_meas_deg_max": _deg(me.ang_max_rad),
                "follow_err_deg_max": [_deg(v) for v in self.follow_max_rad]}
