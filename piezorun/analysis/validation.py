"""Identification / validation split that cannot lock to the drive.

The record is cut into blocks that alternate between identification and validation. Blocks as long
as half a drive period (or any simple fraction of it) would give the two sets disjoint phase ranges
of the loop, so the fit would never see half of it. The block length is chosen among lengths
between ``min_block`` and ``max_block`` so that, for every drive period found in the data, the
phase histograms of the two sets agree best (the worst bin's relative difference is minimised).
"""

from __future__ import annotations

import math

import numpy as np

PHASE_BINS = 20
GOOD_ENOUGH = 0.04   # worst-bin relative difference at which the longest block is taken


def phase_histograms(t: np.ndarray, mask: np.ndarray, period: float, bins: int = PHASE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """Normalised histograms (sum 1) of the drive phase t mod period of the samples in and out of mask."""
    ph = np.floor(np.mod(t - t[0], period) / period * bins).astype(int) % bins
    a = np.bincount(ph[mask], minlength=bins).astype(float)
    b = np.bincount(ph[~mask], minlength=bins).astype(float)
    return a / max(a.sum(), 1.0), b / max(b.sum(), 1.0)


def phase_mismatch(t: np.ndarray, mask: np.ndarray, periods: list[float], bins: int = PHASE_BINS) -> float:
    """Worst relative difference between the two sets' phase histograms over bins and periods [-]."""
    worst = 0.0
    for p in periods:
        a, b = phase_histograms(t, mask, p, bins)
        m = 0.5 * (a + b)
        worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(m, 1e-300))))
    return worst


def blocks(n: int, length: int) -> np.ndarray:
    """Identification mask of alternating blocks of ``length`` samples (even blocks: identification)."""
    return (np.arange(n) // max(int(length), 1)) % 2 == 0


def choose_block(t: np.ndarray, periods: list[float], *, min_block: int, max_block: int,
                 candidates: int = 160) -> int:
    """Block length [samples] in [min_block, max_block] whose split covers every phase of every
    period alike in both sets (``max_block`` if no period is given)."""
    n = len(t)
    max_block = max(min(max_block, n // 4), min_block)
    if not periods or max_block <= min_block:
        return max_block
    # the longest length that is good enough (fewer boundaries; the drift's knots are a block
    # apart), else the best
    grid = np.unique(np.geomspace(min_block, max_block, candidates).astype(int))[::-1]
    phases = [np.floor(np.mod(t - t[0], p) / p * PHASE_BINS).astype(int) % PHASE_BINS for p in periods]
    idx = np.arange(n)
    best, best_m = int(grid[0]), np.inf
    for L in grid:
        mask = (idx // int(L)) % 2 == 0
        mm = 0.0
        for ph in phases:
            a = np.bincount(ph, weights=mask, minlength=PHASE_BINS)
            b = np.bincount(ph, minlength=PHASE_BINS) - a
            a, b = a / max(a.sum(), 1.0), b / max(b.sum(), 1.0)
            mm = max(mm, float(np.max(np.abs(a - b) / np.maximum(0.5 * (a + b), 1e-300))))
        if mm <= GOOD_ENOUGH:
            return int(L)
        if mm < best_m:
            best, best_m = int(L), mm
    return best


SETTLE_MAX_SHARE = 0.1   # a start-up transient lies within this share of the record
SETTLE_FACTOR = 2.0      # ... and exceeds this many times the median level above the excited band
SETTLE_SPAN = 1 << 20    # samples looked at (long records: the start and what follows it, bounded memory)


def settle_samples(x: np.ndarray, fs: float, band_top_hz: float) -> tuple[int, str]:
    """(samples at the start to leave out of both sets, why): the start-up transient.

    A record that starts with a ramp from rest or mid-motion rings the stage's modes, which a model
    started at rest with the drive (or the quasi-static model, which has no mode) does not contain.
    That ringing lives above the band the drive excites: x high-passed at twice the excited band's top
    ``band_top_hz`` [Hz], its RMS in windows of two periods of that cut-off. The transient is the
    initial stretch (within SETTLE_MAX_SHARE of the record) whose windows exceed both SETTLE_FACTOR x
    the record's median level and the largest window of the rest of the record (stationary content
    such as the ringing at every corner of a triangle drive is not a start-up transient). Long records:
    the first SETTLE_SPAN samples stand for the record."""
    from scipy import signal

    x = np.asarray(x[:SETTLE_SPAN], dtype=np.float64)
    n = len(x)
    f_c = 2.0 * band_top_hz
    if not (math.isfinite(f_c) and 0 < f_c < 0.4 * fs):
        return 0, "no band above the drive's in which a start-up transient would show"
    w = max(16, int(math.ceil(2.0 * fs / f_c)))
    n_win = n // w
    head = int(SETTLE_MAX_SHARE * n) // w
    if head < 1 or n_win - head < 4:
        return 0, "record too short to tell a start-up transient from the rest"
    sos = signal.butter(4, f_c, "highpass", fs=fs, output="sos")
    # an odd extension continues x's value and slope; ten windows of it let the filter's own start
    # transient (the response to the drive's slope, ~slope / (2 pi f_c)) die out before the record
    h = signal.sosfiltfilt(sos, x - float(x[0]), padtype="odd",
                           padlen=min(n - 1, 10 * w))
    env = np.sqrt(np.mean(h[:n_win * w].reshape(n_win, w) ** 2, axis=1))
    thr = max(SETTLE_FACTOR * float(np.median(env)), float(env[head:].max()))
    above = np.nonzero(env[:head] > thr)[0]
    if not len(above):
        return 0, f"no start-up transient (x above {f_c:.4g} Hz is stationary from the first sample)"
    s = int(above[-1] + 1) * w
    return s, (f"start-up transient: x above {f_c:.4g} Hz exceeds the rest of the record ({thr * 1e9:.3g} nm per "
               f"{w}-sample window) for the first {s / fs:.4g} s, left out of identification and validation")
