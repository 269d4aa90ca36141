"""Desired posture trajectories X_d(t) and their derivatives (eqs 40-42, 45-47, sampled CSV,
rotations along the geodesic of SO(3), tool paths through waypoints).

Every trajectory is pure: ``value(t) -> (X_d, dX_d/dt)`` for the rows it drives, in SI units,
given the computed initial posture X(0). Desired values are relative to X(0) unless a
segment is marked absolute. A :class:`Rotation` turns the orientation rows (a rotation vector)
about a fixed axis of the base or of the tool; a :class:`Cycloidal` of the position rows may be
given in the tool's frame. A :class:`WaypointPath` moves the tool through absolute poses along
blended straight legs (:mod:`rakcd.core.motion.blends`) on a time law found ahead
(:mod:`rakcd.core.motion.timelaw`). A cycloidal move of the rotation-vector rows interpolates their
components independently, off the geodesic in general: :meth:`Trajectory.bind` measures by how
much and records a warning above :data:`GEODESIC_WARN_RAD`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rakcd.errors import RakcdError
from rakcd.core.lie import rot, rotation_vector, rotvec_rate_times, rotvec_to_matrix
from rakcd.core.motion.blends import BlendedPath
from rakcd.core.motion.spline import ClampedCubicSpline
from rakcd.core.motion.timelaw import TimeLaw

TWO_PI = 2.0 * math.pi
#: a cycloidal move of the rotation-vector rows that leaves the geodesic by more warns (rad)
GEODESIC_WARN_RAD = math.radians(0.1)


class TrajectoryError(RakcdError, ValueError):
    """A trajectory description is invalid."""


def cycloid(v: float, tau: float) -> tuple[float, float]:
    """Cycloidal blend g(v) of eq 41 and its derivative dg/dv.

    g(v) = v/tau - sin(2 pi v / tau) / (2 pi) for 0 <= v <= tau, 1 after, 0 before.
    """
    if v <= 0.0:
        return 0.0, 0.0
    if v >= tau:
        return 1.0, 0.0
    x = TWO_PI * v / tau
    return v / tau - math.sin(x) / TWO_PI, (1.0 - math.cos(x)) / tau


def cycloid_many(v: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cycloid` over an array of v."""
    v = np.asarray(v, dtype=float)
    x = TWO_PI * v / tau
    g = np.where(v <= 0, 0.0, np.where(v >= tau, 1.0, v / tau - np.sin(x) / TWO_PI))
    dg = np.where((v <= 0) | (v >= tau), 0.0, (1.0 - np.cos(x)) / tau)
    return g, dg


@dataclass
class Cycloidal:
    """Point-to-point cycloidal move of some posture rows (eqs 40-42).

    X_row(t) = start + (goal - start) g(t - t0) with g of eq 41, tau = ``duration`` (s).
    ``goal`` is absolute (SI) when ``absolute`` is true, else a displacement from the start.
    The start is the row's value at the end of the previous segments on that row. With
    ``tool_rows`` (the three rotation-vector rows of the tool's orientation) the rows are a
    position and ``goal`` a displacement in the tool's frame at the segment's start:
    R_0 goal in the base frame.
    """

    rows: list[int]
    goal: np.ndarray
    duration: float
    t0: float = 0.0
    absolute: bool = True
    tool_rows: list[int] | None = None

    def end_time(self) -> float:
        return self.t0 + self.duration


