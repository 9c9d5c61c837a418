"""Normalised least squares of Table 2 with forgetting, covariance bound and projection."""

import numpy as np
import pytest

from piezorun.control.rls import project_box, project_hysteresis, rls_step


def test_converges_on_noiseless_data():
    rng = np.random.default_rng(1)
    true = np.array([1.3, -0.7, 0.4])
    th = np.zeros(3)
    P = np.eye(3) * 100.0
    for _ in range(20000):
        phi = rng.standard_normal(3)
        rls_step(th, P, phi, float(true @ phi), 1e-2, 0.1, 1e4, np.empty(3))
    np.testing.assert_allclose(th, true, rtol=1e-6)


def test_covariance_bound_stops_growth():
    th = np.zeros(2)
    P = np.eye(2) * 10.0
    for _ in range(5000):
        rls_step(th, P, np.zeros(2), 0.0, 1e-2, 5.0, 50.0, np.empty(2))  # no excitation: P grows by forgetting
    assert np.linalg.norm(P) <= 50.0 * (1 + 5.0 * 1e-2) + 1e-9


def test_projection_engages_when_noise_pushes_out_of_bounds():
    """Heavy noise on z would drive the scaled estimates out of [0.5, 2]; projection holds them."""
    rng = np.random.default_rng(2)
    scale = np.array([0.0396, 0.432e-6, 2.06e-8])
    th = np.ones(3)
    P = np.eye(3) * 100.0
    lo, hi = np.full(3, 0.5), np.full(3, 2.0)
    hits = 0
    for _ in range(5000):
        phi = rng.standard_normal(3)
        z = float(np.ones(3) @ phi) + 20.0 * rng.standard_normal()
        rls_step(th, P, phi, z, 1e-1, 0.5, 1e4, np.empty(3))
        hit = project_box(th, lo, hi)
        hit = project_hysteresis(th, scale, 0.01, lo, hi) or hit
        hits += hit
        assert np.all(th >= lo) and np.all(th <= hi)
        al, be, ga = th * scale
        assert ga / al >= 1.01 * be * (1 - 1e-12)
    assert hits > 0


def test_projection_is_inactive_inside():
    th = np.array([1.0, 1.0, 1.0])
    assert not project_box(th, np.full(3, 0.5), np.full(3, 2.0))
    assert not project_hysteresis(th, np.array([0.0396, 0.432e-6, 2.06e-8]), 0.01, np.full(3, 0.5), np.full(3, 2.0))
