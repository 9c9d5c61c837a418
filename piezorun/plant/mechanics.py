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


def charge_4(x1: np.ndarray, u: np.ndarray, Ka: float, Ca: float) -> np.ndarray:
    """Stack charge q = K_a x1 + C_a u of (4) [C] for displacement x1 [m] and voltage u [V]."""
    return Ka * np.asarray(x1) + Ca * np.asarray(u)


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


# Packed 2-state block for the kernels: [Phi00, Phi01, Phi10, Phi11, G0_0, G0_1, G1_0, G1_1, x0, x1]
MECH_SIZE = 10


def pack_foh(d: FohDiscretization, x0=(0.0, 0.0)) -> np.ndarray:
    """Flat block of a 2-state, 1-input FOH discretisation with initial state x0."""
    return np.concatenate([d.Phi.ravel(), d.G0[:, 0], d.G1[:, 0], np.asarray(x0, dtype=float)])


@njit(cache=True, inline="always")
def foh_step2(F: np.ndarray, o: int, u0: float, u1: float) -> None:
    """One exact FOH step of the 2-state block at offset o, in place."""
    d = u1 - u0
    x0 = F[o + 8]
    x1 = F[o + 9]
    F[o + 8] = F[o] * x0 + F[o + 1] * x1 + F[o + 4] * u0 + F[o + 6] * d
    F[o + 9] = F[o + 2] * x0 + F[o + 3] * x1 + F[o + 5] * u0 + F[o + 7] * d


def simulate(A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, x0=None) -> np.ndarray:
    """States on a uniform grid t for an input linear between grid points."""
    h = float(t[1] - t[0])
    F = pack_foh(foh(A, B, h), (0.0, 0.0) if x0 is None else x0)
    out = np.empty((t.shape[0], 2))
    _sim_loop(F, np.asarray(u, dtype=float), out)
    return out


@njit(cache=True)
def _sim_loop(F, u, out):
    out[0, 0] = F[8]
    out[0, 1] = F[9]
    for k in range(1, u.shape[0]):
        foh_step2(F, 0, u[k - 1], u[k])
        out[k, 0] = F[8]
        out[k, 1] = F[9]


def positions(A: np.ndarray, B: np.ndarray, h: float, U: np.ndarray, X0: np.ndarray, every: int = 1) -> np.ndarray:
    """First state of x' = A x + B u for every column of U (each linear between grid points of
    step h; x(0) = X0[:, column]), at every ``every``-th grid point: shape ((n - 1) // every + 1, m)
    (a tail shorter than ``every`` is not integrated).

    The columns are independent recurrences stepped side by side, so their latencies overlap.
    """
    U = np.asarray(U, dtype=float)   # strided columns are read in place
    if U.ndim == 1:
        U = U[:, None]
    d = foh(A, B, h)
    coef = np.array([d.Phi[0, 0], d.Phi[0, 1], d.Phi[1, 0], d.Phi[1, 1], d.G0[0, 0], d.G0[1, 0], d.G1[0, 0], d.G1[1, 0]])
    out = np.empty(((U.shape[0] - 1) // every + 1, U.shape[1]))
    _positions(coef, U, np.array(X0, dtype=float).reshape(2, U.shape[1]).copy(), every, out)
    return out


@njit(cache=True)
def _positions(c, U, X, every, out):
    p00, p01, p10, p11, g0, g1, h0, h1 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    m = U.shape[1]
    for j in range(m):
        out[0, j] = X[0, j]
    k = 1
    for i in range(1, out.shape[0]):
        for _ in range(every):
            for j in range(m):
                u0 = U[k - 1, j]
                du = U[k, j] - u0
                x0 = X[0, j]
                x1 = X[1, j]
                X[0, j] = p00 * x0 + p01 * x1 + g0 * u0 + h0 * du
                X[1, j] = p10 * x0 + p11 * x1 + g1 * u0 + h1 * du
            k += 1
        for j in range(m):
            out[i, j] = X[0, j]
