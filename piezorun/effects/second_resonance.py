"""Second resonance: a lightly damped mode driven by the same charge as the first (6),
x_2 = k2 b0bar/a0bar w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) q [m] (K_q of (19) in the static gain).

Compensation: a notch at the mode on the reference, aimed ahead by its low-frequency group delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

from pydantic import Field

from ..lti import foh, state_space
from ._base import BoardContext, BoardPart, Strict, TruthPart, unit

NAME = "second_resonance"
side = "mechanics"
library = True


class Params(Strict):
    name: Literal["second_resonance"] = Field(..., description="effect [-]")
    resonance_hz: float = Field(3500.0, gt=0, description="second mode frequency [Hz] (below Nyquist)")
    resonance_zeta: float = Field(0.02, gt=0, lt=1, description="second mode damping ratio [-]")
    resonance_gain: float = Field(0.03, description="second mode gain, fraction of the first [-]")


TYPICAL = {"resonance_hz": 3000.0, "resonance_zeta": 0.01, "resonance_gain": 0.15}
COMPENSATOR = "notch at the mode on the reference, aimed ahead by the notch's group delay"


@dataclass(frozen=True, kw_only=True)
class SecondResonance:
    name: ClassVar[str] = NAME
    resonance_hz: float = unit("Hz")
    zeta: float = unit("-")
    gain: float = unit("-")                 # the mode's u-gain as a fraction of the first mode's (b0bar c)
    gain_c: float = unit("m/V")             # static gain of the mode's u column
    gain_b: float = unit("m/V")             # static gain of the mode's h1 column



Result = SecondResonance   # what `diagnose` reports of this effect (diagnosis.json)

def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    """The mode's FOH discretisation on the plant step h [s] (stage: plant.StageParams)."""
    w2 = 2 * math.pi * p.resonance_hz
    A2, B2 = state_space(w2 * w2, 2 * p.resonance_zeta * w2, stage.static_gain(p.resonance_gain) * w2 * w2)
    return TruthPart(mode2=foh(A2, B2, h))


def check(p: Params, *, nyquist_hz: float, **_) -> list[tuple[str, str]]:
    if not p.resonance_hz < nyquist_hz:
        return [("resonance_hz", f"{p.resonance_hz:g} Hz must be below Nyquist (daq.sample_rate_hz / 2 = {nyquist_hz:g} Hz)")]
    return []


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """Notch on the reference; its low-frequency delay is a side effect: aimed ahead by it."""
    notch = ctx.ec.resonance_notch(p.resonance_hz, p.resonance_zeta)
    return BoardPart(reference_filter=notch, preview=ctx.ec.group_delay(notch))


def from_result(r: SecondResonance, *, static_gain: float, rate_hz: float) -> dict:
    return {"resonance_hz": r.resonance_hz, "resonance_zeta": r.zeta, "resonance_gain": r.gain}


def describe(p: Params) -> str:
    return f"second mode {p.resonance_hz:.5g} Hz, damping {p.resonance_zeta:.3g}, gain {p.resonance_gain:.3g} of the first"


def random(rng) -> dict:
    return {"resonance_hz": float(rng.uniform(2500, 4000)), "resonance_zeta": float(rng.uniform(0.01, 0.04)),
            "resonance_gain": float(rng.uniform(0.05, 0.15))}
