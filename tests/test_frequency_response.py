"""The nonparametric first look (analysis/frequency_response.py), held to closed forms of a known
second-order stage and to the drive's known periods."""

import math

import numpy as np
import pytest
from scipy import signal

from piezorun.analysis.frequency_response import drive_periods, first_look, frequency_response


def _second_order(f1, zeta, gain, u, fs):
    """x = gain w^2 / (s^2 + 2 zeta w s + w^2) u, exact for u linear between samples (scipy FOH)."""
    w = 2 * math.pi * f1
    sysd = signal.cont2discrete(([gain * w * w], [1.0, 2 * zeta * w, w * w]), 1.0 / fs, method="foh")
    return signal.lfilter(sysd[0].ravel(), sysd[1], u)


@pytest.mark.parametrize("f1, zeta, gain, fs", [(1720.0, 0.023, 4e-8, 10000.0), (640.0, 0.01, -3e-6, 6400.0),
                                                (3100.0, 0.07, 1e-7, 20000.0)])
def test_first_look_finds_the_resonance_of_a_broadband_record(f1, zeta, gain, fs):
    rng = np.random.default_rng(3)
    u = rng.standard_normal(int(4 * fs))
    x = _second_order(f1, zeta, gain, u, fs) + 1e-3 * abs(gain) * rng.standard_normal(len(u))
    look = first_look(u, x, fs)
    assert look.mechanics_identifiable and look.method == "frequency_response"
    assert look.resonance_hz == pytest.approx(f1, rel=0.02)
    assert look.static_gain == pytest.approx(gain, rel=0.02)      # the sign is kept
    assert look.zeta == pytest.approx(zeta, rel=0.5)              # a start value: Welch smears the peak
    assert look.drive_periods_s == []                             # white noise has no period


def test_frequency_response_is_the_transfer_function():
    """Welch's H equals the sampled system's own response (scipy freqz of the discretised mode)."""
    fs, f1, zeta = 10000.0, 1500.0, 0.05
    u = np.random.default_rng(4).standard_normal(80000)
    fr = frequency_response(u, _second_order(f1, zeta, 1.0, u, fs), fs)
    w = 2 * math.pi * f1
    b, a, _ = signal.cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), 1.0 / fs, method="foh")
    _, H = signal.freqz(b.ravel(), a, worN=fr.f, fs=fs)
    band = fr.measured
    assert band.sum() > 0.9 * len(fr.f)
    np.testing.assert_allclose(np.abs(fr.H[band]), np.abs(H[band]), rtol=0.03)


def test_slow_sine_cannot_identify_the_mechanics():
    fs = 5000.0
    t = np.arange(int(6 * fs)) / fs
    u = 30 + 20 * np.sin(2 * np.pi * t)
    x = _second_order(2000.0, 0.03, 5e-8, u, fs) + 1e-9 * np.random.default_rng(5).standard_normal(len(u))
    look = first_look(u, x, fs)
    assert not look.mechanics_identifiable      # the time-domain fit decides (analysis/diagnose.py)
    assert "no resonance" in look.reason


@pytest.mark.parametrize("kind, f", [("sine", 1.0), ("sine", 2.0), ("sine", 10.0), ("triangle", 5.0)])
def test_drive_period_is_found_not_its_harmonics(kind, f):
    fs = 10000.0
    t = np.arange(int(7.3 * fs)) / fs
    u = np.sin(2 * np.pi * f * t) if kind == "sine" else 2 * np.abs(2 * ((t * f + 0.25) % 1) - 1) - 1
    p = drive_periods(20 * u + 30, fs)
    assert len(p) == 1
    assert p[0] == pytest.approx(1 / f, rel=2e-3)


def test_a_lone_measured_bin_is_not_taken_for_the_resonance(monkeypatch):
    """A broadband record's response with one stray bin at 28 Hz (10x the static gain, no measured neighbour: a
    drive line spans the window's main lobe) apart from the measured band: the resonance is the band's."""
    import piezorun.analysis.frequency_response as frm

    rng = np.random.default_rng(3)
    fs, f1, zeta, gain = 10000.0, 1720.0, 0.023, 4e-8
    u = rng.standard_normal(int(4 * fs))
    x = _second_order(f1, zeta, gain, u, fs) + 1e-3 * gain * rng.standard_normal(len(u))
    fr = frequency_response(u, x, fs)
    k = int(np.argmin(np.abs(fr.f - 28.0)))
    measured = fr.measured.copy()
    measured[k - 3:k + 4] = False
    measured[k] = True
    H = fr.H.copy()
    H[k] = 10 * gain
    stray = frm.FrequencyResponse(fr.f, H, fr.coherence, fr.Puu, measured)
    monkeypatch.setattr(frm, "frequency_response", lambda *a, **kw: stray)
    look = first_look(u, x, fs)
    assert look.resonance_hz == pytest.approx(f1, rel=0.02), look
    assert all(abs(p - 28.0) > 5 for p in look.peaks_hz), look.peaks_hz
