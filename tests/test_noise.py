"""Noise floor (analysis/noise.py) on records whose true noise is known: seeded simulations and a real
fine-steering-mirror record whose two periods give the noise by their difference."""

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from piezorun.analysis.noise import input_period, noise_floor

DATA = Path(__file__).parent / "data" / "fsm_300mV_ch0_r0.npy"
SIGMA = 20e-9   # [m] white sensor noise of the simulated records


def first_difference(y):
    """The old estimate (robust std of first differences / sqrt 2), for comparison."""
    return noise_floor(y, y, 1.0, method="first_difference").sigma


def stage(u, fs, f1=800.0, zeta=0.05, gain=1e-7):
    """A second-order stage (bilinear discretisation of gain w^2 / (s^2 + 2 zeta w s + w^2)) [m/V]."""
    w = 2 * np.pi * f1
    b, a = signal.bilinear([gain * w * w], [1, 2 * zeta * w, w * w], fs)
    return signal.lfilter(b, a, u)


def multisine(P, fs, f_hi, rng):
    f = np.fft.rfftfreq(P, 1 / fs)
    U = np.zeros(len(f), complex)
    sel = (f > 5) & (f < f_hi)
    U[sel] = np.exp(1j * rng.uniform(0, 2 * np.pi, sel.sum()))
    u = np.fft.irfft(U, P)
    return 50 * u / np.std(u)


def test_periodic_multisine_from_the_periods():
    rng = np.random.default_rng(1)
    fs, P = 10000.0, 4096
    u = np.tile(multisine(P, fs, 3000.0, rng), 4)
    x = stage(u, fs) + SIGMA * rng.standard_normal(len(u))
    est = noise_floor(x, u, fs)
    assert est.method == "periods" and "4096 samples" in est.detail
    assert est.sigma == pytest.approx(SIGMA, rel=0.2)
    # the first-difference estimate the tool used before: the broadband response survives differencing
    assert first_difference(x) > 50 * SIGMA


def test_broadband_record_without_periods_from_the_band_above_it():
    rng = np.random.default_rng(2)
    fs, n = 10000.0, 40000
    u = 30 * signal.lfilter(*signal.butter(6, 0.3), rng.standard_normal(n))   # noise up to 1.5 kHz
    x = stage(u, fs) + SIGMA * rng.standard_normal(n)
    assert input_period(u) is None
    est = noise_floor(x, u, fs)
    assert est.method == "band"
    assert est.sigma == pytest.approx(SIGMA, rel=0.2)
    assert first_difference(x) > 20 * SIGMA


@pytest.mark.parametrize("drive_hz", [1.0, 0.73])   # 0.73 Hz: the period is no whole number of samples
def test_upsampled_record(drive_hz):
    """Sampled at 73 Hz, linearly interpolated to 1 kHz: the noise is band-limited; the truth is the RMS
    of the interpolated noise itself (what a perfect model would leave)."""
    rng = np.random.default_rng(3)
    f0, dur = 73.0, 30.0
    t0 = np.arange(int(f0 * dur)) / f0
    u0 = 10 + 10 * np.sin(2 * np.pi * drive_hz * t0)
    e0 = SIGMA * rng.standard_normal(len(t0))
    t = np.arange(int(dur * 1000)) / 1000.0
    t = t[t <= t0[-1]]
    u, x, e = (np.interp(t, t0, v) for v in (u0, 1e-7 * u0 + e0, e0))
    truth = np.sqrt(np.mean(e**2))
    est = noise_floor(x, u, 1000.0)
    assert est.sigma == pytest.approx(truth, rel=0.2), est
    assert first_difference(x) < 0.3 * truth          # differencing sees only the interpolation steps
    band = noise_floor(x, u, 1000.0, method="band")
    assert band.sigma == pytest.approx(truth, rel=0.2), band


def test_slow_sine_both_estimators():
    rng = np.random.default_rng(4)
    fs = 5000.0
    t = np.arange(50000) / fs
    u = 75 + 75 * np.sin(2 * np.pi * t)
    x = 1e-7 * u + SIGMA * rng.standard_normal(len(t))
    est = noise_floor(x, u, fs)
    assert est.method == "periods" and input_period(u) == 5000
    assert est.sigma == pytest.approx(SIGMA, rel=0.2)
    assert noise_floor(x, u, fs, method="band").sigma == pytest.approx(SIGMA, rel=0.2)


