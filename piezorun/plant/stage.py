"""The stage: actuator voltage -> hysteretic charge (15) -> mechanics (6) -> displacement.

On each plant substep the actuator voltage is linear, so q_h follows the exact
closed form (13)/(14) and the mechanics take q as linear across the substep (FOH,
exact for that input). The current is the time derivative of charge; over a
substep its average is exactly (q[j+1] - q[j]) / h.
"""

from __future__ import annotations

from numba import njit

import numpy as np

from ..layout import declare
from .hysteresis import qh_step
from .mechanics import foh_step2

# The 2-state FOH block of plant/mechanics.pack_foh / foh_step2 (Phi row-major, the two input
# columns, then the state x1 [m], x2 [m/s]), declared here for the kernels that read its state
# (tests/test_chain.py checks it against pack_foh).
FOH2 = declare("FOH2", Phi=4, G0=2, G1=2, x1=1, x2=1)


@njit(cache=True, inline="always")
def stage_substep(F: np.ndarray, om: int, qh: float, u0: float, u1: float, q0: float,
                  a: float, b: float, c: float) -> tuple[float, float]:
    """Advance the mechanics block at F[om:] over one substep; return (q_h, q) at its end [C]."""
    qh1 = qh_step(qh, u0, u1, a, b)
    q1 = c * u1 + qh1
    foh_step2(F, om, q0, q1)
    return qh1, q1
