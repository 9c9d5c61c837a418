"""The fit side of each effect: one object per effect, all with the small protocol of :class:`EffectFit`.

A model is the nominal model (6) + (15) + sensor offset plus a tuple of these objects (a *spec*),
fitted jointly (problem.Problem); any number of effects compose, each in its place:

- ``drive``: the input transform (actuator side: a whole-sample delay and an amplifier lag);
- ``width``: the width of the charge's hysteresis (15), b (1 + w |du/dt|);
- ``shared_columns`` / ``own_columns`` / ``sparse``: extra linear columns (shared by every record,
  one set per record, or a sparse block over all records: creep bank, mode, pickup, drift knots).

Each object also says when it can be fitted (``admissible``), its searched parameters with a search
bound and a wider physical one (``bounds``; a fit that ends at a search bound is refitted once within
the physical bound before it is rejected), start values read from the data (``guess``, as lmfit's
models have), how many parameters it adds (``k_added``, each linear gain of the creep bank counted)
and its typed result (``result``). The pipeline names no effect: the candidates are ``CANDIDATES``.
Each effect's section is self-contained, so that it can move into ``piezorun/effects/<name>.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import block_diag as sparse_block_diag

from .. import bases
from ..diagnosis import ActuatorDynamics, Creep, Drift, PeriodicDisturbance, RateDependentHysteresis, SecondResonance
from .problem import Fit, Problem


@dataclass(frozen=True)
class NLParam:
    """A searched parameter of an effect: its label and whether it is searched in log."""

    label: str
    log: bool = True


@dataclass(frozen=True)
class Bounds:
    """Search and physical bounds of an effect's searched parameters (search coordinates: log where
    NLParam.log). The physical bounds contain the search bounds."""

    lo: np.ndarray
    hi: np.ndarray
    phys_lo: np.ndarray
    phys_hi: np.ndarray


def _b(lo, hi, plo=None, phi=None) -> Bounds:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Bounds(lo, hi, lo if plo is None else np.asarray(plo, float), hi if phi is None else np.asarray(phi, float))


class EffectFit:
    """The protocol (defaults: an effect that adds nothing). ``pb``: the Problem; ``parent``: the fit
    this effect is added to (its optimum is the start of the joint fit); ``v``: the effect's part of
    the search vector; ``ctx``: the model's hysteresis rate ``a``, ``drive``, ``width`` and ``extra``."""

    name: str = ""
    flexible: bool = False          # a bank that fits almost anything slow (chosen last among equals)
    stage_first: bool = False       # fit the effect's own parameters first, the parent's held
    hold_rate: bool = False         # the joint refinement keeps the hysteresis rate a
    max_nfev: int = 40
    refine: int = 1                 # how many of guess()'s starts are refined

    def setup(self, pb: Problem) -> dict:
        return {}

    def chunk_data(self, data: dict, rec: int) -> dict:
        """The data of a one-record chunk of record ``rec`` (long records, whole_record)."""
        return data

    def admissible(self, pb: Problem) -> str | None:
        """Why the effect cannot be fitted to this problem (None: it can)."""
        return None

    def nl_params(self, pb: Problem) -> list[NLParam]:
        return []

    def bounds(self, pb: Problem, parent: Fit) -> Bounds:
        return _b([], [])

    def guess(self, pb: Problem, parent: Fit, b: Bounds) -> list[tuple[np.ndarray, dict]]:
        """Start vectors (the whole search vector: the parent's optimum, then the effect's start) with
        the effect's discrete settings; the best ``refine`` of them are refined."""
        return [(np.r_[parent.nl, 0.5 * (b.lo + b.hi)], {})]

    def k_added(self, pb: Problem) -> int:
        return len(self.nl_params(pb))

    # how the effect changes the model
    def drive(self, pb: Problem, v: np.ndarray, extra: dict) -> tuple[int, float] | None:
        """(whole-sample delay, amplifier bandwidth [Hz]) of the drive path, or None (unchanged)."""
        return None

    def width(self, pb: Problem, v: np.ndarray) -> float:
        return 0.0

    def shared_columns(self, pb: Problem, rec: int, v: np.ndarray, ctx: dict) -> np.ndarray | None:
        return None

    def shared_names(self, pb: Problem) -> list[str]:
        return []

    def own_columns(self, pb: Problem, rec: int, v: np.ndarray, ctx: dict) -> np.ndarray | None:
        return None

    def own_names(self, pb: Problem) -> list[str]:
        return []

    def sparse(self, pb: Problem):
        """(sparse (n, m) block over all records, its names) or None."""
        return None

    def sparse_names(self, pb: Problem) -> list[str]:
        return []

    def determined_gains(self, pb: Problem) -> list[str]:
        """Linear coefficients of which at least one must be determined (else rank-deficient)."""
        return []

    def bound_is_value(self, label: str, side: str, extra: dict) -> bool:
        """A bound that is the parameter's value (not a limit of the search)."""
        return False

    def params(self, pb: Problem, v: np.ndarray, extra: dict) -> dict[str, float]:
        return {}

    def result(self, pb: Problem, f: Fit):
        """The effect's typed result (analysis/diagnosis.py) from a fit whose spec holds it."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<fit of {self.name}>"


def _grid_best(pb: Problem, spec, starts: list[np.ndarray], extra: dict) -> np.ndarray:
    """The start of ``starts`` with the smallest identification residual (linear solves only)."""
    sse = [float(np.sum(pb.residual_ident(spec, s, extra) ** 2)) for s in starts]
    return starts[int(np.argmin(sse))]


# ----------------------------------------------------------------------------- creep

CREEP_MIN_SAMPLES = 3.0   # the creep bank's fastest time constant: this many samples
CREEP_PER_DECADE = 2      # elements of the creep bank per decade of time constant
CREEP_JOINT_NFEV = 8      # evaluations of the joint refinement of the parent's parameters with the creep bank


class CreepFit(EffectFit):
    """Creep: a fixed log-spaced bank of first-order elements on u, CREEP_PER_DECADE per decade from
    1 ms to 1000 s (those between CREEP_MIN_SAMPLES samples and the longest record: bases.creep_bank),
    x_c = sum_i g_i u / (1 + s tau_i); gains linear, each counted in k (no two time constants collapse)."""

    name = "creep"
    flexible = True
    max_nfev = CREEP_JOINT_NFEV

    def setup(self, pb):
        return {"taus": bases.creep_bank(pb.T, [r.t[-1] - r.t[0] for r in pb.runs],
                                         min_samples=CREEP_MIN_SAMPLES, per_decade=CREEP_PER_DECADE)}

    def admissible(self, pb):
        return None if pb.data(self)["taus"] else "no creep time constant between 3 samples and the record's length"

    def guess(self, pb, parent, b):
        return [(parent.nl.copy(), {})]

    def k_added(self, pb):
        return len(pb.data(self)["taus"])

    def shared_columns(self, pb, rec, v, ctx):
        taus = pb.data(self)["taus"]
        return pb._cached(("creep", rec), lambda: np.stack([pb.lowpass_u(rec, tau) for tau in taus], axis=1))

    def shared_names(self, pb):
        return [f"creep_gain_{j + 1}" for j in range(len(pb.data(self)["taus"]))]

    determined_gains = shared_names

    def params(self, pb, v, extra):
        return {f"creep_tau_{j + 1}": tau for j, tau in enumerate(pb.data(self)["taus"])}

    def result(self, pb, f):
        taus = pb.data(self)["taus"]
        return Creep(gains=[f.coef[f"creep_gain_{j + 1}"] for j in range(len(taus))], taus=list(taus))


# ----------------------------------------------------------------------------- rate-dependent hysteresis

RATE_BOUNDS = (1e-3, 3.0)  # w |du/dt| at the records' typical rate within these (search)
RATE_PHYSICAL = (1e-4, 10.0)  # ... and within these (physical: a widening of the loop by 0.01 % .. 10x)
RATE_QUANTILE = 0.9       # the typical rate: this quantile of |du/dt| over the samples


class RateDependentHysteresisFit(EffectFit):
    """A rate term in the width of (15): b (1 + w |du/dt|), w searched in log around the records'
    typical rate (RATE_QUANTILE of |du/dt|), from the best of a coarse grid."""

    name = "rate_dependent_hysteresis"
    stage_first = True
    max_nfev = 25

    def setup(self, pb):
        v = float(np.quantile(np.abs(np.concatenate([np.diff(r.u) for r in pb.runs])), RATE_QUANTILE)) / pb.T
        return {"rate": max(v, 1e-12)}

    def nl_params(self, pb):
        return [NLParam("rate_width")]

    def bounds(self, pb, parent):
        v = pb.data(self)["rate"]
        return _b([math.log(RATE_BOUNDS[0] / v)], [math.log(RATE_BOUNDS[1] / v)],
                  [math.log(RATE_PHYSICAL[0] / v)], [math.log(RATE_PHYSICAL[1] / v)])

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        grid = [np.r_[parent.nl, g] for g in np.linspace(b.lo[0], b.hi[0], 7)]
        return [(_grid_best(pb, spec, grid, parent.extra), {})]

    def width(self, pb, v):
        return float(np.exp(v[0]))

    def params(self, pb, v, extra):
        return {"rate_width": float(np.exp(v[0]))}

    def result(self, pb, f):
        return RateDependentHysteresis(width=f.params["rate_width"])


# ----------------------------------------------------------------------------- second resonance

MODE2_MIN_RATIO = 1.25    # the second mode at least this many times the first resonance
MODE2_PHYSICAL_FS = 2.0   # ... and at most this many times the sample rate (the fine grid's Nyquist at fine = 4)
QUASI_STATIC_REASON = "not fitted: on a quasi-static record it cannot be told from the first mode's own low-frequency lag"


class SecondResonanceFit(EffectFit):
    """A second mode w2^2 / (s^2 + 2 zeta2 w2 s + w2^2) on the charge (its u and h1 columns), above the
    first; searched below F_MAX_FS fs, physically up to MODE2_PHYSICAL_FS fs (a mode above 0.45 fs
    still shapes the sampled response); coarse grid in frequency (the cost is multimodal)."""

    name = "second_resonance"
    stage_first = True
    hold_rate = True
    max_nfev = 25

    def admissible(self, pb):
        return QUASI_STATIC_REASON if pb.quasi_static else None

    def nl_params(self, pb):
        return [NLParam("resonance2_hz"), NLParam("resonance2_zeta")]

    def k_added(self, pb):
        return 4

    def bounds(self, pb, parent):
        fs = 1.0 / pb.T
        f1 = parent.params.get("resonance_hz", pb.f_bounds[0])
        f_lo, f_hi = MODE2_MIN_RATIO * f1, max(pb.F_MAX_FS * fs, 1.01 * MODE2_MIN_RATIO * f1)
        return _b(np.log([f_lo, 1e-3]), np.log([f_hi, 0.5]), np.log([f_lo, 1e-4]),
                  np.log([max(MODE2_PHYSICAL_FS * fs, f_hi), 1.0]))

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        grid = [np.r_[parent.nl, math.log(f), math.log(0.02)] for f in np.geomspace(np.exp(b.lo[0]), np.exp(b.hi[0]), 10)]
        return [(_grid_best(pb, spec, grid, parent.extra), {})]

    def shared_columns(self, pb, rec, v, ctx):
        f2, z2 = float(np.exp(v[0])), float(np.exp(v[1]))
        a, drive, width = ctx["a"], ctx["drive"], ctx["width"]
        C = pb.charge(a, drive, rec, width)
        h = pb.runs[rec].T / pb.fine
        return pb._cached(("mode", rec, a, drive, width, f2, z2), lambda: bases.mode(C[:, :2], h, f2, z2, pb.fine))

    def shared_names(self, pb):
        return ["mode2_u", "mode2_h1"]

    determined_gains = shared_names

    def params(self, pb, v, extra):
        return {"resonance2_hz": float(np.exp(v[0])), "resonance2_zeta": float(np.exp(v[1]))}

    def result(self, pb, f):
        c, p = f.coef, f.params
        _, a0bar, _ = pb.mech(f.nl)
        return SecondResonance(resonance_hz=p["resonance2_hz"], zeta=p["resonance2_zeta"],
                               # the mode has unit DC gain, W(s) has 1/a0bar: the ratio of static gains
                               gain=c["mode2_u"] * a0bar / c["b0bar*c"] if c["b0bar*c"] else math.nan,
                               gain_c=c["mode2_u"], gain_b=c["mode2_h1"])


# ----------------------------------------------------------------------------- actuator dynamics

TAU_IDEAL = 1e-7   # [s] the amplifier's time constant at which it counts as ideal (a pure delay remains)
TAU_MAX = 3e-3     # [s] search bound of the amplifier's time constant
TAU_PHYSICAL = 3e-2  # [s] physical bound (a 5 Hz amplifier)
DELAYS = range(4)  # whole samples of delay screened


class ActuatorDynamicsFit(EffectFit):
    """The drive path: a delay of 0-3 whole samples and a first-order amplifier (time constant
    TAU_IDEAL .. TAU_MAX, log) before the actuator. The (delay, time constant) grid is screened with
    the mechanics both at the parent's optimum and at the first look's (a nominal fit may have bent
    the mechanics to mimic the lag); the best points of the two best delays are refined."""

    name = "actuator_dynamics"
    refine = 2
    max_nfev = 30

    def admissible(self, pb):
        return QUASI_STATIC_REASON if pb.quasi_static else None

    def nl_params(self, pb):
        return [NLParam("actuator_time_constant")]

    def k_added(self, pb):
        return 2

    def bounds(self, pb, parent):
        return _b([math.log(TAU_IDEAL)], [math.log(TAU_MAX)], [math.log(TAU_IDEAL)], [math.log(TAU_PHYSICAL)])

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        look = parent.nl.copy()
        nl_t, _, _ = pb.nominal_bounds()
        look[1:pb.k_nominal] = nl_t[1:]
        best_of: dict[int, tuple[float, np.ndarray]] = {}
        for mech in (look, parent.nl):
            for d in DELAYS:
                for tau in (TAU_IDEAL, 3e-5, 1e-4, 4e-4):
                    s = np.r_[mech, math.log(tau)]
                    ex = dict(parent.extra, **{self.name: {"delay": d}})
                    e = float(np.sum(pb.residual_ident(spec, s, ex) ** 2))
                    if d not in best_of or e < best_of[d][0]:
                        best_of[d] = (e, s)
        order = sorted(best_of, key=lambda d: best_of[d][0])
        return [(best_of[d][1], {"delay": d}) for d in order]

    def drive(self, pb, v, extra):
        return int(extra.get("delay", 0)), 1.0 / (2 * math.pi * float(np.exp(v[0])))

    def bound_is_value(self, label, side, extra):
        # an ideal amplifier behind a whole-sample delay: the lower bound is the value 0
        return label == "actuator_time_constant" and side == "lower" and extra.get("delay", 0) >= 1

    def params(self, pb, v, extra):
        return {"actuator_bandwidth_hz": 1.0 / (2 * math.pi * float(np.exp(v[0]))),
                "actuator_delay": int(extra.get("delay", 0))}

    def result(self, pb, f):
        v = pb.split(f.spec, f.nl)[f.spec.index(self)]
        ideal = v[0] - math.log(TAU_IDEAL) <= math.log1p(0.01)
        return ActuatorDynamics(bandwidth_hz=0.0 if ideal else f.params["actuator_bandwidth_hz"],
                                delay_samples=int(f.params["actuator_delay"]), sample_rate_hz=1.0 / pb.T)


# ----------------------------------------------------------------------------- drift

DRIFT_MAX_KNOTS = 48      # over all records: the linear solve grows with their square


class DriftFit(EffectFit):
    """Sensor drift: piecewise-linear hat functions in time (bases.drift_basis), an additive sensor
    effect. Knots at least one identification block apart (every hat spans a block) and one drive
    period apart (a function linear over each period cannot follow what repeats with the drive); a
    short record gets fewer, down to one straight line. A parent fit of a drifting record bends the
    hysteresis rate to follow the drift: the rate's start from a coarse grid with the drift in the model."""

    name = "drift"
    max_nfev = 15

    def setup(self, pb):
        periods = pb.look.drive_periods_s if pb.look else []
        slowest = max(periods, default=0.0)
        degrees = []
        for rec, (r, L, s) in enumerate(zip(pb.runs, pb.blocks, pb.settle)):
            dur = r.t[-1] - r.t[s]
            spacing = max(L * r.T, slowest)
            d = int(min(DRIFT_MAX_KNOTS // len(pb.runs), max(1, round(dur / spacing))))
            sub = pb.subsets[rec]
            if sub is not None and len(sub.starts) > 1:      # every hat function's support holds a segment
                d = min(d, len(sub.starts) - 1)
            degrees.append(d)
        return {"degrees": degrees, "knot0": 0}

    def chunk_data(self, data, rec):
        return {"degrees": [data["degrees"][rec]], "knot0": data["knot0"] + int(sum(data["degrees"][:rec]))}

    def k_added(self, pb):
        return int(sum(pb.data(self)["degrees"]))

    def guess(self, pb, parent, b):
        spec = parent.spec + (self,)
        _, lo, hi = pb.nominal_bounds()
        grid = []
        for g in np.r_[parent.nl[0], np.linspace(lo[0] + 0.5, hi[0] - 0.5, 9)]:
            s = parent.nl.copy()
            s[0] = g
            grid.append(s)
        return [(_grid_best(pb, spec, grid, parent.extra), {})]

    def _block(self, pb, rec: int, d: int):
        r, sub = pb.runs[rec], pb.subsets[rec]
        if sub is None:
            return bases.drift_basis(r.t, d)
        # the hat functions of the whole source record, at the subset's times
        s = sub.source
        t_end = s.t[0] + s.T * (len(s.u) - 1)
        return bases.drift_basis(np.r_[s.t[0], r.t, t_end], d)[1:-1]

    def sparse(self, pb):
        data = pb.data(self)
        if "block" not in data:
            data["block"] = sparse_block_diag([self._block(pb, rec, d) for rec, d in enumerate(data["degrees"])],
                                              format="csr")
        return data["block"], self.sparse_names(pb)

    def sparse_names(self, pb):
        data = pb.data(self)
        return [f"drift_knot{data['knot0'] + d}" for d in range(1, int(sum(data["degrees"])) + 1)]

    def result(self, pb, f):
        names = self.sparse_names(pb)
        times = []
        for r, d in zip(pb.runs, pb.data(self)["degrees"]):
            times += list(r.t[0] + (r.t[-1] - r.t[0]) * np.arange(1, d + 1) / d)
        return Drift(knot_times=[float(v) for v in times], knot_values=[f.coef[k] for k in names])


# ----------------------------------------------------------------------------- periodic disturbance

PICKUP_BAND_HZ = (40.0, 70.0)   # mains
PICKUP_HARMONICS = 3


class PeriodicDisturbanceFit(EffectFit):
    """Mains pickup: PICKUP_HARMONICS harmonics of f0 in PICKUP_BAND_HZ, additive, per record; f0
    from the parent residual's zero-padded periodogram and a fine grid (the cost is periodic in f0
    with period ~1/duration), searched linearly within a window of 0.05 bins (physical: one bin)."""

    name = "periodic_disturbance"
    stage_first = True

    def nl_params(self, pb):
        return [NLParam("pickup_hz", log=False)]

    def k_added(self, pb):
        return 2 * PICKUP_HARMONICS * len(pb.runs) + 1

    def bounds(self, pb, parent):
        fs = 1.0 / pb.T
        f0 = _pickup_frequency(pb, parent.model - pb.x, fs)
        step = 0.05 * fs / len(pb.runs[0].t)
        wide = fs / len(pb.runs[0].t)
        return _b([f0 - step], [f0 + step], [f0 - wide], [f0 + wide])

    def guess(self, pb, parent, b):
        return [(np.r_[parent.nl, 0.5 * (b.lo[0] + b.hi[0])], {})]

    def own_columns(self, pb, rec, v, ctx):
        return bases.periodic_basis(pb.runs[rec].t, float(v[0]), PICKUP_HARMONICS)

    def own_names(self, pb):
        return [f"pickup_{'sin' if j % 2 == 0 else 'cos'}{j // 2 + 1}" for j in range(2 * PICKUP_HARMONICS)]

    def params(self, pb, v, extra):
        return {"pickup_hz": float(v[0])}

    def result(self, pb, f):
        sfx = "" if len(pb.runs) == 1 else "#0"
        amps, phs = [], []
        for h in range(1, PICKUP_HARMONICS + 1):
            s, co = f.coef[f"pickup_sin{h}{sfx}"], f.coef[f"pickup_cos{h}{sfx}"]
            amps.append(math.hypot(s, co))
            phs.append(math.atan2(co, s))
        return PeriodicDisturbance(pickup_hz=f.params["pickup_hz"], amplitudes=amps, phases=phs)


def _pickup_frequency(pb: Problem, r: np.ndarray, fs: float) -> float:
    """Mains frequency from the residual of the first record: zero-padded periodogram peak in the
    band, then a fine grid scored on the residual (the parent model held)."""
    sl = pb.slices[0]
    r = r[sl]
    n = len(r)
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    band = (f >= PICKUP_BAND_HZ[0]) & (f <= PICKUP_BAND_HZ[1])
    f_peak = float(f[band][np.argmax(spec[band])]) if np.any(band) else 50.0
    dur = n / fs
    grid = f_peak + np.linspace(-1.0, 1.0, 41) / dur
    ident = pb.ident[sl]
    ri, ti = r[ident], pb.runs[0].t[ident]
    sse = []
    for g in grid:
        P = np.c_[bases.periodic_basis(ti, float(g), PICKUP_HARMONICS), np.ones(len(ti))]
        c, *_ = np.linalg.lstsq(P, ri, rcond=None)
        sse.append(float(np.sum((ri - P @ c) ** 2)))
    return float(grid[int(np.argmin(sse))])


# ----------------------------------------------------------------------------- not an effect: the static probe

STATIC_PROBE = "static_function_of_x"


class StaticProbeFit(EffectFit):
    """Not an effect of the library: Legendre P2, P3 of the parent model's own displacement (scaled
    to [-1, 1] over the records), a static function of x (a sensor's or the actuator's static
    nonlinearity), fitted only to tell such a residual apart from the library's dynamic effects.
    Its columns come from ``extra`` (built from the parent model once: they do not follow the search)."""

    name = STATIC_PROBE
    max_nfev = 10

    def k_added(self, pb):
        return 2

    def guess(self, pb, parent, b):
        m = parent.model
        z = 2 * (m - m.min()) / max(float(np.ptp(m)), 1e-300) - 1
        cols = np.stack([0.5 * (3 * z * z - 1), 0.5 * (5 * z ** 3 - 3 * z)], axis=1)
        return [(parent.nl.copy(), {"static": [np.ascontiguousarray(cols[sl]) for sl in pb.slices]})]

    def shared_columns(self, pb, rec, v, ctx):
        return ctx["extra"][self.name]["static"][rec]

    def shared_names(self, pb):
        return ["static_P2", "static_P3"]

    def result(self, pb, f):
        return None


# ----------------------------------------------------------------------------- the candidates

CANDIDATES: tuple[EffectFit, ...] = (CreepFit(), RateDependentHysteresisFit(), SecondResonanceFit(),
                                     ActuatorDynamicsFit(), DriftFit(), PeriodicDisturbanceFit())
STATIC = StaticProbeFit()


def by_name(name: str) -> EffectFit:
    for e in CANDIDATES + (STATIC,):
        if e.name == name:
            return e
    raise KeyError(name)
