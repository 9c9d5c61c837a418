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

import numpy as np
from pydantic import Field, model_validator

from ._base import BoardContext, BoardPart, Problems, Strict, TruthPart, unit
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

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
COMPENSATOR = ("inverse creep operator online, its scale estimated by the board (Kalman filter of the creep beside "
               "b0bar W(s) q and the bias walk, gated); the creep model subtracted in the b0bar regression")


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
    """The inverse creep operator online: the controllers aim at y_r minus the creep model of the
    applied voltage at a scale the board estimates from the interferometer and the charge (from the
    diagnosed 1, bounded to [0, 3], gated against the assumed bias walk: control/effect_compensation
    pack_creep_model); the creep model in the b0bar regression. Its phase lead is the compensation
    itself (it cancels the creep's lag): no preview."""
    return BoardPart(DE=ctx.ec.pack_creep_model(p.creep_gains, p.creep_taus, ctx.T, walk=ctx.bias_walk,
                                                quiet=ctx.quiet))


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


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

def creep_bank(T: float, durations, *, per_decade: int = 1, decades: tuple[int, int] = (-3, 3),
               min_samples: float = 3.0, max_records: float = 1.0) -> list[float]:
    """Time constants [s] of the diagnosis's fixed creep bank: log-spaced, ``per_decade`` per decade
    from 10^decades[0] to 10^decades[1] s (1 ms .. 1000 s), restricted to those a record of sample
    period T [s] resolves: at least ``min_samples`` samples and at most ``max_records`` times the
    longest record's duration [s]. Fixed, so no two elements can collapse onto one value."""
    n = (decades[1] - decades[0]) * per_decade + 1
    taus = np.logspace(decades[0], decades[1], n)
    longest = max(durations)
    return [float(t) for t in taus if min_samples * T <= t <= max_records * longest]


CREEP_MIN_SAMPLES = 3.0   # the creep bank's fastest time constant: this many samples
CREEP_PER_DECADE = 2      # elements of the creep bank per decade of time constant
# calibration: the bank's slowest time constant, at most this many times the longest record. A creep
# slower than the record still shows the start of its rise (the bank starts at rest on u[0]); at 1x a
# 3.7 s element on a 2 s record (test_diagnose_stages) was fitted better by drift than by the signed bank
CREEP_MAX_RECORDS = 3.0
CREEP_JOINT_NFEV = 8      # evaluations of the joint refinement of the parent's parameters with the creep bank


class Fit(EffectFit):
    """Creep: a fixed log-spaced bank of first-order elements on u, CREEP_PER_DECADE per decade from
    1 ms to 1000 s (those between CREEP_MIN_SAMPLES samples and CREEP_MAX_RECORDS x the longest record: creep_bank),
    x_c = sum_i g_i u / (1 + s tau_i); gains linear, of the static gain's sign (or 0: a creeping stage
    keeps moving the way it was driven, a Kelvin-Voigt chain's elements all relax one way; Croft et al.
    2001): solved exactly by problem.signed_solve. A free-sign bank is a generic slow filter (it fitted
    sensor drift, a half-sample timing error and high modes, issue 22's blind sets). Every element is
    counted in k, also those the constraint holds at 0: which are active is chosen by the data (their
    count is the constrained fit's degrees of freedom only on average, Meyer & Woodroofe 2000), and a k
    fixed by the bank keeps a child's BIC comparable with its parent's."""

    name = NAME
    flexible = True
    signed_gains = True
    max_nfev = CREEP_JOINT_NFEV

    def setup(self, pb):
        return {"taus": creep_bank(pb.T, [r.t[-1] - r.t[0] for r in pb.runs],
                                         min_samples=CREEP_MIN_SAMPLES, per_decade=CREEP_PER_DECADE,
                                         max_records=CREEP_MAX_RECORDS)}

    def admissible(self, pb):
        return None if pb.data(self)["taus"] else "no creep time constant between 3 samples and the record's length"

    def guess(self, pb, parent, b):
        return [(parent.nl.copy(), {})]

    def k_added(self, pb):
        return len(pb.data(self)["taus"])

    def shared_columns(self, pb, rec, v, ctx):
        taus = pb.data(self)["taus"]
        return pb.cached(("creep", rec), lambda: np.stack([pb.lowpass_u(rec, tau) for tau in taus], axis=1))

    def shared_names(self, pb):
        return [f"creep_gain_{j + 1}" for j in range(len(pb.data(self)["taus"]))]

    determined_gains = shared_names

    def params(self, pb, v, extra):
        return {f"creep_tau_{j + 1}": tau for j, tau in enumerate(pb.data(self)["taus"])}

    def result(self, pb, f):
        taus = pb.data(self)["taus"]
        return Result(gains=[f.coef[f"creep_gain_{j + 1}"] for j in range(len(taus))], taus=list(taus))


FIT = Fit()
