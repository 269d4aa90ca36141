"""The robust adaptive kinematic controller of Tarokh & Zuck (eqs 7, 10-14, 30-39).

One call of :meth:`AdaptiveController.step` is one control cycle i (explicit reading of eq 33,
docs/PAPER_NOTES.md):

1. X_i = f(Theta_i) from this cycle's joints, E_i = X_d,i - X_i
2. K_I,i = [(1 - sigma Tc/2) K_I,i-1 + alpha Tc/2 (E_i E_i^T + E_i-1 E_i-1^T)] / (1 + sigma Tc/2)   (32)
   K_i = K_P + K_I,i                                                                              (12)
3. every T_J = nu Tc: J-hat and G-hat = J^T (J J^T + beta I)^-1, beta from w (eqs 37, 38); with the
   delay of eq 39, G-hat computed at l T_J is used during [(l+1) T_J, (l+2) T_J); T_J = never: G-hat(Theta_0)
4. Omega_i = G-hat (dX_d,i + K_i E_i) + gamma (I - G-hat J-hat) Z_i                                (34, 39)
5. Theta_i+1 = Theta_i + Tc/2 (Omega_i + Omega_i-1)                                                (33)

It is pure: no I/O, no clock. State is preallocated; a step allocates only small temporaries.
Its parameters are :mod:`rakcd.core.controller.params`; the damped pseudoinverse and beta of eqs
35-38, :mod:`rakcd.core.controller.pinv`; the compiled twin of a cycle, :mod:`rakcd.compiled.backend`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from rakcd.compiled import backend
from rakcd.compiled.codes import UPDATE_JACOBIAN_ONLY, UPDATE_MANIPULABILITY, UPDATE_NONE
from rakcd.core.controller.params import ControllerError, ControllerParams
from rakcd.core.controller.pinv import beta_manipulability, controller_inverse, mismatch, solve_damped
from rakcd.core.controller.trigger import mismatch_rate_numpy, row_inv_scale, update_due
from rakcd.core.criteria.base import Criterion, NoCriterion
from rakcd.core.criteria.manipulability import Manipulability, gram_manipulability
from rakcd.core.posture import Posture
from rakcd.core.robots.base import Kinematics


@dataclass
class Diagnostics:
    """Figures of the last cycle (SI). NaN where not computed."""

    e: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    h_norm: float = math.nan
    w: float = math.nan
    beta: float = math.nan
    det_j: float = math.nan
    k_norm: float = math.nan
    bound: float = math.nan
    updated: bool = False
    inversions: int = 0          # pseudoinverse updates so far (eq 37), the first one included
    mismatch: float = math.nan   # event trigger's estimate after this cycle (1.0 = threshold), rakcd.core.controller.trigger


class AdaptiveController:
    """Adaptive PI kinematic controller with a damped pseudoinverse recomputed every T_J.

    Args:
        posture: the posture vector definition (robot + tasks).
        params: controller parameters.
        theta0: start joints (rad).
        criterion: the null-space criterion (None: r_o = 0).
    """

    def __init__(self, posture: Posture, params: ControllerParams, theta0: np.ndarray,
                 criterion: Criterion | None = None) -> None:
        params.validate()
        self.posture = posture
        self.robot = posture.robot
        self.p = params
        self.criterion = criterion or NoCriterion()
        if isinstance(self.criterion, Manipulability):
            self.criterion.jacobian_fn = posture.jac
        self.n, self.m = self.robot.n, posture.m
        theta0 = np.array(theta0, dtype=float)
        if theta0.shape != (self.n,):
            raise ControllerError(f"theta0 must have {self.n} joints, got {theta0.shape[0] if theta0.ndim else 0}")
        self.criterion.bind(self.robot, theta0)
        m, n = self.m, self.n
        self.theta = theta0.copy()
        self.omega = np.zeros(n)            # Omega_i
        self.omega_prev = np.zeros(n)       # Omega_i-1
        self.e_prev = np.zeros(m)
        self.kp = np.diag(np.broadcast_to(np.asarray(params.kp, float), (m,)).copy())
        self.k0 = np.diag(np.broadcast_to(np.asarray(params.k0, float), (m,)).copy())
        self.k_i = self.k0.copy()
        self.k = self.kp + self.k_i
        self.g_hat = np.zeros((n, m))
        self.j_hat = np.zeros((m, n))
        self._g_pending = np.zeros((n, m))
        self._j_pending = np.zeros((m, n))
        self.z = np.zeros(n)
        self.i = 0
        self.w = math.nan
        self.beta = math.nan
        self.diag = Diagnostics()
        dt = params.period
        #: K_I,i = c1 K_I,i-1 + c2 (E_i E_i^T + E_i-1 E_i-1^T): the coefficients of eq 32
        self.c1 = (1.0 - 0.5 * params.sigma * dt) / (1.0 + 0.5 * params.sigma * dt)
        self.c2 = 0.5 * params.alpha * dt / (1.0 + 0.5 * params.sigma * dt)
        self.x0 = posture.x(theta0)
        # compiled fast path of the per-cycle work (same equations), unless full diagnostics or numpy
        # are asked for
        use_plan = params.backend == "compiled" or (params.backend == "auto" and params.diagnostics != "full")
        self._plan = backend.make_plan(posture, self.criterion) if use_plan else None
        if params.backend == "compiled" and self._plan is None:
            why = backend.unavailable()
            raise ControllerError("backend compiled is not available for this posture or install"
                                  f"{': ' + why if why else ''}")
        #: the compiled kernels run this controller's cycle (else the numpy reference)
        self.compiled = self._plan is not None
        self.inversions = 0
        #: eq 32 applies this cycle; False holds K_I (anti-windup: the caller limited the last
        #: set-point, so E carries what the controller was not allowed to do)
        self.adapt = True
        self._last_update = 0
        self._nu = params.nu
        self._ee_prev = np.zeros((m, m))           # E_i-1 E_i-1^T of eq 32
        self._event = params.jacobian_update == "event" and not params.baseline
        self._staged = self._can_stage()
        self._stages: Iterator[None] | None = None
        self._plant: Posture | None = None
        if self._event:
            self._inv_scale = row_inv_scale(posture.row_units, params.period, params.event_threshold_m_s,
                                            params.event_threshold_rad_s)
            self._observe_compiled = backend.kernels().observe if self._plan is not None else None
            self._x_prev, self._q_prev = self.x0.copy(), theta0.copy()
            self._mismatch = 0.0
            self._own_error = not getattr(posture, "difference_error", True)
        if self._plan is not None:
            self._bufs = [np.zeros(n), np.zeros(n)]          # omega, alternating
            self._theta_bufs = [np.zeros(n), np.zeros(n)]
            self._e_bufs = [np.zeros(m), np.zeros(m)]
            self._x = np.zeros(m)
            self._kbuf = np.zeros((m, m))
            self._flip = 0
            self._cycle = backend.kernels().cycle
        #: a run's compiled cycle is bound to this controller's arrays (:meth:`bind_cycle`)
        self.bound = False

    def continue_from(self, other: "AdaptiveController") -> None:
        """Carry ``other``'s adaptive state over to the leading rows of this controller (same law,
        at most as many rows): K_I (eq 32), E_i-1 and E_i-1 E_i-1^T, and Omega_i-1 of the trapezoid
        (eq 33), so the set-points stay smooth when a row is added during a run."""
        k = other.m
        self.k_i[:k, :k] = other.k_i
        self.k = self.kp + self.k_i
        self.e_prev[:k] = other.e_prev
        self._ee_prev[:k, :k] = other._ee_prev
        self.omega_prev[:] = other.omega_prev
        self.omega = self.omega_prev.copy()

    def _can_stage(self) -> bool:
        """Numpy path with eq 39's delay: the update's work can be spread over the cycles after it is due."""
        p = self.p
        return (self._plan is None and not self._event and p.delay and not p.baseline and self._nu is not None
                and self._nu >= 4 and p.damping in ("manipulability", "none"))

    def use_plant(self, plant: Posture) -> None:
        """Offline robustness studies: X_i from ``plant`` (the same tasks on another model of the arm,
        e.g. with perturbed link lengths) at the joints X is computed from, while J-hat and G-hat stay
        those of this controller's model; full diagnostics then give ||H|| against the plant's
        Jacobian. Runs on the numpy backend; call it before the first step."""
        if self.i:
            raise ControllerError("use_plant must be called before the first step")
        self._plant = plant
        self._plan = None
        self.compiled = False
        self._staged = self._can_stage()
        if self._event:
            self._observe_compiled = None

    # -- pseudoinverse -------------------------------------------------------------------
    def _staged_update(self, theta: np.ndarray, kin: Kinematics | None) -> Iterator[None]:
        """The numpy update of Theta_i in stages, one per cycle: kinematics, J, beta, G-hat.

        With the delay of eq 39 the G-hat computed at l T_J is first used at (l+1) T_J, so its
        work can be spread over the next cycles (same functions, same inputs: the same result,
        bit for bit) instead of adding ~50 us to one cycle.
        """
        if kin is None:
            kin = self.robot.kinematics(theta)
            yield
        jac = self.posture.jacobian(kin)
        yield
        p = self.p
        jjt = jac @ jac.T
        w = gram_manipulability(jjt)
        beta = beta_manipulability(w, p.beta0, p.w0) if p.damping == "manipulability" else 0.0
        yield
        self._g_pending, self._j_pending = solve_damped(jjt, jac, beta), jac
        self.w, self.beta = w, beta

    def _inverse_compiled(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """J-hat, G-hat, w, beta at Theta_i in one compiled call (``update`` of :mod:`rakcd.compiled._kernels`)."""
        update = backend.kernels().update
        p, pl = self.p, self._plan
        if p.baseline or p.damping == "singular_value":
            mode = UPDATE_JACOBIAN_ONLY               # exact pinv / s_min by SVD: numpy below
        else:
            mode = UPDATE_MANIPULABILITY if p.damping == "manipulability" else UPDATE_NONE
        jac, g = np.empty((self.m, self.n)), np.empty((self.n, self.m))
        w, beta, ok = update(self.theta, pl.a, pl.ca, pl.sa, pl.d, pl.off, pl.nf, pl.Rs, pl.os, pl.ttype, pl.tframe,
                             pl.toff, pl.trow, pl.tjoint, pl.tmode, pl.end_frame, mode, p.beta0, p.w0, jac, g)
        if mode == UPDATE_JACOBIAN_ONLY or not ok:    # not ok: J J^T + beta I singular; numpy says how
            g, w, beta = controller_inverse(jac, p)
            g = np.ascontiguousarray(g)               # the kernels take C order (numpy's solve gives X^T)
        return jac, g, w, beta

    def _update_inverse(self, kin: Kinematics | None) -> bool:
        """Recompute J-hat, G-hat on schedule (eqs 37-39). Returns True when a new one is in use.

        ``kin``: the kinematics at Theta_i if the caller has them (None: computed here when due).
        """
        if self._stages is not None:                  # the next stage of a staged update
            if next(self._stages, StopIteration) is StopIteration:
                self._stages = None
        if not self._due():
            return False
        i = self.i
        self.inversions += 1
        self._last_update = i
        if self._staged and i > 0:                    # eq 39: use the pending one, stage the new one
            if self._stages is not None:              # not finished yet (cannot happen with nu >= 4)
                for _ in self._stages:
                    pass
            self.g_hat, self.j_hat = self._g_pending, self._j_pending
            self._stages = self._staged_update(self.theta.copy(), kin)
            next(self._stages)
        else:
            if self._plan is not None:
                jac, g, self.w, self.beta = self._inverse_compiled()
            else:
                jac = self.posture.jacobian(self.robot.kinematics(self.theta) if kin is None else kin)
                g, self.w, self.beta = controller_inverse(jac, self.p)
            now = i == 0 or not self.p.delay or self.p.baseline or self._event
            if self._plan is not None:                # in place: the compiled cycle reads these arrays
                self.g_hat[:] = g if now else self._g_pending
                self.j_hat[:] = jac if now else self._j_pending
                self._g_pending[:] = g
                self._j_pending[:] = jac
            elif now:
                self.g_hat, self.j_hat = g, jac
                self._g_pending, self._j_pending = g, jac
            else:                                     # eq 39: the one computed a T_J ago
                self.g_hat, self.j_hat = self._g_pending, self._j_pending
                self._g_pending, self._j_pending = g, jac
        if not self.criterion.every_cycle:
            self.criterion.gradient(self.theta, self.z)
        return True

    def _due(self) -> bool:
        """Is a pseudoinverse update due this cycle: periodic every T_J (eq 39), or the event trigger."""
        i = self.i
        if i == 0:
            return True
        nu = self._nu
        if self._event:
            return update_due(i - self._last_update, self._mismatch, self.p.event_min_cycles, nu)
        return nu is not None and i % nu == 0

    def _observe(self, x: np.ndarray, q_x: np.ndarray) -> None:
        """After a cycle in event mode: the trigger's mismatch estimate from X_i - X_i-1 and q_i - q_i-1."""
        if self._observe_compiled is not None:      # the paper's tasks on the compiled backend
            self._mismatch = self._observe_compiled(x, self._x_prev, q_x, self._q_prev, self.j_hat, self._inv_scale)
        else:
            dx = self.posture.error(x, self._x_prev) if self._own_error else x - self._x_prev
            self._mismatch = mismatch_rate_numpy(dx, self.j_hat, q_x - self._q_prev, self._inv_scale)
            self._x_prev[:] = x
            self._q_prev[:] = q_x
        self.diag.mismatch = self._mismatch

    # -- one cycle -----------------------------------------------------------------------
    def step(self, xd: np.ndarray, xd_dot: np.ndarray, q_feedback: np.ndarray | None = None,
             null_scale: float = 1.0) -> np.ndarray:
        """One control cycle; returns Theta_i+1 (rad), the next joint set-point.

        Args:
            xd, xd_dot: X_d,i and dX_d,i/dt (SI).
            q_feedback: joints to compute X_i from (measured mode); None = Theta_i (the paper's scheme).
            null_scale: factor on the null-space term (the daemon's time scaling brings it to 0 at rest).
        """
        if self._plan is not None:
            if self.bound:
                raise ControllerError("this controller's cycle is bound to a run (bind_cycle): step the run")
            return self._step_fast(xd, xd_dot, q_feedback, null_scale)
        p = self.p
        q_x = self.theta if q_feedback is None else q_feedback
        kin = self.robot.kinematics(q_x)
        if self._plant is None:
            kin_x = kin
            x = self.posture.value(kin)
        else:                                       # X from the plant's model (use_plant)
            kin_x = self._plant.robot.kinematics(q_x)
            x = self._plant.value(kin_x)
        e = self.posture.error(xd, x)               # X_d - X; log(R_d R^T) for rotation-vector rows
        xd_dot = self.posture.rate(xd, xd_dot)      # dX_d; omega_d for rotation-vector rows
        if p.baseline:
            self.k = p.baseline_k * np.eye(self.m)
        elif self.i > 0 and self.adapt:
            ee = e[:, None] * e                     # E_i E_i^T; E_i-1 E_i-1^T kept from the last cycle
            self.k_i = self.c1 * self.k_i + self.c2 * (ee + self._ee_prev)
            self.k = self.kp + self.k_i
            self._ee_prev = ee
        else:
            self._ee_prev = e[:, None] * e
        updated = self._update_inverse(kin if q_feedback is None else None)
        if self.criterion.every_cycle:
            self.criterion.gradient(self.theta, self.z)
        g = self.g_hat
        omega = g @ (xd_dot + self.k @ e)
        if p.gamma and null_scale:
            z = self.z
            omega += (p.gamma * null_scale) * (z - g @ (self.j_hat @ z))
        theta_next = self.theta + (0.5 * p.period) * (omega + self.omega_prev)
        if p.diagnostics != "off":
            self._diagnose(kin_x, x, e, xd_dot, updated)
        if self._event:
            self._observe(x, q_x)
        self.omega_prev = omega
        self.omega = omega
        self.e_prev = e
        self.theta = theta_next
        self.i += 1
        return theta_next

    def _step_fast(self, xd: np.ndarray, xd_dot: np.ndarray, q_feedback: np.ndarray | None,
                   null_scale: float) -> np.ndarray:
        """:meth:`step` through the compiled kernel of :mod:`rakcd.compiled.backend` (same equations)."""
        p, pl = self.p, self._plan
        updated = self.begin_cycle()
        f = self._flip
        omega, theta_next, e = self._bufs[f], self._theta_bufs[f], self._e_bufs[f]
        q_x = self.theta if q_feedback is None else np.ascontiguousarray(q_feedback, dtype=np.float64)
        kf = self._cycle(q_x, self.theta, xd, xd_dot, self.i == 0 or not self.adapt, p.baseline, p.baseline_k,
                   pl.a, pl.ca, pl.sa, pl.d, pl.off, pl.nf, pl.Rs, pl.os, pl.ttype, pl.tframe, pl.toff,
                   pl.trow, pl.tjoint, pl.end_frame,
                   self.k_i, self.kp, self.e_prev, self.c1, self.c2, self.g_hat, self.j_hat,
                   pl.ctype, pl.cvec1, pl.cvec2, p.gamma * null_scale, self.omega_prev, p.period,
                   self._x, e, self._kbuf, self.z, omega, theta_next)
        self.end_cycle(kf, updated, e, q_x)
        self.omega_prev = omega
        self.omega = omega
        self.e_prev = e
        self.theta = theta_next
        self._flip = 1 - f
        return theta_next

    # -- the compiled cycle of a run -----------------------------------------------------
    def begin_cycle(self) -> bool:
        """Before a compiled cycle: the pseudoinverse update when due (eqs 37-39); True when a new
        G-hat is in use from this cycle."""
        return self._update_inverse(None)

    def end_cycle(self, k_norm: float, updated: bool, e: np.ndarray, q_x: np.ndarray) -> None:
        """After a compiled cycle: K, the diagnostics (E ``e``, X, ||K||_F ``k_norm``), the event
        trigger's observation at the joints X came from (``q_x``), and the cycle count."""
        self.k = self._kbuf
        if self.p.diagnostics != "off":
            d = self.diag
            d.e, d.x, d.updated, d.w, d.beta, d.k_norm = e, self._x, updated, self.w, self.beta, k_norm
            d.inversions = self.inversions
        if self._event:
            self._observe(self._x, q_x)
        self.i += 1

    def end_bound_cycle(self, k_norm: float, updated: bool) -> None:
        """:meth:`end_cycle` after a cycle of the bound kernel (:meth:`bind_cycle`), on its arrays."""
        self.end_cycle(k_norm, updated, self._e_bound, self._qx_bound)

    def bind_cycle(self, xd: np.ndarray, xd_dot: np.ndarray, dev: np.ndarray, dev_gain: float,
                   qd: np.ndarray, shaper: Any | None, samples: np.ndarray | None = None) -> Any:
        """A run's whole cycle compiled as one call (``stepper`` of :mod:`rakcd.compiled._kernels`),
        bound to this controller's state and the run's arrays: X_d, dX_d (``xd``, ``xd_dot``, m),
        the measured-mode deviation ``dev`` (n) low-passed with ``dev_gain``, the joint rates it
        writes (``qd``, n) and ``shaper``'s acceleration bound (an
        :class:`~rakcd.core.motion.shaping.AccelLimiter`, or None); ``samples`` (rows, 2 m), the
        rows of X_d, dX_d a step may copy into ``xd``, ``xd_dot`` first. Theta, Omega and E move to
        fixed arrays the kernel updates in place; :meth:`step` refuses from then on. Compiled
        path only (:attr:`compiled`); the same operations as :meth:`step` and the shaper's
        ``apply``, bit for bit."""
        if self._plan is None:
            raise ControllerError("bind_cycle needs the compiled backend")
        p, pl, n, m = self.p, self._plan, self.n, self.m
        self.theta = np.array(self.theta, dtype=float)
        self.omega_prev = np.array(self.omega_prev, dtype=float)
        self.omega = np.array(self.omega, dtype=float)
        self.e_prev = np.array(self.e_prev, dtype=float)
        self._e_bound = np.zeros(m)
        self._qx_bound = np.zeros(n)
        theta_next = np.zeros(n)
        if shaper is not None:
            q_prev, inv, q_lo, q_hi, brake = shaper.kernel_arrays()
        else:
            q_prev, inv, q_lo, q_hi, brake = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        stepper = backend.kernels().stepper(
            pl.a, pl.ca, pl.sa, pl.d, pl.off, pl.nf, pl.Rs, pl.os, pl.ttype, pl.tframe, pl.toff, pl.trow,
            pl.tjoint, pl.end_frame, p.baseline, p.baseline_k, self.k_i, self.kp, self.c1, self.c2,
            self.g_hat, self.j_hat, pl.ctype, pl.cvec1, pl.cvec2, p.period, self.theta, theta_next,
            self.omega, self.omega_prev, self._e_bound, self.e_prev, self._x, self._kbuf, self.z, xd, xd_dot,
            self._qx_bound, dev, dev_gain, qd, shaper is not None, q_prev, inv, q_lo, q_hi, brake,
            np.zeros((0, 2 * m)) if samples is None else samples)
        self.bound = True
        return stepper

    def _diagnose(self, kin: Kinematics, x: np.ndarray, e: np.ndarray, xd_dot: np.ndarray, updated: bool) -> None:
        d = self.diag
        d.e, d.x, d.updated = e, x, updated
        d.w, d.beta, d.inversions = self.w, self.beta, self.inversions
        if self.p.diagnostics == "basic":
            k = self.k.ravel()
            d.k_norm = math.sqrt(float(k @ k))          # Frobenius: cheap upper bound of lambda_max
            return
        jac = self.posture.jacobian(kin)
        h = mismatch(jac, self.g_hat)
        eta = float(np.linalg.norm(h, 2))
        d.h_norm = eta
        d.det_j = float(np.linalg.det(jac)) if self.m == self.n else math.nan
        eig = np.linalg.eigvalsh(self.k)
        k2 = float(eig[-1])
        d.k_norm = k2
        alpha = self.p.alpha
        k1 = float(np.linalg.eigvalsh(self.kp + (1.0 - 1.0 / alpha) * self.k_i)[0])
        k = k1 - k2 * eta                              # eq 20
        h1 = (jac - self.j_hat) + h @ self.j_hat
        q = eta * float(np.linalg.norm(xd_dot)) + self.p.gamma * float(np.linalg.norm(h1, 2)) * float(np.linalg.norm(self.z))
        d.bound = q / k if k > 0 else math.inf         # eq 30: ||E|| <= q / k
