"""Feedforward hysteresis compensation, section 5.

u* = (K_q/c) u - q_h_hat / c                                            (27)
dq_h_hat/dt = K_q (-+a q_h_hat - b)/(-+a q_h_hat - b + c) du/dt          (29)

(29) is solved exactly by the Lambert W function, (30) for du*/dt >= 0 and (31)
for du*/dt < 0. Writing Y = (s a q_h_hat + b)/c with s = sign(du*/dt), both become

    Y - ln Y = Y0 - ln Y0 + s a K_q (u - u0) / c,
    Y = -W0(-Y0 exp(-Y0 - s a K_q (u - u0)/c)),

with (u0, Y0) at the start of the step: this is (30)/(31) with C5/C6 evaluated at
the previous sample. For fixed parameters it equals restarting C5/C6 only at a change
of direction (the solution is a semigroup in u); with online estimates it keeps
q_h_hat continuous when a parameter changes.

Branch and Proposition 1: the branch is the sign of the increment u1 - u0 the step actually
traverses (Proposition 1: du*/dt >= 0 <=> du/dt >= 0), not of a du/dt estimate. Then s (u1 - u0) >= 0,
W0 moves towards 0 and Y decreases from Y0, so q_h_hat moves monotonically towards -s b/a and
|q_h_hat| <= b/a is kept by the step itself (0 <= Y <= Y0 <= 2b/c) from any start inside it. Along the other branch Y grows
towards the branch point Y = 1 and leaves the bound (the clamp that used to hide it is gone; the
tests check both). The principal branch is the right one because 0 <= Y <= 2b/c < 1 whenever
gamma/alpha < 2 beta (section 2.3); Y0 is kept below 1 only so that W0 stays defined under the
relaxed bound.

Two guards remain in ``qh_hat_step``, stated here and counted in each run's summary.md
(experiments/table4.clamp_counts): a q_h_hat at or beyond its bound (Y0 <= 0: reachable only when
the online estimates move b/a below the current q_h_hat) is kept at the bound -s b/a, and Y0 is
clipped to 1 - 1e-12 (W0's domain, only under the relaxed bound of section 2.3).
"""

from __future__ import annotations

from numba import njit

from .lambertw import lambertw0_shift


@njit(cache=True, inline="always")
def qh_hat_step(qh0: float, u0: float, u1: float, direction: float, a: float, b: float, c: float, kq: float) -> float:
    """q_h_hat at u1 from q_h_hat = qh0 at u0, (30)/(31) on the branch of the increment u1 - u0
    (``direction`` (+1/-1) only where u1 == u0) [C]."""
    d = u1 - u0
    s = 1.0 if d > 0.0 or (d == 0.0 and direction >= 0.0) else -1.0
    inv_c = 1.0 / c   # one division: they sit on the loop's critical path
    y0 = (s * a * qh0 + b) * inv_c
    if y0 <= 0.0:
        return -s * b / a      # at the bound: the branch cannot leave it
    if y0 > 1.0 - 1e-12:
        y0 = 1.0 - 1e-12       # W0's domain (only reachable under the relaxed bound of section 2.3)
    # Y = -W0(-Y0 exp(-Y0 - delta)): W0 moved from its value -Y0 at u0 by delta = s a K_q d / c >= 0
    y = -lambertw0_shift(-y0, s * a * kq * d * inv_c)
    return s * (c * y - b) / a


@njit(cache=True, inline="always")
def qh_hat_rate(qh: float, du: float, direction: float, a: float, b: float, c: float, kq: float) -> float:
    """Right-hand side of (29): dq_h_hat/dt for du/dt = du [C/s]."""
    s = 1.0 if direction >= 0.0 else -1.0
    y = (s * a * qh + b) / c
    return -kq * y * du / (1.0 - y)


@njit(cache=True, inline="always")
def compensate(u: float, du: float, qh: float, a: float, b: float, c: float, kq: float) -> tuple[float, float]:
    """(u* [V], du*/dt [V/s]) of (27) and its derivative, with dq_h_hat/dt from (29)."""
    inv_c = 1.0 / c
    u_star = (kq * u - qh) * inv_c
    du_star = (kq * du - qh_hat_rate(qh, du, du, a, b, c, kq)) * inv_c
    return u_star, du_star
