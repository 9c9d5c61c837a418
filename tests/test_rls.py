"""Normalised least squares of Table 2 with forgetting, covariance bound and projection."""

import math

import numpy as np
import pytest

from piezorun.control.rls import layout, pack, p_norm, project_box, project_hysteresis, rls_step

SCALE = np.array([0.0396, 0.432e-6, 2.06e-8])


def _block(theta0, p0, lo=None, hi=None, scale=None):
    n = len(theta0)
    lo = np.full(n, -np.inf) if lo is None else lo
    hi = np.full(n, np.inf) if hi is None else hi
    return pack(theta0, p0, lo, hi, np.ones(n) if scale is None else scale)


def _L(R):
    return layout(int(R[0]))


def _set_phi(R, phi):
    R[_L(R).span("phi")] = phi


def _theta(R):
    return R[_L(R).span("theta")]


def test_converges_on_noiseless_data():
    rng = np.random.default_rng(1)
    true = np.array([1.3, -0.7, 0.4])
    R = _block(np.zeros(3), 100.0)
    for _ in range(20000):
        phi = rng.standard_normal(3)
        _set_phi(R, phi)
        rls_step(R, _L(R), float(true @ phi), 1e-2, 0.1, 1e4)
    np.testing.assert_allclose(_theta(R), true, rtol=1e-6)


def test_covariance_bound_stops_growth():
    R = _block(np.zeros(2), 10.0)
    for _ in range(5000):
        _set_phi(R, np.zeros(2))
        rls_step(R, _L(R), 0.0, 1e-2, 5.0, 50.0)  # no excitation: P grows by forgetting
    assert p_norm(R, _L(R)) <= 50.0 * (1 + 5.0 * 1e-2) + 1e-9
    assert p_norm(R, _L(R)) > 49.0


def test_projection_engages_when_noise_pushes_out_of_bounds():
    """Heavy noise on z would drive the scaled estimates out of [0.5, 2]; projection holds them."""
    rng = np.random.default_rng(2)
    lo, hi = np.full(3, 0.5), np.full(3, 2.0)
    R = _block(np.ones(3), 100.0, lo, hi, SCALE)
    hits = 0
    for _ in range(5000):
        phi = rng.standard_normal(3)
        _set_phi(R, phi)
        rls_step(R, _L(R), float(np.ones(3) @ phi) + 20.0 * rng.standard_normal(), 1e-1, 0.5, 1e4)
        hit = project_box(R, _L(R), 0, 3)
        hit = project_hysteresis(R, _L(R), 0.01) or hit
        hits += hit
        th = _theta(R)
        assert np.all(th >= lo) and np.all(th <= hi)
        al, be, ga = th * SCALE
        assert ga / al >= 1.01 * be * (1 - 1e-12)
    assert hits > 0


def test_projection_is_inactive_inside():
    R = _block(np.ones(3), 1.0, np.full(3, 0.5), np.full(3, 2.0), SCALE)
    assert not project_box(R, _L(R), 0, 3)
    assert not project_hysteresis(R, _L(R), 0.01)


@pytest.mark.parametrize("n", [2, 3])
def test_step_is_table_2_in_matrix_form(n):
    """rls_step against Table 2 written with numpy matrices (one Euler step), to 1e-12."""
    rng = np.random.default_rng(n)
    L = layout(n)
    A = rng.standard_normal((n, n))
    P0 = A @ A.T + np.eye(n)
    R = pack(rng.standard_normal(n), 1.0, np.full(n, -np.inf), np.full(n, np.inf), np.ones(n))
    R[L.span("P")] = P0.ravel()
    for r0 in (1e6, 1e-3):   # covariance update on, and held by the bound R0
        Rc = R.copy()
        phi = rng.standard_normal(n)
        Rc[L.span("phi")] = phi
        th, P = Rc[L.span("theta")].copy(), P0.copy()
        z, dt, lam = 0.7, 1e-2, 0.3
        m2 = 1.0 + phi @ P @ phi
        eps = (z - th @ phi) / m2
        th_new = th + dt * P @ phi * eps
        P_new = P + dt * (lam * P - np.outer(P @ phi, P @ phi) / m2) if np.linalg.norm(P) <= r0 else P
        e, m = rls_step(Rc, L, z, dt, lam, r0)
        assert e == pytest.approx(eps, rel=1e-12) and m == pytest.approx(m2, rel=1e-12)
        np.testing.assert_allclose(Rc[L.span("theta")], th_new, rtol=1e-12)
        np.testing.assert_allclose(Rc[L.span("P")].reshape(n, n), P_new, rtol=1e-12)
        assert p_norm(Rc, L) == pytest.approx(np.linalg.norm(P_new), rel=1e-12)


def _dense_step(R, L, z, dt, lam, r0):
    """The step as it was written before the upper-triangle update: every entry of P, ||P|| by a
    square root (plain Python floats, the compiled kernel's operations in the same order)."""
    n, th, P, phi, pp = int(R[L.n]), L.theta, L.P, L.phi, L.Pphi
    ns2 = zhat = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += R[P + i * n + j] * R[phi + j]
        R[pp + i] = acc
        ns2 += R[phi + i] * acc
        zhat += R[th + i] * R[phi + i]
    inv_m2 = 1.0 / (1.0 + ns2)
    eps = (z - zhat) * inv_m2
    for i in range(n):
        R[th + i] += dt * R[pp + i] * eps
    norm = 0.0
    for i in range(n * n):
        norm += R[P + i] * R[P + i]
    if math.sqrt(norm) <= r0:
        for i in range(n):
            for j in range(n):
                R[P + i * n + j] += dt * (lam * R[P + i * n + j] - R[pp + i] * R[pp + j] * inv_m2)


@pytest.mark.parametrize("n", [2, 3])
def test_upper_triangle_update_is_the_full_update_to_the_bit(n):
    """From P(0) = P0 I (rls.pack) P stays symmetric to the bit, so updating its upper triangle and
    mirroring it, with ||P||^2 <= R0^2, gives the full update's every bit over a run of steps
    (R0 chosen so that the bound engages part way)."""
    rng = np.random.default_rng(10 + n)
    L = layout(n)
    R = pack(np.ones(n), 1.0, np.full(n, -np.inf), np.full(n, np.inf), np.ones(n))
    G = R.copy()
    held = 0
    for _ in range(400):
        phi = rng.standard_normal(n) * 0.05
        R[L.span("phi")] = G[L.span("phi")] = phi
        z = float(rng.standard_normal())
        before = R[L.span("P")].copy()
        rls_step(R, L, z, 1e-2, 5.0, 3.0)
        _dense_step(G, L, z, 1e-2, 5.0, 3.0)
        held += np.array_equal(before, R[L.span("P")])
        assert np.array_equal(R, G)
        P = R[L.span("P")].reshape(n, n)
        assert np.array_equal(P, P.T)
    assert 0 < held < 400   # the bound R0 both held P and let it move
