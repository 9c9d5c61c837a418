"""Rate-dependent hysteresis: the loop widens with the drive rate, a rate term in the width of the
Coleman-Hodgdon (Duhem) model (15): dq_h/dt = -b (1 + w |v|) v - a q_h |v|, v = du_act/dt, w [s/V]
(plant/hysteresis.rate_b); w = 0 is the paper's (15). Rate-dependent hysteresis models of piezo
stages are surveyed in Gu, Zhu, Su, Ding, Fatikow, "Modeling and control of piezo-actuated
nanopositioning stages: a survey", IEEE Trans. Autom. Sci. Eng. 13(1), 2016. (A lag before the
operator, q = c u + q_h(LP(u)), was tried first: with q_h's negative slope it narrows the loop.)

Physical bound: the stage stays passive (dq/du > 0 on every branch, section 2.3) only while
b (1 + w |du/dt|_max) <= c / 2 over the drive; a config beyond it is refused.

Compensation: the hysteresis compensator (27)-(31) with b at the board's own |du*/dt|, the rate term
known to the identification of (8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ._base import BoardContext, BoardPart, Strict, TruthPart, unit
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

NAME = "rate_dependent_hysteresis"
side = "charge"
library = True
board_prefilter = True   # its compensator takes the board's one prefilter block (PF)


class Params(Strict):
    name: Literal["rate_dependent_hysteresis"] = Field(..., description="effect [-]")
    rate_width: float = Field(2e-4, ge=0, le=1e-2, description=(
        "rate term of the width of (15) [s/V], b -> b (1 + rate_width |du/dt|); 0 = rate independent; "
        "refused unless b (1 + rate_width |du/dt|_max) <= c / 2 over the configured drive (a passive stage)"))


TYPICAL = {"rate_width": 2e-4}
COMPENSATOR = ("the hysteresis compensator on the rate-aware model: the width of (15) at the "
               "board's own du*/dt, and the rate term known to the identification of (8) (no "
               "effect without hysteresis compensation; on the triangle scan |du/dt| is constant, "
               "so b (1 + w |du/dt|) is one constant b that the nominal board's online "
               "identification absorbs as well)")


@dataclass(frozen=True, kw_only=True)
class RateDependentHysteresis:
    """A rate term in the width of (15): b -> b (1 + width |du/dt|)."""

    name: ClassVar[str] = NAME
    width: float = unit("s/V")



Result = RateDependentHysteresis   # what `diagnose` reports of this effect (diagnosis.json)

def passive_limit(b_over_c: float, du_max: float) -> float:
    """Largest rate_width [s/V] with b (1 + w du_max) <= c / 2 (b/c of (15) [-], du_max [V/s])."""
    return (0.5 / b_over_c - 1.0) / du_max if du_max > 0 else float("inf")


def check(p: Params, *, b_over_c: float, du_max: float, **_) -> list[tuple[str, str]]:
    lim = passive_limit(b_over_c, du_max)
    if p.rate_width > lim:
        return [("rate_width", f"{p.rate_width:g} s/V makes the stage active: b (1 + w |du/dt|) must stay below c / 2 "
                               f"over the drive (|du/dt| up to {du_max:.4g} V/s, b/c = {b_over_c:.4g}): at most {lim:.4g} s/V")]
    return []


def truth(p: Params, *, stage, gain: float, h: float) -> TruthPart:
    return TruthPart(rate_width=p.rate_width)


def compensator(p: Params, ctx: BoardContext) -> BoardPart:
    """The hysteresis compensator on the rate-aware model (the model's rate term of the width of (15))."""
    return BoardPart(PF=ctx.ec.pack_rate_hysteresis(p.rate_width))


def from_result(r: RateDependentHysteresis, *, static_gain: float, rate_hz: float) -> dict:
    return {"rate_width": r.width}


def describe(p: Params) -> str:
    return f"width of (15) b (1 + w |du/dt|), w = {p.rate_width * 1e6:.4g} us/V"


def random(rng) -> dict:
    return {"rate_width": float(rng.uniform(0.3e-4, 1e-4))}


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

RATE_BOUNDS = (1e-3, 3.0)  # w |du/dt| at the records' typical rate within these (search)
RATE_PHYSICAL = (1e-4, 10.0)  # ... and within these (physical: a widening of the loop by 0.01 % .. 10x)
RATE_QUANTILE = 0.9       # the typical rate: this quantile of |du/dt| over the samples


class Fit(EffectFit):
    """A rate term in the width of (15): b (1 + w |du/dt|), w searched in log around the records'
    typical rate (RATE_QUANTILE of |du/dt|), from the best of a coarse grid."""

    name = NAME
    stage_first = True
    max_nfev = 25

    def setup(self, pb):
        # |du/dt| of each record at its own sample time (records of one unit may differ in rate)
        v = float(np.quantile(np.abs(np.concatenate([np.diff(r.u) / r.T for r in pb.runs])), RATE_QUANTILE))
        return {"rate": max(v, 1e-12)}

    def nl_params(self, pb):
        return [NLParam("rate_width")]

    def bounds(self, pb, parent):
        v = pb.data(self)["rate"]
        return bounds([math.log(RATE_BOUNDS[0] / v)], [math.log(RATE_BOUNDS[1] / v)],
                  [math.log(RATE_PHYSICAL[0] / v)], [math.log(RATE_PHYSICAL[1] / v)])

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        grid = [np.r_[parent.nl, g] for g in np.linspace(b.lo[0], b.hi[0], 7)]
        return [(grid_best(pb, spec, grid, parent.extra), {})]

    def width(self, pb, v):
        return float(np.exp(v[0]))

    def params(self, pb, v, extra):
        return {"rate_width": float(np.exp(v[0]))}

    def result(self, pb, f):
        return Result(width=f.params["rate_width"])


FIT = Fit()
