"""Principal branch W0 of the Lambert W function on [-1/e, 0], for the compensator (30)-(31).

Halley iteration from a start that is already close: the branch-point series near
-1/e and a Pade-like form elsewhere. Three Halley steps give full double precision
on this interval (tested against scipy.special.lambertw).

The compensator moves W0 a little each sample: z = z0 e^{-delta} with w0 = W0(z0) known.
``lambertw0_shift`` solves the logarithm of w e^w = z for that case,
    (w - w0) + ln(w / w0) + delta = 0,
by Newton from the second-order Taylor step in delta: one log1p, no exp, and the residual
is formed from terms of size delta, so it stays accurate where w e^w - z cancels.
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


@njit(cache=True, inline="always")
def lambertw0_shift(w0: float, delta: float) -> float:
    """W0(z0 exp(-delta)) from w0 = W0(z0), w0 in [-1, 0); (30)/(31) from one sample to the next.

    Small steps away from the branch point (w0 >= -1/2, |delta| <= (1 + w0)^2 / 100, inside the
    Taylor series' reach): Newton on the log form from w_p = w0 + delta w' + delta^2 w''/2, with
    w' = -w/(1 + w), w'' = w/(1 + w)^3; the error of w_p is ~delta^3, so one step is usually the
    last. Otherwise ``lambertw0`` from its own start.
    """
    if w0 == 0.0:
        return 0.0
    if w0 < -0.5 or abs(delta) > 0.01 * (1.0 + w0) * (1.0 + w0):
        return lambertw0(w0 * math.exp(w0 - delta))
    r = 1.0 / (1.0 + w0)
    rel = delta * r * (-1.0 + 0.5 * delta * r * r)   # (w_p - w0) / w0
    w = w0 + w0 * rel
    for _ in range(4):
        # F(w) = (w - w0) + ln(w/w0) + delta, F'(w) = (1 + w)/w
        step = (w0 * rel + math.log1p(rel) + delta) * w / (1.0 + w)
        w -= step
        # Newton converges quadratically: after a step below 1e-9 |w| the error is ~1e-18 |w|
        if abs(step) <= 1e-9 * abs(w):
            break
        rel = (w - w0) / w0
    return w
