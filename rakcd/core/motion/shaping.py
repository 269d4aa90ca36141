"""Set-points an arm can follow: each joint's set-point acceleration within its limit.

A joint follows a stream of set-points q_k, one per period T_c, at the acceleration of their
second difference::

    a_k = (q_k+1 - 2 q_k + q_k-1) / T_c^2                                   (rad/s^2)

The adaptive controller's Omega steps whenever a new G-hat comes into use (eq 39, every T_J):
the trapezoid of eq 33 halves the step but leaves 3-6x a PUMA joint's acceleration limit at the
paper's runs. :class:`AccelLimiter` bounds a_k on every joint by ``share`` x qdd_max with one
factor on the whole velocity change (the direction of the change is kept)::

    d   = q_k+1 - 2 q_k + q_k-1
    r   = max_j |d_j| / (share qdd_max_j T_c^2)
    q_k+1 <- 2 q_k - q_k-1 + d / r          when r > 1

A joint with position limits is also kept on its braking curve: its step toward a limit d
away is at most ``min(sqrt(2 b d + b^2/4) - b/2, d)`` (b = BRAKE_SHARE qdd_max T_c^2), what lets it stop
at the limit decelerating at BRAKE_SHARE x qdd_max, so a stream that must stop (a stop ramp, a
fault's braking) can, and no set-point passes a limit.

The controller then integrates from the limited set-point (it is Theta_i+1: what the arm is told
is what the controller believes it told), so its PI law takes up the difference over the next
cycles. ``share`` below 1 leaves room for the wire's rounding of each set-point. Pure; SI units.
"""

from __future__ import annotations

import math

import numpy as np

from rakcd.compiled import backend

#: of each joint's acceleration limit the set-points may use (the rest: the wire's rounding)
ACCEL_SHARE = 0.9
#: of each joint's acceleration limit a stream brakes with: toward a joint limit (the braking
#: curve) and after a motion that ends at speed (the supervisor's braking tail)
BRAKE_SHARE = 0.8