@dataclass
class SpiralCircle:
    """Tilted spiral-circle of Example 2 (eqs 45-47) on 3 position rows and 3 orientation rows.

    p(t) = R2(phi2) R1(phi1) (r sin(2 pi t d / tau), r cos(2 pi t d / tau), 0),
    X_d(t) = X(0) + (p(t), q) g(4t) with g of eq 41 (tau = ``period``), q = X_o(inf) - X_o(0).
    ``phi1`` carries the sign correction of eq 45 (docs/PAPER_NOTES.md, Example 2; default -35 deg).
    """

    position_rows: list[int]
    orientation_rows: list[int]
    radius: float = 0.3
    period: float = 5.0
    phi1: float = math.radians(-35.0)
    phi2: float = math.radians(20.0)
    direction: int = -1
    orientation_goal: np.ndarray | None = None   # X_o(inf) absolute (rad); None -> no change
    spiral_speed: float = 4.0
    t0: float = 0.0

    def rotation(self) -> np.ndarray:
        c1, s1 = math.cos(self.phi1), math.sin(self.phi1)
        c2, s2 = math.cos(self.phi2), math.sin(self.phi2)
        R1 = np.array([[1, 0, 0], [0, c1, -s1], [0, s1, c1]])
        R2 = np.array([[c2, 0, s2], [0, 1, 0], [-s2, 0, c2]])
        return R2 @ R1

    def end_time(self) -> float:
        return self.t0 + self.period / self.spiral_speed


@dataclass
class Sampled:
    """Time-stamped samples of some rows, interpolated by a C2 cubic spline (value and derivative).

    ``values`` (SI, shape (k, len(rows))) are displacements from X(0) unless ``absolute``.
    Before the first sample the first value is held, after the last the last one.
    """

    rows: list[int]
    times: np.ndarray
    values: np.ndarray
    absolute: bool = False

    def __post_init__(self) -> None:
        if len(self.times) < 2:
            raise TrajectoryError("a sampled trajectory needs at least 2 samples")
        if np.any(np.diff(self.times) <= 0):
            i = int(np.argmax(np.diff(self.times) <= 0)) + 1
            raise TrajectoryError(f"sample times must increase strictly (sample {i + 1}: t = {self.times[i]} s)")
        # 'clamped' ends: the arm starts and ends at rest (rakcd/core/motion/spline.py).
        self.spline = ClampedCubicSpline(self.times, self.values)

    def end_time(self) -> float:
        return float(self.times[-1])


@dataclass
class Rotation:
    """A turn of ``angle`` (rad) about the unit ``axis`` along the geodesic of SO(3), with the
    profile g of eq 41 (tau = ``duration``), of the rotation-vector rows ``rows``:

        R(t) = rot(g(t - t0) angle, a) R_0,   dphi/dt = L(phi) a angle dg/dt

    with R_0 the orientation at the segment's start, a = ``axis`` in the base frame, or R_0 axis
    when ``frame`` is "tool" (a turn about the tool's own axis keeps that axis where it is), and
    L the rate matrix of the rotation vector (:func:`rakcd.core.lie.rotvec_rate_times`). phi is
    kept on the branch continuous with the start's.
    """

    rows: list[int]
    axis: np.ndarray
    angle: float
    duration: float
    frame: str = "base"
    t0: float = 0.0

    def end_time(self) -> float:
        return self.t0 + self.duration

    def world_axis(self, phi0: np.ndarray) -> np.ndarray:
        """The axis in the base frame for the start orientation ``phi0``."""
        a = np.asarray(self.axis, dtype=float)
        return rotvec_to_matrix(phi0) @ a if self.frame == "tool" else a


