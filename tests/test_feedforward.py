"""Feedforward (section 7.2) with the static loop gain g = b0bar K_q / a0bar."""

import numpy as np

from piezorun.control.feedforward import feedforward, static_gain
from piezorun.control.reference import scan, triangle
from piezorun import lti


def test_feedforward_tracks_a_slow_triangle_on_the_linear_model(params):
    """q = K_q u through (6): the error is only the dynamic lag a1/a0bar * dy_r/dt and corner ringing."""
    kq = 4.48e-7
    g = static_gain(params.b0bar, kq, params.a0bar)
    assert g == params.static_gain(kq)   # the board kernel and the stage agree to the bit
    t = np.arange(0, 2.0, 1e-5)
    yr, dyr = triangle(t, 0.5e-6, 0.7e-6, 1.0)
    u, du = feedforward(yr, dyr, g)
    np.testing.assert_allclose(du, dyr / g)
    A, B = lti.state_space(params.a0bar, params.a1, params.b0bar)
    x0 = [yr[0], 0.0]
    x = lti.simulate(A, B, t, kq * u, x0)[:, 0]
    lag = params.a1 / params.a0bar * np.abs(dyr[0])
    assert np.max(np.abs(x - yr)[t > 0.5]) < 3 * lag + 2e-3 * 0.5e-6


def test_triangle_and_scan():
    t = np.linspace(0, 1, 100001)
    y, dy = triangle(t, 1.0, 2.0, 2.0)
    assert y.min() == 1.0 and abs(y.max() - 3.0) < 1e-4
    assert set(np.unique(dy)) == {-8.0, 8.0}
    y, dy = scan(t, 1.0, 2.0, 2.0)
    assert y[0] == 0.0 and np.all(np.abs(np.diff(y)) <= 8.0 * 1e-5 + 1e-12)
