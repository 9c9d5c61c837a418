"""Hysteresis compensation (27), (29)-(31) against fine integration and the plant (15)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from piezorun.control import hysteresis_compensation as hc
from piezorun.plant import hysteresis as hy


@pytest.fixture(scope="module")
def abck(params):
    a, b, c = params.abc
    return a, b, c, hy.kq_cycle(8.0, 50.0, a, b, c)


def _rhs(direction, a, b, c, kq):
    return lambda u, q: [hc.qh_hat_rate(q[0], 1.0, direction, a, b, c, kq)]


def test_lambert_w_solution_matches_fine_integration_of_29(abck):
    a, b, c, kq = abck
    rng = np.random.default_rng(3)
    u = np.concatenate([[0.0], rng.uniform(-20, 80, 15)])
    q = 0.3 * b / a
    for k in range(1, len(u)):
        s = 1.0 if u[k] >= u[k - 1] else -1.0
        exact = hc.qh_hat_step(q, u[k - 1], u[k], s, a, b, c, kq)
        sol = solve_ivp(_rhs(s, a, b, c, kq), (u[k - 1], u[k]), [q], rtol=1e-12, atol=1e-22, method="DOP853")
        assert exact == pytest.approx(sol.y[0, -1], rel=1e-9, abs=1e-12 * b / a)
        q = exact


def test_derivative_sign_proposition_1(abck):
    """Proposition 1: du >= 0 gives dq_h_hat <= 0 and du*/dt has the sign of du/dt."""
    a, b, c, kq = abck
    for qh in np.linspace(-0.99, 0.99, 21) * b / a:
        for du in (-100.0, 100.0):
            assert np.sign(hc.qh_hat_rate(qh, du, du, a, b, c, kq)) == -np.sign(du)
            _, dus = hc.compensate(10.0, du, qh, a, b, c, kq)
            assert np.sign(dus) == np.sign(du)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-100, 150, allow_nan=False), min_size=2, max_size=30), st.floats(-1, 1),
       st.lists(st.sampled_from([-1.0, 1.0]), min_size=30, max_size=30))
def test_qh_hat_bounded_by_b_over_a(abck, path, start, dirs):
    """Proposition 1: |q_h_hat| <= b/a on any voltage path. qh_hat_step has no clamp: the bound holds
    because the branch follows the increment (the direction argument counts only where u does not
    move), so each step moves q_h_hat monotonically towards -s b/a."""
    a, b, c, kq = abck
    q = start * b / a
    for k in range(1, len(path)):
        q_new = hc.qh_hat_step(q, path[k - 1], path[k], dirs[k], a, b, c, kq)
        assert abs(q_new) <= b / a * (1 + 1e-12)
        d = path[k] - path[k - 1]
        # dq_h_hat/du <= 0 (proof of Proposition 1), to rounding
        assert -np.sign(d) * (q_new - q) >= -1e-12 * b / a
        q = q_new


def test_the_other_branch_leaves_the_bound(abck):
    """Why the branch must follow the increment: (30) evaluated with s against the increment (what a
    du/dt estimate of the wrong sign selected) drives Y towards the branch point and |q_h_hat| past b/a."""
    from piezorun.control.lambertw import lambertw0_shift

    a, b, c, kq = abck
    q, u = 0.0, 50.0
    worst = 0.0
    for _ in range(400):
        s, d = 1.0, -0.5            # branch of a rising u while u falls
        y0 = (s * a * q + b) / c
        y = -lambertw0_shift(-y0, s * a * kq * d / c)
        q = s * (c * y - b) / a
        u += d
        worst = max(worst, abs(q))
    assert worst > 1.05 * b / a


def test_compensator_inverts_the_plant(abck):
    """Driving (15) with u* of (27) gives q = c u* + q_h = K_q u: compensator o plant = K_q."""
    a, b, c, kq = abck
    t = np.linspace(0, 3, 60001)
    u = 30 + 20 * np.abs(((t * 2) % 2) - 1) * 2 - 20  # triangle 10..50 V
    qh_hat = np.empty_like(u)
    qh_hat[0] = 0.0
    for k in range(1, len(u)):
        # direction from the increment itself, as the exact du/dt of feedforward gives
        qh_hat[k] = hc.qh_hat_step(qh_hat[k - 1], u[k - 1], u[k], u[k] - u[k - 1], a, b, c, kq)
    u_star = (kq / c) * u - qh_hat / c
    qh = hy.qh_path(u_star, 0.0, a, b)
    q = c * u_star + qh
    np.testing.assert_allclose(q, kq * u, rtol=0, atol=1e-11 * kq * np.max(u))
