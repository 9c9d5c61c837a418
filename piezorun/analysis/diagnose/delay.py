"""The record's u->x timing: a nuisance parameter of the nominal model (and so of every candidate:
held, or refitted with one that acts where it does, nuisance.py), not an effect.

A lab's u and x are logged with a timing the paper's model does not know: a zero-order-hold DAC holds
u[k] over [t_k, t_k + T) (a staircase, half a sample later than the model's u linear between samples,
reached at t_k, and with another spectrum: sinc(f T) against sinc^2(f T), 6 % apart at 0.2 fs), x's
timestamp may be a conversion early or late. The timing is (u held or linear between samples, a delay d [s]:
x responds d later to the logged u; negative: earlier); d shifts the actuator voltage on the fine
integration grid (T / fine: a quarter sample by default) by whole fine steps, and x is read the rest of
a step later (model.Drive.lead: exact), within DELAY_RANGE_SAMPLES. It is counted as one parameter in k of the BIC.

The range is the sampling conventions' ambiguity, not more: a delay beyond a sample is the stage's (an
amplifier's or converter's latency: the library's actuator effect, whose whole-sample delay and
bandwidth are fitted on top of this timing), so it is named, not absorbed.

Fit: a scan of every (hold, shift) with the mechanics at the linear shift-0 optimum and at the first
look's (the shift-0 fit may have bent the mechanics to mimic the delay); per convention, the scan's best
shift refitted (variable projection over a, f1, zeta), then its neighbours, moving to the better one while
it gains (the fixed-mechanics scan only starts the search: it can rank a bent fit's shift first); the
climb's end is refined between the neighbouring fine steps with the mechanics held and refitted there,
then refitted jointly with the rest (:func:`joint_refine`); the lowest identification SSE wins. A
converter's skew is anywhere within a sample: on the quarter-sample grid alone a clean record behind a
DAC 1/16 sample early (blindC dev rec28, filtered noise to 0.22 fs) kept 5.8x the noise floor; now the
floor, at -0.0627 samples. Quasi-static records are not scanned: there a delay is the first mode's low-frequency lag (one parameter), which the quasi-static model already fits.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import minimize_scalar

from .decision import bic
from .problem import Fit, Problem

# CALIBRATION: the searched delay [samples]: a sample early to a sample late (x's timestamp at the
# start or the end of a conversion; the DAC's convention); beyond is the stage's latency (the actuator effect)
DELAY_RANGE_SAMPLES = (-1.0, 1.0)
# the refined shift's resolution [fine steps]: the SSE's valley narrows with the record's signal to noise (a
# 12 um multisine to 2 kHz on 0.5 nm of noise: 1.2x the floor 0.005 fine steps off the optimum)
SHIFT_XATOL = 1e-4
SSE_RTOL = 1e-6      # the joint search stops when a refit lowers the best SSE by less than this share
# refits of the nominal at shifts chosen by successive parabolic interpolation (the delay trades with the
# hysteresis rate: a lag is a loop in x against u; blindC dev rec28, a held DAC 1/16 sample early: the shift
# searched with the rest held ended at -0.053 samples, a at 0.58x the truth's, 1.67x the noise floor; refitted
# at each shift, -0.0626 and the floor)
JOINT_REFITS = 8


def delay_s(pb: Problem) -> float:
    """The problem's current u->x delay [s]."""
    return pb.shift * pb.T / pb.fine


def _set(pb: Problem, timing: tuple[bool, int]) -> None:
    pb.hold, pb.shift = timing


def _range(pb: Problem) -> tuple[float, float]:
    """The searched shift range [fine steps]."""
    return DELAY_RANGE_SAMPLES[0] * pb.fine, DELAY_RANGE_SAMPLES[1] * pb.fine


def _timings(pb: Problem) -> list[tuple[bool, int]]:
    """Every (u held, shift [fine steps]) of the searched range."""
    lo_s = int(math.ceil(DELAY_RANGE_SAMPLES[0] * pb.fine))
    hi_s = int(math.floor(DELAY_RANGE_SAMPLES[1] * pb.fine))
    return [(hold, s) for hold in (False, True) for s in range(lo_s, hi_s + 1)]


def _sse_at(pb: Problem, spec, nl: np.ndarray, extra: dict, tm: tuple[bool, float]) -> float:
    _set(pb, tm)
    return float(np.sum(pb.residual_ident(spec, nl, extra) ** 2))


