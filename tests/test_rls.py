"""Normalised least squares of Table 2 with forgetting, covariance bound and projection."""

import numpy as np

from piezorun.control.rls import offsets, pack, p_norm, project_box, project_hysteresis, rls_step

SCALE = np.array([0.0396, 0.432e-6, 2.06e-8])


def _block(theta0, p0, lo=None, hi=None, scale=None):
    n = len(theta0)
    lo = np.full(n, -np.inf) if lo is None else lo
    hi = np.full(n, np.inf) if hi is None else hi
    return pack(theta0, p0, lo, hi, np.ones(n) if scale is None else scale)


def _set_phi(R, phi):
    n, _, _, o_phi, _, _, _, _ = offsets(R)
    R[o_phi:o_phi + n] = phi


def _theta(R):
    n, th, *_ = offsets(R)
    return R[th:th + n]


def test_converges_on_noiseless_data():
    rng = np.random.default_rng(1)
    true = np.array([1.3, -0.7, 0.4])
    R = _block(np.zeros(3), 100.0)
    for _ in range(20000):
        phi = rng.standard_normal(3)
        _set_phi(R, phi)
        rls_step(R, float(true @ phi), 1e-2, 0.1, 1e4)
    np.testing.assert_allclose(_theta(R), true, rtol=1e-6)


def test_covariance_bound_stops_growth():
    R = _block(np.zeros(2), 10.0)
    for _ in range(5000):
        _set_phi(R, np.zeros(2))
        rls_step(R, 0.0, 1e-2, 5.0, 50.0)  # no excitation: P grows by forgetting
    assert p_norm(R) <= 50.0 * (1 + 5.0 * 1e-2) + 1e-9
    assert p_norm(R) > 49.0


def test_projection_engages_when_noise_pushes_out_of_bounds():
    """Heavy noise on z would drive the scaled estimates out of [0.5, 2]; projection holds them."""
    rng = np.random.default_rng(2)
    lo, hi = np.full(3, 0.5), np.full(3, 2.0)
    R = _block(np.ones(3), 100.0, lo, hi, SCALE)
    hits = 0
    for _ in range(5000):
        phi = rng.standard_normal(3)
        _set_phi(R, phi)
        rls_step(R, float(np.ones(3) @ phi) + 20.0 * rng.standard_normal(), 1e-1, 0.5, 1e4)
        hit = project_box(R, 0, 3)
        hit = project_hysteresis(R, 0.01) or hit
        hits += hit
        th = _theta(R)
        assert np.all(th >= lo) and np.all(th <= hi)
        al, be, ga = th * SCALE
        assert ga / al >= 1.01 * be * (1 - 1e-12)
    assert hits > 0


def test_projection_is_inactive_inside():
    R = _block(np.ones(3), 1.0, np.full(3, 0.5), np.full(3, 2.0), SCALE)
    assert not project_box(R, 0, 3)
    assert not project_hysteresis(R, 0.01)
