"""Measurement-noise floor of a record, by an estimator the excitation cannot inflate.

1. ``periods``: the input repeats with a whole number of samples P and the record holds M >= 2 whole
   periods. The sample variance over periods at each point of the period, averaged over the period,
   is the noise variance (Pintelon & Schoukens, System Identification: A Frequency Domain Approach,
   2nd ed. 2012, sec. 2.4: nonparametric noise model from M periods, var = 1/(M-1) sum_m |X_m - X_bar|^2).
   Of the model's residual where one is given: the model reproduces what of x follows the part of the
   measured u that does not repeat and its own slow transients (the hysteretic state converging), which
   the variance of x over periods counted as noise (issue 22: 0.68 nm against 0.09 nm left by the model).
   Slow drift between periods (a quadratic per period, fitted to each period's deviation from the mean
   period) is no noise: the drift effect models it. It is taken out, the degrees of freedom counted
   ((M-1)(P-3)); the detail says how much it was. With M >= 4 the first period (start-up) is dropped.
   Narrow lines that do not repeat with the input (mains pickup, another axis's drive at its own period)
   are no noise either: peaks of the deviations' periodogram LINE_OVER times above its running median
   are fitted as sinusoids and taken out first (a pickup of 0.31 nm RMS beside 0.10 nm
   of noise had made a 0.35 nm floor, and the pickup could not be named on it: blindC dev2 rec10).
2. ``band``: otherwise, the spectrum of the residual (or of x) in the band above what the input excites
   holds noise only. Its level there (running median over bins: harmonics of the drive and narrow modes
   do not move it) integrated over that band, plus that level extended under the excited band, is the
   noise variance. Coloured or band-limited noise (anti-aliasing filters, upsampled records) is
   integrated as it is, not extrapolated from the sample-to-sample steps.
3. ``first_difference``: when the input excites the whole band and does not repeat, the robust std of
   first differences of the residual (or of x) / sqrt(2), said to be no estimate of the noise alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.optimize import minimize_scalar

from . import residual as rs

PERIOD_MATCH = 1e-3      # rms(u - its mean period) / rms(u) below this: u repeats with period P (a generated
#                          drive repeats to its DAC or measurement noise; a 0.1 % slip, passed through the
#                          stage, adds ~5 % to a noise floor 1e-3 of the signal)
MIN_NOISE_BINS = 8
# calibration: a bin of white noise's periodogram is exponential about its level, P(> 30 level) = e^-30 (~1e-13:
# none in a 1e7-sample record)
LINE_OVER = 30.0
LINE_MEDIAN_BINS = 65
LINE_MAX = 20          # lines taken out at most (mains and its harmonics, another drive's few lines)


@dataclass(frozen=True)
class NoiseEstimate:
    """sigma [m] (RMS of the noise of one sample), the estimator's name and what it used."""

    sigma: float
    method: str
    detail: str

    def as_dict(self) -> dict:
        return {"sigma": self.sigma, "method": self.method, "detail": self.detail}


