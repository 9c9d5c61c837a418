"""The cross_coupling effect (effects/cross_coupling.py): other drives' linear paths to x.

References: the Kautz / Laguerre basis is orthonormal (Wahlberg 1994; Heuberger et al. 2005 ch. 2):
the Gram matrix of its impulse responses is the identity, and its closed-form frequency response is
the DFT of its impulse response. Seeded synthetic stages with a known coupling path: the exact ZOH of
a continuous mode (scipy cont2discrete) is recovered, and BIC (Schwarz 1978) picks the order of a path
built from the basis itself.
"""

import numpy as np
import pytest
from pydantic import ValidationError

from piezorun.effects import cross_coupling as cc

FS = 6400.0
T = 1.0 / FS


def test_basis_is_orthonormal_and_its_closed_form_is_its_dft():
    poles = cc.mode_poles(300.0, 0.05, T) + [cc.real_pole(20.0, T)]
    imp = np.zeros(4 * 6400)
    imp[0] = 1.0
    B = cc.basis(imp, poles, 3)
    assert B.shape == (len(imp), cc.basis_size(poles, 3)) == (len(imp), 9)
    assert np.abs(B.T @ B - np.eye(9)).max() < 1e-10
    f = np.fft.rfftfreq(len(imp), T)
    k = [0, 200, 1200, 4000]          # 0, 50, 300, 1000 Hz: on the DFT's lines
    assert np.abs(cc.basis_frequency_response(poles, 3, f[k], T) - np.fft.rfft(B, axis=0)[k]).max() < 1e-9


def stage(seed=0, n=4 * 6400, gains=(20e-9, -8e-9), mode_hz=300.0, zeta=0.05, noise=0.2e-9):
    """u drives x through a mode of its own (the main path); u_2, u_3 through the truth paths."""
    rng = np.random.default_rng(seed)
    d = cc.excitation(n, T, 1 + len(gains), rng, rms=1.0, band_hz=(1.0, 1000.0))
    u, other = d[:, 0], d[:, 1:]
    x_main = cc.truth_paths(u[:, None], T, [100e-9], mode_hz, zeta)
    x_c = cc.truth_paths(other, T, list(gains), mode_hz, zeta)
    return u, other, x_main + x_c + noise * rng.standard_normal(n), x_c


def test_known_coupling_path_recovered_jointly_with_the_main_path():
    u, other, x, x_c = stage()
    poles = cc.mode_poles(300.0, 0.05, T)
    main, _ = cc.columns(u[:, None], T, [1], poles)
    res, _, info = cc.fit(x, other, T, poles, names=("u_2", "u_3"), base=main, max_order=4)
    assert [p.order for p in res.paths] == [1, 1]      # one repetition holds a path with the basis' mode
    assert [p.drive for p in res.paths] == ["u_2", "u_3"]
    assert res.paths[0].static_gain == pytest.approx(20e-9, rel=1e-3)
    assert res.paths[1].static_gain == pytest.approx(-8e-9, rel=1e-3)
    # the whole path, not only its gain: the contribution within the noise's share
    err = res.contribution(other) - x_c
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * np.sqrt(np.mean(x_c ** 2))
    # at the mode: the truth's response (ZOH of k w^2 / (s^2 + 2 zeta w s + w^2))
    from scipy.signal import cont2discrete, freqz
    w = 2 * np.pi * 300.0
    num, den, _ = cont2discrete(([w * w], [1, 2 * 0.05 * w, w * w]), T, method="zoh")
    _, h = freqz(np.ravel(num), den, worN=[300.0, 50.0], fs=FS)
    got = cc.frequency_response(res.paths[0], np.array([300.0, 50.0]), T)
    assert np.abs(got - 20e-9 * h).max() < 0.01 * 20e-9 * abs(h[0])


def test_mode_off_by_five_percent_costs_orders_not_accuracy():
    u, other, x, x_c = stage(seed=1)
    poles = cc.mode_poles(315.0, 0.08, T)            # the main path's fit, 5 % off
    # the main path needs repetitions too (with 3 its misfit leaks into the paths: 5.5 % error)
    main, _ = cc.columns(u[:, None], T, [5], poles)
    res, _, _ = cc.fit(x, other, T, poles, base=main, max_order=8)
    assert all(p.order > 1 for p in res.paths)
    err = res.contribution(other) - x_c
    assert np.sqrt(np.mean(err ** 2)) < 0.02 * np.sqrt(np.mean(x_c ** 2))     # measured 0.96 %


@pytest.mark.parametrize("true_orders", [(2, 0), (0, 3), (1, 2)])
def test_bic_picks_the_true_order_on_a_clean_case(true_orders):
    rng = np.random.default_rng(sum(true_orders))
    n = 3 * 6400
    poles = cc.mode_poles(400.0, 0.1, T)
    other = cc.excitation(n, T, 2, rng, rms=1.0, band_hz=(1.0, 1500.0))
    x = np.zeros(n)
    for j, o in enumerate(true_orders):
        coef = 10e-9 * (0.5 + rng.random(cc.basis_size(poles, o))) * rng.choice([-1, 1], cc.basis_size(poles, o))
        x += cc.path_response(other[:, j], poles, o, 5e-9, coef)
    x += 0.05e-9 * rng.standard_normal(n)
    res, _, info = cc.fit(x, other, T, poles, max_order=5)
    assert tuple(p.order for p in res.paths) == true_orders, info["orders_tried"]


def test_given_orders_are_kept():
    u, other, x, _ = stage(seed=2)
    res, _, info = cc.fit(x, other, T, cc.mode_poles(300.0, 0.05, T), orders=[2, 0])
    assert [p.order for p in res.paths] == [2, 0] and info["orders_tried"] == {}
    assert len(res.paths[0].coefficients) == 4 and res.paths[1].coefficients == []


