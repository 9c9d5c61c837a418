"""Coleman-Hodgdon hysteresis between voltage u [V] and charge q [C].

Original form (8):  dw/dt = beta du/dt - alpha w |du/dt| + gamma |du/dt| u
Modified form (15): dq_h/dt = -b v - a q_h |v|,  q = c u + q_h,  v = du/dt
Parameter map (16): a = alpha, b = (gamma - alpha beta)/alpha, c = gamma/alpha.

Both are rate independent, so on a segment where u is monotone they are solved
exactly in u (closed forms (9)-(10) and (13)-(14)); no time stepping is needed.
Charge is in coulombs: Table 3 is converted once, at config load.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# map (16) and the periodic loop (19) are plain closed forms that config's checks use too
from ..closed_forms import kq_cycle, loop_qh_extremes, modified_from_original, original_from_modified  # noqa: F401


@njit(cache=True)
def ch_original_step(w0: float, u0: float, u1: float, alpha: float, beta: float, gamma: float) -> float:
    """Exact solution of (8) for u moving monotonically from u0 to u1: (9) or (10) [C]."""
    k = gamma / alpha
    if u1 >= u0:
        # (9): w+ = (gamma/alpha) u + (alpha beta - gamma)/alpha^2 + C1 exp(-alpha u)
        off = (alpha * beta - gamma) / (alpha * alpha)
        return k * u1 + off + (w0 - off - k * u0) * math.exp(-alpha * (u1 - u0))
    # (10): w- = (gamma/alpha) u + (gamma - alpha beta)/alpha^2 + C2 exp(alpha u)
    off = (gamma - alpha * beta) / (alpha * alpha)
    return k * u1 + off + (w0 - off - k * u0) * math.exp(alpha * (u1 - u0))


@njit(cache=True, inline="always")
def qh_step(qh0: float, u0: float, u1: float, a: float, b: float) -> float:
    """Exact solution of (15) for monotone u from u0 to u1: (13) or (14) [C].

    Written relative to the segment start, q_h(u1) = -+b/a + (q_h0 +- b/a) e^{-+a(u1-u0)},
    which is (13)/(14) with C3/C4 eliminated and cannot overflow for large |u|.
    """
    return qh_step_ba(qh0, u0, u1, a, b / a)


@njit(cache=True, inline="always")
def qh_step_ba(qh0: float, u0: float, u1: float, a: float, ba: float) -> float:
    """:func:`qh_step` with b/a given (ba [C]): the chain packs it once (daq/chain.CH.ba) rather than
    dividing in every substep; the same value to the bit ((-b)/a is -(b/a) in IEEE arithmetic)."""
    if u1 >= u0:
        return -ba + (qh0 + ba) * math.exp(-a * (u1 - u0))
    return ba + (qh0 - ba) * math.exp(a * (u1 - u0))


@njit(cache=True)
def qh_path(u: np.ndarray, qh0: float, a: float, b: float) -> np.ndarray:
    """q_h along a piecewise-linear u (each interval monotone) [C]."""
    out = np.empty(u.shape[0])
    out[0] = qh0
    for k in range(1, u.shape[0]):
        out[k] = qh_step(out[k - 1], u[k - 1], u[k], a, b)
    return out


@njit(cache=True, inline="always")
def rate_b(b: float, width: float, v: float) -> float:
    """Width of rate-dependent (15) [C/V]: b (1 + width |v|) at the voltage rate v [V/s], width [s/V]
    (plant/effects.py); on a step of constant rate (13)/(14) stay exact with it. A physical stage keeps
    b (1 + width |v|) below c / 2 (section 2.3)."""
    return b * (1.0 + width * abs(v))


@njit(cache=True)
def qh_path_rate(u: np.ndarray, qh0: float, a: float, b: float, width: float, h: float) -> np.ndarray:
    """q_h of rate-dependent (15) along a piecewise-linear u on a grid of step h [s] (each interval
    monotone, of constant rate): (13)/(14) with b (1 + width |du/dt|) on each interval [C]."""
    out = np.empty(u.shape[0])
    out[0] = qh0
    inv_h = 1.0 / h
    for k in range(1, u.shape[0]):
        out[k] = qh_step(out[k - 1], u[k - 1], u[k], a, rate_b(b, width, (u[k] - u[k - 1]) * inv_h))
    return out


@njit(cache=True)
def w_path(u: np.ndarray, w0: float, alpha: float, beta: float, gamma: float) -> np.ndarray:
    """w of (8) along a piecewise-linear u [C]."""
    out = np.empty(u.shape[0])
    out[0] = w0
    for k in range(1, u.shape[0]):
        out[k] = ch_original_step(out[k - 1], u[k - 1], u[k], alpha, beta, gamma)
    return out


def charge(u: np.ndarray, qh: np.ndarray, c: float) -> np.ndarray:
    """Total charge q = c u + q_h of (15) [C]."""
    return c * np.asarray(u) + np.asarray(qh)


def work_per_cycle(u_min: float, u_max: float, a: float, b: float) -> float:
    """Energy dissipated in one loop [J]: W = 2 b/a^2 (a(uM-um) - 2 tanh(a(uM-um)/2)).

    The paper writes W = -(int q+ du + int q- du); the descending branch runs from
    u_M to u_m, so the physically right reading is W = int_{u_m}^{u_M} (q- - q+) du,
    the (positive) loop area. Tested against quadrature of the simulated loop.
    """
    d = u_max - u_min
    return 2.0 * b / a**2 * (a * d - 2.0 * math.tanh(a * d / 2.0))


def storage(u: np.ndarray, qh: np.ndarray, b: float, c: float) -> np.ndarray:
    """Storage function of the Remark: V = (c u^2 + q_h^2/b)/2 + u q_h [J]."""
    u = np.asarray(u)
    qh = np.asarray(qh)
    return 0.5 * (c * u**2 + qh**2 / b) + u * qh
