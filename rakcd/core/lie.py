"""SO(3), once: skew, exp (Rodrigues, eq 51), log (eqs 55-57 and by quaternion), the rotation-vector
rate L(phi), the left Jacobian J_l(phi) and the quaternion helpers. Angles rad.

The equivalent-axis (axis-angle) vector phi = theta * k of a rotation matrix R follows the
paper's appendix, with every branch: the general case, theta near 0 and theta near pi.

:func:`rotation_vector` is the same quantity computed through a unit quaternion (Shepperd's
method, then theta = 2 atan2(|v|, w)): accurate to machine precision at every angle, including
theta = pi, where the appendix formulas lose digits. :func:`rotation_error` (log of R_d R^T) and
:func:`left_jacobian` serve the rotation-vector orientation task (:mod:`rakcd.core.tasks.rotation_vector`).

Every small-angle series here (exp, L(phi), J_l(phi), the quaternion of phi) switches at one
threshold, :data:`SERIES_BELOW`; the compiled kernels (rakcd/compiled/_kernels.c) carry the same
value and :data:`EPS` (tests/unit/test_kernels_args.py holds them equal).
Functions named ``..._rows`` and ``..._times`` work on plain floats (a few us, for the per-cycle
paths); the matrix forms are built from them.
"""

from __future__ import annotations

import math

import numpy as np

#: epsilon of eqs 56-57 (rad): below it omega = 1/2; within it of pi the near-pi branch is used.
EPS = 1e-6

#: angle (rad) below which the closed forms of exp, L(phi), J_l(phi) and the quaternion of phi give
#: way to their series (the closed forms cancel: ~eps / theta^2 relative; the series' first dropped
#: term is theta^4 / 30240 or smaller: both below 1e-16 here)
SERIES_BELOW = 1e-4


