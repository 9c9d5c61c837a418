"""Linear time-invariant systems: continuous and discrete types, exact FOH/ZOH discretisation,
series connection, Butterworth and first-order designs, and the packed-block kernels the plant,
the DAQ chain and the board step.

A discretisation is exact on step h for an input that is linear (first-order hold, FOH) or
constant (zero-order hold, ZOH) over each step. The kernels work on flat float arrays (one array
per call keeps numba's reference counting out of the per-sample loops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import expm

from .layout import declare


# ----- continuous and discrete systems -----


@dataclass(frozen=True)
class ContinuousLTI:
    """x' = A x + B u, y = C x + D u (single input, single output)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        """Complex frequency response at f_hz [Hz]."""
        s = 2j * np.pi * np.atleast_1d(f_hz)
        n = self.order
        out = np.empty(s.shape, dtype=complex)
        for k, sk in enumerate(s):
            out[k] = self.C @ np.linalg.solve(sk * np.eye(n) - self.A, self.B) + self.D if n else self.D
        return out


@dataclass(frozen=True)
class DiscreteLTI:
    """x[k+1] = Ad x + B0 u[k] + B1 (u[k+1]-u[k]);  y = C x + D u."""

    Ad: np.ndarray
    B0: np.ndarray
    B1: np.ndarray
    C: np.ndarray
    D: float


