"""Creep: first-order creep elements on the actuator voltage, x_c = g sum_i k_i LP_tau_i(u_act) [m].

g is the stage's static gain on the reference's loop (b0bar K_q / a0bar, K_q of (19)); the form is
the usual linear creep model of piezo stages (a sum of first-order elements; Croft, Shed, Devasia,
"Creep, hysteresis, and vibration compensation for piezoactuators", J. Dyn. Sys. Meas. Control 123,
2001). Compensation: the inverse creep operator on the reference, and the creep model subtracted in
the b0bar regression of section 6.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from pydantic import Field, model_validator

from ._base import BoardContext, BoardPart, Problems, Strict, TruthPart, unit

NAME = "creep"
side = "mechanics"
library = True


class Params(Strict):
    """Creep elements; gains are fractions of the operating static gain b0bar K_q / a0bar."""

    name: Literal["creep"] = Field(..., description="effect [-]")
    creep_gains: list[float] = Field(default_factory=list, description="creep element gains, fraction of the static gain [-] (> -0.5)")
    creep_taus: list[float] = Field(default_factory=list, description="creep time constants [s] (> 0)")

    @model_validator(mode="after")
    def _creep(self) -> "Params":
        problems: list[tuple[str | None, str]] = []
        if len(self.creep_gains) != len(self.creep_taus):
            problems.append((None, "creep_gains and creep_taus need one entry per creep element"))
        if any(t <= 0 for t in self.creep_taus):
            problems.append(("creep_taus", "must be positive"))
        if any(g <= -0.5 for g in self.creep_gains):
            problems.append(("creep_gains", "must be above -0.5 (the creep inverse would not be stable)"))
        if problems:
            raise Problems(problems)
        return self


TYPICAL = {"creep_gains": [0.02, 0.015], "creep_taus": [0.3, 3.0]}
COMPENSATOR = "inverse creep operator on the reference; the creep model subtracted in the b0bar regression"


@dataclass(frozen=True, kw_only=True)
class Creep:
    """x_c = sum_i gains_i LP_taus_i(u): first-order creep elements on the actuator voltage."""

    name: ClassVar[str] = NAME
    gains: list[float] = unit("m/V")       # creep element gains on the actuator voltage
    taus: list[float] = unit("s")



Result = Creep   # what `diagnose` reports of this effect (diagnosis.json)

def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    """Elements (gain [m/V], tau [s]) with the stage's static gain ``gain`` [m/V]."""
    return TruthPart(creep=tuple((k * gain, tau) for k, tau in zip(p.creep_gains, p.creep_taus)))


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """Inverse creep operator on the reference; the creep model in the b0bar regression. Its phase
    lead is the compensation itself (it cancels the creep's lag): no preview."""
    inv = ctx.ec.creep_inverse(p.creep_gains, p.creep_taus)
    return BoardPart(DE=ctx.ec.pack_creep_model(p.creep_gains, p.creep_taus, ctx.T), reference_filter=inv)


def from_result(r: Creep, *, static_gain: float, rate_hz: float) -> dict:
    """Params fields from a fitted Result: gains [m/V] over the fitted small-loop static gain [m/V]."""
    if not static_gain:
        raise ValueError("diagnosis of 'creep' has a zero static gain")
    return {"creep_gains": [k / static_gain for k in r.gains], "creep_taus": list(r.taus)}


def describe(p: Params) -> str:
    els = ", ".join(f"{g:.4g} with tau {t:.4g} s" for g, t in zip(p.creep_gains, p.creep_taus))
    return f"creep elements (fraction of the static gain): {els}"


def random(rng) -> dict:
    """Physically plausible random parameters (undeclared-effect tests, benchmark)."""
    return {"creep_gains": list(rng.uniform(0.01, 0.03, 2)),
            "creep_taus": [float(rng.uniform(0.1, 0.5)), float(rng.uniform(1.5, 5.0))]}
