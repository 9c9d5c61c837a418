"""Flexure mechanics: second-order models (5) (voltage input) and (6) (charge input).

State x = (x1 [m], x2 [m/s]). Integrated exactly for an input that is linear over
each step (first-order hold), with the discretisation precomputed once by a
matrix exponential.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import expm


def state_space(a0: float, a1: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x1' = x2, x2' = -a0 x1 - a1 x2 + b u; (5) with b=b0, (6) with a0bar, b0bar."""
    A = np.array([[0.0, 1.0], [-a0, -a1]])
    B = np.array([0.0, b])
    return A, B


def transfer(s: np.ndarray | complex, a0: float, a1: float, b: float) -> np.ndarray:
    """G(s) = b/(s^2 + a1 s + a0), (18) [m per input unit]."""
    s = np.asarray(s)
    return b / (s**2 + a1 * s + a0)


def resonance(a0: float, a1: float) -> tuple[float, float]:
    """Undamped natural frequency [Hz] and damping ratio [-] of s^2 + a1 s + a0."""
    wn = np.sqrt(a0)
    return float(wn / (2 * np.pi)), float(a1 / (2 * wn))


@dataclass(frozen=True)
class FohDiscretization:
    """x[k+1] = Phi x[k] + G0 u[k] + G1 (u[k+1] - u[k]), exact for linear u over h."""

    Phi: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    h: float


def foh(A: np.ndarray, B: np.ndarray, h: float) -> FohDiscretization:
    """Exact first-order-hold discretisation over step h [s] via one matrix exponential."""
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    m = B.shape[1]
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * h
    M[:n, n:n + m] = B * h
    M[n:n + m, n + m:] = np.eye(m)
    E = expm(M)
    return FohDiscretization(
        Phi=E[:n, :n].copy(), G0=E[:n, n:n + m].copy(), G1=E[:n, n + m:].copy(), h=h
    )


@njit(cache=True)
def foh_step2(x: np.ndarray, Phi: np.ndarray, G0: np.ndarray, G1: np.ndarray, u0: float, u1: float) -> None:
    """One exact FOH step of a 2-state, 1-input system, in place."""
    d = u1 - u0
    x0 = x[0]
    x1 = x[1]
    x[0] = Phi[0, 0] * x0 + Phi[0, 1] * x1 + G0[0, 0] * u0 + G1[0, 0] * d
    x[1] = Phi[1, 0] * x0 + Phi[1, 1] * x1 + G0[1, 0] * u0 + G1[1, 0] * d


def simulate(A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, x0=None) -> np.ndarray:
    """States on a uniform grid t for an input linear between grid points."""
    h = float(t[1] - t[0])
    d = foh(A, B, h)
    x = np.zeros(2) if x0 is None else np.array(x0, dtype=float)
    out = np.empty((t.shape[0], 2))
    out[0] = x
    _sim_loop(x, d.Phi, d.G0, d.G1, np.asarray(u, dtype=float), out)
    return out


@njit(cache=True)
def _sim_loop(x, Phi, G0, G1, u, out):
    for k in range(1, u.shape[0]):
        foh_step2(x, Phi, G0, G1, u[k - 1], u[k])
        out[k, 0] = x[0]
        out[k, 1] = x[1]
