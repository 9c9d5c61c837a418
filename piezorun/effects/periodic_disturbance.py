"""Periodic disturbance: mains pickup, sum_k A_k sin(2 pi k f0 t + phi_k) [m] added to x, phases
random per run.

Compensation: a harmonic LMS estimator of the hum (plus a slow offset) on the residual
x_meas - b0bar W(s) q_meas (W(s) of (6)); the controllers track y_r minus its prediction at the actuator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ._base import BoardContext, BoardPart, Int, Strict, TruthPart, unit
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

NAME = "periodic_disturbance"
side = "displacement"
library = True


class Params(Strict):
    name: Literal["periodic_disturbance"] = Field(..., description="effect [-]")
    pickup_hz: float = Field(50.0, gt=0, description="mains frequency [Hz]")
    pickup_amplitudes: list[float] = Field(default_factory=list, description="pickup amplitude per harmonic [m]")
    pickup_harmonics: Int = Field(3, ge=1, le=8, description="closed loop: harmonics of the pickup estimator [-]")
    pickup_bandwidth_hz: float = Field(2.0, gt=0, description="closed loop: convergence bandwidth of the pickup estimator [Hz]")


TYPICAL = {"pickup_hz": 50.2, "pickup_amplitudes": [3e-9, 1e-9, 0.5e-9]}
COMPENSATOR = ("harmonic LMS estimator of the hum on the residual x_meas - b0bar W(s) q_meas; the "
               "controllers track y_r minus its prediction at the actuator")


@dataclass(frozen=True, kw_only=True)
class PeriodicDisturbance:
    name: ClassVar[str] = NAME
    pickup_hz: float = unit("Hz")
    amplitudes: list[float] = unit("m")     # per harmonic (first record)
    phases: list[float] = unit("rad")



Result = PeriodicDisturbance   # what `diagnose` reports of this effect (diagnosis.json)

def periodic(t: np.ndarray, f0: float, amplitudes, phases) -> np.ndarray:
    """Mains pickup sum_k A_k sin(2 pi k f0 t + phi_k) [m]."""
    out = np.zeros(len(t))
    for k, (a, p) in enumerate(zip(amplitudes, phases), start=1):
        out += a * np.sin(2 * np.pi * k * f0 * t + p)
    return out


def displacement(p: Params, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """The hum with random phases on n nodes of step h [s] [m]."""
    t = np.arange(n) * h
    phases = rng.uniform(0, 2 * np.pi, len(p.pickup_amplitudes))
    return periodic(t, p.pickup_hz, p.pickup_amplitudes, phases)


def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(disturbance=lambda n, hh, rng: displacement(p, n, hh, rng))


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """Predicts (delay + 1/2) samples plus the board's filters' lag at the mains frequency ahead."""
    lead = (ctx.computation_delay + 0.5) * ctx.T + ctx.lag(p.pickup_hz)
    return BoardPart(DE=ctx.ec.pack_pickup(p.pickup_hz, p.pickup_harmonics, p.pickup_bandwidth_hz, ctx.T, lead))


def frequencies(p: Params) -> list[tuple[str, float, str]]:
    """The pickup and the estimator's bandwidth and highest harmonic (pickup_hz x pickup_harmonics),
    all realised by the board."""
    return [("pickup_hz", p.pickup_hz, "board"), ("pickup_bandwidth_hz", p.pickup_bandwidth_hz, "board"),
            ("pickup_harmonics", p.pickup_hz * p.pickup_harmonics, "board")]


def from_result(r: PeriodicDisturbance, *, static_gain: float, rate_hz: float) -> dict:
    """The estimator's frequency is the fitted one."""
    return {"pickup_hz": r.pickup_hz}


def describe(p: Params) -> str:
    amps = ", ".join(f"{a * 1e9:.3g}" for a in p.pickup_amplitudes)
    return (f"mains hum at {p.pickup_hz:.5g} Hz, harmonics {amps} nm; estimator: {p.pickup_harmonics} harmonics, "
            f"{p.pickup_bandwidth_hz:g} Hz")


def random(rng) -> dict:
    return {"pickup_hz": float(rng.choice([50.0, 60.0]) + rng.uniform(-0.3, 0.3)),
            "pickup_amplitudes": [float(rng.uniform(1e-9, 4e-9)), float(rng.uniform(0, 1.5e-9)),
                                  float(rng.uniform(0, 1e-9))]}


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

def periodic_basis(t: np.ndarray, f0: float, harmonics: int) -> np.ndarray:
    """sin/cos of k f0 for k = 1..harmonics [-]."""
    cols = []
    for k in range(1, harmonics + 1):
        cols += [np.sin(2 * np.pi * k * f0 * t), np.cos(2 * np.pi * k * f0 * t)]
    return np.stack(cols, axis=1)


