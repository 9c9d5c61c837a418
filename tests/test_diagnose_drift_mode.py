"""The drift basis's end knot over a validation block (issue 22, helper drift2: drift with a second mode
answered drift alone on a blind set).

The drift's hats are a block apart and the end hat spans the last block alone; when that block is a
validation one its value had no identification sample. The helper's second finding (the second mode
fitted with a drift parent's hysteresis rate a held; a searched, its test and a 14x slower real mirror
record) is not on main: see the session note.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from piezorun.analysis.measured import MeasuredRun


def test_every_drift_column_is_seen_by_the_identification_blocks():
    """The drift's hats are a block apart; the end hat spans the last block alone. When that block is a
    validation one, main fitted its value free (no identification sample: 789 nm on a 3 s drift record,
    123 nm of validation residual, answered unexplained); it is now tied to the slope before it, so every
    drift column holds identification samples (the tied one 1/8 of its weight, closed form of the hats)."""
    from piezorun.analysis.diagnose import Problem, by_name
    from piezorun.analysis.frequency_response import first_look

    fs = 5000.0
    for seconds in np.arange(2.0, 3.0, 0.05):       # a length whose last block is a validation one
        t = np.arange(int(seconds * fs)) / fs
        u = 30 + 20 * np.sin(2 * np.pi * 20.0 * t)
        x = 2e-8 * u
        run = MeasuredRun(Path("end_block.csv"), t, u, x, None, sample_time=1 / fs)
        pb = Problem([run], look=first_look(u, x, fs), quasi_static=True)
        if ((len(t) - 1) // pb.blocks[0]) % 2 == 1:
            break
    assert not pb.ident[-1]
    B, _ = by_name("drift").sparse(pb)
    B2 = B.multiply(B)
    share = np.asarray(B2[pb.ident].sum(axis=0)).ravel() / np.asarray(B2.sum(axis=0)).ravel()
    assert share.min() > 0.05, share


def test_the_drifts_leftover_is_the_random_walks_brownian_bridge_between_its_knots():
    """A random walk between knots on it departs from the straight line through them by a Brownian
    bridge (mean square sigma^2 dt / 6); the estimate from the knots' second differences matches the
    interpolation's actual RMS (400 knots: ~5 % sampling error); a quadratic thermal drift leaves 0."""
    from piezorun.effects.drift import FIT, Drift

    rng = np.random.default_rng(3)
    knots, per = 400, 200                       # fine points per knot interval
    walk = np.r_[0.0, np.cumsum(rng.standard_normal(knots * per))] * 1e-10
    t = np.arange(len(walk)) / per
    kt = np.arange(1, knots + 1)
    kv = walk[kt * per]
    actual = np.sqrt(np.mean((walk - np.interp(t, np.r_[0, kt], np.r_[0.0, kv])) ** 2))
    est, what = FIT.leftover(Drift(knot_times=list(kt * 1.0), knot_values=list(kv)))
    assert est == pytest.approx(actual, rel=0.1) and "random walk" in what
    assert est == pytest.approx(1e-10 * np.sqrt(per / 6), rel=0.1)     # sigma^2 dt / 6, dt = per steps
    quad = 3e-8 * (kt / knots) ** 2
    assert FIT.leftover(Drift(knot_times=list(kt * 1.0), knot_values=list(quad)))[0] < 1e-15
