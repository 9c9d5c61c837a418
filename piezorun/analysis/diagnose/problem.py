"""The fit problem of the diagnosis: data, segmentation, design matrices and the least-squares fit of a
model made of the paper's model (6) + (15) + sensor offset and any list of effects (each an
:class:`~piezorun.analysis.diagnose.effects.EffectFit`: how it changes the model is its own business:
an input transform, a charge width, extra linear columns, a sparse block).

The nominal model is fitted by variable projection: the hysteresis rate a, the first resonance f1
and its damping zeta searched (least squares; a0bar = (2 pi f1)^2, a1 = 2 zeta 2 pi f1), the
products b0bar c, b0bar b, b0bar q_h0 and the offset solved linearly (analysis/model.py). Several
records of one unit share every parameter except their offsets and initial hysteretic charge.
A model is scored by its validation BIC, N ln(RSS/N) + k ln N (k: parameters added to the nominal).
"""

from __future__ import annotations

import functools
import math
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numba import njit
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import least_squares, nnls
from scipy.sparse import diags as sparse_diag
from scipy.sparse import hstack as sparse_hstack
from scipy.sparse import issparse as sp_issparse

from ... import lti
from .. import bases
from ..diagnosis import StageModel
from ..frequency_response import F_MIN_HZ, QUASI_STATIC_RATIO, FirstLook
from ..measured import MeasuredRun
from ..model import Drive, charge_columns, drive_path, fine_grid, mechanics, on_grid
from ..validation import choose_block, phase_mismatch
from .antialias import filtered
from .decision import BIC_MIN_GAIN, bic

NM = 1e9
NOMINAL = "nominal"
DYNAMIC, QUASI_STATIC = "dynamic", "quasi_static"
# physical search bounds
F_MAX_FS = 0.45           # first resonance below this fraction of the sample rate
ZETA_BOUNDS = (1e-3, 2.0)
A_DECADES = 2.0           # hysteresis rate a within 10^+-A_DECADES of 1.5 / ptp(u)
LAG_BOUNDS = (1e-7, 0.05)  # quasi-static: the first mode's low-frequency lag a1 / a0bar [s]
AT_BOUND_REL = 0.01       # within 1 % of a bound
IDENTIFIED_REL = 5e-3     # relative standard error above which a parameter is "not identified"
# degenerate candidates
CANCEL_MAX = 20.0         # largest column contribution / model norm
CANCEL_OVER_NOMINAL = 3.0  # ... and this many times the parent fit's own ratio
OUTSIDE_MIN = 0.05        # share of an effect's term outside the parent model's tangent space
UNDETERMINED_REL = 1.0    # relative standard error of an effect parameter: not determined
CACHE_BYTES = 256e6       # long records: bound of the design cache
# CALIBRATION: a column contributing more than this many times the record's span is checked for directions the
# record does not determine (Problem._bounded). Fitted models on blindC dev2 reach 2.8x (c u against the offset);
# the run-away fits seen, 5.7x (rec27's pickup) to 1200x (rec14's drift). The check itself has no constant
CONTRIB_CHECK = 5.0

Spec = tuple   # the effects of a model, in order (EffectFit objects); () is the nominal model


@dataclass
class Fit:
    """One fitted model: the nominal model plus the effects of ``spec``; ``nl`` holds the nominal
    search vector, then each effect's in the order of ``spec``."""

    effect: str                  # label: the effect this fit added (NOMINAL for the nominal model)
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
    spec: Spec = ()
    rss_fit: float = 0.0         # validation RSS [m^2] and samples on the fit's own samples (a long
    n_fit: int = 0               # record's rss_val / n_val are rescored on all of them)
    data: dict = field(default_factory=dict)   # per effect of spec: its Problem.data when it was fitted
    nuisance: tuple = (False, 0, None)   # the record's nuisances its columns were built with (Problem.nuisance)

    @property
    def bic_fit(self) -> float:
        return bic(self.rss_fit, self.n_fit, self.k_added)

    @property
    def effects(self) -> list[str]:
        return [e.name for e in self.spec]


def _at_its_nuisances(method):
    """A Problem method of a Fit, evaluated with that fit's nuisances (Problem.nuisance_of)."""
    @functools.wraps(method)
    def run(self, f, *args, **kw):
        with self.nuisance_of(f):
            return method(self, f, *args, **kw)
    return run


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
        # the source's own times (a lazy uniform grid gives t0 + T k): the subset's periodic columns are
        # then those of the whole record to the bit (2 pi 5 f0 t at 6 s moves 1e-12 with an ulp of t)
        t = np.asarray(s.t[k], dtype=np.float64)
        return MeasuredRun(s.path, t, s.u[k], s.x[k], None if s.i is None else s.i[k], list(s.warnings),
                           sample_time=s.T, t_origin=s.t_origin, t_resolution=s.t_resolution,
                           drives=s.drives.take(k))

    def used(self) -> np.ndarray:
        """Per subset sample: not in a warm-up."""
        return np.concatenate([np.arange(b - a) >= w for a, b, w in zip(self.starts, self.stops, self.warmup)])


