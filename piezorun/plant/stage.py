"""The stage: actuator voltage -> hysteretic charge (15) -> mechanics (6) -> displacement.

On each plant substep the actuator voltage is linear, so q_h follows the exact
closed form (13)/(14) and the mechanics take q as linear across the substep (FOH,
exact for that input). The current is the time derivative of charge; over a
substep its average is exactly (q[j+1] - q[j]) / h.
"""

from __future__ import annotations

from numba import njit

import numpy as np

from ..lti import foh_step2
from .hysteresis import qh_step_ba


@njit(cache=True, inline="always")
def stage_substep(F: np.ndarray, om: int, qh: float, u0: float, u1: float, q0: float,
                  a: float, ba: float, c: float) -> tuple[float, float]:
    """Advance the mechanics block at F[om:] over one substep; return (q_h, q) at its end [C].
    ``ba`` = b/a of (15) [C] (hysteresis.qh_step_ba)."""
    qh1 = qh_step_ba(qh, u0, u1, a, ba)
    q1 = c * u1 + qh1
    foh_step2(F, om, q0, q1)
    return qh1, q1
