"""Residual tests: whiteness, spectrum, coherence with the input, cross-correlation with candidate
causes, and where an unexplained residual lives (:func:`describe_residual`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from ..lti import lowpass

_SEG_BLOCK = 1 << 21     # samples transformed at once by cross_spectra (bounded memory on long records)
CORRELATION_POINTS = 1 << 16   # long records are block-averaged to about this many samples for correlations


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


# ----- spectra and coherence -----

@dataclass
class Spectra:
    """Welch auto and cross spectra of a and b: non-overlapping Hann segments (independent for white
    noise, so the coherence has its textbook null distribution), mean removed per segment.

    f [Hz]; paa, pbb [unit^2/Hz]; pab complex [unit_a unit_b/Hz]; segments K.
    """

    f: np.ndarray
    paa: np.ndarray
    pbb: np.ndarray
    pab: np.ndarray
    segments: int

    @property
    def coherence(self) -> np.ndarray:
        """Magnitude-squared coherence |Pab|^2 / (Paa Pbb), 0 where either spectrum is zero."""
        den = self.paa * self.pbb
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.where(den > 0, np.abs(self.pab) ** 2 / np.where(den > 0, den, 1.0), 0.0)
        return np.clip(c, 0.0, 1.0)


def segment_length(n: int, segments: int = 16, longest: int = 1 << 16) -> int:
    """Power-of-two segment length giving at least ``segments`` segments (32 to ``longest`` samples)."""
    if n < 2 * 32:
        return max(8, n // 2)
    return int(min(longest, max(32, 2 ** int(math.floor(math.log2(n / segments))))))


def cross_spectra(a: np.ndarray, b: np.ndarray, fs: float, nperseg: int | None = None) -> Spectra:
    """Welch spectra of a and b, accumulated over blocks of segments (memory: one block)."""
    n = min(len(a), len(b))
    L = nperseg or segment_length(n)
    K = n // L
    w = np.hanning(L + 2)[1:-1]
    scale = 1.0 / (fs * np.sum(w**2))
    saa = sbb = 0.0
    sab = 0.0
    per = max(1, _SEG_BLOCK // L)
    for s in range(0, K, per):
        e = min(K, s + per)
        A = np.asarray(a[s * L:e * L], dtype=np.float64).reshape(e - s, L)
        B = np.asarray(b[s * L:e * L], dtype=np.float64).reshape(e - s, L)
        FA = np.fft.rfft((A - A.mean(axis=1, keepdims=True)) * w, axis=1)
        FB = np.fft.rfft((B - B.mean(axis=1, keepdims=True)) * w, axis=1)
        saa = saa + np.sum(np.abs(FA) ** 2, axis=0)
        sbb = sbb + np.sum(np.abs(FB) ** 2, axis=0)
        sab = sab + np.sum(np.conj(FA) * FB, axis=0)
    f = np.fft.rfftfreq(L, 1.0 / fs)
    one = np.ones(len(f))
    one[1:-1 if L % 2 == 0 else None] = 2.0     # one-sided density
    return Spectra(f, saa * scale * one / K, sbb * scale * one / K, sab * scale * one / K, K)


def excited_bins(puu: np.ndarray, share: float = 0.999) -> np.ndarray:
    """Bins (DC excluded) holding ``share`` of the input's power, largest first: the band the input excites."""
    p = np.asarray(puu, dtype=float).copy()
    p[0] = 0.0
    tot = p.sum()
    if not tot > 0:
        return np.zeros(len(p), bool)
    order = np.argsort(p)[::-1]
    m = int(np.searchsorted(np.cumsum(p[order]) / tot, share)) + 1
    mask = np.zeros(len(p), bool)
    mask[order[:m]] = True
    return mask


def coherence_threshold(segments: int, bins: int, alpha: float = 1e-3) -> float:
    """Squared coherence that independent signals exceed in any of ``bins`` bins with probability alpha:
    P(C > c) = (1 - c)^(K-1) for K independent segments (Carter 1973), Bonferroni over the bins."""
    if segments < 2:
        return 1.0
    return float(1.0 - (alpha / max(bins, 1)) ** (1.0 / (segments - 1)))


