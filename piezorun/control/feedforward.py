"""Reference feedforward (section 7.2): u = y_r / g, du/dt = (dy_r/dt) / g.

The paper writes g = beta_0 = b0bar K_q, which has units m/(s^2 V): dividing a
position by it is not a voltage. The physically right gain is the loop's static
gain g = b0bar K_q / a0bar [m/V] (equivalently beta / a0bar' of the reduced model,
section 4.1), which is what this module uses.
"""

from __future__ import annotations

from numba import njit

from .. import closed_forms

# g = b0bar K_q / a0bar [m/V], DC gain of (6) with q = K_q u: the one definition (closed_forms.py),
# compiled for the board, which calls it with its estimates
static_gain = njit(cache=True, inline="always")(closed_forms.static_gain)


@njit(cache=True, inline="always")
def feedforward(yr: float, dyr: float, g: float) -> tuple[float, float]:
    """(u [V], du/dt [V/s]) from the reference and its derivative."""
    inv_g = 1.0 / g
    return yr * inv_g, dyr * inv_g
