"""Cross-coupling: other measured drives of the same unit (``u_2``, ``u_3``, ... [V]) move x through
linear dynamic paths (issue 22). Multi-axis stages and mirrors couple their axes; the paper's
single-axis model (its (5)-(6): one mode driven by the one actuator) has no such input.

Form: x_c[k] = sum_j ( d_j u_j[k] + sum_i theta_ji psi_i(q) u_j[k] ), per drive j a direct gain d_j
[m/V] and ``order`` repetitions of an orthonormal rational basis psi_i [-] (theta_ji [m/V]).
The basis is Takenaka-Malmquist with the main path's poles: a complex pair gives the two Kautz
functions (Wahlberg 1994, "System identification using Kautz models", IEEE TAC 39(6), eq. 10),
a real pole a Laguerre function; each repetition passes the drive through the all-pass of the
poles before (Heuberger, Van den Hof, Wahlberg 2005, ch. 2). With the poles of the main path's
mode (the mode of (5)-(6), discretised exactly, z = exp(s T)) one repetition is any strictly
proper path sharing that mode; a wrong pole costs more repetitions, which the order rule pays
for. The columns are linear in (d, theta): they join the rest of the model's linear block and
are fitted jointly with it. Order per drive by BIC (n ln(RSS/n) + k ln n; Schwarz 1978).

Truth side (``simulate``): an excitation per extra drive (random-phase multisines) and a
continuous path k_j w^2 / (s^2 + 2 zeta w s + w^2) per drive, discretised exactly (ZOH of the
drive, as a DAC holds it).

Pure numpy / scipy functions of arrays; no other piezorun layer is imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ._fit import EffectFit

NAME = "cross_coupling"
side = "displacement"


class CrossCouplingError(ValueError):
    """Bad input of a cross-coupling function; ``str()`` is one line naming the argument."""


class Params(BaseModel):
    """The cross-coupling effect: fit settings and the truth path of a simulated stage."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    name: Literal["cross_coupling"] = Field(..., description="effect [-]")
    orders: list[int] | None = Field(None, description="fit: basis repetitions per other drive [-] (0: a static "
                                                        "gain only); None: each chosen by BIC")
    max_order: int = Field(4, ge=0, le=12, description="fit: largest basis repetitions the BIC tries per drive [-]")
    slow_pole_hz: float | None = Field(None, gt=0, description="fit: an extra real pole of the basis for a slow "
                                                                "path (creep-like coupling) [Hz]; None: none")
    gains: list[float] = Field([20e-9], min_length=1, description="truth: static gain of each other drive's path "
                                                                  "to x [m/V]")
    mode_hz: float = Field(900.0, gt=0, description="truth: the paths' mode [Hz]")
    zeta: float = Field(0.05, gt=0, lt=1, description="truth: the paths' damping ratio [-]")
    drive_amplitude: float = Field(5.0, gt=0, description="truth: RMS of each extra drive's excitation [V]")
    drive_band_hz: tuple[float, float] = Field((1.0, 500.0), description="truth: band of each extra drive's "
                                                                         "random-phase multisine [Hz]")

    @model_validator(mode="after")
    def _check(self):
        if self.orders is not None:
            if len(self.orders) != len(self.gains):
                raise ValueError(f"orders: {len(self.orders)} entries for {len(self.gains)} drives (gains)")
            if any(o < 0 or o > 12 for o in self.orders):
                raise ValueError(f"orders: each in 0..12 basis repetitions, got {self.orders}")
        lo, hi = self.drive_band_hz
        if not 0 < lo < hi:
            raise ValueError(f"drive_band_hz: need 0 < low < high [Hz], got ({lo:g}, {hi:g})")
        return self


@dataclass(frozen=True, kw_only=True)
class Path:
    """One drive's fitted path: ``poles`` the discrete poles of one repetition ([re, im], im >= 0 stands
    for a conjugate pair) [-]; ``order`` repetitions; ``direct`` [m/V]; ``coefficients`` [m/V] per basis
    function; ``static_gain`` G(1) [m/V]."""

    drive: str
    order: int
    poles: list[list[float]]
    direct: float
    coefficients: list[float]
    static_gain: float


