"""Motions the daemon streams, one step per period: joint moves and job runs.

Pure and deterministic: given the same inputs they produce the same set-points, bit for bit.
``rate`` in [0, 1] time-scales a motion (0 = paused); the daemon ramps it for hold and stop.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from rakcd.core.controller.adaptive import AdaptiveController
from rakcd.core.motion.shaping import AccelLimiter
from rakcd.core.motion.trajectory import cycloid
from rakcd.errors import RakcdError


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

    def step(self, q_measured: np.ndarray | None = None, rate: float = 1.0,
             q_reference: np.ndarray | None = None) -> np.ndarray:
        """Advance one period (scaled by ``rate``) and return the joint set-point (rad).

        A joint move is open loop: the measured joints are not used (the daemon watches the following error).
        """
        self.t = min(self.duration, self.t + rate * self.period)
        g, dg = cycloid(self.t, self.duration)
        self.q = self.q_from + self._delta * g
        self.qd = self._delta * dg * rate
        return self.q

    def row(self) -> dict:
        return {"t": self.t}


class RunError(RakcdError, ValueError):
    """A job cannot be run from the given joints (wrong joint count, period mismatch...)."""


class SteppedRun:
    """What every run of the adaptive controller does each cycle, whatever gives it X_d:
    measured-mode correction, the controller step and the trajectory-time bookkeeping, and the
    diagnostics row. Subclasses set ``controller``, ``xd``, ``xd_dot``, ``q``, ``period`` and the
    grid state (``_t_anchor``, ``_k``) and the acceleration bound (:meth:`_bound_acceleration`),
    write this cycle's X_d and dX_d into ``xd``, ``xd_dot`` in place (the compiled cycle is bound
    to those arrays) and call :meth:`_advance`."""

    shaper: AccelLimiter | None = None
    controller: AdaptiveController
    _dev: np.ndarray | None = None
    _cycle: Any = None          # the compiled cycle bound to this run (:meth:`_bind`)
    _bound_to: Any = None       # the controller it is bound to
    _unbound = False            # this run steps in Python
    _samples: np.ndarray | None = None   # rows of X_d, dX_d that ``_advance(row=...)`` takes

    def _bound_acceleration(self, robot: Any, q0: np.ndarray) -> None:
        """Bound every set-point's acceleration by the joints' limits and keep each joint on its
        braking curve toward its position limits (:mod:`rakcd.core.motion.shaping`), on the
        controller's path (compiled or numpy)."""
        self.shaper = AccelLimiter(robot.qdd_max, self.period, q0, q_min=robot.q_min, q_max=robot.q_max,
                                   compiled=self.controller.compiled)

    def _measured(self, q_measured: np.ndarray | None, q_reference: np.ndarray | None) -> np.ndarray | None:
        """Theta_i + D, D the low-passed deviation measured - reference (see JobRun.step)."""
        if q_measured is None or q_reference is None:
            return q_measured
        dev = np.asarray(q_measured, dtype=float) - np.asarray(q_reference, dtype=float)
        if self._dev is None:
            self._dev = dev.copy()
        else:
            self._dev += self._dev_gain * (dev - self._dev)
        return self.q + self._dev

    def grid_times(self, count: int) -> np.ndarray:
        """The next ``count`` times (s) of the period grid X_d is taken from while the rate is 1:
        t_anchor + (k + j) T_c, j = 0 .. count - 1."""
        return self._t_anchor + (self._k + np.arange(count)) * self.period

    def _left_grid(self) -> None:
        """The trajectory time left the period grid (a ramp): evaluate off-grid from now on."""

    def _advance(self, q_measured: np.ndarray | None, q_reference: np.ndarray | None,
                 rate: float, row: int = -1) -> np.ndarray:
        """One controller step on this cycle's X_d (measured mode from ``q_measured``,
        ``q_reference``: :meth:`_measured`); returns Theta_i+1 and advances the time. X_d, dX_d
        are ``xd``, ``xd_dot``, or (``row`` >= 0) that row of ``_samples`` (X_d then dX_d). On the
        compiled path the whole step is one call of the cycle bound to this run (:meth:`_bind`)."""
        self._t_step = self.t
        ctl = self.controller
        if self._cycle is None and not self._unbound:
            self._bind()
        if self._cycle is None or self._bound_to is not ctl:
            if row >= 0:
                m = len(self.xd)
                self.xd[:] = self._samples[row, :m]
                self.xd_dot[:] = self._samples[row, m:]
            row = -1
        if self._cycle is not None and self._bound_to is ctl:
            updated = ctl.begin_cycle()
            if q_measured is not None:
                q_measured = np.ascontiguousarray(q_measured, dtype=float)
                if q_reference is not None:
                    q_reference = np.ascontiguousarray(q_reference, dtype=float)
            k_norm, limited, ratio = self._cycle.step(q_measured, q_reference, ctl.i == 0 or not ctl.adapt,
                                                      ctl.p.gamma * rate, row)
            ctl.end_bound_cycle(k_norm, updated)
            if q_measured is not None and q_reference is not None:
                self._dev = self._dev_bound     # the filter's state, where the kernel keeps it
            if self.shaper is not None:
                self.shaper.limited += limited
                self.shaper.ratio = ratio
            q_next = ctl.theta.copy()
            self.qd = self._qd_bound
        else:
            q_measured = self._measured(q_measured, q_reference)
            q_next = ctl.step(self.xd, self.xd_dot, q_measured, null_scale=rate).copy()
            limited = self.shaper is not None and self.shaper.apply(q_next, self.q)
            if limited:
                ctl.theta[:] = q_next              # Theta_i+1 is what the arm is told
                self.qd = (q_next - self.q) / self.period
            else:
                self.qd = ctl.omega.copy()
        ctl.adapt = not limited                # K_I held while E carries the limit's deficit
        self.q = q_next
        self.cycles += 1
        if rate == 1.0:
            self._k += 1
            self.t = self._t_anchor + self._k * self.period
        else:
            self.t += rate * self.period
            self._t_anchor, self._k = self.t, 0
            self._left_grid()
        return q_next

    def _bind(self) -> None:
        """Bind the compiled cycle to this run's arrays (its controller's, X_d and dX_d, the
        deviation filter's, the shaper's) on the compiled path, before the first step; a run on
        the numpy path, or whose controller is another law, steps in Python."""
        ctl = self.controller
        if not (isinstance(ctl, AdaptiveController) and ctl.compiled and self._dev is None
                and (self.shaper is None or self.shaper.compiled)):
            self._unbound = True
            return
        self._dev_bound = np.zeros(len(self.q))
        self._qd_bound = np.zeros(len(self.q))
        self._cycle = ctl.bind_cycle(self.xd, self.xd_dot, self._dev_bound, self._dev_gain, self._qd_bound,
                                     self.shaper, self._samples)
        self._bound_to = ctl

    def write_diag(self, out: np.ndarray) -> int:
        """This cycle's diagnostics into ``out``, a telemetry ring row's motion columns (SI):
        X_d, X, E (m rows each), then ||K||, beta, w, ||H||, det J and the bound q/k; returns how
        many columns it wrote (3 m + 6). The columns' names: :func:`rakcd.ipc.shm.diag_names`."""
        d = self.controller.diag
        m = len(self.xd)
        out[:m] = self.xd
        out[m:2 * m] = d.x
        out[2 * m:3 * m] = d.e
        out[3 * m:3 * m + 6] = (d.k_norm, d.beta, d.w, d.h_norm, d.det_j, d.bound)
        return 3 * m + 6

    def row(self) -> dict:
        """Diagnostics of the last cycle (SI): xd, x, e, k_norm, beta, w, h_norm, det_j, bound."""
        d = self.controller.diag
        return {"t": self._t_step, "xd": self.xd.tolist(), "x": d.x.tolist(), "e": d.e.tolist(),
                "k_norm": d.k_norm, "beta": d.beta, "w": d.w, "h_norm": d.h_norm, "det_j": d.det_j, "bound": d.bound}


