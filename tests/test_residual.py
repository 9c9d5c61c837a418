"""Residual tests and the description of an unexplained residual (analysis/residual.py)."""

import json

import numpy as np
import pytest

from piezorun.analysis import residual as rs


def test_cross_spectra_match_scipy():
    """Non-overlapping Hann segments: the same estimate as scipy.signal.csd/welch with noverlap=0."""
    from scipy import signal

    rng = np.random.default_rng(0)
    a = rng.standard_normal(8192)
    b = np.convolve(a, [0.5, 0.3, 0.2], mode="same") + 0.1 * rng.standard_normal(8192)
    sp = rs.cross_spectra(a, b, 1000.0, 512)
    # our window is the symmetric Hann without its zero ends (np.hanning(L + 2)[1:-1]); compare with it
    win = np.hanning(514)[1:-1]
    f, pab = signal.csd(a, b, fs=1000.0, nperseg=512, noverlap=0, window=win)
    _, paa = signal.welch(a, fs=1000.0, nperseg=512, noverlap=0, window=win)
    assert sp.segments == 16
    assert np.allclose(sp.pab, pab, rtol=1e-10, atol=1e-15) and np.allclose(sp.paa, paa, rtol=1e-10)


def test_coherence_threshold_holds_for_independent_signals():
    """Carter's null distribution: independent white signals exceed the threshold at rate ~alpha."""
    rng = np.random.default_rng(1)
    hits = 0
    trials = 200
    for _ in range(trials):
        sp = rs.cross_spectra(rng.standard_normal(4096), rng.standard_normal(4096), 1000.0, 256)
        crit = rs.coherence_threshold(sp.segments, 1, 0.05)
        hits += sp.coherence[10] > crit
    assert 0.01 <= hits / trials <= 0.10