@pytest.mark.parametrize("f_mains", [50.0, 60.0])
def test_mains_line_at_the_bands_lower_edge_is_not_noise(f_mains):
    """Issue 22's blind set: a 2 s record of a 2 Hz sine (band from ~59 Hz at 10 kHz) with a 60 Hz pickup of
    harmonics 1, 3, 5 at 6x the noise RMS read a floor of 6.6x the noise (the running median's edge
    windows repeated the edge bin, which held the mains line) and the record was called `none`. Lines
    are a few bins of the band: its running median must not see them."""
    rng = np.random.default_rng(6)
    fs = 10000.0
    t = np.arange(20200) / fs
    u = 30 + 20 * np.sin(2 * np.pi * 2.0 * t)
    f0 = f_mains * 0.998
    hum = np.sin(2 * np.pi * f0 * t) + 0.6 * np.sin(2 * np.pi * 3 * f0 * t + 1) + 0.4 * np.sin(2 * np.pi * 5 * f0 * t + 2)
    hum *= 6 * SIGMA / np.std(hum)
    noise = SIGMA * rng.standard_normal(len(t))
    est = noise_floor(1e-7 * u + noise + hum, u, fs, residual=noise + hum, method="band")
    assert est.sigma == pytest.approx(SIGMA, rel=0.2), est.detail


def test_residual_sharpens_the_band_estimate():
    """The hysteresis-like distortion of a slow drive leaks above the drive; a model residual does not."""
    rng = np.random.default_rng(5)
    fs = 5000.0
    t = np.arange(40000) / fs
    u = 75 + 75 * np.sin(2 * np.pi * 0.7 * t)
    clean = 1e-7 * u + 2e-7 * np.tanh((u - 75) / 30)
    x = clean + SIGMA * rng.standard_normal(len(t))
    est = noise_floor(x, u, fs, residual=x - clean, method="band")
    assert est.sigma == pytest.approx(SIGMA, rel=0.2) and "of the residual" in est.detail


def test_slow_drift_between_periods_is_not_noise():
    """A sensor drift (a ramp plus a slow sine, 30x the noise over the record) moves each period against
    the mean period; the drift effect models it, so the floor is the white noise alone (it read the
    drift: issue 22, 11.7 nm against 0.7 nm)."""
    rng = np.random.default_rng(7)
    fs, P = 10000.0, 2000
    u = np.tile(multisine(P, fs, 2000.0, rng), 8)
    t = np.arange(len(u)) / fs
    drift = 30 * SIGMA * (t / t[-1] + 0.5 * np.sin(2 * np.pi * 0.3 * t))
    x = stage(u, fs) + drift + SIGMA * rng.standard_normal(len(u))
    est = noise_floor(x, u, fs)
    assert est.method == "periods"
    assert est.sigma == pytest.approx(SIGMA, rel=0.1), est.detail
    # the classical variance over periods holds the drift
    X = (x - drift.mean())[P:].reshape(-1, P)
    assert np.sqrt(np.mean(np.var(X, axis=0, ddof=1))) > 3 * SIGMA


def test_periods_of_the_residual_see_through_a_drive_that_does_not_repeat():
    """A measured drive repeats only to its own noise (here 2e-3 of its RMS, a 16-bit DAC's steps and
    the amplifier's noise): the stage follows that noise, the model of the measured u reproduces it, and
    what the residual leaves between periods is the sensor noise. x's own variance over periods is not."""
    rng = np.random.default_rng(8)
    fs, P = 10000.0, 4096
    clean_u = np.tile(multisine(P, fs, 3000.0, rng), 4)
    u = clean_u + 2e-3 * np.std(clean_u) * rng.standard_normal(len(clean_u))
    model = stage(u, fs, gain=1e-6)
    x = model + SIGMA * rng.standard_normal(len(u))
    ok = noise_floor(x, clean_u, fs, residual=model - x)
    assert ok.method == "periods" and "residual" in ok.detail
    assert ok.sigma == pytest.approx(SIGMA, rel=0.1), ok.detail
    assert noise_floor(x, clean_u, fs).sigma > 2 * SIGMA


def test_forced_estimator_that_does_not_apply_says_so():
    rng = np.random.default_rng(6)
    u = rng.standard_normal(5000)
    with pytest.raises(ValueError, match="does not repeat"):
        noise_floor(u, u, 1000.0, method="periods")
    with pytest.raises(ValueError, match="unknown"):
        noise_floor(u, u, 1000.0, method="median")


