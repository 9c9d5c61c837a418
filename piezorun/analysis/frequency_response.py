"""The nonparametric first look at a measured run: frequency response, first resonance, static gain.

Before any model is fitted the record itself says where the mechanics are:

- the frequency response H = P_ux / P_uu (scipy.signal.csd / welch, Hann windows, 50 % overlap)
  and the coherence, on the frequencies the input excites;
- the static gain [m/V]: H at the lowest excited frequencies (its real part, so the sign is kept);
- the resonances: local maxima of |H| in the coherent band that rise above the static gain
  (amplification >= PEAK_MIN); the first resonance is the dominant one (the single mode of the
  paper's model (6) that explains most of the response), its damping from the half-power bandwidth;
- where the input is not broadband enough to show a peak (slow drives, steps), a second-order
  ARX estimate (Ljung, System Identification, 2nd ed., ch. 4) offers a start value for the
  resonance; whether the record identifies the mechanics is then left to the time-domain fit
  (analysis/diagnose.py).

The drive's period(s) are found here too (validation blocks must not lock to them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

PEAK_MIN = 1.5          # |H| / static gain a resonance must reach
COHERENCE_MIN = 0.5     # frequencies the response is measured at (gamma^2)
EXCITED_REL = 1e-7      # input PSD relative to its maximum that counts as excited
QUASI_STATIC_RATIO = 2.5  # sample rate / first resonance below which the mechanics are unresolved
F_MIN_HZ = 20.0         # lowest physical first resonance [Hz]


@dataclass(frozen=True)
class FrequencyResponse:
    """H(f) = P_ux / P_uu [m/V] with coherence, on the Welch grid f [Hz]."""

    f: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    Puu: np.ndarray
    measured: np.ndarray   # bool: excited and coherent


def frequency_response(u: np.ndarray, x: np.ndarray, fs: float, resolution_hz: float = 4.0) -> FrequencyResponse:
    """Welch estimate of H = P_ux / P_uu [m/V] and gamma^2, segments of ~fs/resolution_hz samples."""
    n = len(u)
    nper = int(min(max(64, 2 ** math.ceil(math.log2(fs / resolution_hz))), max(64, n // 4)))
    nper = min(nper, n)
    f, Puu = signal.welch(u, fs=fs, nperseg=nper)
    _, Pux = signal.csd(u, x, fs=fs, nperseg=nper)
    _, Pxx = signal.welch(x, fs=fs, nperseg=nper)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = np.where(Puu > 0, Pux / Puu, 0.0)
        coh = np.where((Puu > 0) & (Pxx > 0), np.abs(Pux) ** 2 / (Puu * Pxx), 0.0)
    measured = (Puu > EXCITED_REL * Puu.max()) & (coh > COHERENCE_MIN) & (f > 0)
    return FrequencyResponse(f, H, coh, Puu, measured)


@dataclass(frozen=True)
class FirstLook:
    """What the record shows before fitting: SI units (Hz, m/V, -)."""

    static_gain: float                 # m/V, H at the lowest measured frequencies
    resonance_hz: float                # first (dominant) resonance; nan if not seen
    zeta: float                        # its damping ratio; nan if not seen
    method: str                        # "frequency_response", "arx", "none"
    peaks_hz: list[float]              # every resonance peak of |H| in the measured band
    band_hz: tuple[float, float]       # measured band (excited and coherent)
    drive_periods_s: list[float]       # periods of the drive found in u
    mechanics_identifiable: bool
    reason: str = ""
    notes: list[str] = field(default_factory=list)
    starts: list[tuple[float, float]] = field(default_factory=list)   # (f1 [Hz], zeta) start values to try


def _half_power_zeta(f: np.ndarray, mag: np.ndarray, k: int) -> float:
    """Damping from the half-power bandwidth around peak index k (linear interpolation)."""
    half = mag[k] / math.sqrt(2.0)
    lo = k
    while lo > 0 and mag[lo] > half:
        lo -= 1
    hi = k
    while hi < len(mag) - 1 and mag[hi] > half:
        hi += 1
    if mag[lo] > half or mag[hi] > half:
        return float("nan")

    def cross(i, j):
        return f[i] + (half - mag[i]) * (f[j] - f[i]) / (mag[j] - mag[i])

    bw = cross(hi, hi - 1) - cross(lo, lo + 1)
    return float(bw / (2 * f[k])) if bw > 0 else float("nan")


def _mode_fit(f: np.ndarray, H: np.ndarray, coh: np.ndarray, f1: float, zeta: float, g: float) -> tuple[float, float]:
    """(f1 [Hz], zeta) of one mode |k w^2 / (w^2 - (2 pi f)^2 + 2j zeta w 2 pi f)| fitted to the
    measured |H| within a factor 1.6 of the peak (log magnitude, coherence-weighted). The magnitude
    only: a lag or delay in the drive turns the phase, which a complex fit would take for damping;
    the half-power bandwidth is unreliable on the sparse lines of a multisine."""
    from scipy.optimize import least_squares

    sel = (f > f1 / 1.6) & (f < f1 * 1.6) & (np.abs(H) > 0)
    if sel.sum() < 4:
        return f1, zeta
    fs_, logH, wgt = f[sel], np.log(np.abs(H[sel])), np.sqrt(coh[sel])

    def res(v):
        w = 2 * math.pi * math.exp(v[0])
        z = math.exp(v[1])
        s = 2j * math.pi * fs_
        return (v[2] + np.log(np.abs(w * w / (s * s + 2 * z * w * s + w * w))) - logH) * wgt

    try:
        r = least_squares(res, [math.log(f1), math.log(zeta), math.log(abs(g))],
                          bounds=([math.log(f1 / 1.6), math.log(1e-3), -np.inf], [math.log(f1 * 1.6), math.log(2.0), np.inf]),
                          max_nfev=200)
    except ValueError:
        return f1, zeta
    return float(math.exp(r.x[0])), float(math.exp(r.x[1]))


def drive_periods(u: np.ndarray, fs: float, max_periods: int = 4, min_share: float = 0.05) -> list[float]:
    """Periods [s] of the drive: the lines of u's periodogram (zero-padded, Hann) that carry at
    least ``min_share`` of u's variance, strongest first, each not a harmonic of a stronger one,
    at least two periods long in the record. A broadband multisine has none."""
    n = len(u)
    pad = 4
    nfft = 1 << int(math.ceil(math.log2(pad * n)))
    power = np.abs(np.fft.rfft((u - u.mean()) * np.hanning(n), nfft)) ** 2
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    ok = f >= 2.0 * fs / n
    total = power.sum()
    if not np.any(ok) or total <= 0:
        return []
    idx, _ = signal.find_peaks(np.where(ok, power, 0.0))
    w = 2 * nfft // n + 1          # the Hann main lobe: +-2 bins of the unpadded transform
    share = np.array([power[max(k - w, 0):k + w + 1].sum() / total for k in idx])
    idx = idx[share >= min_share]
    out: list[float] = []
    taken: list[int] = []
    t = np.arange(n) / fs
    for k in idx[np.argsort(power[idx])[::-1]]:
        if any(abs(k - j) <= 2 * w for j in taken):   # a side lobe of a line already taken
            continue
        taken.append(int(k))
        # refine the line: the largest |DFT| on a fine grid within +-1 bin of the padded peak
        grid = f[k] + np.linspace(-1.0, 1.0, 41) * fs / nfft
        uc = (u - u.mean()) * np.hanning(n)
        mag = np.abs(np.exp(-2j * np.pi * grid[:, None] * t[None, :]) @ uc)
        fk = float(grid[int(np.argmax(mag))])
        harmonic = any(round(fk * p) >= 1 and abs(fk * p - round(fk * p)) < 0.02 * round(fk * p) for p in out)
        if not harmonic:
            out.append(1.0 / fk)
        if len(out) >= max_periods:
            break
    return out


def _arx_resonance(u: np.ndarray, x: np.ndarray, fs: float) -> tuple[float, float] | None:
    """(f [Hz], zeta) of a second-order ARX model x_k = -a1 x_{k-1} - a2 x_{k-2} + b1 u_{k-1} +
    b2 u_{k-2} + c, if its poles are a resolved, lightly damped complex pair; else None."""
    n = len(x)
    if n < 20:
        return None
    A = np.c_[-x[1:-1], -x[:-2], u[1:-1], u[:-2], np.ones(n - 2)]
    y = x[2:]
    sc = np.abs(A).max(axis=0)
    sc[sc == 0] = 1.0
    th, *_ = np.linalg.lstsq(A / sc, y, rcond=None)
    th = th / sc
    z = np.roots([1.0, th[0], th[1]])
    if np.any(np.abs(z) >= 1) or abs(z[0].imag) < 1e-9:
        return None
    s = np.log(z[0]) * fs
    w = abs(s)
    zeta = -s.real / w
    f = w / (2 * math.pi)
    if not (F_MIN_HZ <= f <= 0.45 * fs and 1e-3 <= zeta <= 0.5):
        return None
    return float(f), float(zeta)


def first_look(u: np.ndarray, x: np.ndarray, fs: float) -> FirstLook:
    """Locate the first resonance, its damping and the static gain from the record alone."""
    fr = frequency_response(u, x, fs)
    periods = drive_periods(u, fs)
    m = fr.measured
    if not np.any(m):
        # nothing coherent at all (e.g. a pure DC record): a static regression of x on u
        g = float(np.polyfit(u, x, 1)[0]) if np.ptp(u) > 0 else float("nan")
        return FirstLook(g, math.nan, math.nan, "none", [], (0.0, 0.0), periods, False,
                         "the input excites no frequency coherently with the output")
    fm = fr.f[m]
    band = (float(fm.min()), float(fm.max()))
    Hm = fr.H[m]
    mag = np.abs(Hm)
    low = fm <= max(fm.min() * 3, fm.min() + 1e-9)
    g = float(np.median(Hm[low].real))
    if not g:
        g = float(np.median(mag[low]))
    # peaks on the measured grid (contiguous measured bins; gaps are left out by find_peaks' prominence)
    idx, _ = signal.find_peaks(mag, prominence=0.5 * abs(g))
    # a line the drive excites spans the Hann window's main lobe (4 bins): a measured bin with no measured
    # neighbour is a stray estimate, not a peak (blindC dev2 rec29: one bin at 28 Hz of 10x the static gain,
    # below a 160 Hz triangle's fundamental, taken for the first mode of a 1688 Hz stage)
    full = np.flatnonzero(m)
    lone = ~(np.isin(full - 1, full) | np.isin(full + 1, full))
    idx = [k for k in idx if mag[k] >= PEAK_MIN * abs(g) and fm[k] >= F_MIN_HZ and not lone[k]]
    peaks = [float(fm[k]) for k in idx]
    if idx:
        k = max(idx, key=lambda j: mag[j])
        fp = float(fm[k])
        zeta = _half_power_zeta(fm, mag, k)
        if not math.isfinite(zeta):
            zeta = abs(g) / (2 * mag[k])
        zeta = float(min(max(zeta, 1e-3), 2.0))
        # the peak of a mode lies at f1 sqrt(1 - 2 zeta^2)
        f1 = fp / math.sqrt(max(1 - 2 * zeta * zeta, 0.25))
        f_m, z_m = _mode_fit(fm, Hm, fr.coherence[m], f1, zeta, g)
        starts = [(f1, zeta)]
        if abs(f_m / f1 - 1) < 0.1 and 1e-3 < z_m < 2.0:
            # a clean mode fit is the better start; both are kept (several modes can mislead either)
            starts.insert(0, (f_m, z_m))
        return FirstLook(g, starts[0][0], starts[0][1], "frequency_response", peaks, band, periods, True,
                         f"resonance peak at {fp:.4g} Hz in the measured frequency response", starts=starts)
    # no peak in the measured band: an upward bend of |H| still places a resonance above it
    # (|H| / g = 1 / (1 - (f / f1)^2) for light damping)
    top = fm >= 0.5 * band[1]
    ratio = float(np.median(mag[top]) / abs(g))
    if ratio >= 1.05:
        f_top = float(np.median(fm[top]))
        f1 = f_top / math.sqrt(1 - 1 / ratio)
        if f1 < 0.45 * fs:
            return FirstLook(g, f1, 0.05, "frequency_response", [], band, periods, True,
                             f"|H| rises by {ratio:.3g}x towards {band[1]:.4g} Hz: a resonance above the band")
    why = (f"the drive is measured only up to {band[1]:.4g} Hz and the response shows no resonance or rise "
           f"there (|H| flat within {abs(ratio - 1) * 100:.2g} %)")
    arx = _arx_resonance(u, x, fs)
    if arx is not None and arx[0] > band[1]:
        # equation-error poles are biased by noise: a start for the time-domain fit, not a verdict
        return FirstLook(g, arx[0], arx[1], "arx", [], band, periods, False,
                         f"{why}; second-order ARX poles at {arx[0]:.4g} Hz (unconfirmed)")
    return FirstLook(g, math.nan, math.nan, "none", peaks, band, periods, False, why)
