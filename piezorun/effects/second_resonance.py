"""Second resonance: a lightly damped mode driven by the same charge as the first (6),
x_2 = k2 b0bar/a0bar w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) q [m] (K_q of (19) in the static gain).

Compensation: a notch at the mode on the reference, aimed ahead by its low-frequency group delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from ..lti import foh, positions, state_space
from ._base import BoardContext, BoardPart, Strict, TruthPart, unit
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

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


def frequencies(p: Params) -> list[tuple[str, float, str]]:
    """The mode is sampled by the board (its notch) and resolved by the record: below Nyquist."""
    return [("resonance_hz", p.resonance_hz, "board")]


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


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

def mode(x_in: np.ndarray, h: float, f_hz: float, zeta: float, every: int = 1, hold: bool = False,
         columns: int | None = None, lead: float = 0.0) -> np.ndarray:
    """Unit-DC-gain second-order mode w^2/(s^2 + 2 zeta w s + w^2) applied to a grid signal (FOH, exact;
    ``hold``: ZOH, a held staircase), starting at rest on its first value; every ``every``-th grid point,
    ``lead`` [grid steps, < 1] after it. x_in may hold several columns (``columns``: its first that many only)."""
    w = 2 * math.pi * f_hz
    A, B = state_space(w * w, 2 * zeta * w, w * w)
    X = np.asarray(x_in, dtype=float)
    cols = X if X.ndim == 2 else X[:, None]
    m = cols.shape[1] if columns is None else columns
    out = positions(A, B, h, cols, np.array([cols[0, :m], np.zeros(m)]), every, hold=hold, columns=m, lead=lead)
    return out if X.ndim == 2 else out[:, 0]


MODE2_MIN_RATIO = 1.25    # the second mode at least this many times the first resonance
MODE2_PHYSICAL_FS = 2.0   # ... and at most this many times the sample rate (the fine grid's Nyquist at fine = 4)


class Fit(EffectFit):
    """A second mode w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) on the charge (its u and h1 columns), above the
    first; searched below F_MAX_FS fs, physically up to MODE2_PHYSICAL_FS fs (a mode above 0.45 fs
    still shapes the sampled response); coarse grid in frequency (the cost is multimodal)."""

    name = NAME
    stage_first = True
    hold_rate = True
    max_nfev = 25
    refits_nuisances = True   # its gain and phase near 0.45 fs are what the timing and the low-pass shape

    def admissible(self, pb):
        return QUASI_STATIC_REASON if pb.quasi_static else None

    def nl_params(self, pb):
        return [NLParam("resonance2_hz"), NLParam("resonance2_zeta")]

    def k_added(self, pb):
        return 4

    def bounds(self, pb, parent):
        fs = 1.0 / pb.T_min    # the fastest record's rate (records may differ)
        f1 = parent.params.get("resonance_hz", pb.f_bounds[0])
        f_lo, f_hi = MODE2_MIN_RATIO * f1, max(pb.F_MAX_FS * fs, 1.01 * MODE2_MIN_RATIO * f1)
        return bounds(np.log([f_lo, 1e-3]), np.log([f_hi, 0.5]), np.log([f_lo, 1e-4]),
                  np.log([max(MODE2_PHYSICAL_FS * fs, f_hi), 1.0]))

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        grid = [np.r_[parent.nl, math.log(f), math.log(0.02)] for f in np.geomspace(np.exp(b.lo[0]), np.exp(b.hi[0]), 10)]
        return [(grid_best(pb, spec, grid, parent.extra), {})]

    def shared_columns(self, pb, rec, v, ctx):
        f2, z2 = float(np.exp(v[0])), float(np.exp(v[1]))
        a, drive, width = ctx["a"], ctx["drive"], ctx["width"]
        C = pb.charge(a, drive, rec, width)
        h = pb.runs[rec].T / pb.fine
        return pb.cached(("mode", rec, a, drive, width, f2, z2, pb.aa), lambda: mode(C, h, f2, z2, pb.fine, drive.hold, columns=2,
                                                                                    lead=drive.lead))

    def shared_names(self, pb):
        return ["mode2_u", "mode2_h1"]

    determined_gains = shared_names

    def params(self, pb, v, extra):
        return {"resonance2_hz": float(np.exp(v[0])), "resonance2_zeta": float(np.exp(v[1]))}

    def result(self, pb, f):
        c, p = f.coef, f.params
        _, a0bar, _ = pb.mech(f.nl)
        return Result(resonance_hz=p["resonance2_hz"], zeta=p["resonance2_zeta"],
                               # the mode has unit DC gain, W(s) has 1/a0bar: the ratio of static gains
                               gain=c["mode2_u"] * a0bar / c["b0bar*c"] if c["b0bar*c"] else math.nan,
                               gain_c=c["mode2_u"], gain_b=c["mode2_h1"])


FIT = Fit()
