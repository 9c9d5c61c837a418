"""The truth plant's effects beyond the paper's model, as the closed-loop chain runs them.

Creep elements on the actuator voltage, a second mode driven by the charge, and an external
displacement disturbance (drawn up front, plant/effects.py), advanced one plant substep at a time
inside the chain's sample (daq/chain.py). Their displacement adds to the stage's x1.

Block (one flat array, ``FX`` then one ``CREEP`` per element, then the second mode's FOH block
of layout ``lti.FOH2``)::

    FX = (n_creep, has_mode2, has_disturbance)
    CREEP = (gain [m/V], exp(-h/tau), ramp gain, state y [V])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..layout import declare
from ..lti import FOH2, FohDiscretization, foh, foh_step2, pack_foh, state_space
from .parameters import StageParams

FX = declare("FX", n_creep=1, has_mode2=1, has_disturbance=1)
CREEP = declare("CREEP", gain=1, decay=1, ramp=1, y=1)
FX_SIZE, CREEP_SIZE = FX.size, CREEP.size   # plain ints: numba reads a tuple's fields, not its class


@dataclass(frozen=True)
class TruthEffects:
    """The effects of a truth plant (none by default), discretised on the plant grid h."""

    creep: tuple[tuple[float, float], ...] = ()   # (gain [m/V], tau [s]) per creep element on u_act
    mode2: FohDiscretization | None = None         # second mode driven by the charge [m per C]
    disturbance: bool = False                      # a displacement disturbance path [m] is added

    @property
    def any(self) -> bool:
        return bool(self.creep) or self.mode2 is not None or self.disturbance

    @classmethod
    def from_effect(cls, effect, p: StageParams, gain: float, h: float) -> "TruthEffects":
        """The truth-plant part of ``effect`` (a PlantEffectConfig or None) for stage ``p`` with
        static gain ``gain`` [m/V] on the reference's loop (``StageParams.operating_gain``), on the
        plant step h [s]. The amplifier's bandwidth (actuator_dynamics) belongs to the drive, not here."""
        name = effect.name if effect is not None else "none"
        if name == "creep":
            return cls(creep=tuple((k * gain, tau) for k, tau in zip(effect.creep_gains, effect.creep_taus)))
        if name == "second_resonance":
            w2 = 2 * math.pi * effect.resonance_hz
            A2, B2 = state_space(w2 * w2, 2 * effect.resonance_zeta * w2,
                                 p.static_gain(effect.resonance_gain) * w2 * w2)
            return cls(mode2=foh(A2, B2, h))
        return cls(disturbance=name in ("drift", "periodic_disturbance"))

    def pack(self, h: float) -> np.ndarray:
        """The effects block at rest."""
        blocks = [FX.pack(n_creep=len(self.creep), has_mode2=float(self.mode2 is not None),
                          has_disturbance=float(self.disturbance))]
        for g, tau in self.creep:
            e = math.exp(-h / tau)
            blocks.append(CREEP.pack(gain=g, decay=e, ramp=1.0 - tau / h * (1.0 - e)))  # exact for a ramp, as lti.lowpass
        if self.mode2 is not None:
            blocks.append(pack_foh(self.mode2))
        return np.concatenate(blocks)


@njit(cache=True, inline="always")
def effects_substep(F, o, u0, u1, q0, q1, d1):
    """Advance the effects block at F[o:] over one substep; return their displacement [m] at its
    end: creep elements on the actuator voltage u0 -> u1 [V], the second mode driven by the
    charge q0 -> q1 [C], and the disturbance d1 [m]."""
    nc = int(F[o + FX.n_creep])
    xe = d1 if F[o + FX.has_disturbance] > 0 else 0.0
    p = o + FX_SIZE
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
