"""The nominal fit restarted from the hysteresis rate's scale, at the record's nuisances (neither an
effect nor a nuisance: a second start of the nominal model)."""
from __future__ import annotations

import dataclasses
import math

from .decision import bic
from .problem import Fit, Problem


def restart_rate(pb: Problem, nominal: Fit) -> tuple[Fit, str]:
    """(the nominal fit refitted from the hysteresis rate's scale 1.5 / ptp(u) at its own timing, low-pass
    and start, if that fits the identification rows better; why). The rate's start is chosen before the
    timing is (on a coarse grid with the first look's mechanics, problem._start_rate): a latency beyond
    the timing's range read there as a sharp loop's turn, and every later fit started from it (blindC dev2
    rec05: a = 2.58 /V against 0.054 /V, 7.89 nm against 6.88 nm from the scale; creep then named for
    what the refit removes). Not tried when the rate is within a factor e of the scale."""
    if math.isnan(pb.a_scale) or abs(nominal.nl[0] - math.log(pb.a_scale)) < 1.0:
        return nominal, ""
    nl = nominal.nl.copy()
    nl[0] = math.log(pb.a_scale)
    f = pb.fit((), nl, nominal.lo, nominal.hi)
    if not pb.sse_ident(f) < pb.sse_ident(nominal):
        return nominal, ""
    f = dataclasses.replace(f, k_added=nominal.k_added)
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    return f, (f"hysteresis rate refitted from its scale 1.5 / ptp(u): a {math.exp(nominal.nl[0]):.3g} -> "
               f"{math.exp(f.nl[0]):.3g} /V, nominal residual {nominal.rms_val * 1e9:.4g} -> {f.rms_val * 1e9:.4g} nm")
