"""Coleman-Hodgdon hysteresis held to the closed forms of section 2.3."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from piezorun.plant import hysteresis as hy


def _ode8(alpha, beta, gamma):
    # (8) with time replaced by u on a monotone segment: dw/du = beta - alpha w s + gamma s u, s = sign(du)
    def make(sign):
        return lambda u, w: [beta - alpha * w[0] * sign + gamma * sign * u]
    return make


def _random_path(rng, n=12, lo=-40.0, hi=120.0):
    return np.concatenate([[0.0], rng.uniform(lo, hi, n)])


def test_exact_matches_fine_numerical_solution_of_8(params):
    """Exact (9)/(10) vs an rtol=1e-12 numerical solution of (8): relative error < 1e-6."""
    al, be, ga = params.alpha, params.beta, params.gamma
    rng = np.random.default_rng(1)
    u = _random_path(rng)
    exact = hy.w_path(u, 0.0, al, be, ga)
    make = _ode8(al, be, ga)
    w = 0.0
    for k in range(1, len(u)):
        sign = 1.0 if u[k] >= u[k - 1] else -1.0
        sol = solve_ivp(make(sign), (u[k - 1], u[k]), [w], rtol=1e-12, atol=1e-20, method="DOP853")
        w = sol.y[0, -1]
        assert abs(exact[k] - w) <= 1e-6 * max(abs(w), params.qh_bound)
        w = exact[k]


def test_modified_form_15_with_map_16_reproduces_8(params):
    al, be, ga = params.alpha, params.beta, params.gamma
    a, b, c = hy.modified_from_original(al, be, ga)
    assert hy.original_from_modified(a, b, c) == pytest.approx((al, be, ga), rel=1e-14)
    rng = np.random.default_rng(2)
    u = np.interp(np.linspace(0, 30, 3001), np.arange(31), _random_path(rng, 30))
    w = hy.w_path(u, 0.0, al, be, ga)
    q = hy.charge(u, hy.qh_path(u, 0.0, a, b), c)
    np.testing.assert_allclose(q, w, rtol=0, atol=1e-12 * params.qh_bound)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-300, 300), min_size=2, max_size=40),
    st.floats(-1.0, 1.0),
)
def test_qh_bounded_by_b_over_a(params, path, start):
    """Proposition-style bound of section 4: |q_h| <= b/a when it starts inside."""
    a, b, _ = params.abc
    qh = hy.qh_path(np.array(path), start * b / a, a, b)
    assert np.all(np.abs(qh) <= b / a * (1 + 1e-12))


def _periodic_loop(um, uM, a, b, n=20001, cycles=60):
    up = np.linspace(um, uM, n)
    down = up[::-1].copy()   # contiguous: qh_path's one array layout (a reversed view would compile it again)
    qh = 0.0
    for _ in range(cycles):
        qp = hy.qh_path(up, qh, a, b)
        qm = hy.qh_path(down, qp[-1], a, b)
        qh = qm[-1]
    return up, qp, qm[::-1]


@pytest.mark.parametrize("um,uM", [(0.0, 20.0), (-10.0, 50.0), (5.0, 90.0), (0.0, 150.0)])
def test_work_per_cycle_equals_closed_form(params, um, uM):
    """Loop area int (q- - q+) du of the simulated periodic loop vs W (section 2.3)."""
    a, b, c = params.abc
    u, qp, qm = _periodic_loop(um, uM, a, b)
    area = np.trapezoid(qm - qp, u)  # c u cancels between the branches
    W = hy.work_per_cycle(um, uM, a, b)
    assert W > 0
    assert area == pytest.approx(W, rel=1e-6)


@pytest.mark.parametrize("um,uM", [(0.0, 10.0), (8.0, 88.0), (-50.0, 100.0)])
def test_kq_19_equals_slope_of_simulated_cycle(params, um, uM):
    a, b, c = params.abc
    u, qp, qm = _periodic_loop(um, uM, a, b)
    q_lo, q_hi = c * um + qp[0], c * uM + qp[-1]
    assert (q_hi - q_lo) / (uM - um) == pytest.approx(hy.kq_cycle(um, uM, a, b, c), rel=1e-9)
    # the closed loop's extremes are the tanh expressions derived from C3, C4
    assert qp[0] == pytest.approx(hy.loop_qh_extremes(um, uM, a, b)[0], rel=1e-9)


def test_kq_tends_to_beta_for_small_loops(params):
    a, b, c = params.abc
    assert hy.kq_cycle(0.0, 1e-4, a, b, c) == pytest.approx(params.beta, rel=1e-6)


_GL_X, _GL_W = np.polynomial.legendre.leggauss(80)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-200_000, 200_000).map(lambda m: m * 1e-3), min_size=2, max_size=15), st.floats(-0.9, 0.9))
def test_storage_function_is_passive(params, path, start):
    """Remark: dV/dt = u dq/dt - (a/b) q_h^2 |v| <= u dq/dt, integrated exactly per segment."""
    a, b, c = params.abc
    u = np.array(path)
    qh = hy.qh_path(u, start * b / a, a, b)
    V = hy.storage(u, qh, b, c)
    for k in range(1, len(u)):
        u0, u1 = u[k - 1], u[k]
        if u0 == u1:
            continue
        s = 1.0 if u1 > u0 else -1.0
        # 80-point Gauss-Legendre on the segment: exact to ~1e-15 for these smooth exponentials
        x = 0.5 * (u0 + u1) + 0.5 * (u1 - u0) * _GL_X
        wts = 0.5 * (u1 - u0) * _GL_W
        qhx = np.array([hy.qh_step(qh[k - 1], u0, xi, a, b) for xi in x])
        # int u dq along the segment, dq = (c + dq_h/du) du with dq_h/du = -b - s a q_h
        supply = float(np.sum(wts * x * (c - b - s * a * qhx)))
        dissip = float(np.sum(np.abs(wts) * (a / b) * qhx**2))
        # floor: round-off of V itself (|V| * eps)
        scale = abs(supply) + dissip + 1e-6 * (abs(V[k]) + abs(V[k - 1]))
        assert V[k] - V[k - 1] <= supply + 1e-9 * scale
        assert V[k] - V[k - 1] == pytest.approx(supply - dissip, rel=1e-7, abs=1e-9 * scale)