def test_truth_of_params_is_seeded_and_shaped():
    p = cc.Params(name="cross_coupling", gains=[10e-9, 5e-9], mode_hz=500.0)
    d1, x1 = cc.truth(p, n=5000, T=T, rng=np.random.default_rng(3))
    d2, x2 = cc.truth(p, n=5000, T=T, rng=np.random.default_rng(3))
    assert d1.shape == (5000, 2) and np.array_equal(x1, x2)
    assert np.sqrt(np.mean(d1 ** 2, axis=0)) == pytest.approx([5.0, 5.0])


@pytest.mark.parametrize("call, needle", [
    (lambda: cc.basis(np.ones(10), [[1.0, 0.0]], 1), "poles[0]: |z| = 1 is not inside the unit circle"),
    (lambda: cc.basis(np.ones(10), [[0.5, 0.0]], -1), "order: need an integer >= 0"),
    (lambda: cc.basis(np.ones(10), [], 1), "poles: at least one pole"),
    (lambda: cc.mode_poles(300.0, 0.05, 0.0), "T: must be finite and > 0 [s], got 0.0"),
    (lambda: cc.mode_poles(-3.0, 0.05, T), "mode_hz: must be finite and > 0 [Hz]"),
    (lambda: cc.columns(np.full((10, 2), np.nan), T, [1, 1], [[0.5, 0.0]]), "drives: column 0 is not finite"),
    (lambda: cc.columns(np.ones((10, 2)), T, [1], [[0.5, 0.0]]), "orders: need 2 integers >= 0"),
    (lambda: cc.fit(np.ones(20), np.ones((20, 1)) * np.arange(20)[:, None], T, [[0.5, 0.5]], max_order=12),
     "y: 20 fitted samples for up to 25 coefficients: too short a record"),
    (lambda: cc.fit(np.ones(19), np.ones((20, 1)), T, [[0.5, 0.5]]), "y: 19 samples, drives have 20"),
    (lambda: cc.path_response(np.ones(10), [[0.5, 0.5]], 1, 0.0, [1.0]), "coefficients: 1 given, the basis of order 1 has 2"),
])
def test_bad_input_refused_in_one_line_naming_the_argument(call, needle):
    with pytest.raises(cc.CrossCouplingError) as exc:
        call()
    assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


@pytest.mark.parametrize("kw, needle", [
    ({"orders": [1, 2], "gains": [1e-9]}, "orders: 2 entries for 1 drives"),
    ({"drive_band_hz": (10.0, 5.0)}, "drive_band_hz: need 0 < low < high"),
    ({"gain": [1e-9]}, "Extra inputs are not permitted"),
    ({"max_order": "3"}, "max_order"),
])
def test_params_refuse_bad_values(kw, needle):
    with pytest.raises(ValidationError) as exc:
        cc.Params(name="cross_coupling", **kw)
    assert needle in str(exc.value)


def test_a_second_mode_of_a_path_is_found_in_the_residual_and_fits_with_one_repetition():
    """u_2's path has the main path's mode (300 Hz) and one of its own (1.2 kHz, zeta 0.02): the peak of
    the residual's multi-input frequency response to u_2 (main path known, as the parent fit gives it)
    puts the second mode within 0.5 % (f) and 25 % (zeta); a basis on both modes then holds the path
    with one repetition (within 5 % of its RMS), where the first mode alone leaves most of it (orders by
    BIC up to 4)."""
    rng = np.random.default_rng(5)
    n = 4 * 6400
    d = cc.excitation(n, T, 2, rng, rms=1.0, band_hz=(1.0, 2500.0))
    u, u2 = d[:, 0], d[:, 1:]
    x_main = cc.truth_paths(u[:, None], T, [100e-9], 300.0, 0.05)
    x_c = cc.truth_paths(u2, T, [20e-9], 300.0, 0.05) + cc.truth_paths(u2, T, [5e-9], 1200.0, 0.02)
    x = x_main + x_c + 0.2e-9 * rng.standard_normal(n)
    f, H, P = cc.frequency_responses(x - x_main, np.c_[u2, u], FS)
    modes = cc.peak_modes(f, H[:, 0], P[:, 0], band_hz=(20.0, 0.45 * FS), count=3, exclude_hz=(300.0,))
    assert modes[0][0] == pytest.approx(1200.0, rel=5e-3) and modes[0][1] == pytest.approx(0.02, rel=0.25), modes
    main, _ = cc.columns(u[:, None], T, [1], cc.mode_poles(300.0, 0.05, T))
    one = cc.mode_poles(300.0, 0.05, T)
    both = cc.discrete_poles(cc.mode_s(300.0, 0.05) + cc.mode_s(*modes[0]), T)
    # measured: 2.3 % of the path's RMS with both modes, 59 % with the first alone (orders up to 4)
    for poles, order_max, share in ((one, 4, None), (both, 1, 0.05)):
        res, _, _ = cc.fit(x, u2, T, poles, base=main, max_order=order_max)
        err = np.sqrt(np.mean((res.contribution(u2) - x_c) ** 2)) / np.sqrt(np.mean(x_c ** 2))
        if share is None:
            first_only = err
        else:
            assert res.paths[0].order == 1 and err < share < first_only, (err, first_only)


def test_discrete_poles_of_a_mode_are_mode_poles():
    assert np.allclose(cc.discrete_poles(cc.mode_s(300.0, 0.05), T), cc.mode_poles(300.0, 0.05, T))
    assert np.allclose(cc.discrete_poles(cc.mode_s(300.0, 1.5), T), cc.mode_poles(300.0, 1.5, T))
