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


def coordinate_search(cur: list, options, score, after_pass=None, tried: dict | None = None) -> list:
    """Coordinate descent over per-drive choices (orders, modes): each drive in turn takes the option
    of options(j) with the lowest score (BIC) given the others, until no drive changes; each choice
    vector is scored once (``tried``: choice -> score, filled in)."""
    cur = list(cur)
    tried = {} if tried is None else tried
    tried[tuple(cur)] = score(cur)
    improved = True
    while improved:
        improved = False
        for j in range(len(cur)):
            best, best_b = cur[j], tried[tuple(cur)]
            for opt in options(j):
                cand = list(cur)
                cand[j] = opt
                key = tuple(cand)
                if key not in tried:
                    tried[key] = score(cand)
                if tried[key] < best_b - 1e-9:
                    best, best_b = opt, tried[key]
            if best != cur[j]:
                cur[j] = best
                improved = True
        if after_pass is not None:
            after_pass(cur)
    return cur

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
        cur = coordinate_search([0] * m, lambda j: range(max_order + 1), score, tried=tried)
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


# ----- poles from the data -----

def discrete_poles(s_poles, T: float) -> list[list[float]]:
    """[re, im] (im >= 0 for a conjugate pair) of z = exp(s T) for continuous poles s [1/s] (im >= 0)."""
    _positive(T, "T [s]")
    out = []
    for sp in s_poles:
        z = np.exp(complex(sp) * T)
        out.append([float(z.real), 0.0 if complex(sp).imag == 0 else float(abs(z.imag))])
    return out


def mode_s(f_hz: float, zeta: float) -> list[complex]:
    """Continuous poles (im >= 0) of s^2 + 2 zeta w s + w^2: one of a pair, or two real ones (zeta >= 1)."""
    w = 2 * math.pi * f_hz
    if zeta < 1:
        return [complex(-zeta * w, w * math.sqrt(1 - zeta * zeta))]
    r = math.sqrt(zeta * zeta - 1)
    return [complex((-zeta + r) * w, 0.0), complex((-zeta - r) * w, 0.0)]


