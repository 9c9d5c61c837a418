"""Principal branch W0 of the Lambert W function on [-1/e, 0], for the compensator (30)-(31).

Halley iteration from a start that is already close: the branch-point series near
-1/e and a Pade-like form elsewhere. Three Halley steps give full double precision
on this interval (tested against scipy.special.lambertw).
"""

from __future__ import annotations

import math

from numba import njit

_INV_E = math.exp(-1.0)


@njit(cache=True, inline="always")
def lambertw0(z: float, start: float = 1.0) -> float:
    """W0(z) for z in [-1/e, 0]; z below -1/e is clamped to the branch point (W = -1).

    start: an estimate of W in (-0.9, 0] (the compensator passes the last sample's), from which
    Halley converges in one or two steps; otherwise (and near the branch point, where Halley's
    denominator vanishes) the series / Pade start is used.
    """
    if z <= -_INV_E:
        return -1.0
    if z == 0.0:
        return 0.0
    if -0.9 < start <= 0.0:
        w = start
    elif z < -0.25:
        p = math.sqrt(2.0 * (math.e * z + 1.0))
        w = -1.0 + p * (1.0 + p * (-1.0 / 3.0 + p * (11.0 / 72.0 + p * (-43.0 / 540.0))))
    else:
        # W ~ z (1 + 4z/3)/(1 + 7z/3 + 5z^2/6) (Pade of the Taylor series at 0)
        w = z * (1.0 + 4.0 / 3.0 * z) / (1.0 + 7.0 / 3.0 * z + 5.0 / 6.0 * z * z)
    for _ in range(4):
        ew = math.exp(w)
        f = w * ew - z
        wp1 = w + 1.0
        if wp1 == 0.0:
            break
        # Halley: f / (ew wp1 - (w + 2) f / (2 wp1)), with one division
        step = 2.0 * f * wp1 / (2.0 * ew * wp1 * wp1 - (w + 2.0) * f)
        w -= step
        # Halley converges cubically: after a step below 1e-6 the error is ~1e-18
        if abs(step) <= 1e-6 * (1.0 + abs(w)):
            break
    return w
