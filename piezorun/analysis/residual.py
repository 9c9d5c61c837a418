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


UNMEASURED_PERIODIC = 0.5   # share of the residual repeating with the drive period ...
UNMEASURED_LINEAR = 0.5     # ... of which less than this share is linear in u: an unmeasured input (issue 22),
UNMEASURED_STATIC_R2 = 0.25  # ... unless a static function (|u|, |du/dt|, x^2) explains this share of it


def periodic_share(r: np.ndarray, u: np.ndarray, periods=None,
                   records: list[tuple[int, int]] | None = None) -> dict:
    """The share of r's variance that repeats with the drive period, per record and pooled.

    ``records``: the (start, stop) samples of each joined record (default: one record); ``periods``
    [samples]: one per record, one for all, or None (each found from its record's u as in
    analysis/noise.py). Each record is scored on its last whole periods (a lead-in at its start is
    left out): var(mean period) less what noise leaves in a mean of M periods (between / M), over the
    variance; pooled over the records weighted by their variance. A record without a period or with
    fewer than 2 periods counts as none."""
    from .noise import input_period

    n = len(r)
    recs = records or [(0, n)]
    if periods is None or isinstance(periods, (int, np.integer)):
        per = [periods] * len(recs)
    else:
        per = list(periods)
        if len(per) != len(recs):
            raise ValueError(f"periods: {len(per)} given for {len(recs)} records")
    out, num, den, M_all = [], 0.0, 0.0, 0
    for (a, b), P in zip(recs, per):
        P = input_period(u[a:b]) if P is None else int(P)
        if P is None or P < 2 or (b - a) // P < 2:
            out.append({"period_samples": P, "periods": 0, "share": None})
            continue
        M = (b - a) // P
        R = np.asarray(r[b - M * P:b], dtype=np.float64).reshape(M, P)
        mean = R.mean(axis=0)
        between = float(np.sum((R - mean) ** 2) / ((M - 1) * P))
        total = float(np.var(R))
        share = (float(np.var(mean)) - between / M) / total if total > 0 else 0.0
        share = float(min(1.0, max(0.0, share)))
        out.append({"period_samples": int(P), "periods": int(M), "share": share})
        num += share * total * M * P
        den += total * M * P
        M_all += M
    scored = [o for o in out if o["share"] is not None]
    return {"periods": M_all, "share": (num / den if den > 0 else 0.0) if scored else None,
            "period_samples": scored[0]["period_samples"] if scored else None, "per_record": out}


def describe_residual(r: np.ndarray, u: np.ndarray, t: np.ndarray, fs: float, periods=None, *,
                      x: np.ndarray | None = None, alpha: float = 1e-3,
                      records: list[tuple[int, int]] | None = None, other_drives: int = 0) -> dict:
    """Where the residual r [m] (model - measured) lives, as strict-JSON data (floats, lists, None).

    - ``coherent_bands``: frequency bands where r is coherent with u beyond what independent signals
      reach (squared coherence threshold at ``alpha``, Bonferroni over all bins), each with its share
      of the residual power; ``coherent_share``: the share of r's power linear in u.
    - ``correlation``: r's correlation with u, du/dt, |u|, |du/dt|, time (and (x - mean x)^2 when x is
      given), with p-values for the
      autocorrelation-reduced sample count (Bretherton et al. 1999).
    - ``periodic``: whether r repeats with the drive period (``periods`` [samples], one per record of
      ``records`` (start, stop) or one for all, else found per record from u as in analysis/noise.py):
      the share of r's variance in its mean period, less what noise leaves in a mean of M periods
      (:func:`periodic_share`; a lead-in or the joins of records no longer hide the period).
    - ``unmeasured_input``: with no other drive recorded (``other_drives`` = 0), a residual that
      mostly repeats with the drive period (>= UNMEASURED_PERIODIC) but is mostly not linear in u
      (coherent share < UNMEASURED_LINEAR) and is no static function of it (squared correlation with
      |u|, |du/dt|, x^2 below UNMEASURED_STATIC_R2) points at an input at the drive's period that the
      record does not hold (another drive of the unit, a synchronous disturbance).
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

    ps = periodic_share(r, u, periods, records)
    periodic: dict = {"period_s": None if ps["period_samples"] is None else ps["period_samples"] / fs,
                      "periods": ps["periods"], "share": ps["share"],
                      "per_record": [{"period_s": None if o["period_samples"] is None else o["period_samples"] / fs,
                                      "periods": o["periods"], "share": o["share"]} for o in ps["per_record"]]}
    unmeasured = {"likely": False, "why": ""}
    # a static nonlinearity of u or x also repeats with the period without being linear in u: it
    # shows as a correlation with |u|, |du/dt| or x^2; an input the record does not hold does not
    static_r2 = max(corr[k]["r"] ** 2 for k in ("|u|", "|du/dt|", "x^2") if k in corr)
    if other_drives == 0 and ps["share"] is not None and ps["share"] >= UNMEASURED_PERIODIC \
            and coherent < UNMEASURED_LINEAR and static_r2 < UNMEASURED_STATIC_R2:
        unmeasured = {"likely": True,
                      "why": (f"{100 * ps['share']:.0f} % of the residual repeats with the drive period but only "
                              f"{100 * coherent:.0f} % of it is linear in u: an unmeasured input at the drive's "
                              "period is likely (another drive of the unit: record it as u_2, u_3, ...; or a "
                              "disturbance synchronous with the drive)")}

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
    if unmeasured["likely"]:
        parts.append("an unmeasured input at the drive's period is likely (another drive of the unit, "
                     "to record as u_2, u_3, ...)")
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
        "unmeasured_input": unmeasured,
        "power_by_octave": octaves,
        "summary": "; ".join(parts),
    }
