"""The record's nuisances refitted with a candidate that acts where they do (issue 22).

The u->x timing (delay.py) and x's anti-aliasing low-pass (antialias.py) are fitted once, on the
nominal model, and held for every candidate. On a record with a second mode or a slow amplifier that
nominal is biased, and so are they: the low-pass takes part of the mode's high-band gain and a
staircase DAC reads as u linear between samples half a sample late (own record: a 1800 Hz mode at
5 kHz behind a hold DAC, no low-pass; the mode left 29 nm on a 0.5 nm floor at the nominal's timing
and low-pass, 0.5 nm at the true timing). A candidate whose columns shape the response near 0.45 fs
(EffectFit.refits_nuisances) is therefore fitted with them refitted: without the low-pass, at the
timing of least residual and with the low-pass rescanned; the one of lowest validation BIC is kept
(the low-pass counts 2 parameters, the timing 1 either way).
"""
from __future__ import annotations

import numpy as np

from .antialias import AA_K, scan_antialias
from .delay import refine_shift, search_shift, scan_timing
from .problem import Fit, Problem


def refit_nuisances(pb: Problem, parent: Fit, f: Fit, max_nfev: int, fresh: Fit | None = None) -> Fit:
    """The candidate ``f`` (``parent`` plus an effect, fitted at the parent's nuisances) with its own: the
    best in validation BIC of f, f refitted without the low-pass (k_added - AA_K; a parent with one),
    the better of those refitted at each DAC convention's shift of least residual and then between the fine
    steps (an effect whose drive path carries its own timing: that timing's shift between the fine steps),
    and the best of all refitted with the low-pass rescanned
    (a parent with one); ``fresh``: the effect fitted from its own guess without the parent's delay and
    low-pass (selection), the start of the timing scan where it fits better than f; ``pb``'s nuisances left
    at the winner's. Quasi-static records have neither
    nuisance (f unchanged)."""
    if pb.quasi_static:
        return f
    opts = dict(extra=f.extra, max_nfev=max_nfev, own_from=len(parent.nl))
    hold, shift, aa = parent.nuisance
    tried = {parent.nuisance: f}

    def refit(nu: tuple, start: Fit, k_added: int) -> Fit:
        if nu not in tried:
            pb.nuisance = nu
            tried[nu] = pb.fit(f.spec, start.nl, f.lo, f.hi, k_added=k_added, **dict(opts, extra=start.extra))
        return tried[nu]

    base = f
    if aa:
        base = min((f, refit((hold, shift, None), f, f.k_added - AA_K)), key=pb.sse_ident)
    if fresh is not None:
        # the effect fitted from its own guess without the parent's delay and low-pass: the timing scan
        # below refits from it where it is the better start
        if pb.sse_ident(fresh) < pb.sse_ident(base):
            base = fresh
    # an effect whose drive path carries its own timing (the amplifier's delay and hold) has none to refit;
    # its own shift is refined between the fine steps (the rest held), and refitted there
    own_timing = next((k for k, x in f.extra.items() if isinstance(x, dict) and "shift" in x), None)
    if own_timing is not None:
        # from the better start (f or the fresh fit), at its nuisances
        pb.nuisance = base.nuisance
        at = lambda s: dict(base.extra, **{own_timing: dict(base.extra[own_timing], shift=float(s))})  # noqa: E731
        s0 = float(base.extra[own_timing]["shift"])
        s1 = search_shift(lambda s: float(np.sum(pb.residual_ident(f.spec, base.nl, at(s)) ** 2)), s0, -np.inf, np.inf)
        if s1 != s0:
            g = pb.fit(f.spec, base.nl, f.lo, f.hi, k_added=base.k_added, **dict(opts, extra=at(s1)))
            if pb.sse_ident(g) < pb.sse_ident(base):
                g.notes.append(f"its drive path's delay refined between the fine steps: {s0 / pb.fine:.3g} -> "
                               f"{s1 / pb.fine:.3g} samples beyond its whole ones, validation BIC {base.bic - g.bic:.1f} better")
                tried[("own shift", s1)] = g
    for conv in () if own_timing is not None else (False, True):
        # per DAC convention: a fit biased by the parent's timing ranks the other convention's shifts lower
        pb.nuisance = base.nuisance
        tm = scan_timing(pb, f.spec, base.nl, base.extra, hold=conv)
        base = min((base, refit((*tm, base.nuisance[2]), base, base.k_added)), key=pb.sse_ident)
    if own_timing is None:
        # between the fine steps, from the fit at the best of them (its mechanics no longer the parent's)
        pb.nuisance = base.nuisance
        tm = refine_shift(pb, f.spec, base.nl, base.extra, base.nuisance[:2])
        base = min((base, refit((*tm, base.nuisance[2]), base, base.k_added)), key=pb.sse_ident)
    if aa:
        pb.nuisance = (*base.nuisance[:2], aa)
        refit((*base.nuisance[:2], scan_antialias(pb, f.spec, base.nl, base.extra)), base, f.k_added)
    best = min(tried.values(), key=lambda g: g.bic)
    if best is not f:
        best.notes[:0] = list(f.notes)
        best.notes.append(f"the record's nuisances refitted with it: {_describe(best.nuisance, pb.fine)} (the parent's: "
                          f"{_describe(parent.nuisance, pb.fine)}), validation BIC {f.bic - best.bic:.1f} better")
    pb.nuisance = best.nuisance
    return best


def _describe(nu: tuple, fine: int) -> str:
    hold, shift, aa = nu
    lp = f"low-pass at {aa[0]:.3g} fs, {aa[1]} samples" if aa else "no low-pass"
    return f"u {'held' if hold else 'linear between samples'}, delay {shift / fine:.3g} samples, {lp}"
