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
