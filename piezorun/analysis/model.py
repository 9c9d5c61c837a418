"""The measured-run model: commanded voltage -> (delay, amplifier) -> actuator voltage, linear between
samples -> stage -> displacement.

x = b0bar W(s) (c u + q_h) + x_off with W(s) = 1/(s^2 + a1 s + a0bar) and q_h of (15). For a
fixed hysteresis rate a, q_h is linear in b and in its initial value q_h0, so

    x = p1 W u + p2 W h1 + p3 W h0 + x_off,   p1 = b0bar c, p2 = b0bar b, p3 = b0bar q_h0,

with h1 the q_h path for b = 1, q_h0 = 0 and h0 = exp(-a sum|du|) the decay of q_h0. The
diagnosis fit (variable projection: a, a0bar, a1 nonlinear, the p's linear) uses this model; it is
tested against the truth plant (the chain of daq/chain.py, which ``piezorun simulate`` runs) on the
same actuator voltage (tests/test_truth_model.py). It is integrated on a grid ``fine`` times finer
than the samples: the recorded u is sampled, and at the sample rate alone sharp voltage changes
leave model error that looks like an effect.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from scipy import signal

from ..lti import interpolate, lowpass, positions, state_space
from ..plant.hysteresis import qh_path
from ..plant.parameters import StageParams


@dataclass(frozen=True)
class Drive:
    """How the commanded voltage reaches the actuator: whole-sample delay and first-order bandwidth
    (an actuator-side effect), and ``shift``: the record's own u->x timing [fine steps T/fine, continuous]
    (the nominal model's delay: an anti-aliasing filter on x its group delay; negative: x early) and
    ``hold``: u[k] held over [t_k, t_k + T) (a zero-order-hold DAC's staircase) instead of linear between
    samples. A shift between fine steps is the drive shifted by the next whole step (``whole``) and x read
    ``lead`` of a step after each sample's grid point (lti.positions: exact, held or linear; diagnose/delay.py)."""

    delay: int = 0
    bandwidth_hz: float = 0.0
    shift: float = 0.0
    hold: bool = False

    @property
    def whole(self) -> int:
        """The drive's shift [whole fine steps]: the record's shift rounded up."""
        return math.ceil(self.shift)

    @property
    def lead(self) -> float:
        """How far after each sample's grid point x is read [fine steps, 0 <= lead < 1]."""
        return self.whole - self.shift


def on_grid(drive: Drive) -> Drive:
    """``drive`` with its shift rounded up to whole fine steps (lead 0): what :func:`drive_path` and the charge
    on the grid depend on (the rest of a shift is read at x, :func:`mechanics`)."""
    return drive if drive.shift == drive.whole else dataclasses.replace(drive, shift=float(drive.whole))


def delay_samples(u: np.ndarray, samples: int) -> np.ndarray:
    """u delayed by whole samples, holding the first value."""
    if samples <= 0:
        return np.asarray(u, dtype=float)
    return np.concatenate([np.full(samples, u[0]), u[:-samples]])


def fine_grid(u: np.ndarray, fine: int, delay: int = 0, hold: bool = False) -> np.ndarray:
    """Commanded u at samples delayed by ``delay`` samples on a grid ``fine`` times finer [V]: held over each
    sample (:func:`staircase`) or linear between samples (lti.interpolate); the amplifier's input."""
    ud = delay_samples(np.asarray(u, dtype=float), delay)
    return staircase(ud, fine) if hold else interpolate(ud, fine)


def drive_path(u: np.ndarray, T: float, fine: int, drive: Drive = Drive(),
               grid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(u_act on the fine grid [V], its total variation sum |du| from the start [V]) for commanded u at
    samples of step T [s]: delayed, linear between samples and through the amplifier on the fine grid
    (:func:`amplifier_linear`) or held (:func:`staircase`) and then through it (:func:`amplifier_held`), then
    shifted by ``drive.whole`` fine steps (:func:`shift_fine`; the rest of a shift is read at x: ``drive.lead``).
    ``grid``: :func:`fine_grid` of (u, fine, drive.delay, drive.hold) if the caller has it (not modified)."""
    if grid is None:
        grid = fine_grid(u, fine, drive.delay, drive.hold)
    if drive.hold:
        uf = amplifier_held(grid, T / fine, drive.bandwidth_hz)
    else:
        uf = amplifier_linear(grid, T / fine, drive.bandwidth_hz)
    uf = shift_fine(uf, drive.whole)
    return uf, total_variation(uf)


def amplifier_linear(s: np.ndarray, h: float, bandwidth_hz: float) -> np.ndarray:
    """A first-order amplifier's output [V] (bandwidth [Hz]) at the points of the grid signal ``s`` linear
    between them (step h [s]), exact (lti.lowpass), from rest at s[0]. Filtered at the samples instead (y[k] =
    e y[k-1] + (1 - e) u[k]: u[k] held over the sample before it) and joined linearly, a 12 kHz amplifier at
    31.7 kHz (blindC dev2 rec00) left 6x the noise floor at its true time constant."""
    if bandwidth_hz <= 0:
        return np.asarray(s, dtype=float)
    return lowpass(np.ascontiguousarray(s, dtype=float), h, 1.0 / (2 * math.pi * bandwidth_hz))


def amplifier_held(s: np.ndarray, h: float, bandwidth_hz: float) -> np.ndarray:
    """Mean over each grid step [V] of a first-order amplifier's output (bandwidth [Hz]) driven by the
    grid signal ``s`` held over each step h [s] (a DAC's staircase), exact: y_{n+1} = s_n + (y_n - s_n) e,
    the step's mean s_n + (y_n - s_n) tau (1 - e) / h, e = exp(-h / tau), from rest at s[0]; held over
    the step by :func:`mechanics` (``hold``). Filtered at the samples, the amplifier saw
    u[k] a sample early and its output held: a 150 Hz amplifier at 10 kHz fitted 8 % slow, its latency
    a sample short, 85x the noise floor left (issue 22, brief actdrive)."""
    s = np.asarray(s, dtype=float)
    if bandwidth_hz <= 0:
        return s
    tau = 1.0 / (2 * math.pi * bandwidth_hz)
    e = math.exp(-h / tau)
    y, _ = signal.lfilter([0.0, 1.0 - e], [1.0, -e], s, zi=[s[0]])
    return s + (y - s) * (tau * (1.0 - e) / h)


def staircase(u: np.ndarray, fine: int) -> np.ndarray:
    """Samples u held over [t_k, t_k + T) on a grid ``fine`` times finer (sample k at indices k*fine ..
    k*fine + fine - 1), for integration as held over each grid step (:func:`mechanics` with ``hold``: the
    step at t_k exactly; integrated as linear between grid points it rose over the fine step after t_k,
    T / (2 fine) late: 1 % of a 16 um multisine's response to 2 kHz at 20 kHz, 100x its noise, nullfp)."""
    u = np.asarray(u, dtype=float)
    return np.repeat(u, fine)[:(len(u) - 1) * fine + 1]


def shift_fine(uf: np.ndarray, steps: int) -> np.ndarray:
    """A fine-grid signal delayed by ``steps`` points (negative: advanced), the end value held."""
    if steps > 0:
        return np.concatenate([np.full(steps, uf[0]), uf[:-steps]])
    if steps < 0:
        return np.concatenate([uf[-steps:], np.full(-steps, uf[-1])])
    return uf


def total_variation(uf: np.ndarray) -> np.ndarray:
    """Total variation sum |du| of a grid signal from its start [V]."""
    return np.cumsum(np.abs(np.diff(uf, prepend=uf[0])))


def charge_columns(uf: np.ndarray, variation: np.ndarray, a: float, every: int = 1, lead: float = 0.0) -> np.ndarray:
    """Fine-grid columns [u_act, h1, h0] of the charge for hysteresis rate a [1/V], at every ``every``-th
    grid point (q_h integrated on the whole grid; the decay's exp taken only where it is read); ``lead``
    [grid steps, < 1]: read that much later, linearly between grid points."""
    qh = qh_path(np.ascontiguousarray(uf), 0.0, a, 1.0)   # one layout (a caller's column view)
    out = np.empty(((len(uf) - 1) // every + 1, 3))
    out[:, 0] = uf[::every]
    out[:, 1] = qh[::every]
    np.exp(-a * variation[::every], out=out[:, 2])
    if lead:
        nxt = np.minimum(np.arange(out.shape[0]) * every + 1, len(uf) - 1)
        out[:, 0] += lead * (uf[nxt] - out[:, 0])
        out[:, 1] += lead * (qh[nxt] - out[:, 1])
        out[:, 2] += lead * (np.exp(-a * variation[nxt]) - out[:, 2])
    return out


def charge_basis(u: np.ndarray, T: float, fine: int, a: float, drive: Drive = Drive()) -> tuple[np.ndarray, float]:
    """(fine-grid columns [u_act, h1, h0], fine step h) for commanded u at samples."""
    return charge_columns(*drive_path(u, T, fine, drive), a), T / fine


def mechanics(cols: np.ndarray, h: float, a0bar: float, a1: float, fine: int, hold: bool = False,
              lead: float = 0.0) -> np.ndarray:
    """W(s) applied to each fine-grid column, sampled at the samples (FOH, exact, at rest; ``hold``: each
    column held over each grid step, ZOH, exact: a :func:`staircase`), ``lead`` [grid steps, < 1] after them."""
    A, B = state_space(a0bar, a1, 1.0)
    # start on the static equilibrium of the first value, so a non-zero start is no step
    X0 = np.array([cols[0] / a0bar, np.zeros(cols.shape[1])])
    return positions(A, B, h, cols, X0, fine, hold=hold, lead=lead)


def products(p: StageParams) -> np.ndarray:
    """The model's linear parameters (p1, p2, p3) = (b0bar c, b0bar b, b0bar q_h0) of unit ``p`` [m/(s^2 V), m/(s^2 V), m/s^2]."""
    return np.array([p.b0bar * p.c, p.b0bar * p.b, p.b0bar * p.qh0])


def displacement(uf: np.ndarray, h: float, fine: int, p: StageParams) -> np.ndarray:
    """The model's displacement b0bar W(s) q [m] of unit ``p`` for the actuator voltage uf [V] on a grid of
    step h [s] (linear between its points), at every ``fine``-th point, starting at equilibrium."""
    cols = charge_columns(uf, total_variation(uf), p.a)
    return mechanics(cols, h, p.a0bar, p.a1, fine) @ products(p)
