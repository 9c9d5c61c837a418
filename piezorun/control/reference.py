"""Triangle reference y_r(t) (section 1: the scanning signal of SPM) and its derivative."""

from __future__ import annotations

import numpy as np


def triangle(t: np.ndarray, amplitude: float, offset: float, frequency_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(y_r [m], dy_r/dt [m/s]) of a triangle that starts at its minimum and rises.

    dy_r/dt is piecewise constant, +-4 A f, switching at every half period.
    """
    t = np.asarray(t, dtype=float)
    phase = np.mod(t * frequency_hz, 1.0)
    rising = phase < 0.5
    frac = np.where(rising, 2.0 * phase, 2.0 - 2.0 * phase)
    y = offset - amplitude + 2.0 * amplitude * frac
    slope = 4.0 * amplitude * frequency_hz
    dy = np.where(rising, slope, -slope)
    return y, dy


def scan(t: np.ndarray, amplitude: float, offset: float, frequency_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangle preceded by a ramp from 0 at the scan slope up to its minimum.

    Starting from rest with a step to offset - amplitude would drive a current spike far
    beyond the current sensor's range (the measured charge would lose it); the ramp
    keeps |dy_r/dt| at the scan's own slope throughout. Returns (y_r, dy_r/dt).
    """
    t = np.asarray(t, dtype=float)
    slope = 4.0 * amplitude * frequency_hz
    start = max(offset - amplitude, 0.0)
    t0 = start / slope
    y, dy = triangle(t - t0, amplitude, offset, frequency_hz)
    ramp = t < t0
    y = np.where(ramp, slope * t, y)
    dy = np.where(ramp, slope, dy)
    return y, dy
