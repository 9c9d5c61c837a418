"""Identification / validation split that cannot lock to the drive.

The record is cut into blocks that alternate between identification and validation. Blocks as long
as half a drive period (or any simple fraction of it) would give the two sets disjoint phase ranges
of the loop, so the fit would never see half of it. The block length is chosen among lengths
between ``min_block`` and ``max_block`` so that, for every drive period found in the data, the
phase histograms of the two sets agree best (the worst bin's relative difference is minimised).
"""

from __future__ import annotations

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