def stage_record(seed=0, n=50000, fs=5000.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    u = 75 + 75 * np.sin(2 * np.pi * 2.0 * t)
    noise = 10e-9 * rng.standard_normal(n)
    return t, u, noise, fs


def test_describes_a_misfit_linear_in_u_and_periodic():
    """A gain error: the residual is u scaled, coherent at the drive, repeating with its period."""
    t, u, noise, fs = stage_record()
    x = 1e-7 * u
    r = 0.01 * 1e-7 * (u - u.mean()) + noise
    d = rs.describe_residual(r, u, t, fs, x=x)
    json.dumps(d, allow_nan=False)
    band, df = d["coherent_bands"][0], 5000.0 / 8192     # one Welch bin
    assert band["f_lo_hz"] - df <= 2.0 <= band["f_hi_hz"] + df
    assert d["coherent_share"] > 0.9
    assert d["periodic"]["period_s"] == pytest.approx(0.5) and d["periodic"]["share"] > 0.9
    # 20 periods of a sine are few independent samples (Bretherton's N_eff ~ 10): p is modest
    assert abs(d["correlation"]["u"]["r"]) > 0.95 and d["correlation"]["u"]["p"] < 1e-2
    assert d["explained_share"] > 0.99
    assert "repeats with the drive period" in d["summary"]


def test_describes_a_misfit_in_abs_u_that_is_not_linear():
    """A quadratic sensor error around the mid-range: not linear in u (no coherence at the drive
    frequency to speak of), correlated with |u - mean|, still periodic."""
    t, u, noise, fs = stage_record(1)
    r = 30e-9 * ((u - 75) / 75) ** 2 + noise
    d = rs.describe_residual(r, u, t, fs)
    c = d["correlation"]
    assert abs(c["|u|"]["r"]) > 0.6 and abs(c["|u|"]["r"]) > 3 * abs(c["u"]["r"])
    assert d["periodic"]["share"] > 0.5
    # periodic and not linear in u, but a static function of it: no unmeasured input
    assert not d["unmeasured_input"]["likely"]


def test_describes_drift_by_its_time_correlation():
    t, u, noise, fs = stage_record(2)
    r = 5e-9 * t + noise
    d = rs.describe_residual(r, u, t, fs)
    assert d["correlation"]["time"]["r"] > 0.8
    assert d["periodic"]["share"] < 0.1


def test_white_noise_residual_has_nothing_to_say():
    t, u, noise, fs = stage_record(3)
    d = rs.describe_residual(noise, u, t, fs)
    assert d["coherent_bands"] == [] and d["coherent_share"] < 0.1
    assert all(v["p"] > 1e-3 for v in d["correlation"].values())
    assert d["periodic"]["share"] < 0.05
    assert "no band of the residual is coherent" in d["summary"]


def multisine(n_period, periods, fs, rng, band=(1.0, 400.0)):
    """A random-phase multisine repeating every n_period samples (the FSM benchmark's excitation)."""
    f = np.fft.rfftfreq(n_period, 1 / fs)
    X = np.where((f >= band[0]) & (f <= band[1]), np.exp(1j * rng.uniform(0, 2 * np.pi, len(f))), 0)
    v = np.fft.irfft(X, n_period)
    return np.tile(v / v.std(), periods)


def test_unmeasured_input_at_the_drive_period_is_named():
    """A second drive of the unit with the same period but independent phases (a mirror's other piezo):
    the residual repeats with the period and is not linear in u. Named only when no other drive was
    recorded."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(5)
    fs, P = 2000.0, 2000
    u = multisine(P, 8, fs, rng)
    u2 = multisine(P, 8, fs, rng)
    t = np.arange(len(u)) / fs
    r = lfilter([0.02, 0.01], [1, -0.9], u2) * 1e-7 + 1e-9 * rng.standard_normal(len(u))
    d = rs.describe_residual(r, u, t, fs)
    # one realisation of a periodic drive: segments of one period look alike, so the coherence of two
    # independent multisines is biased up (0.38 measured here), still below the rule's 0.5
    assert d["periodic"]["share"] > 0.9 and d["coherent_share"] < rs.UNMEASURED_LINEAR
    assert d["unmeasured_input"]["likely"] and "unmeasured input at the drive's period" in d["summary"]
    assert not rs.describe_residual(r, u, t, fs, other_drives=1)["unmeasured_input"]["likely"]
    # the same residual linear in u is not an unmeasured input
    r_u = lfilter([0.02, 0.01], [1, -0.9], u) * 1e-7 + 1e-9 * rng.standard_normal(len(u))
    assert not rs.describe_residual(r_u, u, t, fs)["unmeasured_input"]["likely"]


def test_periodicity_per_record_survives_a_lead_in_and_joined_records():
    """Two records of different drive periods joined, the first with a 0.37 s hold before its sine: the
    whole-record period search finds none (the old null flag); per-record periods score each record on
    its last whole periods."""
    rng = np.random.default_rng(6)
    fs = 5000.0
    lead = np.full(1850, 75.0)
    t1 = np.arange(30000) / fs
    u1 = np.r_[lead, 75 + 75 * np.sin(2 * np.pi * 2.0 * t1)]
    t2 = np.arange(24000) / fs
    u2 = 75 + 75 * np.sin(2 * np.pi * 5.0 * t2)
    u = np.r_[u1, u2]
    t = np.arange(len(u)) / fs
    r = 20e-9 * ((u - 75) / 75) ** 3 + 2e-9 * rng.standard_normal(len(u))
    joined = rs.describe_residual(r, u, t, fs)
    assert joined["periodic"]["share"] is None
    recs = [(0, len(u1)), (len(u1), len(u))]
    d = rs.describe_residual(r, u, t, fs, [2500, 1000], records=recs)
    assert d["periodic"]["share"] > 0.9 and d["periodic"]["periods"] == 12 + 24
    assert [o["period_s"] for o in d["periodic"]["per_record"]] == [0.5, 0.2]
    # periods found per record from u: the second record's; the search over a record with a lead-in
    # finds none (noise.input_period checks the whole record): such a record needs its period given
    found = rs.periodic_share(r, u, None, recs)
    assert [o["period_samples"] for o in found["per_record"]] == [None, 1000] and found["share"] > 0.9
    with pytest.raises(ValueError, match="periods: 3 given for 2 records"):
        rs.periodic_share(r, u, [1, 2, 3], recs)
