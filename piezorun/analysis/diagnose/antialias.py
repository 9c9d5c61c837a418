"""The sensor chain's anti-aliasing low-pass: a nuisance of the nominal model (and so of every candidate:
held, or refitted with one that acts where it does, nuisance.py), not an effect.

A DAQ low-passes x before it samples it (a delay-compensated linear-phase FIR near 0.45 fs on a fine
grid, then decimation). The paper's model (6) samples the continuous displacement, so on a record whose
first mode or drive puts content near or above 0.45 fs it leaves the filter's passband roll-off and the
removed alias in its residual (helper nullfp: 10.2 / 19.4 / 6.3 / 1.36 nm against noise of 2.86 / 12.8 /
3.49 / 1.02 nm at the TRUE parameters), and that misfit was booked as an effect. The filter and the
stage are linear and time-invariant from the charge q on (x = b0bar W(s) q + x_off, W's DC gain
kept), so LP W q = W LP q: the filter is applied to the fine-grid charge columns (Problem.charge), and
the mechanics, a second mode and every effect's columns built on them see it, with no change to them.

The filter is zero-phase (a compensated linear-phase FIR: no delay, which is the timing's,
diagnose/delay.py) and a low-pass with unit DC gain: a Hamming-windowed sinc of cut-off fc and span L
samples on the fine grid (L fine + 1 taps). Two parameters, counted in k of the BIC. It can lower
the gain only above AA_CUTOFF_RANGE_FS[0] fs and has no phase, so it cannot stand for a second mode
(a gain that rises), an amplifier's bandwidth (a lag from well below the cut-off) or a delay.

Fit: a scan of (L, fc) with the mechanics at the nominal optimum, fc refined at the best L (bounded
scalar search), the nominal refitted (variable projection) at that filter; it is kept only if the
validation BIC gains BIC_MIN_GAIN over the unfiltered model (so a record without one gets none).
Quasi-static and long records are not scanned (no content near 0.45 fs / the chunked scoring of
diagnose/long.py does not carry it).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import signal
from scipy.optimize import minimize_scalar

from typing import TYPE_CHECKING

from .decision import BIC_MIN_GAIN, bic

if TYPE_CHECKING:
    from .problem import Fit, Problem

# CALIBRATION: the searched cut-off [fraction of the sample rate]: DAQs put their anti-aliasing corner at
# 0.4-0.5 fs (sigma-delta converters 0.45 fs); from 0.3 fs (below, a low-pass would reach the band where
# an amplifier or a mode acts). Sensitivity (nullfp's generator, 16-sample FIR at 0.45 fs, true
# parameters): the residual is at the noise floor at the true fc and 1.4-4x it 0.05 fs away.
AA_CUTOFF_RANGE_FS = (0.30, 0.50)
# CALIBRATION: the searched spans of the FIR [samples]: its transition ~ 3.3 / span fs wide (0.1-0.2 fs: an
# anti-aliasing filter keeps its passband flat; a softer one would trade against modes near the cut-off)
AA_SPANS_SAMPLES = (16, 24, 32)
AA_SCAN = 9                 # cut-offs per span in the scan
AA_K = 2                    # the low-pass's parameters (cut-off, span) in k of the BIC


def taps(fc_fs: float, span: int, fine: int) -> np.ndarray:
    """Fine-grid taps of the zero-phase low-pass: Hamming-windowed sinc, cut-off fc_fs [fraction of fs],
    span samples (span fine + 1 taps), unit DC gain."""
    return signal.firwin(span * fine + 1, fc_fs, fs=fine)


def filtered(cols: np.ndarray, aa: tuple[float, int] | None, fine: int) -> np.ndarray:
    """Fine-grid columns (n, m) through the zero-phase low-pass ``aa`` = (fc [fraction of fs], span
    [samples]), the ends held (the record starts and ends at rest on them); unchanged for None."""
    if not aa:
        return cols
    h = taps(aa[0], int(aa[1]), fine)
    d = (len(h) - 1) // 2
    P = np.concatenate([np.repeat(cols[:1], d, axis=0), cols, np.repeat(cols[-1:], d, axis=0)])
    return np.ascontiguousarray(signal.oaconvolve(P, h[:, None], mode="valid", axes=0))


def scan_antialias(pb: Problem, spec, nl: np.ndarray, extra: dict) -> tuple[float, int]:
    """The low-pass (fc [fs], span [samples]) of least identification residual for the model (spec, nl,
    extra) held (its linear parameters re-solved): a scan of (span, fc), fc refined at the best span;
    ``pb.aa`` is left at it."""
    def sse(aa) -> float:
        pb.aa = aa
        return float(np.sum(pb.residual_ident(spec, nl, extra) ** 2))

    fcs = np.linspace(*AA_CUTOFF_RANGE_FS, AA_SCAN)
    scan = {(float(fc), span): sse((float(fc), span)) for span in AA_SPANS_SAMPLES for fc in fcs}
    fc0, span = min(scan, key=scan.get)
    step = fcs[1] - fcs[0]
    lo, hi = max(AA_CUTOFF_RANGE_FS[0], fc0 - step), min(AA_CUTOFF_RANGE_FS[1], fc0 + step)
    r = minimize_scalar(lambda fc: sse((float(fc), span)), bounds=(lo, hi), method="bounded",
                        options={"xatol": 2e-3})
    pb.aa = (float(r.x), span) if r.fun < scan[(fc0, span)] else (fc0, span)
    return pb.aa


def fit_antialias(pb: Problem, nominal: Fit, long: bool = False) -> tuple[Fit, str]:
    """(the nominal fit with the best anti-aliasing low-pass, k_added + 2; why) and ``pb.aa`` set to it
    (None: no low-pass: the nominal unchanged); already set (fitted with the mechanics, pipeline): kept."""
    if pb.aa:
        return nominal, (f"anti-aliasing low-pass on x fitted with the mechanics (cut-off {pb.aa[0]:.3g} fs = "
                         f"{pb.aa[0] / pb.T:.4g} Hz, {pb.aa[1]} samples)")
    pb.aa = None
    if pb.quasi_static or long:
        return nominal, ("anti-aliasing low-pass not fitted: "
                         + ("quasi-static record" if pb.quasi_static else "long record"))
    aa = scan_antialias(pb, (), nominal.nl, {})
    f = pb.fit((), nominal.nl, nominal.lo, nominal.hi)
    f = dataclasses.replace(f, k_added=nominal.k_added + AA_K)
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    f.rss_fit, f.n_fit = f.rss_val, f.n_val
    gain = nominal.bic - f.bic
    if gain < BIC_MIN_GAIN:
        pb.aa = None
        return nominal, (f"no anti-aliasing low-pass: the best (cut-off {aa[0]:.3g} fs, {aa[1]} samples) gains "
                         f"{gain:.1f} in validation BIC (< {BIC_MIN_GAIN:g})")
    return f, (f"anti-aliasing low-pass on x fitted (zero-phase windowed sinc, cut-off {aa[0]:.3g} fs = "
               f"{aa[0] / pb.T:.4g} Hz, {aa[1]} samples; searched {AA_CUTOFF_RANGE_FS[0]:g}-"
               f"{AA_CUTOFF_RANGE_FS[1]:g} fs): nominal residual {nominal.rms_val * 1e9:.4g} -> "
               f"{f.rms_val * 1e9:.4g} nm, validation BIC gain {gain:.1f}")


def _robust_var(d: np.ndarray) -> float:
    mad = float(np.median(np.abs(d - np.median(d))))
    return (1.4826 * mad) ** 2


def first_difference_sigma(y: np.ndarray, aa: tuple[float, int] | None, fine: int) -> tuple[float, str] | None:
    """RMS noise [m] of one sample of the residual ``y`` [m] behind the fitted low-pass ``aa``, and how, or None
    for None. The noise may enter before the filter (the sensor's: white on the fine grid, then correlated
    rho_k at k samples) or after it (the converter's: white); which, the record says: with robust variances D1
    of first and D2 of second differences, D1 = 2 v_a (1 - rho1) + 2 v_b and D2 = v_a (6 - 8 rho1 + 2 rho2)
    + 6 v_b, so v_a = (3 D1 - D2) / (2 (rho1 - rho2)) (clipped to [0, D1 / (2 (1 - rho1))]) and the noise
    variance is v_a + v_b. It lies between D1 / 2 (all after: the plain first-difference estimate) and
    D1 / (2 (1 - rho1)) (all before; a 16-sample FIR at 0.45 fs: rho1 ~ 0.3, ~16 % above)."""
    if not aa:
        return None
    h = taps(aa[0], int(aa[1]), fine)
    hh = float(np.dot(h, h))
    rho1 = float(np.dot(h[:-fine], h[fine:]) / hh)
    rho2 = float(np.dot(h[:-2 * fine], h[2 * fine:]) / hh) if len(h) > 2 * fine else 0.0
    y = np.asarray(y, dtype=np.float64)
    d1 = np.diff(y)
    D1, D2 = _robust_var(d1), _robust_var(np.diff(d1))
    top = D1 / (2.0 * max(1.0 - rho1, 1e-3))
    va = min(max((3.0 * D1 - D2) / (2.0 * max(rho1 - rho2, 1e-3)), 0.0), top)
    vb = max(D1 / 2.0 - va * (1.0 - rho1), 0.0)
    share = va / (va + vb) if va + vb > 0 else 0.0
    return float(np.sqrt(va + vb)), (
        f"robust first and second differences of the residual behind the fitted anti-aliasing low-pass "
        f"(correlation {rho1:.3f} at one sample, {rho2:.3f} at two): {100 * share:.0f} % of the noise power entered "
        "before the filter, the rest after it")


# CALIBRATION: a first look is doubtful when its f1 lies above ALIAS_DOUBT_FS fs (a mode above 0.45 fs shows in
# the sampled response at its image |fs - f|: 769 Hz at 1 kHz looks like 231-269 Hz) or the nominal ends at the
# 0.45 fs bound; the image is then searched up to F_MAX_PHYSICAL_FS fs (the fine grid, fine = 4, resolves it)
ALIAS_DOUBT_FS = 0.2
F_MAX_PHYSICAL_FS = 1.5


def fit_image(pb: Problem, nominal: Fit, refit_timing) -> tuple[Fit, str]:
    """(the better of ``nominal`` and the model whose first mode is the image above 0.45 fs of the one
    the record shows; why) with pb's timing and low-pass set to the winner's. A doubtful look only
    (ALIAS_DOUBT_FS); the image's start over fs - f1, fs + f1 and both DAC conventions by linear solves,
    one fit without the low-pass (it would hide a mode up there), then ``refit_timing`` (delay.py);
    kept if its validation BIC is lower."""
    if pb.quasi_static or pb.look is None or not np.isfinite(pb.look.resonance_hz):
        return nominal, ""
    fs, f_look = 1.0 / pb.T_min, float(pb.look.resonance_hz)
    f_fit = float(nominal.params["resonance_hz"])
    at_top = f_fit >= 0.99 * pb.f_bounds[1]
    if f_look < ALIAS_DOUBT_FS * fs and not at_top:
        return nominal, ""
    images = [f for f in (fs - f_look, fs + f_look, fs - f_fit) if pb.f_bounds[1] < f <= F_MAX_PHYSICAL_FS * fs]
    if not images:
        return nominal, ""
    state = pb.nuisance
    pb.aa, pb.shift = None, 0
    z = float(np.clip(pb.look.zeta if np.isfinite(pb.look.zeta) else 0.05, 2e-3, 0.5))
    cand = [np.r_[nominal.nl[0], np.log(f), np.log(z)] for f in images]
    sse = {}
    for hold in (False, True):
        pb.hold = hold
        for j, c in enumerate(cand):
            sse[(j, hold)] = float(np.sum(pb.residual_ident((), c, {}) ** 2))
    j, hold = min(sse, key=sse.get)
    pb.hold = hold
    hi = nominal.hi.copy()
    hi[1] = np.log(F_MAX_PHYSICAL_FS * fs)
    image = pb.fit((), cand[j], nominal.lo, hi)
    image, _ = refit_timing(pb, image)
    f_img = float(image.params["resonance_hz"])
    if image.bic < nominal.bic:
        return image, (f"first mode above 0.45 fs: the first look's {f_look:.4g} Hz is the image of {f_img:.4g} Hz "
                       f"(validation BIC {nominal.bic - image.bic:.1f} better; the low-pass would hide it: none fitted)")
    pb.nuisance = state
    return nominal, (f"the image above 0.45 fs of the first look's {f_look:.4g} Hz mode ({f_img:.4g} Hz) fits worse "
                     f"(validation BIC {image.bic - nominal.bic:.1f})")
