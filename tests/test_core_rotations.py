"""Equivalent-axis vector (eqs 55-57) on every branch, and its rate matrix."""

import math

import numpy as np
import pytest

from rakcd.rotations import equivalent_axis, rot, rotvec_rate_matrix, rotvec_to_matrix


def random_axis(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def test_round_trip_general_branch():
    rng = np.random.default_rng(0)
    for _ in range(200):
        k = random_axis(rng)
        th = rng.uniform(0.01, math.pi - 0.01)
        phi = equivalent_axis(rot(th, k))
        np.testing.assert_allclose(phi, th * k, atol=1e-9)


def test_near_zero_branch_uses_omega_one_half():
    k = np.array([0.0, 0.6, 0.8])
    for th in (0.0, 1e-9, 5e-7):
        phi = equivalent_axis(rot(th, k))
        np.testing.assert_allclose(phi, th * k, atol=1e-12)


@pytest.mark.parametrize("k", [
    [1.0, 0.2, -0.1],       # u1 branch (|k1| large)
    [0.0, 1.0, 0.3],        # u1 ~ 0 -> u2 branch
    [0.0, 0.0, 1.0],        # u1, u2 ~ 0 -> u3 branch
])
@pytest.mark.parametrize("dth", [0.0, 1e-8])
def test_near_pi_branches(k, dth):
    k = np.array(k) / np.linalg.norm(k)
    th = math.pi - dth
    R = rot(th, k)
    phi = equivalent_axis(R)
    # axis-angle at pi is defined up to sign: compare the rotation it describes
    np.testing.assert_allclose(rotvec_to_matrix(phi), R, atol=1e-6)
    assert np.linalg.norm(phi) == pytest.approx(th, abs=1e-6)


def test_rate_matrix_matches_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(20):
        phi = random_axis(rng) * rng.uniform(0.1, 3.0)
        w = rng.normal(size=3)
        h = 1e-7
        R = rotvec_to_matrix(phi)
        phi_next = equivalent_axis(rot(h * np.linalg.norm(w), w / np.linalg.norm(w)) @ R)
        np.testing.assert_allclose((phi_next - phi) / h, rotvec_rate_matrix(phi) @ w, atol=1e-5)
