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

import math

import numpy as np
from numba import njit


# Packed estimator block: [n | theta (n) | P (n*n) | phi (n) | P phi (n) | lo (n) | hi (n) | scale (n)]
# (theta scaled by ``scale``; lo/hi bound the scaled theta).


def pack(theta0, p0: float, lo, hi, scale) -> np.ndarray:
    n = len(theta0)
    return np.concatenate([[float(n)], np.asarray(theta0, float), (np.eye(n) * p0).ravel(), np.zeros(2 * n),
                           np.asarray(lo, float), np.asarray(hi, float), np.asarray(scale, float)])


@njit(cache=True, inline="always")
def offsets(R: np.ndarray) -> tuple[int, int, int, int, int, int, int, int]:
    """(n, theta, P, phi, Pphi, lo, hi, scale) offsets of the block."""
    n = int(R[0])
    th = 1
    P = th + n
    phi = P + n * n
    pp = phi + n
    lo = pp + n
    hi = lo + n
    sc = hi + n
    return n, th, P, phi, pp, lo, hi, sc


@njit(cache=True, inline="always")
def rls_step(R: np.ndarray, z: float, dt: float, lam: float, r0: float) -> tuple[float, float]:
    """One Euler step of Table 2 in place, with the regressor in the block's phi; returns (eps, m^2)."""
    n, th, P, phi, pp, _, _, _ = offsets(R)
    ns2 = 0.0
    zhat = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += R[P + i * n + j] * R[phi + j]
        R[pp + i] = acc
        ns2 += R[phi + i] * acc
        zhat += R[th + i] * R[phi + i]
    m2 = 1.0 + ns2
    inv_m2 = 1.0 / m2   # one division for the n^2 of the P update
    eps = (z - zhat) * inv_m2
    for i in range(n):
        R[th + i] += dt * R[pp + i] * eps
    # Frobenius norm as ||P||
    norm = 0.0
    for i in range(n * n):
        norm += R[P + i] * R[P + i]
    if math.sqrt(norm) <= r0:
        for i in range(n):
            for j in range(n):
                R[P + i * n + j] += dt * (lam * R[P + i * n + j] - R[pp + i] * R[pp + j] * inv_m2)
    return eps, m2


@njit(cache=True, inline="always")
def p_norm(R: np.ndarray) -> float:
    n, _, P, _, _, _, _, _ = offsets(R)
    acc = 0.0
    for i in range(n * n):
        acc += R[P + i] * R[P + i]
    return math.sqrt(acc)


@njit(cache=True, inline="always")
def project_box(R: np.ndarray, first: int, count: int) -> bool:
    """Clip theta[first:first+count] into the block's [lo, hi]; True if the projection engaged."""
    _, th, _, _, _, lo, hi, _ = offsets(R)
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
def project_hysteresis(R: np.ndarray, margin: float) -> bool:
    """Keep gamma/alpha >= (1 + margin) beta for theta = (alpha, beta, gamma)/scale, inside the box.

    The set is not convex in (alpha, beta, gamma); beta is the parameter the constraint
    acts on most directly, so it is lowered first (not below its box bound), then gamma
    raised, then alpha lowered.
    """
    _, th, _, _, _, lo, hi, sc = offsets(R)
    al = R[th] * R[sc]
    be = R[th + 1] * R[sc + 1]
    ga = R[th + 2] * R[sc + 2]
    k = 1.0 + margin
    if ga >= k * al * be:
        return False
    be = max(ga / (k * al), R[lo + 1] * R[sc + 1])
    if ga < k * al * be:
        ga = min(k * al * be, R[hi + 2] * R[sc + 2])
        if ga < k * al * be:
            al = ga / (k * be)
    R[th] = al / R[sc]
    R[th + 1] = be / R[sc + 1]
    R[th + 2] = ga / R[sc + 2]
    return True
