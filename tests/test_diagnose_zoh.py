"""A hold DAC's staircase is integrated exactly (issue 22, brief nullfp): the model's ``hold`` timing
is u[k] over [t_k, t_k + T) as a zero-order hold, so a clean record of a stage driven through a ZOH
DAC (simulated here exactly, at the sample rate, from the paper's (6) and (15)) answers `none`. The
staircase integrated as linear between grid points rose over the fine step after t_k (T/8 late at
fine = 4): on a multisine to 2 kHz at 20 kHz that misfit was 100x the noise and was named an effect."""


import numpy as np

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv

from .synthetic_stages import duhem_charge, multisine, zoh_mode
from piezorun.analysis.model import Drive, charge_basis, mechanics


def _zoh_record(fs=20000.0, n=20000, f1=1000.0, zeta=0.03, U=150.0, noise=0.5e-9, seed=3, skew=0.0):
    """t, u, x of a clean stage behind a ZOH DAC: q held over each sample, (6) discretised exactly
    (ZOH), at rest at the first value's equilibrium; a multisine to 2 kHz repeating 4 times; ``skew``
    [samples, 0 <= skew < 1]: x converted that long after the DAC's update (one partial ZOH step)."""
    rng = np.random.default_rng(seed)
    T = 1 / fs
    t = np.arange(n) * T
    u = multisine(t, 2000.0, U, rng)
    a, c = 1.5 / U, 1e-6
    q = duhem_charge(u, a, 0.1 * 1.5 * c, c)
    gain = 12e-6 / (c * U)                  # [m/C]: a 12 um stroke
    w = 2 * np.pi * f1
    Ad, Bd = zoh_mode(f1, zeta, gain, T)
    X = np.zeros((n, 2))
    X[0, 0] = gain * q[0]
    for k in range(n - 1):
        X[k + 1] = Ad @ X[k] + Bd * q[k]
    if skew:
        As, Bs = zoh_mode(f1, zeta, gain, skew * T)
        X = X @ As.T + np.outer(q, Bs)
    return t, u, X[:, 0] + noise * rng.standard_normal(n), (a, w * w, 2 * zeta * w)


def test_held_mechanics_are_the_exact_zoh_response():
    t, u, x, (a, a0bar, a1) = _zoh_record(n=4000, noise=0.0)
    T = t[1] - t[0]
    cols, h = charge_basis(u, T, 4, a, Drive(hold=True))
    M = mechanics(cols, h, a0bar, a1, 4, hold=True)
    X = np.c_[M, np.ones(len(u))]
    coef = np.linalg.lstsq(X, x, rcond=None)[0]
    r = X @ coef - x
    # exact up to round-off (the linear-between-points integration of the staircase left 1 % of x's RMS)
    assert np.sqrt(np.mean(r ** 2)) <= 1e-6 * np.std(x), np.sqrt(np.mean(r ** 2))


def test_a_clean_record_behind_a_zoh_dac_answers_none(tmp_path):
    t, u, x, _ = _zoh_record()
    path = tmp_path / "zoh.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    res = diagnose(read_run(path))
    assert res.effect == "none", res.reason
    assert res.nominal.u_held, res.nominal
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)


def test_a_clean_record_converted_between_the_fine_steps_answers_none_at_its_skew(tmp_path):
    """x converted 0.37 samples after a ZOH DAC's update (a converter's skew, between the quarter-sample
    fine steps): the delay is fitted between the fine steps (diagnose/delay.py), and the record is clean.
    With the delay on the quarter-sample grid alone (main 0f58893) it was read as u linear between samples
    0.25 samples late behind a low-pass, 59x the floor, and an amplifier named (14x)."""
    t, u, x, _ = _zoh_record(skew=0.37)
    path = tmp_path / "skew.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    res = diagnose(read_run(path))
    assert res.nominal.u_held, res.nominal
    assert abs(res.nominal.delay_s * 20000.0 + 0.37) < 0.01, res.nominal.delay_s
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)
    assert res.effect == "none", res.reason
