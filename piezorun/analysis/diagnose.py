"""`piezorun diagnose`: fit the paper's model to measured runs, test the residual, find the missing effect.

1. First look (analysis/frequency_response.py): the record's own frequency response (or ARX
   poles on its sharp parts) gives the first resonance, its damping and the static gain. The
   nonlinear search starts there, within physical bounds (F_MIN_HZ .. 0.45 fs, damping
   ZETA_BOUNDS, the hysteresis rate over A_DECADES decades around 1 / the drive's range); the
   paper's tables are not used. When the first look sees no resonance, the mechanics are still
   tried from a coarse grid in f1: they count as identified only if the time-domain fit
   determines f1 (relative standard error <= IDENTIFIED_REL, not at a bound) and beats the
   quasi-static model by the BIC margin. Otherwise (drive far below the resonance and no sharp
   steps), or with a sample rate below 2.5x the resonance, the quasi-static model (static gain x
   hysteresis (15), behind the first mode's low-frequency lag a1/a0bar) is fitted, and the
   diagnosis says so.
2. Nominal fit of (6) + (15) + sensor offset by variable projection: the hysteresis rate a, the
   first resonance f1 and its damping zeta searched (least squares; a0bar = (2 pi f1)^2,
   a1 = 2 zeta 2 pi f1), the products b0bar c, b0bar b, b0bar q_h0 and the offset solved linearly
   (analysis/model.py). Several records of one unit share every parameter except their
   offsets and initial hysteretic charge. A parameter ending within 1 % of a bound is listed
   (``at_bound``); one whose relative standard error exceeds IDENTIFIED_REL is listed as not
   identified by the record.
3. Segments: alternating identification / validation blocks whose length is incommensurate with
   the drive's periods found in u (analysis/validation.py), so both sets see every phase.
4. For each effect of plant/effects.py the augmented model is fitted jointly with the nominal
   parameters and scored by the validation BIC, N ln(RSS/N) + k ln N (k: parameters added).
   A candidate is refused (``rejected``) when a parameter sits at a bound, when its linear
   coefficients nearly cancel (columns CANCEL_MAX times larger than the model they sum to),
   when its Jacobian is rank-deficient at the optimum (one of the effect's searched parameters,
   or all of its gains, with relative standard error above 1), or when its effect lies within the nominal model's tangent space
   (less than OUTSIDE_MIN of its change to the model cannot be made by changing the nominal
   parameters). On a quasi-static record a second mode or a drive lag cannot be told from the
   first mode's own low-frequency lag: those candidates are not fitted (listed as rejected).
   Creep is a fixed log-spaced bank of first-order elements (CREEP_PER_DECADE per decade, 1 ms .. 1000 s, those
   between CREEP_MIN_SAMPLES samples and the longest record's length: analysis/bases.creep_bank),
   its gains solved linearly and counted one parameter each; rate-dependent hysteresis is a rate
   term w of the width of (15), b (1 + w |du/dt|), searched in log within RATE_BOUNDS of the
   records' typical rate.
5. The best admissible effect is taken only if its BIC gain is significant and its residual is
   either consistent with the noise floor or at least halved; ``none`` when the nominal residual
   is already at the noise floor (analysis/noise.py, per record from the record and the nominal
   residual: variation between periods, else the band above the excitation; RMS over records),
   ``unexplained`` otherwise, with where the residual lives (residual.describe_residual).
   ``unexplained`` too when two admissible effects are accepted with validation BICs within
   BIC_MIN_GAIN (the record cannot tell them apart), or when a static function of the model's
   displacement (fit_static_probe: a sensor or actuator nonlinearity, not in the library) explains
   the residual better than every admissible effect.
6. The start-up transient (validation.settle_samples: a start that rings the stage, which a model
   started at rest with the drive, or the quasi-static one, does not contain) is in neither set.
7. Long records (more than LONG_SAMPLES samples; shorter ones are fitted whole, as above): the
   first look, the fits (2, 4), the noise floor, the degeneracy tests and the residual's
   description use SEGMENTS segments of FIT_SAMPLES / SEGMENTS samples spread evenly from the
   record's start to its end (:func:`long_subset`). Each later segment starts with WARMUP_S in
   neither set (the mechanics, a second mode and the amplifier forget the jump there) and has its
   own initial hysteretic charge (exact for a fixed a); offset, drift knots and pickup are the
   record's, and the creep's low-pass runs over the whole record, so slow effects are seen over
   its whole length. The identification / validation blocks are the whole record's (chosen on its
   first LONG_SAMPLES). Then every candidate and the nominal model are run over ALL samples in
   chunks of EVAL_CHUNK with every fitted parameter held (:func:`whole_record`: each chunk after
   a warm-up over the previous one's last samples, the low-pass and hysteretic states carried
   over); the validation RSS, BIC and the decision (5) come from all
   samples. Time is linear in the length beyond the fixed cost of the fits; memory holds u, x
   and the nominal and chosen models (float32) of the record, plus bounded work.
"""

from __future__ import annotations

from typing import Callable

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import least_squares
from scipy.sparse import block_diag as sparse_block_diag
from scipy.sparse import diags as sparse_diag

from .. import lti
from . import bases
from ..plant.parameters import StageParams
from . import residual as rs
from .diagnosis import (
    ActuatorDynamics, AugmentedModel, Candidate, Creep, Diagnosis, Drift, PeriodicDisturbance,
    RateDependentHysteresis, RecordResidual, SecondResonance, StageModel,
)
from .frequency_response import F_MIN_HZ, QUASI_STATIC_RATIO, FirstLook, first_look
from .measured import MeasuredError, MeasuredRun
from .model import Drive, charge_basis, charge_columns, drive_path, mechanics
from .noise import noise_floor
from .validation import choose_block, phase_mismatch, settle_samples

NM = 1e9
NOMINAL = "nominal"
DYNAMIC, QUASI_STATIC = "dynamic", "quasi_static"
# decision thresholds (stated in the report)
BIC_MIN_GAIN = 25.0      # validation BIC improvement required to accept an effect
NOISE_FACTOR_NONE = 1.15  # nominal residual within this factor of the noise floor: "none"
NOISE_FACTOR_OK = 1.25    # augmented residual within this factor: consistent with noise
MIN_REDUCTION = 2.0       # or the augmented residual at least this many times smaller
# physical search bounds
F_MAX_FS = 0.45           # first resonance below this fraction of the sample rate
ZETA_BOUNDS = (1e-3, 2.0)
A_DECADES = 2.0           # hysteresis rate a within 10^+-A_DECADES of 1.5 / ptp(u)
LAG_BOUNDS = (1e-7, 0.05)  # quasi-static: the first mode's low-frequency lag a1 / a0bar [s]
AT_BOUND_REL = 0.01       # within 1 % of a bound
IDENTIFIED_REL = 5e-3     # relative standard error above which a parameter is "not identified"
# degenerate candidates
CANCEL_MAX = 20.0         # largest column contribution / model norm
CANCEL_OVER_NOMINAL = 3.0  # ... and this many times the nominal fit's own ratio
OUTSIDE_MIN = 0.05        # share of an effect's term outside the nominal tangent space
UNDETERMINED_REL = 1.0    # relative standard error of an effect parameter: not determined
# effects' search ranges from the record
CREEP_MIN_SAMPLES = 3.0   # the creep bank's fastest time constant: this many samples
CREEP_PER_DECADE = 2      # elements of the creep bank per decade of time constant
CREEP_JOINT_NFEV = 8      # evaluations of the joint refinement of the nominal parameters with the creep bank
RATE_BOUNDS = (1e-3, 3.0)  # rate-dependent hysteresis: w |du/dt| at the records' typical rate within these
RATE_QUANTILE = 0.9       # the typical rate: this quantile of |du/dt| over the samples


# long records (issue 14 item 10): fitted on a bounded subset, scored on every sample
LONG_SAMPLES = 400_000    # a record longer than this is fitted on a subset (shorter: whole, as always)
FIT_SAMPLES = 1 << 17     # samples of a long record the fit sees (its segments, warm-ups included)
SEGMENTS = 8              # segments spread evenly over a long record, the first at its start
WARMUP_S = 0.5            # [s] at each later segment's start, in neither set: the start transient dies out
EVAL_CHUNK = 1 << 19      # samples per chunk of the evaluation over the whole record
CACHE_BYTES = 256e6       # long records: bound of the design cache


@dataclass
class Fit:
    effect: str
    params: dict[str, float]
    coef: dict[str, float]
    model: np.ndarray            # model displacement over the whole record(s) [m]
    rss_val: float
    rms_val: float
    n_val: int
    k_added: int
    bic: float = 0.0
    nl: np.ndarray | None = None
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    jac: np.ndarray | None = None          # d(ident residual [nm]) / d(searched nl), at the optimum
    searched: slice = field(default_factory=lambda: slice(0))  # which nl entries the last search varied
    notes: list[str] = field(default_factory=list)


def _nbytes(v) -> int:
    """Bytes held by a cached design entry (arrays, or tuples of them)."""
    if isinstance(v, tuple):
        return sum(_nbytes(e) for e in v)
    return int(getattr(v, "nbytes", 0))


def _concat_runs(runs: list[MeasuredRun]) -> MeasuredRun:
    """One record of several, time continued (for plots and recordings of a multi-record diagnosis)."""
    if len(runs) == 1:
        return runs[0]
    ts, t0 = [], 0.0
    for r in runs:
        ts.append(r.t - r.t[0] + t0)
        t0 = ts[-1][-1] + r.T
    i = np.concatenate([r.i for r in runs]) if all(r.i is not None for r in runs) else None
    return MeasuredRun(Path(" + ".join(str(r.path) for r in runs)), np.concatenate(ts),
                       np.concatenate([r.u for r in runs]), np.concatenate([r.x for r in runs]), i,
                       [w for r in runs for w in r.warnings])


