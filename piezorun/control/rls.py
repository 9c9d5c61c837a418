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


@njit(cache=True)
def rls_step(
    theta: np.ndarray, P: np.ndarray, phi: np.ndarray, z: float, dt: float, lam: float, r0: float,
    Pphi: np.ndarray,
) -> tuple[float, float]:
    """One Euler step of Table 2 in place on scaled theta, P; returns (eps, m^2). Pphi: scratch, len n."""
    n = theta.shape[0]
    ns2 = 0.0
    zhat = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * phi[j]
        Pphi[i] = acc
        ns2 += phi[i] * acc
        zhat += theta[i] * phi[i]
    m2 = 1.0 + ns2
    eps = (z - zhat) / m2
    for i in range(n):
        theta[i] += dt * Pphi[i] * eps
    # Frobenius norm as ||P||
    norm = 0.0
    for i in range(n):
        for j in range(n):
            norm += P[i, j] * P[i, j]
    if math.sqrt(norm) <= r0:
        for i in range(n):
            for j in range(n):
                P[i, j] += dt * (lam * P[i, j] - Pphi[i] * Pphi[j] / m2)
    return eps, m2


@njit(cache=True)
def project_box(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Clip theta into [lo, hi] elementwise; True if the projection engaged."""
    hit = False
    for i in range(theta.shape[0]):
        if theta[i] < lo[i]:
            theta[i] = lo[i]
            hit = True
        elif theta[i] > hi[i]:
            theta[i] = hi[i]
            hit = True
    return hit


@njit(cache=True)
def project_hysteresis(theta: np.ndarray, scale: np.ndarray, margin: float, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Keep gamma/alpha >= (1 + margin) beta for scaled theta = (alpha, beta, gamma)/scale, inside the box.

    The set is not convex in (alpha, beta, gamma); beta is the parameter the constraint
    acts on most directly, so it is lowered first (not below its box bound), then gamma
    raised, then alpha lowered.
    """
    al = theta[0] * scale[0]
    be = theta[1] * scale[1]
    ga = theta[2] * scale[2]
    k = 1.0 + margin
    if ga >= k * al * be:
        return False
    be = max(ga / (k * al), lo[1] * scale[1])
    if ga < k * al * be:
        ga = min(k * al * be, hi[2] * scale[2])
        if ga < k * al * be:
            al = ga / (k * be)
    theta[0] = al / scale[0]
    theta[1] = be / scale[1]
    theta[2] = ga / scale[2]
    return True


def initial_covariance(n: int, p0: float) -> np.ndarray:
    """P(0) = p0 I (scaled parameters), symmetric positive definite."""
    return np.eye(n) * p0