MAINS_HZ = (50.0, 60.0)         # the two mains frequencies
MAINS_TOLERANCE = 0.01          # calibration: a grid's frequency stays within +-1 % of nominal (+-0.2 % usual, 0.5 % extreme)
PICKUP_HARMONICS = 5            # calibration: harmonics 1..5 hold both mains sets seen (1-2-3 and the odd 1-3-5)
# calibration: a pickup line on a periodic drive's harmonic (within the frequency resolution) is a pickup only
# if its amplitude is this many times the lines the candidate leaves at the drive's neighbouring harmonics
# (a model error leaves a comb of them; mains is one line). 3x (9.5 dB): chosen, not fitted to a record
PICKUP_ISOLATION = 3.0


class Fit(EffectFit):
    """Mains pickup: PICKUP_HARMONICS harmonics of f0 within MAINS_TOLERANCE of 50 or 60 Hz, additive, per record; f0
    from the parent residual's zero-padded periodogram and a fine grid (the cost is periodic in f0
    with period ~1/duration), searched linearly within a window of 0.05 bins (physical: one bin); never
    where a harmonic of f0 meets a periodic drive's fundamental within the frequency resolution (:func:`_drive_lines`)."""

    name = NAME
    stage_first = True

    def nl_params(self, pb):
        return [NLParam("pickup_hz", log=False)]

    def k_added(self, pb):
        return 2 * PICKUP_HARMONICS * len(pb.runs) + 1

    def admissible(self, pb):
        dur = len(pb.runs[0].t) * pb.T
        # the mains bands on a grid of an eighth of the frequency resolution
        f = np.concatenate([np.linspace(fm * (1 - MAINS_TOLERANCE), fm * (1 + MAINS_TOLERANCE),
                                        int(2 * MAINS_TOLERANCE * fm * dur * 8) + 2) for fm in MAINS_HZ])
        if not _mains_band(f, pb).any():
            return ("every mains frequency's harmonics meet the drive's own line within the record's frequency "
                    "resolution: a pickup cannot be told from the model's error at the drive frequency")
        return None

    def bounds(self, pb, parent):
        fs = 1.0 / pb.T
        f0 = _pickup_frequency(pb, parent.model - pb.x, fs)
        step = 0.05 * fs / len(pb.runs[0].t)
        wide = fs / len(pb.runs[0].t)
        lo, hi = f0 - wide, f0 + wide
        for a, b in _drive_lines(pb):      # the physical window kept off the drive's line
            if b <= f0:
                lo = max(lo, b)
            elif a >= f0:
                hi = min(hi, a)
        return bounds([max(f0 - step, lo)], [min(f0 + step, hi)], [lo], [hi])

    def guess(self, pb, parent, b):
        return [(np.r_[parent.nl, 0.5 * (b.lo[0] + b.hi[0])], {})]

    def own_columns(self, pb, rec, v, ctx):
        # cached by f0: a search step that varies another parameter reuses them (10 sin/cos over the record)
        f0 = float(v[0])
        return pb.cached(("pickup", rec, f0), lambda: periodic_basis(pb.runs[rec].t, f0, PICKUP_HARMONICS))

    def own_names(self, pb):
        return [f"pickup_{'sin' if j % 2 == 0 else 'cos'}{j // 2 + 1}" for j in range(2 * PICKUP_HARMONICS)]

    def params(self, pb, v, extra):
        return {"pickup_hz": float(v[0])}

    def confounded(self, pb, cand, parent):
        """The pickup's strongest line on a harmonic of a periodic drive (within the first record's
        frequency resolution) and its amplitude not PICKUP_ISOLATION times the candidate residual's lines at
        the neighbouring harmonics: the comb of a model error (blindC dev2 rec09: the 7th harmonic of an
        8.58 Hz sine's rate-dependent loop, 60.04 Hz, read as pickup)."""
        sfx = "" if len(pb.runs) == 1 else "#0"
        f0 = float(cand.params["pickup_hz"])
        amps = [math.hypot(cand.coef[f"pickup_sin{k}{sfx}"], cand.coef[f"pickup_cos{k}{sfx}"])
                for k in range(1, PICKUP_HARMONICS + 1)]
        k = 1 + int(np.argmax(amps))
        t, r = pb.runs[0].t, (cand.model - pb.x)[pb.slices[0]]
        dur = len(t) * pb.T
        w = np.hanning(len(t))
        # a sinusoid's amplitude from the windowed DFT at its frequency: |sum w r e^{-i w t}| = A sum(w) / 2
        amp = lambda f: 2.0 * abs(np.dot(w * (r - r.mean()), np.exp(-2j * np.pi * f * (t - t[0])))) / w.sum()  # noqa: E731
        for P in (pb.look.drive_periods_s if pb.look else []):
            fd = 1.0 / P
            m = int(round(k * f0 / fd))
            if m < 2 or abs(k * f0 - m * fd) >= 1.0 / dur:
                continue
            comb = max(amp((m + j) * fd) for j in (-2, -1, 1, 2) if m + j >= 1)
            if amps[k - 1] < PICKUP_ISOLATION * comb:
                return (f"pickup line {k * f0:.4g} Hz on the drive's harmonic {m} x {fd:.4g} Hz and only "
                        f"{amps[k - 1] / comb:.2g}x the residual's lines at the neighbouring harmonics (need "
                        f"{PICKUP_ISOLATION:g}x): the comb of a model error, not mains")
        return ""

    def result(self, pb, f):
        sfx = "" if len(pb.runs) == 1 else "#0"
        amps, phs = [], []
        for h in range(1, PICKUP_HARMONICS + 1):
            s, co = f.coef[f"pickup_sin{h}{sfx}"], f.coef[f"pickup_cos{h}{sfx}"]
            amps.append(math.hypot(s, co))
            phs.append(math.atan2(co, s))
        return Result(pickup_hz=f.params["pickup_hz"], amplitudes=amps, phases=phs)