class JobRun(SteppedRun):
    """A job stepped once per period: trajectory time, X_d, and the adaptive controller.

    ``theta0``: the arm's model joints (rad) at start; X_d is relative to X(theta0) unless absolute.
    While ``rate`` is 1, X_d is taken from blocks evaluated on the period grid (t = t_anchor + k T_c,
    t_anchor = 0 unless the run was time-scaled); during a hold/stop/resume ramp it is evaluated
    at the scaled time, cycle by cycle. ``shape``: bound each set-point's acceleration by the
    robot's ``qdd_max`` (:mod:`rakcd.core.motion.shaping`; False: the paper's law as written).
    """

    BLOCK = 512

    def __init__(self, job, theta0: np.ndarray | None = None, period: float | None = None,
                 diagnostics: str | None = None, measured_filter_s: float = 0.05,
                 backend: str | None = None, shape: bool = True) -> None:
        params = job.params
        if period is not None and abs(period - params.period) > 1e-9:
            raise RunError(f"job {job.name!r} is written for a {params.period * 1e3:g} ms period, the loop runs at {period * 1e3:g} ms")
        if diagnostics is not None:
            params = replace(params, diagnostics=diagnostics)
        if backend is not None:          # the loop's backend (the daemon's trial run)
            params = replace(params, backend=backend)
        theta0 = job.theta0 if theta0 is None else np.asarray(theta0, dtype=float)
        if theta0 is None:
            raise RunError(f"job {job.name!r} has no start_deg: give the start joints")
        if theta0.shape != (job.robot.n,):
            raise RunError(f"job {job.name!r} drives {job.robot.n} joints, got {theta0.shape[0]} start joints")
        self.job = job
        self.period = params.period
        self.duration = job.duration
        self.posture = job.posture()
        self.controller = AdaptiveController(self.posture, params, theta0, job.make_criterion())
        self.trajectory = job.make_trajectory()
        self.x0 = self.controller.x0.copy()
        self.trajectory.bind(self.x0)
        m = self.posture.m
        self.xd = np.zeros(m)
        self.xd_dot = np.zeros(m)
        self.t = 0.0
        self.q = theta0.copy()
        self.qd = np.zeros_like(self.q)
        self.cycles = 0
        if shape:
            self._bound_acceleration(job.robot, theta0)
        # measured mode: low-passed deviation of the arm from the set-points (see step)
        self._dev = None
        self._dev_gain = self.period / (measured_filter_s + self.period) if measured_filter_s > 0 else 1.0
        # X_d on the period grid, evaluated in blocks while the run is never time-scaled
        # While rate is 1 the trajectory time is t_anchor + k T_c, k counting from the last time-scaled
        # step (0 for a run never scaled): X_d comes from blocks of evaluate_many on that grid.
        self._t_anchor = 0.0
        self._k = 0
        self._block_start = None
        self._block_xd = self._block_xdd = None
        self._t_step = 0.0

    @property
    def done(self) -> bool:
        return self.t >= self.duration - 1e-9

    def step(self, q_measured: np.ndarray | None = None, rate: float = 1.0,
             q_reference: np.ndarray | None = None) -> np.ndarray:
        """One cycle: X_d at the trajectory time, one controller step; returns the next joint set-point (rad).

        Measured mode: ``q_measured`` are the servo's measured joints. They arrive a cycle or two
        late, and X computed from late joints destabilises the loop (docs/PAPER_NOTES.md: a one-cycle lag doubles
        the errors and makes T_J = never diverge). Give ``q_reference``, the set-point that
        measurement answers, and X is computed from Theta_i + D, D the measured deviation
        q_measured - q_reference low-passed with time constant ``measured_filter_s``: this cycle's
        joints corrected by the arm's quasi-static deviation (a stuck joint, an offset), without
        the transport delay and without the servo's own dynamic lag, which the adaptive gain
        would otherwise amplify into a divergence.
        """
        if rate == 1.0:
            k = self._k
            if self._block_start is None or not self._block_start <= k < self._block_start + self.BLOCK:
                self._block_start = k
                ts = self.grid_times(self.BLOCK)
                xd, xdd = self.trajectory.evaluate_many(ts)
                self._block_xd, self._block_xdd = np.ascontiguousarray(xd), np.ascontiguousarray(xdd)
            j = k - self._block_start
            self.xd[:] = self._block_xd[j]
            self.xd_dot[:] = self._block_xdd[j]
        else:                                  # a hold / stop / resume ramp
            self.trajectory.evaluate(self.t, self.xd, self.xd_dot)
            self.xd_dot *= rate
        return self._advance(q_measured, q_reference, rate)

    def _left_grid(self) -> None:
        self._block_start = None
