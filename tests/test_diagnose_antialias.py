"""The DAQ's anti-aliasing low-pass is a nuisance of the nominal model (issue 22, brief aafir,
diagnose/antialias.py): a clean record low-passed on x by a delay-compensated linear-phase FIR at
0.45 fs (on a grid 8x finer, before decimation, as a DAQ does) answers `none` with the low-pass
reported; the low-pass does not absorb an effect behind the same filter. Records simulated here,
exactly (ZOH DAC, (15) per fine step, (6) discretised exactly), not with the model the fit uses."""

import math

import numpy as np
from scipy import signal

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv

from .synthetic_stages import duhem_charge

R = 8


def _mode(q, dt, f, zeta, gain):
    """A mode x'' = -w^2 x - 2 zeta w x' + gain w^2 q, q held over each step (exact ZOH), at rest at q[0]'s equilibrium."""
    w = 2 * np.pi * f
    A = np.array([[0, 1], [-w * w, -2 * zeta * w]])
    B = np.array([[0], [gain * w * w]])
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    # a linear recursion: as a filter of q (the state at the equilibrium of q[0])
    num, den = signal.ss2tf(Ad, Bd, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    y = signal.lfilter(num[0], den, q - q[0])
    return y + gain * q[0]


def _record(tmp_path, name, mode2=False, amplifier=False, fs=5000.0, n=10000, f1=720.0, noise=0.5e-9, seed=6,
            stroke=120e-6, fir=True):
    """CSV of steps (a staircase DAC) on a stage with first mode f1 [Hz]; x through the 0.45 fs FIR AA (without
    the low-pass in the model this clean record was named a second mode: 1.04 nm on a 0.50 nm floor), or
    (fir False) sampled directly."""
    rng = np.random.default_rng(seed)
    T, dt = 1 / fs, 1 / (fs * R)
    t = np.arange(n) * T
    U = 100.0
    lev = rng.uniform(0.1, 1.0, 8) * U
    u = lev[np.minimum((t / (n * T) * 8).astype(int), 7)]
    uf = np.repeat(u, R)
    if amplifier:     # 1 sample late, first-order at 300 Hz
        e = math.exp(-2 * math.pi * 300.0 * dt)
        uf = np.r_[np.full(R, uf[0]), uf[:-R]]
        uf = signal.lfilter([1 - e], [1, -e], uf, zi=[e * uf[0]])[0]
    a, c = 1.5 / U, 1e-6
    q = duhem_charge(uf, a, 0.08 * 1.5 * c, c)
    gain = stroke / (c * U)
    x = _mode(q, dt, f1, 0.015, gain)
    if mode2:
        x = x + _mode(q, dt, 1800.0, 0.02, 0.12 * gain)
    if not fir:
        x = x[::R] + noise * rng.standard_normal(n)
    else:
        x = x + noise * math.sqrt(R / 0.9) * rng.standard_normal(len(x))
        h = signal.firwin(16 * R + 1, 0.45 * fs, fs=fs * R)
        d = (len(h) - 1) // 2
        x = np.convolve(np.r_[np.full(d, x[0]), x, np.full(d, x[-1])], h, mode="valid")[::R]
    path = tmp_path / f"{name}.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    return read_run(path)


def test_a_clean_record_behind_a_fir_anti_aliasing_filter_answers_none(tmp_path):
    res = diagnose(_record(tmp_path, "clean"))
    assert res.effect == "none", res.reason
    # the low-pass found where it is (0.45 fs = 2250 Hz) and said so
    assert abs(res.nominal.antialias_cutoff_hz - 2250.0) <= 100.0, res.nominal
    assert "anti-aliasing low-pass on x fitted" in res.model_reason, res.model_reason


def test_a_second_mode_behind_the_same_filter_is_still_named(tmp_path):
    res = diagnose(_record(tmp_path, "mode2", mode2=True))
    assert res.effect == "second_resonance", res.reason


def test_a_second_mode_is_fitted_with_the_records_nuisances_refitted(tmp_path):
    """No low-pass on x and a hold DAC: the nominal model, biased by a 1800 Hz mode of 0.12 x the first mode's
    gain, picks a low-pass at 0.3 fs and u linear between samples half a sample late; the mode fitted with those
    held left 29.3 nm (0.5 nm noise). Refitted with it (diagnose/nuisance.py): the mode, no low-pass, the
    true timing, the residual at the noise."""
    res = diagnose(_record(tmp_path, "mode2_direct", mode2=True, fir=False))
    assert res.verdict == "second_resonance", res.reason
    mode = res.effects[0].params
    assert abs(mode.resonance_hz - 1800.0) < 5.0 and abs(mode.zeta - 0.02) < 0.002, mode
    assert res.residual_rms_after < 0.6e-9, res.residual_rms_after
    stage = res.augmented.stage
    # the delay is continuous (diagnose/delay.py): the true timing to a thousandth of a sample (5 kHz)
    assert stage.u_held and abs(stage.delay_s) < 1e-3 / 5000.0 and stage.antialias_span_samples == 0, stage


def test_the_noise_floor_behind_the_low_pass_reads_where_the_noise_entered():
    """White noise of unit variance before the filter (the sensor's), after it (the converter's) or both: the
    first/second-difference estimate reads 1 within 2 %; the plain first difference reads 9-16 % low on noise
    before the filter, a fixed factor for it as much high on noise after it."""
    from piezorun.analysis.diagnose.antialias import first_difference_sigma, taps

    rng = np.random.default_rng(3)
    n, fine = 100_000, 4
    for aa in ((0.45, 16), (0.35, 32)):
        pre = signal.oaconvolve(rng.standard_normal(n * fine), taps(aa[0], aa[1], fine), mode="same")[::fine]
        pre /= pre.std()
        post = rng.standard_normal(n)
        plain = np.std(np.diff(pre)) / math.sqrt(2)
        assert plain < 0.95, plain         # the case the estimate is for
        for share in (0.0, 0.5, 1.0):
            y = math.sqrt(share) * pre + math.sqrt(1 - share) * post
            sigma, detail = first_difference_sigma(y, aa, fine)
            assert abs(sigma - 1.0) < 0.02, (aa, share, sigma)
            assert f"{100 * share:.0f} %" in detail or share not in (0.0, 1.0), detail
    assert first_difference_sigma(post, None, fine) is None


def _mode_above_the_band(tmp_path, n=10000, fs=16000.0, f1=3000.0, f2=5600.0, g2=0.42, noise=2.7e-9, seed=8):
    """CSV of a multisine to 1.05 f1, u linear between samples (FOH on a grid 8x finer), (15) exact per fine
    step, the first mode (6) at f1 (zeta 0.06) plus a second one at f2 (zeta 0.016) of g2 x its gain on the
    same charge, both exact; x sampled directly with white noise [m]."""
    from .synthetic_stages import multisine

    rng = np.random.default_rng(seed)
    T = 1 / fs
    t = np.arange(n) * T
    U = 40.0
    u = multisine(t, 1.05 * f1, U, rng)
    uf = np.interp(np.arange(n * R) * T / R, t, u)
    a, c = 1.8 / U, 1e-6
    q = duhem_charge(uf, a, 0.1 * c, c)
    gain = 2.2e-6 / (c * U)

    def mode(f, zeta, g):
        w = 2 * np.pi * f
        A, B = np.array([[0, 1], [-w * w, -2 * zeta * w]]), np.array([[0], [g * w * w]])
        Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), T / R, method="foh")
        num, den = signal.ss2tf(Ad, Bd, np.array([[1.0, 0.0]]), np.zeros((1, 1)))
        return signal.lfilter(num[0], den, q - q[0]) + g * q[0]

    x = (mode(f1, 0.06, gain) + mode(f2, 0.016, g2 * gain))[::R] + noise * rng.standard_normal(n)
    path = tmp_path / "mode_above.csv"
    write_csv(path, {"t": t, "u": u, "x": x})
    return read_run(path)


def test_a_strong_mode_above_the_drives_band_is_found_from_a_start_without_the_parents_nuisances(tmp_path):
    """A second mode of 0.42 x the first's gain at 1.87 f1, above the drive's band: the nominal model takes part of
    it into a timing lead and a low-pass on x; the mode searched from those ended at its lower bound and the
    record was answered `unexplained` (31.1 nm left on a 2.64 nm floor). Fitted also from its own guess without
    them (selection._fit_at_null_nuisances): the mode, its damping, the residual at the floor."""
    res = diagnose(_mode_above_the_band(tmp_path))
    assert res.verdict == "second_resonance", res.reason
    mode = res.effects[0].params
    assert abs(mode.resonance_hz - 5600.0) < 30.0 and abs(mode.zeta - 0.016) < 0.002, mode
    assert abs(mode.gain - 0.42) < 0.03, mode
    assert res.residual_rms_after < 1.05 * res.noise_rms, (res.residual_rms_after, res.noise_rms)
