"""Normalised least squares with forgetting factor and covariance bound (Table 2), with projection.

z = theta^T Phi,  eps = (z - theta_hat^T Phi)/m^2,  m^2 = 1 + Phi^T P Phi
theta_hat' = P eps Phi
P' = lambda P - P Phi Phi^T P / m^2  if ||P|| <= R0, else 0

Integrated with forward Euler at the controller rate. The parameters are scaled by a
nominal vector so that P is dimensionless. Projection (section 9): after each update,
theta_hat is mapped back into a convex set given by box bounds, and the hysteresis
estimate additionally keeps gamma/alpha > beta (an affine constraint on theta).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from ..layout import declare


# the components of the hysteresis estimator's theta (alpha, beta, gamma over their scales)
HYST = declare("HYST", alpha=1, beta=1, gamma=1)


@functools.cache   # one class per n: numba compiles a kernel once per layout type
def layout(n: int):
    """Declared block of an n-parameter estimator: n, theta (scaled by ``scale``), P, the regressor
    phi, P phi (scratch), the box [lo, hi] of the scaled theta, the scale."""
    return declare(f"RLS{n}", n=1, theta=n, P=n * n, phi=n, Pphi=n, lo=n, hi=n, scale=n)


def pack(theta0, p0: float, lo, hi, scale) -> np.ndarray:
    """Block of layout ``layout(len(theta0))`` with P = p0 I and phi = 0."""
    n = len(theta0)
    return layout(n).pack(n=n, theta=theta0, P=np.eye(n) * p0, lo=lo, hi=hi, scale=scale)


@njit(cache=True, inline="always")
def order(R: np.ndarray, L) -> int:
    """n of the block R of layout L, read from the block: the loops then keep a run-time trip count
    (with n a constant, LLVM unrolls them and shares products, which changes their rounding)."""
    return int(R[L.n])


@njit(cache=True, inline="always")
def rls_step(R: np.ndarray, L, z: float, dt: float, lam: float, r0: float) -> tuple[float, float]:
    """One Euler step of Table 2 in place on the block R of layout L, with the regressor in its phi;
    returns (eps, m^2)."""
    n, th, P, phi, pp = order(R, L), L.theta, L.P, L.phi, L.Pphi
    ns2 = 0.0
    zhat = 0.0
    norm = 0.0   # ||P||^2 (Frobenius), summed in the same pass and order as P phi
    for i in range(n):
        acc = 0.0
        for j in range(n):
            pij = R[P + i * n + j]
            acc += pij * R[phi + j]
            norm += pij * pij
        R[pp + i] = acc
        ns2 += R[phi + i] * acc
        zhat += R[th + i] * R[phi + i]
    m2 = 1.0 + ns2
    inv_m2 = 1.0 / m2   # one division for the n^2 of the P update
    eps = (z - zhat) * inv_m2
    for i in range(n):
        R[th + i] += dt * R[pp + i] * eps
    # ||P|| <= R0 compared squared: no square root per sample (R0 > 0, config.py)
    if norm <= r0 * r0:
        # P stays symmetric to the bit (P(0) = P0 I, and entry (i, j) of the update is computed as
        # (j, i) is): the upper triangle, mirrored
        for i in range(n):
            for j in range(i, n):
                v = R[P + i * n + j] + dt * (lam * R[P + i * n + j] - R[pp + i] * R[pp + j] * inv_m2)
                R[P + i * n + j] = v
                R[P + j * n + i] = v
    return eps, m2


@njit(cache=True, inline="always")
def p_norm(R: np.ndarray, L) -> float:
    """Frobenius norm of P."""
    n, P = order(R, L), L.P
    acc = 0.0
    for i in range(n * n):
        acc += R[P + i] * R[P + i]
    return math.sqrt(acc)


@njit(cache=True, inline="always")
def project_box(R: np.ndarray, L, first: int, count: int) -> bool:
    """Clip theta[first:first+count] into the block's [lo, hi]; True if the projection engaged."""
    th, lo, hi = L.theta, L.lo, L.hi
    hit = False
    for i in range(first, first + count):
        if R[th + i] < R[lo + i]:
            R[th + i] = R[lo + i]
            hit = True
        elif R[th + i] > R[hi + i]:
            R[th + i] = R[hi + i]
            hit = True
    return hit


@njit(cache=True, inline="always")
def project_hysteresis(R: np.ndarray, L, margin: float) -> bool:
    """Keep gamma/alpha >= (1 + margin) beta for theta = (alpha, beta, gamma)/scale, inside the box.

    The set is not convex in (alpha, beta, gamma); beta is the parameter the constraint
    acts on most directly, so it is lowered first (not below its box bound), then gamma
    raised, then alpha lowered.
    """
    th, lo, hi, sc = L.theta, L.lo, L.hi, L.scale
    ia, ib, ig = HYST.alpha, HYST.beta, HYST.gamma
    al = R[th + ia] * R[sc + ia]
    be = R[th + ib] * R[sc + ib]
    ga = R[th + ig] * R[sc + ig]
    k = 1.0 + margin
    if ga >= k * al * be:
        return False
    be = max(ga / (k * al), R[lo + ib] * R[sc + ib])
    if ga < k * al * be:
        ga = min(k * al * be, R[hi + ig] * R[sc + ig])
        if ga < k * al * be:
            al = ga / (k * be)
    R[th + ia] = al / R[sc + ia]
    R[th + ib] = be / R[sc + ib]
    R[th + ig] = ga / R[sc + ig]
    return True
