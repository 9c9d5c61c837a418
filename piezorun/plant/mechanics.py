"""Flexure mechanics: second-order models (5) (voltage input) and (6) (charge input).

State x = (x1 [m], x2 [m/s]), the companion form of piezorun/lti.py (``state_space``), integrated
exactly for an input that is linear over each step (first-order hold, ``lti.foh``: one matrix
exponential, precomputed once) in the 2-state block ``lti.pack_foh`` / ``lti.foh_step2``.
"""

from __future__ import annotations

import numpy as np



def charge_4(x1: np.ndarray, u: np.ndarray, Ka: float, Ca: float) -> np.ndarray:
    """Stack charge q = K_a x1 + C_a u of (4) [C] for displacement x1 [m] and voltage u [V]."""
    return Ka * np.asarray(x1) + Ca * np.asarray(u)


def transfer(s: np.ndarray | complex, a0: float, a1: float, b: float) -> np.ndarray:
    """G(s) = b/(s^2 + a1 s + a0), (18) [m per input unit]."""
    s = np.asarray(s)
    return b / (s**2 + a1 * s + a0)


def resonance(a0: float, a1: float) -> tuple[float, float]:
    """Undamped natural frequency [Hz] and damping ratio [-] of s^2 + a1 s + a0."""
    wn = np.sqrt(a0)
    return float(wn / (2 * np.pi)), float(a1 / (2 * wn))
