"""Drift: slow thermal drift of the stage, not caused by the input: a quadratic reaching
drift_quadratic at the end plus a random walk of intensity drift_walk [m/sqrt(s)], added to x.

Compensation: a critically damped tracking estimator of the drift on the residual of the board's
model x_meas - b0bar W(s) q_meas (W(s) of (6)); the controllers track y_r minus its prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ._base import BoardContext, BoardPart, Strict, TruthPart, unit

NAME = "drift"
side = "displacement"
library = True
fit_optional = True   # the estimator needs nothing from a fit: a diagnosis without its Result still builds it


class Params(Strict):
    name: Literal["drift"] = Field(..., description="effect [-]")
    drift_walk: float = Field(0.0, ge=0, description="random-walk drift intensity [m/sqrt(s)]")
    drift_quadratic: float = Field(0.0, description="quadratic thermal drift reached at the end [m]")
    drift_bandwidth_hz: float = Field(2.0, gt=0, description="closed loop: bandwidth of the drift estimator [Hz]")


TYPICAL = {"drift_walk": 1e-9, "drift_quadratic": 30e-9}
COMPENSATOR = ("tracking estimator of the drift on the residual x_meas - b0bar W(s) q_meas; the controllers track "
               "y_r minus it (a sensor bias walk cannot be told from stage drift: it stays)")


@dataclass(frozen=True, kw_only=True)
class Drift:
    name: ClassVar[str] = NAME
    knot_times: list[float] = unit("s")     # piecewise-linear drift, per record concatenated
    knot_values: list[float] = unit("m")



Result = Drift   # what `diagnose` reports of this effect (diagnosis.json)

def displacement(p: Params, n: int, h: float, rng: np.random.Generator) -> np.ndarray:
    """drift_quadratic (t/t_end)^2 plus the random walk, on n nodes of step h [s] [m]."""
    t = np.arange(n) * h
    walk = np.cumsum(rng.standard_normal(n)) * p.drift_walk * math.sqrt(h)
    walk -= walk[0]
    return walk + p.drift_quadratic * (t / max(t[-1], h)) ** 2


def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(disturbance=lambda n, hh, rng: displacement(p, n, hh, rng))


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """The command acts (delay + 1/2) samples later and the residual is seen through the board's
    filters' lag (at 1 Hz): the estimator predicts that far ahead."""
    lead = (ctx.computation_delay + 0.5) * ctx.T + ctx.lag(1.0)
    return BoardPart(DE=ctx.ec.pack_drift(p.drift_bandwidth_hz, lead))


def from_result(r: Drift, *, static_gain: float, rate_hz: float) -> dict:
    """The estimator needs no parameter from the fit."""
    return {}


def describe(p: Params) -> str:
    return (f"thermal drift {p.drift_quadratic * 1e9:.3g} nm (quadratic, at the end) plus a random walk "
            f"{p.drift_walk * 1e9:.3g} nm/sqrt(s); estimator bandwidth {p.drift_bandwidth_hz:g} Hz")


def random(rng) -> dict:
    # thermal drift: smooth (tens of nm over the record) plus a slow random walk
    return {"drift_walk": float(rng.uniform(0.5e-9, 2e-9)),
            "drift_quadratic": float(rng.choice([-1, 1]) * rng.uniform(10e-9, 50e-9))}
