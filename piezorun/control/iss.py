"""ISS backstepping controller, section 4, on the reduced first-order model of section 4.1,
fed by the observer's position estimate below a crossover.

Reduced model (24):  x1' = -a0bar' x1 + beta u + Delta = theta w1 + beta u + Delta,
with theta = -a0bar', w1 = x1, a0bar' = sqrt(a0bar), beta = beta0/sqrt(a0bar), beta0 = b0bar K_q.
Then alpha1_bar = -w1 theta_hat = a0bar' x1 and

    s1     = kappa1 (|w1|^2 + ((alpha1_bar + y_r')/beta_hat)^2)
    alpha1 = alpha1_bar - beta_hat sgn(beta)/varsigma (c1 + s1) z1
    u      = (alpha1 + y_r')/beta_hat                                       (25)

so z1' = -(beta/varsigma)(c1 + s1) z1 + Delta: the effective gain is (beta/varsigma)(c1+s1).

Where the loop closes (the design choices the paper leaves open):
- The high-gain loop (effective gain 4-9 a0bar', crossover above the 1.72 kHz resonance) closes
  around the reduced model x_red, a state that exists only on the board. Closed through the
  second-order stage it is unstable at any implementable rate.
- The board integrates that loop (model and law together, s1 frozen over a sample) exactly:
  ``reduced_loop`` gives the sampled pole exp(-lambda T), lambda = (beta/varsigma)(c1 + s1)
  (> 0), inside the unit circle at any rate. A zero-order hold of u over the model instead gives
  1 - (1 - exp(-a0bar' T)) k/a0bar' (k the effective gain): unstable at 20 kHz and 10 kHz for the
  gains of section 7.2 (``zoh_pole``).
- Position: z1 = x_red + e - y_r, where e is the low-passed (crossover f_c) discrepancy between the
  observer's position estimate and the board's model of it (the same charge through b0bar W(s),
  aligned in time with the observer). Below f_c the loop therefore tracks the estimated stage
  position (an internal-model / Smith-predictor structure: e carries only what the model does not
  explain, so it does not close a loop through the stage's resonance); above f_c it runs on the
  reduced model. The observer puts slow unexplained displacement into its bias state x1b; the
  part of x1b faster than a second crossover f_b is taken as stage position (``position_estimate``):
  below f_b a stage offset and the interferometer's bias walk cannot be told apart (section 9).
- du/dt (end of section 4) is the derivative along the board's own loop: w1' = x_red' from the
  reduced model, the same state that w1 is (not the observer's velocity).

Units: SI with u in V, so ((alpha1_bar + y_r')/beta_hat)^2 is in V^2 and kappa1 in
1/(s V^2); |w1|^2 in m^2 is negligible next to it, as in the paper.
dy_r'/dt = 0 on each piece of the triangle (the paper writes y_r' where its derivative belongs).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, inline="always")
def iss_law(
    x1: float, v1: float, yr: float, dyr: float, a0p: float, beta_hat: float,
    varsigma: float, c1: float, kappa1: float, e: float = 0.0,
) -> tuple[float, float, float, float]:
    """(u [V], du/dt [V/s], s1 [1/s], z1 [m]) of (25) and the derivative approximation of section 4.

    x1: reduced-model state w1 [m]; v1: its time derivative [m/s]; e: position correction [m]
    (z1 = x1 + e - y_r; e' = 0 over a sample).
    """
    inv_beta = 1.0 / beta_hat          # one division each: the law is on the loop's critical path
    inv_vs = 1.0 / varsigma
    w1 = x1
    ab = a0p * w1                      # alpha1_bar = -w1 theta_hat, theta_hat = -a0bar'
    z1 = x1 + e - yr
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


@njit(cache=True, inline="always")
def reduced_loop(
    x: float, yr: float, dyr: float, e: float, xd: float, a0p: float, beta_m: float, beta_hat: float,
    varsigma: float, c1: float, kappa1: float, T: float,
) -> tuple[float, float, float, float, float]:
    """One sample of the board's reduced loop: (u [V], du/dt [V/s], s1 [1/s], z1 [m], x(t+T) [m]).

    The model x' = -a0bar' (x - xd) + beta_m u (24) (beta_m = b0bar_hat K_q_hat/a0bar'; xd [m] the
    static displacement of the charge deviation, held over the sample) closed by the law (25)
    (beta_hat >= varsigma in it) is integrated exactly over [t, t+T] with s1 frozen at t and y_r
    a ramp of slope dyr: x' = -lambda x + f0 + f1 t,
    lambda = a0bar'(1 - rho) + beta_m k, rho = beta_m/beta_hat, k = (c1 + s1)/varsigma.
    du/dt is the derivative approximation of section 4 with w1' = x' of that model at t.
    """
    inv_beta = 1.0 / beta_hat
    r = (a0p * x + dyr) * inv_beta
    s1 = kappa1 * (x * x + r * r)
    k = (c1 + s1) / varsigma
    rho = beta_m * inv_beta
    dx = -a0p * (x - xd) + beta_m * (r - k * (x + e - yr))   # model derivative at t with u of (25)
    u, du, s1, z1 = iss_law(x, dx, yr, dyr, a0p, beta_hat, varsigma, c1, kappa1, e)
    bk = beta_m * k
    lam = a0p * (1.0 - rho) + bk
    f0 = rho * dyr + bk * (yr - e) + a0p * xd
    f1 = bk * dyr
    em = math.expm1(-lam * T)                 # exp(-lambda T) - 1, accurate for small lambda T
    phi1 = -em / lam                          # int_0^T exp(-lambda (T - s)) ds
    x_next = (1.0 + em) * x + phi1 * f0 + f1 * (T - phi1) / lam
    return u, du, s1, z1, x_next


@njit(cache=True, inline="always")
def lowpass(y: float, x: float, phi: float) -> float:
    """First-order low-pass over one sample, exact for y held: x + (1 - phi)(y - x), phi = exp(-w T)."""
    return x + (1.0 - phi) * (y - x)


@njit(cache=True, inline="always")
def position_estimate(x1_hat: float, x1b_hat: float, b_slow: float) -> float:
    """The observer's estimate of the stage position [m]: its x1 plus the part of its bias estimate
    faster than the bias crossover f_b (b_slow = x1b_hat low-passed at f_b is the sensor bias)."""
    return x1_hat + (x1b_hat - b_slow)


@njit(cache=True)
def effective_gain(beta: float, varsigma: float, c1: float, s1: float) -> float:
    """(|beta|/varsigma)(c1 + s1) [1/s]: decay rate of z1 in (26) without disturbance."""
    return abs(beta) / varsigma * (c1 + s1)


# ---- design (plain Python) ----

def s1_of(u: float, kappa1: float) -> float:
    """s1 [1/s] of (25) on the reference's path: kappa1 ((alpha1_bar + y_r')/beta_hat)^2 ~ kappa1 u^2
    (|w1|^2 in m^2 is negligible)."""
    return kappa1 * u * u


def exact_pole(beta: float, varsigma: float, c1: float, kappa1: float, u: float, T: float) -> float:
    """Sampled pole of the board's reduced loop integrated exactly: exp(-(beta/varsigma)(c1 + s1) T)."""
    return math.exp(-effective_gain(beta, varsigma, c1, s1_of(u, kappa1)) * T)


def zoh_pole(beta: float, varsigma: float, a0p: float, c1: float, kappa1: float, u: float, T: float) -> float:
    """Sampled pole of the same loop with u held over the model (the board's previous integration):
    1 - (1 - exp(-a0bar' T)) k/a0bar'; |p| < 1 needs k/a0bar' < 2/(1 - exp(-a0bar' T))."""
    k = effective_gain(beta, varsigma, c1, s1_of(u, kappa1))
    return 1.0 - (1.0 - math.exp(-a0p * T)) * k / a0p


def varsigma_of(beta_hat0: float, ratio: float) -> float:
    """varsigma [m/(s V)]: the lower bound of |beta| the board assumes, a fraction of its own initial
    estimate beta_hat(0) = b0bar_hat K_q_hat / a0bar' (never of the true beta)."""
    return ratio * beta_hat0