def frequency_responses(r: np.ndarray, inputs: np.ndarray, fs: float, nperseg: int | None = None):
    """(f [Hz], H (len(f), m) [m/V], P (len(f), m) [V^2/Hz]): r's multi-input frequency response to the
    columns of ``inputs`` (n, m) [V], from Welch cross-spectra S_uu H = S_uy per line (Bendat & Piersol,
    ch. 7: correlated inputs conditioned on each other), and each input's power spectral density."""
    from scipy import signal

    u = _drives(inputs)
    n, m = u.shape
    nper = nperseg or int(min(4096, 2 ** math.floor(math.log2(max(n // 4, 64)))))
    f, _ = signal.welch(u[:, 0], fs=fs, nperseg=nper)
    Suu = np.empty((len(f), m, m), complex)
    Suy = np.empty((len(f), m), complex)
    for i in range(m):
        for j in range(m):
            Suu[:, i, j] = signal.csd(u[:, i], u[:, j], fs=fs, nperseg=nper)[1]
        Suy[:, i] = signal.csd(u[:, i], r, fs=fs, nperseg=nper)[1]
    H = np.linalg.solve(Suu + 1e-12 * np.trace(Suu, axis1=1, axis2=2).real[:, None, None] * np.eye(m), Suy[..., None])
    return f, H[..., 0], np.real(np.diagonal(Suu, axis1=1, axis2=2))


def _refine_mode(f: np.ndarray, H: np.ndarray, kp: int, f0: float, z0: float) -> tuple[float, float]:
    """(f [Hz], zeta [-]) of H near line kp: least squares of A / (s^2 + 2 zeta w s + w^2) + B + C s
    (complex A, B, C solved linearly) over the half-power band widened 3x, from (f0, z0)."""
    from scipy.optimize import least_squares

    half = max(3 * z0 * f0, 2 * (f[1] - f[0]))
    sel = np.abs(f - f0) <= 3 * half
    if sel.sum() < 6:
        return f0, z0
    s = 2j * np.pi * f[sel]
    h = H[sel]

    def res(v):
        w, z = 2 * np.pi * math.exp(v[0]), math.exp(v[1])
        A = np.c_[1.0 / (s * s + 2 * z * w * s + w * w), np.ones_like(s), s]
        c, *_ = np.linalg.lstsq(A, h, rcond=None)
        e = A @ c - h
        return np.r_[e.real, e.imag]

    try:
        out = least_squares(res, [math.log(f0), math.log(z0)], max_nfev=20,
                            bounds=([math.log(f0 * 0.9), math.log(1e-4)], [math.log(f0 * 1.1), math.log(0.5)]))
        return float(math.exp(out.x[0])), float(math.exp(out.x[1]))
    except (ValueError, np.linalg.LinAlgError):
        return f0, z0


EXCITED_REL = 1e-3     # lines where an input's PSD is below this share of its peak: no response estimate


def peak_modes(f: np.ndarray, H: np.ndarray, P: np.ndarray, *, band_hz: tuple[float, float], count: int,
               exclude_hz: tuple[float, ...] = (), exclude_rel: float = 0.03) -> list[tuple[float, float]]:
    """(f [Hz], zeta [-]) of the ``count`` peaks of |H| (one input's response, (len(f),)) in band_hz
    where the input excites (its PSD P >= EXCITED_REL of its peak: elsewhere H is noise over nothing),
    those that carry the most residual power |H|^2 P first: half-power damping, then a local resonance
    fit (:func:`_refine_mode`). Peaks within exclude_rel of an exclude_hz frequency (a mode already in
    the basis) are skipped."""
    from scipy.signal import find_peaks

    mag = np.abs(H)
    band = (f >= band_hz[0]) & (f <= band_hz[1]) & (P >= EXCITED_REL * np.max(P))
    if band.sum() < 3:
        return []
    idx, _ = find_peaks(np.where(band, mag, 0.0))
    idx = [k for k in idx if all(abs(f[k] - e) > exclude_rel * e for e in exclude_hz)]
    out = []
    df = f[1] - f[0]
    for kp in sorted(idx, key=lambda k: -mag[k] ** 2 * P[k]):
        if len(out) >= count:
            break
        half, lo, hi = mag[kp] / math.sqrt(2), kp, kp
        while lo > 0 and mag[lo] > half:
            lo -= 1
        while hi < len(mag) - 1 and mag[hi] > half:
            hi += 1
        z0 = float(min(max((f[hi] - f[lo]) / (2 * f[kp]), df / (2 * f[kp])), 0.5))
        fm, zm = _refine_mode(f, H, kp, float(f[kp]), z0)
        if any(abs(fm - g) <= exclude_rel * g for g, _ in out):
            continue
        out.append((fm, zm))
    return out


# ----------------------------------------------------------------------------- fit side (analysis/diagnose)

MAX_FIT_ORDER = 4     # basis repetitions the diagnosis' BIC tries per other drive (first mode alone)
MAX_MODES = 16        # modes of the residual's frequency response the BIC may add per drive
MAX_MODE_ORDER = 2    # basis repetitions tried with extra modes
MODE_PARAMS = 2       # searched values per extra mode (f, zeta), counted in k


class Fit(EffectFit):
    """The other drives' paths as linear columns of the model (:func:`columns`), fitted jointly with
    the rest. Per drive the basis' poles are the parent fit's first mode (the poles of its a0bar, a1;
    on a quasi-static record a real pole at its lag) plus the K largest peaks of the parent residual's
    multi-input frequency response to that drive (:func:`frequency_responses`, :func:`peak_modes`;
    the mirror's other modes); K and the repetitions per drive chosen by BIC, coordinate-wise, against
    the parent's linear columns on the identification blocks, then held; every coefficient and each
    extra mode's (f, zeta) counted in k. Each record's columns at its own sample time (records at
    different rates: one set of coefficients per record, the discrete basis differs with T)."""

    name = NAME
    max_nfev = 8

    def admissible(self, pb):
        names = {tuple(getattr(r.drives, "names", ())) for r in pb.runs}
        if names == {()}:
            return "no other drive recorded (CSV columns / MCAP fields u_2, u_3, ...)"
        if len(names) > 1:
            return "the records hold different other drives"
        return None

    def _first(self, pb, parent) -> list[complex]:
        if pb.quasi_static:
            lag = parent.params["lag"]
            return [complex(-1.0 / max(lag, 1e-9), 0.0)]
        return mode_s(parent.params["resonance_hz"], parent.params["zeta"])

    def _per_record(self, pb) -> bool:
        return any(abs(r.T - pb.T) > 1e-9 * pb.T for r in pb.runs)

    def _modes(self, pb, parent, names) -> list[list[tuple[float, float]]]:
        """Per drive: the residual's modes, largest first (records at the fastest rate)."""
        if pb.quasi_static:
            return [[] for _ in names]
        r = pb.x - parent.model
        fast = [k for k, run in enumerate(pb.runs) if abs(run.T - pb.T_min) <= 1e-9 * pb.T_min]
        rr = np.concatenate([r[pb.slices[k]] for k in fast])
        ins = np.concatenate([np.c_[pb.runs[k].drives.values, pb.runs[k].u] for k in fast])
        fs = 1.0 / pb.T_min
        f, H, Pw = frequency_responses(rr, ins, fs)
        f1 = parent.params["resonance_hz"]
        return [peak_modes(f, H[:, j], Pw[:, j], band_hz=(pb.f_bounds[0], pb.f_bounds[1]), count=MAX_MODES,
                           exclude_hz=(f1,)) for j in range(len(names))]

    def _cols(self, pb, rec, s_poles, order):
        """(n_rec, 1 + basis) of each drive: u_j and its basis at record rec's sample time."""
        r = pb.runs[rec]
        key = ("cross", rec, tuple(order), tuple(tuple(map(complex, sp)) for sp in s_poles))

        def make():
            d = r.drives.values
            return np.concatenate([np.column_stack([d[:, j], basis(d[:, j], discrete_poles(sp, r.T), o)])
                                   for j, (sp, o) in enumerate(zip(s_poles, order))], axis=1)
        return pb.cached(key, make)

    def guess(self, pb, parent, b):
        names = list(pb.runs[0].drives.names)
        m = len(names)
        first = self._first(pb, parent)
        modes = self._modes(pb, parent, names)
        X, S, _ = pb.columns(parent.spec, parent.nl, parent.extra)
        if S is not None:
            X = np.c_[X, S.toarray()]
        idn = pb.ident
        Xi = X[idn]
        Q, _ = np.linalg.qr(Xi / np.maximum(np.abs(Xi).max(axis=0), 1e-300))
        y = pb.x[idn]
        y = y - Q @ (Q.T @ y)
        nfit = int(idn.sum())

        def sp_of(j, K):
            return first + [p for fz in modes[j][:K] for p in mode_s(*fz)]

        cache: dict = {}

        def block(j, K, o):
            # drive j's columns over all records (each at its own T), base projected out
            if (j, K, o) not in cache:
                C = np.concatenate([_one_drive(pb.runs[rec], j, sp_of(j, K), o) for rec in range(len(pb.runs))])[idn]
                cache[(j, K, o)] = C - Q @ (Q.T @ C)
            return cache[(j, K, o)]

        yy = float(y @ y)

        def score(cur):
            A = np.concatenate([block(j, K, o) for j, (K, o) in enumerate(cur)], axis=1)
            k = A.shape[1] + MODE_PARAMS * sum(K for K, _ in cur)
            return bic(_rss_normal(A, y, yy), nfit, k)

        options = [(0, o) for o in range(MAX_FIT_ORDER + 1)]
        def after_pass(cur):
            # memory: the chosen blocks only
            for k in [k for k in cache if (k[1], k[2]) != cur[k[0]]]:
                del cache[k]

        cur = coordinate_search(
            [(0, 0)] * m,
            lambda j: options + [(K, o) for K in range(1, len(modes[j]) + 1) for o in range(1, MAX_MODE_ORDER + 1)],
            score, after_pass)
        data = pb.data(self)
        data.update(s_poles=[sp_of(j, K) for j, (K, _) in enumerate(cur)], orders=[o for _, o in cur],
                    modes=[[list(fz) for fz in modes[j][:K]] for j, (K, _) in enumerate(cur)], names=names,
                    per_record=self._per_record(pb))
        return [(parent.nl.copy(), {})]

    def _names(self, pb):
        d = pb.data(self)
        if "orders" not in d:
            return []
        return [f"xc_{n}_{i}" for n, sp, o in zip(d["names"], d["s_poles"], d["orders"])
                for i in range(1 + basis_size(discrete_poles(sp, pb.T), o))]

    def k_added(self, pb):
        d = pb.data(self)
        R = len(pb.runs) if d.get("per_record") else 1
        return R * len(self._names(pb)) + MODE_PARAMS * sum(len(m) for m in d.get("modes", []))

    def shared_columns(self, pb, rec, v, ctx):
        d = pb.data(self)
        return None if d.get("per_record") else self._cols(pb, rec, d["s_poles"], d["orders"])

    def own_columns(self, pb, rec, v, ctx):
        d = pb.data(self)
        return self._cols(pb, rec, d["s_poles"], d["orders"]) if d.get("per_record") else None

    def shared_names(self, pb):
        return [] if pb.data(self).get("per_record") else self._names(pb)

    def own_names(self, pb):
        return self._names(pb) if pb.data(self).get("per_record") else []

    def determined_gains(self, pb):
        return self._names(pb)

    def params(self, pb, v, extra):
        d = pb.data(self)
        out = {f"xc_order_{n}": float(o) for n, o in zip(d.get("names", []), d.get("orders", []))}
        out.update({f"xc_modes_{n}": float(len(m)) for n, m in zip(d.get("names", []), d.get("modes", []))})
        return out

    def result(self, pb, f):
        """The paths at the first record's sample time (records at other rates: its coefficients)."""
        d = pb.data(self)
        tag = "#0" if d.get("per_record") and len(pb.runs) > 1 else ""
        paths = []
        for n, sp, o in zip(d["names"], d["s_poles"], d["orders"]):
            pl = discrete_poles(sp, pb.T)
            c = np.array([f.coef[f"xc_{n}_{i}{tag}"] for i in range(1 + basis_size(pl, o))])
            g1 = basis_frequency_response(pl, o, np.array([0.0]), 1.0)[0].real if o else np.zeros(0)
            paths.append(Path(drive=n, order=int(o), poles=pl, direct=float(c[0]),
                              coefficients=[float(x) for x in c[1:]], static_gain=float(c[0] + g1 @ c[1:])))
        return Result(sample_time=float(pb.T), paths=paths)


def _rss_normal(A: np.ndarray, y: np.ndarray, yy: float) -> float:
    """RSS of the least squares of y on A by the column-scaled normal equations (Cholesky; the
    orthonormal basis keeps them well conditioned), the SVD solve where they are singular: many
    candidate designs of the order search share these rows."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    sc = np.linalg.norm(A, axis=0)
    sc[sc == 0] = 1.0
    As = A / sc
    G, b = As.T @ As, As.T @ y
    try:
        c = cho_solve(cho_factor(G), b)
        rss = yy - float(b @ c)
        if rss > 1e-9 * yy:
            return rss
    except LinAlgError:
        pass
    return _lstsq(A, y)[1]


def _one_drive(run, j: int, s_poles, order: int) -> np.ndarray:
    """(n, 1 + basis) columns of drive j of ``run`` at its own sample time."""
    d = run.drives.values[:, j]
    return np.column_stack([d, basis(d, discrete_poles(s_poles, run.T), order)])


FIT = Fit()