@dataclass(frozen=True, kw_only=True)
class Result:
    name: ClassVar[str] = NAME
    sample_time: float = field(metadata={"unit": "s"})
    paths: list[Path] = field(metadata={"unit": "m/V"})

    def contribution(self, drives: np.ndarray) -> np.ndarray:
        """x_c [m] of the other drives (n, m) [V], started at rest."""
        d = _drives(drives, len(self.paths))
        out = np.zeros(d.shape[0])
        for j, p in enumerate(self.paths):
            out += path_response(d[:, j], p.poles, p.order, p.direct, p.coefficients)
        return out


# ----- poles and basis -----

def mode_poles(mode_hz: float, zeta: float, T: float) -> list[list[float]]:
    """The discrete pole pair z = exp(s T) of a mode s^2 + 2 zeta w s + w^2 (the main path's, (5)-(6)),
    as [[re, im]] with im >= 0; an overdamped or critically damped mode gives two real poles."""
    _positive(T, "T [s]")
    _positive(mode_hz, "mode_hz [Hz]")
    if not (math.isfinite(zeta) and zeta > 0):
        raise CrossCouplingError(f"zeta: must be a finite damping ratio > 0 [-], got {zeta!r}")
    w = 2 * math.pi * mode_hz
    if zeta < 1:
        z = np.exp(complex(-zeta * w, w * math.sqrt(1 - zeta * zeta)) * T)
        return [[float(z.real), float(abs(z.imag))]]
    r = math.sqrt(zeta * zeta - 1)
    return [[math.exp((-zeta + r) * w * T), 0.0], [math.exp((-zeta - r) * w * T), 0.0]]


def real_pole(f_hz: float, T: float) -> list[float]:
    """The discrete real pole exp(-2 pi f T) of a first-order lag at f_hz [Hz]."""
    _positive(f_hz, "slow_pole_hz [Hz]")
    return [math.exp(-2 * math.pi * f_hz * T), 0.0]


def _check_poles(poles) -> list[tuple[float, float]]:
    out = []
    if len(poles) == 0:
        raise CrossCouplingError("poles: at least one pole is needed for the basis")
    for k, p in enumerate(poles):
        if len(p) != 2 or not all(math.isfinite(float(v)) for v in p):
            raise CrossCouplingError(f"poles[{k}]: need [re, im], finite, got {p!r}")
        re, im = float(p[0]), abs(float(p[1]))
        if not math.hypot(re, im) < 1.0:
            raise CrossCouplingError(f"poles[{k}]: |z| = {math.hypot(re, im):.6g} is not inside the unit circle "
                                     "(an unstable or integrating basis)")
        out.append((re, im))
    return out


def _sections(poles, order: int):
    """(kind, coefficients) of every basis section, the pole set repeated ``order`` times."""
    secs = []
    for re, im in _check_poles(poles) * order:
        if im == 0.0:
            a = re
            secs.append(("real", a))
        else:
            c = -(re * re + im * im)
            b = 2 * re / (1 - c)      # Wahlberg 1994: z^2 + b (c - 1) z - c has the pair as roots
            secs.append(("pair", (b, c)))
    return secs


def basis_size(poles, order: int) -> int:
    """Basis functions of ``order`` repetitions (1 per real pole, 2 per pair), the direct term not counted."""
    return order * sum(1 if float(abs(p[1])) == 0.0 else 2 for p in poles)