def decimate_mean(v: np.ndarray, m: int) -> np.ndarray:
    """Means of consecutive blocks of m samples (the tail shorter than m dropped)."""
    n = (len(v) // m) * m
    return np.asarray(v[:n], dtype=np.float64).reshape(-1, m).mean(axis=1) if m > 1 else np.asarray(v, float)


def correlation_test(a: np.ndarray, b: np.ndarray, points: int = CORRELATION_POINTS) -> tuple[float, float, float]:
    """(r, effective sample count, p-value) of the correlation of a and b, with the sample count
    reduced for autocorrelation: N_eff = N / (1 + 2 sum_k rho_a(k) rho_b(k)) (Bretherton et al. 1999,
    J. Climate 12, eq. 31). Long records are block-averaged to about ``points`` samples first."""
    m = max(1, len(a) // points)
    x, y = decimate_mean(a, m), decimate_mean(b, m)
    n = len(x)
    x = x - x.mean()
    y = y - y.mean()
    den = math.sqrt(float(np.dot(x, x)) * float(np.dot(y, y)))
    if not den > 0:
        return 0.0, float(n), 1.0
    r = float(np.dot(x, y) / den)
    lags = n // 4
    ra, rb = autocorrelation(x, lags), autocorrelation(y, lags)
    neff = n / max(1.0, 1.0 + 2.0 * float(np.sum(ra[1:] * rb[1:])))
    neff = float(min(n, max(3.0, neff)))
    r2 = min(r * r, 1 - 1e-16)
    tstat = abs(r) * math.sqrt((neff - 2) / (1 - r2))
    p = float(2 * stats.t.sf(tstat, neff - 2))
    return r, neff, p


# ----- where an unexplained residual lives -----

def _bands(f: np.ndarray, mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive True bins as (first, last) index pairs."""
    out, start = [], None
    for k, m in enumerate(mask):
        if m and start is None:
            start = k
        elif not m and start is not None:
            out.append((start, k - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out


def periodic_share(r: np.ndarray, u: np.ndarray, period: int | None = None) -> dict:
    """How much of r repeats with the period of u [samples] (found from u as in analysis/noise.py when
    not given): the share of r's variance in its mean period, less what noise leaves in a mean of M
    periods. A lead-in that does not repeat (a ramp, a step before the periodic drive) is skipped: the
    period is looked for in the record from 0, 1/8, 1/4 and 1/2 of its length on."""
    from .noise import input_period

    n = len(r)
    out: dict = {"period_samples": None, "periods": 0, "share": None, "start": 0}
    P, s0 = period, 0
    if P is None:
        for frac in (0.0, 0.125, 0.25, 0.5):
            s0 = int(frac * n)
            P = input_period(u[s0:])
            if P is not None:
                break
    if P is None or (n - s0) // P < 2:
        return out
    M = (n - s0) // P
    R = np.asarray(r[s0:s0 + M * P], dtype=np.float64).reshape(M, P)
    mean = R.mean(axis=0)
    between = float(np.sum((R - mean) ** 2) / ((M - 1) * P))
    total = float(np.var(R))
    share = (float(np.var(mean)) - between / M) / total if total > 0 else 0.0
    return {"period_samples": int(P), "periods": int(M), "share": float(min(1.0, max(0.0, share))), "start": s0,
            "variance": total, "samples": M * P}


def describe_residual(r: np.ndarray, u: np.ndarray, t: np.ndarray, fs: float, periods: int | None = None, *,
                      x: np.ndarray | None = None, alpha: float = 1e-3,
                      records: list[tuple[int, int]] | None = None) -> dict:
    """Where the residual r [m] (model - measured) lives, as strict-JSON data (floats, lists, None).

    - ``coherent_bands``: frequency bands where r is coherent with u beyond what independent signals
      reach (squared coherence threshold at ``alpha``, Bonferroni over all bins), each with its share
      of the residual power; ``coherent_share``: the share of r's power linear in u.
    - ``correlation``: r's correlation with u, du/dt, |u|, |du/dt|, time (and (x - mean x)^2 when x is
      given), with p-values for the
      autocorrelation-reduced sample count (Bretherton et al. 1999).
    - ``periodic``: whether r repeats with the drive period (``periods`` [samples], else found from u
      as in analysis/noise.py, per record when ``records`` gives their [start, stop) in r, a lead-in
      skipped: :func:`periodic_share`): the share of r's variance in its mean period, less what noise
      leaves in a mean of M periods; several records: weighted by each one's variance.
    - ``power_by_octave``: the share of r's power per octave band.
    - ``explained_share``: 1 - sum r^2 / sum (x - mean x)^2, when x [m] is given.
    - ``summary``: one sentence saying the above.
    """
    r = np.asarray(r, dtype=np.float64)
    n = len(r)
    # 8 segments: twice the frequency resolution of the record checks, the bands are the answer here
    sp = cross_spectra(u, r, fs, segment_length(n, segments=8))
    coh = sp.coherence
    nb = len(sp.f) - 1
    crit = coherence_threshold(sp.segments, nb, alpha)
    sig = coh > crit
    sig[0] = False
    ptot = float(np.sum(sp.pbb[1:]))
    bands = []
    for a, b in _bands(sp.f, sig):
        share = float(np.sum(sp.pbb[a:b + 1]) / ptot) if ptot > 0 else 0.0
        bands.append({"f_lo_hz": float(sp.f[a]), "f_hi_hz": float(sp.f[b]), "coherence_max": float(coh[a:b + 1].max()),
                      "residual_power_share": share})
    bands.sort(key=lambda d: -d["residual_power_share"])
    coherent = float(np.sum(coh[1:] * sp.pbb[1:]) / ptot) if ptot > 0 else 0.0

    # on block means of long records (the test's own resolution): no full-length temporaries
    m = max(1, n // CORRELATION_POINTS)
    ud, rd, td = decimate_mean(u, m), decimate_mean(r, m), decimate_mean(t, m)
    du = np.gradient(ud, m / fs)
    corr = {}
    series = [("u", ud), ("du/dt", du), ("|u|", np.abs(ud - ud.mean())), ("|du/dt|", np.abs(du)), ("time", td)]
    if x is not None:
        # a static nonlinearity of the sensor leaves a residual in (x - mean x)^2
        xd = decimate_mean(np.asarray(x, dtype=np.float64), m)
        series.append(("x^2", (xd - xd.mean()) ** 2))
    for name, v in series:
        c, neff, p = correlation_test(v, rd)
        corr[name] = {"r": c, "p": p, "effective_samples": neff}

    periodic: dict = {"period_s": None, "periods": 0, "share": None}
    per = [periodic_share(r[a:b], u[a:b], periods) for a, b in (records or [(0, n)])]
    found = [p for p in per if p["share"] is not None]
    if found:
        w = np.array([p["variance"] * p["samples"] for p in found])
        share = float(np.dot(w, [p["share"] for p in found]) / w.sum()) if w.sum() > 0 else 0.0
        periodic = {"period_s": found[0]["period_samples"] / fs, "periods": int(sum(p["periods"] for p in found)),
                    "share": share, "per_record": [{"period_s": p["period_samples"] / fs if p["period_samples"] else None,
                                                    "periods": p["periods"], "share": p["share"],
                                                    "from_sample": p["start"]} for p in per]}

    octaves = []
    f_lo = sp.f[1]
    while f_lo < sp.f[-1] and ptot > 0:
        f_hi = min(2 * f_lo, sp.f[-1])
        sel = (sp.f >= f_lo) & ((sp.f < f_hi) | (f_hi == sp.f[-1]))
        octaves.append({"f_lo_hz": float(f_lo), "f_hi_hz": float(f_hi), "share": float(np.sum(sp.pbb[sel]) / ptot)})
        f_lo = f_hi
    explained = None
    if x is not None:
        xc = np.asarray(x, dtype=np.float64)
        den = float(np.sum((xc - xc.mean()) ** 2))
        explained = float(1.0 - float(np.dot(r, r)) / den) if den > 0 else None

    parts = []
    if explained is not None:
        left = 1.0 - explained
        parts.append(f"the model explains {100 * explained:.1f} % of the signal's variance" if left >= 1e-3 else
                     f"the model explains all but {left:.2g} of the signal's variance")
    if bands:
        top = ", ".join(f"{b['f_lo_hz']:.4g}-{b['f_hi_hz']:.4g} Hz" for b in bands[:3])
        parts.append(f"{100 * coherent:.0f} % of the residual power is linear in u (coherent bands {top})")
    else:
        parts.append("no band of the residual is coherent with u")
    if periodic["share"] is not None:
        parts.append(f"{100 * periodic['share']:.0f} % of it repeats with the drive period {periodic['period_s']:.4g} s")
    best = max(corr, key=lambda k: abs(corr[k]["r"]))
    if corr[best]["p"] < alpha:
        parts.append(f"strongest correlation with {best} ({corr[best]['r']:.2f})")
    else:
        parts.append(f"no significant correlation with {', '.join(corr)}")
    if octaves:
        o = max(octaves, key=lambda d: d["share"])
        parts.append(f"most power in {o['f_lo_hz']:.4g}-{o['f_hi_hz']:.4g} Hz ({100 * o['share']:.0f} %)")
    return {
        "rms": float(math.sqrt(float(np.dot(r, r)) / n)),
        "explained_share": explained,
        "coherent_share": coherent,
        "coherence_threshold": crit,
        "segments": sp.segments,
        "coherent_bands": bands[:10],
        "correlation": corr,
        "periodic": periodic,
        "power_by_octave": octaves,
        "summary": "; ".join(parts),
    }
