"""Adaptive Luenberger observer (20): time-invariant Hurwitz A*, and bias removal in the loop."""

from dataclasses import replace

import numpy as np
import pytest

from piezorun import config
from piezorun.control import observer as ob
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import TABLE4


@pytest.fixture(scope="module")
def design(params):
    a, b, c = params.abc
    Q = np.diag([0.0, 1e-10, 1e-12, 4e-18, 0.0, 1e-18])
    R = np.diag([1e-11**2 / 5e4 * 2.5e4, 1e-20])  # variance x T
    return ob.design(a0bar=params.a0bar, a1=params.a1, b0bar=params.b0bar, a=a, du_nominal=870.0, Q=Q, R=R, T=2e-5)


def test_a_star_is_time_invariant_and_hurwitz(params, design):
    a, b, c = params.abc
    rng = np.random.default_rng(0)
    for _ in range(20):
        b0h = params.b0bar * rng.uniform(0.8, 1.2)
        ah = a * rng.uniform(0.8, 1.2)
        du = rng.uniform(0, 5000)
        T = ob.t_matrix(b0h, design.b0bar_chk, ah, du, design.a_chk, design.du_chk)
        L = design.K + T
        # A_hat(t) = A_check + T C: the paper's A_hat in the q_h column (reading stated in observer.py)
        A_hat = ob.a_matrix(params.a0bar, params.a1, design.b0bar_chk, design.a_chk, design.du_chk) + T @ ob.C_OUT
        A_paper = ob.a_matrix(params.a0bar, params.a1, b0h, ah, du)
        np.testing.assert_allclose(A_hat[:, 2], A_paper[:, 2], rtol=1e-12)
        np.testing.assert_allclose(A_hat - L @ ob.C_OUT, design.A_star, rtol=0, atol=1e-9 * np.abs(design.A_star).max())
    assert np.all(np.linalg.eigvals(design.A_star).real < 0)


def test_discretisation_is_exact(design):
    from scipy.linalg import expm

    np.testing.assert_allclose(design.Phi, expm(design.A_star * design.T), rtol=1e-10, atol=1e-12)


def test_observer_removes_constant_sensor_biases(cfg):
    """Constant biases only (no walk): the bias states converge to them and x1_hat to x1."""
    d = cfg.model_dump()
    d["sensors"]["interferometer"].update(bias=20e-9, bias_random_walk=0.0)
    d["sensors"]["current"].update(bias=5e-8, bias_random_walk=0.0)
    d["reference"]["duration"] = 1.5
    d["experiment"]["warmup"] = 1.0
    c = config.from_dict(d)
    r = run_scenario(c, replace(TABLE4[1], parameter_error=0.0))
    w = r.window
    assert np.mean(r.signal("xh_x1b")[w]) == pytest.approx(20e-9, abs=1.5e-9)
    assert np.mean(r.signal("xh_ib")[w]) == pytest.approx(5e-8, abs=3e-9)
    # the bias-corrected estimate follows the true position far better than the raw reading
    raw = np.sqrt(np.mean((r.signal("x_meas") - r.signal("x1"))[w] ** 2))
    est = np.sqrt(np.mean((r.signal("xh_x1") - r.signal("x1"))[w] ** 2))
    assert est < 0.15 * raw


def test_observer_step_is_20_in_matrix_form(params, design):
    """observer_step against x <- Phi x + Gam ((B_hat - L D_hat) u2 + L y), L = K + T(t), to 1e-12."""
    a, b, c = params.abc
    rng = np.random.default_rng(7)
    xh = np.array([1e-6, 1e-3, 2e-7, 1e-8, 3e-7, 1e-7])
    O = ob.pack(design, xh)
    for _ in range(50):
        y = np.array([1e-6, 3e-7]) * (1 + 0.1 * rng.standard_normal(2))
        u, du = rng.uniform(0, 100), rng.normal(0, 900)
        b0h, ah, bh, ch = params.b0bar * 1.05, a * 0.97, b * 1.02, c * 0.99
        L = design.K + ob.t_matrix(b0h, design.b0bar_chk, ah, abs(du), design.a_chk, design.du_chk)
        v = (ob.b_matrix(b0h, bh, ch) - L @ ob.d_matrix(ch)) @ np.array([u, du]) + L @ y
        xh = design.Phi @ xh + design.Gam @ v
        ob.observer_step(O, y[0], y[1], u, du, b0h, ah, bh, ch, design.b0bar_chk, design.a_chk, design.du_chk)
        np.testing.assert_allclose(O[ob.OB.span("xh")], xh, rtol=1e-12, atol=1e-12 * np.abs(xh).max())
