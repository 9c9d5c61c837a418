"""Sensor drift and a second mode in one record (issue 22, blind set: answered drift alone).

The record is the tests' own generator (not the package's plant): the paper's stage, q of (15)-(16)
with Table 3's parameters (uC), the first mode (6) with Table 1's, a second lightly damped mode on the
same charge, a ramp plus a random walk added to x, white noise; the paper's mixed drive (a triangle and
a small multisine), u linear between samples, integrated on a grid 4x finer (FOH, exact).
On main the drift was named and the mode was not: the drift parent's hysteresis rate a of (15) had
bent to take part of the mode's signature (1.7x the true value), and the mode, fitted with a held
there, ended at the wrong frequency and removed none of the excess left.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import signal

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import MeasuredRun
from tests.synthetic_stages import duhem_charge

B0BAR, A0BAR, A1 = 6.24e6, 1.17e8, 491.0                      # Table 1 [m/(s^2 C)], [1/s^2], [1/s]
ALPHA, BETA, GAMMA = 3.96e-2, 4.32e-1 * 1e-6, 2.06e-2 * 1e-6    # Table 3, charge in C
A_H, B_H, C_H = ALPHA, (GAMMA - ALPHA * BETA) / ALPHA, GAMMA / ALPHA   # (16)


def _lti(num, den, q: np.ndarray, h: float) -> np.ndarray:
    """num/den applied to q on steps of h [s] (FOH, exact for q linear between points), at rest on q[0]."""
    b, a, _ = signal.cont2discrete((num, den), h, method="foh")
    b, a = np.ravel(b), np.ravel(a)
    zi = signal.lfiltic(b, a, y=np.full(len(a) - 1, q[0] * b.sum() / a.sum()), x=np.full(len(b) - 1, q[0]))
    return signal.lfilter(b, a, q, zi=zi)[0]


def drift_mode_record(*, fs: float, seconds: float, f2: float, zeta2: float, gain2: float, ramp: float,
                      walk: float, noise: float = 0.7e-9, seed: int = 0, fine: int = 4) -> MeasuredRun:
    """t [s], u [V], x [m]: the stage above with a second mode at f2 [Hz] (gain2 of the first mode's
    static gain), a drift ramp to ``ramp`` [m] plus a walk of ``walk`` [m] RMS at the end, noise [m]."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    tri = 2 * np.abs(2 * ((t * 5.0) % 1.0) - 1) - 1                  # 5 Hz triangle
    ks = np.arange(1, int(2500.0 / 2.0) + 1)                         # multisine on a 2 Hz grid to 2.5 kHz
    ms = np.sin(2 * np.pi * 2.0 * ks[None, :] * t[:, None] + rng.uniform(0, 2 * np.pi, len(ks))).sum(1)
    u = 30.0 + 15.0 * tri + 2.0 * ms / np.abs(ms).max()
    h = 1.0 / (fs * fine)
    q = duhem_charge(np.interp(np.arange((n - 1) * fine + 1) * h, t, u), A_H, B_H, C_H)
    w2 = 2 * math.pi * f2
    x = _lti([B0BAR], [1, A1, A0BAR], q, h) + gain2 * B0BAR / A0BAR * _lti([w2 * w2], [1, 2 * zeta2 * w2, w2 * w2], q, h)
    walk_x = np.cumsum(rng.standard_normal(n)) * walk / math.sqrt(n)
    x = x[::fine] + ramp * t / t[-1] + walk_x - walk_x[0] + noise * rng.standard_normal(n) + 0.3e-6

    return MeasuredRun(Path("drift_mode.csv"), t, u, x, None, sample_time=1 / fs)


def test_drift_and_a_second_mode_are_both_named():
    """A 3 s record at 10 kHz: a mode at 3.68 kHz (above the multisine's 2.5 kHz, 16 % of the first
    mode's gain), a 12.6 nm ramp and a 24 nm walk. Main: drift alone (the mode on the drift parent at
    2.7 kHz, 19.5 % of the excess left)."""
    f2 = 3680.0
    res = diagnose(drift_mode_record(fs=10000.0, seconds=3.0, f2=f2, zeta2=0.009, gain2=0.16, ramp=12.6e-9,
                                     walk=24e-9, seed=100))
    names = [e.effect for e in res.effects]
    assert "drift" in names and "second_resonance" in names, res.verdict
    mode = next(e for e in res.effects if e.effect == "second_resonance")
    assert abs(mode.params.resonance_hz / f2 - 1) < 0.02, mode.params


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