def input_period(u: np.ndarray, min_periods: int = 2) -> int | None:
    """The period [samples] with which u repeats over the whole record (at least ``min_periods``
    whole periods), or None. Candidates from u's autocorrelation; each checked sample by sample."""
    n = len(u)
    if n < 2 * min_periods * 4:
        return None
    v = np.asarray(u, dtype=np.float64) - float(np.mean(u))
    ref = float(np.sqrt(np.mean(v * v)))
    if not ref > 0:
        return None
    m = max(1, n // (1 << 18))    # long records: the period search on block means, then checked at full rate
    w = rs.decimate_mean(v, m)
    lags = len(w) // min_periods
    # unbiased (divided by the overlap): a period at n/2 scores 1, not 1/2
    ac = rs.autocorrelation(w, lags) * len(w) / (len(w) - np.arange(lags + 1))
    # lags past the main lobe where the autocorrelation peaks close to its largest value
    lobe = int(np.argmax(ac < 0.5)) if np.any(ac < 0.5) else len(ac)
    if lobe == 0 or lobe >= len(ac) - 1:
        return None
    tail = ac[lobe:]
    peaks = np.nonzero(tail >= 0.9 * tail.max())[0]
    if not len(peaks) or tail.max() < 0.5:
        return None
    j = int(peaks[0])
    while j + 1 < len(tail) and tail[j + 1] >= tail[j]:     # to the top of the first such peak
        j += 1
    guess = (lobe + j) * m
    # the peak of a finite record's autocorrelation sits up to ~1 % off the period: candidates
    # around it are scored on the first two periods, the best one then over the whole record
    lo, hi = max(2, int(guess * 0.98) - 2 * m), min(int(guess * 1.02) + 2 * m + 1, n // min_periods)
    at = np.arange(0, lo, max(1, lo // 20000))      # at most ~20000 points per candidate
    best, best_err = None, math.inf
    for P in range(lo, hi + 1):
        d = v[at + P] - v[at]
        err = float(np.dot(d, d))
        if err < best_err:
            best, best_err = P, err
    if best is None:
        return None
    # the test is the estimator's own statistic: the spread of u about its mean period (a slow slip
    # of a period that is no whole number of samples grows over the record)
    spread, _, _ = _spread(v, best)
    if math.sqrt(spread) / ref > PERIOD_MATCH:
        return None
    return best


def _spread(v: np.ndarray, P: int, drop_first: bool = False, keep: bool = False):
    """(mean square deviation of v from its mean period, the part a quadratic per period explains,
    periods used[, with ``keep`` the deviations without the quadratics, in time order, and the index of
    their first sample]), period by period."""
    M = len(v) // P
    X = np.asarray(v[:M * P]).reshape(M, P)
    first = 0
    if drop_first and M >= 4:
        X = X[1:]
        M -= 1
        first = P
    mean = X.mean(axis=0)
    k = np.linspace(-1.0, 1.0, P)
    Q, _ = np.linalg.qr(np.c_[np.ones(P), k, k * k])
    ss = drift = 0.0
    dev = np.empty((M, P)) if keep else None
    for j, row in enumerate(X):
        e = row - mean
        ss += float(np.dot(e, e))
        c = e @ Q
        drift += float(np.dot(c, c))
        if keep:
            dev[j] = e - Q @ c
    out = (ss / ((M - 1) * P), drift / ((M - 1) * P), M)
    return (*out, dev.ravel(), first) if keep else out


def _lines(d: np.ndarray, fs: float) -> list[float]:
    """Frequencies [Hz] of the narrow lines in d: local maxima of its Hann-windowed periodogram above
    LINE_OVER times the running median level (white noise's bins are exponential about it), refined
    within a bin either side where a sinusoid fits d best (strongest first, each taken out before the
    next); at most LINE_MAX."""
    n = len(d)
    if n < 4 * LINE_MEDIAN_BINS:
        return []
    c = np.abs(np.fft.rfft(d * np.hanning(n))) ** 2
    level = _running_median(c, LINE_MEDIAN_BINS) / math.log(2.0)    # an exponential's median is ln 2 its mean
    k = np.nonzero((c[1:-1] > LINE_OVER * level[1:-1]) & (c[1:-1] >= c[:-2]) & (c[1:-1] >= c[2:]))[0] + 1
    k = k[np.argsort(c[k])[::-1]][:LINE_MAX]
    t = np.arange(n) / fs
    r = np.asarray(d, dtype=np.float64).copy()
    out = []
    for j in k:           # strongest first, each refined where it fits d best and taken out of it
        def sse(f, fit=False):
            B = np.c_[np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)]
            coef, *_ = np.linalg.lstsq(B, r, rcond=None)
            return B @ coef if fit else float(np.sum((r - B @ coef) ** 2))
        f = float(minimize_scalar(sse, bounds=((j - 1) * fs / n, (j + 1) * fs / n), method="bounded",
                                  options={"xatol": 1e-4 * fs / n}).x)
        r -= sse(f, fit=True)
        out.append(f)
    return out


def _period_variance(x: np.ndarray, P: int, fs: float) -> tuple[float, float, int, float]:
    """(noise variance from M whole periods without the slow drift between them and without narrow lines
    that do not repeat with the period, the drift's share of the variance over periods, M used, the lines'
    share); with M >= 4 the first period (start-up) is left out. The lines (:func:`_lines` of the
    deviations from the mean period) are fitted by least squares (sin, cos each) with the mean period and
    the quadratics, and taken out of x."""
    x = np.asarray(x, dtype=np.float64)
    ss0, drift, M, dev, first = _spread(x, P, drop_first=True, keep=True)
    ss = ss0
    freqs = _lines(dev, fs)
    if freqs:
        # fitted jointly with the mean period and the quadratics (their deviations regressed on the lines'
        # deviations: a line near a harmonic would otherwise take part of the periodic response)
        t = np.arange(len(x)) / fs
        B = np.concatenate([np.c_[np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)] for f in freqs], axis=1)
        D = np.stack([_spread(B[:, j], P, drop_first=True, keep=True)[3] for j in range(B.shape[1])], axis=1)
        coef, *_ = np.linalg.lstsq(D, dev, rcond=None)
        x = x - B @ coef
        ss, drift, M = _spread(x, P, drop_first=True)
    # ss counts (M-1) P degrees of freedom, the quadratic per period 3 (M-1) of them
    var = max(ss - drift, 0.0) * P / (P - 3)
    return var, (drift / ss if ss > 0 else 0.0), M, (max(ss0 - ss, 0.0) / ss0 if ss0 > 0 else 0.0)


def _first_difference(y: np.ndarray) -> float:
    d = np.diff(np.asarray(y, dtype=np.float64))
    mad = np.median(np.abs(d - np.median(d)))
    return float(1.4826 * mad / math.sqrt(2.0))


def _running_median(p: np.ndarray, width: int) -> np.ndarray:
    from scipy.ndimage import median_filter

    # mirrored at the ends: "nearest" repeats the edge bin width/2 times, so a mains line or the drive's
    # leakage skirt at the band's lower edge became the median of the edge's windows
    return median_filter(p, size=width, mode="mirror")


def _band(y: np.ndarray, u: np.ndarray, fs: float) -> tuple[float, str] | None:
    """(variance, detail) from the band above the input's, or None when no such band is left."""
    sp = rs.cross_spectra(u, y, fs, rs.segment_length(len(y), segments=16))
    exc = rs.excited_bins(sp.paa)
    if not exc.any():
        return None
    df = sp.f[1] - sp.f[0]
    top = int(np.nonzero(exc)[0].max())
    first = max(top + 2, int(math.ceil(1.5 * top)))
    if len(sp.f) - 1 - first < MIN_NOISE_BINS:
        return None
    # the part of y linear in u (the response, and the drive's leakage through the window) is taken
    # out: output noise spectrum Pyy (1 - coherence), unbiased for K segments by K/(K-1)
    K = sp.segments
    with np.errstate(invalid="ignore", divide="ignore"):
        lin = np.where(sp.paa > 0, np.abs(sp.pab) ** 2 / np.where(sp.paa > 0, sp.paa, 1.0), 0.0)
    p = np.maximum(sp.pbb - lin, 0.0) * (K / (K - 1) if K > 1 else 1.0)
    band = p[first:-1]                       # Nyquist bin left out (one-sided density differs there)
    width = max(5, (len(band) // 16) | 1)
    level = _running_median(band, width)
    # a Welch bin of white noise is sigma^2 chi2(2K)/(2K) (one degree less with the linear part
    # removed): its median sits below its mean
    dof = 2 * max(K - 1, 1)
    level = level / (stats.chi2.median(dof) / dof)
    low = float(np.median(level[: max(MIN_NOISE_BINS, len(level) // 8)]))
    var = float(np.sum(level) * df + low * first * df + 0.5 * level[-1] * df)
    detail = (f"noise spectrum above the excited band ({sp.f[first]:.4g}-{sp.f[-1]:.4g} Hz, {K} segments, "
              f"running median over {width} bins), its level at the band's lower end extended to 0 Hz")
    return var, detail


def noise_floor(x: np.ndarray, u: np.ndarray, fs: float, residual: np.ndarray | None = None, *,
                method: str = "auto") -> NoiseEstimate:
    """RMS noise [m] of one sample of x, by the first estimator of the module docstring that applies.

    x [m] and u [V] as measured, fs [Hz]; ``residual`` [m] (model - x), where given, is what the periods
    and band estimates read (the model has taken out the drive's harmonics and its response to what of u
    does not repeat). ``method``: "auto", or force "periods" / "band" /
    "first_difference" (ValueError when it does not apply).
    """
    if method not in ("auto", "periods", "band", "first_difference"):
        raise ValueError(f"method: unknown noise estimator {method!r}")
    if method in ("auto", "periods"):
        P = input_period(u)
        if P is not None and P > 3:
            of = "model's residual" if residual is not None else "x"
            var, drift, M, line = _period_variance(x if residual is None else residual, P, fs)
            return NoiseEstimate(math.sqrt(var), "periods",
                                 f"sample variance over {M} whole periods of {P} samples ({P / fs:.6g} s) of the "
                                 f"input, of the {of} (Pintelon & Schoukens, sec. 2.4), without the slow drift "
                                 f"between periods (a quadratic per period: {100 * drift:.0f} % of the variance "
                                 f"over periods) and narrow lines that do not repeat with the input ({100 * line:.0f} %)")
        if method == "periods":
            raise ValueError("method periods: the input does not repeat over two or more whole periods")
    y = residual if residual is not None else np.asarray(x, dtype=np.float64) - float(np.mean(x))
    of = "residual" if residual is not None else "x"
    if method in ("auto", "band"):
        got = _band(y, u, fs)
        if got is not None:
            return NoiseEstimate(math.sqrt(got[0]), "band", f"{got[1]}, of the {of}")
        if method == "band":
            raise ValueError("method band: the input excites the whole band; no band holds noise alone")
    return NoiseEstimate(_first_difference(y), "first_difference",
                         f"robust std of first differences of the {of} / sqrt(2): the input excites the whole "
                         "band and does not repeat, so what the model leaves at high frequency counts too; "
                         "not an estimate of the noise alone")