def brake_room(room: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The largest step (rad per period) from which a joint stops within ``room`` (rad, >= 0)
    braking by ``b`` (rad per period per period) each period: sqrt(2 b d + b^2/4) - b/2, and
    never more than ``room`` itself (the last steps)."""
    return np.minimum(np.sqrt(2.0 * b * room + 0.25 * b * b) - 0.5 * b, room)


def accel_ratio(q_next: np.ndarray, q: np.ndarray, q_prev: np.ndarray, qdd_max: np.ndarray,
                period: float) -> float:
    """max_j |q_k+1 - 2 q_k + q_k-1| / (qdd_max_j T_c^2): the step's acceleration over the limit
    (1.0 = at the limit; 0 where a joint has no limit, qdd_max inf)."""
    d = np.abs(np.asarray(q_next, float) - 2.0 * np.asarray(q, float) + np.asarray(q_prev, float))
    return float(np.max(d / (np.asarray(qdd_max, float) * period * period)))


class AccelLimiter:
    """The acceleration bound on a stream of set-points (state: the set-point before the last).

    Args:
        qdd_max: joint acceleration limits (rad/s^2), shape (n,); inf: no limit on that joint.
        period: T_c (s).
        q0: the joints the stream starts from at rest (rad).
        share: of ``qdd_max`` the stream may use.
        q_min, q_max: joint limits (rad; None: none), kept by the braking curve.
    """

    def __init__(self, qdd_max: np.ndarray, period: float, q0: np.ndarray, share: float = ACCEL_SHARE,
                 q_min: np.ndarray | None = None, q_max: np.ndarray | None = None,
                 compiled: bool = False) -> None:
        self.bound = np.asarray(qdd_max, float) * share * period * period
        if self.bound.shape != np.shape(q0) or not np.all(self.bound > 0):
            raise ValueError(f"qdd_max must be positive, one per joint: {qdd_max!r}")
        self._inv = 1.0 / self.bound          # 0 where unbounded
        self._share = share
        n = len(self.bound)
        self.q_min = np.full(n, -np.inf) if q_min is None else np.array(q_min, dtype=float)
        self.q_max = np.full(n, np.inf) if q_max is None else np.array(q_max, dtype=float)
        self._prev = np.array(q0, dtype=float)
        # the same operations in C (rakcd.compiled._kernels.shape_step), on the compiled path
        self._kernel = backend.kernels().shape_step if compiled and backend.available() else None
        self.limited = 0                      # cycles whose step was scaled down
        self.ratio = 0.0                      # the last step's demand over the bound (before limiting)
        self._brake_c = np.empty(n)           # the braking curve's deceleration, inf off the curve
        self._curve()

    def _curve(self) -> None:
        """The braking curve's deceleration per period (inf: a joint without limits or bound)."""
        brake = self.bound * (BRAKE_SHARE / self._share)
        self._on_curve = np.isfinite(brake) & (np.isfinite(self.q_min) | np.isfinite(self.q_max))
        self._brake = np.where(self._on_curve, brake, 1.0)   # (1.0: not used)
        # the same as plain floats, for apply (numpy's per-call cost dominates on 6-vectors)
        self._inv_f = self._inv.tolist()
        self._brake_c[:] = np.where(self._on_curve, self._brake, np.inf)   # in place (kernel_arrays)
        self._curve_f = [(j, b, lo, hi) for j, (on, b, lo, hi) in enumerate(zip(
            self._on_curve.tolist(), self._brake.tolist(), self.q_min.tolist(), self.q_max.tolist())) if on]

    def restrict(self, qdd_max: np.ndarray, period: float, share: float = ACCEL_SHARE,
                 resolution: float = 0.0, q_min: np.ndarray | None = None,
                 q_max: np.ndarray | None = None) -> None:
        """Tighten the bound to ``share`` x ``qdd_max`` (the servo's declared limits, rad/s^2)
        where that is lower by more than ``resolution`` (rad/s^2: the wire's rounding of a
        declared limit, which ``share`` covers), so a servo declaring the model's limits leaves
        the stream as the offline run computes it, bit for bit; and the joint limits to the
        tighter of the present ones and ``q_min``, ``q_max`` (rad)."""
        scale = share * period * period
        given = np.asarray(qdd_max, float) * scale
        lower = given < self.bound - resolution * scale
        self.bound[:] = np.where(lower, given, self.bound)   # in place (kernel_arrays)
        self._inv[:] = 1.0 / self.bound
        if q_min is not None:
            np.maximum(self.q_min, np.asarray(q_min, float), out=self.q_min)
        if q_max is not None:
            np.minimum(self.q_max, np.asarray(q_max, float), out=self.q_max)
        self._curve()

    @property
    def compiled(self) -> bool:
        """:meth:`apply` runs the C kernel (``shape_step``)."""
        return self._kernel is not None

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(the set-point before the last, 1 / bound, q_min, q_max, the braking curve's deceleration
        per period, inf off the curve): the arrays :meth:`apply` works on, which a run's compiled
        cycle binds (:meth:`rakcd.core.controller.adaptive.AdaptiveController.bind_cycle`) and
        :meth:`restrict` changes in place."""
        return self._prev, self._inv, self.q_min, self.q_max, self._brake_c

    def curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_min, q_max, the braking curve's deceleration per period; inf off the curve): what
        the compiled whole run needs to apply the same curve."""
        return self.q_min.copy(), self.q_max.copy(), np.where(self._on_curve, self._brake, np.inf)

    def apply(self, q_next: np.ndarray, q: np.ndarray) -> bool:
        """Bound the step q -> ``q_next`` (both rad; ``q_next`` is changed in place); returns
        whether it was scaled down. ``q`` becomes the set-point before the last.

        In plain floats, joint by joint: numpy's per-call cost on 6-vectors (~19 us a cycle)
        is most of the work otherwise, in the real-time loop; on the compiled path the same
        operations in C."""
        if self._kernel is not None:
            limited, self.ratio = self._kernel(q_next, np.ascontiguousarray(q, dtype=float),
                                               self._prev, self._inv, self.q_min, self.q_max,
                                               self._brake_c)
            self.limited += limited
            return limited
        qn, qc, qp = q_next.tolist(), q.tolist(), self._prev.tolist()
        inv = self._inv_f
        n = len(qn)
        d = [qn[j] - 2.0 * qc[j] + qp[j] for j in range(n)]
        r = max(abs(d[j]) * inv[j] for j in range(n))
        self.ratio = r
        limited = r > 1.0
        if limited:
            f = 1.0 - 1.0 / r
            qn = [qn[j] - d[j] * f for j in range(n)]
        for j, bj, lo, hi in self._curve_f:   # the braking curve toward each joint limit
            v = qn[j] - qc[j]
            room_up, room_down = max(hi - qc[j], 0.0), max(qc[j] - lo, 0.0)
            up = min(math.sqrt(2.0 * bj * room_up + 0.25 * bj * bj) - 0.5 * bj, room_up)
            down = min(math.sqrt(2.0 * bj * room_down + 0.25 * bj * bj) - 0.5 * bj, room_down)
            vc = min(max(v, -down), up)
            if vc != v:
                qn[j] = qc[j] + vc
                limited = True
        if limited:
            q_next[:] = qn
            self.limited += 1
        self._prev[:] = qc
        return limited

    @property
    def q_prev(self) -> np.ndarray:
        """The set-point before the last (rad)."""
        return self._prev.copy()
