"""The truth plant's effects beyond the paper's model, as the closed-loop chain runs them.

Creep elements on the actuator voltage, a second mode driven by the charge, an external
displacement disturbance (drawn up front, plant/effects.py), and rate-dependent hysteresis (a rate
term in the width of (15)), advanced one plant substep at a time inside the chain's sample
(daq/chain.py). Their displacement adds to the stage's x1; the rate term scales b of (15).

Block (one flat array, ``FX``, then ``RATE`` if the hysteresis is rate dependent, then one
``CREEP`` per element, then the second mode's FOH block of layout ``lti.FOH2``)::

    FX = (n_creep, has_mode2, has_disturbance, has_rate)
    RATE = (width [s/V]: b of (15) becomes b (1 + width |du/dt|))
    CREEP = (gain [m/V], exp(-h/tau), ramp gain, state y [V])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import effects as fx
from ..layout import declare
from ..lti import FOH2, FohDiscretization, foh, foh_step2, pack_foh, state_space
from .hysteresis import rate_b
from .parameters import StageParams

FX = declare("FX", n_creep=1, has_mode2=1, has_disturbance=1, has_rate=1)
RATE = declare("RATE", width=1)
CREEP = declare("CREEP", gain=1, decay=1, ramp=1, y=1)
FX_SIZE, RATE_SIZE, CREEP_SIZE = FX.size, RATE.size, CREEP.size   # plain ints: numba reads a tuple's fields, not its class


def lag_coefficients(h: float, tau: float) -> tuple[float, float]:
    """(exp(-h/tau), ramp gain) of a first-order lag over a step h [s] with its input linear over
    the step, exact (as lti.lowpass); tau = 0 [s] is no lag (output = input)."""
    if tau <= 0:
        return 0.0, 1.0
    e = math.exp(-h / tau)
    return e, 1.0 - tau / h * (1.0 - e)


@dataclass(frozen=True)
class TruthEffects:
    """The effects of a truth plant (none by default), discretised on the plant grid h."""

    creep: tuple[tuple[float, float], ...] = ()   # (gain [m/V], tau [s]) per creep element on u_act
    mode2: FohDiscretization | None = None         # second mode driven by the charge [m per C]
    disturbance: bool = False                      # a displacement disturbance path [m] is added
    rate_width: float | None = None                # rate term of the width of (15) [s/V] (rate dependent)

    @property
    def any(self) -> bool:
        return bool(self.creep) or self.mode2 is not None or self.disturbance or self.rate_width is not None

    @classmethod
    def from_effects(cls, effects, p: StageParams, gain: float, h: float) -> "TruthEffects":
        """The truth-plant part of ``effects`` (effects/ Params, any number; None or one allowed) for
        stage ``p`` with static gain ``gain`` [m/V] on the reference's loop
        (``StageParams.operating_gain``), on the plant step h [s]: each module's contribution merged.
        The amplifier's bandwidth and a loop delay (actuator side) belong to the drive, not here."""
        creep, mode2, disturbance, rate = (), None, False, None
        for part in fx.truth_parts(as_list(effects), stage=p, gain=gain, h=h):
            creep += part.creep
            mode2 = part.mode2 if part.mode2 is not None else mode2
            disturbance = disturbance or part.disturbance is not None
            rate = part.rate_width if part.rate_width is not None else rate
        return cls(creep=creep, mode2=mode2, disturbance=disturbance, rate_width=rate)

    def pack(self, h: float) -> np.ndarray:
        """The effects block at rest."""
        blocks = [FX.pack(n_creep=len(self.creep), has_mode2=float(self.mode2 is not None),
                          has_disturbance=float(self.disturbance), has_rate=float(self.rate_width is not None))]
        if self.rate_width is not None:
            blocks.append(RATE.pack(width=self.rate_width))
        for g, tau in self.creep:
            e, ramp = lag_coefficients(h, tau)
            blocks.append(CREEP.pack(gain=g, decay=e, ramp=ramp))
        if self.mode2 is not None:
            blocks.append(pack_foh(self.mode2))
        return np.concatenate(blocks)


def as_list(effects) -> list:
    if effects is None:
        return []
    return list(effects) if isinstance(effects, (list, tuple)) else [effects]


def displacement(effects, n: int, h: float, rng) -> np.ndarray | None:
    """The stage displacement not caused by the input of ``effects`` (drift, pickup: their sum, drawn
    from ``rng`` in registry order) on n nodes of step h [s] [m]; None without such an effect."""
    parts = [(e, fx.get(e.name).module.displacement) for e in fx.ordered(as_list(effects))
             if hasattr(fx.get(e.name).module, "displacement")]
    if not parts:
        return None
    out = parts[0][1](parts[0][0], n, h, rng)
    for e, f in parts[1:]:
        out = out + f(e, n, h, rng)
    return out


@njit(cache=True, inline="always")
def rate_width(F, o, b, v):
    """b of (15) [C/V] over a substep of constant voltage rate v [V/s] with the RATE block (after FX at
    F[o:]): b (1 + width |v|), so the loop widens with the drive rate (plant/hysteresis.rate_b)."""
    return rate_b(b, F[o + FX_SIZE + RATE.width], v)


@njit(cache=True, inline="always")
def effects_substep(F, o, u0, u1, q0, q1, d1):
    """Advance the effects block at F[o:] over one substep; return their displacement [m] at its
    end: creep elements on the actuator voltage u0 -> u1 [V], the second mode driven by the
    charge q0 -> q1 [C], and the disturbance d1 [m]."""
    nc = int(F[o + FX.n_creep])
    xe = d1 if F[o + FX.has_disturbance] > 0 else 0.0
    p = o + FX_SIZE + (RATE_SIZE if F[o + FX.has_rate] > 0 else 0)
    for i in range(nc):
        # first-order lag, exact for u linear over the substep
        y = F[p + CREEP.decay] * F[p + CREEP.y] + (1.0 - F[p + CREEP.decay]) * u0 + F[p + CREEP.ramp] * (u1 - u0)
        F[p + CREEP.y] = y
        xe += F[p + CREEP.gain] * y
        p += CREEP_SIZE
    if F[o + FX.has_mode2] > 0:
        foh_step2(F, p, q0, q1)
        xe += F[p + FOH2.x1]
    return xe
