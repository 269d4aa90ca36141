"""Getting the arm to a job's start: how far the job's first target is from where the arm is, the
joints to go to, and a joint move's duration within half the joints' limits.

A job's trajectory starts at the posture the arm has (every segment relative, the default) or at
values the job gives absolutely (``samples`` with ``absolute: true``, ``start_deg``). When the
first target is far from the arm, the controller's first cycles see the whole distance as
tracking error; the upload check refuses such a job saying so (:func:`start_offset`), and
``start`` with ``approach`` first moves the arm there by a joint move (:func:`approach_joints`,
:func:`approach_duration`). Pure: numpy only, SI units (m, rad, s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rakcd.core.motion.trajectory import Trajectory
from rakcd.core.posture import Posture

#: a joint target closer than this (rad) to the arm needs no approach
AT_START_RAD = math.radians(0.05)
#: the share of each joint's speed and acceleration limit an approach uses
APPROACH_SHARE = 0.5
#: the shortest approach (s)
MIN_APPROACH_S = 1.0


@dataclass(frozen=True)
class StartOffset:
    """The job's first target against the arm's posture: the worst row (by its limit)."""

    row: str
    error: float      # SI (m or rad)
    limit: float      # SI, the job's tracking-error limit for the row's unit
    unit: str         # "m" or "rad"

    def text(self, where: str = "where the arm is") -> str:
        """'its first target rz is 11.2 deg from where the arm is (limit 5 deg)'."""
        f, u = (1e3, "mm") if self.unit == "m" else (180.0 / math.pi, "deg")
        return (f"its first target {self.row} is {self.error * f:.1f} {u} from {where} "
                f"(limit {self.limit * f:g} {u})")


def first_target(trajectory: Trajectory, x0: np.ndarray) -> np.ndarray:
    """X_d(0) (SI) of ``trajectory`` bound to the arm's posture ``x0``."""
    trajectory.bind(x0)
    xd, _ = trajectory.evaluate_many(np.array([0.0]))
    return xd[0]


def start_offset(posture: Posture, trajectory: Trajectory, theta: np.ndarray, units: list[str],
                 names: list[str], max_error_m: float, max_error_rad: float) -> StartOffset | None:
    """The row whose first target is beyond the job's tracking-error limit from the posture at
    joints ``theta``, the worst by its limit; None when every row starts within it."""
    x0 = posture.x(theta)
    e = np.abs(posture.error(first_target(trajectory, x0), x0))
    limits = np.array([max_error_m if u == "m" else max_error_rad for u in units])
    over = e / limits
    r = int(np.argmax(over))
    if over[r] <= 1.0:
        return None
    return StartOffset(row=names[r], error=float(e[r]), limit=float(limits[r]), unit=units[r])


def approach_joints(posture: Posture, xd0: np.ndarray, theta: np.ndarray, q_min: np.ndarray,
                    q_max: np.ndarray, iterations: int = 200, tol: float = 1e-7) -> np.ndarray | None:
    """Joints where the posture is ``xd0`` (SI), from ``theta`` by damped least squares
    (Levenberg-Marquardt on E = X_d - X, each step within the joint limits); None when it does
    not converge within ``iterations`` (a target out of reach)."""
    q = np.clip(np.asarray(theta, dtype=float), q_min, q_max)
    lam = 1e-3
    err = posture.error(xd0, posture.x(q))
    for _ in range(iterations):
        if float(np.max(np.abs(err))) < tol:
            return q
        jac = posture.jac(q)
        step = jac.T @ np.linalg.solve(jac @ jac.T + lam * np.eye(len(err)), err)
        q_new = np.clip(q + step, q_min, q_max)
        err_new = posture.error(xd0, posture.x(q_new))
        if np.linalg.norm(err_new) < np.linalg.norm(err):
            q, err, lam = q_new, err_new, max(lam * 0.3, 1e-9)
        else:
            lam *= 10.0
    return q if float(np.max(np.abs(err))) < tol else None


def approach_duration(q_from: np.ndarray, q_to: np.ndarray, qd_max: np.ndarray,
                      qdd_max: np.ndarray | None = None) -> float:
    """A cycloidal joint move's duration (s) that keeps every joint within APPROACH_SHARE of its
    speed limit (peak 2 |dq| / T) and acceleration limit (peak 2 pi |dq| / T^2); at least
    MIN_APPROACH_S, rounded up to 0.1 s."""
    dq = np.abs(np.asarray(q_to, float) - np.asarray(q_from, float))
    t = float(np.max(2.0 * dq / (APPROACH_SHARE * np.asarray(qd_max, float))))
    if qdd_max is not None:
        a = np.asarray(qdd_max, float)
        fin = np.isfinite(a) & (a > 0)
        if fin.any():
            t = max(t, float(np.max(np.sqrt(2.0 * math.pi * dq[fin] / (APPROACH_SHARE * a[fin])))))
    return math.ceil(max(t, MIN_APPROACH_S) * 10.0) / 10.0
