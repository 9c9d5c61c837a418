"""Physical effects beyond the paper's model, one implementation shared by the simulator and diagnosis.

Each effect is a pure function of arrays on a uniform grid:

- ``creep``: a sum of first-order creep elements on the drive, x_c = sum_i k_i LP_tau_i(u) [m]
- ``second_resonance``: a second, lightly damped mode driven by the same charge,
  x_2 = k2 w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) q~   [m per unit of q~]
- ``actuator_dynamics``: the amplifier's first-order bandwidth with the capacitive load and a loop
  delay of whole samples between the commanded and the actuator voltage
- ``drift``: slow sensor / thermal drift, not caused by the input [m]
- ``periodic_disturbance``: mains pickup, harmonics of f0 [m]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .mechanics import positions, state_space

EFFECTS = ("creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance")


@njit(cache=True)
def lowpass(u: np.ndarray, h: float, tau: float) -> np.ndarray:
    """First-order low-pass 1/(1 + s tau) of a signal linear between grid points (exact)."""
    out = np.empty(u.shape[0])
    y = u[0]
    out[0] = y
    e = math.exp(-h / tau)
    # exact response to a ramp between grid points
    g1 = 1.0 - tau / h * (1.0 - e)
    for k in range(1, u.shape[0]):
        y = e * y + (1.0 - e) * u[k - 1] + g1 * (u[k] - u[k - 1])
        out[k] = y
    return out


def creep(u: np.ndarray, h: float, gains, taus) -> np.ndarray:
    """Creep displacement sum_i k_i LP_tau_i(u) [m] for u [V] on step h [s]; gains [m/V], taus [s]."""
    out = np.zeros(len(u))
    for k, tau in zip(gains, taus):
        out += k * lowpass(np.asarray(u, dtype=float), h, tau)
    return out


def mode(x_in: np.ndarray, h: float, f_hz: float, zeta: float, every: int = 1) -> np.ndarray:
    """Unit-DC-gain second-order mode w^2/(s^2 + 2 zeta w s + w^2) applied to a grid signal (FOH, exact),
    starting at rest on its first value; every ``every``-th grid point. x_in may hold several columns."""
    w = 2 * math.pi * f_hz
    A, B = state_space(w * w, 2 * zeta * w, w * w)
    X = np.asarray(x_in, dtype=float)
    cols = X if X.ndim == 2 else X[:, None]
    out = positions(A, B, h, cols, np.array([cols[0], np.zeros(cols.shape[1])]), every)
    return out if X.ndim == 2 else out[:, 0]


def second_resonance(q: np.ndarray, h: float, f_hz: float, zeta: float, gain: float) -> np.ndarray:
    """Displacement of a second mode driven by q [m]: gain * mode(q)."""
    return gain * mode(q, h, f_hz, zeta)


def delay_samples(u: np.ndarray, samples: int) -> np.ndarray:
    """u delayed by whole samples, holding the first value."""
    if samples <= 0:
        return np.asarray(u, dtype=float)
    return np.concatenate([np.full(samples, u[0]), u[:-samples]])


def actuator_fine(u_fine: np.ndarray, h: float, bandwidth_hz: float) -> np.ndarray:
    """Amplifier first-order bandwidth on the fine grid (no-op for bandwidth 0)."""
    if bandwidth_hz <= 0:
        return u_fine
    return lowpass(u_fine, h, 1.0 / (2 * math.pi * bandwidth_hz))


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


def periodic(t: np.ndarray, f0: float, amplitudes, phases) -> np.ndarray:
    """Mains pickup sum_k A_k sin(2 pi k f0 t + phi_k) [m]."""
    out = np.zeros(len(t))
    for k, (a, p) in enumerate(zip(amplitudes, phases), start=1):
        out += a * np.sin(2 * np.pi * k * f0 * t + p)
    return out


def displacement_disturbance(effect, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """Real stage displacement not caused by the input, on n grid nodes of step h [m].

    ``drift``: thermal drift effect.drift_quadratic (t/t_end)^2 plus a random walk of intensity
    effect.drift_walk [m/sqrt(s)]; ``periodic_disturbance``: mains hum effect.pickup_amplitudes at the
    harmonics of effect.pickup_hz with random phases. Other effects: zeros.
    """
    t = np.arange(n) * h
    if effect.name == "drift":
        walk = np.cumsum(rng.standard_normal(n)) * effect.drift_walk * math.sqrt(h)
        walk -= walk[0]
        return walk + effect.drift_quadratic * (t / max(t[-1], h)) ** 2
    if effect.name == "periodic_disturbance":
        phases = rng.uniform(0, 2 * np.pi, len(effect.pickup_amplitudes))
        return periodic(t, effect.pickup_hz, effect.pickup_amplitudes, phases)
    return np.zeros(n)
