"""Fit bases of the diagnosis: the columns an augmented model adds to the paper's model [-].

Used only by the fit (analysis/model.py, analysis/diagnose.py); the truth plant runs its effects in
the chain (plant/effects.py, daq/chain.py).
"""

from __future__ import annotations

import math

import numpy as np

from ..lti import positions, state_space
from ..plant.hysteresis import qh_path_rate


def mode(x_in: np.ndarray, h: float, f_hz: float, zeta: float, every: int = 1) -> np.ndarray:
    """Unit-DC-gain second-order mode w^2/(s^2 + 2 zeta w s + w^2) applied to a grid signal (FOH, exact),
    starting at rest on its first value; every ``every``-th grid point. x_in may hold several columns."""
    w = 2 * math.pi * f_hz
    A, B = state_space(w * w, 2 * zeta * w, w * w)
    X = np.asarray(x_in, dtype=float)
    cols = X if X.ndim == 2 else X[:, None]
    out = positions(A, B, h, cols, np.array([cols[0], np.zeros(cols.shape[1])]), every)
    return out if X.ndim == 2 else out[:, 0]


def drift_basis(t: np.ndarray, knots: int):
    """Piecewise-linear drift: hat functions on ``knots`` + 1 equally spaced knots, the first dropped
    (the constant is the sensor bias, fitted separately) [-]; a sparse (n, knots) CSR matrix
    (each point lies on two hats)."""
    from scipy import sparse

    s = (t - t[0]) / max(t[-1] - t[0], 1e-12) * knots
    # hat j is 1 - |s - j| on [j - 1, j + 1]: point i has 1 - frac on hat idx, frac on hat idx + 1
    idx = np.minimum(np.floor(s).astype(int), knots - 1)
    frac = s - idx
    rows = np.arange(len(t))
    left = idx >= 1
    r = np.r_[rows[left], rows]
    c = np.r_[idx[left] - 1, idx]
    v = np.r_[1.0 - frac[left], frac]
    return sparse.csr_matrix((v, (r, c)), shape=(len(t), knots))


def periodic_basis(t: np.ndarray, f0: float, harmonics: int) -> np.ndarray:
    """sin/cos of k f0 for k = 1..harmonics [-]."""
    cols = []
    for k in range(1, harmonics + 1):
        cols += [np.sin(2 * np.pi * k * f0 * t), np.cos(2 * np.pi * k * f0 * t)]
    return np.stack(cols, axis=1)


def rate_charge_columns(uf: np.ndarray, h: float, width: float, a: float) -> np.ndarray:
    """Fine-grid charge columns [u_act, h1, h0] of rate-dependent hysteresis (plant/effects.py): h1 the
    q_h path of (15) with b = 1 widened by (1 + width |du/dt|) [width s/V] on each interval of the
    grid of step h [s], q_h0 = 0; h0 = exp(-a sum|du|) the decay of q_h0 (the rate term leaves it)."""
    uf = np.ascontiguousarray(uf, dtype=float)
    out = np.empty((len(uf), 3))
    out[:, 0] = uf
    out[:, 1] = qh_path_rate(uf, 0.0, a, 1.0, width, h)
    np.exp(-a * np.cumsum(np.abs(np.diff(uf, prepend=uf[0]))), out=out[:, 2])
    return out


def creep_bank(T: float, durations, *, per_decade: int = 1, decades: tuple[int, int] = (-3, 3),
               min_samples: float = 3.0) -> list[float]:
    """Time constants [s] of the diagnosis's fixed creep bank: log-spaced, ``per_decade`` per decade
    from 10^decades[0] to 10^decades[1] s (1 ms .. 1000 s), restricted to those a record of sample
    period T [s] resolves: at least ``min_samples`` samples and at most the longest record's
    duration [s]. Fixed, so no two elements can collapse onto one value."""
    n = (decades[1] - decades[0]) * per_decade + 1
    taus = np.logspace(decades[0], decades[1], n)
    longest = max(durations)
    return [float(t) for t in taus if min_samples * T <= t <= longest]
