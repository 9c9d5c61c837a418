"""ISS backstepping controller, section 4, on the reduced first-order model of section 4.1.

Reduced model (24):  x1' = -a0bar' x1 + beta u + Delta = theta w1 + beta u + Delta,
with theta = -a0bar', w1 = x1, a0bar' = sqrt(a0bar), beta = beta0/sqrt(a0bar), beta0 = b0bar K_q.
Then alpha1_bar = -w1 theta_hat = a0bar' x1 and

    s1     = kappa1 (|w1|^2 + ((alpha1_bar + y_r')/beta_hat)^2)
    alpha1 = alpha1_bar - beta_hat sgn(beta)/varsigma (c1 + s1) z1,   z1 = x1 - y_r
    u      = (alpha1 + y_r')/beta_hat                                       (25)

so z1' = -(beta/varsigma)(c1 + s1) z1 + Delta: the effective gain is (beta/varsigma)(c1+s1).

Why the loop closes around the reduced model: the gains of section 7.2 give an
effective gain of several a0bar'; closed through the second-order stage (measured or
observed position) that crosses over above the 1.72 kHz resonance and is unstable at
any implementable rate. Here x1 in (25) is the state of the reduced model (24),
integrated exactly on the board and driven by the charge estimate (observer q_h plus
c u), so the high-gain loop runs around a first-order model whose sampled pole
1 - (1 - exp(-a0bar' T)) (beta/varsigma)(c1+s1)/a0bar' stays inside the unit circle;
the interferometer enters only through the observer's bias estimate, slowly.

Units: SI with u in V, so ((alpha1_bar + y_r')/beta_hat)^2 is in V^2 and kappa1 in
1/(s V^2); |w1|^2 in m^2 is negligible next to it, as in the paper.
The du/dt approximation at the end of section 4 is used with dy_r'/dt = 0 on each
piece of the triangle (the paper writes y_r' where the derivative of y_r' belongs).
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def iss_law(
    x1: float, v1: float, yr: float, dyr: float, a0p: float, beta_hat: float,
    varsigma: float, c1: float, kappa1: float,
) -> tuple[float, float, float, float]:
    """(u [V], du/dt [V/s], s1 [1/s], z1 [m]) of (25) and its derivative approximation.

    x1: reduced-model position [m]; v1: velocity estimate dx1/dt [m/s] (observer x2).
    """
    inv_beta = 1.0 / beta_hat          # one division each: the law is on the loop's critical path
    inv_vs = 1.0 / varsigma
    w1 = x1
    ab = a0p * w1                      # alpha1_bar = -w1 theta_hat, theta_hat = -a0bar'
    z1 = x1 - yr
    r = (ab + dyr) * inv_beta
    s1 = kappa1 * (w1 * w1 + r * r)
    k = (c1 + s1) * inv_vs
    alpha1 = ab - beta_hat * k * z1    # sgn(beta) = +1
    u = (alpha1 + dyr) * inv_beta
    # derivative approximation (beta_hat' ~ 0, y_r'' = 0 on each piece)
    dw1 = v1
    dab = a0p * dw1
    dz1 = v1 - dyr
    ds1 = kappa1 * (2.0 * dw1 * w1 + 2.0 * r * (dab * inv_beta))
    dalpha1 = dab - beta_hat * inv_vs * ((c1 + s1) * dz1 + ds1 * z1)
    du = dalpha1 * inv_beta
    return u, du, s1, z1


@njit(cache=True)
def effective_gain(beta: float, varsigma: float, c1: float, s1: float) -> float:
    """(|beta|/varsigma)(c1 + s1) [1/s]: decay rate of z1 in (26) without disturbance."""
    return abs(beta) / varsigma * (c1 + s1)