def search_shift(sse_of, s0: float, lo: float, hi: float) -> float:
    """The shift [fine steps] of least ``sse_of(shift)`` within a fine step either side of s0 (and [lo, hi]),
    to SHIFT_XATOL; s0 where nothing there is lower."""
    r = minimize_scalar(sse_of, bounds=(max(lo, s0 - 1.0), min(hi, s0 + 1.0)), method="bounded",
                        options={"xatol": SHIFT_XATOL})
    return float(r.x) if r.fun < sse_of(s0) else s0


def refine_shift(pb: Problem, spec, nl: np.ndarray, extra: dict, tm: tuple[bool, float]) -> tuple[bool, float]:
    """The timing of least identification residual for the model (spec, nl, extra) held, its shift searched
    continuously within a fine step either side of ``tm``'s (and the range); ``pb``'s timing left at it."""
    hold = tm[0]
    best = (hold, search_shift(lambda s: _sse_at(pb, spec, nl, extra, (hold, float(s))), tm[1], *_range(pb)))
    _set(pb, best)
    return best


def joint_refine(fits: dict[float, Fit], sse, refit_at, lo: float, hi: float) -> float:
    """The shift [fine steps] of least ``sse`` over fits refitted at each shift: successive parabolic
    interpolation through the best fit and its neighbours in ``fits`` (shift -> fit, one convention; grown in
    place by ``refit_at(shift, start)``, started from the nearest fit), a golden step where the parabola
    leaves the bracket or its vertex repeats a fitted shift other than the best; JOINT_REFITS refits at most,
    to SHIFT_XATOL (the bracket, or the vertex at the best shift) or while the best SSE falls by SSE_RTOL."""
    for _ in range(JOINT_REFITS):
        e_best = min(sse(g) for g in fits.values())
        xs = sorted(fits)
        i = min(range(len(xs)), key=lambda j: sse(fits[xs[j]]))
        b = xs[i]
        a = xs[i - 1] if i > 0 else None
        c = xs[i + 1] if i + 1 < len(xs) else None
        if a is None or c is None:    # the best at an end of what was fitted: a step out, within the range
            x = b - 1.0 if a is None else b + 1.0
            if not lo <= x <= hi:
                break
        else:
            fa, fb, fc = sse(fits[a]), sse(fits[b]), sse(fits[c])
            num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
            den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
            x = b - 0.5 * num / den if den != 0 else math.nan
            if not a < x < c or min(abs(x - p) for p in xs) < SHIFT_XATOL:
                if max(c - b, b - a) < 2 * SHIFT_XATOL or abs(x - b) < SHIFT_XATOL:
                    # located: the bracket within the tolerance, or the parabola's vertex at the best shift (the
                    # golden steps that shrank the far side of the bracket from there gained nothing: blindC dev2
                    # rec00, 10 of the 16 refits, each worse than the best)
                    break
                x = b + 0.382 * (c - b) if c - b > b - a else b - 0.382 * (b - a)
        fits[x] = refit_at(x, fits[min(xs, key=lambda p: abs(p - x))])
        if 0.0 <= e_best - sse(fits[x]) < SSE_RTOL * e_best:
            break      # converged: the new best lowers the SSE by less than SSE_RTOL
    return min(fits, key=lambda p: sse(fits[p]))


def scan_timing(pb: Problem, spec, nl: np.ndarray, extra: dict, hold: bool | None = None) -> tuple[bool, float]:
    """The timing (u held, shift [whole fine steps, or the current one]) of least identification residual for
    the model (spec, nl, extra) held (its linear parameters re-solved), the low-pass as it is; ``hold``: that
    convention only; ``pb.hold``, ``pb.shift`` left at it. Between the fine steps: :func:`refine_shift`, from a
    model refitted at the best fine step (held at a biased model, the shift moves off the truth's)."""
    here = (pb.hold, pb.shift)       # the current timing is one of those scanned (a refined one is off the grid)
    sse = {tm: _sse_at(pb, spec, nl, extra, tm) for tm in [here] + _timings(pb) if hold is None or tm[0] == hold}
    best = min(sse, key=sse.get)
    _set(pb, best)
    return best


