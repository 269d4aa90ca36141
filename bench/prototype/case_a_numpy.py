"""An independent plain-numpy prototype of the paper's Example 1, Case A (Tarokh & Zuck,
section 4.1.1), imports nothing of rakcd: the baseline the start-up of ``rakc sim`` is compared
with (bench/bench_sim_startup.py).

The modified PUMA (joints 1-5, a 250 mm link beyond the plate) as standard DH parameters (the
appendix's, mm), the tip's position and the elbow height as the tasks (m = 4 of n = 5), the
joint-limit criterion in the null space (eq 44), the adaptive PI controller (eqs 32-34, 39) with
the damped pseudoinverse of eq 37 (beta of eq 38) recomputed every 100 ms and used one period of
it late. Jacobian by central differences. Prints the largest tracking error per row (mm).
"""

import math
import sys

import numpy as np

A = [0.0, 0.432, -0.0203, 0.0, 0.0]
ALPHA = [-math.pi / 2, 0.0, math.pi / 2, -math.pi / 2, math.pi / 2]
D = [0.0, 0.1491, 0.0, 0.432, 0.0]
TIP = np.array([0.0, 0.0, 0.0572 + 0.250])      # plate and extra link along z5
Q_MIN = np.radians([-160, -223, -48, -110, -100])
Q_MAX = np.radians([160, 43, 236, 170, 100])
T, TJ, DURATION = 0.002, 0.1, 3.0
ALPHA_I, SIGMA, BETA0, W0, GAMMA = 1.0e9, 0.7, 0.007, 0.015, 1.0


def posture(q):
    """x, y, z of the tip and the elbow height h (m)."""
    m = np.eye(4)
    h = 0.0
    for i in range(5):
        ct, st, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(ALPHA[i]), math.sin(ALPHA[i])
        m = m @ np.array([[ct, -st * ca, st * sa, A[i] * ct], [st, ct * ca, -ct * sa, A[i] * st],
                          [0.0, sa, ca, D[i]], [0.0, 0.0, 0.0, 1.0]])
        if i == 1:
            h = m[2, 3]
    p = m[:3, :3] @ TIP + m[:3, 3]
    return np.array([p[0], p[1], p[2], h])


def jacobian(q, eps=1e-6):
    jac = np.empty((4, 5))
    for j in range(5):
        dq = np.zeros(5)
        dq[j] = eps
        jac[:, j] = (posture(q + dq) - posture(q - dq)) / (2 * eps)
    return jac


def pinv(jac):
    jj = jac @ jac.T
    w = math.sqrt(max(np.linalg.det(jj), 0.0))
    beta = BETA0 * (1 - w / W0) ** 2 if w < W0 else 0.0
    return jac.T @ np.linalg.inv(jj + beta * np.eye(4)), jac


def cycloid(t, dur):
    s = min(max(t / dur, 0.0), 1.0)
    return s - math.sin(2 * math.pi * s) / (2 * math.pi), (1 - math.cos(2 * math.pi * s)) / dur if t < dur else 0.0


def main():
    q = np.radians([-45.0, -20.0, -5.0, 0.0, 50.0])
    x0 = posture(q)
    goal = np.array([0.5, 0.5, 0.5, 0.0])
    c1 = (1 - 0.5 * SIGMA * T) / (1 + 0.5 * SIGMA * T)
    c2 = 0.5 * ALPHA_I * T / (1 + 0.5 * SIGMA * T)
    k_i = np.zeros((4, 4))
    e_prev = np.zeros(4)
    omega_prev = np.zeros(5)
    g, j_hat = pinv(jacobian(q))
    pending = None
    centre, span = (Q_MAX + Q_MIN) / 2, (Q_MAX - Q_MIN) / 2
    err = np.zeros(4)
    every = int(round(TJ / T))
    for i in range(int(round(DURATION / T))):
        t = i * T
        if i % every == 0:                      # eq 39: computed now, used one period of it late
            if pending is not None:
                g, j_hat = pending
            pending = pinv(jacobian(q))
        s_xyz, ds_xyz = cycloid(t, 2.0)
        s_h, ds_h = cycloid(t, 1.0)
        xd = x0 + (goal - x0) * np.array([s_xyz, s_xyz, s_xyz, s_h])
        xd_dot = (goal - x0) * np.array([ds_xyz, ds_xyz, ds_xyz, ds_h])
        e = xd - posture(q)
        err = np.maximum(err, np.abs(e))
        k_i = c1 * k_i + c2 * (np.outer(e, e) + np.outer(e_prev, e_prev))       # eq 32
        d = (q - centre) / span
        z = -6.0 * d ** 5 / span                                                # eq 44
        omega = g @ (xd_dot + k_i @ e) + GAMMA * (np.eye(5) - g @ j_hat) @ z    # eq 34
        q = q + T / 2 * (omega + omega_prev)                                    # eq 33
        omega_prev, e_prev = omega, e
    print("max |e| (mm): " + " ".join(f"{n} {v * 1000:.3f}" for n, v in zip("xyzh", err)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
