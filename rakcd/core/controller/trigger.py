"""Event-triggered pseudoinverse update: recompute J-hat, G-hat when they have drifted.

The paper recomputes G-hat every fixed T_J (eqs 37-39); between updates the mismatch
H = I - J G-hat (eq 10) grows as the arm moves, and the proof bounds the error by q/k with
q = ||H|| ||dX_d|| + ... (eqs 20, 30): what drives the error is the task velocity the stale
inverse gets wrong. That is measurable each cycle for O(m n) flops, without a new Jacobian:

    r_i = (X_i - X_i-1) - J-hat (q_i - q_i-1)          (X from the joints q; J-hat the one in use)

is, to first order, (J(q) - J-hat) dq — the part of the last cycle's task motion that J-hat did
not predict. :func:`mismatch_rate` returns its size as a rate, max_k |r_k| / (T_c s_k), with s_k
the row's threshold (m/s for length rows, rad/s for angle rows): 1.0 means the threshold is
reached. :func:`update_due` turns it into the decision, with T_J as a ceiling and a minimum
spacing. The controller evaluates the estimate at the end of a cycle and decides at the start
of the next one, the same on both backends; the new G-hat is used from the cycle it is computed
in (no eq 39 delay: the update takes microseconds, not a T_J).

Pure functions. :func:`mismatch_rate` is the definition; :func:`mismatch_rate_numpy` the numpy
backend's form of it; :func:`observe` the same loop between two snapshots; ``observe`` of
:mod:`rakcd.compiled._kernels` is the same loop in C (the compiled backend's).
"""

from __future__ import annotations

import numpy as np


def mismatch_rate(dx: np.ndarray, j_hat: np.ndarray, dq: np.ndarray, inv_scale: np.ndarray) -> float:
    """max_k |dx_k - (J-hat dq)_k| * inv_scale_k: the unpredicted task motion of one cycle, in thresholds.

    Args:
        dx: X_i - X_i-1 (SI, m and rad rows), shape (m,).
        j_hat: the Jacobian the inverse in use was computed from, shape (m, n).
        dq: q_i - q_i-1 (rad), the joints X_i and X_i-1 were computed from, shape (n,).
        inv_scale: 1 / (T_c * threshold_k) per row (s/m, s/rad), shape (m,).
    Returns:
        the largest row's unpredicted rate as a multiple of its threshold (dimensionless).
    """
    worst = 0.0
    m, n = j_hat.shape
    for r in range(m):
        s = dx[r]
        for j in range(n):
            s -= j_hat[r, j] * dq[j]
        v = abs(s) * inv_scale[r]
        if v > worst:
            worst = v
    return worst


def mismatch_rate_numpy(dx: np.ndarray, j_hat: np.ndarray, dq: np.ndarray, inv_scale: np.ndarray) -> float:
    """:func:`mismatch_rate` in five numpy calls (the numpy backend's form; the loop is the C kernel's)."""
    return float(np.max(np.abs(dx - j_hat @ dq) * inv_scale))


def observe(x: np.ndarray, x_prev: np.ndarray, q: np.ndarray, q_prev: np.ndarray, j_hat: np.ndarray,
            inv_scale: np.ndarray) -> float:
    """:func:`mismatch_rate` of the cycle from (x_prev, q_prev) to (x, q), then x_prev, q_prev <- x, q.

    The compiled backend calls the same loop in C once per cycle (``observe`` of :mod:`rakcd.compiled._kernels`).
    """
    worst = 0.0
    m, n = j_hat.shape
    for r in range(m):
        s = x[r] - x_prev[r]
        for j in range(n):
            s -= j_hat[r, j] * (q[j] - q_prev[j])
        v = abs(s) * inv_scale[r]
        if v > worst:
            worst = v
    for r in range(m):
        x_prev[r] = x[r]
    for j in range(n):
        q_prev[j] = q[j]
    return worst


def update_due(cycles_since: int, estimate: float, min_cycles: int, max_cycles: int | None) -> bool:
    """True when the pseudoinverse should be recomputed this cycle.

    Args:
        cycles_since: cycles since the last update (>= 1).
        estimate: the last cycle's :func:`mismatch_rate` (1.0 = at the threshold).
        min_cycles: least spacing of two updates (cycles, >= 1).
        max_cycles: the ceiling T_J / T_c (cycles), or None for no ceiling.
    """
    if max_cycles is not None and cycles_since >= max_cycles:
        return True
    return cycles_since >= min_cycles and estimate >= 1.0


def row_inv_scale(row_units: list[str], period: float, threshold_m_s: float, threshold_rad_s: float) -> np.ndarray:
    """1 / (T_c * threshold) per posture row, for :func:`mismatch_rate` (rows in "m" or "rad")."""
    thr = np.array([threshold_m_s if u == "m" else threshold_rad_s for u in row_units], dtype=float)
    return 1.0 / (period * thr)
