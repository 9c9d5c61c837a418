"""plant/truth_effects.displacement: the displacement the truth plant adds without being driven (the
effect modules' truth contributions); the fit bases live in analysis/bases.py."""

import numpy as np
import pytest

from piezorun.analysis import bases
from piezorun.config import PlantEffectConfig
from piezorun.plant import truth_effects as fx
from piezorun.plant.truth_effects import displacement


class _Disturbance:
    @staticmethod
    def displacement_disturbance(e, n, h, rng):
        d = displacement([e], n, h, rng)
        return np.zeros(n) if d is None else d


def test_no_disturbance_for_driven_effects():
    e = PlantEffectConfig(name="creep", creep_gains=[0.02], creep_taus=[1.0])
    assert np.all(_Disturbance.displacement_disturbance(e, 1000, 1e-4, np.random.default_rng(0)) == 0.0)


def test_quadratic_drift_reaches_its_value_at_the_end():
    e = PlantEffectConfig(name="drift", drift_quadratic=3e-8, drift_walk=0.0)
    n, h = 10001, 1e-4
    d = _Disturbance.displacement_disturbance(e, n, h, np.random.default_rng(0))
    t = np.arange(n) * h
    np.testing.assert_allclose(d, 3e-8 * (t / t[-1]) ** 2, rtol=0, atol=1e-22)


def test_drift_walk_has_its_intensity():
    """Wiener increments over h have std walk sqrt(h) [m]."""
    e = PlantEffectConfig(name="drift", drift_quadratic=0.0, drift_walk=2e-9)
    h = 1e-4
    d = _Disturbance.displacement_disturbance(e, 200001, h, np.random.default_rng(1))
    assert d[0] == 0.0
    assert np.std(np.diff(d)) == pytest.approx(2e-9 * np.sqrt(h), rel=0.01)


def test_pickup_is_the_harmonics_with_the_generators_phases():
    e = PlantEffectConfig(name="periodic_disturbance", pickup_hz=50.2, pickup_amplitudes=[3e-9, 1e-9])
    n, h = 5000, 1e-4
    d = _Disturbance.displacement_disturbance(e, n, h, np.random.default_rng(2))
    phases = np.random.default_rng(2).uniform(0, 2 * np.pi, 2)
    t = np.arange(n) * h
    ref = 3e-9 * np.sin(2 * np.pi * 50.2 * t + phases[0]) + 1e-9 * np.sin(2 * np.pi * 100.4 * t + phases[1])
    np.testing.assert_allclose(d, ref, rtol=0, atol=1e-23)


def test_fit_bases_live_with_their_effects_not_in_the_plant():
    """plant/ keeps what the truth plant runs; each effect's fit side (basis, bounds, guess) is in its
    module of piezorun/effects/ (issue 21 item 1), the diagnosis' registry of candidates."""
    from piezorun import effects
    from piezorun.effects._fit import EffectFit

    for name in effects.names():
        fit = effects.get(name).module.FIT
        assert isinstance(fit, EffectFit) and fit.name == name
    assert [f.name for f in effects.fit_candidates()] == list(effects.names()) + ["cross_coupling"]
    for name in ("mode", "drift_basis", "periodic_basis"):
        assert not hasattr(fx, name)


def test_drift_hat_functions():
    """drift_basis: hat j is max(0, 1 - |s - j|) on the knot coordinate s, j = 1..knots."""
    t = np.linspace(0.3, 7.9, 1001)
    for knots in (1, 4, 7):
        s = (t - t[0]) / (t[-1] - t[0]) * knots
        ref = np.stack([np.clip(1.0 - np.abs(s - j), 0.0, None) for j in range(1, knots + 1)], axis=1)
        np.testing.assert_allclose(bases.drift_basis(t, knots).toarray(), ref, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- mains pickup: the frequency search

def _pickup_problem(t, r):
    from types import SimpleNamespace
    return SimpleNamespace(slices=[slice(0, len(t))], ident=(np.arange(len(t)) // 500) % 2 == 0,
                           runs=[SimpleNamespace(t=t)], look=None, T=t[1] - t[0]), r


@pytest.mark.parametrize("f_mains", [50.0 * 1.002, 60.0 * 0.998])
def test_pickup_search_takes_the_mains_line_not_a_drive_harmonic(f_mains):
    """A 2 s record at 10 kHz whose residual holds a rate term's remainder at a 5 Hz triangle's odd
    harmonics (1/k^2: the 9th, at 45 Hz, 5x the mains line) and a mains line of harmonics 1, 3, 5: the
    search over 40-70 Hz returned 45 Hz (its 3rd and 5th 'harmonics' the drive's 27th and 45th); within
    1 % of 50 or 60 Hz it finds the mains frequency to a tenth of a bin (0.05 Hz)."""
    from piezorun.effects.periodic_disturbance import _pickup_frequency
    rng = np.random.default_rng(3)
    fs = 10000.0
    t = np.arange(20000) / fs
    r = sum(5.0 * 81 / k ** 2 * np.sin(2 * np.pi * 5.0 * k * t + k) for k in range(9, 60, 2) if k != 9)
    r = r + 5.0 * np.sin(2 * np.pi * 45.0 * t)
    r = r + np.sin(2 * np.pi * f_mains * t) + 0.6 * np.sin(2 * np.pi * 3 * f_mains * t + 1) \
        + 0.4 * np.sin(2 * np.pi * 5 * f_mains * t + 2) + 0.2 * rng.standard_normal(len(t))
    pb, r = _pickup_problem(t, r)
    assert _pickup_frequency(pb, r, fs) == pytest.approx(f_mains, abs=0.05)


class _Mech:
    """A dynamic problem's mechanics map (analysis/diagnose/problem.Problem.mech) without data."""

    quasi_static = False

    @staticmethod
    def mech(nl):
        w = 2 * np.pi * np.exp(nl[1])
        return np.exp(nl[0]), w * w, 2 * np.exp(nl[2]) * w


def test_a_lag_traded_out_of_a_bent_mode_keeps_the_response_below_it():
    # a parent that bent its mode (zeta 0.78 at 7.3 kHz) to mimic a 5.3 kHz amplifier and 25 us of
    # delay: the traded mechanics with that amplifier and no delay match it to second order below the
    # mode, so the mismatch falls 8x per halving of the frequency (third order); the parent itself
    # with the amplifier added does not (first order: 2x)
    from piezorun.effects.actuator_dynamics import _lag_traded
    nl = np.log([0.05, 7312.0, 0.783])
    lo, hi = np.log([1e-3, 20.0, 1e-3]), np.log([10.0, 9000.0, 2.0])
    tau, dt = 3e-5, -2.5e-5
    m = _lag_traded(_Mech, nl, tau, dt, lo, hi)
    assert m is not None and np.exp(m[2]) < np.exp(nl[2])

    def W(v, f, tau=0.0, d=0.0):
        _, a0, a1 = _Mech.mech(v)
        s = 2j * np.pi * f
        return a0 / (s * s + a1 * s + a0) / (1 + tau * s) * np.exp(-s * d)

    def err(v, f):
        return abs(np.log(W(v, f, tau, dt) / W(nl, f)))
    e1, e2 = err(m, 100.0), err(m, 50.0)
    assert 6.0 < e1 / e2 < 10.0, (e1, e2)
    assert err(m, 100.0) < 1e-2 * err(nl, 100.0)
    assert _lag_traded(_Mech, nl, 1e-7, 0.0, lo, hi) is None        # ideal: nothing to trade
    assert _lag_traded(_Mech, nl, 1e-3, 0.0, lo, hi) is None        # more lag than the parent has
