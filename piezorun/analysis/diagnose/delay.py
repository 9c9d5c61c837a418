"""The record's u->x delay: a nuisance parameter of the nominal model (and so of every candidate), not
an effect.

A lab's u and x are logged with a timing the paper's model does not know: a zero-order-hold DAC holds
u[k] over [t_k, t_k + T) (half a sample later than the model's u linear between samples, reached at
t_k), an anti-aliasing filter before the ADC delays x by its group delay (1-12 samples on real DAQs).
The delay d [s] (x responds d later to the logged u; negative: earlier) shifts the actuator voltage on
the fine integration grid by whole fine steps (T / fine: a quarter sample by default, exact, the
resolution of d), within DELAY_RANGE_SAMPLES. It is counted as one parameter in k of the BIC.

Fit: a scan of every shift with the mechanics at the shift-0 optimum and at the first look's (the
shift-0 fit may have bent the mechanics to mimic the delay), the best few refitted (variable
projection over a, f1, zeta at that shift), then the winner's neighbours refitted; the lowest
identification SSE wins. Quasi-static records are not scanned: there a delay is the first mode's
low-frequency lag (one parameter), which the quasi-static model already fits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .decision import bic
from .problem import Fit, Problem

# CALIBRATION: the searched delay [samples]: a sample early (timestamps of x taken at the end of
# a conversion) to 3 samples late (a hold DAC's half sample plus an anti-aliasing filter's group delay)
DELAY_RANGE_SAMPLES = (-1.0, 3.0)
REFIT = 3     # shifts of the scan refitted (beside shift 0, the nominal fit itself)


def delay_s(pb: Problem) -> float:
    """The problem's current u->x delay [s]."""
    return pb.shift * pb.T / pb.fine


def fit_delay(pb: Problem, nominal: Fit) -> tuple[Fit, str]:
    """(the nominal fit at the best delay, with k_added + 1; why) and ``pb.shift`` set to it.
    Quasi-static problems: (nominal unchanged, why not fitted), shift 0."""
    pb.shift = 0
    if pb.quasi_static:
        return nominal, "quasi-static record: a delay cannot be told from the first mode's lag"
    lo_s = int(math.ceil(DELAY_RANGE_SAMPLES[0] * pb.fine))
    hi_s = int(math.floor(DELAY_RANGE_SAMPLES[1] * pb.fine))
    shifts = list(range(lo_s, hi_s + 1))
    look = nominal.nl.copy()
    nl_t, _, _ = pb.nominal_bounds()
    look[1:pb.k_nominal] = nl_t[1:]
    scan: dict[int, tuple[float, np.ndarray]] = {}
    for s in shifts:
        pb.shift = s
        for mech in (nominal.nl, look):
            e = float(np.sum(pb.residual_ident((), mech, {}) ** 2))
            if s not in scan or e < scan[s][0]:
                scan[s] = (e, mech)
    fits: dict[int, Fit] = {0: nominal}

    def refit(s: int) -> None:
        if s in fits or s not in scan:
            return
        pb.shift = s
        fits[s] = pb.fit((), scan[s][1], nominal.lo, nominal.hi)

    for s in sorted(scan, key=lambda s: scan[s][0])[:REFIT]:
        refit(s)
    best = min(fits, key=lambda s: pb.sse_ident(fits[s]))
    for s in (best - 1, best + 1):
        refit(s)
    best = min(fits, key=lambda s: pb.sse_ident(fits[s]))
    pb.shift = best
    f = dataclasses.replace(fits[best], k_added=fits[best].k_added + 1)   # fitted at its own shift
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    why = (f"u->x delay fitted on a {pb.T / pb.fine * 1e6:.4g} us grid ({DELAY_RANGE_SAMPLES[0]:g} to "
           f"{DELAY_RANGE_SAMPLES[1]:g} samples): {delay_s(pb) * 1e6:.4g} us = {best / pb.fine:g} samples")
    return f, why
