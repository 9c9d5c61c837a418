"""Adaptive Luenberger observer (20) on the 6-state model of section 3.

x = (x1 [m], x2 [m/s], q_h [C], x1b [m], q_b [C], i_b [A]),  u2 = (u [V], du/dt [V/s]),
y = (x1 + x1b, q_h + q_b + c u) = C x + D u2  (interferometer, integrated current).

L(t) = K + T(t), K = P C^T R^-1 from the continuous algebraic Riccati equation of the
nominal model (A_check, Q, R).

Readings of the paper stated here:
- T(t): the paper's third entry is +(a_hat|u'| - a_check|u_check'|); it must be the
  negative of that for A_hat - L C to be independent of a_hat (A_hat[2,2] = -a_hat|u'|).
- C has identical columns for q_h and q_b in the charge row, so T(t) C also changes the
  q_b column. The observer therefore uses A_hat(t) = A_check + T(t) C, which equals the
  paper's A_hat(t) in the q_h column, and A* = A_check - K C is exactly time invariant.
- R is a continuous-time intensity: the variance of each measured signal over the quiet
  segment (u = 0) times the sample period.
Discretisation: zero-order hold of (B_hat - L D_hat) u2 + L y over one sample with
exp(A* T) and int_0^T exp(A* s) ds, both precomputed once because A* is constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import expm, solve_continuous_are

from ..config import DesignError
from ..layout import declare

N_STATE = 6
Q_KEYS = tuple(f"observer.q_{n}" for n in ("x1", "x2", "qh", "x1b", "qb", "ib"))
"""The config keys of Q's diagonal, in the order of the state."""
R_KEYS = ("sensors.interferometer", "sensors.current")
"""What sets R's diagonal (measured over the quiet segment: noise density, bias walk, gain, ADC LSB)."""
C_OUT = np.array([[1.0, 0, 0, 1, 0, 0], [0, 0, 1, 0, 1, 0]])


def a_matrix(a0bar: float, a1: float, b0bar: float, a: float, du_abs: float) -> np.ndarray:
    """A of section 3 with |du/dt| = du_abs [V/s]."""
    A = np.zeros((6, 6))
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], A[1, 2] = -a0bar, -a1, b0bar
    A[2, 2] = -a * du_abs
    A[4, 5] = 1.0
    return A


def b_matrix(b0bar: float, b: float, c: float) -> np.ndarray:
    B = np.zeros((6, 2))
    B[1, 0] = b0bar * c
    B[2, 1] = -b
    return B


def d_matrix(c: float) -> np.ndarray:
    return np.array([[0.0, 0.0], [c, 0.0]])


def t_matrix(b0bar_hat: float, b0bar_chk: float, a_hat: float, du_abs: float, a_chk: float, du_chk: float) -> np.ndarray:
    """T(t) (6x2): second column (b0bar_hat - b0bar_chk, -(a_hat|u'| - a_chk|u_chk'|)) in rows 2, 3."""
    T = np.zeros((6, 2))
    T[1, 1] = b0bar_hat - b0bar_chk
    T[2, 1] = -(a_hat * du_abs - a_chk * du_chk)
    return T


@dataclass(frozen=True)
class ObserverDesign:
    """Nominal design: K, A*, and its exact discretisation over the sample period T."""

    K: np.ndarray        # 6x2
    A_star: np.ndarray   # 6x6, A_check - K C
    Phi: np.ndarray      # exp(A* T)
    Gam: np.ndarray      # int_0^T exp(A* s) ds
    a0bar: float
    a1: float
    b0bar_chk: float
    a_chk: float
    du_chk: float
    T: float