def basis(u: np.ndarray, poles, order: int) -> np.ndarray:
    """(n, basis_size) columns psi_i(q) u of one drive u (n,) [V], started at rest."""
    from scipy.signal import lfilter

    if not isinstance(order, (int, np.integer)) or order < 0:
        raise CrossCouplingError(f"order: need an integer >= 0 basis repetitions, got {order!r}")
    u = np.asarray(u, dtype=np.float64)
    cols = []
    w = u
    for kind, coef in _sections(poles, int(order)):
        if kind == "real":
            a = coef
            cols.append(lfilter([0.0, math.sqrt(1 - a * a)], [1.0, -a], w))
            w = lfilter([-a, 1.0], [1.0, -a], w)          # all-pass (1 - a z) / (z - a)
        else:
            b, c = coef
            den = [1.0, b * (c - 1), -c]
            g = math.sqrt(1 - c * c)
            cols.append(lfilter([0.0, g, -g * b], den, w))
            cols.append(lfilter([0.0, 0.0, g * math.sqrt(1 - b * b)], den, w))
            w = lfilter([-c, b * (c - 1), 1.0], den, w)   # all-pass of the pair
    return np.stack(cols, axis=1) if cols else np.zeros((len(u), 0))


def columns(drives: np.ndarray, T: float, orders, poles) -> tuple[np.ndarray, list[slice]]:
    """The linear columns of every drive's path: (n, k) [V] and, per drive, the slice of its columns
    (first the direct term u_j, then its basis). ``drives`` (n, m) [V]; ``orders`` one per drive."""
    _positive(T, "T [s]")
    d = _drives(drives)
    orders = _orders(orders, d.shape[1])
    blocks, where, k = [], [], 0
    for j in range(d.shape[1]):
        b = np.column_stack([d[:, j], basis(d[:, j], poles, orders[j])])
        blocks.append(b)
        where.append(slice(k, k + b.shape[1]))
        k += b.shape[1]
    return np.concatenate(blocks, axis=1), where


def path_response(u: np.ndarray, poles, order: int, direct: float, coefficients) -> np.ndarray:
    """x_c [m] of one drive u (n,) [V] through a path (direct [m/V], coefficients [m/V] of the basis)."""
    B = basis(u, poles, order)
    c = np.asarray(coefficients, dtype=np.float64)
    if c.shape != (B.shape[1],):
        raise CrossCouplingError(f"coefficients: {c.size} given, the basis of order {order} has {B.shape[1]}")
    return float(direct) * np.asarray(u, dtype=np.float64) + B @ c


def basis_frequency_response(poles, order: int, f_hz: np.ndarray, T: float) -> np.ndarray:
    """(len(f), basis_size) responses psi_i(exp(j 2 pi f T)) [-]: the closed form of :func:`basis`."""
    _positive(T, "T [s]")
    z = np.exp(1j * 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=np.float64)) * T)
    out, inner = [], np.ones_like(z)
    for kind, coef in _sections(poles, int(order)):
        if kind == "real":
            a = coef
            out.append(inner * math.sqrt(1 - a * a) / (z - a))
            inner = inner * (1 - a * z) / (z - a)
        else:
            b, c = coef
            den = z * z + b * (c - 1) * z - c
            g = math.sqrt(1 - c * c)
            out.append(inner * g * (z - b) / den)
            out.append(inner * g * math.sqrt(1 - b * b) / den)
            inner = inner * (-c * z * z + b * (c - 1) * z + 1) / den
    return np.stack(out, axis=1) if out else np.zeros((len(z), 0), complex)


def frequency_response(p: Path, f_hz: np.ndarray, T: float) -> np.ndarray:
    """A fitted path's response at f_hz [Hz] [m/V]."""
    return p.direct + basis_frequency_response(p.poles, p.order, f_hz, T) @ np.asarray(p.coefficients)


# ----- fit -----

def bic(rss: float, n: int, k: int) -> float:
    """Schwarz's criterion n ln(RSS / n) + k ln n [-] of a least-squares fit with k coefficients."""
    return n * math.log(max(rss, 1e-300) / n) + k * math.log(n)


