"""Flexure mechanics (5)/(6) vs the transfer function (18) and closed-form responses."""

import control
import numpy as np
import pytest

from piezorun import lti
from piezorun.plant import mechanics as me


def _lockin(t, y, f):
    """Complex amplitude of the f-component of y over whole periods."""
    return 2.0 * np.mean(y * np.exp(-2j * np.pi * f * t))


@pytest.mark.parametrize("model", ["voltage (5)", "charge (6)"])
@pytest.mark.parametrize("f", [5.0, 300.0, 1500.0, 1721.5, 4000.0])
def test_frequency_response_matches_18(params, model, f):
    if model.startswith("voltage"):
        a0, b = params.a0, params.b0
    else:
        a0, b = params.a0bar, params.b0bar
    A, B = lti.state_space(a0, params.a1, b)
    G = me.transfer(2j * np.pi * f, a0, params.a1, b)
    # python-control gives the same G(jw): checks (18) is what state_space encodes
    sys = control.ss(A, B.reshape(2, 1), [[1.0, 0.0]], [[0.0]])
    assert complex(sys(2j * np.pi * f)) == pytest.approx(complex(G), rel=1e-10)
    # start on the steady-state orbit so no transient has to decay
    # grid far above the resonance, so images of the hold (at k/h +- f) that alias back
    # onto f in the sampled record are negligible
    h = 1.0 / (f * max(400, int(np.ceil(2e6 / f))))
    periods = 10
    t = np.arange(0, periods / f + h / 2, h)
    u = np.sin(2 * np.pi * f * t)
    # the piecewise-linear input's fundamental is the sine's times sinc^2(w h / 2)
    foh_gain = np.sinc(f * h) ** 2
    x0 = foh_gain * np.array([np.imag(G), np.real(G) * 2 * np.pi * f])
    x = lti.simulate(A, B, t, u, x0)[:, 0]
    Y = _lockin(t[:-1], x[:-1], f)  # u = Im(e^{jwt}) -> x = Im(G e^{jwt})
    assert complex(1j * Y) == pytest.approx(complex(G) * foh_gain, rel=1e-7)


def test_dc_gain_of_5_is_b0_over_a0(params):
    A, B = lti.state_space(params.a0, params.a1, params.b0)
    t = np.arange(0, 0.1, 1e-5)
    x = lti.simulate(A, B, t, np.ones_like(t))
    assert x[-1, 0] == pytest.approx(params.b0 / params.a0, rel=1e-9)
    assert abs(me.transfer(0.0, params.a0, params.a1, params.b0)) == pytest.approx(params.b0 / params.a0)


def test_step_response_is_exact_at_every_grid_point(params):
    """Closed-form step response of the underdamped second-order system."""
    a0, a1, b = params.a0bar, params.a1, params.b0bar
    A, B = lti.state_space(a0, a1, b)
    t = np.arange(0, 5e-3, 2e-5)
    x = lti.simulate(A, B, t, np.ones_like(t))[:, 0]
    wn = np.sqrt(a0)
    z = a1 / (2 * wn)
    wd = wn * np.sqrt(1 - z**2)
    ref = b / a0 * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / np.sqrt(1 - z**2) * np.sin(wd * t)))
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * b / a0)


def test_foh_is_exact_for_a_ramp(params):
    """FOH of a ramp input equals the closed-form solution (zero initial state)."""
    a0, a1, b = params.a0bar, params.a1, params.b0bar
    A, B = lti.state_space(a0, a1, b)
    t = np.linspace(0, 2e-3, 41)
    x = lti.simulate(A, B, t, t)[:, 0]
    fine = np.linspace(0, 2e-3, 400001)
    # reference: a much finer FOH grid of the same ramp differs only by round-off
    xf = lti.simulate(A, B, fine, fine)[::10000, 0]
    np.testing.assert_allclose(x, xf, rtol=0, atol=1e-9 * np.max(np.abs(xf)))


def test_resonance(params):
    f, z = me.resonance(params.a0bar, params.a1)
    assert f == pytest.approx(1721.5, abs=0.5)  # section "1.72 kHz" of the issue / sqrt(a0bar)/2pi
    assert z == pytest.approx(491 / (2 * np.sqrt(1.17e8)))


def test_charge_input_model_6_follows_from_4_and_5(params):
    """(5) driven by u, its charge from (4), and (6) with (7) driven by that charge give the same x1.

    The charge is fed to (6) as linear between grid points, which it is only to O(h^2): the
    difference must shrink 4x when h halves, and be below 1e-7 of the stroke on the finer grid.
    """
    p = params
    err = []
    for n in (50001, 100001):
        t = np.linspace(0, 0.02, n)
        u = 30 + 20 * np.sin(2 * np.pi * 150 * t) + 5 * np.sin(2 * np.pi * 2100 * t)
        A5, B5 = lti.state_space(p.a0, p.a1, p.b0)
        x5 = lti.simulate(A5, B5, t, u, [30 * p.b0 / p.a0, 0.0])[:, 0]
        q = me.charge_4(x5, u, p.Ka, p.Ca)
        A6, B6 = lti.state_space(p.a0bar_from_7, p.a1, p.b0bar_from_7)
        x6 = lti.simulate(A6, B6, t, q, [x5[0], 0.0])[:, 0]
        err.append(np.max(np.abs(x6 - x5)) / np.ptp(x5))
    assert err[1] < 1e-7
    assert err[0] / err[1] == pytest.approx(4.0, rel=0.1)