def skew(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric S(a) with S(a) b = a x b (eq 51)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rodrigues(x: float, y: float, z: float, s: float, v: float) -> np.ndarray:
    """I + s S(u) + v S(u)^2 for u = (x, y, z), with S(u)^2 = u u^T - |u|^2 I."""
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return np.array([[1.0 - v * (yy + zz), v * xy - s * z, v * xz + s * y],
                     [v * xy + s * z, 1.0 - v * (xx + zz), v * yz - s * x],
                     [v * xz - s * y, v * yz + s * x, 1.0 - v * (xx + yy)]])


def rot(theta: float, axis: np.ndarray) -> np.ndarray:
    """Rotation by ``theta`` (rad) about unit ``axis``: c I + (1 - c) a a^T + s S(a) (eq 51)."""
    x, y, z = float(axis[0]), float(axis[1]), float(axis[2])
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    xy, xz, yz = x * y, x * z, y * z
    return np.array([[c + v * (x * x), v * xy - s * z, v * xz + s * y],
                     [v * xy + s * z, c + v * (y * y), v * yz - s * x],
                     [v * xz - s * y, v * yz + s * x, c + v * (z * z)]])


def rotvec_to_matrix(phi: np.ndarray) -> np.ndarray:
    """exp(S(phi)): the rotation matrix of the rotation vector ``phi`` (rad), any angle.

    :func:`rot` (eq 51) about k = phi / theta by theta; below :data:`SERIES_BELOW`,
    I + (1 - theta^2/6) S(phi) + (1/2 - theta^2/24) S(phi)^2.
    """
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    t2 = x * x + y * y + z * z
    t = math.sqrt(t2)
    if t < SERIES_BELOW:
        return _rodrigues(x, y, z, 1.0 - t2 / 6.0, 0.5 - t2 / 24.0)
    return rot(t, (x / t, y / t, z / t))


def equivalent_axis(R: np.ndarray, eps: float = EPS) -> np.ndarray:
    """Equivalent-axis vector phi = theta k (rad) of rotation matrix ``R`` (eqs 55-57).

    theta = acos((r11 + r22 + r33 - 1) / 2)                                  (55)
    phi = omega (r32 - r23, r13 - r31, r21 - r12), theta <= pi - eps          (56)
    omega = theta / (2 sin theta) for eps < theta, 1/2 for theta <= eps       (57)
    For theta > pi - eps the near-pi branch with u_i = sqrt((r_ii + 1) / 2) is used
    (the printed text calls all three u1; they are u1, u2, u3).
    """
    r11, r12, r13 = R[0, 0], R[0, 1], R[0, 2]
    r21, r22, r23 = R[1, 0], R[1, 1], R[1, 2]
    r31, r32, r33 = R[2, 0], R[2, 1], R[2, 2]
    c = 0.5 * (r11 + r22 + r33 - 1.0)
    theta = math.acos(min(1.0, max(-1.0, c)))
    if theta <= math.pi - eps:
        omega = 0.5 if theta <= eps else theta / (2.0 * math.sin(theta))
        return np.array([omega * (r32 - r23), omega * (r13 - r31), omega * (r21 - r12)])
    u1 = math.sqrt(max(0.0, (r11 + 1.0) / 2.0))
    u2 = math.sqrt(max(0.0, (r22 + 1.0) / 2.0))
    u3 = math.sqrt(max(0.0, (r33 + 1.0) / 2.0))
    if abs(u1) > eps:
        k = (u1, r12 / (2 * u1), r13 / (2 * u1))
    elif abs(u2) > eps:
        k = (r21 / (2 * u2), u2, r23 / (2 * u2))
    else:
        k = (r31 / (2 * u3), r32 / (2 * u3), u3)
    return theta * np.array(k)


def rotvec_rate_coef(t2: float) -> float:
    """c of L(phi) = I - S(phi)/2 + c S(phi)^2, for theta^2 = |phi|^2 = ``t2`` (rad^2).

    c = 1/theta^2 - cot(theta/2) / (2 theta)  (= 1/theta^2 - (1 + cos theta) / (2 theta sin theta)),
    finite up to theta < 2 pi; 1/12 + theta^2/720 below :data:`SERIES_BELOW`.
    """
    t = math.sqrt(t2)
    if t < SERIES_BELOW:
        return 1.0 / 12.0 + t2 / 720.0
    h = 0.5 * t
    return 1.0 / t2 - math.cos(h) / (2.0 * t * math.sin(h))


def rotvec_rate_rows(phi: np.ndarray) -> list[list[float]]:
    """L(phi) (:func:`rotvec_rate_matrix`) as 3 rows of plain floats."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    t2 = x * x + y * y + z * z
    c = rotvec_rate_coef(t2)
    return [[1.0 + c * (x * x - t2), 0.5 * z + c * x * y, -0.5 * y + c * x * z],
            [-0.5 * z + c * x * y, 1.0 + c * (y * y - t2), 0.5 * x + c * y * z],
            [0.5 * y + c * x * z, -0.5 * x + c * y * z, 1.0 + c * (z * z - t2)]]


def rotvec_rate_matrix(phi: np.ndarray) -> np.ndarray:
    """Matrix L(phi) with d(phi)/dt = L(phi) omega for a world-frame angular velocity omega.

    L = I - 1/2 S(phi) + c S(phi)^2 (c: :func:`rotvec_rate_coef`), the inverse of the left
    Jacobian of SO(3). Used for the exact derivative of the equivalent-axis vector (the
    orientation task's "exact" Jacobian) and for the live runner's d(phi_d)/dt.
    """
    return np.array(rotvec_rate_rows(phi))


def rotvec_rate_times(phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """L(phi) w = J_l(phi)^-1 w (rad/s -> d(phi)/dt) in plain floats: w - phi x w / 2 + c phi x (phi x w)."""
    px, py, pz = float(phi[0]), float(phi[1]), float(phi[2])
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    c = rotvec_rate_coef(px * px + py * py + pz * pz)
    cx, cy, cz = py * wz - pz * wy, pz * wx - px * wz, px * wy - py * wx
    dx, dy, dz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
    return np.array([wx - 0.5 * cx + c * dx, wy - 0.5 * cy + c * dy, wz - 0.5 * cz + c * dz])


def matrix_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of rotation matrix ``R`` (Shepperd's method).

    The largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2 (trace and diagonal) picks the square root taken, so
    no branch divides by a small number.
    """
    r11, r12, r13 = float(R[0, 0]), float(R[0, 1]), float(R[0, 2])
    r21, r22, r23 = float(R[1, 0]), float(R[1, 1]), float(R[1, 2])
    r31, r32, r33 = float(R[2, 0]), float(R[2, 1]), float(R[2, 2])
    tr = r11 + r22 + r33
    if not math.isfinite(tr):
        return math.nan, math.nan, math.nan, math.nan     # a diverged run: propagate, do not raise
    if tr >= r11 and tr >= r22 and tr >= r33:
        s = 2.0 * math.sqrt(max(0.0, 1.0 + tr))
        w, x, y, z = 0.25 * s, (r32 - r23) / s, (r13 - r31) / s, (r21 - r12) / s
    elif r11 >= r22 and r11 >= r33:
        s = 2.0 * math.sqrt(max(0.0, 1.0 + r11 - r22 - r33))
        w, x, y, z = (r32 - r23) / s, 0.25 * s, (r12 + r21) / s, (r13 + r31) / s
    elif r22 >= r33:
        s = 2.0 * math.sqrt(max(0.0, 1.0 - r11 + r22 - r33))
        w, x, y, z = (r13 - r31) / s, (r12 + r21) / s, 0.25 * s, (r23 + r32) / s
    else:
        s = 2.0 * math.sqrt(max(0.0, 1.0 - r11 - r22 + r33))
        w, x, y, z = (r21 - r12) / s, (r13 + r31) / s, (r23 + r32) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    return _canonical(w / norm, x / norm, y / norm, z / norm)


#: |w| below which a quaternion is taken as a rotation of exactly pi (angle within ~2e-12 rad of it)
HALF_TURN_W = 1e-12


def _canonical(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """q or -q: w >= 0, and at a half turn (|w| < HALF_TURN_W, where rounding picks the sign) the axis
    component largest in magnitude positive, so theta k at 180 deg does not depend on rounding."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    if w < HALF_TURN_W:
        big = max((x, y, z), key=abs)
        if big < 0.0:
            w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector theta k (rad), 0 <= theta <= pi, of rotation matrix ``R`` (the SO(3) log).

    Equals :func:`equivalent_axis` (eqs 55-57) wherever that is well conditioned; at theta = pi
    (either sign of k names the same rotation) the component of k largest in magnitude is positive.
    """
    w, x, y, z = matrix_to_quaternion(R)
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        return np.array([2.0 * x, 2.0 * y, 2.0 * z])        # theta ~ 2 sin(theta/2)
    theta = 2.0 * math.atan2(sin_half, w)
    f = theta / sin_half
    return np.array([f * x, f * y, f * z])


def rotation_error(R_d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Orientation error e = log(R_d R^T) (rad, world frame): the rotation that takes R to R_d.

    |e| is the angle between the two orientations (at most pi); e is continuous in R except where
    that angle is exactly pi, far from any tracked pose.
    """
    return rotation_vector(R_d @ R.T)


def _left_jacobian_coefs(t2: float) -> tuple[float, float]:
    """(a, b) of J_l = I + a S(phi) + b S(phi)^2 for theta^2 = ``t2``: (1 - cos theta)/theta^2 (as
    2 sin^2(theta/2)/theta^2) and (theta - sin theta)/theta^3; 1/2 - theta^2/24 and 1/6 - theta^2/120
    below :data:`SERIES_BELOW`."""
    t = math.sqrt(t2)
    if t < SERIES_BELOW:
        return 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    h = math.sin(0.5 * t) / t
    return 2.0 * h * h, (t - math.sin(t)) / (t2 * t)


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(phi) of SO(3): omega = J_l(phi) d(phi)/dt for R = exp(phi), omega in world frame.

    J_l = I + (1 - cos theta) / theta^2 S(phi) + (theta - sin theta) / theta^3 S(phi)^2, the inverse
    of :func:`rotvec_rate_matrix`. Invertible for theta < 2 pi: at theta = pi, where the
    equivalent-axis rates of eqs 55-57 blow up, it is regular (det J_l = 2 (1 - cos theta) / theta^2).
    """
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a, b = _left_jacobian_coefs(x * x + y * y + z * z)
    return _rodrigues(x, y, z, a, b)


def rotvec_to_quaternion(phi: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of the rotation vector ``phi`` (rad): (cos(theta/2), sin(theta/2) k)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    theta = math.sqrt(x * x + y * y + z * z)
    half = 0.5 * theta
    f = math.sin(half) / theta if theta >= SERIES_BELOW else 0.5 - theta * theta / 48.0
    return math.cos(half), f * x, f * y, f * z


def quaternion_to_rotvec(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation vector (rad, angle in [0, pi]) of a unit quaternion; q and -q give the same."""
    w, x, y, z = _canonical(w, x, y, z)
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        return np.array([2.0 * x, 2.0 * y, 2.0 * z])
    f = 2.0 * math.atan2(sin_half, w) / sin_half
    return np.array([f * x, f * y, f * z])


def rotvec_error(phi_d: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """log(exp(phi_d) exp(phi)^T) (rad): :func:`rotation_error` of two rotation vectors, via quaternions.

    q_e = q_d conj(q); the same value as the matrix route to rounding, in plain floats (a few us).
    """
    w1, x1, y1, z1 = rotvec_to_quaternion(phi_d)
    w2, x2, y2, z2 = rotvec_to_quaternion(phi)
    # (w1, v1) (w2, -v2) = (w1 w2 + v1.v2, w2 v1 - w1 v2 - v1 x v2)
    w = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    x = w2 * x1 - w1 * x2 - (y1 * z2 - z1 * y2)
    y = w2 * y1 - w1 * y2 - (z1 * x2 - x1 * z2)
    z = w2 * z1 - w1 * z2 - (x1 * y2 - y1 * x2)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return quaternion_to_rotvec(w / n, x / n, y / n, z / n)


def left_jacobian_times(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J_l(phi) v (:func:`left_jacobian`) in plain floats: v + a phi x v + b phi x (phi x v)."""
    px, py, pz = float(phi[0]), float(phi[1]), float(phi[2])
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    a, b = _left_jacobian_coefs(px * px + py * py + pz * pz)
    cx, cy, cz = py * vz - pz * vy, pz * vx - px * vz, px * vy - py * vx
    dx, dy, dz = py * cz - pz * cy, pz * cx - px * cz, px * cy - py * cx
    return np.array([vx + a * cx + b * dx, vy + a * cy + b * dy, vz + a * cz + b * dz])


# ----------------------------------------------------------------------------- many at once
# The same maps on stacks of k rotations (numpy over the first axis), for the service's
# telemetry blocks: SI, rad; a row with a NaN gives NaN.

#: per Shepperd case (trace, r11, r22, r33 largest): the signs of r11, r22, r33 in 4 q_i^2
_SHEPPERD_SIGNS = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])


def quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices ``R`` (shape (k, 3, 3)) by
    Shepperd's method (:func:`matrix_to_quaternion`, without its half-turn sign rule), shape (k, 4)."""
    r = np.asarray(R, dtype=float).reshape(-1, 9).T
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
    dg = np.stack([r11, r22, r33])
    pick = np.argmax(np.vstack([dg.sum(axis=0), dg]), axis=0)
    k = np.arange(r.shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 2.0 * np.sqrt(np.maximum(0.0, 1.0 + np.einsum("ij,ji->i", _SHEPPERD_SIGNS[pick], dg)))
        a, b, c = r32 - r23, r13 - r31, r21 - r12
        d, e, f = r12 + r21, r13 + r31, r23 + r32
        q4 = 0.25 * s
        a, b, c, d, e, f = a / s, b / s, c / s, d / s, e / s, f / s
        cand = np.array([[q4, a, b, c], [a, q4, d, e], [b, d, q4, f], [c, e, f, q4]])
        q = cand[pick, :, k]                 # the picked case's q_i = s/4, the others over s
        q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
        return q / np.linalg.norm(q, axis=1, keepdims=True)


def quaternions_to_rotvecs(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad, angle in [0, pi]) of unit quaternions ``q`` (shape (k, 4)), (k, 3)."""
    q = np.asarray(q, dtype=float) * np.where(np.asarray(q)[:, :1] < 0.0, -1.0, 1.0)
    v = q[:, 1:]
    sin_half = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(sin_half < 1e-12, 2.0, 2.0 * np.arctan2(sin_half, q[:, 0]) / sin_half)
    return f[:, None] * v


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """:func:`rotation_vector` of each of ``R`` (shape (k, 3, 3)), shape (k, 3) (rad). At exactly
    a half turn the axis's sign may be the other (both name the rotation)."""
    return quaternions_to_rotvecs(quaternions(R))


def rotvec_quaternions(phi: np.ndarray) -> np.ndarray:
    """:func:`rotvec_to_quaternion` of each row of ``phi`` (rad, shape (k, 3)), shape (k, 4)."""
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(theta >= SERIES_BELOW, np.sin(0.5 * theta) / theta, 0.5 - theta * theta / 48.0)
    return np.column_stack([np.cos(0.5 * theta), f[:, None] * phi])


def rotvec_errors(phi_d: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """:func:`rotvec_error` of each row pair (rad, shape (k, 3)): log(exp(phi_d) exp(phi)^T)."""
    q1, q2 = rotvec_quaternions(phi_d), rotvec_quaternions(phi)
    w1, v1 = q1[:, 0], q1[:, 1:]
    w2, v2 = q2[:, 0], q2[:, 1:]
    w = w1 * w2 + np.einsum("ij,ij->i", v1, v2)
    v = w2[:, None] * v1 - w1[:, None] * v2 - np.cross(v1, v2)
    q = np.column_stack([w, v])
    return quaternions_to_rotvecs(q / np.linalg.norm(q, axis=1, keepdims=True))