def _lstsq(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    # columns scaled to unit norm: drives in V and basis outputs of very different sizes
    s = np.linalg.norm(A, axis=0)
    s[s == 0] = 1.0
    c, *_ = np.linalg.lstsq(A / s, y, rcond=None)
    c = c / s
    r = y - A @ c
    return c, float(r @ r)


def fit(y: np.ndarray, drives: np.ndarray, T: float, poles, *, names: tuple[str, ...] | None = None,
        orders=None, max_order: int = 4, base: np.ndarray | None = None,
        fit_mask: np.ndarray | None = None) -> tuple[Result, np.ndarray, dict]:
    """Least squares of y (n,) [m] on the paths of the other drives (n, m) [V] jointly with ``base``
    (n, p), the rest of the model's linear columns (e.g. the main path); ``fit_mask`` the samples fitted
    (e.g. after a warm-up). ``orders`` per drive, or None: each by BIC, coordinate-wise from 0 up to
    ``max_order`` until no drive's change lowers it. Returns (Result, base coefficients, info: bic,
    rss, samples, orders tried)."""
    y = np.asarray(y, dtype=np.float64)
    d = _drives(drives)
    n, m = d.shape
    if y.shape != (n,):
        raise CrossCouplingError(f"y: {y.shape[0] if y.ndim else 0} samples, drives have {n}")
    if not np.all(np.isfinite(y)):
        raise CrossCouplingError("y: not finite everywhere")
    base = np.zeros((n, 0)) if base is None else np.asarray(base, dtype=np.float64).reshape(n, -1)
    mask = np.ones(n, bool) if fit_mask is None else np.asarray(fit_mask, bool)
    names = tuple(names) if names is not None else tuple(f"u_{j + 2}" for j in range(m))
    if len(names) != m:
        raise CrossCouplingError(f"names: {len(names)} for {m} drives")
    if not isinstance(max_order, (int, np.integer)) or max_order < 0:
        raise CrossCouplingError(f"max_order: need an integer >= 0, got {max_order!r}")
    # every drive's columns at the largest order tried; an order takes a prefix of them (nested)
    top = _orders(orders, m) if orders is not None else [int(max_order)] * m
    per = [np.column_stack([d[:, j], basis(d[:, j], poles, top[j])]) for j in range(m)]
    nfit = int(mask.sum())
    kmax = base.shape[1] + sum(p.shape[1] for p in per)
    if nfit <= kmax + 1:
        raise CrossCouplingError(f"y: {nfit} fitted samples for up to {kmax} coefficients: too short a record")
    size1 = basis_size(poles, 1)

    def design(o):
        return np.concatenate([base] + [per[j][:, :1 + size1 * o[j]] for j in range(m)], axis=1)

    def score(o):
        A = design(o)
        _, rss = _lstsq(A[mask], y[mask])
        return bic(rss, nfit, A.shape[1])

    tried: dict[tuple, float] = {}
    if orders is not None:
        cur = list(top)
    else:
        cur = [0] * m
        tried[tuple(cur)] = score(cur)
        improved = True
        while improved:
            improved = False
            for j in range(m):
                best_o, best_b = cur[j], tried[tuple(cur)]
                for o in range(max_order + 1):
                    cand = cur.copy()
                    cand[j] = o
                    key = tuple(cand)
                    if key not in tried:
                        tried[key] = score(cand)
                    if tried[key] < best_b - 1e-9:
                        best_o, best_b = o, tried[key]
                if best_o != cur[j]:
                    cur[j] = best_o
                    improved = True
    A = design(cur)
    coef, rss = _lstsq(A[mask], y[mask])
    pb = base.shape[1]
    paths, k = [], pb
    pl = [[float(p[0]), abs(float(p[1]))] for p in poles]
    for j in range(m):
        w = 1 + size1 * cur[j]
        c = coef[k:k + w]
        k += w
        g1 = basis_frequency_response(pl, cur[j], np.array([0.0]), 1.0)[0].real if cur[j] else np.zeros(0)
        paths.append(Path(drive=names[j], order=int(cur[j]), poles=pl, direct=float(c[0]),
                          coefficients=[float(v) for v in c[1:]], static_gain=float(c[0] + g1 @ c[1:])))
    info = {"bic": bic(rss, nfit, A.shape[1]), "rss": rss, "samples": nfit,
            "orders_tried": {",".join(map(str, kk)): v for kk, v in sorted(tried.items())}}
    return Result(sample_time=float(T), paths=paths), coef[:pb], info


# ----- truth side -----

def excitation(n: int, T: float, m: int, rng: np.random.Generator, *, rms: float = 5.0,
               band_hz: tuple[float, float] = (1.0, 500.0)) -> np.ndarray:
    """(n, m) extra drives [V]: each a random-phase multisine of the record's frequency lines in band_hz
    [Hz] (the FSM benchmark's excitation), scaled to ``rms`` [V]; independent phases per drive."""
    _positive(T, "T [s]")
    if n < 2 or m < 1:
        raise CrossCouplingError(f"n, m: need at least 2 samples and 1 drive, got {n}, {m}")
    f = np.fft.rfftfreq(n, T)
    lines = np.nonzero((f >= band_hz[0]) & (f <= min(band_hz[1], 0.45 / T)))[0]
    if not len(lines):
        raise CrossCouplingError(f"band_hz: no frequency line of a {n * T:.4g} s record in "
                                 f"{band_hz[0]:g}-{band_hz[1]:g} Hz")
    out = np.empty((n, m))
    for j in range(m):
        X = np.zeros(len(f), complex)
        X[lines] = np.exp(1j * rng.uniform(0, 2 * np.pi, len(lines)))
        v = np.fft.irfft(X, n)
        out[:, j] = v * (rms / np.sqrt(np.mean(v * v)))
    return out


def truth_paths(drives: np.ndarray, T: float, gains, mode_hz: float, zeta: float) -> np.ndarray:
    """x_c [m] of the other drives (n, m) [V] through k_j w^2 / (s^2 + 2 zeta w s + w^2), exact ZOH of
    each drive (a DAC holds it), started at rest; gains k_j [m/V]."""
    from scipy.signal import cont2discrete, lfilter

    _positive(T, "T [s]")
    d = _drives(drives, len(gains))
    w = 2 * math.pi * mode_hz
    num, den, _ = cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), T, method="zoh")
    out = np.zeros(d.shape[0])
    for j, k in enumerate(gains):
        out += float(k) * lfilter(np.ravel(num), den, d[:, j])
    return out


