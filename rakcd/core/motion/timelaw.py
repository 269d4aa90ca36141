"""The time law of a tool path: the fastest s(t) from rest to rest within the tool's speed and
acceleration limits, computed by toppra (the ``paths`` extra), evaluated here in numpy.

Along a path p(u), R(u) (:class:`rakcd.core.motion.blends.BlendedPath`) the tool's linear and
angular velocity and acceleration are

    v = p' s',   a = p' s'' + p'' s'^2,     w = W s',   alpha = W s'' + W' s'^2,

(u = s(t); W = the angular velocity per unit u): in toppra's canonical form with x = s'^2 and
u = s'' each is linear in (u, x). The limits |v| <= v_max, |w| <= w_max bound x at each grid
point; |a| <= a_max and |alpha| <= alpha_max are norms of vectors in the plane of (p', p'') (of
(W, W')): each is held inside the regular 16-gon inscribed in its circle (linear rows
n_j . a <= a_max cos(pi/16)), so the bound holds exactly at the grid points; the centripetal
part p'' s'^2 in the blends is in it. TOPP-RA (Pham & Pham 2018, toppra) returns s' at the grid
points; between two of them s'' is constant (toppra's ``ParametrizeConstAccel``):

    s'' = (s'_i+1^2 - s'_i^2) / (2 (s_i+1 - s_i)),   t_i+1 - t_i = 2 (s_i+1 - s_i) / (s'_i + s'_i+1),

so s' is continuous and the tool starts and ends at rest (s' = 0 at both ends). SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rakcd.core.arrays import read_only
from rakcd.errors import RakcdError
from rakcd.core.motion.blends import BlendedPath

#: sides of the polygon that holds an acceleration vector inside its limit's circle
POLYGON_SIDES = 16
#: grid points on each straight part of a leg and on each blend
LINE_POINTS = 60
BLEND_POINTS = 80
#: how far each side of a grid point the path's derivatives are taken (m)
EPS_M = 1e-9
#: the message of a waypoints segment without toppra
NEEDS_TOPPRA = "a waypoints path is timed by toppra, which is not installed: pip install 'rakcd[paths]'"


class TimeLawError(RakcdError, ValueError):
    """The path cannot be timed: toppra is missing or found no parameterisation."""


@dataclass(frozen=True)
class Limits:
    """The tool's limits along a path: linear speed (m/s) and acceleration (m/s^2), angular
    speed (rad/s) and acceleration (rad/s^2)."""

    speed: float
    accel: float
    angular_speed: float
    angular_accel: float


@dataclass(frozen=True, eq=False)
class TimeLaw:
    """s(t) at constant s'' between grid points: ``s`` (m, increasing), ``sd`` (s' there, m/s,
    0 at both ends); read-only arrays."""

    s: np.ndarray
    sd: np.ndarray

    def __post_init__(self) -> None:
        s, sd = read_only(self.s), read_only(self.sd)
        ds = np.diff(s)
        if len(s) < 2 or np.any(ds <= 0) or len(sd) != len(s) or np.any(sd < 0) or np.any(sd[:-1] + sd[1:] <= 0):
            raise TimeLawError("a time law needs increasing grid points and a positive speed between them")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "sd", sd)
        object.__setattr__(self, "_sdd", read_only((sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)))
        object.__setattr__(self, "_t", read_only(np.concatenate([[0.0], np.cumsum(2.0 * ds / (sd[:-1] + sd[1:]))])))

    @property
    def times(self) -> np.ndarray:
        """The time (s) at each grid point, from 0."""
        return self._t

    @property
    def duration(self) -> float:
        """The time (s) from rest to rest."""
        return float(self._t[-1])

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, s', s'') at times ``t`` (s, clipped to [0, duration]): at rest before and after."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self.s) - 2)
        tau = t - self._t[i]
        sdd = self._sdd[i]
        end = t >= self.duration
        s = np.where(end, self.s[-1], np.minimum(self.s[i] + self.sd[i] * tau + 0.5 * sdd * tau * tau, self.s[-1]))
        sd = np.where(end, 0.0, np.maximum(self.sd[i] + sdd * tau, 0.0))
        return s, sd, np.where((t > 0.0) & ~end, sdd, 0.0)


def grid_of(path: BlendedPath) -> np.ndarray:
    """Grid points (m) for timing ``path``: :data:`LINE_POINTS` on each straight part,
    :data:`BLEND_POINTS` on each blend, every break of the second derivative among them."""
    b = path.breaks()
    pieces = []
    U, delta = path.knots, path.blends
    for lo, hi in zip(b[:-1], b[1:]):
        mid = 0.5 * (lo + hi)
        blend = bool(np.any((np.abs(mid - U) < delta) & (delta > 0)))
        pieces.append(np.linspace(lo, hi, (BLEND_POINTS if blend else LINE_POINTS) + 1)[:-1])
    return np.concatenate(pieces + [[path.length]])


def _plane(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Orthonormal rows (k, 2, 3) spanning each (first_k, second_k): the plane a vector
    first u + second x lies in (any plane holding them where they are parallel or zero)."""
    def unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        n = np.linalg.norm(v, axis=1, keepdims=True)
        return np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), fallback)
    k = len(first)
    e1 = unit(first, unit(second, np.tile([1.0, 0.0, 0.0], (k, 1))))
    rest = second - np.sum(second * e1, axis=1, keepdims=True) * e1
    other = np.where(np.abs(e1[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    other = other - np.sum(other * e1, axis=1, keepdims=True) * e1
    e2 = unit(rest, unit(other, other))
    return np.stack([e1, e2], axis=1)


def _toppra() -> Any:
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError:
        raise TimeLawError(NEEDS_TOPPRA) from None
    toppra.setup_logging("WARNING")
    return toppra


def time_optimal(path: BlendedPath, limits: Limits, grid: np.ndarray | None = None) -> TimeLaw:
    """The fastest time law of ``path`` from rest to rest within ``limits`` (TOPP-RA, toppra's
    seidel solver), on ``grid`` (default :func:`grid_of`)."""
    ta = _toppra()
    grid = grid_of(path) if grid is None else np.asarray(grid, dtype=float)
    # each side of a grid point: at a blend's end p'' and W' jump, and s' is the same on both
    sides = (path.at(grid - EPS_M), path.at(grid + EPS_M))
    cos = math.cos(math.pi / POLYGON_SIDES)
    ang = 2.0 * math.pi * np.arange(POLYGON_SIDES) / POLYGON_SIDES
    normals = np.column_stack([np.cos(ang), np.sin(ang)])          # (16, 2)

    def speed_bound(first: np.ndarray, vmax: float) -> np.ndarray:
        n2 = np.sum(first * first, axis=1)
        return np.where(n2 > 1e-18, vmax * vmax / np.where(n2 > 1e-18, n2, 1.0), 1e18)

    class _Speeds(ta.constraint.LinearConstraint):
        """x <= v_max^2 / |p'|^2 and x <= w_max^2 / |W|^2 at each grid point."""

        def __init__(self) -> None:
            super().__init__()
            self.dof = 6

        def compute_constraint_params(self, _path: Any, gridpoints: np.ndarray, *args: Any, **kw: Any) -> tuple:
            upper = np.min([speed_bound(at.dp, limits.speed) for at in sides]
                           + [speed_bound(at.w, limits.angular_speed) for at in sides], axis=0)
            xbound = np.column_stack([np.zeros(len(gridpoints)), upper])
            return None, None, None, None, None, None, xbound

    class _Accelerations(ta.constraint.LinearConstraint):
        """|p' u + p'' x| <= a_max and |W u + W' x| <= alpha_max, each in its plane's 16-gon."""

        def __init__(self) -> None:
            super().__init__()
            self.dof = 6
            self.identical = True

        def compute_constraint_params(self, _path: Any, gridpoints: np.ndarray, *args: Any, **kw: Any) -> tuple:
            a, b = [], []
            for at in sides:
                for first, second in ((at.dp, at.ddp), (at.w, at.dw)):
                    e = _plane(first, second)
                    a.append(np.einsum("kij,kj->ki", e, first))
                    b.append(np.einsum("kij,kj->ki", e, second))
            F = np.kron(np.eye(4), normals)                               # (64, 8): 4 vectors in 16-gons
            g = np.tile(np.concatenate([np.full(POLYGON_SIDES, limits.accel * cos),
                                        np.full(POLYGON_SIDES, limits.angular_accel * cos)]), 2)
            a_, b_ = np.concatenate(a, axis=1), np.concatenate(b, axis=1)
            return a_, b_, np.zeros_like(a_), F, g, None, None

    class _Path(ta.interpolator.AbstractGeometricPath):
        """toppra's view of the path: its interval (the constraints above hold its derivatives)."""

        @property
        def dof(self) -> int:
            return 6

        @property
        def path_interval(self) -> np.ndarray:
            return np.array([grid[0], grid[-1]])

    algo = ta.algorithm.TOPPRA([_Speeds(), _Accelerations()], _Path(), gridpoints=grid, solver_wrapper="seidel")
    algo.compute_parameterization(0.0, 0.0)
    data = algo.problem_data
    if data.return_code != ta.algorithm.ParameterizationReturnCode.Ok or data.sd_vec is None:
        raise TimeLawError(f"toppra found no time law for the path ({data.return_code})")
    sd = np.maximum(np.asarray(data.sd_vec, dtype=float), 0.0)
    sd[0] = sd[-1] = 0.0
    return TimeLaw(s=grid, sd=sd)
