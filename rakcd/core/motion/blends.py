"""A tool path through poses: straight legs along the geodesic, joined by tangent-continuous blends.

The path through poses (P_k, R_k), k = 0..K, is a function of one parameter u (m) from 0 to
U_K. Leg k runs from U_k to U_k+1 = U_k + l_k, l_k its length (its position's length; a leg that
only turns the tool: :data:`TURN_LENGTH_M` per rad of its turn):

    p(u) = P_k + (u - U_k) d_k,      R(u) = exp((u - U_k) W_k) R_k,

with d_k = (P_k+1 - P_k) / l_k and W_k = log(R_k+1 R_k^T) / l_k: a straight line and the shortest
rotation (SLERP on SO(3)) at one rate. At an inner waypoint with blend half-width delta_k > 0
(at most half of either leg) the corner is cut on |v| <= delta, v = u - U_k, by

    p(v) = P_k + b(v) d_k + c(v) d_k-1,      R(v) = exp(b(v) W_k) exp(c(v) W_k-1) R_k,
    b(v) = (v + delta)^2 / (4 delta),        c(v) = v - b(v),

which equals leg k-1 at v = -delta (b = 0, c = -delta) and leg k at v = delta (b = delta, c = 0)
with the same first derivative there (b' = 0, c' = 1 and b' = 1, c' = 0): position and angular
velocity are continuous, the blend's position a parabola tangent to both legs. With u the
position's arc length on the legs (|d| = 1) the blend starts and ends at distance delta from the
corner, and stays within it: |p - P_k| <= b - c <= delta; its closest point, at v = 0, is
delta/2 sin(alpha/2) from the corner for legs turning by alpha (:meth:`BlendedPath.corner_distance`).
The derivatives, in u, are closed-form:

    p' = b' d_k + c' d_k-1,                  p'' = (d_k - d_k-1) / (2 delta),
    w = b' W_k + A c' W_k-1,                 w' = b'' W_k + b' c' W_k x (A W_k-1) + c'' A W_k-1,

with A = exp(b W_k) and w the angular velocity in the base frame per unit u (dR/du = S(w) R).
Pure numpy, SI units (m, rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rakcd.core.arrays import read_only
from rakcd.core.lie import rotation_vector

#: the length (m) a leg that only turns the tool gets per rad of its turn: its parameter's scale
#: (the time law is the same whatever the scale: it is a parameter, not a distance)
TURN_LENGTH_M = 0.1


def _exp_many(phi: np.ndarray) -> np.ndarray:
    """exp(S(phi)) of each row of ``phi`` (k, 3): Rodrigues' formula, (k, 3, 3)."""
    theta = np.linalg.norm(phi, axis=1)
    small = theta < 1e-9
    safe = np.where(small, 1.0, theta)
    s = np.where(small, 1.0 - theta ** 2 / 6.0, np.sin(theta) / safe)
    v = np.where(small, 0.5 - theta ** 2 / 24.0, (1.0 - np.cos(theta)) / (safe * safe))
    S = np.zeros((len(phi), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    return np.eye(3) + s[:, None, None] * S + v[:, None, None] * (S @ S)


@dataclass(frozen=True, eq=False)
class PathPoint:
    """The path at parameters u (k of them): position p (k, 3), its derivatives dp/du, d2p/du2,
    orientation R (k, 3, 3), angular velocity w per unit u (k, 3) and dw/du (k, 3). SI."""

    p: np.ndarray
    dp: np.ndarray
    ddp: np.ndarray
    R: np.ndarray
    w: np.ndarray
    dw: np.ndarray


class BlendedPath:
    """Straight legs through ``positions`` (K+1, 3; m) and ``rotations`` (K+1, 3, 3), blended at
    the inner waypoints on half-widths ``blends`` (K-1; m of the parameter u, 0 = a corner).

    Raises ValueError for two equal consecutive poses or a blend wider than half a leg (the job's
    checks, :mod:`rakcd.core.job.build`, name the field first).
    """

    def __init__(self, positions: np.ndarray, rotations: np.ndarray, blends: np.ndarray) -> None:
        P = np.asarray(positions, dtype=float)
        R = np.asarray(rotations, dtype=float)
        delta = np.asarray(blends, dtype=float)
        if len(P) < 2 or len(R) != len(P) or len(delta) != len(P) - 2:
            raise ValueError("a path needs at least 2 poses, one rotation per pose and a blend per inner pose")
        steps = P[1:] - P[:-1]
        dist = np.linalg.norm(steps, axis=1)
        turns = np.array([rotation_vector(R[k + 1] @ R[k].T) for k in range(len(P) - 1)])
        angle = np.linalg.norm(turns, axis=1)
        length = np.where(dist > 1e-9, dist, TURN_LENGTH_M * angle)
        if np.any(length <= 1e-12):
            k = int(np.argmax(length <= 1e-12))
            raise ValueError(f"poses {k + 1} and {k + 2} are the same pose")
        for k, d in enumerate(delta):
            if d > 0.5 * min(length[k], length[k + 1]) * (1.0 + 1e-9):
                raise ValueError(f"the blend at pose {k + 2} is wider than half a leg")
        self.positions, self.rotations = read_only(P), read_only(R)
        self.lengths = read_only(length)
        #: the parameter at each pose (m), U_0 = 0
        self.knots = read_only(np.concatenate([[0.0], np.cumsum(length)]))
        self.blends = read_only(np.concatenate([[0.0], delta, [0.0]]))   # one per pose, 0 at the ends
        self.d = read_only(steps / length[:, None])
        self.W = read_only(turns / length[:, None])

    @property
    def length(self) -> float:
        """U_K: the parameter's end (m)."""
        return float(self.knots[-1])

    def corner_distance(self, k: int) -> float:
        """The distance (m) from pose ``k`` (an inner one) to its blend's closest point,
        delta/2 sin(alpha/2) with alpha the angle between the legs' directions; 0 without a blend."""
        a, b = self.d[k - 1], self.d[k]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na == 0.0 or nb == 0.0:
            return 0.0
        return float(0.25 * self.blends[k] * np.linalg.norm(b / nb - a / na))

    def breaks(self) -> np.ndarray:
        """The parameters (m) where the path's second derivative may jump: the poses and the
        blends' ends, increasing, from 0 to U_K."""
        U, delta = self.knots, self.blends
        pts = np.concatenate([U, U - delta, U + delta])
        return np.unique(np.clip(pts, 0.0, self.length))

    def at(self, u: np.ndarray) -> PathPoint:
        """The path and its derivatives at parameters ``u`` (m, clipped to [0, U_K])."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, self.length)
        U, delta = self.knots, self.blends
        K = len(U) - 1
        # the nearest pose and the leg: a blend's window reaches either side of its pose
        near = np.clip(np.searchsorted(U, u, side="left"), 0, K)
        left = np.clip(near - 1, 0, K)
        near = np.where((near > 0) & (u - U[left] < U[near] - u), left, near)
        v = u - U[near]
        inblend = (near > 0) & (near < K) & (np.abs(v) < delta[near]) & (delta[near] > 0)
        leg = np.clip(np.where(v < 0, near - 1, near), 0, K - 1)
        # straight legs: from pose `leg`
        t = u - U[leg]
        p = self.positions[leg] + t[:, None] * self.d[leg]
        dp = self.d[leg].copy()
        ddp = np.zeros_like(p)
        R = _exp_many(t[:, None] * self.W[leg]) @ self.rotations[leg]
        w = self.W[leg].copy()
        dw = np.zeros_like(w)
        if inblend.any():
            i = np.nonzero(inblend)[0]
            k, vv, dl = near[i], v[i], delta[near[i]]
            b = (vv + dl) ** 2 / (4.0 * dl)
            db = (vv + dl) / (2.0 * dl)
            ddb = 1.0 / (2.0 * dl)
            c, dc, ddc = vv - b, 1.0 - db, -ddb
            din, dout, Win, Wout = self.d[k - 1], self.d[k], self.W[k - 1], self.W[k]
            p[i] = self.positions[k] + b[:, None] * dout + c[:, None] * din
            dp[i] = db[:, None] * dout + dc[:, None] * din
            ddp[i] = (dout - din) * ddb[:, None]
            A = _exp_many(b[:, None] * Wout)
            R[i] = A @ _exp_many(c[:, None] * Win) @ self.rotations[k]
            AWin = np.einsum("kij,kj->ki", A, Win)
            w[i] = db[:, None] * Wout + dc[:, None] * AWin
            dw[i] = (ddb[:, None] * Wout + (db * dc)[:, None] * np.cross(Wout, AWin)
                     + ddc[:, None] * AWin)
        return PathPoint(p=p, dp=dp, ddp=ddp, R=R, w=w, dw=dw)

    def end_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(P_K, R_K): where the path ends."""
        return self.positions[-1].copy(), self.rotations[-1].copy()