def state_space(a0: float, a1: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the second-order companion form x1' = x2, x2' = -a0 x1 - a1 x2 + b u: the mechanics
    (5) with b = b0, (6) with a0bar, b0bar; a second mode."""
    A = np.array([[0.0, 1.0], [-a0, -a1]])
    B = np.array([0.0, b])
    return A, B


def butterworth_poles(order: int, cutoff_rad_s: float) -> np.ndarray:
    """Poles [rad/s] of the analog Butterworth low-pass: w_c e^{i pi (2k + n - 1) / (2n)}, k = 1..n
    (scipy.signal.buttap's order, scaled; the left half of the circle of radius w_c)."""
    k = np.arange(-order + 1, order, 2)
    return cutoff_rad_s * -np.exp(1j * np.pi * k / (2 * order))


def controllable_form(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, D) of num(s)/den(s) (coefficients highest power first, deg num <= deg den) in the
    controller canonical form scipy.signal.tf2ss returns: A's first row -den[1:]/den[0], ones below
    the diagonal, B = e_1."""
    num = np.atleast_1d(np.asarray(num, dtype=float)) / den[0]
    den = np.asarray(den, dtype=float) / den[0]
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    if n == 0:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[0])
    A = np.zeros((n, n))
    A[0] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros(n)
    B[0] = 1.0
    C = num[1:] - num[0] * den[1:]
    return A, B, C, float(num[0])


def butterworth(order: int, cutoff_hz: float, gain: float = 1.0) -> ContinuousLTI:
    """Analog Butterworth low-pass of ``order`` with -3 dB at ``cutoff_hz``; order 0 = gain.

    The state-space form scipy.signal's butter(analog=True, output="zpk") then zpk2ss gives (tested
    equal to 1e-12), built here in numpy: scipy.signal costs ~1 s of import for three lines."""
    if order == 0:
        return ContinuousLTI(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(gain))
    w = 2 * np.pi * cutoff_hz
    den = np.real(np.poly(butterworth_poles(order, w)))   # conjugate pairs: the imaginary parts cancel
    A, B, C, D = controllable_form(np.array([w ** order]), den)
    return ContinuousLTI(A, B, gain * C, gain * D)


def first_order(gain: float, bandwidth_hz: float) -> ContinuousLTI:
    """gain / (1 + s/w_a), w_a = 2 pi bandwidth_hz; bandwidth 0 = static gain."""
    if bandwidth_hz <= 0:
        return ContinuousLTI(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(gain))
    w = 2 * np.pi * bandwidth_hz
    return ContinuousLTI(np.array([[-w]]), np.array([w * gain]), np.array([1.0]), 0.0)


def series(first: ContinuousLTI, second: ContinuousLTI) -> ContinuousLTI:
    """second(first(u)): the output of ``first`` drives ``second``."""
    n1, n2 = first.order, second.order
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = np.outer(second.B, first.C)
    A[n1:, n1:] = second.A
    B = np.concatenate([first.B, second.B * first.D])
    C = np.concatenate([second.D * first.C, second.C])
    return ContinuousLTI(A, B, C, second.D * first.D)


@dataclass(frozen=True)
class FohDiscretization:
    """x[k+1] = Phi x[k] + G0 u[k] + G1 (u[k+1] - u[k]), exact for linear u over h."""

    Phi: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    h: float


def foh(A: np.ndarray, B: np.ndarray, h: float) -> FohDiscretization:
    """Exact first-order-hold discretisation over step h [s] via one matrix exponential."""
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    m = B.shape[1]
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * h
    M[:n, n:n + m] = B * h
    M[n:n + m, n + m:] = np.eye(m)
    E = expm(M)
    return FohDiscretization(
        Phi=E[:n, :n].copy(), G0=E[:n, n:n + m].copy(), G1=E[:n, n + m:].copy(), h=h
    )


def discretize(sys: ContinuousLTI, h: float, hold: str = "foh") -> DiscreteLTI:
    """Exact discretisation on step h [s] for a linear ('foh') or constant ('zoh') input."""
    n = sys.order
    if n == 0:
        z = np.zeros((0, 0))
        return DiscreteLTI(z, np.zeros(0), np.zeros(0), np.zeros(0), sys.D)
    d = foh(sys.A, sys.B, h)
    B1 = d.G1[:, 0] if hold == "foh" else np.zeros(n)
    return DiscreteLTI(d.Phi, d.G0[:, 0].copy(), B1.copy(), sys.C.copy(), sys.D)


# ----- packed blocks and their kernels -----


# Packed block of a discretised filter, the form the per-sample kernels use (one flat array, so a
# call passes a single array: numba then keeps reference counting out of the hot loop):
#   [n, Ad (n*n), B0 (n), B1 (n), C (n), D, x (n), scratch (n)]
# The head is declared; the sized fields follow at offsets of n, which ``lti_layout`` returns as a
# tuple whose positions are declared in LL (a kernel reads ``L[LL.xs]``; numba folds both).
LTI_HEAD = declare("LTI_HEAD", n=1)
LTI_HEAD_SIZE = LTI_HEAD.size   # plain ints: numba reads a tuple's fields, not its class
LL = declare("LL", n=1, a=1, b0=1, b1=1, c=1, xs=1, tmp=1)


def pack_lti(sys: DiscreteLTI) -> np.ndarray:
    """Flat block of ``sys`` with its state at rest."""
    n = sys.Ad.shape[0]
    return np.concatenate([[float(n)], sys.Ad.ravel(), sys.B0, sys.B1, sys.C, [sys.D], np.zeros(2 * n)])


@njit(cache=True, inline="always")
def lti_layout(F: np.ndarray, o: int) -> tuple[int, int, int, int, int, int, int]:
    """(n, Ad, B0, B1, C, x, scratch): order and offsets of the block at ``o`` (D is at C + n).

    The kernels take this layout, read once, rather than the offset: reading n back from the
    float block in every call cost about as much as the arithmetic of a small filter."""
    n = int(F[o + LTI_HEAD.n])
    a = o + LTI_HEAD_SIZE
    b0 = a + n * n
    b1 = b0 + n
    c = b1 + n
    xs = c + n + 1
    return n, a, b0, b1, c, xs, xs + n


def lti_state(F: np.ndarray, o: int) -> int:
    """Offset of the state x of the block at ``o``."""
    return lti_layout(F, o)[LL.xs]


@njit(cache=True, inline="always")
def lti_step(F: np.ndarray, L, u0: float, u1: float) -> None:
    """Advance the filter block of layout L one step in place (input u0 -> u1)."""
    n, a, b0, b1, _, xs, tmp = L
    d = u1 - u0
    for i in range(n):
        acc = F[b0 + i] * u0 + F[b1 + i] * d
        for j in range(n):
            acc += F[a + i * n + j] * F[xs + j]
        F[tmp + i] = acc
    for i in range(n):
        F[xs + i] = F[tmp + i]


@njit(cache=True, inline="always")
def lti_output(F: np.ndarray, L, u: float) -> float:
    """y = C x + D u of the block of layout L."""
    n, _, _, _, c, xs, _ = L
    y = F[c + n] * u
    for i in range(n):
        y += F[c + i] * F[xs + i]
    return y


def lti_simulate(sys: DiscreteLTI, u: np.ndarray) -> np.ndarray:
    """Filter a sequence on the grid it was discretised for (state starts at rest)."""
    return _lti_sim(pack_lti(sys), np.asarray(u, dtype=float))


@njit(cache=True)
def _lti_sim(F, u):
    L = lti_layout(F, 0)
    y = np.empty(u.shape[0])
    y[0] = lti_output(F, L, u[0])
    for k in range(1, u.shape[0]):
        lti_step(F, L, u[k - 1], u[k])
        y[k] = lti_output(F, L, u[k])
    return y


# A filter advanced a whole sample of S plant substeps at once (the chain's drive and
# anti-aliasing filters): the substep recursion is linear, so its S steps collapse into
#   x_S = Ad^S x_0 + sum_j W_j v_j
# with v_j the input at node j (FOH: nodes 0..S; ZOH: the held value of substep j, j < S), and
# the outputs at the nodes of a sample-held input (the drive) into C Ad^j x_0 + s_j v.
# Packed block:
#   [n, S, Ad^S (n*n), W ((S+1)*n), R (S*n), s (S), C (n), D, Wh (n), x (n), acc (n)]
# R, s: node outputs j = 1..S for an input held over the whole sample; Wh = sum_j W_j (held input).
# The kernels take the block's layout (``sampled_layout``, read once per sample) rather than its
# offset: reading n and S back from the float block in every call cost more than the arithmetic.
# As for the LTI block: the head is declared, the layout tuple's positions are SL.
SAMPLED_HEAD = declare("SAMPLED_HEAD", n=1, S=1)
SAMPLED_HEAD_SIZE = SAMPLED_HEAD.size
SL = declare("SL", n=1, ad=1, w=1, r=1, sv=1, c=1, wh=1, xs=1, acc=1)


def pack_sampled(sys: DiscreteLTI, substeps: int) -> np.ndarray:
    """Block of ``sys`` (discretised on the substep grid) advanced a whole sample at a time, at rest."""
    n, S = sys.Ad.shape[0], substeps
    Ad, B0, B1 = sys.Ad, sys.B0, sys.B1
    P = [np.linalg.matrix_power(Ad, k) if n else np.zeros((0, 0)) for k in range(S + 1)]
    W = np.zeros((S + 1, n))
    for j in range(S + 1):
        if j < S:
            W[j] += P[S - 1 - j] @ (B0 - B1)
        if j > 0:
            W[j] += P[S - j] @ B1
    R = np.zeros((S, n))
    s = np.zeros(S)
    G = np.zeros(n)      # state after j substeps of a held unit input: sum_{i<j} Ad^i B0
    for j in range(1, S + 1):
        G = Ad @ G + B0 if n else G
        R[j - 1] = sys.C @ P[j] if n else R[j - 1]
        s[j - 1] = (sys.C @ G if n else 0.0) + sys.D
    return np.concatenate([[float(n), float(S)], P[S].ravel(), W.ravel(), R.ravel(), s, sys.C, [sys.D],
                           W.sum(axis=0), np.zeros(2 * n)])


@njit(cache=True, inline="always")
def sampled_layout(F: np.ndarray, o: int) -> tuple[int, int, int, int, int, int, int, int, int]:
    """(n, Ad^S, W, R, s, C, Wh, x, acc): order and offsets of the sampled block at ``o``."""
    n = int(F[o + SAMPLED_HEAD.n])
    S = int(F[o + SAMPLED_HEAD.S])
    ad = o + SAMPLED_HEAD_SIZE
    w = ad + n * n
    r = w + (S + 1) * n
    sv = r + S * n
    c = sv + S
    wh = c + n + 1
    xs = wh + n
    return n, ad, w, r, sv, c, wh, xs, xs + n


def sampled_state(F: np.ndarray, o: int) -> int:
    """Offset of the state x of the sampled block at ``o``."""
    return sampled_layout(F, o)[SL.xs]


@njit(cache=True, inline="always")
def sampled_node_output(F: np.ndarray, L, j: int, v: float) -> float:
    """Output at substep node j (1..S) of the sample for an input v held over the whole sample
    (from the state at the sample's start); L its layout."""
    n, _, _, r, sv, _, _, xs, _ = L
    r += (j - 1) * n
    y = F[sv + j - 1] * v
    for i in range(n):
        y += F[r + i] * F[xs + i]
    return y


@njit(cache=True, inline="always")
def _propagate(F: np.ndarray, L, w: int, v: float) -> None:
    """acc = Ad^S x + F[w:w+n] v."""
    n, ad, _, _, _, _, _, xs, acc = L
    for i in range(n):
        a = F[w + i] * v
        for k in range(n):
            a += F[ad + i * n + k] * F[xs + k]
        F[acc + i] = a


@njit(cache=True, inline="always")
def sampled_begin(F: np.ndarray, L, v0: float) -> None:
    """Start a sample: acc = Ad^S x + W_0 v0."""
    _propagate(F, L, L[SL.w], v0)


@njit(cache=True, inline="always")
def sampled_add(F: np.ndarray, L, j: int, v: float) -> None:
    """Add node j's input: acc += W_j v."""
    n, _, w, _, _, _, _, _, acc = L
    w += j * n
    for i in range(n):
        F[acc + i] += F[w + i] * v


@njit(cache=True, inline="always")
def sampled_end(F: np.ndarray, L) -> None:
    """Finish a sample: x = acc."""
    n, _, _, _, _, _, _, xs, acc = L
    for i in range(n):
        F[xs + i] = F[acc + i]


@njit(cache=True, inline="always")
def sampled_output(F: np.ndarray, L, v: float) -> float:
    """y = C x + D v of the sampled block."""
    n, _, _, _, _, c, _, xs, _ = L
    y = F[c + n] * v
    for i in range(n):
        y += F[c + i] * F[xs + i]
    return y


@njit(cache=True, inline="always")
def sampled_hold_advance(F: np.ndarray, L, v: float) -> None:
    """Advance a whole sample with the input v held throughout: x = Ad^S x + Wh v."""
    _propagate(F, L, L[SL.wh], v)
    sampled_end(F, L)


# ----- 2-state FOH block (mechanics (5)/(6), the second mode) -----

# The packed 2-state block (Phi row-major, the two input columns, then the state x1, x2: for the
# mechanics x1 [m], x2 [m/s]), read by foh_step2 and by the kernels that read the state.
FOH2 = declare("FOH2", Phi=4, G0=2, G1=2, x1=1, x2=1)
FOH2_SIZE = FOH2.size


def pack_foh(d: FohDiscretization, x0=(0.0, 0.0)) -> np.ndarray:
    """Flat block of a 2-state, 1-input FOH discretisation with initial state x0."""
    return FOH2.pack(Phi=d.Phi, G0=d.G0[:, 0], G1=d.G1[:, 0], x1=x0[0], x2=x0[1])


@njit(cache=True, inline="always")
def foh_step2(F: np.ndarray, o: int, u0: float, u1: float) -> None:
    """One exact FOH step of the 2-state block at offset o, in place."""
    d = u1 - u0
    x0 = F[o + FOH2.x1]
    x1 = F[o + FOH2.x2]
    F[o + FOH2.x1] = F[o + FOH2.Phi] * x0 + F[o + FOH2.Phi + 1] * x1 + F[o + FOH2.G0] * u0 + F[o + FOH2.G1] * d
    F[o + FOH2.x2] = F[o + FOH2.Phi + 2] * x0 + F[o + FOH2.Phi + 3] * x1 + F[o + FOH2.G0 + 1] * u0 + F[o + FOH2.G1 + 1] * d


def simulate(A: np.ndarray, B: np.ndarray, t: np.ndarray, u: np.ndarray, x0=None) -> np.ndarray:
    """States on a uniform grid t for an input linear between grid points."""
    h = float(t[1] - t[0])
    F = pack_foh(foh(A, B, h), (0.0, 0.0) if x0 is None else x0)
    out = np.empty((t.shape[0], 2))
    _sim_loop(F, np.ascontiguousarray(u, dtype=float), out)   # one layout: a column view would compile it again
    return out


@njit(cache=True)
def _sim_loop(F, u, out):
    out[0, 0] = F[FOH2.x1]
    out[0, 1] = F[FOH2.x2]
    for k in range(1, u.shape[0]):
        foh_step2(F, 0, u[k - 1], u[k])
        out[k, 0] = F[FOH2.x1]
        out[k, 1] = F[FOH2.x2]


def positions(A: np.ndarray, B: np.ndarray, h: float, U: np.ndarray, X0: np.ndarray, every: int = 1,
              hold: bool = False, columns: int | None = None, lead: float = 0.0) -> np.ndarray:
    """First state of x' = A x + B u for every column of U (each linear between grid points of
    step h, or with ``hold`` constant over [t_i, t_i + h): exact ZOH; x(0) = X0[:, column]), at every
    ``every``-th grid point, or ``lead`` of a grid step (0 <= lead < 1) after it (one exact partial step
    from there; past the last grid point u holds its last value): shape ((n - 1) // every + 1, m) (a tail
    shorter than ``every`` is not integrated).

    The columns are independent recurrences stepped side by side, so their latencies overlap; the
    ``every`` grid steps between two outputs are one exact step, X_e = Phi^e X_0 + sum_i w_i U_i (the
    input's e + 1 grid values: a quarter of the dependent chain and under half the flops at e = 4),
    one column at a time or three side by side (1.8-2.4x the grid-step form for the 1-3 columns the
    callers pass; slower for many columns, whose rows it reads strided). ``columns``: only the first
    that many columns of U (read in place, no copy of a column slice).
    """
    U = np.asarray(U, dtype=float)   # strided columns are read in place
    if U.ndim == 1:
        U = U[:, None]
    U = np.ascontiguousarray(U, dtype=float)   # one layout: a column slice of a mode basis compiled a second kernel
    d = foh(A, B, h)
    g = d.G0[:, 0]
    r = np.zeros(2) if hold else d.G1[:, 0]     # ZOH: no ramp term
    # one grid step: X' = Phi X + (g - r) u_j + r u_{j+1}
    P = [np.eye(2)]
    for _ in range(every):
        P.append(d.Phi @ P[-1])
    W = np.zeros((every + 1, 2))
    for j in range(every):
        W[j] += P[every - 1 - j] @ (g - r)
        W[j + 1] += P[every - 1 - j] @ r
    # the read-out lead * h after the grid point: x = q . X + e0 u_j + e1 u_{j+1} (its first state)
    q, e = np.array([1.0, 0.0]), np.zeros(2)
    if lead:
        if not 0.0 < lead < 1.0:
            raise ValueError(f"lead {lead} grid steps: not in [0, 1)")
        p = foh(A, B, lead * h)
        ramp = 0.0 if hold else lead * p.G1[0, 0]     # the input rises lead * (u_{j+1} - u_j) over the part
        q, e = p.Phi[0], np.array([p.G0[0, 0] - ramp, ramp])
    coef = np.r_[P[every].ravel(), W.ravel(), q, e]
    m = U.shape[1] if columns is None else columns
    out = np.empty(((U.shape[0] - 1) // every + 1, m))
    _positions(coef, U, np.array(X0, dtype=float).reshape(2, m).copy(), every, out)
    return out


@njit(cache=True, inline="always")
def _read(c, o, U, k, j, x0, x1):
    """The first state lead after grid point k (coefficients at c[o:o+4]; u held past U's end)."""
    k1 = min(k + 1, U.shape[0] - 1)
    return c[o] * x0 + c[o + 1] * x1 + c[o + 2] * U[k, j] + c[o + 3] * U[k1, j]


@njit(cache=True)
def _positions(c, U, X, every, out):
    m = out.shape[1]     # the first m columns of U
    o = 4 + 2 * (every + 1)
    for j in range(m):
        out[0, j] = _read(c, o, U, 0, j, X[0, j], X[1, j])
    # three columns stepped together overlap their dependent chains (each column's operations and their
    # order are those of one column alone: the same numbers, ~2x faster for 2-3 columns)
    for j in range(0, m, 3):     # a range's index: one int64 signature of the two kernels
        g = min(3, m - j)
        if g == 1:
            _positions_column(c, U, X, every, out, j)
        else:
            _positions_three(c, U, X, every, out, j, g)


@njit(cache=True)
def _positions_column(c, U, X, every, out, j):
    p00, p01, p10, p11 = c[0], c[1], c[2], c[3]
    o = 4 + 2 * (every + 1)
    x0 = X[0, j]
    x1 = X[1, j]
    for i in range(1, out.shape[0]):
        k = (i - 1) * every
        y0 = p00 * x0 + p01 * x1
        y1 = p10 * x0 + p11 * x1
        for q in range(every + 1):
            u = U[k + q, j]
            y0 += c[4 + 2 * q] * u
            y1 += c[5 + 2 * q] * u
        x0 = y0
        x1 = y1
        out[i, j] = _read(c, o, U, k + every, j, y0, y1)
    X[0, j] = x0
    X[1, j] = x1


@njit(cache=True)
def _positions_three(c, U, X, every, out, j, g):
    """Columns j .. j + g - 1 (g 2 or 3; a third of g = 2 is stepped on zeros and not written)."""
    p00, p01, p10, p11 = c[0], c[1], c[2], c[3]
    o = 4 + 2 * (every + 1)
    a0, a1 = X[0, j], X[1, j]
    b0, b1 = X[0, j + 1], X[1, j + 1]
    d0 = X[0, j + 2] if g > 2 else 0.0
    d1 = X[1, j + 2] if g > 2 else 0.0
    for i in range(1, out.shape[0]):
        k = (i - 1) * every
        ya0 = p00 * a0 + p01 * a1
        ya1 = p10 * a0 + p11 * a1
        yb0 = p00 * b0 + p01 * b1
        yb1 = p10 * b0 + p11 * b1
        yd0 = p00 * d0 + p01 * d1
        yd1 = p10 * d0 + p11 * d1
        for q in range(every + 1):
            ua = U[k + q, j]
            ub = U[k + q, j + 1]
            ud = U[k + q, j + 2] if g > 2 else 0.0
            c0 = c[4 + 2 * q]
            c1 = c[5 + 2 * q]
            ya0 += c0 * ua
            ya1 += c1 * ua
            yb0 += c0 * ub
            yb1 += c1 * ub
            yd0 += c0 * ud
            yd1 += c1 * ud
        a0, a1, b0, b1, d0, d1 = ya0, ya1, yb0, yb1, yd0, yd1
        out[i, j] = _read(c, o, U, k + every, j, ya0, ya1)
        out[i, j + 1] = _read(c, o, U, k + every, j + 1, yb0, yb1)
        if g > 2:
            out[i, j + 2] = _read(c, o, U, k + every, j + 2, yd0, yd1)
    X[0, j], X[1, j] = a0, a1
    X[0, j + 1], X[1, j + 1] = b0, b1
    if g > 2:
        X[0, j + 2], X[1, j + 2] = d0, d1


# ----- grid signals -----


def interpolate(u: np.ndarray, every: int) -> np.ndarray:
    """Samples u joined linearly (FOH) onto a grid ``every`` times finer: sample k at index k*every."""
    n = len(u)
    grid = np.arange((n - 1) * every + 1) / every
    return np.interp(grid, np.arange(n), u)


@njit(cache=True)
def lowpass(u: np.ndarray, h: float, tau: float) -> np.ndarray:
    """First-order low-pass 1/(1 + s tau) of a signal linear between grid points (exact)."""
    out = np.empty(u.shape[0])
    y = u[0]
    out[0] = y
    e = math.exp(-h / tau)
    # exact response to a ramp between grid points
    g1 = 1.0 - tau / h * (1.0 - e)
    for k in range(1, u.shape[0]):
        y = e * y + (1.0 - e) * u[k - 1] + g1 * (u[k] - u[k - 1])
        out[k] = y
    return out


@njit(cache=True)
def lowpass_ranges(u: np.ndarray, h: float, tau: float, starts: np.ndarray, stops: np.ndarray,
                   k0: int, y0: float) -> tuple[np.ndarray, int, float]:
    """:func:`lowpass` of the whole of u (from rest on u[0]), kept only on the index ranges
    [starts[j], stops[j]) (increasing, not overlapping): (their values concatenated, index k and
    state y to resume from). Starts from state y0 at index k0 (0, u[0]: the record's start) so that
    consecutive calls over a long record are linear in its length. No array of u's length is made."""
    m = 0
    for j in range(starts.shape[0]):
        m += stops[j] - starts[j]
    out = np.empty(m)
    e = math.exp(-h / tau)
    g1 = 1.0 - tau / h * (1.0 - e)
    k, y, o = k0, y0, 0
    for j in range(starts.shape[0]):
        while k < starts[j]:
            k += 1
            y = e * y + (1.0 - e) * u[k - 1] + g1 * (u[k] - u[k - 1])
        for i in range(starts[j], stops[j]):
            while k < i:
                k += 1
                y = e * y + (1.0 - e) * u[k - 1] + g1 * (u[k] - u[k - 1])
            out[o] = y
            o += 1
    return out, k, y

