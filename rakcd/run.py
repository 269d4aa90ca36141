"""Motions the daemon streams, one step per period: joint moves and job runs.

Pure and deterministic: given the same inputs they produce the same set-points, bit for bit.
``rate`` in [0, 1] time-scales a motion (0 = paused); the daemon ramps it for hold and stop.
"""

from __future__ import annotations

import math

import numpy as np

from .trajectory import cycloid


class JointMove:
    """Cycloidal joint-space move from ``q_from`` to ``q_to`` (rad) in ``duration`` (s), eq 41 per joint."""

    def __init__(self, q_from: np.ndarray, q_to: np.ndarray, duration: float, period: float = 0.002) -> None:
        if not (duration > 0 and math.isfinite(duration)):
            raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
        if not (period > 0):
            raise ValueError(f"period must be positive, got {period!r}")
        self.q_from = np.array(q_from, dtype=float)
        self.q_to = np.array(q_to, dtype=float)
        if self.q_from.shape != self.q_to.shape:
            raise ValueError(f"joint counts differ: {self.q_from.shape[0]} vs {self.q_to.shape[0]}")
        if not (np.all(np.isfinite(self.q_from)) and np.all(np.isfinite(self.q_to))):
            raise ValueError("joint targets must be finite numbers")
        self.duration = float(duration)
        self.period = float(period)
        self.t = 0.0
        self.q = self.q_from.copy()
        self.qd = np.zeros_like(self.q)
        self._delta = self.q_to - self.q_from

    @staticmethod
    def peak_speed(q_from: np.ndarray, q_to: np.ndarray, duration: float) -> np.ndarray:
        """Peak joint speeds (rad/s) of the cycloidal move: 2 |dq| / duration."""
        return 2.0 * np.abs(np.asarray(q_to, float) - np.asarray(q_from, float)) / duration

    @property
    def done(self) -> bool:
        return self.t >= self.duration - 1e-12

    def step(self, q_measured: np.ndarray | None = None, rate: float = 1.0) -> np.ndarray:
        """Advance one period (scaled by ``rate``) and return the joint set-point (rad)."""
        self.t = min(self.duration, self.t + rate * self.period)
        g, dg = cycloid(self.t, self.duration)
        self.q = self.q_from + self._delta * g
        self.qd = self._delta * dg * rate
        return self.q

    def row(self) -> dict:
        return {"t": self.t}
