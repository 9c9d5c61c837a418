"""`piezorun diagnose`: fit the paper's model to a measured run, test the residual, find the missing effect.

1. Nominal fit of (6) + (15) + sensor offset by variable projection: the hysteresis rate a and
   the mechanics (a0bar, a1) are searched (least squares), the products b0bar c, b0bar b,
   b0bar q_h0 and the offset solved linearly (see analysis/model.py). Nothing is fixed to the
   paper's tables, which only give the start values.
2. Segments: interleaved blocks; the fit uses the even blocks (identification), the residual
   is judged on the odd blocks (validation). Interleaving lets slow effects such as drift be
   represented across the whole record while every score is on data the fit did not see.
3. For each effect of plant/effects.py, the augmented model is fitted jointly with the nominal
   parameters (a second mode: with the mechanics a0bar, a1 and the linear products, the hysteresis
   rate staying at the nominal fit; drift, an additive sensor effect: with the linear part); its
   score is the validation BIC, N ln(RSS/N) + k ln N (k: parameters added).
4. The best effect is taken only if its BIC gain is significant and its residual is either
   consistent with the noise floor or at least halved; ``none`` when the nominal residual is
   already at the noise floor (estimated from the data), ``unexplained`` otherwise.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.sparse import diags as sparse_diag
from scipy.optimize import least_squares

from ..plant import effects as fx
from ..plant.parameters import StageParams
from . import residual as rs
from .measured import MeasuredRun
from .model import Drive, charge_basis, charge_columns, drive_path, mechanics

NM = 1e9
NOMINAL = "nominal"
# decision thresholds (stated in the report)
BIC_MIN_GAIN = 25.0      # validation BIC improvement required to accept an effect
NOISE_FACTOR_NONE = 1.15  # nominal residual within this factor of the noise floor: "none"
NOISE_FACTOR_OK = 1.25    # augmented residual within this factor: consistent with noise
MIN_REDUCTION = 2.0       # or the augmented residual at least this many times smaller


@dataclass
class Fit:
    effect: str
    params: dict[str, float]
    coef: dict[str, float]
    model: np.ndarray            # model displacement over the whole record [m]
    rss_val: float
    rms_val: float
    n_val: int
    k_added: int
    bic: float = 0.0
    notes: list[str] = field(default_factory=list)


class Problem:
    """The data, the segmentation and the design matrices of every candidate model."""

    def __init__(self, run: MeasuredRun, *, fine: int = 4, block: float | None = None, start: StageParams | None = None):
        self.run = run
        self.fine = fine
        self.T = run.T
        n = len(run.t)
        dur = run.t[-1] - run.t[0]
        block = block or min(0.25, dur / 20)
        L = max(int(round(block / self.T)), 50)
        blk = (np.arange(n) // L) % 2
        self.ident = blk == 0
        self.valid = blk == 1
        self.x = run.x
        p = start
        self.a0 = p.abc[0] if p else 0.0396
        self.a0bar0 = p.a0bar if p else 1.17e8
        self.a10 = p.a1 if p else 491.0
        # drift knots at least one block apart: every hat function spans an identification block,
        # so each validation block is interpolated from fitted knots around it (at most 48 knots:
        # the linear solve grows with their square)
        self.drift_degree = int(min(48, max(4, round(dur / block))))
        self._cache: dict = {}
        self._drift: np.ndarray | None = None

    # ----- design -----
    def _cached(self, key, make):
        # a least-squares step varies one parameter at a time: the drive path depends on the
        # drive only, the charge basis on a too, the mechanics on a0bar, a1, a mode on its own
        # parameters. Least recently used first out (a fine-grid basis is tens of MB).
        v = self._cache.pop(key, None)
        if v is None:
            v = make()
            while len(self._cache) >= 16:
                self._cache.pop(next(iter(self._cache)))
        self._cache[key] = v
        return v

    def charge(self, a: float, drive: Drive = Drive()) -> np.ndarray:
        """Fine-grid charge columns [u_act, h1, h0] (analysis/model.py), cached."""
        path = self._cached(("drive", drive), lambda: drive_path(self.run.u, self.T, self.fine, drive))
        return self._cached(("charge", a, drive), lambda: charge_columns(*path, a))

    def columns(self, effect: str, nl: np.ndarray, extra: dict):
        """(dense design (n, k), sparse design block or None, column names)."""
        a, a0bar, a1 = (float(v) for v in np.exp(nl[:3]))
        drive = Drive()
        if effect == "actuator_dynamics":
            drive = Drive(int(extra["delay"]), 1.0 / (2 * math.pi * float(np.exp(nl[3]))))
        h = self.T / self.fine
        X = self._cached((a, a0bar, a1, drive),
                         lambda: mechanics(self.charge(a, drive), h, a0bar, a1, self.fine))
        blocks = [X, np.ones((len(self.x), 1))]
        sparse_block = None
        names = ["b0bar*c", "b0bar*b", "b0bar*qh0", "x_offset"]
        if effect == "creep":
            blocks.append(np.stack([fx.lowpass(self.run.u, self.T, float(np.exp(lt))) for lt in nl[3:5]], axis=1))
            names += ["creep_gain_1", "creep_gain_2"]
        elif effect == "second_resonance":
            f2, z2 = float(np.exp(nl[3])), float(np.exp(nl[4]))
            C = self.charge(a)
            blocks.append(self._cached(("mode", a, f2, z2), lambda: fx.mode(C[:, :2], h, f2, z2, self.fine)))
            names += ["mode2_u", "mode2_h1"]
        elif effect == "drift":
            if self._drift is None:
                self._drift = fx.drift_basis(self.run.t, self.drift_degree)
            sparse_block = self._drift
            names += [f"drift_knot{d}" for d in range(1, self.drift_degree + 1)]
        elif effect == "periodic_disturbance":
            blocks.append(fx.periodic_basis(self.run.t, float(nl[3]), 3))
            names += [f"pickup_{'sin' if j % 2 == 0 else 'cos'}{j // 2 + 1}" for j in range(6)]
        # row-major blocks side by side: one pass (stacking strided columns is several times slower)
        return np.concatenate(blocks, axis=1), sparse_block, names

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
            # linear parameters only, the nonlinear ones held at nl0
            return self._finish(effect, nl0, extra, k_added)
        scale = np.maximum(hi - lo, 1e-3) / 10
        if stage_first and len(nl0) > 3:
            head = nl0[:3]
            r1 = least_squares(lambda v: self.residual_ident(effect, np.r_[head, v], extra), nl0[3:],
                               bounds=(lo[3:], hi[3:]), x_scale=scale[3:], diff_step=1e-5, max_nfev=max_nfev)
            nl0 = np.r_[head, r1.x]
            max_nfev = 8
        k = 1 if hold_rate else 0
        res = least_squares(lambda v: self.residual_ident(effect, np.r_[nl0[:k], v], extra), nl0[k:],
                            bounds=(lo[k:], hi[k:]), x_scale=scale[k:], diff_step=1e-5, max_nfev=max_nfev)
        return self._finish(effect, np.r_[nl0[:k], res.x], extra, k_added)

    def _finish(self, effect: str, x: np.ndarray, extra: dict, k_added: int) -> Fit:
        coef, model, names = self.solve(effect, x, extra)
        r = (model - self.x)[self.valid]
        rss = float(np.sum(r**2))
        params = {"a": float(np.exp(x[0])), "a0bar": float(np.exp(x[1])), "a1": float(np.exp(x[2]))}
        if effect == "creep":
            params.update(creep_tau_1=float(np.exp(x[3])), creep_tau_2=float(np.exp(x[4])))
        elif effect == "second_resonance":
            params.update(resonance_hz=float(np.exp(x[3])), resonance_zeta=float(np.exp(x[4])))
        elif effect == "actuator_dynamics":
            params.update(actuator_bandwidth_hz=1.0 / (2 * math.pi * float(np.exp(x[3]))),
                          actuator_delay=int(extra["delay"]))
        elif effect == "periodic_disturbance":
            params.update(pickup_hz=float(x[3]))
        n = int(self.valid.sum())
        f = Fit(effect, params, dict(zip(names, map(float, coef))), model, rss, math.sqrt(rss / n), n, k_added)
        f.bic = n * math.log(max(rss, 1e-300) / n) + k_added * math.log(n)
        return f


def _bounds_nominal(pb: Problem):
    nl0 = np.log([pb.a0, pb.a0bar0, pb.a10])
    lo = nl0 + np.log([0.2, 0.5, 0.1])
    hi = nl0 + np.log([5.0, 2.0, 10.0])
    return nl0, lo, hi


def fit_candidates(pb: Problem, nominal: Fit) -> list[Fit]:
    nl_n = np.log([nominal.params["a"], nominal.params["a0bar"], nominal.params["a1"]])
    _, lo_n, hi_n = _bounds_nominal(pb)
    fs = 1.0 / pb.T
    f1 = math.sqrt(nominal.params["a0bar"]) / (2 * math.pi)
    r_nom = (nominal.model - pb.x)
    out = []
    # creep: two elements, time constants from 10 ms to 30 s
    nl = np.r_[nl_n, np.log([0.2, 3.0])]
    out.append(pb.fit("creep", nl, np.r_[lo_n, np.log([5e-3, 5e-3])], np.r_[hi_n, np.log([60.0, 60.0])], k_added=4,
                      stage_first=True))
    # second resonance above the first, below Nyquist; start at the residual's spectral peak there
    f_lo, f_hi = 1.25 * f1, 0.48 * fs
    if f_hi > f_lo:
        # coarse grid in frequency (the cost surface is multimodal), then refine the best
        grid = np.geomspace(f_lo, f_hi, 10)
        sse = [np.sum(pb.residual_ident("second_resonance", np.r_[nl_n, np.log([f, 0.02])], {}) ** 2) for f in grid]
        fstart = float(grid[int(np.argmin(sse))])
        out.append(pb.fit("second_resonance", np.r_[nl_n, np.log([fstart, 0.02])],
                          np.r_[lo_n, np.log([f_lo, 1e-3])], np.r_[hi_n, np.log([f_hi, 0.5])], k_added=4,
                          stage_first=True, max_nfev=25, hold_rate=True))
    # actuator dynamics: time constant 0.1 us .. 3 ms (bandwidth ~50 Hz up to ideal) and a delay of
    # 0-3 whole samples; screen the (delay, time constant) grid, then fit from the best point
    # (the nominal fit may have bent the mechanics to mimic the lag: start them from the tables)
    nl_t, _, _ = _bounds_nominal(pb)
    nl_t[0] = nl_n[0]
    screen = [(d, tau) for d in range(4) for tau in (1e-7, 3e-5, 1e-4, 4e-4)]
    sse = [np.sum(pb.residual_ident("actuator_dynamics", np.r_[nl_t, np.log(tau)], {"delay": d}) ** 2)
           for d, tau in screen]
    d0, tau0 = screen[int(np.argmin(sse))]
    out.append(pb.fit("actuator_dynamics", np.r_[nl_t, np.log(tau0)], np.r_[lo_n, np.log(1e-7)],
                      np.r_[hi_n, np.log(3e-3)], extra={"delay": d0}, k_added=2, max_nfev=30))
    # drift: piecewise-linear hat functions in time; an additive sensor effect: the linear part (nominal products, offset, knots) is refitted
    # jointly; the mechanics and hysteresis rate stay at the nominal fit
    out.append(pb.fit("drift", nl_n, lo_n, hi_n, k_added=pb.drift_degree, max_nfev=0))
    # periodic disturbance: mains 40-70 Hz, three harmonics
    f0 = _pickup_frequency(pb, nl_n, r_nom, fs)
    step = 0.05 * fs / len(r_nom)
    out.append(pb.fit("periodic_disturbance", np.r_[nl_n, f0], np.r_[lo_n, f0 - step], np.r_[hi_n, f0 + step], k_added=7,
                      stage_first=True))
    return out


def _pickup_frequency(pb: Problem, nl_n: np.ndarray, r: np.ndarray, fs: float) -> float:
    """Mains frequency from the residual: zero-padded periodogram peak in 40-70 Hz, then a fine
    grid (the fit's cost is periodic in f0 with period ~1/duration, so local search alone fails)."""
    n = len(r)
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft((r - r.mean()) * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs)
    band = (f >= 40.0) & (f <= 70.0)
    f_peak = float(f[band][np.argmax(spec[band])])
    dur = n / fs
    grid = f_peak + np.linspace(-1.0, 1.0, 41) / dur
    # scored on the nominal residual (the nominal model held): the grid only has to find the basin
    ri, ti = r[pb.ident], pb.run.t[pb.ident]
    sse = []
    for g in grid:
        P = np.c_[fx.periodic_basis(ti, float(g), 3), np.ones(len(ti))]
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
    coef, *_ = np.linalg.lstsq(X[1:] / scale, run.i[1:], rcond=None)
    coef = coef / scale
    return {"c": float(coef[0]), "b": float(coef[1]), "qh0": float(coef[2]), "i_bias": float(coef[3])}


def diagnose(run: MeasuredRun, start: StageParams | None = None, fine: int = 4, *,
             progress: Callable[[int, int, str], None] | None = None) -> dict:
    """Everything diagnosis.json holds, plus the fits (key ``_fits``) for plots and recordings;
    ``progress(done, total, step)`` after each step."""
    pb = Problem(run, fine=fine, start=start)
    nl0, lo, hi = _bounds_nominal(pb)
    nominal = pb.fit(NOMINAL, nl0, lo, hi)
    if progress:
        progress(1, 3, "nominal fit")
    r_before = (nominal.model - pb.x)
    noise = rs.noise_floor(r_before)
    cands = fit_candidates(pb, nominal)
    if progress:
        progress(2, 3, "candidate effects")
    gains = {c.effect: nominal.bic - c.bic for c in cands}
    best = min(cands, key=lambda c: c.bic)
    before, after = nominal.rms_val, best.rms_val
    consistent = lambda rms: rms <= NOISE_FACTOR_OK * noise  # noqa: E731
    significant = gains[best.effect] >= BIC_MIN_GAIN
    if significant and (consistent(after) or before / after >= MIN_REDUCTION):
        effect, chosen = best.effect, best
        reason = (f"{best.effect} lowers the validation residual from {before * NM:.3g} to {after * NM:.3g} nm "
                  f"(BIC gain {gains[best.effect]:.1f}; noise floor {noise * NM:.3g} nm)")
    elif not significant and before <= NOISE_FACTOR_NONE * noise:
        effect, chosen = "none", nominal
        reason = (f"nominal residual {before * NM:.3g} nm is within {NOISE_FACTOR_NONE} x the noise floor "
                  f"{noise * NM:.3g} nm and no effect improves it significantly")
    else:
        effect, chosen = "unexplained", nominal
        reason = (f"residual {before * NM:.3g} nm against a noise floor of {noise * NM:.3g} nm; the best effect "
                  f"({best.effect}) reaches {after * NM:.3g} nm, neither noise level nor a {MIN_REDUCTION:g}x cut: "
                  "no effect of the library explains it")
    rv_before = r_before[pb.valid]
    rv_after = (chosen.model - pb.x)[pb.valid]
    cur = current_fit(run, chosen.params["a"], fine)
    if progress:
        progress(3, 3, "current fit")
    hyst = {"identified_from": "current and displacement" if cur else "displacement alone (no current column)"}
    if cur:
        hyst.update(cur)
        hyst["b0bar"] = chosen.coef["b0bar*c"] / cur["c"] if cur["c"] else float("nan")
    result = {
        "file": str(run.path),
        "effect": effect,
        "reason": reason,
        "residual_rms_before": before,
        "residual_rms_after": chosen.rms_val,
        "noise_rms": noise,
        "whiteness_before": rs.whiteness(rv_before),
        "whiteness_after": rs.whiteness(rv_after),
        "cross_correlation_before": rs.cross_correlations(r_before, run.u, run.t, run.T),
        "candidates": [
            {"effect": c.effect, "residual_rms": c.rms_val, "bic_gain": gains[c.effect], "params": c.params,
             "coefficients": c.coef}
            for c in cands
        ],
        "nominal": {"params": nominal.params, "coefficients": nominal.coef},
        "augmented": {"effect": chosen.effect, "params": chosen.params, "coefficients": chosen.coef},
        "hysteresis": hyst,
        "samples": len(run.t), "sample_rate_hz": 1.0 / run.T,
        "segments": {"identification_samples": int(pb.ident.sum()), "validation_samples": int(pb.valid.sum())},
        "warnings": run.warnings,
        "_fits": {"nominal": nominal, "chosen": chosen, "problem": pb},
    }
    return result


def write_json(path: Path, result: dict) -> None:
    from ..io.tables import atomic_write

    clean = {k: v for k, v in result.items() if not k.startswith("_")}
    atomic_write(path, json.dumps(clean, indent=2, sort_keys=False) + "\n")
