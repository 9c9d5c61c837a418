"""A candidate fitted on a bent nominal model (issue 22; diagnose/selection._bent, _fit_fresh): a rate-dependent
loop driven well below the first mode bends the nominal fit's damping to its bound and its timing to the end of
its range; the rate term is then also fitted from the first look's start without them. Record simulated here
(the tests' own generator: (15) with a rate-dependent width, exact per step; (6) exact (FOH) on a grid 8x finer),
not with the model the fit uses."""

import math

import numpy as np
from scipy import signal

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv

from .synthetic_stages import duhem_charge


def _record(tmp_path, fs=2230.0, n=10000, f1=205.0, zeta=0.17, fd=21.0, w=2.0, noise=0.0037, seed=3):
    """CSV of a sine at fd [Hz], then at 3 fd, 0..64 V (u linear between samples), on a stage of first mode f1
    [Hz]; a 100 nm stroke, white noise of ``noise`` x the stroke."""
    rng = np.random.default_rng(seed)
    R, T = 8, 1 / fs
    t = np.arange(n) * T
    U = 32.0
    u = U + U * np.where(np.arange(n) < n // 2, np.sin(2 * np.pi * fd * t), np.sin(2 * np.pi * 3 * fd * t))
    dt = T / R
    uf = np.interp(np.arange(n * R) * dt, t, u)
    v90 = np.quantile(np.abs(np.diff(uf)) / dt, 0.9)
    widen = 1 + w * np.abs(np.diff(uf, prepend=uf[0])) / dt / v90     # b (1 + w |du/dt| / v90)
    q = duhem_charge(uf, 0.8 / U, 0.15, 1.0, widen)
    wn = 2 * np.pi * f1
    A, B = np.array([[0, 1], [-wn * wn, -2 * zeta * wn]]), np.array([[0], [wn * wn]])
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="foh")
    num, den = signal.ss2tf(Ad, Bd, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    x = (signal.lfilter(num[0], den, q - q[0]) + q[0])[::R]
    x = x * 1e-7 / np.ptp(x)
    x = x + noise * 1e-7 * rng.standard_normal(n)
    path = tmp_path / "rate_low.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    return read_run(path)


def test_a_rate_term_on_a_nominal_bent_to_its_damping_bound_is_fitted_from_the_first_look(tmp_path):
    """The nominal fit puts the rate's lag into zeta = 2 (its bound) and a -1 sample delay. From that parent the
    rate term was still named but left 1.26x the floor with f1 = 177 Hz, zeta 0.23 (the generator's 205 Hz,
    0.17); fitted also from the first look's start without the delay: the generator's mechanics, the floor."""
    res = diagnose(_record(tmp_path))
    assert res.nominal.a1 / (2 * math.sqrt(res.nominal.a0bar)) > 1.9, res.nominal    # the bent parent (zeta at 2)
    assert res.verdict == "rate_dependent_hysteresis", res.reason
    st = res.augmented.stage
    f1, zeta = math.sqrt(st.a0bar) / (2 * math.pi), st.a1 / (2 * math.sqrt(st.a0bar))
    assert abs(f1 - 205.0) < 4.0 and abs(zeta - 0.17) < 0.015, (f1, zeta)
    assert res.residual_rms_after < 1.1 * res.noise_rms, (res.residual_rms_after, res.noise_rms)
