"""Sensor nonlinearity x + quadratic x^2 / 1 um of the measured position (a static map of the
reading). Not in the diagnosis library (``library = False``): `diagnose` must call a record with it
``unexplained`` (its static-function probe), never one of the library's effects. `simulate` only.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ._base import Strict, TruthPart

NAME = "sensor_quadratic"
side = "sensor"
library = False
SCALE = 1e-6   # the position the quadratic term is relative to [m]


class Params(Strict):
    name: Literal["sensor_quadratic"] = Field(..., description="effect [-]")
    quadratic: float = Field(0.0, description="sensor nonlinearity x + quadratic * x^2 / 1 um [-]")


TYPICAL = {"quadratic": 0.02}
Result = None


def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(sensor=lambda x: x + p.quadratic * x**2 / SCALE)


def describe(p: Params) -> str:
    return f"sensor nonlinearity x + {p.quadratic:.3g} x^2 / 1 um"


def random(rng) -> dict:
    return {"quadratic": float(rng.choice([-1, 1]) * rng.uniform(0.01, 0.03))}