def _drive_lines(pb: Problem) -> list[tuple[float, float]]:
    """Pickup fundamentals [Hz] (intervals) one of whose harmonics 1..PICKUP_HARMONICS lies within the first
    record's frequency resolution 1/duration of a periodic drive's fundamental (first look): there the model's
    own error at the drive's strongest line (a gain or phase off, a modulated gain: blindC dev2 rec12, a 60.65 Hz
    sine read as 60.6 Hz pickup) and a pickup are one column."""
    dur = len(pb.runs[0].t) * pb.T
    periods = pb.look.drive_periods_s if pb.look else []
    return [((1.0 / P - 1.0 / dur) / k, (1.0 / P + 1.0 / dur) / k) for P in periods if P > 0
            for k in range(1, PICKUP_HARMONICS + 1)]


def _mains_band(f: np.ndarray, pb: Problem) -> np.ndarray:
    """Which of frequencies f [Hz] are mains fundamentals (MAINS_TOLERANCE) off the drive's line (:func:`_drive_lines`)."""
    band = np.zeros(len(f), bool)
    for fm in MAINS_HZ:
        band |= np.abs(f - fm) <= MAINS_TOLERANCE * fm
    for a, b in _drive_lines(pb):
        band &= ~((f > a) & (f < b))
    return band


def _pickup_frequency(pb: Problem, r: np.ndarray, fs: float) -> float:
    """Mains frequency from the residual of the first record: the peak of the zero-padded
    periodogram summed over the harmonics, in the band, then a fine grid scored on the residual (the
    parent model held)."""
    sl = pb.slices[0]
    r = r[sl]
    n = len(r)
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    # only the mains bands: a search over 40-70 Hz found drive harmonics (a 5 Hz triangle's 9th at 45 Hz,
    # with its 27th and 45th as the 3rd and 5th "harmonics") in a rate term's remainder
    band = _mains_band(f, pb)
    # harmonic sum: the fundamental's line and those of its harmonics (a hum whose 3rd or 5th line is
    # the strongest is still found at its fundamental)
    df = f[1] - f[0]
    hsum = np.zeros(int(band.sum()))
    for k in range(1, PICKUP_HARMONICS + 1):
        idx = np.rint(k * f[band] / df).astype(int)
        ok = idx < len(spec)
        hsum[ok] += spec[idx[ok]]
    f_peak = float(f[band][np.argmax(hsum)]) if np.any(band) else 50.0
    dur = n / fs
    grid = f_peak + np.linspace(-1.0, 1.0, 41) / dur
    grid = [g for g in grid if not any(a < g < b for a, b in _drive_lines(pb))] or [f_peak]
    ident = pb.ident[sl]
    ri, ti = r[ident], pb.runs[0].t[ident]
    sse = []
    for g in grid:
        P = np.c_[periodic_basis(ti, float(g), PICKUP_HARMONICS), np.ones(len(ti))]
        c, *_ = np.linalg.lstsq(P, ri, rcond=None)
        sse.append(float(np.sum((ri - P @ c) ** 2)))
    return float(grid[int(np.argmin(sse))])


FIT = Fit()
