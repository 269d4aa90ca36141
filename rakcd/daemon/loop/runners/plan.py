"""The loop's runner of a job compiled for it.

The service process parses and checks a job, then compiles it into a
:class:`~rakcd.ipc.messages.JobPlan`: the posture definition (robot model and tasks), the
null-space criterion and the controller parameters (small objects, pickled over the command
channel), and X_d / dX_d sampled on the period grid of the whole run, written to a memfd that
travels with the message (:mod:`rakcd.ipc.samples`). The loop runs
it without parsing anything: :class:`PlanRun` reads 512-cycle blocks of samples with one
``preadv`` into a preallocated buffer (one system call per second of motion, no mapping, so
the loop's locked memory does not grow with the job's length) and steps the adaptive
controller (:class:`rakcd.core.controller.adaptive.AdaptiveController`), exactly as :class:`rakcd.core.motion.runs.JobRun`
does with the same samples, the set-points' acceleration bounded the same way
(:mod:`rakcd.core.motion.shaping`).

While ``rate`` is 1 and the run was never time-scaled, X_d is the sample of the cycle (the
same values ``JobRun`` evaluates, block by block). During a hold/stop/resume ramp, and after
one, the trajectory time is off the grid: X_d and dX_d are then the cubic Hermite interpolant
of the two neighbouring samples and their derivatives (error O(T_c^4) x_d'''' / 384; for the
paper's trajectories below 1e-12 m).
"""

from __future__ import annotations

import math
import os

import numpy as np

from rakcd.core.controller.adaptive import AdaptiveController
from rakcd.core.motion.runs import SteppedRun
from rakcd.ipc.messages import JobPlan
from rakcd.ipc.samples import BLOCK


class PlanRun(SteppedRun):
    """The loop's runner of a :class:`JobPlan` (the interface of :class:`rakcd.core.motion.runs.JobRun`)."""

    def __init__(self, plan: JobPlan, fd: int, measured_filter_s: float = 0.05) -> None:
        self.plan = plan
        self.fd = fd
        self.period = T = plan.period
        self.duration = plan.duration
        self.m = m = plan.m
        self.controller = AdaptiveController(plan.posture, plan.params, plan.theta0,
                                             plan.criterion)
        self._buf = np.zeros((BLOCK + 1, 2 * m))
        self._samples = self._buf              # the block X_d rows come from (_advance's row)
        self._block = -1
        self._rows = 0
        self.xd = np.zeros(m)
        self.xd_dot = np.zeros(m)
        self.t = 0.0
        self.q = np.array(plan.theta0, dtype=float)
        self.qd = np.zeros_like(self.q)
        self.cycles = 0
        self._bound_acceleration(plan.posture.robot, self.q)
        self._t_anchor = 0.0
        self._k = 0
        self._on_grid = True
        self._t_step = 0.0
        self._dev: np.ndarray | None = None
        self._dev_gain = T / (measured_filter_s + T) if measured_filter_s > 0 else 1.0

    @property
    def done(self) -> bool:
        return self.t >= self.duration - 1e-9

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    # ---------------------------------------------------------------- samples

    def _holds(self, k0: int, k1: int) -> bool:
        start = self._block * BLOCK
        return self._block >= 0 and 0 <= k0 - start and k1 - start < self._rows

    def _load(self, b: int) -> None:
        """Read block b (rows b*BLOCK .. b*BLOCK + BLOCK, one row of overlap) into the buffer."""
        want = min(BLOCK + 1, self.plan.n_samples - b * BLOCK)
        view = memoryview(self._buf).cast("B")[:want * 2 * self.m * 8]
        got = os.preadv(self.fd, [view], b * BLOCK * 2 * self.m * 8)
        if got != len(view):
            raise OSError(f"trajectory samples: read {got} of {len(view)} bytes")
        self._block, self._rows = b, want

    def _row(self, k: int) -> int:
        """The buffer's row of sample k (clamped to the last one), reading its block when needed."""
        k = min(max(k, 0), self.plan.n_samples - 1)
        if not self._holds(k, k):
            self._load(k // BLOCK)
        return k - self._block * BLOCK

    def _sample_at(self, t: float) -> None:
        """X_d, dX_d at an off-grid time: cubic Hermite between the neighbouring samples."""
        T, m = self.period, self.m
        k = min(max(int(math.floor(t / T)), 0), self.plan.n_samples - 2)
        s = t / T - k
        if not self._holds(k, k + 1):
            self._load(k // BLOCK)  # holds k + 1 too (one row of overlap)
        start = self._block * BLOCK
        r0, r1 = self._buf[k - start], self._buf[k + 1 - start]
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        d00, d10, d01, d11 = (6 * s2 - 6 * s) / T, 3 * s2 - 4 * s + 1, (6 * s - 6 * s2) / T, 3 * s2 - 2 * s
        p0, m0, p1, m1 = r0[:m], r0[m:], r1[:m], r1[m:]
        self.xd[:] = h00 * p0 + (h10 * T) * m0 + h01 * p1 + (h11 * T) * m1
        self.xd_dot[:] = d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1

    # ---------------------------------------------------------------- one cycle

    def step(self, q_measured: np.ndarray | None = None, rate: float = 1.0,
             q_reference: np.ndarray | None = None) -> np.ndarray:
        """One cycle (see :meth:`rakcd.core.motion.runs.JobRun.step`); returns Theta_i+1 (rad)."""
        if rate == 1.0 and self._on_grid:
            return self._advance(q_measured, q_reference, rate, self._row(self._k))
        self._sample_at(self.t)
        if rate != 1.0:
            self.xd_dot *= rate
        return self._advance(q_measured, q_reference, rate)

    def _left_grid(self) -> None:
        self._on_grid = False
