"""Periodic disturbance: mains pickup, sum_k A_k sin(2 pi k f0 t + phi_k) [m] added to x, phases
random per run.

Compensation: a harmonic LMS estimator of the hum (plus a slow offset) on the residual
x_meas - b0bar W(s) q_meas (W(s) of (6)); the controllers track y_r minus its prediction at the actuator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ._base import BoardContext, BoardPart, Int, Strict, TruthPart, unit

NAME = "periodic_disturbance"
side = "displacement"
library = True


class Params(Strict):
    name: Literal["periodic_disturbance"] = Field(..., description="effect [-]")
    pickup_hz: float = Field(50.0, gt=0, description="mains frequency [Hz]")
    pickup_amplitudes: list[float] = Field(default_factory=list, description="pickup amplitude per harmonic [m]")
    pickup_harmonics: Int = Field(3, ge=1, le=8, description="closed loop: harmonics of the pickup estimator [-]")
    pickup_bandwidth_hz: float = Field(2.0, gt=0, description="closed loop: convergence bandwidth of the pickup estimator [Hz]")


TYPICAL = {"pickup_hz": 50.2, "pickup_amplitudes": [3e-9, 1e-9, 0.5e-9]}
COMPENSATOR = ("harmonic LMS estimator of the hum on the residual x_meas - b0bar W(s) q_meas; the "
               "controllers track y_r minus its prediction at the actuator")


@dataclass(frozen=True, kw_only=True)
class PeriodicDisturbance:
    name: ClassVar[str] = NAME
    pickup_hz: float = unit("Hz")
    amplitudes: list[float] = unit("m")     # per harmonic (first record)
    phases: list[float] = unit("rad")



Result = PeriodicDisturbance   # what `diagnose` reports of this effect (diagnosis.json)

def periodic(t: np.ndarray, f0: float, amplitudes, phases) -> np.ndarray:
    """Mains pickup sum_k A_k sin(2 pi k f0 t + phi_k) [m]."""
    out = np.zeros(len(t))
    for k, (a, p) in enumerate(zip(amplitudes, phases), start=1):
        out += a * np.sin(2 * np.pi * k * f0 * t + p)
    return out


def displacement(p: Params, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """The hum with random phases on n nodes of step h [s] [m]."""
    t = np.arange(n) * h
    phases = rng.uniform(0, 2 * np.pi, len(p.pickup_amplitudes))
    return periodic(t, p.pickup_hz, p.pickup_amplitudes, phases)


def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(disturbance=lambda n, hh, rng: displacement(p, n, hh, rng))


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """Predicts (delay + 1/2) samples plus the board's filters' lag at the mains frequency ahead."""
    lead = (ctx.computation_delay + 0.5) * ctx.T + ctx.lag(p.pickup_hz)
    return BoardPart(DE=ctx.ec.pack_pickup(p.pickup_hz, p.pickup_harmonics, p.pickup_bandwidth_hz, ctx.T, lead))


def from_result(r: PeriodicDisturbance, *, static_gain: float, rate_hz: float) -> dict:
    """The estimator's frequency is the fitted one."""
    return {"pickup_hz": r.pickup_hz}


def describe(p: Params) -> str:
    amps = ", ".join(f"{a * 1e9:.3g}" for a in p.pickup_amplitudes)
    return (f"mains hum at {p.pickup_hz:.5g} Hz, harmonics {amps} nm; estimator: {p.pickup_harmonics} harmonics, "
            f"{p.pickup_bandwidth_hz:g} Hz")


def random(rng) -> dict:
    return {"pickup_hz": float(rng.choice([50.0, 60.0]) + rng.uniform(-0.3, 0.3)),
            "pickup_amplitudes": [float(rng.uniform(1e-9, 4e-9)), float(rng.uniform(0, 1.5e-9)),
                                  float(rng.uniform(0, 1e-9))]}