@dataclass
class Subset:
    """The samples of a long record the fit sees: segments [starts[j], stops[j]) of ``source``; the
    first ``warmup[j]`` samples of each are seen by neither set (the mechanics start there at rest),
    the identification / validation blocks of ``block`` samples are those of the whole record."""

    source: MeasuredRun
    starts: np.ndarray
    stops: np.ndarray
    warmup: np.ndarray
    block: int

    def index(self) -> np.ndarray:
        """Indices into the source of the subset's samples."""
        return np.concatenate([np.arange(a, b) for a, b in zip(self.starts, self.stops)])

    def run(self) -> MeasuredRun:
        """The subset as a record: its samples (copied) with their times in the whole record."""
        s, k = self.source, self.index()
        t = s.t[0] + s.T * k.astype(np.float64)
        return MeasuredRun(s.path, t, s.u[k], s.x[k], None if s.i is None else s.i[k], list(s.warnings),
                           sample_time=s.T, t_origin=s.t_origin, t_resolution=s.t_resolution)

    def used(self) -> np.ndarray:
        """Per subset sample: not in a warm-up."""
        return np.concatenate([np.arange(b - a) >= w for a, b, w in zip(self.starts, self.stops, self.warmup)])


class Problem:
    """The data, the segmentation and the design matrices of every candidate model (one or more records).

    ``subsets`` (one per record, or None for a record used whole): a record given as the samples of
    a :class:`Subset` (``runs[k]`` is then ``subsets[k].run()``). Its recursions run over the
    concatenated segments (the jumps between them die out in the warm-ups), each segment after the
    first gets its own initial hysteretic charge (the h0 column from its start: exact for fixed a),
    the offset, drift and pickup are the record's, and the creep's low-pass runs over the whole
    source record."""

    def __init__(self, runs, *, fine: int = 4, block: float | None = None, look: FirstLook | None = None,
                 quasi_static: bool = False, settle: list[int] | None = None,
                 subsets: list[Subset | None] | None = None, cache_bytes: float = math.inf):
        self.runs: list[MeasuredRun] = list(runs) if isinstance(runs, (list, tuple)) else [runs]
        self.subsets: list[Subset | None] = list(subsets) if subsets is not None else [None] * len(self.runs)
        self.cache_bytes = cache_bytes
        self.lowpass_state: dict = {}
        self.run = _concat_runs(self.runs)
        self.fine = fine
        self.T = self.runs[0].T
        self.quasi_static = quasi_static
        self.look = look
        lens = [len(r.t) for r in self.runs]
        self.offsets = np.r_[0, np.cumsum(lens)]
        self.slices = [slice(int(a), int(b)) for a, b in zip(self.offsets[:-1], self.offsets[1:])]
        periods = look.drive_periods_s if look else []
        ident, self.blocks, used = [], [], []
        for r, sub in zip(self.runs, self.subsets):
            n = len(r.t)
            if sub is not None:
                # the whole record's blocks, seen through the segments; warm-ups in neither set
                L = int(sub.block)
                self.blocks.append(L)
                u_ = sub.used()
                used.append(u_)
                ident.append(((sub.index() // L) % 2 == 0) & u_)
                continue
            dur = r.t[-1] - r.t[0]
            b = block or min(0.25, dur / 20)
            L_max = max(int(round(b / r.T)), 50)
            L_min = max(50, L_max // 8)
            L = choose_block(r.t, periods, min_block=L_min, max_block=L_max) if not block else L_max
            self.blocks.append(L)
            ident.append((np.arange(n) // L) % 2 == 0)
            used.append(np.ones(n, bool))
        self.ident = np.concatenate(ident)
        self.valid = ~self.ident
        if any(sub is not None for sub in self.subsets):
            self.valid &= np.concatenate(used)
        # the start-up transient (validation.settle_samples) is in neither set
        self.settle = list(settle) if settle else [0] * len(self.runs)
        for off, s in zip(self.offsets[:-1], self.settle):
            self.ident[off:off + s] = False
            self.valid[off:off + s] = False
        self.phase_mismatch = max((phase_mismatch(r.t[s:], m[s:], periods) for r, m, s in
                                   zip(self.runs, np.split(self.ident, self.offsets[1:-1]), self.settle)),
                                  default=0.0) if periods else float("nan")
        self.x = self.run.x
        du = np.ptp(np.concatenate([r.u for r in self.runs]))
        self.a_scale = 1.5 / max(du, 1e-12)
        fs = 1.0 / self.T
        self.f_bounds = (F_MIN_HZ, F_MAX_FS * fs)
        # drift knots at least one block apart: every hat function spans an identification block
        # (at most 48 knots over all records: the linear solve grows with their square)
        # and at least one drive period apart: a function linear over each period cannot follow what repeats
        # with the drive (a short record gets fewer knots, down to one straight line: no floor that would
        # break the spacing; the start-up transient, which hat functions would buy, is left out)
        self.drift_degrees = []
        slowest = max(periods, default=0.0)
        for r, L, s in zip(self.runs, self.blocks, self.settle):
            dur = r.t[-1] - r.t[s]
            spacing = max(L * r.T, slowest)
            d = int(min(48 // len(self.runs), max(1, round(dur / spacing))))
            sub = self.subsets[len(self.drift_degrees)]
            if sub is not None and len(sub.starts) > 1:      # every hat function's support holds a segment
                d = min(d, len(sub.starts) - 1)
            self.drift_degrees.append(d)
        self.drift_degree = int(sum(self.drift_degrees))
        # creep: a fixed log-spaced bank, CREEP_PER_DECADE elements per decade from 1 ms to 1000 s, restricted to
        # the time constants the records resolve (CREEP_MIN_SAMPLES samples .. the longest record)
        self.creep_taus = bases.creep_bank(self.T, [r.t[-1] - r.t[0] for r in self.runs],
                                           min_samples=CREEP_MIN_SAMPLES, per_decade=CREEP_PER_DECADE)
        # rate-dependent hysteresis: the rate term w of the width, b (1 + w |du/dt|), from RATE_BOUNDS
        # of the records' typical rate (RATE_QUANTILE of |du/dt| over the samples)
        v = float(np.quantile(np.abs(np.concatenate([np.diff(r.u) for r in self.runs])), RATE_QUANTILE)) / self.T
        v = max(v, 1e-12)
        self.rate_bounds = (RATE_BOUNDS[0] / v, RATE_BOUNDS[1] / v)
        self._cache: dict = {}
        self._drift = None

    # ----- parameters
    def nl_names(self) -> list[str]:
        return ["a", "lag"] if self.quasi_static else ["a", "resonance_hz", "zeta"]

    def mech(self, nl: np.ndarray) -> tuple[float, float, float]:
        """(a [1/V], a0bar [1/s^2], a1 [1/s]) from the search vector; quasi-static: (a, 1, lag [s])."""
        a = float(np.exp(nl[0]))
        if self.quasi_static:
            return a, 1.0, float(np.exp(nl[1]))
        w = 2 * math.pi * float(np.exp(nl[1]))
        return a, w * w, 2 * float(np.exp(nl[2])) * w

    @property
    def k_nominal(self) -> int:
        return len(self.nl_names())

    # ----- design
    def _cached(self, key, make):
        # a least-squares step varies one parameter at a time: the drive path depends on the
        # drive only, the charge basis on a too, the mechanics on a0bar, a1, a mode on its own
        # parameters. Least recently used first out (a fine-grid basis is tens of MB).
        v = self._cache.pop(key, None)
        if v is None:
            v = make()
            while self._cache and (len(self._cache) >= 16 * len(self.runs) or
                                   _nbytes(v) + sum(map(_nbytes, self._cache.values())) > self.cache_bytes):
                self._cache.pop(next(iter(self._cache)))
        self._cache[key] = v
        return v

    def lowpass_u(self, rec: int, tau: float) -> np.ndarray:
        """First-order low-pass (time constant tau [s]) of record ``rec``'s u at its samples; of a
        subset: over the whole source record (a slow creep element sees all of it)."""
        r, sub = self.runs[rec], self.subsets[rec]
        if sub is None:
            return lti.lowpass(r.u, r.T, tau)
        k0, y0 = self.lowpass_state.get((rec, tau), (0, float(sub.source.u[0])))
        if k0 > sub.starts[0]:
            k0, y0 = 0, float(sub.source.u[0])
        out, k, y = lti.lowpass_ranges(sub.source.u, sub.source.T, tau, np.asarray(sub.starts, np.int64),
                                       np.asarray(sub.stops, np.int64), k0, y0)
        self.lowpass_state[(rec, tau)] = (k, y)
        return out

    def segment_h0(self, rec: int, a: float, a0bar: float, a1: float, drive: Drive) -> np.ndarray:
        """(n_rec, segments - 1) columns W h0_j of a subset record: the decay exp(-a sum|du|) of the
        hysteretic charge of segment j >= 1 from its start, through the mechanics (zero elsewhere)."""
        sub = self.subsets[rec]
        n = len(self.runs[rec].t)
        lens = np.asarray(sub.stops) - np.asarray(sub.starts)
        offs = np.r_[0, np.cumsum(lens)]

        def make():
            _, V = self._cached(("drive", rec, drive), lambda: drive_path(self.runs[rec].u, self.runs[rec].T,
                                                                          self.fine, drive))
            h = self.runs[rec].T / self.fine
            out = np.zeros((n, len(lens) - 1))
            # the segments side by side (equal lengths: one pass of the mechanics for all of them)
            m = int(lens[1:].max())
            U = np.ones(((m - 1) * self.fine + 1, len(lens) - 1))
            for j in range(1, len(lens)):
                f0, f1 = offs[j] * self.fine, (offs[j + 1] - 1) * self.fine + 1
                np.exp(-a * (V[f0:f1] - V[f0]), out=U[:f1 - f0, j - 1])
                U[f1 - f0:, j - 1] = U[f1 - f0 - 1, j - 1]
            if self.quasi_static:
                Y = np.stack([lti.lowpass(np.ascontiguousarray(U[:, j]), h, a1)[::self.fine]
                              for j in range(U.shape[1])], axis=1)
            else:
                Y = mechanics(U, h, a0bar, a1, self.fine)
            for j in range(1, len(lens)):
                out[offs[j]:offs[j + 1], j - 1] = Y[:lens[j], j - 1]
            return out
        return self._cached(("segh0", rec, self.quasi_static, a, a0bar, a1, drive), make)

    def _drift_block(self, rec: int, d: int):
        r, sub = self.runs[rec], self.subsets[rec]
        if sub is None:
            return bases.drift_basis(r.t, d)
        # the hat functions of the whole source record, at the subset's times
        s = sub.source
        t_end = s.t[0] + s.T * (len(s.u) - 1)
        return bases.drift_basis(np.r_[s.t[0], r.t, t_end], d)[1:-1]

    def charge(self, a: float, drive: Drive = Drive(), rec: int = 0, width: float = 0.0) -> np.ndarray:
        """Fine-grid charge columns [u_act, h1, h0] of record ``rec`` (analysis/model.py), cached;
        width > 0 [s/V]: of rate-dependent hysteresis (b (1 + width |du/dt|), analysis/bases.py)."""
        r = self.runs[rec]
        path = self._cached(("drive", rec, drive), lambda: drive_path(r.u, r.T, self.fine, drive))
        if width > 0:
            return self._cached(("rate", rec, a, drive, width),
                                lambda: bases.rate_charge_columns(path[0], r.T / self.fine, width, a))
        return self._cached(("charge", rec, a, drive), lambda: charge_columns(*path, a))

    def _stage(self, rec: int, a: float, a0bar: float, a1: float, drive: Drive, width: float = 0.0) -> np.ndarray:
        """(n_rec, 3) columns W u, W h1, W h0 (quasi-static: u, h1, h0 at the samples)."""
        r = self.runs[rec]
        if self.quasi_static:
            # W(s) ~ (1 - s a1/a0bar) / a0bar below the resonance: the static gains behind the first
            # mode's low-frequency lag a1 / a0bar (the one mechanical quantity a slow record shows)
            def make():
                C = self.charge(a, drive, rec, width)
                h = r.T / self.fine
                return np.stack([lti.lowpass(np.ascontiguousarray(C[:, j]), h, a1)[::self.fine] for j in range(3)], axis=1)
            return self._cached(("qs", rec, a, a1, drive, width), make)
        h = r.T / self.fine
        return self._cached(("mech", rec, a, a0bar, a1, drive, width),
                            lambda: mechanics(self.charge(a, drive, rec, width), h, a0bar, a1, self.fine))

    def columns(self, effect: str, nl: np.ndarray, extra: dict):
        """(dense design (n, k), sparse design block or None, column names) over all records."""
        a, a0bar, a1 = self.mech(nl)
        k0 = self.k_nominal
        drive = Drive()
        if effect == "actuator_dynamics":
            drive = Drive(int(extra["delay"]), 1.0 / (2 * math.pi * float(np.exp(nl[k0]))))
        width = float(np.exp(nl[k0])) if effect == "rate_dependent_hysteresis" else 0.0
        R = len(self.runs)
        shared, own = [], []
        own_names_rec = []
        for rec, r in enumerate(self.runs):
            X = self._stage(rec, a, a0bar, a1, drive, width)
            sh = [X[:, :2]]
            ow = [X[:, 2:3], np.ones((len(r.t), 1))]
            seg_names = []
            if self.subsets[rec] is not None and len(self.subsets[rec].starts) > 1:
                H = self.segment_h0(rec, a, a0bar, a1, drive)
                ow.insert(1, H)
                seg_names = [f"b0bar*qh0@{j}" for j in range(1, H.shape[1] + 1)]
            if effect == "creep":
                sh.append(self._cached(("creep", rec), lambda: np.stack(
                    [self.lowpass_u(rec, tau) for tau in self.creep_taus], axis=1)))
            elif effect == "second_resonance":
                f2, z2 = float(np.exp(nl[k0])), float(np.exp(nl[k0 + 1]))
                C = self.charge(a, Drive(), rec)
                h = r.T / self.fine
                M = self._cached(("mode", rec, a, f2, z2), lambda: bases.mode(C[:, :2], h, f2, z2, self.fine))
                sh.append(M)
            elif effect == "periodic_disturbance":
                ow.append(bases.periodic_basis(r.t, float(nl[k0]), 3))
            elif effect == STATIC_PROBE:
                sh.append(extra["static"][rec])
            shared.append(np.concatenate(sh, axis=1))
            own.append(np.concatenate(ow, axis=1))
            own_names_rec.append(seg_names)
        names = ["b0bar*c", "b0bar*b"]
        if effect == "creep":
            names += [f"creep_gain_{j + 1}" for j in range(len(self.creep_taus))]
        elif effect == "second_resonance":
            names += ["mode2_u", "mode2_h1"]
        elif effect == STATIC_PROBE:
            names += ["static_P2", "static_P3"]
        own_names = ["b0bar*qh0", "x_offset"]
        if effect == "periodic_disturbance":
            own_names += [f"pickup_{'sin' if j % 2 == 0 else 'cos'}{j // 2 + 1}" for j in range(6)]
        if R == 1:
            X = np.concatenate([shared[0], own[0]], axis=1)
            names = names + own_names[:1] + own_names_rec[0] + own_names[1:]
        else:
            widths = [o.shape[1] for o in own]
            O = np.zeros((len(self.x), sum(widths)))
            cols = np.r_[0, np.cumsum(widths)]
            for rec, (sl, o) in enumerate(zip(self.slices, own)):
                O[sl, cols[rec]:cols[rec + 1]] = o
            X = np.concatenate([np.concatenate(shared, axis=0), O], axis=1)
            names = names + [f"{n}#{rec}" for rec in range(R)
                             for n in own_names[:1] + own_names_rec[rec] + own_names[1:]]
        sparse_block = None
        if effect == "drift":
            if self._drift is None:
                self._drift = sparse_block_diag([self._drift_block(rec, d) for rec, d in enumerate(self.drift_degrees)],
                                                format="csr")
            sparse_block = self._drift
            names += [f"drift_knot{d}" for d in range(1, self.drift_degree + 1)]
        return np.ascontiguousarray(X), sparse_block, names

    def solve(self, effect: str, nl: np.ndarray, extra: dict):
        """(linear coefficients, model over the whole record [m], names) by least squares on the
        identification segment: normal equations of the column-scaled problem (Cholesky), fast for
        tall matrices (the squared condition number, < 1e10 here, leaves ~1e-6 relative accuracy).
        A sparse block (the drift's hat functions) enters the normal equations blockwise."""
        X, S, names = self.columns(effect, nl, extra)
        Xs = X[self.ident]
        scale = np.maximum(np.abs(Xs).max(axis=0), 1e-30 / NM)
        Xs /= scale                      # in place
        y = self.x[self.ident] * NM
        G = Xs.T @ Xs
        rhs = Xs.T @ y
        if S is not None:
            Ss = S[self.ident]
            s_scale = np.maximum(np.asarray(abs(Ss).max(axis=0).todense()).ravel(), 1e-30 / NM)
            Ss = Ss @ sparse_diag(1.0 / s_scale)
            C = np.asarray((Ss.T @ Xs))
            G = np.block([[G, C.T], [C, (Ss.T @ Ss).toarray()]])
            rhs = np.r_[rhs, Ss.T @ y]
            scale = np.r_[scale, s_scale]
        scale *= NM                      # the solve is in nanometres
        try:
            c, low = cho_factor(G)
            coef = cho_solve((c, low), rhs)
        except np.linalg.LinAlgError:   # numerically singular: least squares on the design itself
            A = Xs if S is None else np.c_[Xs, Ss.toarray()]
            coef = np.linalg.lstsq(A, y, rcond=None)[0]
        coef = coef / scale
        k = X.shape[1]
        model = X @ coef[:k]
        if S is not None:
            model += S @ coef[k:]
        return coef, model, names

    def residual_ident(self, effect, nl, extra):
        _, model, _ = self.solve(effect, nl, extra)
        return (model - self.x)[self.ident] * NM

    # ----- fitting -----
    def fit(self, effect: str, nl0: np.ndarray, lo: np.ndarray, hi: np.ndarray, extra=None, k_added=0,
            max_nfev: int = 40, stage_first: bool = False, hold_rate: bool = False) -> Fit:
        """Least squares over the nonlinear parameters (the linear ones projected out).

        stage_first: first fit the effect's own parameters with the nominal ones held (cheap:
        the nominal basis is cached), then refine all of them jointly. hold_rate: the joint
        refinement keeps the hysteresis rate a of nl0 (every change of a re-integrates q_h).
        max_nfev 0: the linear parameters only.
        """
        extra = extra or {}
        nl0 = np.clip(nl0, lo + 1e-9, hi - 1e-9)
        if max_nfev == 0:
            return self._finish(effect, nl0, extra, k_added, lo, hi, None, slice(0))
        scale = np.maximum(hi - lo, 1e-3) / 10
        k0 = self.k_nominal
        if stage_first and len(nl0) > k0:
            head = nl0[:k0]
            r1 = least_squares(lambda v: self.residual_ident(effect, np.r_[head, v], extra), nl0[k0:],
                               bounds=(lo[k0:], hi[k0:]), x_scale=scale[k0:], diff_step=1e-5, max_nfev=max_nfev)
            nl0 = np.r_[head, r1.x]
            max_nfev = 8
        k = 1 if hold_rate else 0
        if k >= len(nl0):
            return self._finish(effect, nl0, extra, k_added, lo, hi, None, slice(0))
        res = least_squares(lambda v: self.residual_ident(effect, np.r_[nl0[:k], v], extra), nl0[k:],
                            bounds=(lo[k:], hi[k:]), x_scale=scale[k:], diff_step=1e-5, max_nfev=max_nfev)
        return self._finish(effect, np.r_[nl0[:k], res.x], extra, k_added, lo, hi, res.jac, slice(k, len(nl0)))

    def _finish(self, effect: str, x: np.ndarray, extra: dict, k_added: int, lo, hi, jac, searched) -> Fit:
        coef, model, names = self.solve(effect, x, extra)
        r = (model - self.x)[self.valid]
        rss = float(np.sum(r**2))
        a, a0bar, a1 = self.mech(x)
        params = {"a": a}
        if self.quasi_static:
            params["lag"] = a1
        else:
            params.update(a0bar=a0bar, a1=a1, resonance_hz=float(np.exp(x[1])), zeta=float(np.exp(x[2])))
        k0 = self.k_nominal
        if effect == "creep":
            params.update({f"creep_tau_{j + 1}": tau for j, tau in enumerate(self.creep_taus)})
        elif effect == "rate_dependent_hysteresis":
            params.update(rate_width=float(np.exp(x[k0])))
        elif effect == "second_resonance":
            params.update(resonance2_hz=float(np.exp(x[k0])), resonance2_zeta=float(np.exp(x[k0 + 1])))
        elif effect == "actuator_dynamics":
            params.update(actuator_bandwidth_hz=1.0 / (2 * math.pi * float(np.exp(x[k0]))),
                          actuator_delay=int(extra["delay"]))
        elif effect == "periodic_disturbance":
            params.update(pickup_hz=float(x[k0]))
        n = int(self.valid.sum())
        f = Fit(effect, params, dict(zip(names, map(float, coef))), model, rss, math.sqrt(rss / n), n, k_added,
                nl=np.asarray(x, dtype=float), lo=lo, hi=hi, extra=dict(extra), jac=jac, searched=searched)
        f.bic = n * math.log(max(rss, 1e-300) / n) + k_added * math.log(n)
        return f

    # ----- diagnostics of a fit
    def nl_labels(self, effect: str) -> list[str]:
        own = {"rate_dependent_hysteresis": ["rate_width"], "second_resonance": ["resonance2_hz", "resonance2_zeta"],
               "actuator_dynamics": ["actuator_time_constant"], "periodic_disturbance": ["pickup_hz"]}
        return self.nl_names() + own.get(effect, [])

    def at_bounds(self, f: Fit) -> dict[str, str]:
        """Searched parameters that ended within 1 % of a bound (log parameters: of the bound's
        value; the pickup frequency, searched linearly: of its window)."""
        out = {}
        labels = self.nl_labels(f.effect)
        for j in range(len(f.nl)):
            is_log = not (f.effect == "periodic_disturbance" and j == self.k_nominal)
            lo, hi, v = f.lo[j], f.hi[j], f.nl[j]
            tol = math.log1p(AT_BOUND_REL) if is_log else AT_BOUND_REL * (hi - lo)
            val = (lambda z: float(np.exp(z))) if is_log else float
            if labels[j] == "actuator_time_constant" and v - lo <= tol and f.extra.get("delay", 0) >= 1:
                continue   # an ideal amplifier behind a whole-sample delay: the bound is the value 0
            if v - lo <= tol:
                out[labels[j]] = f"{val(v):.4g} at the lower bound {val(lo):.4g}"
            elif hi - v <= tol:
                out[labels[j]] = f"{val(v):.4g} at the upper bound {val(hi):.4g}"
        return out

    def std_errors(self, f: Fit, marginal: bool = False) -> dict[str, float]:
        """Relative standard errors [-] of the searched parameters (variable projection: the
        projected Jacobian gives their marginal covariance, Golub & Pereyra 2003) and of the
        linear coefficients (at the nonlinear optimum; ``marginal``: with the searched parameters
        free too, from the full Jacobian [X, dX/dnl coef], which is what "identified" means for a
        gain that trades against the hysteresis rate or the mode)."""
        out: dict[str, float] = {}
        X, S, names = self.columns(f.effect, f.nl, f.extra)
        Xi = X[self.ident]
        if S is not None:
            Xi = np.c_[Xi, S[self.ident].toarray()]
        coef = np.array([f.coef[n] for n in names])
        r = (f.model - self.x)[self.ident]
        m = len(r)
        p = Xi.shape[1] + (f.jac.shape[1] if f.jac is not None else 0)
        s2 = float(np.sum(r**2)) / max(m - p, 1)
        sc = np.maximum(np.abs(Xi).max(axis=0), 1e-300)
        G = (Xi / sc).T @ (Xi / sc)
        try:
            cov = np.linalg.pinv(G, rcond=1e-13) * s2 / np.outer(sc, sc)
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
            for n_, c, e in zip(names, coef, se):
                out[n_] = float(e / abs(c)) if c else math.inf
        except np.linalg.LinAlgError:
            pass
        if f.jac is not None and f.jac.size:
            J = np.asarray(f.jac) / NM          # residual in m
            labels = self.nl_labels(f.effect)[f.searched]
            try:
                cov = np.linalg.pinv(J.T @ J, rcond=1e-13) * s2
                for j, lab in enumerate(labels):
                    e = math.sqrt(max(cov[j, j], 0.0))
                    # log parameters: the error of the log is the relative error
                    is_log = not (f.effect == "periodic_disturbance" and lab == "pickup_hz")
                    out[lab] = e if is_log else e / max(abs(f.nl[f.searched][j]), 1e-300)
                if np.linalg.matrix_rank(J, tol=1e-10 * np.linalg.norm(J, 2)) < J.shape[1]:
                    out["_rank_deficient"] = 1.0
            except np.linalg.LinAlgError:
                out["_rank_deficient"] = 1.0
            if marginal:
                k = X.shape[1]
                D = []
                for j in range(f.searched.start, f.searched.stop):
                    d = np.zeros(len(f.nl))
                    d[j] = 1e-4
                    Xp, _, _ = self.columns(f.effect, f.nl + d, f.extra)
                    D.append(((Xp - X)[self.ident] @ coef[:k]) / 1e-4)
                Jf = np.c_[Xi, np.stack(D, axis=1)]
                scf = np.maximum(np.abs(Jf).max(axis=0), 1e-300)
                try:
                    cov = np.linalg.pinv((Jf / scf).T @ (Jf / scf), rcond=1e-13) * s2 / np.outer(scf, scf)
                    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
                    for n_, c, e in zip(names, coef, se[:len(names)]):
                        out[n_] = float(e / abs(c)) if c else math.inf
                except np.linalg.LinAlgError:
                    pass
        return out

    def effect_term(self, f: Fit) -> np.ndarray:
        """The effect's own contribution to the candidate's model [m] (whole record)."""
        X, S, names = self.columns(f.effect, f.nl, f.extra)
        coef = np.array([f.coef[n] for n in names])
        if f.effect in ("actuator_dynamics", "rate_dependent_hysteresis"):
            X0, _, n0 = self.columns(NOMINAL, f.nl[:self.k_nominal], {})
            return f.model - X0 @ np.array([f.coef[n] for n in n0])
        if f.effect == "drift":
            k = X.shape[1]
            return S @ coef[k:]
        own = [j for j, n in enumerate(names) if n.startswith(("creep_gain", "mode2_", "pickup_"))]
        return X[:, own] @ coef[own]

    def tangent(self, nominal: Fit) -> np.ndarray:
        """Orthonormal basis (ident rows) of the nominal model's tangent space: its linear columns
        and the derivatives of its model with respect to the searched parameters."""
        X, _, names = self.columns(NOMINAL, nominal.nl, {})
        cols = [X]
        coef = np.array([nominal.coef[n] for n in names])
        for j in range(len(nominal.nl)):
            d = np.zeros(len(nominal.nl))
            d[j] = 1e-4
            Xp, _, _ = self.columns(NOMINAL, nominal.nl + d, {})
            cols.append(((Xp - X) @ coef / 1e-4)[:, None])
        A = np.concatenate(cols, axis=1)[self.ident]
        A = A / np.maximum(np.abs(A).max(axis=0), 1e-300)
        Q, R = np.linalg.qr(A)
        keep = np.abs(np.diag(R)) > 1e-10 * np.abs(np.diag(R)).max()
        return Q[:, keep]


def _cancellation(pb: Problem, f: Fit) -> tuple[float, str, str]:
    """(largest column contribution / norm of the model without offsets, that column, the column
    that most opposes it) on the identification rows."""
    X, _, names = pb.columns(f.effect, f.nl, f.extra)
    keep = [j for j, n in enumerate(names[:X.shape[1]]) if not n.startswith(("x_offset", "b0bar*qh0"))]
    contrib = X[pb.ident][:, keep] * np.array([f.coef[names[j]] for j in keep])
    total = np.linalg.norm(contrib.sum(axis=1))
    norms = np.linalg.norm(contrib, axis=0)
    j = int(np.argmax(norms))
    dots = contrib.T @ contrib[:, j]
    dots[j] = 0.0
    i = int(np.argmin(dots))
    return float(norms[j] / max(total, 1e-300)), names[keep[j]], names[keep[i]]


def degenerate(pb: Problem, cand: Fit, nominal: Fit, basis: np.ndarray, r_nom: float) -> str:
    """Why ``cand`` cannot be told from the nominal model (or is no model at all); "" if admissible."""
    # a stage parameter the nominal fit already ends at is the record's limit (listed in at_bound), not the candidate's
    held = pb.at_bounds(nominal)
    bound = {k: v for k, v in pb.at_bounds(cand).items() if k not in held}
    if bound:
        k, v = next(iter(bound.items()))
        return f"parameter {k} {v}"
    ratio, big, opp = _cancellation(pb, cand)
    if ratio > CANCEL_MAX and ratio > CANCEL_OVER_NOMINAL * r_nom:
        return (f"linear coefficients nearly cancel: column {big} is {ratio:.3g} times the model it sums to "
                f"(nominal fit {r_nom:.3g}x), opposed by {opp}")
    se = pb.std_errors(cand)
    # the effect's searched parameters must each be determined; of its gains, at least one
    own = [lab for lab in pb.nl_labels(cand.effect)[pb.k_nominal:] if lab in se]
    bad = [(k, se[k]) for k in own if not se[k] <= UNDETERMINED_REL]
    gains = [(n, se[n]) for n in cand.coef if n.startswith(("creep_gain", "mode2_")) and n in se]
    if gains and all(not v <= UNDETERMINED_REL for _, v in gains):
        bad += gains
    if se.get("_rank_deficient") or bad:
        what = ", ".join(f"{k} (relative standard error {v:.3g})" for k, v in bad) or "the searched parameters"
        return f"Jacobian rank-deficient at the optimum: {what} not determined by the data"
    # what the candidate changes in the model; a move along the nominal family lies in its tangent space
    d = (cand.model - nominal.model)[pb.ident]
    nd = np.linalg.norm(d)
    if nd > 0:
        outside = np.linalg.norm(d - basis @ (basis.T @ d)) / nd
        if outside < OUTSIDE_MIN:
            return (f"indistinguishable from a change of the nominal parameters: {outside * 100:.2g} % of its "
                    f"change to the model lies outside the nominal model's tangent space (need {OUTSIDE_MIN * 100:g} %)")
    return ""


# ----------------------------------------------------------------------------- start values and bounds

def _bounds_nominal(pb: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start and physical bounds of the search vector, from the first look (not from Table 1)."""
    la = math.log(pb.a_scale)
    lo = [la - A_DECADES * math.log(10)]
    hi = [la + A_DECADES * math.log(10)]
    nl0 = [la]
    if pb.quasi_static:
        # lag 2 zeta / w1 of the physical bounds' extremes
        nl0 += [math.log(1e-5)]
        lo += [math.log(LAG_BOUNDS[0])]
        hi += [math.log(LAG_BOUNDS[1])]
    else:
        look = pb.look
        f1 = look.resonance_hz if look and math.isfinite(look.resonance_hz) else math.sqrt(pb.f_bounds[0] * pb.f_bounds[1])
        z = look.zeta if look and math.isfinite(look.zeta) else 0.05
        nl0 += [math.log(f1), math.log(z)]
        lo += [math.log(pb.f_bounds[0]), math.log(ZETA_BOUNDS[0])]
        hi += [math.log(pb.f_bounds[1]), math.log(ZETA_BOUNDS[1])]
    return np.array(nl0), np.array(lo), np.array(hi)


def _start_rate(pb: Problem, nl0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The hysteresis rate's start: the best of a coarse log grid (linear solves only)."""
    grid = np.linspace(lo[0] + 0.5, hi[0] - 0.5, 9)
    sse = [float(np.sum(pb.residual_ident(NOMINAL, np.r_[g, nl0[1:]], {}) ** 2)) for g in grid]
    out = nl0.copy()
    out[0] = grid[int(np.argmin(sse))]
    return out


def fit_nominal(pb: Problem) -> Fit:
    """The nominal fit from the first look's start(s); the best on the identification blocks."""
    nl0, lo, hi = _bounds_nominal(pb)
    nl0 = _start_rate(pb, nl0, lo, hi)
    starts = [nl0]
    if not pb.quasi_static and pb.look is not None:
        for f1, z in pb.look.starts[1:]:
            starts.append(np.r_[nl0[0], math.log(f1), math.log(z)])
    fits = [pb.fit(NOMINAL, s, lo, hi) for s in starts]
    return min(fits, key=lambda f: float(np.sum(((f.model - pb.x)[pb.ident]) ** 2)))


def try_mechanics(pb: Problem, quasi: Fit) -> tuple[Fit | None, str]:
    """The dynamic model on a record whose first look shows no resonance: start from the best
    of a coarse f1 grid (linear solves), refine; (fit, "") if the record determines f1, else
    (None, why not)."""
    pb.quasi_static = False
    try:
        nl0, lo, hi = _bounds_nominal(pb)
        f_top = min(pb.f_bounds[1], 1.0 / (QUASI_STATIC_RATIO * pb.T))
        grid = np.geomspace(pb.f_bounds[0] * 2, f_top, 10)
        if pb.look is not None and math.isfinite(pb.look.resonance_hz) and pb.look.resonance_hz < f_top:
            grid = np.r_[grid, pb.look.resonance_hz]      # the ARX poles, if any
        sse = [float(np.sum(pb.residual_ident(NOMINAL, np.r_[quasi.nl[0], math.log(f), math.log(0.05)], {}) ** 2))
               for f in grid]
        start = np.r_[quasi.nl[0], math.log(grid[int(np.argmin(sse))]), math.log(0.05)]
        dyn = pb.fit(NOMINAL, start, lo, np.r_[hi[0], math.log(f_top), hi[2]])
        se = pb.std_errors(dyn)
        bound = pb.at_bounds(dyn)
        e = se.get("resonance_hz", math.inf)
        f1 = dyn.params["resonance_hz"]
        gain = quasi.bic - dyn.bic
        if "resonance_hz" in bound:
            why = f"the time-domain fit ends at a bound of f1 ({bound['resonance_hz']})"
        elif not e <= IDENTIFIED_REL:
            why = f"the time-domain fit leaves f1 = {f1:.4g} Hz undetermined (relative standard error {e:.2g})"
        elif gain < BIC_MIN_GAIN:
            why = f"the mechanics (f1 = {f1:.4g} Hz) improve the validation BIC by only {gain:.1f}"
        else:
            return dyn, (f"mechanics identified by the time-domain fit: f1 = {f1:.4g} Hz (relative standard error "
                         f"{e:.2g}), validation BIC {gain:.1f} better than quasi-static")
    except (ValueError, np.linalg.LinAlgError) as exc:
        why = f"the dynamic fit failed ({exc})"
    pb.quasi_static = True
    return None, why


def fit_candidates(pb: Problem, nominal: Fit) -> list[Fit]:
    k0 = pb.k_nominal
    nl_n = nominal.nl[:k0]
    _, lo_n, hi_n = _bounds_nominal(pb)
    fs = 1.0 / pb.T
    r_nom = (nominal.model - pb.x)
    out = []
    # creep: the fixed log-spaced bank (Problem.creep_taus), its gains linear (one parameter each)
    if pb.creep_taus:
        out.append(pb.fit("creep", nl_n, lo_n, hi_n, k_added=len(pb.creep_taus), max_nfev=CREEP_JOINT_NFEV))
    out.append(_rate_dependent(pb, nl_n, lo_n, hi_n))
    if pb.quasi_static:
        # a second mode or a lag in the drive would be fitted as the first mode's own lag
        out += _drift_and_pickup(pb, nominal, nl_n, lo_n, hi_n, r_nom, fs)
        return out
    # second resonance above the first, below 0.45 fs; coarse grid in frequency (the cost surface
    # is multimodal), then refine the best
    f1 = nominal.params.get("resonance_hz", pb.f_bounds[0])
    f_lo, f_hi = 1.25 * f1, F_MAX_FS * fs
    if f_hi > f_lo:
        grid = np.geomspace(f_lo, f_hi, 10)
        sse = [np.sum(pb.residual_ident("second_resonance", np.r_[nl_n, np.log([f, 0.02])], {}) ** 2) for f in grid]
        fstart = float(grid[int(np.argmin(sse))])
        out.append(pb.fit("second_resonance", np.r_[nl_n, np.log([fstart, 0.02])],
                          np.r_[lo_n, np.log([f_lo, 1e-3])], np.r_[hi_n, np.log([f_hi, 0.5])], k_added=4,
                          stage_first=True, max_nfev=25, hold_rate=True))
    # actuator dynamics: time constant 0.1 us .. 3 ms and a delay of 0-3 whole samples; screen the
    # (delay, time constant) grid, then fit from the best point (the nominal fit may have bent the
    # mechanics to mimic the lag: start them from the first look)
    nl_t, _, _ = _bounds_nominal(pb)
    nl_t[0] = nl_n[0]
    screen = [(mech, d, tau) for mech in (nl_t, nl_n) for d in range(4) for tau in (TAU_IDEAL, 3e-5, 1e-4, 4e-4)]
    sse = [np.sum(pb.residual_ident("actuator_dynamics", np.r_[mech, np.log(tau)], {"delay": d}) ** 2)
           for mech, d, tau in screen]
    # the delay is discrete and the lag trades against it: refine the best screen point of the two
    # best delays, keep the better fit (on the identification blocks)
    best_of = {}
    for (mech, d, tau), e in zip(screen, sse):
        if d not in best_of or e < best_of[d][0]:
            best_of[d] = (e, mech, tau)
    fits = []
    for d in sorted(best_of, key=lambda d: best_of[d][0])[:2]:
        _, m0, tau0 = best_of[d]
        f = pb.fit("actuator_dynamics", np.r_[m0, np.log(tau0)], np.r_[lo_n, np.log(TAU_IDEAL)],
                   np.r_[hi_n, np.log(3e-3)], extra={"delay": d}, k_added=2, max_nfev=30)
        fits.append((float(np.sum(((f.model - pb.x)[pb.ident]) ** 2)), f))
    out.append(min(fits, key=lambda t: t[0])[1])
    return out + _drift_and_pickup(pb, nominal, nl_n, lo_n, hi_n, r_nom, fs)


QUASI_STATIC_SKIPPED = ("second_resonance", "actuator_dynamics")
# not an effect of the library: a static function of the displacement (a sensor's or the actuator's
# static nonlinearity) fitted only to tell such a residual apart from the library's dynamic effects
STATIC_PROBE = "static_function_of_x"


def fit_static_probe(pb: Problem, nominal: Fit) -> Fit:
    """The nominal model plus Legendre P2, P3 of its own displacement (scaled to [-1, 1] over the
    records): a misfit that is a static function of x (e.g. x_measured = x + q x^2), which no
    dynamic effect explains. Fitted jointly with the nominal parameters (2 parameters added)."""
    m = nominal.model
    z = 2 * (m - m.min()) / max(float(np.ptp(m)), 1e-300) - 1
    cols = np.stack([0.5 * (3 * z * z - 1), 0.5 * (5 * z ** 3 - 3 * z)], axis=1)
    static = [np.ascontiguousarray(cols[sl]) for sl in pb.slices]
    _, lo_n, hi_n = _bounds_nominal(pb)
    return pb.fit(STATIC_PROBE, nominal.nl, lo_n, hi_n, extra={"static": static}, k_added=2, max_nfev=10)
TAU_IDEAL = 1e-7   # [s] the amplifier's time constant at which it counts as ideal (a pure delay remains)


def _rate_dependent(pb: Problem, nl_n, lo_n, hi_n) -> Fit:
    """Rate-dependent hysteresis: the rate term w of the width of (15), searched in log within
    ``Problem.rate_bounds`` from the best of a coarse grid (linear solves), then jointly refined."""
    lo_r, hi_r = (math.log(v) for v in pb.rate_bounds)
    grid = np.linspace(lo_r, hi_r, 7)
    sse = [np.sum(pb.residual_ident("rate_dependent_hysteresis", np.r_[nl_n, g], {}) ** 2) for g in grid]
    g0 = float(grid[int(np.argmin(sse))])
    return pb.fit("rate_dependent_hysteresis", np.r_[nl_n, g0], np.r_[lo_n, lo_r], np.r_[hi_n, hi_r], k_added=1,
                  stage_first=True, max_nfev=25)


def _drift_and_pickup(pb: Problem, nominal: Fit, nl_n, lo_n, hi_n, r_nom, fs: float) -> list[Fit]:
    out = []
    # drift: piecewise-linear hat functions in time, an additive sensor effect. A nominal fit of a
    # drifting record bends the hysteresis rate to follow the drift (to a bound, at worst): the rate's
    # start from a coarse grid with the drift in the model (linear solves), then all refined jointly
    grid = np.r_[nl_n[0], np.linspace(lo_n[0] + 0.5, hi_n[0] - 0.5, 9)]
    sse = [float(np.sum(pb.residual_ident("drift", np.r_[g, nl_n[1:]], {}) ** 2)) for g in grid]
    start = np.r_[grid[int(np.argmin(sse))], nl_n[1:]]
    out.append(pb.fit("drift", start, lo_n, hi_n, k_added=pb.drift_degree, max_nfev=15))
    # periodic disturbance: mains 40-70 Hz, three harmonics
    f0 = _pickup_frequency(pb, r_nom, fs)
    step = 0.05 * fs / len(pb.runs[0].t)
    out.append(pb.fit("periodic_disturbance", np.r_[nl_n, f0], np.r_[lo_n, f0 - step], np.r_[hi_n, f0 + step],
                      k_added=6 * len(pb.runs) + 1, stage_first=True))
    return out


def _pickup_frequency(pb: Problem, r: np.ndarray, fs: float) -> float:
    """Mains frequency from the residual of the first record: zero-padded periodogram peak in 40-70 Hz,
    then a fine grid (the fit's cost is periodic in f0 with period ~1/duration, so local search alone fails)."""
    sl = pb.slices[0]
    r = r[sl]
    n = len(r)
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    band = (f >= 40.0) & (f <= 70.0)
    f_peak = float(f[band][np.argmax(spec[band])]) if np.any(band) else 50.0
    dur = n / fs
    grid = f_peak + np.linspace(-1.0, 1.0, 41) / dur
    # scored on the nominal residual (the nominal model held): the grid only has to find the basin
    ident = pb.ident[sl]
    ri, ti = r[ident], pb.runs[0].t[ident]
    sse = []
    for g in grid:
        P = np.c_[bases.periodic_basis(ti, float(g), 3), np.ones(len(ti))]
        c, *_ = np.linalg.lstsq(P, ri, rcond=None)
        sse.append(float(np.sum((ri - P @ c) ** 2)))
    return float(grid[int(np.argmin(sse))])


def current_fit(run: MeasuredRun, a: float, fine: int) -> dict[str, float] | None:
    """c, b, q_h0 and the current bias from the measured current, at the displacement fit's a."""
    if run.i is None:
        return None
    cols, _ = charge_basis(run.u, run.T, fine, a)
    q = cols[::fine]
    dq = np.diff(q, axis=0, prepend=q[:1]) / run.T
    X = np.c_[dq, np.ones(len(run.t))]
    scale = np.abs(X).max(axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(X[1:] / scale, run.i[1:], rcond=None)
    coef = coef / scale
    return {"c": float(coef[0]), "b": float(coef[1]), "qh0": float(coef[2]), "i_bias": float(coef[3])}


# ----------------------------------------------------------------------------- typed results

def stage_model(pb: Problem, f: Fit) -> StageModel:
    a, a0bar, a1 = pb.mech(f.nl)
    R = len(pb.runs)
    own = (lambda n: [f.coef[n] / a0bar]) if R == 1 else (lambda n: [f.coef[f"{n}#{r}"] / a0bar for r in range(R)])
    x_off = [f.coef["x_offset"]] if R == 1 else [f.coef[f"x_offset#{r}"] for r in range(R)]
    return StageModel(model=QUASI_STATIC if pb.quasi_static else DYNAMIC, a=a,
                      a0bar=None if pb.quasi_static else a0bar, a1=None if pb.quasi_static else a1,
                      lag=a1 if pb.quasi_static else a1 / a0bar,
                      gain_c=f.coef["b0bar*c"] / a0bar, gain_b=f.coef["b0bar*b"] / a0bar,
                      gain_qh0=own("b0bar*qh0"), x_offset=x_off)


def effect_model(pb: Problem, f: Fit):
    p, c = f.params, f.coef
    _, a0bar, _ = pb.mech(f.nl)
    if f.effect == "creep":
        return Creep(gains=[c[f"creep_gain_{j + 1}"] for j in range(len(pb.creep_taus))], taus=list(pb.creep_taus))
    if f.effect == "rate_dependent_hysteresis":
        return RateDependentHysteresis(width=p["rate_width"])
    if f.effect == "second_resonance":
        return SecondResonance(resonance_hz=p["resonance2_hz"], zeta=p["resonance2_zeta"],
                               # the mode has unit DC gain, W(s) has 1/a0bar: the ratio of static gains
                               gain=c["mode2_u"] * a0bar / c["b0bar*c"] if c["b0bar*c"] else math.nan,
                               gain_c=c["mode2_u"], gain_b=c["mode2_h1"])
    if f.effect == "actuator_dynamics":
        ideal = f.nl[-1] - math.log(TAU_IDEAL) <= math.log1p(AT_BOUND_REL)
        return ActuatorDynamics(bandwidth_hz=0.0 if ideal else p["actuator_bandwidth_hz"],
                                delay_samples=int(p["actuator_delay"]),
                                sample_rate_hz=1.0 / pb.T)
    if f.effect == "drift":
        knots = [n for n in c if n.startswith("drift_knot")]
        times = []
        for r, d in zip(pb.runs, pb.drift_degrees):
            times += list(r.t[0] + (r.t[-1] - r.t[0]) * np.arange(1, d + 1) / d)
        return Drift(knot_times=[float(v) for v in times], knot_values=[c[k] for k in knots])
    if f.effect == "periodic_disturbance":
        sfx = "" if len(pb.runs) == 1 else "#0"
        amps, phs = [], []
        for h in range(1, 4):
            s, co = c[f"pickup_sin{h}{sfx}"], c[f"pickup_cos{h}{sfx}"]
            amps.append(math.hypot(s, co))
            phs.append(math.atan2(co, s))
        return PeriodicDisturbance(pickup_hz=p["pickup_hz"], amplitudes=amps, phases=phs)
    return None


def _not_identified(pb: Problem, rel_se: dict[str, float], at_bound: dict[str, str],
                    model_reason: str) -> dict[str, str]:
    """Stage parameters the record does not identify, with why."""
    out = {}
    if pb.quasi_static:
        out["resonance_hz"] = out["zeta"] = f"quasi-static record: {model_reason}"
    for k, v in at_bound.items():
        out[k] = f"at a bound ({v})"
    for k, e in rel_se.items():
        if k not in out and not e <= IDENTIFIED_REL:
            out[k] = f"relative standard error {e:.3g} (> {IDENTIFIED_REL:g})"
    return out


def _model_choice(look: FirstLook, fs: float) -> tuple[bool, str]:
    """(quasi-static?, why) from the first look."""
    if not look.mechanics_identifiable:
        return True, look.reason
    if fs < QUASI_STATIC_RATIO * look.resonance_hz:
        return True, (f"sample rate {fs:.4g} Hz is below {QUASI_STATIC_RATIO:g}x the first resonance "
                      f"{look.resonance_hz:.4g} Hz: the mechanics are not resolved")
    return False, f"mechanics identified: {look.reason}"


def long_subset(run: MeasuredRun, fs: float) -> Subset:
    """The segments a long record is fitted on: SEGMENTS of FIT_SAMPLES / SEGMENTS samples, evenly
    spread from its start to its end; all but the first begin with WARMUP_S seen by neither set.
    The block length is set later (:func:`_long_block`)."""
    n = len(run.u)
    Ls = FIT_SAMPLES // SEGMENTS
    starts = np.round(np.linspace(0, n - Ls, SEGMENTS)).astype(np.int64)
    W = min(int(round(WARMUP_S * fs)), Ls // 4)
    warm = np.r_[0, np.full(SEGMENTS - 1, W)].astype(np.int64)
    return Subset(run, starts, starts + Ls, warm, 0)


def _segment_runs(sub: Subset) -> list[MeasuredRun]:
    """Each segment's part after its warm-up as a record (views of the source)."""
    s = sub.source
    out = []
    for a, b, w in zip(sub.starts, sub.stops, sub.warmup):
        a = int(a + w)
        out.append(MeasuredRun(s.path, s.t[0] + s.T * np.arange(a, b, dtype=np.float64), s.u[a:b], s.x[a:b],
                               None if s.i is None else s.i[a:b], [], sample_time=s.T))
    return out


def _long_block(run: MeasuredRun, periods: list[float]) -> int:
    """The identification / validation block length of a long record: the rule of a whole record
    (blocks of at most 0.25 s, incommensurate with the drive), chosen on its first LONG_SAMPLES."""
    m = min(len(run.u), LONG_SAMPLES)
    t = run.t[0] + run.T * np.arange(m, dtype=np.float64)
    L_max = max(int(round(0.25 / run.T)), 50)
    return choose_block(t, periods, min_block=max(50, L_max // 8), max_block=L_max)


def _own_key(pb: Problem, name: str, rec: int) -> str:
    return name if len(pb.runs) == 1 else f"{name}#{rec}"


def whole_record(pb: Problem, f: Fit, keep: bool = False) -> tuple[list[tuple[float, int]], list[np.ndarray | None]]:
    """Validation (RSS [m^2], samples) of fit ``f`` on every sample of each record, and (``keep``)
    its model over each whole record [m] (float32: a long record's model at 1e-7 relative).

    A record fitted whole: from the fit. A subset record: the fitted model run over the whole
    record in chunks of EVAL_CHUNK samples, each after a warm-up of WARMUP_S over the previous
    chunk's last samples (scored there, not here), every fitted parameter held. The state is
    carried: the creep's low-pass continues from chunk to chunk, and the chunk's initial
    hysteretic charge is set so that its model continues the previous chunk's over the second
    half of the warm-up (the mechanics' start transient has died out there; no data are used)."""
    scores, models = [], []
    for rec, (r, sub, sl) in enumerate(zip(pb.runs, pb.subsets, pb.slices)):
        if sub is None:
            res = (f.model - pb.x)[sl][pb.valid[sl]]
            scores.append((float(np.sum(res ** 2)), len(res)))
            models.append(np.asarray(f.model[sl], dtype=np.float32) if keep else None)
            continue
        src = sub.source
        n = len(src.u)
        W = min(int(round(WARMUP_S / src.T)), EVAL_CHUNK // 4)
        out = np.empty(n, np.float32) if keep else None
        rss, nv, state = 0.0, 0, {}
        knot0 = int(sum(pb.drift_degrees[:rec]))
        for s0 in range(0, n, EVAL_CHUNK):
            e0 = min(n, s0 + EVAL_CHUNK)
            w0 = max(0, s0 - W)
            ch = Subset(src, np.array([w0], np.int64), np.array([e0], np.int64), np.array([s0 - w0], np.int64),
                        sub.block)
            cp = Problem([ch.run()], fine=pb.fine, quasi_static=pb.quasi_static, subsets=[ch],
                         cache_bytes=pb.cache_bytes)
            cp.lowpass_state = state
            cp.creep_taus = pb.creep_taus       # the record's bank, not the chunk's
            cp.drift_degrees, cp.drift_degree = [pb.drift_degrees[rec]], pb.drift_degrees[rec]
            X, S, names = cp.columns(f.effect, f.nl, f.extra)
            coef = np.zeros(len(names))
            for j, nm in enumerate(names):
                if nm.startswith("drift_knot"):
                    coef[j] = f.coef[f"drift_knot{int(nm[10:]) + knot0}"]
                elif nm in ("b0bar*c", "b0bar*b") or nm.startswith(("creep_gain", "mode2_")):
                    coef[j] = f.coef[nm]
                elif nm != "b0bar*qh0" or s0 == 0:
                    coef[j] = f.coef[_own_key(pb, nm, rec)]
            k = X.shape[1]
            model = X @ coef[:k]
            if S is not None:
                model += S @ coef[k:]
            if s0 > 0:
                # the chunk's initial hysteretic charge: its model continues the previous chunk's
                # over the second half of the warm-up (the start transient has died out there)
                hq = X[:, names.index("b0bar*qh0")]
                rows = slice((s0 - w0) // 2, s0 - w0)
                h_, d_ = hq[rows], tail[(s0 - w0) // 2:] - model[rows]
                den = float(np.dot(h_, h_))
                if den > 0:
                    model += hq * (float(np.dot(h_, d_)) / den)
            res = (model - cp.x)[cp.valid]
            rss += float(np.sum(res ** 2))
            nv += len(res)
            tail = model[len(model) - W:].copy()
            if keep:
                out[s0:e0] = model[s0 - w0:]
        scores.append((rss, nv))
        models.append(out)
    return scores, models


def _rescore(pb: Problem, f: Fit, scores: list[tuple[float, int]]) -> None:
    """Validation RSS, RMS, sample count and BIC of ``f`` over every sample of the records."""
    rss, n = sum(s for s, _ in scores), sum(m for _, m in scores)
    f.rss_val, f.n_val, f.rms_val = rss, n, math.sqrt(rss / n)
    f.bic = n * math.log(max(rss, 1e-300) / n) + f.k_added * math.log(n)


def diagnose(*runs: MeasuredRun, fine: int = 4, start: StageParams | None = None,
             progress: Callable[[int, int, str], None] | None = None) -> Diagnosis:
    """Diagnose one or several records of one unit: one set of unit parameters (per-record sensor
    offsets and initial hysteretic charge), one effect. ``start`` is ignored (kept for callers of
    the earlier signature: the start values come from the data); ``progress(done, total, step)``
    after each step."""
    if len(runs) == 1 and isinstance(runs[0], (list, tuple)):
        runs = tuple(runs[0])
    if not runs:
        raise ValueError("diagnose needs at least one measured run")
    fs = 1.0 / runs[0].T
    for r in runs[1:]:
        if abs(1.0 / r.T - fs) > 1e-6 * fs:
            raise MeasuredError(f"{r.path}: sample rate {1 / r.T:.6g} Hz differs from {fs:.6g} Hz of {runs[0].path}")
    # a long record: fitted on segments spread over it (first look, fits, noise floor, degeneracy
    # tests, residual description), scored on all of its samples (validation, BIC, decision)
    subsets = [long_subset(r, fs) if len(r.u) > LONG_SAMPLES else None for r in runs]
    long = any(sub is not None for sub in subsets)
    if not long:
        u_all = np.concatenate([r.u for r in runs])
        x_all = np.concatenate([r.x for r in runs])
        look = first_look(u_all, x_all, fs) if len(runs) == 1 else _joint_look(runs, fs)
        del u_all, x_all
    else:
        look = _joint_look([p for r, sub in zip(runs, subsets) for p in (_segment_runs(sub) if sub else [r])], fs)
        for r, sub in zip(runs, subsets):
            if sub is not None:
                sub.block = _long_block(r, look.drive_periods_s)
    qs, model_reason = _model_choice(look, fs)
    settles = [settle_samples(r.x, fs, look.band_hz[1]) for r in runs]
    # a long record: the start-up transient within the first segment (the subset starts at the record's start)
    settle = [min(s, int(sub.stops[0] - sub.starts[0])) if sub else s for (s, _), sub in zip(settles, subsets)]
    pb = Problem([sub.run() if sub else r for r, sub in zip(runs, subsets)], fine=fine, look=look, quasi_static=qs,
                 settle=settle, subsets=subsets, cache_bytes=CACHE_BYTES if long else math.inf)
    nominal = fit_nominal(pb)
    if progress:
        progress(1, 3, "nominal fit")
    if qs and not look.mechanics_identifiable:
        dyn, why = try_mechanics(pb, nominal)
        if dyn is not None:
            nominal, qs, model_reason = dyn, False, why
        else:
            model_reason = f"{model_reason}; {why}"
    r_before = (nominal.model - pb.x)
    # per record, by the estimator the excitation cannot inflate (analysis/noise.py); RMS over records
    # (a long record: over its segments, each after its warm-up)
    parts = []
    for r, sl, sub in zip(pb.runs, pb.slices, pb.subsets):
        if sub is None:
            parts.append((r.path, r.x, r.u, r_before[sl]))
            continue
        rb, o = r_before[sl], 0
        for a, b, w in zip(sub.starts, sub.stops, sub.warmup):
            o0, o = o + int(w), o + int(b - a)
            parts.append((f"{r.path} [{int(a + w)}:{int(b)}]", r.x[o0:o], r.u[o0:o], rb[o0:o]))
    ests = [noise_floor(x_, u_, fs, residual=rb_) for _, x_, u_, rb_ in parts]
    noise = float(np.sqrt(np.mean([e.sigma ** 2 for e in ests])))
    methods = sorted({e.method for e in ests})
    noise_method = methods[0] if len(methods) == 1 else "+".join(methods)
    noise_detail = ests[0].detail if len(ests) == 1 else "; ".join(
        f"{p}: {e.method}, {e.sigma * NM:.4g} nm: {e.detail}" for (p, *_), e in zip(parts, ests))
    cands = fit_candidates(pb, nominal)
    if progress:
        progress(2, 3, "candidate effects")
    # the static probe is fitted and scored on the fit's samples (its columns come from the nominal model
    # there): it is compared with the candidates' gains on the same samples, before any rescoring
    probe = fit_static_probe(pb, nominal)
    probe_gain = nominal.bic - probe.bic
    fit_gains = {c.effect: nominal.bic - c.bic for c in cands}
    whole = {}
    if long:   # every candidate's validation on all samples; its fit on the subset stays for the tests below
        pb._cache.clear()      # (recomputed where needed): memory for the chunks
        whole[NOMINAL] = whole_record(pb, nominal, keep=True)
        _rescore(pb, nominal, whole[NOMINAL][0])
        for c in cands:
            whole[c.effect] = whole_record(pb, c)
            _rescore(pb, c, whole[c.effect][0])
    gains = {c.effect: nominal.bic - c.bic for c in cands}
    basis = pb.tangent(nominal)
    r_nom_cancel, _, _ = _cancellation(pb, nominal)
    rejected = {}
    if pb.quasi_static:
        for e in QUASI_STATIC_SKIPPED:
            rejected[e] = ("not fitted: on a quasi-static record it cannot be told from the first mode's own "
                           "low-frequency lag")
    for c in cands:
        why = degenerate(pb, c, nominal, basis, r_nom_cancel)
        if why:
            rejected[c.effect] = why
    admissible = [c for c in cands if c.effect not in rejected]
    before = nominal.rms_val
    consistent = lambda rms: rms <= NOISE_FACTOR_OK * noise  # noqa: E731
    best = min(admissible, key=lambda c: c.bic) if admissible else None
    significant = best is not None and gains[best.effect] >= BIC_MIN_GAIN
    # a residual that a static function of x explains better than any admissible effect: no effect of
    # the library (each dynamic, or a function of time) is the cause, whatever it would buy
    static_wins = probe_gain >= BIC_MIN_GAIN and (best is None or probe_gain > fit_gains[best.effect])
    accepted = lambda c: (gains[c.effect] >= BIC_MIN_GAIN and  # noqa: E731
                          (consistent(c.rms_val) or before / c.rms_val >= MIN_REDUCTION))
    # two effects the record explains alike (e.g. a drive lag and a second mode above a low sample
    # rate): naming either would be a guess
    rival = min((c for c in admissible if c is not best and accepted(c)), key=lambda c: c.bic, default=None)
    ambiguous = (significant and accepted(best) and rival is not None and rival.bic - best.bic < BIC_MIN_GAIN)
    if static_wins:
        effect, chosen = "unexplained", nominal
        best_txt = (f"; the best admissible effect ({best.effect}, BIC gain {gains[best.effect]:.1f}) explains "
                    "less" if best else "")
        reason = (f"residual {before * NM:.3g} nm against a noise floor of {noise * NM:.3g} nm is a static function of "
                  f"the displacement: x^2 and x^3 terms of the model lower it to {probe.rms_val * NM:.3g} nm (BIC gain "
                  f"{probe_gain:.1f}){best_txt}: a sensor or actuator nonlinearity, which no effect of the library "
                  "explains")
    elif ambiguous:
        effect, chosen = "unexplained", nominal
        reason = (f"the record cannot tell {best.effect} from {rival.effect}: both lower the validation residual "
                  f"from {before * NM:.3g} nm (to {best.rms_val * NM:.3g} and {rival.rms_val * NM:.3g} nm) with validation "
                  f"BICs within {rival.bic - best.bic:.1f} (< {BIC_MIN_GAIN:g}) of each other; the data cannot choose")
    elif significant and (consistent(best.rms_val) or before / best.rms_val >= MIN_REDUCTION):
        effect, chosen = best.effect, best
        reason = (f"{best.effect} lowers the validation residual from {before * NM:.3g} to {best.rms_val * NM:.3g} nm "
                  f"(BIC gain {gains[best.effect]:.1f}; noise floor {noise * NM:.3g} nm)")
    elif not significant and before <= NOISE_FACTOR_NONE * noise:
        effect, chosen = "none", nominal
        reason = (f"nominal residual {before * NM:.3g} nm is within {NOISE_FACTOR_NONE} x the noise floor "
                  f"{noise * NM:.3g} nm and no admissible effect improves it significantly")
    else:
        effect, chosen = "unexplained", nominal
        best_txt = (f"the best admissible effect ({best.effect}) reaches {best.rms_val * NM:.3g} nm, neither noise "
                    f"level nor a {MIN_REDUCTION:g}x cut" if best else "no candidate is admissible")
        reason = (f"residual {before * NM:.3g} nm against a noise floor of {noise * NM:.3g} nm; {best_txt}: "
                  "no effect of the library explains it")
    rv_before = r_before[pb.valid]
    rv_after = (chosen.model - pb.x)[pb.valid]
    cur_run = runs[0]
    if subsets[0] is not None:   # the first segment: contiguous from the record's start
        m = int(subsets[0].stops[0])
        cur_run = MeasuredRun(runs[0].path, runs[0].t[:m], runs[0].u[:m], runs[0].x[:m],
                              None if runs[0].i is None else runs[0].i[:m], sample_time=runs[0].T)
    cur = current_fit(cur_run, chosen.params["a"], fine)
    hyst = {"identified_from": "current and displacement" if cur else "displacement alone (no current column)"}
    if cur:
        hyst.update(cur)
        hyst["b0bar"] = chosen.coef["b0bar*c"] / cur["c"] if cur["c"] else float("nan")
        if pb.quasi_static:
            hyst["b0bar_over_a0bar"] = hyst.pop("b0bar")
    se = pb.std_errors(nominal, marginal=True)
    at_bound = pb.at_bounds(nominal)
    rel_se = {k: se.get(k, math.inf) for k in pb.nl_names()}
    # the static gains are b0bar c / a0bar, b0bar b / a0bar with a0bar = (2 pi f1)^2
    f_err = 2 * se.get("resonance_hz", 0.0) if not pb.quasi_static else 0.0
    rel_se["gain_c"] = math.hypot(se.get("b0bar*c", math.inf), f_err)
    rel_se["gain_b"] = math.hypot(se.get("b0bar*b", math.inf), f_err)
    if not pb.quasi_static:   # lag = 2 zeta / w1 (the errors' correlation ignored: an upper bound)
        rel_se["lag"] = math.hypot(se.get("zeta", math.inf), se.get("resonance_hz", math.inf))
    not_id = _not_identified(pb, rel_se, at_bound, model_reason)
    records = []
    if long:
        if chosen is not nominal:
            whole[chosen.effect] = whole_record(pb, chosen, keep=True)
        for r, (b0, n0), (b1, _) in zip(runs, whole[NOMINAL][0], whole[chosen.effect][0]):
            records.append(RecordResidual(file=str(r.path), samples=len(r.u), sample_rate_hz=1.0 / r.T,
                                          residual_rms_before=math.sqrt(b0 / n0), residual_rms_after=math.sqrt(b1 / n0)))
    for r, sl in zip(runs, pb.slices) if not long else ():
        v = pb.valid[sl]
        records.append(RecordResidual(
            file=str(r.path), samples=len(r.t), sample_rate_hz=1.0 / r.T,
            residual_rms_before=float(np.sqrt(np.mean(r_before[sl][v] ** 2))),
            residual_rms_after=float(np.sqrt(np.mean((chosen.model - pb.x)[sl][v] ** 2)))))
    stage_chosen = stage_model(pb, chosen)
    description = {}
    if effect == "unexplained":
        used = pb.ident | pb.valid          # the start-up transient left out
        description = rs.describe_residual(r_before[used], pb.run.u[used], pb.run.t[used], fs, x=pb.x[used])
        description["static_function_of_x"] = {
            "bic_gain": probe_gain, "residual_rms": probe.rms_val,
            "coefficients_m": {"P2": probe.coef["static_P2"], "P3": probe.coef["static_P3"]},
            "explains_best": bool(static_wins)}
        if static_wins:
            description["summary"] += (f"; a static function of x (P2, P3 of the model's displacement) lowers it "
                                       f"to {probe.rms_val * NM:.3g} nm (BIC gain {probe_gain:.1f}), more than any "
                                       "effect of the library: a static nonlinearity of the sensor or actuator")
    segments = {"identification_samples": int(pb.ident.sum()), "validation_samples": int(pb.valid.sum()),
                "block_samples": pb.blocks, "phase_mismatch": pb.phase_mismatch,
                "settle_samples": pb.settle, "settle": [w for _, w in settles]}
    fits = {"nominal": nominal, "chosen": chosen, "problem": pb, "candidates": cands}
    if long:
        n_all, n_val = sum(len(r.u) for r in runs), sum(n for _, n in whole[NOMINAL][0])
        segments.update(identification_samples=n_all - n_val, validation_samples=n_val, fit_subset={
            "rule": (f"records over {LONG_SAMPLES} samples are fitted on {SEGMENTS} segments of "
                     f"{FIT_SAMPLES // SEGMENTS} samples spread from start to end (warm-up "
                     f"{max(int(max(sb.warmup)) for sb in pb.subsets if sb) / fs:.3g} s at each later "
                     "segment's start, in neither set; creep over the whole record); every candidate "
                     f"is scored on all samples, in chunks of {EVAL_CHUNK} (states carried from chunk to chunk)"),
            "identification_samples": int(pb.ident.sum()), "validation_samples": int(pb.valid.sum()),
            "segments": [[[int(a), int(b), int(w)] for a, b, w in zip(sub.starts, sub.stops, sub.warmup)]
                         if sub else None for sub in pb.subsets]})
        # the plots and the recording show the whole record(s)
        whole_run = runs[0] if len(runs) == 1 else _concat_runs(list(runs))
        valid = np.concatenate([np.resize(np.r_[np.zeros(L, bool), np.ones(L, bool)], len(r.u)) if sub else pb.valid[sl]
                                for r, sub, L, sl in zip(runs, pb.subsets, pb.blocks, pb.slices)])
        cat = lambda ms: ms[0] if len(ms) == 1 else np.concatenate(ms)  # noqa: E731
        fits.update(record=whole_run, valid=valid, model_before=cat(whole[NOMINAL][1]),
                    model_after=cat(whole[chosen.effect if chosen is not nominal else NOMINAL][1]))
        pb._cache.clear()     # the subset's design (up to CACHE_BYTES) is not needed any more
    if progress:
        progress(3, 3, "validation")
    return Diagnosis(
        files=[str(r.path) for r in runs], effect=effect, reason=reason,
        model=QUASI_STATIC if qs else DYNAMIC, model_reason=model_reason,
        residual_rms_before=before, residual_rms_after=chosen.rms_val, noise_rms=noise,
        noise_method=noise_method, noise_detail=noise_detail, residual_description=description,
        whiteness_before=rs.whiteness(rv_before), whiteness_after=rs.whiteness(rv_after),
        cross_correlation_before=rs.cross_correlations(r_before, pb.run.u, pb.run.t, pb.T),
        nominal=stage_model(pb, nominal),
        augmented=AugmentedModel(stage=stage_chosen, effect=effect_model(pb, chosen) if chosen is not nominal else None),
        candidates=[Candidate(effect=c.effect, residual_rms=c.rms_val, bic_gain=gains[c.effect],
                              params={k: v for k, v in c.params.items() if k not in ("a", "a0bar", "a1")},
                              rejected=rejected.get(c.effect, "")) for c in cands],
        rejected=rejected, at_bound=at_bound, not_identified=not_id, relative_std_error=rel_se,
        first_look={"method": look.method, "static_gain": look.static_gain, "resonance_hz": look.resonance_hz,
                    "zeta": look.zeta, "peaks_hz": look.peaks_hz, "band_hz": list(look.band_hz),
                    "drive_periods_s": look.drive_periods_s, "reason": look.reason},
        hysteresis=hyst, samples=len(pb.x) if not long else sum(len(r.u) for r in runs), sample_rate_hz=fs,
        segments=segments, records=records, warnings=list(pb.run.warnings), fits=fits,
    )


def _joint_look(runs, fs: float) -> FirstLook:
    """First look of several records: each record's, the one with the clearest resonance first
    (the drive periods of all of them)."""
    looks = [first_look(r.u, r.x, fs) for r in runs]
    ok = [lk for lk in looks if lk.mechanics_identifiable]
    base = min(ok, key=lambda lk: lk.zeta) if ok else looks[0]
    periods = sorted({p for lk in looks for p in lk.drive_periods_s})
    return FirstLook(base.static_gain, base.resonance_hz, base.zeta, base.method, base.peaks_hz, base.band_hz,
                     periods, base.mechanics_identifiable, base.reason, base.notes)


def write_json(path: Path, result) -> None:
    """diagnosis.json (strict JSON) of a Diagnosis, or of the report dict that carries one."""
    import json

    from ..io.tables import atomic_write

    d = result.get("_diagnosis") if isinstance(result, dict) else result
    if isinstance(d, Diagnosis):
        atomic_write(path, d.to_json())
        return
    clean = {k: v for k, v in result.items() if not k.startswith("_")}
    atomic_write(path, json.dumps(clean, indent=2, allow_nan=False) + "\n")