def fit_delay(pb: Problem, nominal: Fit) -> tuple[Fit, str]:
    """(the nominal fit at the best timing, with k_added + 1; why) and ``pb.hold``, ``pb.shift`` set to it.
    Quasi-static problems: (nominal unchanged, why not fitted), linear, shift 0."""
    entry = (pb.hold, pb.shift)      # the nominal's own timing (fit_nominal may fit a high mode held)
    _set(pb, (False, 0))
    if pb.quasi_static:
        return nominal, "quasi-static record: a delay cannot be told from the first mode's lag"
    timings = _timings(pb)
    look = nominal.nl.copy()
    nl_t, _, _ = pb.nominal_bounds()
    look[1:pb.k_nominal] = nl_t[1:]
    scan: dict[tuple[bool, int], tuple[float, np.ndarray]] = {}
    for tm in timings:
        _set(pb, tm)
        for mech in (nominal.nl, look):
            e = float(np.sum(pb.residual_ident((), mech, {}) ** 2))
            if tm not in scan or e < scan[tm][0]:
                scan[tm] = (e, mech)
    fits: dict[tuple[bool, int], Fit] = {entry: nominal}

    def refit(tm: tuple[bool, int]) -> None:
        if tm in fits or tm not in scan:
            return
        _set(pb, tm)
        fits[tm] = pb.fit((), scan[tm][1], nominal.lo, nominal.hi)

    sse = lambda tm: pb.sse_ident(fits[tm])   # noqa: E731
    for hold in (False, True):
        # per convention: refit the scan's best shift, then climb to the better neighbour while it gains
        tm = min((t for t in scan if t[0] == hold), key=lambda t: scan[t][0])
        refit(tm)
        while True:
            for nb in ((hold, tm[1] - 1), (hold, tm[1] + 1)):
                refit(nb)
            nxt = min((t for t in ((hold, tm[1] - 1), tm, (hold, tm[1] + 1)) if t in fits), key=sse)
            if nxt == tm:
                break
            tm = nxt
        # then between the fine steps, with the mechanics held (cheap: a start for the joint search)
        nxt = refine_shift(pb, (), fits[tm].nl, {}, tm)
        if nxt != tm:
            fits[nxt] = pb.fit((), fits[tm].nl, nominal.lo, nominal.hi)
    for hold in (False, True):
        # each convention's shift refitted jointly with the rest (the held search can rank them wrong:
        # blindC dev rec22, a held DAC 1/16 sample early, read as linear 0.45 samples late at 1.47x the floor)
        def refit_at(x: float, start: Fit) -> Fit:
            _set(pb, (hold, x))
            return pb.fit((), start.nl, nominal.lo, nominal.hi)
        own = {tm[1]: f for tm, f in fits.items() if tm[0] == hold}
        joint_refine(own, pb.sse_ident, refit_at, *_range(pb))
        fits.update({(hold, p): f for p, f in own.items()})
    best = min(fits, key=sse)
    _set(pb, best)
    f = dataclasses.replace(fits[best], k_added=fits[best].k_added + 1)   # fitted at its own timing
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    why = (f"u->x timing fitted: u {'held over each sample (a hold DAC)' if pb.hold else 'linear between samples'}, "
           f"delay ({DELAY_RANGE_SAMPLES[0]:g} to {DELAY_RANGE_SAMPLES[1]:g} samples): "
           f"{delay_s(pb) * 1e6:.4g} us = {pb.shift / pb.fine:.3g} samples")
    return f, why


def refit_delay(pb: Problem, nominal: Fit) -> tuple[Fit, str]:
    """(the nominal fit with its u->x timing refitted, its k unchanged; why, "" if unchanged): each DAC
    convention's shift scanned with the rest held, refitted there and searched jointly (:func:`joint_refine`),
    from ``nominal`` (a fit whose model changed since its timing was fitted: a record started mid-motion, its
    timing fitted on a residual the start's ringing dominated, 0.484 samples where 0.5 samples fitted the
    floor: 1.8x it); ``pb``'s timing left at the best."""
    if pb.quasi_static:
        return nominal, ""
    entry = (pb.hold, pb.shift)

    def refit_at(tm: tuple[bool, float], start: Fit) -> Fit:
        _set(pb, tm)
        return pb.fit((), start.nl, nominal.lo, nominal.hi, k_added=nominal.k_added)
    best = nominal
    for hold in (False, True):
        tm = scan_timing(pb, (), nominal.nl, {}, hold=hold)
        own = {entry[1]: nominal} if hold == entry[0] else {}
        for s in (tm[1] - 1, tm[1], tm[1] + 1):
            if s not in own and _range(pb)[0] <= s <= _range(pb)[1]:
                own[s] = refit_at((hold, s), nominal)
        joint_refine(own, pb.sse_ident, lambda x, start: refit_at((hold, x), start), *_range(pb))
        f = min(own.values(), key=pb.sse_ident)
        if pb.sse_ident(f) < pb.sse_ident(best):
            best = f
    pb.nuisance = best.nuisance
    if best is nominal:
        return nominal, ""
    return best, (f"u->x timing refitted with it: u {'held' if pb.hold else 'linear between samples'}, "
               f"{delay_s(pb) * 1e6:.4g} us = {pb.shift / pb.fine:.3g} samples: nominal residual "
               f"{nominal.rms_val * 1e9:.4g} -> {best.rms_val * 1e9:.4g} nm")
