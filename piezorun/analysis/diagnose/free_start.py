"""The first mode's initial state: a nuisance of the nominal model (and so of every candidate), not
an effect.

A record cut from a running experiment starts mid-motion: the first mode (6) rings from a state the
model, started on the static equilibrium of its first input, does not have. Where that ringing is not
told from the drive's own (a triangle's corners ring as much, so validation.settle_samples leaves
nothing out), the nominal fit bends the hysteresis into it: an independent generator's clean unit,
started 0.22 s into a 54.5 Hz triangle, fitted 12x its noise with the hysteresis rate 9x the truth's,
and creep + drift were named. Two linear columns per record used whole, the first mode's free response
from a unit displacement and a unit velocity (Problem.free_response), make the start exact. They are
kept only when they gain BIC_MIN_GAIN in validation BIC (two parameters per record), as the
anti-aliasing low-pass is: a record that starts at rest has none, and an effect's own columns that
start at rest (a coupling path's) are not made collinear with them for nothing.
"""
from __future__ import annotations

import dataclasses

from .decision import BIC_MIN_GAIN, bic
from .problem import Fit, Problem

FREE_K = 2   # parameters per record: the initial displacement and velocity


def fit_free_start(pb: Problem, nominal: Fit) -> tuple[Fit, str]:
    """(the nominal fit with the first mode's free response, k_added + 2 per record, if it gains; why)
    and ``pb.free`` set accordingly."""
    pb.free = False
    records = sum(1 for rec in range(len(pb.runs)) if pb.subsets[rec] is None)
    if pb.quasi_static or not records:
        return nominal, ""
    pb.free = True
    f = pb.fit((), nominal.nl, nominal.lo, nominal.hi)
    f = dataclasses.replace(f, k_added=nominal.k_added + FREE_K * records)
    f.bic = bic(f.rss_val, f.n_val, f.k_added)
    f.rss_fit, f.n_fit = f.rss_val, f.n_val
    gain = nominal.bic - f.bic
    if gain < BIC_MIN_GAIN:
        pb.free = False
        return nominal, f"started on the static equilibrium (the first mode's free response gains {gain:.1f} in validation BIC, < {BIC_MIN_GAIN:g})"
    return f, (f"the first mode's free response from the record's initial state fitted (it starts mid-motion): "
               f"nominal residual {nominal.rms_val * 1e9:.4g} -> {f.rms_val * 1e9:.4g} nm, validation BIC gain {gain:.1f}")
