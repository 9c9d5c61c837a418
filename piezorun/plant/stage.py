"""The stage: actuator voltage -> hysteretic charge (15) -> mechanics (6) -> displacement.

With rate-dependent hysteresis (plant/truth_effects.py) q_h of (15) is driven by the lagged voltage
u_r = LP_tau_r(u) instead of u (q = c u + q_h(u_r)); :func:`stage_substep_lagged` takes u_r's
ends, taken linear over the substep (exact as tau_r -> 0, where u_r = u).

On each plant substep the actuator voltage is linear, so q_h follows the exact
closed form (13)/(14) and the mechanics take q as linear across the substep (FOH,
exact for that input). The current is the time derivative of charge; over a
substep its average is exactly (q[j+1] - q[j]) / h.
"""

from __future__ import annotations

from numba import njit

import numpy as np

from ..lti import foh_step2
from .hysteresis import qh_step


@njit(cache=True, inline="always")
def stage_substep(F: np.ndarray, om: int, qh: float, u0: float, u1: float, q0: float,
                  a: float, b: float, c: float) -> tuple[float, float]:
    """Advance the mechanics block at F[om:] over one substep; return (q_h, q) at its end [C]."""
    return stage_substep_lagged(F, om, qh, u1, u0, u1, q0, a, b, c)


@njit(cache=True, inline="always")
def stage_substep_lagged(F: np.ndarray, om: int, qh: float, u1: float, ur0: float, ur1: float, q0: float,
                         a: float, b: float, c: float) -> tuple[float, float]:
    """As :func:`stage_substep` with q_h driven by the voltage u_r moving from ur0 to ur1 [V] and the
    linear charge by u1 [V]: q = c u + q_h(u_r); return (q_h, q) at the substep's end [C]."""
    qh1 = qh_step(qh, ur0, ur1, a, b)
    q1 = c * u1 + qh1
    foh_step2(F, om, q0, q1)
    return qh1, q1
