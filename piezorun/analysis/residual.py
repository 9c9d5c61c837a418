"""Residual tests: noise floor, whiteness, spectrum, cross-correlation with candidate causes."""

from __future__ import annotations

import numpy as np
from scipy import signal

from ..plant.effects import lowpass


def noise_floor(r: np.ndarray) -> float:
    """Sensor noise RMS estimated from the data itself: robust std of first differences / sqrt(2).

    Smooth structure (creep, drift, pickup, the scan itself) cancels in the difference; the
    median absolute deviation ignores the few samples where sharp features survive.
    """
    d = np.diff(r)
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.4826 * mad / np.sqrt(2.0))


def autocorrelation(r: np.ndarray, lags: int = 50) -> np.ndarray:
    r = r - np.mean(r)
    n = len(r)
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: lags + 1]
    return ac / ac[0]


def whiteness(r: np.ndarray, lags: int = 20) -> float:
    """Ljung-Box Q over ``lags`` lags divided by its white-noise expectation (~1 for white noise)."""
    n = len(r)
    rho = autocorrelation(r, lags)[1:]
    q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1)))
    return float(q / lags)


def spectrum(r: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density [m^2/Hz] of the residual."""
    nper = int(min(len(r), max(256, 2 ** int(np.log2(fs)))))
    return signal.welch(r, fs=fs, nperseg=nper)


def peak_frequency(r: np.ndarray, fs: float, f_lo: float, f_hi: float) -> float:
    f, p = spectrum(r, fs)
    band = (f >= f_lo) & (f <= f_hi)
    if not np.any(band):
        return 0.5 * (f_lo + f_hi)
    return float(f[band][np.argmax(p[band])])


def cross_correlations(r: np.ndarray, u: np.ndarray, t: np.ndarray, T: float) -> dict[str, float]:
    """|correlation| of the residual with u, du/dt, |du/dt|, low-passed u (1 s) and time."""
    du = np.gradient(u, T)
    cands = {"u": u, "du/dt": du, "|du/dt|": np.abs(du), "lowpass(u, 1 s)": lowpass(u, T, 1.0), "time": t}
    out = {}
    rc = r - r.mean()
    for k, v in cands.items():
        vc = v - v.mean()
        den = np.sqrt(np.sum(rc**2) * np.sum(vc**2))
        out[k] = float(abs(np.sum(rc * vc)) / den) if den > 0 else 0.0
    return out
