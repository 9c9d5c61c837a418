"""DAC and ADC: uniform mid-tread quantisation to the converter's LSB, clipped to range."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def quantize(v: float, v_min: float, v_max: float, bits: int) -> float:
    """Nearest code of a ``bits``-bit converter on [v_min, v_max) [V]; saturates at the ends."""
    lsb, top = converter_steps(v_min, v_max, bits)
    return quantize_steps(v, v_min, lsb, top)


@njit(cache=True, inline="always")
def converter_steps(v_min: float, v_max: float, bits: int) -> tuple[float, float]:
    """(LSB [V], highest code) of a ``bits``-bit converter on [v_min, v_max)."""
    return (v_max - v_min) / (2.0**bits), 2.0**bits - 1.0


@njit(cache=True, inline="always")
def quantize_steps(v: float, v_min: float, lsb: float, top: float) -> float:
    """:func:`quantize` with the converter's steps precomputed (the per-sample kernels)."""
    code = math.floor((v - v_min) / lsb + 0.5)
    if code < 0.0:
        code = 0.0
    elif code > top:
        code = top
    return v_min + code * lsb


@njit(cache=True, inline="always")
def clipped(v: float, v_min: float, lsb: float, top: float) -> float:
    """1.0 if ``v`` [V] lies outside the converter's range (its code saturates), else 0.0."""
    code = math.floor((v - v_min) / lsb + 0.5)
    return 1.0 if (code < 0.0 or code > top or not math.isfinite(code)) else 0.0


@njit(cache=True)
def quantize_array(v: np.ndarray, v_min: float, v_max: float, bits: int) -> np.ndarray:
    out = np.empty_like(v)
    for k in range(v.shape[0]):
        out[k] = quantize(v[k], v_min, v_max, bits)
    return out