def truth(p: Params, *, n: int, T: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(drives (n, m) [V], their displacement x_c (n,) [m]) of a cross-coupled stage: what ``simulate``
    adds to x and records as ``u_2``, ``u_3``, ..."""
    d = excitation(n, T, len(p.gains), rng, rms=p.drive_amplitude, band_hz=p.drive_band_hz)
    return d, truth_paths(d, T, p.gains, p.mode_hz, p.zeta)


def describe(r: Result) -> str:
    return "; ".join(f"{p.drive}: order {p.order}, static gain {p.static_gain * 1e9:.4g} nm/V" for p in r.paths)


# ----- argument checks -----

def _positive(v: float, what: str) -> None:
    """``what`` is 'name [unit]'."""
    if not (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(v) and v > 0):
        name, _, unit = what.partition(" ")
        raise CrossCouplingError(f"{name}: must be finite and > 0 {unit}, got {v!r}")


def _drives(drives, m: int | None = None) -> np.ndarray:
    d = np.asarray(drives, dtype=np.float64)
    if d.ndim == 1:
        d = d[:, None]
    if d.ndim != 2 or d.shape[0] < 2 or d.shape[1] < 1:
        raise CrossCouplingError(f"drives: need an (n, m) array of n >= 2 samples of m >= 1 drives [V], "
                                 f"got shape {np.shape(drives)}")
    if m is not None and d.shape[1] != m:
        raise CrossCouplingError(f"drives: {d.shape[1]} columns for {m} paths")
    if not np.all(np.isfinite(d)):
        j = int(np.argmin(np.all(np.isfinite(d), axis=0)))
        raise CrossCouplingError(f"drives: column {j} is not finite everywhere")
    return d


def _orders(orders, m: int) -> list[int]:
    o = list(orders) if isinstance(orders, (list, tuple, np.ndarray)) else [orders] * m
    if len(o) != m or not all(isinstance(v, (int, np.integer)) and v >= 0 for v in o):
        raise CrossCouplingError(f"orders: need {m} integers >= 0 (one per drive), got {orders!r}")
    return [int(v) for v in o]


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

MAX_FIT_ORDER = 4     # basis repetitions the diagnosis' BIC tries per other drive


class Fit(EffectFit):
    """The other drives' paths as linear columns of the model (:func:`columns`), fitted jointly with
    the rest: the basis on the parent fit's first mode (the discrete poles of its a0bar, a1; on a
    quasi-static record a real pole at its lag), each drive's order chosen by BIC (:func:`fit`,
    coordinate-wise up to MAX_FIT_ORDER) against the parent's linear columns on the identification
    blocks, then held; every coefficient counted in k."""

    name = NAME
    max_nfev = 8

    def admissible(self, pb):
        if any(s is not None for s in pb.subsets):
            return "long records: the other drives are not carried into the fitted segments"
        names = {tuple(getattr(r.drives, "names", ())) for r in pb.runs}
        if names == {()}:
            return "no other drive recorded (CSV columns / MCAP fields u_2, u_3, ...)"
        if len(names) > 1:
            return "the records hold different other drives"
        return None

    def _poles(self, pb, parent):
        if pb.quasi_static:
            lag = parent.params["lag"]
            return [real_pole(1.0 / (2 * math.pi * max(lag, 1e-9)), pb.T)]
        return mode_poles(parent.params["resonance_hz"], parent.params["zeta"], pb.T)

    def guess(self, pb, parent, b):
        poles = self._poles(pb, parent)
        X, S, _ = pb.columns(parent.spec, parent.nl, parent.extra)
        if S is not None:
            X = np.c_[X, S.toarray()]
        drives = np.concatenate([r.drives.values for r in pb.runs])
        res, _, _ = fit(pb.x, drives, pb.T, poles, names=pb.runs[0].drives.names, base=X, fit_mask=pb.ident,
                        max_order=MAX_FIT_ORDER)
        data = pb.data(self)
        data.update(poles=poles, orders=[p.order for p in res.paths], names=list(pb.runs[0].drives.names))
        data.pop("cols", None)
        return [(parent.nl.copy(), {})]

    def k_added(self, pb):
        return len(self.shared_names(pb))

    def shared_columns(self, pb, rec, v, ctx):
        d = pb.data(self)
        key = ("cross", rec, tuple(d["orders"]), tuple(map(tuple, d["poles"])))
        return pb.cached(key, lambda: columns(pb.runs[rec].drives.values, pb.T, d["orders"], d["poles"])[0])

    def shared_names(self, pb):
        d = pb.data(self)
        if "orders" not in d:
            return []
        size1 = basis_size(d["poles"], 1)
        return [f"xc_{n}_{i}" for n, o in zip(d["names"], d["orders"]) for i in range(1 + size1 * o)]

    determined_gains = shared_names

    def params(self, pb, v, extra):
        d = pb.data(self)
        return {f"xc_order_{n}": float(o) for n, o in zip(d.get("names", []), d.get("orders", []))}

    def result(self, pb, f):
        d = pb.data(self)
        size1 = basis_size(d["poles"], 1)
        pl = [[float(p[0]), abs(float(p[1]))] for p in d["poles"]]
        paths = []
        for n, o in zip(d["names"], d["orders"]):
            c = np.array([f.coef[f"xc_{n}_{i}"] for i in range(1 + size1 * o)])
            g1 = basis_frequency_response(pl, o, np.array([0.0]), 1.0)[0].real if o else np.zeros(0)
            paths.append(Path(drive=n, order=int(o), poles=pl, direct=float(c[0]),
                              coefficients=[float(x) for x in c[1:]], static_gain=float(c[0] + g1 @ c[1:])))
        return Result(sample_time=float(pb.T), paths=paths)


FIT = Fit()
