"""The measured-run model: commanded voltage (linear between samples) -> stage -> displacement.

x = b0bar W(s) (c u + q_h) + x_off with W(s) = 1/(s^2 + a1 s + a0bar) and q_h of (15). For a
fixed hysteresis rate a, q_h is linear in b and in its initial value q_h0, so

    x = p1 W u + p2 W h1 + p3 W h0 + x_off,   p1 = b0bar c, p2 = b0bar b, p3 = b0bar q_h0,

with h1 the q_h path for b = 1, q_h0 = 0 and h0 = exp(-a sum|du|) the decay of q_h0. The
simulator (with the true parameters) and the diagnosis fit (variable projection: a, a0bar,
a1 nonlinear, the p's linear) use this one model. It is integrated on a grid ``fine`` times
finer than the samples: the recorded u is sampled, and at the sample rate alone sharp
voltage changes leave model error that looks like an effect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..plant.effects import actuator_fine, delay_samples, mode
from ..plant.hysteresis import qh_path
from ..plant.mechanics import positions, state_space


def to_fine(u: np.ndarray, fine: int) -> np.ndarray:
    """Linear interpolation onto a grid ``fine`` times finer (sample k at index k*fine)."""
    n = len(u)
    grid = np.arange((n - 1) * fine + 1) / fine
    return np.interp(grid, np.arange(n), u)


@dataclass(frozen=True)
class Drive:
    """How the commanded voltage reaches the actuator: whole-sample delay and first-order bandwidth."""

    delay: int = 0
    bandwidth_hz: float = 0.0


def drive_path(u: np.ndarray, T: float, fine: int, drive: Drive = Drive()) -> tuple[np.ndarray, np.ndarray]:
    """(u_act on the fine grid [V], its total variation sum |du| from the start [V]) for commanded u."""
    h = T / fine
    uf = actuator_fine(to_fine(delay_samples(np.asarray(u, dtype=float), drive.delay), fine), h, drive.bandwidth_hz)
    return uf, np.cumsum(np.abs(np.diff(uf, prepend=uf[0])))


def charge_columns(uf: np.ndarray, variation: np.ndarray, a: float) -> np.ndarray:
    """Fine-grid columns [u_act, h1, h0] of the charge for hysteresis rate a [1/V]."""
    out = np.empty((len(uf), 3))
    out[:, 0] = uf
    out[:, 1] = qh_path(uf, 0.0, a, 1.0)
    np.exp(-a * variation, out=out[:, 2])
    return out


def charge_basis(u: np.ndarray, T: float, fine: int, a: float, drive: Drive = Drive()) -> tuple[np.ndarray, float]:
    """(fine-grid columns [u_act, h1, h0], fine step h) for commanded u at samples."""
    return charge_columns(*drive_path(u, T, fine, drive), a), T / fine


def mechanics(cols: np.ndarray, h: float, a0bar: float, a1: float, fine: int) -> np.ndarray:
    """W(s) applied to each fine-grid column, sampled at the samples (FOH, exact, at rest)."""
    A, B = state_space(a0bar, a1, 1.0)
    # start on the static equilibrium of the first value, so a non-zero start is no step
    X0 = np.array([cols[0] / a0bar, np.zeros(cols.shape[1])])
    return positions(A, B, h, cols, X0, fine)


def displacement_basis(u, T, fine, a, a0bar, a1, drive: Drive = Drive()) -> np.ndarray:
    """(n, 3) displacement columns W u, W h1, W h0 at the samples."""
    cols, h = charge_basis(u, T, fine, a, drive)
    return mechanics(cols, h, a0bar, a1, fine)


def resonance_basis(u, T, fine, a, f_hz, zeta, drive: Drive = Drive()) -> np.ndarray:
    """(n, 2) columns of a second mode driven by u_act and h1 (unit DC gain), at the samples."""
    cols, h = charge_basis(u, T, fine, a, drive)
    return mode(cols[:, :2], h, f_hz, zeta, fine)