@pytest.mark.parametrize("f_mains", [50.0, 60.2])
def test_a_pickup_that_does_not_repeat_with_the_input_is_not_noise(f_mains):
    """Mains pickup (three harmonics, 3x the noise's RMS) on a periodic record whose period (1423 samples at
    10 kHz, 7.03 Hz) holds no whole number of its cycles: the variance over periods counted it as noise
    (blindC dev2 rec10: a 0.35 nm floor on 0.10 nm of noise, and the pickup could not be named on it); the
    lines are fitted out first. A white record is unchanged by it."""
    rng = np.random.default_rng(11)
    fs, P = 10000.0, 1423
    u = np.tile(multisine(P, fs, 2000.0, rng), 14)
    t = np.arange(len(u)) / fs
    pick = 3 * SIGMA * (np.sin(2 * np.pi * f_mains * t + 0.4) + 0.5 * np.sin(2 * np.pi * 3 * f_mains * t + 1.0)
                        + 0.3 * np.sin(2 * np.pi * 5 * f_mains * t)) / 0.81
    clean = stage(u, fs) + SIGMA * rng.standard_normal(len(u))
    est = noise_floor(clean + pick, u, fs)
    assert est.method == "periods" and "narrow lines" in est.detail
    assert est.sigma == pytest.approx(SIGMA, rel=0.1), est.detail
    assert noise_floor(clean, u, fs).sigma == pytest.approx(SIGMA, rel=0.1)
    # the variance over periods alone holds the pickup
    X = (clean + pick)[P:].reshape(-1, P)
    assert np.sqrt(np.mean(np.var(X, axis=0, ddof=1))) > 2.5 * SIGMA


def test_real_mirror_record_from_its_two_periods():
    """CubeSpec FSM (tests/data/README.md): measured input, not exactly periodic (2e-4 V between periods);
    the period difference is the noise; the multisine excites 0-3 kHz of the 3.2 kHz band."""
    a = np.load(DATA).astype(np.float64)
    u, y = a[:, 0], a[:, 1]
    fs, P = 6400.0, 8192
    # the period difference without its slow drift (a quadratic over the period: 44 % of its power,
    # below ~10 Hz, where its spectrum is 4x its level above 50 Hz)
    d = (y[P:] - y[:P]) / np.sqrt(2)
    k = np.linspace(-1.0, 1.0, P)
    A = np.c_[np.ones(P), k, k * k]
    e = d - A @ np.linalg.lstsq(A, d, rcond=None)[0]
    truth = np.sqrt(np.sum(e**2) / (P - 3))
    est = noise_floor(y, u, fs)
    assert est.method == "periods" and input_period(u) == P
    assert est.sigma == pytest.approx(truth, rel=0.2)
    assert first_difference(y) > 50 * truth           # the issue's ~100x
    with pytest.raises(ValueError, match="excites the whole band"):
        noise_floor(y, u, fs, method="band")
    fd = noise_floor(y[:P], u[:P], fs)              # one period: neither periods nor a free band
    assert fd.method == "first_difference" and "not an estimate of the noise alone" in fd.detail


def test_the_diagnosis_floor_starts_after_the_start_up_transient():
    """Issue 22's blind set: the model's start differs from the stage's by 100 um over the start-up
    transient; the band estimate over the whole residual read 57.6 nm against 1.29 nm after it. The
    diagnosis reads the floor where it judges the residual."""
    from types import SimpleNamespace

    from piezorun.analysis.diagnose.pipeline import _noise

    rng = np.random.default_rng(9)
    fs, n, settle = 4000.0, 40000, 2400
    t = np.arange(n) / fs
    u = 50 + 40 * np.sin(2 * np.pi * 3.0 * t) + 5 * np.sin(2 * np.pi * 17.3 * t)    # repeats in no whole period
    noise = SIGMA * rng.standard_normal(n)
    # the misfit of a start-up far from the model's: broadband (a step through the mechanics), decaying
    transient = np.where(t < settle / fs, 1e-5 * np.exp(-t * 5) * rng.standard_normal(n), 0.0)
    x = 1e-7 * u + noise
    run = SimpleNamespace(path="rec.csv", x=x, u=u, T=1 / fs)
    pb = SimpleNamespace(runs=[run], slices=[slice(0, n)], subsets=[None], settle=[settle], aa=None, fine=4)
    sigma, method, _ = _noise(pb, transient - noise, fs)
    assert method == "band"
    assert sigma == pytest.approx(SIGMA, rel=0.2)
    whole = noise_floor(x, u, fs, residual=transient - noise)
    assert whole.sigma > 5 * SIGMA          # the same estimator over the transient
