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
from ._fit import QUASI_STATIC_REASON, EffectFit, NLParam, bounds, grid_best  # noqa: F401  (the fit side, below)

NAME = "drift"
side = "displacement"
library = True
fit_optional = True   # the estimator needs nothing from a fit: a diagnosis without its Result still builds it


class Params(Strict):
    name: Literal["drift"] = Field(..., description="effect [-]")
    drift_walk: float = Field(0.0, ge=0, description="random-walk drift intensity [m/sqrt(s)]")
    drift_quadratic: float = Field(0.0, description="quadratic thermal drift reached at the end [m]")
    drift_bandwidth_hz: float = Field(2.0, gt=0, description="closed loop: bandwidth of the drift estimator [Hz]")
    # CALIBRATION: a 3-sigma test of the assumed interferometer bias walk (observer.q_x1b): a walk realisation
    # stays within it at a given time with probability 99.7 %; the typical drift (30 nm at the end of table4's
    # 3 s run) leaves it at ~2 s on table4's seed (the walk there runs against it)
    drift_gate_sigma: float = Field(3.0, ge=0, description="closed loop: the drift estimate acts beyond this many "
                                    "standard deviations of the assumed bias walk since the quiet segment [-]")
    # CALIBRATION: half a sigma from no correction to the whole estimate, so the gate opens without a step
    drift_gate_width: float = Field(0.5, gt=0, description="closed loop: standard deviations from the gate's "
                                    "start to the whole estimate [-]")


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
    filters' lag (at 1 Hz): the estimator predicts that far ahead. The residual holds the
    interferometer's bias walk as well as stage drift (the two cannot be told apart from x_meas): the
    estimate is passed on only beyond drift_gate_sigma standard deviations of the walk the board
    assumes (its observer's q_x1b since the quiet segment), else it would move the stage by the walk."""
    lead = (ctx.computation_delay + 0.5) * ctx.T + ctx.lag(1.0)
    return BoardPart(DE=ctx.ec.pack_drift(p.drift_bandwidth_hz, lead, ctx.bias_walk, ctx.quiet,
                                          p.drift_gate_sigma, p.drift_gate_width))


def frequencies(p: Params) -> list[tuple[str, float, str]]:
    """The drift estimator's bandwidth, realised by the board."""
    return [("drift_bandwidth_hz", p.drift_bandwidth_hz, "board")]


def from_result(r: Drift, *, static_gain: float, rate_hz: float) -> dict:
    """The estimator needs no parameter from the fit."""
    return {}


def describe(p: Params) -> str:
    return (f"thermal drift {p.drift_quadratic * 1e9:.3g} nm (quadratic, at the end) plus a random walk "
            f"{p.drift_walk * 1e9:.3g} nm/sqrt(s); estimator bandwidth {p.drift_bandwidth_hz:g} Hz, acting beyond "
            f"{p.drift_gate_sigma:g} sigma of the assumed bias walk")


def random(rng) -> dict:
    # thermal drift: smooth (tens of nm over the record) plus a slow random walk
    return {"drift_walk": float(rng.uniform(0.5e-9, 2e-9)),
            "drift_quadratic": float(rng.choice([-1, 1]) * rng.uniform(10e-9, 50e-9))}


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

def drift_basis(t: np.ndarray, knots: int):
    """Piecewise-linear drift: hat functions on ``knots`` + 1 equally spaced knots, the first dropped
    (the constant is the sensor bias, fitted separately) [-]; a sparse (n, knots) CSR matrix
    (each point lies on two hats)."""
    from scipy import sparse

    s = (t - t[0]) / max(t[-1] - t[0], 1e-12) * knots
    # hat j is 1 - |s - j| on [j - 1, j + 1]: point i has 1 - frac on hat idx, frac on hat idx + 1
    idx = np.minimum(np.floor(s).astype(int), knots - 1)
    frac = s - idx
    rows = np.arange(len(t))
    left = idx >= 1
    r = np.r_[rows[left], rows]
    c = np.r_[idx[left] - 1, idx]
    v = np.r_[1.0 - frac[left], frac]
    return sparse.csr_matrix((v, (r, c)), shape=(len(t), knots))


DRIFT_MAX_KNOTS = 48      # over all records: the linear solve grows with their square
# CALIBRATION: an end hat with less than this share of its weight (sum of squares) on the identification blocks is
# not fitted but continues the slope of the segment before it. The end hat spans the last block alone: its share
# is ~1 (an identification block) or ~0 (a validation block: its value was free, 789 nm on a drift-only record,
# 123 nm of validation residual, answered unexplained; issue 22); any value in (0.05, 0.95) ties the same hats
END_HAT_MIN_IDENT_SHARE = 0.25


def _end_hat_unseen(B, ident: np.ndarray, d: int) -> bool:
    """Does the last of the ``d`` hat functions B hold too little of its weight on the identification samples?"""
    if d < 2:
        return False
    last = B[:, d - 1]
    w = float(last.multiply(last).sum())
    return float(last[ident].multiply(last[ident]).sum()) < END_HAT_MIN_IDENT_SHARE * w


def _tie_end(B, d: int):
    """The d hats with the last tied to the linear continuation v_d = 2 v_{d-1} - v_{d-2} (v_0 = 0, the
    sensor bias): d - 1 columns."""
    from scipy import sparse

    T = sparse.lil_matrix((d, d - 1))
    for j in range(d - 1):
        T[j, j] = 1.0
    T[d - 1, d - 2] = 2.0
    if d >= 3:
        T[d - 1, d - 3] = -1.0
    return (B @ T.tocsr()).tocsr()


class Fit(EffectFit):
    """Sensor drift: piecewise-linear hat functions in time (bases.drift_basis), an additive sensor
    effect. Knots at least one identification block apart (every hat spans a block) and one drive
    period apart (a function linear over each period cannot follow what repeats with the drive); a
    short record gets fewer, down to one straight line. A parent fit of a drifting record bends the
    hysteresis rate to follow the drift: the rate's start from a coarse grid with the drift in the model.
    An end hat over a validation block (no identification sample to fit it) continues the slope before it."""

    name = NAME
    max_nfev = 15

    def setup(self, pb):
        periods = pb.look.drive_periods_s if pb.look else []
        slowest = max(periods, default=0.0)
        degrees, tied = [], []    # tied: the end hat continues the last segment's slope (_tie_end)
        for rec, (r, L, s) in enumerate(zip(pb.runs, pb.blocks, pb.settle)):
            dur = r.t[-1] - r.t[s]
            spacing = max(L * r.T, slowest)
            d = int(min(DRIFT_MAX_KNOTS // len(pb.runs), max(1, round(dur / spacing))))
            sub = pb.subsets[rec]
            if sub is not None and len(sub.starts) > 1:      # every hat function's support holds a segment
                d = min(d, len(sub.starts) - 1)
            degrees.append(d)
            tied.append(_end_hat_unseen(self._hats(pb, rec, d), pb.ident[pb.slices[rec]], d))
        return {"degrees": degrees, "knot0": 0, "tied": tied}

    def chunk_data(self, data, rec):
        cols = [d - t for d, t in zip(data["degrees"], data["tied"])]
        return {"degrees": [data["degrees"][rec]], "knot0": data["knot0"] + int(sum(cols[:rec])),
                "tied": [data["tied"][rec]]}

    def k_added(self, pb):
        data = pb.data(self)
        return int(sum(data["degrees"]) - sum(data["tied"]))

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        _, lo, hi = pb.nominal_bounds()
        grid = []
        for g in np.r_[parent.nl[0], np.linspace(lo[0] + 0.5, hi[0] - 0.5, 9)]:
            s = parent.nl.copy()
            s[0] = g
            grid.append(s)
        return [(grid_best(pb, spec, grid, parent.extra), {})]

    def _hats(self, pb, rec: int, d: int):
        r, sub = pb.runs[rec], pb.subsets[rec]
        if sub is None:
            return drift_basis(r.t, d)
        # the hat functions of the whole source record, at the subset's times
        s = sub.source
        t_end = s.t[0] + s.T * (len(s.u) - 1)
        return drift_basis(np.r_[s.t[0], r.t, t_end], d)[1:-1]

    def _block(self, pb, rec: int, d: int):
        B = self._hats(pb, rec, d)
        return _tie_end(B, d) if pb.data(self)["tied"][rec] else B

    def sparse(self, pb):
        data = pb.data(self)
        if "block" not in data:
            # scipy.sparse here, not at the top: every command imports the effects (config), only diagnose fits
            from scipy.sparse import block_diag as sparse_block_diag

            data["block"] = sparse_block_diag([self._block(pb, rec, d) for rec, d in enumerate(data["degrees"])],
                                              format="csr")
        return data["block"], self.sparse_names(pb)

    def sparse_names(self, pb):
        data = pb.data(self)
        return [f"drift_knot{data['knot0'] + d}" for d in range(1, self.k_added(pb) + 1)]

    def leftover(self, r: Drift) -> tuple[float, str]:
        """A random walk between the knots departs from the straight line through them by a Brownian
        bridge, mean square sigma^2 dt / 6, and its knots' second differences have variance
        2 sigma^2 dt: the leftover's RMS is sqrt(var(second differences) / 12) [m] (a smooth drift's
        second differences are constant: 0). The first knot is the sensor bias (0)."""
        v = np.r_[0.0, np.asarray(r.knot_values, float)]
        if len(v) < 4:
            return 0.0, ""
        rms = float(np.sqrt(np.var(np.diff(v, 2)) / 12.0))
        return rms, "the drift's random walk between its knots (from their second differences):"

    def result(self, pb, f):
        names = iter(self.sparse_names(pb))
        data = pb.data(self)
        times, values = [], []
        for r, d, tie in zip(pb.runs, data["degrees"], data["tied"]):
            times += list(r.t[0] + (r.t[-1] - r.t[0]) * np.arange(1, d + 1) / d)
            v = [f.coef[next(names)] for _ in range(d - tie)]
            if tie:     # the tied end knot (_tie_end)
                v.append(2 * v[-1] - (v[-2] if len(v) >= 2 else 0.0))
            values += v
        return Result(knot_times=[float(v) for v in times], knot_values=[float(v) for v in values])


FIT = Fit()
