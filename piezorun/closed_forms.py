"""The paper's closed forms of plain numbers that config's checks and the plant both use (config
sits below plant/, so they live here, once): map (16), the periodic loop of (15) and its K_q (19),
the static gain of (6) + (15). Charges in C (or all in one charge unit), voltages in V.
"""

from __future__ import annotations

import math


def modified_from_original(alpha: float, beta: float, gamma: float) -> tuple[float, float, float]:
    """Parameter map (16): (alpha, beta, gamma) -> (a [1/V], b [C/V], c [C/V])."""
    return alpha, (gamma - alpha * beta) / alpha, gamma / alpha


def original_from_modified(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Inverse of (16): (a, b, c) -> (alpha, beta, gamma)."""
    return a, c - b, a * c


def loop_qh_extremes(u_min: float, u_max: float, a: float, b: float) -> tuple[float, float]:
    """q_h at (u_min, u_max) on the periodic loop between them [C].

    From q_h+(u_M) = q_h-(u_M), q_h+(u_m) = q_h-(u_m) (section 2.3):
    q_h(u_m) = (b/a) tanh(a(u_M-u_m)/2) = -q_h(u_M).
    """
    q = (b / a) * math.tanh(a * (u_max - u_min) / 2.0)
    return q, -q


def kq_cycle(u_min: float, u_max: float, a: float, b: float, c: float) -> float:
    """Linearised sensitivity K_q of (19) on the periodic loop [C/V].

    K_q = c - 2 (b/a) tanh(a(uM-um)/2)/(uM-um); tends to beta = c - b for small loops.
    """
    d = u_max - u_min
    qm, qM = loop_qh_extremes(u_min, u_max, a, b)
    return (c * u_max + qM - c * u_min - qm) / d


def static_gain(b0bar: float, kq: float, a0bar: float) -> float:
    """g = b0bar K_q / a0bar [m/V]: DC gain of (6) with q = K_q u (15) linearised. The one
    definition: the plant calls it with the truth, the board (control/feedforward.py, compiled from
    this function) with its estimates."""
    return b0bar * kq / a0bar


def vanishing_loop_gain(gain_c: float, gain_b: float) -> float:
    """Static gain for a vanishing loop, b0bar (c - b) / a0bar [m/V], from gain_c = b0bar c / a0bar
    and gain_b = b0bar b / a0bar (the diagnosis's parameters): K_q of (19) tends to c - b = beta as
    the loop shrinks."""
    return gain_c - gain_b


def operating_kq(y_min: float, y_max: float, *, b0bar: float, a0bar: float, alpha: float, beta: float,
                 gamma: float, iterations: int = 50) -> tuple[float, float, float]:
    """K_q of (19) for the loop a triangle between y_min and y_max [m] drives (SI parameters).

    The voltage range follows from the static gain b0bar K_q / a0bar, which itself depends on
    K_q: a fixed point, found by iteration from K_q = beta. Returns (K_q [C/V], u_min, u_max [V]).
    """
    abc = modified_from_original(alpha, beta, gamma)
    kq = beta
    for _ in range(iterations):
        g = static_gain(b0bar, kq, a0bar)
        um, uM = y_min / g, y_max / g
        kq = kq_cycle(um, uM, *abc)
    return kq, um, uM