@dataclass
class WaypointPath:
    """The tool through absolute poses: ``paths[j]`` timed by ``laws[j]``, one after the other
    from ``t0`` (s), each from rest to rest (a path stops where the next one starts), on the
    position rows ``rows[:3]`` and, when ``rows`` has 6, the rotation-vector rows ``rows[3:]``:

        p(t) = p(s(t)),  dp/dt = p'(s) s',   phi(t) = log R(s(t)),  dphi/dt = L(phi) W(s) s'

    (L the rate matrix of the rotation vector, :func:`rakcd.core.lie.rotvec_rate_times`). Before
    ``t0`` it holds the first pose, after its end the last; phi is kept on the branch continuous
    with the start's, followed through the grid points of the time laws.
    """

    rows: list[int]
    paths: list[BlendedPath]
    laws: list[TimeLaw]
    t0: float = 0.0

    def __post_init__(self) -> None:
        starts = np.cumsum([0.0] + [law.duration for law in self.laws])
        self._starts = self.t0 + starts
        self._branches: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def end_time(self) -> float:
        return float(self._starts[-1])

    @property
    def oriented(self) -> bool:
        """Whether it drives the orientation rows too."""
        return len(self.rows) == 6

    def _at(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, dp/dt, R, w) at times ``ts`` (s): position (m), velocity (m/s), orientation and
        angular velocity (rad/s, base frame)."""
        j = np.clip(np.searchsorted(self._starts, ts, side="right") - 1, 0, len(self.paths) - 1)
        k = len(ts)
        p, dp, R, w = np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3, 3)), np.empty((k, 3))
        for n, (path, law) in enumerate(zip(self.paths, self.laws)):
            on = j == n
            if not on.any():
                continue
            s, sd, _ = law.at(ts[on] - self._starts[n])
            at = path.at(s)
            p[on], dp[on], R[on], w[on] = at.p, at.dp * sd[:, None], at.R, at.w * sd[:, None]
        return p, dp, R, w

    def _branch_table(self, phi0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times (s) and rotation vectors on the branch continuous with ``phi0`` along the path,
        at the time laws' grid points (a pure function of ``phi0``, kept)."""
        key = np.asarray(phi0, dtype=float).tobytes()
        if key not in self._branches:
            times = np.concatenate([start + law.times for start, law in zip(self._starts, self.laws)])
            _, _, R, _ = self._at(times)
            phis = np.empty((len(times), 3))
            ref = np.asarray(phi0, dtype=float)
            for i in range(len(times)):
                ref = phis[i] = nearest_branch(rotation_vector(R[i]), ref)
            self._branches[key] = (times, phis)
        return self._branches[key]

    def end_rows(self, phi0: np.ndarray) -> np.ndarray:
        """The rows' values (SI) at the end: the last position, and its rotation vector on the
        branch followed from ``phi0`` (the orientation rows' value at the start)."""
        p = self.paths[-1].positions[-1]
        if not self.oriented:
            return p.copy()
        return np.concatenate([p, self._branch_table(phi0)[1][-1]])

    def rows_at(self, phi0: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X_d and dX_d/dt of the rows (SI, (len(ts), len(rows))) at times ``ts`` (s)."""
        ts = np.clip(np.asarray(ts, dtype=float), self.t0, self.end_time())
        p, dp, R, w = self._at(ts)
        if not self.oriented:
            return p, dp
        times, phis = self._branch_table(phi0)
        ref = phis[np.clip(np.searchsorted(times, ts, side="right") - 1, 0, len(times) - 1)]
        phi = np.array([nearest_branch(rotation_vector(R[i]), ref[i]) for i in range(len(ts))])
        dphi = np.array([rotvec_rate_times(phi[i], w[i]) for i in range(len(ts))])
        return np.concatenate([p, phi], axis=1), np.concatenate([dp, dphi], axis=1)


def nearest_branch(phi: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The rotation vector of the same rotation as ``phi`` nearest to ``ref``: (theta + 2 pi n) u."""
    theta = float(np.linalg.norm(phi))
    if theta < 1e-12:
        return phi.copy()
    u = phi / theta
    best = phi
    for n in (-1, 1):
        cand = (theta + TWO_PI * n) * u
        if np.linalg.norm(cand - ref) < np.linalg.norm(best - ref):
            best = cand
    return best


def turned(phi0: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation vector of rot(angle, axis) exp(phi0) on the branch continuous with ``phi0``:
    the turn followed from ``phi0`` in steps of at most 45 deg (a pure function of its arguments,
    so X_d is the same however the times are split into blocks)."""
    R0 = rotvec_to_matrix(phi0)
    steps = max(1, int(math.ceil(abs(angle) / (math.pi / 4))))
    p = np.asarray(phi0, dtype=float)
    for j in range(1, steps + 1):
        p = nearest_branch(rotation_vector(rot(angle * j / steps, axis) @ R0), p)
    return p


def geodesic_deviation(phi0: np.ndarray, phi1: np.ndarray, samples: int = 65) -> float:
    """Largest angle (rad) between the orientations of a componentwise interpolation of the
    rotation vector from ``phi0`` to ``phi1`` and the geodesic between the same two orientations
    at the same fraction of the way."""
    R0, R1 = rotvec_to_matrix(phi0), rotvec_to_matrix(phi1)
    step = rotation_vector(R1 @ R0.T)
    worst = 0.0
    for s in np.linspace(0.0, 1.0, samples):
        R_lin = rotvec_to_matrix(phi0 + s * (phi1 - phi0))
        R_geo = rotvec_to_matrix(s * step) @ R0
        worst = max(worst, float(np.linalg.norm(rotation_vector(R_lin @ R_geo.T))))
    return worst


Segment = Cycloidal | SpiralCircle | Sampled | Rotation | WaypointPath


class Trajectory:
    """A stack of segments over the posture rows; evaluates X_d(t) and dX_d/dt.

    Rows not driven by any segment hold their initial value X(0).
    """

    def __init__(self, segments: list[Segment], m: int, rotation_rows: tuple[int, ...] = ()) -> None:
        """``rotation_rows``: the three rows of the tool's rotation vector (rx, ry, rz), if any."""
        self.segments = list(segments)
        self.m = m
        self.rotation_rows = tuple(rotation_rows)
        self.x0 = np.zeros(m)
        self._starts: list[np.ndarray] = []
        #: what :meth:`bind` found worth saying (a move off the geodesic), one sentence each
        self.warnings: list[str] = []

    def bind(self, x0: np.ndarray) -> None:
        """Fix the initial posture X(0) (SI) and the start value of every segment."""
        self.x0 = np.array(x0, dtype=float)
        current = self.x0.copy()
        self._starts = []
        self.warnings = []
        order = sorted(range(len(self.segments)), key=lambda i: getattr(self.segments[i], "t0", 0.0))
        for i in order:
            seg = self.segments[i]
            self._starts.append(current.copy())
            if isinstance(seg, Cycloidal):
                goal = self._goal(seg, current)
                if seg.tool_rows is None:
                    self._check_geodesic(i, seg, current, goal)
                current[seg.rows] = goal
            elif isinstance(seg, Rotation):
                phi0 = current[seg.rows]
                current[seg.rows] = turned(phi0, seg.world_axis(phi0), seg.angle)
            elif isinstance(seg, SpiralCircle):
                if seg.orientation_goal is not None:
                    current[seg.orientation_rows] = seg.orientation_goal
            elif isinstance(seg, Sampled):
                last = seg.values[-1]
                current[seg.rows] = last if seg.absolute else self.x0[seg.rows] + last
            elif isinstance(seg, WaypointPath):
                current[seg.rows] = seg.end_rows(current[seg.rows[3:]])
        self.segments = sorted(self.segments, key=lambda s: getattr(s, "t0", 0.0))

    @staticmethod
    def _goal(seg: Cycloidal, current: np.ndarray) -> np.ndarray:
        """A cycloidal segment's absolute goal (SI) from the rows' values at its start."""
        if seg.tool_rows is not None:     # a displacement in the tool's frame at the start
            return current[seg.rows] + rotvec_to_matrix(current[seg.tool_rows]) @ seg.goal
        return seg.goal if seg.absolute else current[seg.rows] + seg.goal

    def _check_geodesic(self, i: int, seg: Cycloidal, start: np.ndarray, goal: np.ndarray) -> None:
        rows = [r for r in self.rotation_rows if r in seg.rows]
        if len(rows) == 0 or len(self.rotation_rows) != 3:
            return
        rr = list(self.rotation_rows)
        phi0 = start[rr]
        phi1 = phi0.copy()
        for r in rows:
            phi1[rr.index(r)] = goal[seg.rows.index(r)]
        dev = geodesic_deviation(phi0, phi1)
        if dev > GEODESIC_WARN_RAD:
            self.warnings.append(
                f"trajectory[{i}] moves the rotation-vector rows one by one: its orientation leaves "
                f"the shortest rotation between its ends by up to {math.degrees(dev):.2f} deg; a "
                f"rotate segment (about a base or tool axis) stays on it")

    def end_time(self) -> float:
        """Time (s) after which X_d is constant."""
        return max((s.end_time() for s in self.segments), default=0.0)

    def evaluate_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X_d and dX_d/dt (SI) at many times at once, shape (len(ts), m); same values as :meth:`evaluate`."""
        ts = np.asarray(ts, dtype=float)
        k = len(ts)
        xd = np.tile(self.x0, (k, 1))
        xdd = np.zeros((k, self.m))
        for seg, start in zip(self.segments, self._starts):
            if isinstance(seg, Cycloidal):
                s = start[seg.rows]
                goal = self._goal(seg, start)
                v = ts - seg.t0
                g, dg = cycloid_many(v, seg.duration)
                on = ts >= seg.t0
                xd[np.ix_(on, seg.rows)] = s + np.outer(g[on], goal - s)
                xdd[np.ix_(on, seg.rows)] = np.outer(dg[on], goal - s)
            elif isinstance(seg, SpiralCircle):
                g, dg = cycloid_many(seg.spiral_speed * (ts - seg.t0), seg.period)
                dg = dg * seg.spiral_speed
                w = TWO_PI * seg.direction / seg.period
                tt = ts - seg.t0
                c = np.column_stack([seg.radius * np.sin(w * tt), seg.radius * np.cos(w * tt), np.zeros(k)])
                dc = np.column_stack([seg.radius * w * np.cos(w * tt), -seg.radius * w * np.sin(w * tt), np.zeros(k)])
                Rm = seg.rotation()
                p, dp = c @ Rm.T, dc @ Rm.T
                pr = seg.position_rows
                xd[:, pr] = start[pr] + p * g[:, None]
                xdd[:, pr] = dp * g[:, None] + p * dg[:, None]
                if seg.orientation_goal is not None:
                    orr = seg.orientation_rows
                    qv = seg.orientation_goal - start[orr]
                    xd[:, orr] = start[orr] + np.outer(g, qv)
                    xdd[:, orr] = np.outer(dg, qv)
            elif isinstance(seg, Rotation):
                on = ts >= seg.t0
                if on.any():
                    xd[np.ix_(on, seg.rows)], xdd[np.ix_(on, seg.rows)] = \
                        self._rotation_rows(seg, start[seg.rows], ts[on] - seg.t0)
            elif isinstance(seg, Sampled):
                tc = np.clip(ts, seg.times[0], seg.times[-1])
                base = 0.0 if seg.absolute else self.x0[seg.rows]
                value, slope = seg.spline.value_and_slope(tc)
                xd[:, seg.rows] = base + value
                inside = (ts > seg.times[0]) & (ts < seg.times[-1])
                xdd[:, seg.rows] = np.where(inside[:, None], slope, 0.0)
            elif isinstance(seg, WaypointPath):
                xd[:, seg.rows], xdd[:, seg.rows] = seg.rows_at(start[seg.rows[3:]], ts)
        return xd, xdd

    @staticmethod
    def _rotation_rows(seg: Rotation, phi0: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """phi(t), dphi/dt of a :class:`Rotation` at times ``v`` after its start (s)."""
        g, dg = cycloid_many(v, seg.duration)
        a = seg.world_axis(phi0)
        phi = np.empty((len(v), 3))
        dphi = np.empty((len(v), 3))
        for k in range(len(v)):
            p = turned(phi0, a, g[k] * seg.angle)
            phi[k] = p
            dphi[k] = rotvec_rate_times(p, a * (seg.angle * dg[k]))
        return phi, dphi

    def evaluate(self, t: float, xd: np.ndarray, xd_dot: np.ndarray) -> None:
        """Write X_d(t) and dX_d/dt(t) (SI) into the preallocated ``xd`` and ``xd_dot``.

        The same equations as :meth:`evaluate_many`, at one time (the daemon's off-grid path after
        a hold or a time-scaled stop; on the period grid runs take X_d from evaluate_many blocks).
        """
        a, b = self.evaluate_many(np.array([t]))
        xd[:] = a[0]
        xd_dot[:] = b[0]
