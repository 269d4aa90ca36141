"""Rotation utilities: Rodrigues rotation (eq 51) and the equivalent-axis vector (eqs 55-57).

The equivalent-axis (axis-angle) vector phi = theta * k of a rotation matrix R follows the
paper's appendix, with every branch: the general case, theta near 0 and theta near pi.
"""

from __future__ import annotations

import math

import numpy as np

#: epsilon of eqs 56-57 (rad): below it omega = 1/2; within it of pi the near-pi branch is used.
EPS = 1e-6


def skew(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric S(a) with S(a) b = a x b (eq 51)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rot(theta: float, axis: np.ndarray) -> np.ndarray:
    """Rotation by ``theta`` (rad) about unit ``axis``: c I + (1 - c) a a^T + s S(a) (eq 51)."""
    c, s = math.cos(theta), math.sin(theta)
    a = np.asarray(axis, dtype=float)
    return c * np.eye(3) + (1.0 - c) * np.outer(a, a) + s * skew(a)


def rotvec_to_matrix(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the equivalent-axis vector ``phi`` (rad)."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    if theta < 1e-12:
        return np.eye(3) + skew(phi)
    return rot(theta, phi / theta)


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


def rotvec_rate_matrix(phi: np.ndarray) -> np.ndarray:
    """Matrix L(phi) with d(phi)/dt = L(phi) omega for a world-frame angular velocity omega.

    L = I - 1/2 S(phi) + (1/theta^2 - (1 + cos theta) / (2 theta sin theta)) S(phi)^2,
    the inverse of the left Jacobian of SO(3). Used for the exact derivative of the
    equivalent-axis vector (the orientation task's "exact" Jacobian).
    """
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    S = skew(phi)
    if theta < 1e-6:
        coef = 1.0 / 12.0 + theta * theta / 720.0
    else:
        coef = 1.0 / theta**2 - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    return np.eye(3) - 0.5 * S + coef * (S @ S)