def design(
    *, a0bar: float, a1: float, b0bar: float, a: float, du_nominal: float,
    Q: np.ndarray, R: np.ndarray, T: float,
) -> ObserverDesign:
    """Steady-state Kalman gain of the nominal model and the discretised A*."""
    A = a_matrix(a0bar, a1, b0bar, a, du_nominal)
    # scale states to similar magnitudes: the Riccati solver works on O(1) numbers
    s = np.array([1e-6, 1e-2, 1e-6, 1e-8, 1e-7, 1e-7])
    sy = np.array([1e-6, 1e-6])
    As = A * (1 / s)[:, None] * s[None, :]
    Cs = C_OUT * (1 / sy)[:, None] * s[None, :]
    Qs = Q / np.outer(s, s)
    Rs = R / np.outer(sy, sy)
    try:
        with np.errstate(all="ignore"):
            Ps = solve_continuous_are(As.T, Cs.T, Qs, Rs)
            Ks = Ps @ Cs.T @ np.linalg.inv(Rs)
            K = Ks * s[:, None] / sy[None, :]
            A_star = A - K @ C_OUT
            n = 6
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n] = A_star * T
            M[:n, n:] = np.eye(n) * T
            E = expm(M)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise _design_error(f"no stabilising solution of the Riccati equation ({_first_line(exc)})", Q, R, Qs) from None
    if not (np.isfinite(K).all() and np.isfinite(E).all()):
        raise _design_error("the Kalman gain or exp(A* T) is not finite", Q, R, Qs)
    # A* = A_check - K C must be stable (section 3) and resolved by the sample period: a pole far
    # beyond 1/T makes exp(A* T) round to garbage
    poles = np.linalg.eigvals(A_star)
    if not (poles.real < 0).all():
        raise _design_error(f"A* = A_check - K C is unstable (pole {poles[np.argmax(poles.real)]:.3g} 1/s)", Q, R, Qs)
    return ObserverDesign(
        K=K, A_star=A_star, Phi=E[:n, :n].copy(), Gam=E[:n, n:].copy(), a0bar=a0bar, a1=a1,
        b0bar_chk=b0bar, a_chk=a, du_chk=du_nominal, T=T,
    )


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0].rstrip(".")


def _design_error(what: str, Q: np.ndarray, R: np.ndarray, Qs: np.ndarray) -> DesignError:
    """The design failure with the values it used; named by the observer.q_* key whose scaled
    intensity (``design``'s state scales) stands 1000x above every other one, else by [observer]."""
    q, qs = np.diag(Q), np.diag(Qs)
    k = int(np.argmax(qs))
    others = np.delete(qs, k)
    key = Q_KEYS[k] if qs[k] > 1e3 * max(float(others.max()), 1e-300) else "observer"
    shown = ", ".join(f"{n.split('.')[1]} {v:.3g}" for n, v in zip(Q_KEYS, q))
    return DesignError(key, f"the observer's Kalman design (section 3) failed: {what}; Q = ({shown}) [SI], "
                            f"R measured over the quiet segment = ({R[0, 0]:.3g} m^2 s, {R[1, 1]:.3g} C^2 s) "
                            f"(set by {' and '.join(R_KEYS)})")


# the estimate's fields, in the order of the state x above
XH = declare("XH", x1=1, x2=1, qh=1, x1b=1, qb=1, ib=1)
# the kernel's block: gain K (6x2), Phi, Gam (6x6, row-major), the estimate, scratch v and x_new
OB = declare("OB", K=12, Phi=36, Gam=36, xh=XH.size, v=6, new=6)


def pack(d: ObserverDesign, xh0) -> np.ndarray:
    """Flat block of a design with the initial estimate xh0 (6)."""
    return OB.pack(K=d.K, Phi=d.Phi, Gam=d.Gam, xh=xh0)


@njit(cache=True, inline="always")
def observer_step(
    O: np.ndarray, y1: float, y2: float, u: float, du: float,
    b0bar_hat: float, a_hat: float, b_hat: float, c_hat: float,
    b0bar_chk: float, a_chk: float, du_chk: float,
) -> None:
    """One sample of (20) in place on the block O: x_hat <- Phi x_hat + Gam ((B_hat - L D_hat) u2 + L y)."""
    t1 = b0bar_hat - b0bar_chk
    t2 = -(a_hat * abs(du) - a_chk * du_chk)
    v = OB.v
    new = OB.new
    # L = K + T; only column 1 of T is non-zero (rows 1, 2)
    for i in range(6):
        l0 = O[OB.K + 2 * i]
        l1 = O[OB.K + 2 * i + 1]
        if i == 1:
            l1 += t1
        elif i == 2:
            l1 += t2
        # (B_hat - L D_hat) u2: D_hat only has c_hat at (1, 0)
        bu = -l1 * c_hat * u
        if i == 1:
            bu += b0bar_hat * c_hat * u
        elif i == 2:
            bu += -b_hat * du
        O[v + i] = bu + l0 * y1 + l1 * y2
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += O[OB.Phi + 6 * i + j] * O[OB.xh + j] + O[OB.Gam + 6 * i + j] * O[v + j]
        O[new + i] = acc
    for i in range(6):
        O[OB.xh + i] = O[new + i]
