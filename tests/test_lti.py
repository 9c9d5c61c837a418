"""piezorun/lti.py: discretisations against their integral definitions, every compiled kernel against a
plain matrix form of its recursion (1e-12), series against the product of frequency responses."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from piezorun import lti


def _system() -> lti.ContinuousLTI:
    return lti.series(lti.butterworth(3, 2000.0), lti.first_order(2.0, 700.0))


def test_foh_matches_its_integral_definition():
    """G0 = int_0^h e^{A s} ds B, G1 = int_0^h e^{A s} (h - s)/h ds B (linear input over the step)."""
    A, B = lti.state_space(1.17e8, 491.0, 6.24e6)
    h = 2.5e-5
    d = lti.foh(A, B, h)
    G0, _ = quad_vec(lambda s: expm(A * s) @ B, 0.0, h, epsabs=0, epsrel=1e-13)
    G1, _ = quad_vec(lambda s: expm(A * s) @ B * (h - s) / h, 0.0, h, epsabs=0, epsrel=1e-13)
    np.testing.assert_allclose(d.Phi, expm(A * h), rtol=1e-12)
    np.testing.assert_allclose(d.G0[:, 0], G0, rtol=1e-10)
    np.testing.assert_allclose(d.G1[:, 0], G1, rtol=1e-10)


def test_zoh_discretisation_holds_the_input():
    sys = _system()
    h = 1e-5
    z = lti.discretize(sys, h, "zoh")
    f = lti.discretize(sys, h, "foh")
    assert np.all(z.B1 == 0.0)
    np.testing.assert_array_equal(z.B0, f.B0)   # same G0: a held input is a linear one with zero slope


def _plain(sys: lti.DiscreteLTI, u: np.ndarray) -> np.ndarray:
    x = np.zeros(sys.Ad.shape[0])
    y = [sys.C @ x + sys.D * u[0]]
    for k in range(1, len(u)):
        x = sys.Ad @ x + sys.B0 * u[k - 1] + sys.B1 * (u[k] - u[k - 1])
        y.append(sys.C @ x + sys.D * u[k])
    return np.array(y)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_lti_kernels_equal_the_matrix_recursion(hold):
    sys = lti.discretize(_system(), 1e-5, hold)
    u = np.random.default_rng(1).standard_normal(3000).cumsum()
    ref = _plain(sys, u)
    np.testing.assert_allclose(lti.lti_simulate(sys, u), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_series_response_is_the_product():
    a, b = lti.butterworth(2, 3000.0), lti.first_order(5.0, 800.0)
    f = np.array([1.0, 100.0, 799.0, 3000.0, 20000.0])
    np.testing.assert_allclose(lti.series(a, b).response(f), a.response(f) * b.response(f), rtol=1e-12)


def test_foh2_kernels_equal_the_matrix_recursion():
    A, B = lti.state_space(1.17e8, 491.0, 2.0)
    h, n = 2.5e-5, 2001
    d = lti.foh(A, B, h)
    u = np.random.default_rng(2).standard_normal(n).cumsum()
    x = np.array([1e-7, -2e-4])
    ref = [x]
    for k in range(1, n):
        x = d.Phi @ x + d.G0[:, 0] * u[k - 1] + d.G1[:, 0] * (u[k] - u[k - 1])
        ref.append(x)
    ref = np.array(ref)
    got = lti.simulate(A, B, np.arange(n) * h, u, ref[0])
    for j in range(2):
        np.testing.assert_allclose(got[:, j], ref[:, j], rtol=0, atol=1e-12 * np.max(np.abs(ref[:, j])))
    F = lti.pack_foh(d, ref[0])
    assert len(F) == lti.FOH2_SIZE
    # positions takes the 4 grid steps between outputs as one step (Phi^4 and the input's weights): the same
    # recurrence to rounding, for the ramp input (FOH) and for the held one (ZOH, against its own recursion)
    np.testing.assert_allclose(lti.positions(A, B, h, u, ref[0].reshape(2, 1), 4)[:, 0], ref[::4, 0],
                               rtol=0, atol=1e-12 * np.max(np.abs(ref[:, 0])))
    x, held = ref[0], [ref[0]]
    for k in range(1, n):
        x = d.Phi @ x + d.G0[:, 0] * u[k - 1]
        held.append(x)
    held = np.array(held)
    np.testing.assert_allclose(lti.positions(A, B, h, u, ref[0].reshape(2, 1), 4, hold=True)[:, 0], held[::4, 0],
                               rtol=0, atol=1e-12 * np.max(np.abs(held[:, 0])))


def test_lowpass_is_the_foh_first_order_filter():
    """lowpass(u, h, tau) is 1/(1 + s tau) discretised FOH, started on its first input value."""
    h, tau = 1e-4, 3e-3
    u = np.random.default_rng(3).standard_normal(5000).cumsum()
    sys = lti.discretize(lti.first_order(1.0, 1.0 / (2 * np.pi * tau)), h, "foh")
    ref = _plain(sys, u - u[0]) + u[0]       # the filter is linear with unit DC gain
    np.testing.assert_allclose(lti.lowpass(u, h, tau), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_interpolate_joins_samples_linearly():
    u = np.array([0.0, 2.0, -1.0, 5.0])
    np.testing.assert_allclose(lti.interpolate(u, 4), np.interp(np.arange(13) / 4, np.arange(4), u), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(lti.interpolate(u, 1), u)


def test_batch_positions_equal_the_one_column_simulation():
    """positions() (columns side by side, every k-th node) is simulate() column by column, sampled."""
    A, B = lti.state_space(1.17e8, 491.0, 2.0)
    h, n = 2.5e-5, 4001
    rng = np.random.default_rng(2)
    U = np.cumsum(rng.standard_normal((n, 3)), axis=0)
    X0 = np.array([U[0] / 1.17e8 * 2.0, [0.0, 1e-3, -1e-3]])
    t = np.arange(n) * h
    ref = np.stack([lti.simulate(A, B, t, U[:, j], X0[:, j])[::4, 0] for j in range(3)], axis=1)
    # to rounding: positions steps the weights (g - r) u_j + r u_{j+1}, simulate g u_j + r (u_{j+1} - u_j)
    tol = 1e-12 * np.max(np.abs(ref))
    np.testing.assert_allclose(lti.positions(A, B, h, U, X0, 4), ref, rtol=0, atol=tol)
    np.testing.assert_allclose(lti.positions(A, B, h, U[:, 1:], X0[:, 1:], 1)[:, 0],
                               lti.simulate(A, B, t, U[:, 1], X0[:, 1])[:, 0], rtol=0, atol=tol)


@pytest.mark.parametrize("hold", [False, True])
@pytest.mark.parametrize("lead", [0.25, 0.625])
def test_positions_read_a_lead_after_the_grid_point_are_the_finer_grids_points(hold, lead):
    """positions(lead=) (x read a fraction of a grid step after each output point: a delay between the fine
    steps, model.Drive) equals positions on a grid 8x finer, the input linear (or held) as on the coarse
    grid, read at the points that fraction later; and lead 0 is positions without it, bit for bit."""
    A, B = lti.state_space(1.17e8, 491.0, 2.0)
    h, n, R = 2.5e-5, 801, 8
    rng = np.random.default_rng(9)
    U = np.cumsum(rng.standard_normal((n, 3)), axis=0)
    X0 = np.array([U[0] / 1.17e8 * 2.0, [0.0, 1e-3, -1e-3]])
    # the coarse input on the fine grid, one point past the end held (positions holds u there)
    Ue = np.r_[U, U[-1:]]
    fine = np.repeat(Ue, R, axis=0)[:n * R + 1] if hold else \
        np.stack([np.interp(np.arange(n * R + 1) / R, np.arange(n + 1), Ue[:, j]) for j in range(3)], axis=1)
    ref = lti.positions(A, B, h / R, fine, X0, 1, hold=hold)[int(lead * R)::4 * R][:(n - 1) // 4 + 1]
    got = lti.positions(A, B, h, U, X0, 4, hold=hold, lead=lead)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    assert np.max(np.abs(got - lti.positions(A, B, h, U, X0, 4, hold=hold))) > 1e-3 * np.max(np.abs(ref))
    assert np.array_equal(lti.positions(A, B, h, U, X0, 4, hold=hold, lead=0.0),
                          lti.positions(A, B, h, U, X0, 4, hold=hold))


def test_columns_stepped_together_are_each_column_alone_to_the_bit():
    """positions() steps columns three at a time: every column is bit for bit the one-column result
    (the same operations in the same order), for 1-7 columns and both holds."""
    A, B = lti.state_space(1.17e8, 491.0, 2.0)
    rng = np.random.default_rng(5)
    U = np.cumsum(rng.standard_normal((2001, 7)), axis=0)
    X0 = rng.standard_normal((2, 7))
    for m in range(1, 8):
        for hold in (False, True):
            got = lti.positions(A, B, 2.5e-5, U[:, :m], X0[:, :m], 4, hold=hold)
            one = np.concatenate([lti.positions(A, B, 2.5e-5, U[:, j:j + 1], X0[:, j:j + 1], 4, hold=hold)
                                  for j in range(m)], axis=1)
            assert np.array_equal(got, one), (m, hold)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6, 8])
@pytest.mark.parametrize("cutoff_hz", [7.0, 2000.0, 20_000.0])
def test_butterworth_equals_scipy(order, cutoff_hz):
    """The numpy Butterworth design is scipy.signal's butter(analog, zpk) -> zpk2ss to 1e-12."""
    from scipy import signal

    z, p, k = signal.butter(order, 2 * np.pi * cutoff_hz, analog=True, output="zpk")
    A, B, C, D = signal.zpk2ss(z, p, k)
    sys = lti.butterworth(order, cutoff_hz, gain=3.0)
    np.testing.assert_allclose(sys.A, A, rtol=1e-12, atol=0)
    np.testing.assert_allclose(sys.B, B.ravel(), rtol=1e-12, atol=0)
    np.testing.assert_allclose(sys.C, 3.0 * C.ravel(), rtol=1e-12, atol=0)
    assert sys.D == 3.0 * D.ravel()[0]
    f = np.array([0.0, cutoff_hz])
    np.testing.assert_allclose(np.abs(sys.response(f)), 3.0 * np.array([1.0, 2 ** -0.5]), rtol=1e-12)


@pytest.mark.parametrize("num,den", [([2.0], [1.0, 3.0]), ([1.0, 0.5], [2.0, 3.0, 7.0]),
                                     ([4.0, 1.0, 0.5, 2.0], [1.0, 3.0, 7.0, 0.25]), ([5.0], [2.0])])
def test_controllable_form_equals_scipy_tf2ss(num, den):
    from scipy import signal

    A, B, C, D = signal.tf2ss(num, den)
    a, b, c, d = lti.controllable_form(np.array(num), np.array(den))
    if len(den) == 1:   # a static gain: scipy keeps a 1-state system with zero A, B, C; here order 0
        assert a.shape == (0, 0) and not A.any() and not B.any() and not C.any()
        assert d == float(D.ravel()[0])
        return
    np.testing.assert_allclose(a, A, rtol=1e-12, atol=0)
    np.testing.assert_allclose(b, B.ravel(), rtol=1e-12, atol=0)
    np.testing.assert_allclose(c, C.ravel(), rtol=1e-12, atol=0)
    assert d == pytest.approx(float(D.ravel()[0]), rel=1e-12)
