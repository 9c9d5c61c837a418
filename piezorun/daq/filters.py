"""Analog anti-aliasing and reconstruction filters (Butterworth, designed by scipy).

Each filter is a continuous state-space model, discretised exactly on the plant grid
for an input that is linear (FOH) or constant (ZOH, B1 = 0) over each substep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import signal

from ..plant.mechanics import foh


@dataclass(frozen=True)
class ContinuousLTI:
    """x' = A x + B u, y = C x + D u (single input, single output)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        """Complex frequency response at f_hz [Hz]."""
        s = 2j * np.pi * np.atleast_1d(f_hz)
        n = self.order
        out = np.empty(s.shape, dtype=complex)
        for k, sk in enumerate(s):
            out[k] = self.C @ np.linalg.solve(sk * np.eye(n) - self.A, self.B) + self.D if n else self.D
        return out


@dataclass(frozen=True)
class DiscreteLTI:
    """x[k+1] = Ad x + B0 u[k] + B1 (u[k+1]-u[k]);  y = C x + D u."""

    Ad: np.ndarray
    B0: np.ndarray
    B1: np.ndarray
    C: np.ndarray
    D: float


def butterworth(order: int, cutoff_hz: float, gain: float = 1.0) -> ContinuousLTI:
    """Analog Butterworth low-pass of ``order`` with -3 dB at ``cutoff_hz``; order 0 = gain."""
    if order == 0:
        return ContinuousLTI(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(gain))
    z, p, k = signal.butter(order, 2 * np.pi * cutoff_hz, analog=True, output="zpk")
    A, B, C, D = signal.zpk2ss(z, p, k)
    return ContinuousLTI(np.asarray(A), np.asarray(B).ravel(), gain * np.asarray(C).ravel(), float(gain * D.ravel()[0]))


def first_order(gain: float, bandwidth_hz: float) -> ContinuousLTI:
    """gain / (1 + s/w_a), w_a = 2 pi bandwidth_hz; bandwidth 0 = static gain."""
    if bandwidth_hz <= 0:
        return ContinuousLTI(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(gain))
    w = 2 * np.pi * bandwidth_hz
    return ContinuousLTI(np.array([[-w]]), np.array([w * gain]), np.array([1.0]), 0.0)


def series(first: ContinuousLTI, second: ContinuousLTI) -> ContinuousLTI:
    """second(first(u)): the output of ``first`` drives ``second``."""
    n1, n2 = first.order, second.order
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = np.outer(second.B, first.C)
    A[n1:, n1:] = second.A
    B = np.concatenate([first.B, second.B * first.D])
    C = np.concatenate([second.D * first.C, second.C])
    return ContinuousLTI(A, B, C, second.D * first.D)


def discretize(sys: ContinuousLTI, h: float, hold: str = "foh") -> DiscreteLTI:
    """Exact discretisation on step h [s] for a linear ('foh') or constant ('zoh') input."""
    n = sys.order
    if n == 0:
        z = np.zeros((0, 0))
        return DiscreteLTI(z, np.zeros(0), np.zeros(0), np.zeros(0), sys.D)
    d = foh(sys.A, sys.B, h)
    B1 = d.G1[:, 0] if hold == "foh" else np.zeros(n)
    return DiscreteLTI(d.Phi, d.G0[:, 0].copy(), B1.copy(), sys.C.copy(), sys.D)


@njit(cache=True)
def lti_step(x: np.ndarray, Ad: np.ndarray, B0: np.ndarray, B1: np.ndarray, u0: float, u1: float,
             tmp: np.ndarray) -> None:
    """Advance a discretised filter one substep in place (input u0 -> u1); tmp: scratch, len >= len(x)."""
    n = x.shape[0]
    if n == 0:
        return
    d = u1 - u0
    for i in range(n):
        acc = B0[i] * u0 + B1[i] * d
        for j in range(n):
            acc += Ad[i, j] * x[j]
        tmp[i] = acc
    for i in range(n):
        x[i] = tmp[i]


@njit(cache=True)
def lti_output(x: np.ndarray, C: np.ndarray, D: float, u: float) -> float:
    y = D * u
    for i in range(x.shape[0]):
        y += C[i] * x[i]
    return y


def lti_simulate(sys: DiscreteLTI, u: np.ndarray) -> np.ndarray:
    """Filter a sequence on the grid it was discretised for (state starts at rest)."""
    return _lti_sim(sys.Ad, sys.B0, sys.B1, sys.C, sys.D, np.asarray(u, dtype=float))


@njit(cache=True)
def _lti_sim(Ad, B0, B1, C, D, u):
    x = np.zeros(Ad.shape[0])
    tmp = np.empty(Ad.shape[0])
    y = np.empty(u.shape[0])
    y[0] = lti_output(x, C, D, u[0])
    for k in range(1, u.shape[0]):
        lti_step(x, Ad, B0, B1, u[k - 1], u[k], tmp)
        y[k] = lti_output(x, C, D, u[k])
    return y