VANISHING = 1e-9   # a column this much smaller on the identification rows than anywhere judged: not determined
FREE_NAMES = ("x_start_disp", "x_start_vel")   # the first mode's free response from its initial state
GROUP_WIDTH = 16   # a design block this wide gets its products with the narrow blocks in one (Problem._coef_ident)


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
        self.T_min = min(r.T for r in self.runs)    # the fastest record's: it bounds the modes a fit can see
        self.quasi_static = quasi_static
        self.look = look
        self.shift = 0.0        # the u->x delay [fine steps]: a nuisance parameter of every model (diagnose/delay.py)
        self.hold = False       # the record's u as a DAC's staircase, not linear between samples (ditto)
        self.aa = None          # the DAQ's anti-aliasing low-pass (fc [fs], span [samples]) on x, or None (antialias.py)
        self.free = False       # the first mode's free response from the record's initial state (free_start.py)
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
        fs = 1.0 / self.T_min
        self.f_bounds = (F_MIN_HZ, F_MAX_FS * fs)
        self._cache: dict = {}
        self._ones_cols: dict = {}
        self._u_filtered: dict = {}     # (record, drive, low-pass) -> u_act through the low-pass (_filtered_charge)
        self._grids: dict = {}          # (record, delay, hold) -> the amplifier's input on the fine grid (_drive_path)
        self._rows: dict = {}           # id of a cached design block -> (block, its identification rows)
        self._gram: dict = {}           # products of two cached blocks' scaled identification rows (_gram_of)
        self._ident_of = self._ident_idx = self._y_ident = None
        self._valid_of = self._valid_idx = None
        self._span_of, self._span = None, 0.0
        self.anchors: dict[tuple, dict] = {}    # model (its effects' names) -> its parent's coefficients (anchor)
        self._gain_sign: float | None = None
        self.effect_data: dict = {}     # per effect: what it derives from the records once (EffectFit.setup)
        self._delays_shifted = False    # a delay of >= 2 samples as the path delayed by one read later (delays_as_shifts)
        self._current_q: tuple | None = None   # (drive delayed by a sample, a, record, its current's charge columns)
        self._current_sse: dict = {}    # (drive path, a, read as shifted per record) -> current_sse's value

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

    @property
    def gain_sign(self) -> float:
        """Sign of the stage's static gain [-]: of the slope of x on u over the records (each one's
        means removed); a signed bank's gains have it (EffectFit.signed_gains)."""
        if self._gain_sign is None:
            num = sum(float(np.dot(r.u - r.u.mean(), r.x - r.x.mean())) for r in self.runs)
            self._gain_sign = -1.0 if num < 0 else 1.0
        return self._gain_sign

    def signed_columns(self, spec: Spec, names: list[str]) -> np.ndarray:
        """Indices into ``names`` of the gains constrained to the static gain's sign."""
        signed = {n for e in spec if e.signed_gains for n in e.shared_names(self)}
        return np.array([j for j, n in enumerate(names) if n in signed], dtype=np.int64)

    # ----- design
    def cached(self, key, make):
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
            dg = on_grid(drive)
            _, V = self.cached(("drive", rec, dg), lambda: self._drive_path(rec, dg))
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
                Y = mechanics(U, h, a0bar, a1, self.fine, hold=drive.hold, lead=drive.lead)
            for j in range(1, len(lens)):
                out[offs[j]:offs[j + 1], j - 1] = Y[:lens[j], j - 1]
            return out
        return self.cached(("segh0", rec, self.quasi_static, a, a0bar, a1, drive), make)

    def charge(self, a: float, drive: Drive = Drive(), rec: int = 0, width: float = 0.0) -> np.ndarray:
        """Fine-grid charge columns [u_act, h1, h0] of record ``rec`` (analysis/model.py), cached;
        width > 0 [s/V]: of rate-dependent hysteresis (b (1 + width |du/dt|), analysis/bases.py)."""
        r = self.runs[rec]
        # the path and the charge on the grid depend on the shift's whole fine steps only (the rest is read at
        # x, in the mechanics): keyed by those, a continuous shift search re-integrates only the mechanics
        drive = on_grid(drive)
        path = self.cached(("drive", rec, drive), lambda: self._drive_path(rec, drive))
        # the anti-aliasing low-pass on x acts on the charge: LP W q = W LP q (antialias.py)
        if width > 0:
            return self.cached(("rate", rec, a, drive, width, self.aa), lambda: self._filtered_charge(
                rec, drive, bases.rate_charge_columns(path[0], r.T / self.fine, width, a)))
        return self.cached(("charge", rec, a, drive, self.aa), lambda: self._filtered_charge(
            rec, drive, charge_columns(*path, a)))

    def _drive_path(self, rec: int, drive: Drive) -> tuple[np.ndarray, np.ndarray]:
        """model.drive_path of record ``rec``, its amplifier's input on the fine grid (model.fine_grid) kept for
        the last few (delay, hold): a screen over the amplifier's bandwidth re-interpolates nothing."""
        r = self.runs[rec]
        key = (rec, drive.delay, drive.hold)
        g = self._grids.pop(key, None)
        if g is None:
            g = fine_grid(r.u, self.fine, drive.delay, drive.hold)
        self._grids[key] = g
        while len(self._grids) > 4:
            self._grids.pop(next(iter(self._grids)))
        return drive_path(r.u, r.T, self.fine, drive, grid=g)

    def _filtered_charge(self, rec: int, drive: Drive, cols: np.ndarray) -> np.ndarray:
        """Charge columns [u_act, h1, h0] through the anti-aliasing low-pass (antialias.filtered, column
        by column: the same numbers); the filtered u_act, which depends on neither a nor the width, is
        kept for the last few drive paths (a search step that varies a filters h1 and h0 only)."""
        if not self.aa:
            return cols
        key = (rec, drive, self.aa)
        u_f = self._u_filtered.pop(key, None)
        if u_f is None:
            u_f = filtered(cols[:, :1], self.aa, self.fine)    # column views: filtered pads them into a copy
        self._u_filtered[key] = u_f
        while len(self._u_filtered) > 4:
            self._u_filtered.pop(next(iter(self._u_filtered)))
        return np.concatenate([u_f, filtered(cols[:, 1:], self.aa, self.fine)], axis=1)

    @contextmanager
    def delays_as_shifts(self):
        """Within the block, the stage's columns (and :meth:`current_sse`'s charge) of a drive path with a
        whole-sample delay d >= 2 are those of the path delayed by one sample read d - 1 samples later, the
        first row held (:func:`delayed_rows`; not cached). The model (6), (15) is time-invariant and both paths start
        at rest on u's first value held over at least a sample (which a u->x shift of at most a sample early
        does not reach into; one earlier is integrated as it is), so they are the same numbers but for
        rounding and the last sample (checked: tests/test_diagnose_delay_shift.py). For a screen over
        delays (the actuator-side effect's guess): one integration of the charge and the mechanics serves every
        delay from the second (the current's charge every delay from the first); records given as subsets
        (whose segments start anew) are integrated at each."""
        saved, self._delays_shifted = self._delays_shifted, True
        try:
            yield
        finally:
            self._delays_shifted = saved
            self._current_q = None

    def _shifted(self, rec: int, drive: Drive, least: int = 2) -> bool:
        """Are record ``rec``'s columns for ``drive`` those of its path delayed by one sample, read later
        (:meth:`delays_as_shifts`; from a delay of ``least`` samples)?"""
        return (self._delays_shifted and drive.delay >= least and drive.whole >= -self.fine
                and self.subsets[rec] is None)

    def _stage(self, rec: int, a: float, a0bar: float, a1: float, drive: Drive, width: float = 0.0) -> np.ndarray:
        """(n_rec, 3) columns W u, W h1, W h0 (quasi-static: u, h1, h0 at the samples)."""
        r = self.runs[rec]
        if self._shifted(rec, drive):
            return delayed_rows(self._stage(rec, a, a0bar, a1, replace(drive, delay=1), width), drive.delay - 1)
        if self.quasi_static:
            # W(s) ~ (1 - s a1/a0bar) / a0bar below the resonance: the static gains behind the first
            # mode's low-frequency lag a1 / a0bar (the one mechanical quantity a slow record shows)
            def make():
                C = self.charge(a, drive, rec, width)
                h = r.T / self.fine
                return np.stack([lti.lowpass(np.ascontiguousarray(C[:, j]), h, a1)[::self.fine] for j in range(3)], axis=1)
            return self.cached(("qs", rec, a, a1, drive, width, self.aa), make)
        h = r.T / self.fine
        return self.cached(("mech", rec, a, a0bar, a1, drive, width, self.aa),
                            lambda: mechanics(self.charge(a, drive, rec, width), h, a0bar, a1, self.fine,
                                              hold=drive.hold, lead=drive.lead))

    def current_sse(self, drive: tuple, a: float) -> float | None:
        """Sum of squares [A^2] of the measured current (8), i = d/dt (c u_act + q_h), of the records
        that have one against the charge's columns [u_act, h1, h0] through the drive path ``drive`` (an
        effect's drive() tuple) differenced per sample, plus a bias (solved linearly, as
        :func:`current_fit`): it sees the drive path but not the mechanics. None without a current."""
        out, d = None, self.drive_of(drive)
        # a screen repeats (drive path, a) pairs: the candidate's guess from the parent's nuisances and again from
        # none (selection's fresh fit), each round; the numbers depend on those and on how the charge is read
        key = (d, a, tuple(self._shifted(rec, d, least=1) for rec in range(len(self.runs))))
        if key in self._current_sse:
            return self._current_sse[key]
        for rec, r in enumerate(self.runs):
            if r.i is None:
                continue
            if self._shifted(rec, d, least=1):
                # the charge of the path delayed by one sample (read later for a longer delay: delays_as_shifts)
                d1 = replace(d, delay=1)
                if self._current_q is None or self._current_q[:3] != (d1, a, rec):
                    self._current_q = (d1, a, rec, self._current_charge(r, d1, a))
                q = delayed_rows(self._current_q[3], d.delay - 1)
            else:
                q = self._current_charge(r, d, a)
            out = (out or 0.0) + _current_solve(q, r.T, r.i)[1]
        self._current_sse[key] = out
        return out

    def _current_charge(self, r: MeasuredRun, d: Drive, a: float) -> np.ndarray:
        """Charge columns [u_act, h1, h0] of record ``r`` through drive path ``d`` at its samples (not cached: a screen)."""
        rec = next(k for k, x in enumerate(self.runs) if x is r)
        return charge_columns(*self._drive_path(rec, d), a, every=self.fine, lead=d.lead)

    def drive_of(self, d: tuple) -> Drive:
        """An effect's drive() tuple as a Drive; a 2-tuple (delay, bandwidth) at the record's own timing."""
        return Drive(*d) if len(d) == 4 else Drive(*d, shift=self.shift, hold=self.hold)

    F_MAX_FS = F_MAX_FS

    def nominal_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start and physical bounds of the nominal search vector (from the first look)."""
        return _bounds_nominal(self)

    # ----- effects
    def data(self, eff) -> dict:
        """What effect ``eff`` derives from the records once (EffectFit.setup), cached; an effect's
        guess may add the structure it chose for a parent (cross_coupling's orders and modes)."""
        d = self.effect_data.get(eff.name)
        if d is None:
            d = self.effect_data[eff.name] = eff.setup(self)
        return d

    def keep_data(self, f: "Fit") -> None:
        """Record in ``f`` the data of its effects as they are now (after its fit)."""
        f.data = {e.name: dict(self.data(e)) for e in f.spec}

    def use(self, f: "Fit") -> None:
        """Put back the data ``f``'s effects were fitted with and its nuisances: a later fit (another
        parent, another structure, the nuisances refitted) may have replaced them, and f's columns
        are built from them."""
        for name, d in f.data.items():
            self.effect_data[name] = dict(d)
        self.nuisance = f.nuisance

    @property
    def nuisance(self) -> tuple:
        """The record's nuisances now (u held, u->x delay [fine steps], anti-aliasing low-pass or None):
        every model's columns are built with them (delay.py, antialias.py, nuisance.py)."""
        return (self.hold, self.shift, self.aa)

    @nuisance.setter
    def nuisance(self, nu: tuple) -> None:
        self.hold, self.shift, self.aa = nu

    @contextmanager
    def nuisance_of(self, f: "Fit"):
        """Within the block, the nuisances are those ``f`` was fitted with (a candidate may carry its
        own: nuisance.refit_nuisances); restored after."""
        saved, self.nuisance = self.nuisance, f.nuisance
        try:
            yield
        finally:
            self.nuisance = saved

    def split(self, spec: Spec, nl: np.ndarray) -> list[np.ndarray]:
        """Each effect's part of the search vector (the nominal part first excluded)."""
        out, k = [], self.k_nominal
        for e in spec:
            m = len(e.nl_params(self))
            out.append(np.asarray(nl[k:k + m], dtype=float))
            k += m
        return out

    def labels(self, spec: Spec) -> list[str]:
        """Names of the search vector's entries: the nominal ones, then each effect's."""
        return self.nl_names() + [p.label for e in spec for p in e.nl_params(self)]

    def is_log(self, spec: Spec) -> list[bool]:
        return [True] * self.k_nominal + [p.log for e in spec for p in e.nl_params(self)]

    def shared_names(self, spec: Spec) -> list[str]:
        """Linear coefficients shared by all records (the rest is per record, or a sparse block)."""
        return ["b0bar*c", "b0bar*b"] + [n for e in spec for n in e.shared_names(self)]

    # ----- design
    def columns(self, spec: Spec, nl: np.ndarray, extra: dict, parts: bool = False):
        """(dense design (n, k), sparse design block or None, column names) over all records of the
        nominal model plus the effects of ``spec`` (``extra``: per effect name, its discrete settings);
        ``parts`` (one record): the dense design as its blocks in column order, each (array, first
        column, last column + 1) of an array as cached (not concatenated: :meth:`residual_ident`)."""
        a, a0bar, a1 = self.mech(nl)
        drive, width = Drive(shift=self.shift, hold=self.hold), 0.0
        split = self.split(spec, nl)
        for e, v in zip(spec, split):
            # how an effect changes the model: the drive path (actuator side) or the charge's width
            d = e.drive(self, v, extra.get(e.name, {}))
            if d is not None:
                drive = self.drive_of(d)
            width = e.width(self, v) or width
        R = len(self.runs)
        shared, own = [], []
        own_names_rec = []
        blocks_rec = []
        for rec, r in enumerate(self.runs):
            X = self._stage(rec, a, a0bar, a1, drive, width)
            sh = [(X, 0, 2)]
            ow = [(X, 2, 3), (self._ones(rec), 0, 1)]
            if self.free_start(rec):
                ow.append((self.free_response(rec, a0bar, a1), 0, 2))
            seg_names = []
            if self.subsets[rec] is not None and len(self.subsets[rec].starts) > 1:
                H = self.segment_h0(rec, a, a0bar, a1, drive)
                ow.insert(1, (H, 0, H.shape[1]))
                seg_names = [f"b0bar*qh0@{j}" for j in range(1, H.shape[1] + 1)]
            ctx = {"a": a, "drive": drive, "width": width, "extra": extra}
            for e, v in zip(spec, split):
                c = e.shared_columns(self, rec, v, ctx)
                if c is not None:
                    sh.append((c, 0, c.shape[1]))
                c = e.own_columns(self, rec, v, ctx)
                if c is not None:
                    ow.append((c, 0, c.shape[1]))
            blocks_rec.append(sh + ow)
            if not (parts and R == 1):
                shared.append(np.concatenate([c[:, j0:j1] for c, j0, j1 in sh], axis=1))
                own.append(np.concatenate([c[:, j0:j1] for c, j0, j1 in ow], axis=1))
            own_names_rec.append(seg_names)
        names = self.shared_names(spec)
        own_names = ["b0bar*qh0", "x_offset"]
        own_names_rec = [seg + own_names[1:] + (list(FREE_NAMES) if self.free_start(rec) else [])
                         for rec, seg in enumerate(own_names_rec)]
        own_names = own_names[:1] + [n for e in spec for n in e.own_names(self)]
        if R == 1:
            X = blocks_rec[0] if parts else np.concatenate([shared[0], own[0]], axis=1)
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
        blocks = [b for b in (e.sparse(self) for e in spec) if b is not None]
        sparse_block = None
        if blocks:
            sparse_block = blocks[0][0] if len(blocks) == 1 else sparse_hstack([b for b, _ in blocks], format="csr")
            names += [n for _, ns in blocks for n in ns]
        return X if parts and R == 1 else np.ascontiguousarray(X), sparse_block, names

    def free_start(self, rec: int) -> bool:
        """Does record ``rec`` get the first mode's free response from an unknown initial state
        (diagnose/free_start.py: when ``free`` is set)? A record used whole on the dynamic model (a
        subset's segments start in warm-ups; the quasi-static model has no mode)."""
        return self.free and not self.quasi_static and self.subsets[rec] is None

    def free_response(self, rec: int, a0bar: float, a1: float) -> np.ndarray:
        """(n_rec, 2) first mode's free response at record ``rec``'s samples from a unit initial
        displacement and a unit initial velocity: x'' + a1 x' + a0bar x = 0 (6). A record cut from a
        running experiment starts mid-motion; a model started on the static equilibrium misses that
        ringing wherever the start-up transient is not told from the drive's own (a triangle's corners
        ring as much)."""
        def make():
            A, B = lti.state_space(a0bar, a1, 1.0)
            n = len(self.runs[rec].t)
            return lti.positions(A, B, self.runs[rec].T, np.zeros((n, 2)), np.eye(2), 1)
        return self.cached(("free", rec, a0bar, a1), make)

    def _ones(self, rec: int) -> np.ndarray:
        """The offset's column of record ``rec`` (one array per record: its identification rows are cached)."""
        o = self._ones_cols.get(rec)
        if o is None or len(o) != len(self.runs[rec].t):
            o = self._ones_cols[rec] = np.ones((len(self.runs[rec].t), 1))
        return o

    def _ident_index(self) -> np.ndarray:
        if self._ident_of is not self.ident:
            self._ident_of, self._ident_idx = self.ident, np.flatnonzero(self.ident)
            self._y_ident = self.x[self._ident_idx]
            self._rows.clear()
            self._gram.clear()
        return self._ident_idx

    def _valid_index(self) -> np.ndarray:
        if self._valid_of is not self.valid:
            self._valid_of, self._valid_idx = self.valid, np.flatnonzero(self.valid)
        return self._valid_idx

    def _rows_of(self, A):
        """(identification rows of design block A, the same divided by their column scale, the scale
        max |.| [column units]): kept while A is in the design cache (a search step that varies one
        parameter rebuilds only the blocks that depend on it)."""
        hit = self._rows.get(id(A))
        if hit is not None and hit[0] is A:
            return hit[1]
        idx = self._ident_index()
        if sp_issparse(A):
            R = A[idx]
            sc = np.maximum(np.asarray(abs(R).max(axis=0).todense()).ravel(), 1e-30 / NM)
            Rs = R @ sparse_diag(1.0 / sc)
            out = (R, Rs, sc, (Rs.T @ Rs).toarray(), np.zeros(R.shape[1], bool))
        else:
            # the identification rows and max |.| per column over them and over the validation rows
            # (the vanishing-column rule, :meth:`_vanishing`) in one pass over A
            whole = A.shape[0] == self.valid.shape[0]
            R, peak, v_max = _rows_and_peaks(np.ascontiguousarray(A, dtype=np.float64), idx,
                                             self._valid_index() if whole else idx[:0])
            sc = np.maximum(peak, 1e-30 / NM)
            out = (R, R / sc, sc, None, peak < VANISHING * v_max if whole else np.zeros(A.shape[1], bool))
        held = {id(v) for v in self._cache.values()} | {id(v) for v in self._ones_cols.values()}
        for d in self.effect_data.values():
            held |= {id(v) for v in d.values()}
        if id(A) in held:
            for key in [k for k in self._rows if k not in held]:
                del self._rows[key]
            for key in [k for k, (arrays, _) in self._gram.items() if any(id(x) not in self._rows for x in arrays)]:
                del self._gram[key]
            self._rows[id(A)] = (A, out)
        return out

    def _gram_of(self, a_parts, b_parts, y=None):
        """Rs_a.T @ Rs_b of design blocks' scaled identification rows (:meth:`_rows_of`) side by side, each
        part (block, (first column, last column + 1), its rows); ``b_parts`` None: Rs_a.T @ y. Kept while
        every block's rows are: a search step that varies one parameter changes a few columns, and the
        normal equations' products of the others are those of the last step."""
        key = (tuple((id(A), j) for A, j, _ in a_parts), None if b_parts is None else tuple((id(B), j) for B, j, _ in b_parts))
        arrays = tuple(A for A, _, _ in a_parts) + (() if b_parts is None else tuple(B for B, _, _ in b_parts))
        hit = self._gram.get(key)
        if hit is not None and all(h is x for h, x in zip(hit[0], arrays)):
            return hit[1]
        Ra = _side_by_side(a_parts)
        if b_parts is None:
            out = Ra.T @ y
        elif len(b_parts) == 1 and sp_issparse(b_parts[0][2][1]):
            out = np.asarray(b_parts[0][2][1].T @ Ra).T
        else:
            out = Ra.T @ _side_by_side(b_parts)
        if all(self._rows.get(id(x), (None,))[0] is x for x in arrays):
            self._gram[key] = (arrays, out)
        return out

    def _vanishing(self, A: np.ndarray, ident_max: np.ndarray) -> np.ndarray:
        """Per column of the dense block A: does it vanish on the identification rows, below
        VANISHING x its largest value on any row judged (identification or validation)? Such a
        column (a decay that has died out before the first identification row, as the initial
        hysteretic charge's through the mechanics) is not determined there: scaled to its
        identification rows it fits their noise, with a coefficient that multiplies its far larger
        values on earlier validation rows (dev rec21: 1.9e107, a nominal residual of 7.9e18 nm)."""
        if A.shape[0] != self.valid.shape[0]:
            return np.zeros(A.shape[1], bool)
        # the validation rows alone: the identification rows' peak is ident_max already
        V = A[self.valid]
        v_max = np.array([np.maximum(V[:, j].max(initial=0.0), -V[:, j].min(initial=0.0)) for j in range(V.shape[1])])
        return ident_max < VANISHING * v_max

    def solve(self, spec: Spec, nl: np.ndarray, extra: dict):
        """(linear coefficients, model over the whole record [m], names) by least squares on the
        identification segment: normal equations of the column-scaled problem (Cholesky), fast for
        tall matrices (the squared condition number, < 1e10 here, leaves ~1e-6 relative accuracy).
        A sparse block (the drift's hat functions) enters the normal equations blockwise."""
        if len(self.runs) == 1:
            blocks, S, names = self.columns(spec, nl, extra, parts=True)
            coef, _, _ = self._coef_ident(spec, blocks, S, names)
            model, k = _blocks_times(blocks, coef)
            if S is not None:
                model += S @ coef[k:]
            return coef, model, names
        X, S, names = self.columns(spec, nl, extra)
        Xs = X[self.ident]
        peak = np.abs(Xs).max(axis=0)
        scale = np.maximum(peak, 1e-30 / NM)
        dead = self._vanishing(X, peak)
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
            dead = np.r_[dead, np.zeros(Ss.shape[1], bool)]
        scale *= NM                      # the solve is in nanometres
        coef = self._normal_solve(spec, names, G, rhs, Xs, None if S is None else Ss, y, dead, scale) / scale
        k = X.shape[1]
        model = X @ coef[:k]
        if S is not None:
            model += S @ coef[k:]
        return coef, model, names

    def residual_ident(self, spec: Spec, nl, extra):
        """The fit's residual on the identification rows [nm]: :meth:`solve`'s numbers (the same
        operations on the same rows), from the blocks' cached identification rows only (one record;
        the least-squares searches call this)."""
        if len(self.runs) > 1:
            _, model, _ = self.solve(spec, nl, extra)
            return (model - self.x)[self.ident] * NM
        blocks, S, names = self.columns(spec, nl, extra, parts=True)
        coef, Xu, Su = self._coef_ident(spec, blocks, S, names)
        model, k = _blocks_times(Xu, coef)
        if S is not None:
            model += Su @ coef[k:]
        return (model - self._y_ident) * NM

    def _coef_ident(self, spec: Spec, blocks, S, names):
        """(linear coefficients, dense and sparse design on the identification rows) of a one-record
        design given as blocks (columns(parts=True)): :meth:`solve`'s normal equations, each block's
        rows and column scale cached (:meth:`_rows_of`), the normal equations assembled from the
        blocks' products (:meth:`_gram_of`) without a copy of the design; the dense design is returned
        as its blocks of identification rows, each (rows, first column, last column + 1)."""
        rows = [self._rows_of(A) for A, _, _ in blocks]
        widths = [j1 - j0 for _, j0, j1 in blocks]
        offs = np.r_[0, np.cumsum(widths)].astype(int)
        k = int(offs[-1])
        self._ident_index()
        y = self._y_ident * NM
        Su = Ss = None
        ks = 0
        if S is not None:
            Su, Ss, s_scale, SS, s_dead = self._rows_of(S)
            ks = Ss.shape[1]
        G = np.empty((k + ks, k + ks))
        rhs = np.empty(k + ks)
        parts = [(A, (j0, j1), r) for (A, j0, j1), r in zip(blocks, rows)]
        # a wide block's products with the narrow ones in one product (one pass over its rows, which
        # dominate the cost: the FSM record's ~140 cross-coupling columns against the stage's and a
        # mode's few); the other pairs one by one
        wide = [w >= GROUP_WIDTH for w in widths]
        narrow = [q for q in range(len(blocks)) if not wide[q]]
        for p in range(len(blocks)):
            a0, a1 = offs[p], offs[p + 1]
            rhs[a0:a1] = self._gram_of([parts[p]], None, y)
            for q in range(p, len(blocks)):
                if wide[p] != wide[q]:
                    continue
                M = self._gram_of([parts[p]], [parts[q]])
                G[a0:a1, offs[q]:offs[q + 1]] = M
                if q != p:
                    G[offs[q]:offs[q + 1], a0:a1] = M.T
            if wide[p] and narrow:
                M = self._gram_of([parts[p]], [parts[q] for q in narrow])
                o = 0
                for q in narrow:
                    G[a0:a1, offs[q]:offs[q + 1]] = M[:, o:o + widths[q]]
                    G[offs[q]:offs[q + 1], a0:a1] = M[:, o:o + widths[q]].T
                    o += widths[q]
            if S is not None:
                C = self._gram_of([parts[p]], [(S, (0, ks), (Su, Ss))])     # (width, ks)
                G[a0:a1, k:] = C
                G[k:, a0:a1] = C.T
        scale = np.concatenate([r[2][j0:j1] for r, (_, j0, j1) in zip(rows, blocks)])
        dead = np.concatenate([r[4][j0:j1] for r, (_, j0, j1) in zip(rows, blocks)])
        if S is not None:
            G[k:, k:] = SS
            rhs[k:] = Ss.T @ y
            scale = np.r_[scale, s_scale]
            dead = np.r_[dead, s_dead]

        def design():
            # the scaled design itself: only a numerically singular system's least squares needs it
            return np.concatenate([r[1][:, j0:j1] for r, (_, j0, j1) in zip(rows, blocks)], axis=1)
        coef = self._normal_solve(spec, names, G, rhs, design, Ss, y, dead, scale * NM) / (scale * NM)
        return coef, [(r[0], j0, j1) for r, (_, j0, j1) in zip(rows, blocks)], Su

    def _normal_solve(self, spec: Spec, names, G, rhs, Xs, Ss, y, dead=None, scale=None):
        """Scaled coefficients of the normal equations G c = rhs (Cholesky), the signed columns' sign
        constraint applied (:func:`signed_solve`); numerically singular: least squares on the scaled
        design [Xs, Ss] itself (``Xs`` an array, or a function that makes it). ``dead``: columns that
        vanish on the identification rows (:meth:`_vanishing`), given coefficient 0. ``scale``: the
        coefficients' scale (scaled = SI x scale), for the directions the rows do not determine (:meth:`_bounded`)."""
        if dead is not None and dead.any():
            G, rhs = G.copy(), rhs.copy()
            G[dead, :] = 0.0
            G[:, dead] = 0.0
            G[dead, dead] = 1.0
            rhs[dead] = 0.0
        try:
            c, low = cho_factor(G)
            coef = cho_solve((c, low), rhs)
        except np.linalg.LinAlgError:
            Xs = Xs() if callable(Xs) else Xs
            if dead is not None and dead.any():
                Xs = Xs.copy()
                Xs[:, dead[:Xs.shape[1]]] = 0.0
            A = Xs if Ss is None else np.c_[Xs, Ss.toarray()]
            coef = np.linalg.lstsq(A, y, rcond=None)[0]
        if scale is not None:
            coef, G, rhs = self._bounded(spec, names, G, rhs, coef, scale)
        signed = self.signed_columns(spec, names)
        if signed.size:
            coef = signed_solve(G, rhs, coef, signed, self.gain_sign)
        return coef

    def _span_nm(self) -> tuple[float, float]:
        """(largest |x - its record's mean| [nm], sum of (x - its record's mean)^2 [nm^2]) on the
        identification rows."""
        self._ident_index()
        if self._span_of is not self._ident_of:
            span, ss = 0.0, 0.0
            for sl in self.slices:
                y = self.x[sl][self.ident[sl]] * NM
                if y.size:
                    d = y - y.mean()
                    span, ss = max(span, float(np.abs(d).max())), ss + float(d @ d)
            self._span_of, self._span = self._ident_of, (span, ss)
        return self._span

    def anchor(self, parent: "Fit", eff) -> None:
        """Record ``parent``'s coefficients as the values that ``parent`` plus ``eff`` keeps along the
        directions its identification rows do not determine (:meth:`_bounded`); the first parent of a
        model stands, so every solve of that model uses the same."""
        self.anchors.setdefault(tuple(e.name for e in parent.spec) + (eff.name,), dict(parent.coef))

    def _bounded(self, spec: Spec, names, G, rhs, coef, scale):
        """(coefficients, G, rhs) of a solve whose coefficients run beyond CONTRIB_CHECK x the record's
        span (the scaled coefficients are each column's peak contribution [nm]): the directions the
        identification rows do not determine within the span keep the parent's coefficients
        (:func:`determined_solve`, :meth:`anchor`; the nominal model: 0), so a model can always fit as
        its parent does. Along such a direction columns cancel each other on the identification rows and
        the model between them runs away: blindC dev2 rec14's drift hats and x offset at +-0.99 mm against
        the initial charge's column, on a 1.6 um stroke (the validation residual 1000x the parent's). Below
        the check a fit's weakly determined directions stay as least squares put them."""
        span, ss = self._span_nm()
        off = np.array([n.startswith("x_offset") for n in names], bool)
        if not np.abs(coef[~off]).max(initial=0.0) > CONTRIB_CHECK * span:
            return coef, G, rhs
        prior = self.anchors.get(tuple(e.name for e in spec), {})
        c0 = np.array([prior.get(n, 0.0) for n in names]) * np.asarray(scale)
        return determined_solve(G, rhs, coef, off, span, ss, len(self._y_ident), c0)

    def sse_ident(self, f: Fit) -> float:
        """Sum of squares of a fit on the identification blocks [m^2]."""
        return float(np.sum(((f.model - self.x)[self.ident]) ** 2))

    # ----- fitting -----
    def fit(self, spec: Spec, nl0: np.ndarray, lo: np.ndarray, hi: np.ndarray, extra=None, k_added=0,
            max_nfev: int = 40, stage_first: bool = False, hold_rate: bool = False, label: str | None = None,
            own_from: int | None = None, hold_parent: bool = False) -> Fit:
        """Least squares over the nonlinear parameters (the linear ones projected out).

        stage_first: first fit the new effect's own parameters (from index ``own_from``, default the
        last effect's) with the others held (cheap: the parent's basis is cached), then refine all of
        them jointly. hold_rate: the joint refinement keeps the hysteresis rate a of nl0 (every change
        of a re-integrates q_h). hold_parent: only that first stage (the parameters before ``own_from``
        stay at nl0's values and are not searched). max_nfev 0: the linear parameters only.
        """
        extra = extra or {}
        label = label or (spec[-1].name if spec else NOMINAL)
        nl0 = np.clip(np.asarray(nl0, dtype=float), lo + 1e-9, hi - 1e-9)
        if max_nfev == 0:
            return self._finish(spec, label, nl0, extra, k_added, lo, hi, None, slice(0))
        scale = np.maximum(hi - lo, 1e-3) / 10
        k0 = own_from if own_from is not None else len(nl0) - (len(spec[-1].nl_params(self)) if spec else 0)
        if hold_parent and len(nl0) <= k0:
            return self._finish(spec, label, nl0, extra, k_added, lo, hi, None, slice(0))
        if (stage_first or hold_parent) and len(nl0) > k0:
            head = nl0[:k0]
            r1 = least_squares(lambda v: self.residual_ident(spec, np.r_[head, v], extra), nl0[k0:],
                               bounds=(lo[k0:], hi[k0:]), x_scale=scale[k0:], diff_step=1e-5, max_nfev=max_nfev)
            nl0 = np.r_[head, r1.x]
            if hold_parent:
                return self._finish(spec, label, nl0, extra, k_added, lo, hi, r1.jac, slice(k0, len(nl0)))
            max_nfev = 8
        k = 1 if hold_rate else 0
        if k >= len(nl0):
            return self._finish(spec, label, nl0, extra, k_added, lo, hi, None, slice(0))
        res = least_squares(lambda v: self.residual_ident(spec, np.r_[nl0[:k], v], extra), nl0[k:],
                            bounds=(lo[k:], hi[k:]), x_scale=scale[k:], diff_step=1e-5, max_nfev=max_nfev)
        return self._finish(spec, label, np.r_[nl0[:k], res.x], extra, k_added, lo, hi, res.jac, slice(k, len(nl0)))

    def _finish(self, spec: Spec, label: str, x: np.ndarray, extra: dict, k_added: int, lo, hi, jac, searched) -> Fit:
        coef, model, names = self.solve(spec, x, extra)
        r = (model - self.x)[self.valid]
        rss = float(np.sum(r**2))
        a, a0bar, a1 = self.mech(x)
        params = {"a": a}
        if self.quasi_static:
            params["lag"] = a1
        else:
            params.update(a0bar=a0bar, a1=a1, resonance_hz=float(np.exp(x[1])), zeta=float(np.exp(x[2])))
        for e, v in zip(spec, self.split(spec, x)):
            params.update(e.params(self, v, extra.get(e.name, {})))
        n = int(self.valid.sum())
        f = Fit(label, params, dict(zip(names, map(float, coef))), model, rss, math.sqrt(rss / n), n, k_added,
                nl=np.asarray(x, dtype=float), lo=lo, hi=hi, extra=dict(extra), jac=jac, searched=searched,
                spec=tuple(spec), nuisance=self.nuisance)
        f.bic = bic(rss, n, k_added)
        f.rss_fit, f.n_fit = rss, n
        return f

    # ----- diagnostics of a fit
    def nl_labels(self, f: Fit) -> list[str]:
        return self.labels(f.spec)

    def at_bounds(self, f: Fit, *, only: set[str] | None = None) -> dict[str, str]:
        """Searched parameters that ended within 1 % of a bound (log parameters: of the bound's
        value; a parameter searched linearly: of its window); ``only``: these labels. A bound that
        is the parameter's value (EffectFit.bound_is_value) is not one."""
        return {lab: text for lab, is_value, text in self._bound_hits(f)
                if not is_value and (only is None or lab in only)}

    def pinned(self, f: Fit) -> set[str]:
        """Searched parameters that ended on a bound that is their value (e.g. an ideal amplifier behind
        a whole-sample delay): fixed there, so not part of the Jacobian's rank."""
        return {lab for lab, is_value, _ in self._bound_hits(f) if is_value}

    def _bound_hits(self, f: Fit):
        """(label, the bound is the value, text) of each searched parameter within 1 % of a bound."""
        labels, logs = self.labels(f.spec), self.is_log(f.spec)
        owner = [None] * self.k_nominal + [e for e in f.spec for _ in e.nl_params(self)]
        for j in range(len(f.nl)):
            lo, hi, v = f.lo[j], f.hi[j], f.nl[j]
            tol = math.log1p(AT_BOUND_REL) if logs[j] else AT_BOUND_REL * (hi - lo)
            val = (lambda z: float(np.exp(z))) if logs[j] else float
            side = "lower" if v - lo <= tol else "upper" if hi - v <= tol else None
            if side is None:
                continue
            e = owner[j]
            is_value = e is not None and e.bound_is_value(labels[j], side, f.extra.get(e.name, {}))
            yield labels[j], is_value, f"{val(v):.4g} at the {side} bound {val(lo if side == 'lower' else hi):.4g}"

    @_at_its_nuisances
    def std_errors(self, f: Fit, marginal: bool = False) -> dict[str, float]:
        """Relative standard errors [-] of the searched parameters (variable projection: the
        projected Jacobian gives their marginal covariance, Golub & Pereyra 2003) and of the
        linear coefficients (at the nonlinear optimum; ``marginal``: with the searched parameters
        free too, from the full Jacobian [X, dX/dnl coef], which is what "identified" means for a
        gain that trades against the hysteresis rate or the mode)."""
        out: dict[str, float] = {}
        X, S, names = self.columns(f.spec, f.nl, f.extra)
        coef = np.array([f.coef[n] for n in names])
        # a signed gain held at 0 by its constraint is not a parameter of this fit (nor "not identified")
        held = [j for j in self.signed_columns(f.spec, names) if coef[j] == 0]    # dense columns
        dense = np.setdiff1d(np.arange(X.shape[1]), held)
        if held:
            X = X[:, dense]
            names = [names[j] for j in dense] + names[len(dense) + len(held):]
            coef = np.r_[coef[dense], coef[len(dense) + len(held):]]
        Xi = X[self.ident]
        if S is not None:
            Xi = np.c_[Xi, S[self.ident].toarray()]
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
            labels = self.labels(f.spec)[f.searched]
            logs = self.is_log(f.spec)[f.searched]
            free = [j for j, lab in enumerate(labels) if lab not in self.pinned(f)]
            J, labels, logs = J[:, free], [labels[j] for j in free], [logs[j] for j in free]
            nl_searched = f.nl[f.searched][free]
        if f.jac is not None and f.jac.size and J.shape[1]:
            try:
                cov = np.linalg.pinv(J.T @ J, rcond=1e-13) * s2
                for j, (lab, lg) in enumerate(zip(labels, logs)):
                    e = math.sqrt(max(cov[j, j], 0.0))
                    # log parameters: the error of the log is the relative error
                    out[lab] = e if lg else e / max(abs(nl_searched[j]), 1e-300)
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
                    Xp = self.columns(f.spec, f.nl + d, f.extra)[0][:, dense]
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

    @_at_its_nuisances
    def effect_term(self, f: Fit, eff=None) -> np.ndarray:
        """The contribution of effect ``eff`` (default: the last of the fit's spec) to the fit's model
        [m] (whole record): its own columns times their coefficients, or, for an effect that changes
        the model itself (drive path, charge width), the model less that of the spec without it."""
        eff = eff if eff is not None else f.spec[-1]
        X, S, names = self.columns(f.spec, f.nl, f.extra)
        coef = np.array([f.coef[n] for n in names])
        mine = set(eff.shared_names(self)) | set(eff.own_names(self)) | set(eff.sparse_names(self))
        idx = [j for j, n in enumerate(names) if n.split("#")[0] in mine]
        if not idx:
            rest = tuple(e for e in f.spec if e is not eff)
            keep = np.concatenate([np.r_[f.nl[:self.k_nominal]]] + [v for e, v in zip(f.spec, self.split(f.spec, f.nl))
                                                                   if e is not eff])
            X0, S0, n0 = self.columns(rest, keep, f.extra)
            m0 = X0 @ np.array([f.coef[n] for n in n0[:X0.shape[1]]])
            if S0 is not None:
                m0 += S0 @ np.array([f.coef[n] for n in n0[X0.shape[1]:]])
            return f.model - m0
        k = X.shape[1]
        dense = [j for j in idx if j < k]
        sp = [j - k for j in idx if j >= k]
        out = X[:, dense] @ coef[dense] if dense else np.zeros(len(self.x))
        if sp:
            out = out + S[:, sp] @ coef[[k + j for j in sp]]
        return out

    @_at_its_nuisances
    def tangent(self, parent: Fit) -> np.ndarray:
        """Orthonormal basis (ident rows) of the parent model's tangent space: its linear columns
        and the derivatives of its model with respect to the searched parameters."""
        X, S, names = self.columns(parent.spec, parent.nl, parent.extra)
        if S is not None:
            X = np.c_[X, S.toarray()]
        cols = [X]
        coef = np.array([parent.coef[n] for n in names])
        for j in range(len(parent.nl)):
            d = np.zeros(len(parent.nl))
            d[j] = 1e-4
            Xp, Sp, _ = self.columns(parent.spec, parent.nl + d, parent.extra)
            if Sp is not None:
                Xp = np.c_[Xp, Sp.toarray()]
            cols.append(((Xp - X) @ coef / 1e-4)[:, None])
        A = np.concatenate(cols, axis=1)[self.ident]
        A = A / np.maximum(np.abs(A).max(axis=0), 1e-300)
        Q, R = np.linalg.qr(A)
        keep = np.abs(np.diag(R)) > 1e-10 * np.abs(np.diag(R)).max()
        return Q[:, keep]


@njit(cache=True)
def _rows_and_peaks(A, idx, vidx):
    """(A[idx], per column max(max, -min) over the rows idx, the same over the rows vidx with 0 included):
    the numbers of numpy's reductions (NaN propagates), in one pass over the rows."""
    k = A.shape[1]
    R = np.empty((idx.shape[0], k))
    peak = _peaks(A, idx, np.full(k, -np.inf), np.full(k, np.inf), R)
    # no rows to copy into: a flag argument would be a literal here, and a second signature of the kernel
    v_max = _peaks(A, vidx, np.zeros(k), np.zeros(k), np.empty((0, k)))
    return R, peak, v_max


@njit(cache=True)
def _peaks(A, rows, hi, lo, R):
    # max(max, -min) per column of A's rows from the starting extremes hi, lo; the rows copied into R if it has any
    bad = np.zeros(A.shape[1], np.bool_)
    copy = R.shape[0] > 0
    for r in range(rows.shape[0]):
        i = rows[r]
        for j in range(A.shape[1]):
            v = A[i, j]
            if copy:
                R[r, j] = v
            if v > hi[j]:
                hi[j] = v
            if v < lo[j]:
                lo[j] = v
            if v != v:
                bad[j] = True
    out = np.empty(A.shape[1])
    for j in range(A.shape[1]):
        out[j] = np.nan if bad[j] else max(hi[j], -lo[j])
    return out


def _side_by_side(parts) -> np.ndarray:
    """The scaled identification rows of design parts (block, (j0, j1), rows) side by side (one part: a view)."""
    if len(parts) == 1:
        _, (j0, j1), r = parts[0]
        return r[1][:, j0:j1]
    return np.concatenate([r[1][:, j0:j1] for _, (j0, j1), r in parts], axis=1)


def _blocks_times(blocks, coef: np.ndarray) -> tuple[np.ndarray, int]:
    """(sum over the blocks (array, first column, last column + 1) of their columns times their part of
    ``coef``, columns used): a design given as blocks times its coefficients, with no copy of it."""
    out, o = None, 0
    for A, j0, j1 in blocks:
        t = A[:, j0:j1] @ coef[o:o + j1 - j0]
        out = t if out is None else np.add(out, t, out=out)
        o += j1 - j0
    return out, o


def signed_solve(G: np.ndarray, rhs: np.ndarray, coef: np.ndarray, idx: np.ndarray, sign: float) -> np.ndarray:
    """The least-squares coefficients of normal equations G c = rhs with c[idx] of sign ``sign`` (or 0):
    exact. ``coef``: the unconstrained solution; if it is feasible it is the answer (a convex problem),
    else the free coefficients are projected out (the Schur complement of G on idx) and the signed ones
    solved by non-negative least squares (Lawson & Hanson 1974), the free ones then from them."""
    if np.all(sign * coef[idx] >= 0):
        return coef
    free = np.setdiff1d(np.arange(len(coef)), idx)
    Gfc = G[np.ix_(free, idx)]
    rhs_f = np.c_[Gfc, rhs[free]]
    try:
        Z = cho_solve(cho_factor(G[np.ix_(free, free)]), rhs_f)
    except np.linalg.LinAlgError:
        Z = np.linalg.lstsq(G[np.ix_(free, free)], rhs_f, rcond=None)[0]
    S = G[np.ix_(idx, idx)] - Gfc.T @ Z[:, :-1]
    b = sign * (rhs[idx] - Gfc.T @ Z[:, -1])
    # g^T S g - 2 b^T g as || M g - d ||^2 (S's numerically null directions dropped)
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    keep = w > 1e-12 * max(float(w.max()), 1e-300)
    M = np.sqrt(w[keep])[:, None] * V[:, keep].T
    d = (V[:, keep].T @ b) / np.sqrt(w[keep])
    g = sign * nnls(M, d)[0]
    out = np.empty_like(coef)
    out[idx] = g
    out[free] = Z[:, -1] - Z[:, :-1] @ g
    return out


def determined_solve(G: np.ndarray, rhs: np.ndarray, coef: np.ndarray, free: np.ndarray, span: float, ss: float,
                     n: int, c0: np.ndarray):
    """(coefficients, G, rhs) of the normal equations G c = rhs of a column-scaled least-squares problem
    (``coef``: their solution) with the directions the rows do not determine within ``span`` held at
    ``c0``'s values: with the ``free`` coefficients (the offsets) projected out, an eigenvector of the
    Schur complement whose standard error sqrt(sigma^2 / eigenvalue) exceeds ``span`` (sigma^2: the
    residual variance, from ``ss``, the data's sum of squares about the free columns' fit, over ``n``
    rows) takes c0's component; the others are least squares. G and rhs come back with those directions
    stiffened to c0 (a sign-constrained solve then keeps them)."""
    P, F = np.flatnonzero(~free), np.flatnonzero(free)
    Z = np.linalg.solve(G[np.ix_(F, F)], np.c_[G[np.ix_(F, P)], rhs[F]]) if F.size else np.zeros((0, P.size + 1))
    Gpp = G[np.ix_(P, P)] - G[np.ix_(P, F)] @ Z[:, :-1]
    rp = rhs[P] - G[np.ix_(P, F)] @ Z[:, -1]
    # the least-squares residual's variance: the sum of squares about the free fit less what the others explain
    sigma2 = max(ss - float(rp @ coef[P]), 0.0) / max(n - len(coef), 1)
    w, V = np.linalg.eigh(0.5 * (Gpp + Gpp.T))
    drop = w * span ** 2 < sigma2
    if not drop.any():
        return coef, G, rhs
    keep, Vd = ~drop, V[:, drop]
    held = Vd @ (Vd.T @ c0[P])
    cp = held + V[:, keep] @ ((V[:, keep].T @ rp) / w[keep])
    out = coef.copy()
    out[P] = cp
    out[F] = Z[:, -1] - Z[:, :-1] @ cp
    mu = max(float(w.max()), 1.0)
    Gs, rs = G.copy(), rhs.copy()
    Gs[np.ix_(P, P)] += (Vd * mu) @ Vd.T
    rs[P] += mu * held
    return out, Gs, rs


def _cancellation(pb: Problem, f: Fit) -> tuple[float, str, str]:
    """(largest column contribution / norm of the model without offsets, that column, the column
    that most opposes it) on the identification rows."""
    with pb.nuisance_of(f):
        X, _, names = pb.columns(f.spec, f.nl, f.extra)
    keep = [j for j, n in enumerate(names[:X.shape[1]]) if not n.startswith(("x_offset", "b0bar*qh0") + FREE_NAMES)]
    contrib = X[pb.ident][:, keep] * np.array([f.coef[names[j]] for j in keep])
    total = np.linalg.norm(contrib.sum(axis=1))
    norms = np.linalg.norm(contrib, axis=0)
    j = int(np.argmax(norms))
    dots = contrib.T @ contrib[:, j]
    dots[j] = 0.0
    i = int(np.argmin(dots))
    return float(norms[j] / max(total, 1e-300)), names[keep[j]], names[keep[i]]


def degenerate(pb: Problem, cand: Fit, parent: Fit, basis: np.ndarray, r_nom: float) -> str:
    """Why ``cand`` (``parent`` plus one effect, the last of its spec) cannot be told from its parent
    (or is no model at all); "" if admissible. ``basis``: the parent's tangent space
    (Problem.tangent), ``r_nom``: the parent's own cancellation ratio."""
    # a parameter the parent fit already ends at is the record's limit (listed in at_bound), not the candidate's
    held = pb.at_bounds(parent)
    bound = {k: v for k, v in pb.at_bounds(cand).items() if k not in held}
    if bound:
        k, v = next(iter(bound.items()))
        return f"parameter {k} {v}"
    why = cand.spec[-1].confounded(pb, cand, parent)
    if why:
        return why
    ratio, big, opp = _cancellation(pb, cand)
    if ratio > CANCEL_MAX and ratio > CANCEL_OVER_NOMINAL * r_nom:
        return (f"linear coefficients nearly cancel: column {big} is {ratio:.3g} times the model it sums to "
                f"(parent fit {r_nom:.3g}x), opposed by {opp}")
    se = pb.std_errors(cand)
    # the effect's searched parameters must each be determined; of its gains, at least one
    eff = cand.spec[-1]
    own = [p.label for p in eff.nl_params(pb) if p.label in se]
    bad = [(k, se[k]) for k in own if not se[k] <= UNDETERMINED_REL]
    gains = [(n, se[n]) for n in eff.determined_gains(pb) if n in se]
    if gains and all(not v <= UNDETERMINED_REL for _, v in gains):
        bad += gains
    if se.get("_rank_deficient") or bad:
        what = ", ".join(f"{k} (relative standard error {v:.3g})" for k, v in bad) or "the searched parameters"
        return f"Jacobian rank-deficient at the optimum: {what} not determined by the data"
    # what the candidate changes in the model; a move along the parent family lies in its tangent space
    d = (cand.model - parent.model)[pb.ident]
    nd = np.linalg.norm(d)
    if nd > 0:
        outside = np.linalg.norm(d - basis @ (basis.T @ d)) / nd
        if outside < OUTSIDE_MIN:
            return (f"indistinguishable from a change of the parent model's parameters: {outside * 100:.2g} % of its "
                    f"change to the model lies outside that model's tangent space (need {OUTSIDE_MIN * 100:g} %)")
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
    sse = [float(np.sum(pb.residual_ident((), np.r_[g, nl0[1:]], {}) ** 2)) for g in grid]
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
    fits = [pb.fit((), s, lo, hi) for s in starts]
    return min(fits, key=pb.sse_ident)




def try_mechanics(pb: Problem, quasi: Fit, refine=None, judge=None) -> tuple[Fit | None, str]:
    """The dynamic model on a record whose first look shows no resonance: start from the best
    of a coarse f1 grid (linear solves), refine (then ``refine(fit)``: the timing and anti-aliasing
    nuisances); (fit, "") if the record determines f1, else (None, why not). ``judge(fit)``: the
    dynamic fit with a drive path (or None): f1's determination, bound and BIC gain are judged on it
    (an amplifier's lag the dynamic fit lacks bends the mode into it, undetermined), the nominal
    dynamic fit is returned (the drive path stays a candidate of the selection)."""
    f_lo = pb.f_bounds[0]
    f_top = min(pb.f_bounds[1], 1.0 / (QUASI_STATIC_RATIO * pb.T_min))
    if f_top <= f_lo:
        # below 2.5 x 20 Hz sampling no first resonance of the search range is resolved: the bounds
        # would invert (scipy refuses them); say so instead of trying
        return None, (f"the sample rate {1.0 / pb.T_min:.4g} Hz resolves no first resonance: the time-domain fit "
                      f"would need f1 below {f_top:.3g} Hz (fs / {QUASI_STATIC_RATIO:g}), under the {f_lo:g} Hz floor "
                      "of the physical search range")
    pb.quasi_static = False
    try:
        nl0, lo, hi = _bounds_nominal(pb)
        grid = np.geomspace(min(2 * f_lo, math.sqrt(f_lo * f_top)), f_top, 10)
        if pb.look is not None and math.isfinite(pb.look.resonance_hz) and pb.look.resonance_hz < f_top:
            grid = np.r_[grid, pb.look.resonance_hz]      # the ARX poles, if any
        sse = [float(np.sum(pb.residual_ident((), np.r_[quasi.nl[0], math.log(f), math.log(0.05)], {}) ** 2))
               for f in grid]
        start = np.r_[quasi.nl[0], math.log(grid[int(np.argmin(sse))]), math.log(0.05)]
        dyn = pb.fit((), start, lo, np.r_[hi[0], math.log(f_top), hi[2]])
        if refine is not None:
            dyn = refine(dyn)
        seen = judge(dyn) if judge is not None else dyn
        se = pb.std_errors(seen)
        bound = pb.at_bounds(seen)
        e = se.get("resonance_hz", math.inf)
        f1 = seen.params["resonance_hz"]
        gain = quasi.bic - seen.bic
        path = f" with the drive path of {seen.effect}" if judge is not None else ""
        if "resonance_hz" in bound:
            why = f"the time-domain fit{path} ends at a bound of f1 ({bound['resonance_hz']})"
        elif not e <= IDENTIFIED_REL:
            why = f"the time-domain fit{path} leaves f1 = {f1:.4g} Hz undetermined (relative standard error {e:.2g})"
        elif gain < BIC_MIN_GAIN:
            why = f"the mechanics{path} (f1 = {f1:.4g} Hz) improve the validation BIC by only {gain:.1f}"
        else:
            return dyn, (f"mechanics identified by the time-domain fit{path}: f1 = {f1:.4g} Hz (relative standard "
                         f"error {e:.2g}), validation BIC {gain:.1f} better than quasi-static")
    except (ValueError, np.linalg.LinAlgError) as exc:
        why = f"the dynamic fit failed ({exc})"
    pb.quasi_static = True
    pb.nuisance = (False, 0, None)     # what a refine chose is the dynamic model's
    return None, why




def delayed_rows(X: np.ndarray, d: int) -> np.ndarray:
    """The rows of X (samples x columns) d >= 0 samples later: the first row held over the first d."""
    if d <= 0:
        return X
    d = min(d, X.shape[0])
    return np.concatenate([np.repeat(X[:1], d, axis=0), X[:X.shape[0] - d]])


def _current_solve(q: np.ndarray, T: float, i: np.ndarray) -> tuple[np.ndarray, float]:
    """(coefficients, residual sum of squares [A^2]) of the current (8) i = dq/dt + bias over the charge
    columns q at the samples (T [s]), differenced per sample, least squares with scaled columns."""
    X = np.empty((len(q) - 1, q.shape[1] + 1))
    np.subtract(q[1:], q[:-1], out=X[:, :-1])
    X[:, :-1] /= T
    X[:, -1] = 1.0
    # per column: an axis-0 max of a narrow C-order array is ~10x slower (the same numbers)
    sc = np.array([np.abs(X[:, j]).max() for j in range(X.shape[1])])
    sc[sc == 0] = 1.0
    y = np.asarray(i[1:], dtype=float)
    X /= sc
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    return coef / sc, float(np.sum((X @ coef - y) ** 2))


def current_fit(run: MeasuredRun, a: float, fine: int, shift: float = 0.0, hold: bool = False) -> dict[str, float] | None:
    """c, b, q_h0 and the current bias from the measured current, at the displacement fit's a (and
    its u->x timing, ``shift`` fine steps and ``hold``: the current is sampled like x)."""
    if run.i is None:
        return None
    d = Drive(shift=shift, hold=hold)
    coef, _ = _current_solve(charge_columns(*drive_path(run.u, run.T, fine, d), a, every=fine, lead=d.lead), run.T, run.i)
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
                      gain_qh0=own("b0bar*qh0"), x_offset=x_off, delay_s=_timing(pb, f)[0] * pb.T / pb.fine,
                      u_held=_timing(pb, f)[1], antialias_cutoff_hz=f.nuisance[2][0] / pb.T if f.nuisance[2] else 0.0,
                      antialias_span_samples=int(f.nuisance[2][1]) if f.nuisance[2] else 0)


def _timing(pb: Problem, f: Fit) -> tuple[float, bool]:
    """The u->x timing (delay [fine steps], u held) of fit ``f``: the record's, or the one an effect's
    drive path re-chose."""
    return next(((float(x["shift"]), bool(x.get("hold", f.nuisance[0]))) for x in f.extra.values() if isinstance(x, dict) and "shift" in x),
                (float(f.nuisance[1]), bool(f.nuisance[0])))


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


