"""The board's charge: running integral of the sampled current (section 6.3), corrected for how
the samples see the DAC's steps.

Each DAC step makes a current pulse c du g(t) through the drive and the anti-aliasing filter
(g: their impulse response, unit DC gain). The ADC samples g at t = kT after the step, and a
trapezoid over those samples gives T sum_k w_k g(kT) = T C (I - e^{AT})^{-1} B - T/2 C B, not
int g = 1: the filters' content near the sample rate is aliased into the integral. With the
default 8 kHz filters that is 1.00016 at 50 kHz, 1.023 at 20 kHz, 1.034 at 10 kHz with 4 kHz filters
(measured on the simulated chain: 1.0001, 1.022). Uncorrected it biases K_q and b0bar by the same
factor in opposite directions: invisible in the feedforward's gain b0bar K_q, a static-gain error
of the compensated loops. The board knows its filter model, so it divides the increment (minus the
current bias measured in the quiet segment, which is smooth and integrated exactly) by that gain.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.linalg import expm


def sampling_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray, T: float) -> float:
    """T sum_k w_k g(kT) / int g for the impulse response g of (A, B, C) (trapezoid weights, g(0)
    with weight 1/2) [-]: the gain of a trapezoidal integral of the sampled current pulses."""
    n = A.shape[0]
    if n == 0:
        return 1.0
    Phi = expm(A * T)
    total = T * float(C @ np.linalg.solve(np.eye(n) - Phi, B)) - 0.5 * T * float(C @ B)
    dc = -float(C @ np.linalg.solve(A, B))
    return total / dc


@njit(cache=True, inline="always")
def charge_increment(i_prev: float, i_now: float, T: float, i_bias: float, inv_gain: float) -> float:
    """Charge over one sample [C] from the measured current at its ends [A]: the trapezoid, its
    pulse part (all but the bias i_bias) divided by the sampling gain (inv_gain = 1/gain)."""
    trap = 0.5 * T * (i_prev + i_now)
    return (trap - i_bias * T) * inv_gain + i_bias * T
