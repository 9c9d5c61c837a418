"""The record's u->x timing: a nuisance parameter of the nominal model (and so of every candidate:
held, or refitted with one that acts where it does, nuisance.py), not an effect.

A lab's u and x are logged with a timing the paper's model does not know: a zero-order-hold DAC holds
u[k] over [t_k, t_k + T) (a staircase, half a sample later than the model's u linear between samples,
reached at t_k, and with another spectrum: sinc(f T) against sinc^2(f T), 6 % apart at 0.2 fs), x's
timestamp may be a conversion early or late. The timing is (u held or linear between samples, a delay d [s]:
x responds d later to the logged u; negative: earlier); d shifts the actuator voltage on the fine
integration grid by whole fine steps (T / fine: a quarter sample by default, exact, the resolution of d),
within DELAY_RANGE_SAMPLES. It is counted as one parameter in k of the BIC.

The range is the sampling conventions' ambiguity, not more: a delay beyond a sample is the stage's (an
amplifier's or converter's latency: the library's actuator effect, whose whole-sample delay and
bandwidth are fitted on top of this timing), so it is named, not absorbed.

Fit: a scan of every (hold, shift) with the mechanics at the linear shift-0 optimum and at the first
look's (the shift-0 fit may have bent the mechanics to mimic the delay); per convention, the scan's best
shift refitted (variable projection over a, f1, zeta), then its neighbours, moving to the better one while
it gains (the fixed-mechanics scan only starts the search: it can rank a bent fit's shift first); the
lowest identification SSE wins. Quasi-static records are not scanned: there a delay is the first mode's
low-frequency lag (one parameter), which the quasi-static model already fits.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .decision import bic
from .problem import Fit, Problem

# CALIBRATION: the searched delay [samples]: a sample early to a sample late (x's timestamp at the
# start or the end of a conversion; the DAC's convention); beyond is the stage's latency (the actuator effect)
DELAY_RANGE_SAMPLES = (-1.0, 1.0)


def delay_s(pb: Problem) -> float:
    """The problem's current u->x delay [s]."""
    return pb.shift * pb.T / pb.fine


def _set(pb: Problem, timing: tuple[bool, int]) -> None:
    pb.hold, pb.shift = timing


def _timings(pb: Problem) -> list[tuple[bool, int]]:
    """Every (u held, shift [fine steps]) of the searched range."""
    lo_s = int(math.ceil(DELAY_RANGE_SAMPLES[0] * pb.fine))
    hi_s = int(math.floor(DELAY_RANGE_SAMPLES[1] * pb.fine))
    return [(hold, s) for hold in (False, True) for s in range(lo_s, hi_s + 1)]


def scan_timing(pb: Problem, spec, nl: np.ndarray, extra: dict, hold: bool | None = None) -> tuple[bool, int]:
    """The timing (u held, shift) of least identification residual for the model (spec, nl, extra) held
    (its linear parameters re-solved), the low-pass as it is; ``hold``: that convention only;
    ``pb.hold``, ``pb.shift`` left at it."""
    sse = {}
    for tm in _timings(pb):
        if hold is not None and tm[0] != hold:
            continue
        _set(pb, tm)
        sse[tm] = float(np.sum(pb.residual_ident(spec, nl, extra) ** 2))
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
    best = min(fits, key=sse)
    _set(pb, best)
    f = dataclasses.replace(fits[best], k_added=fits[best].k_added + 1)   # fitted at its own timing
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    why = (f"u->x timing fitted: u {'held over each sample (a hold DAC)' if pb.hold else 'linear between samples'}, "
           f"delay on a {pb.T / pb.fine * 1e6:.4g} us grid ({DELAY_RANGE_SAMPLES[0]:g} to "
           f"{DELAY_RANGE_SAMPLES[1]:g} samples): {delay_s(pb) * 1e6:.4g} us = {pb.shift / pb.fine:g} samples")
    return f, why
