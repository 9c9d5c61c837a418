"""ISS controller (25) on the reduced model (24): error dynamics, du/dt approximation, loop poles."""

import numpy as np
import pytest

from piezorun.control.iss import effective_gain, iss_law
from piezorun.experiments.scenarios import TABLE4
from piezorun.experiments.stability import loop_poles

A0P = np.sqrt(1.17e8)
BETA = 6.24e6 * 4.48e-7 / A0P


@pytest.mark.parametrize("x1,yr,dyr", [(0.7e-6, 0.69e-6, 2e-5), (0.2e-6, 0.25e-6, -2e-5), (1.1e-6, 1.1e-6, 0.0)])
def test_error_dynamics_26_without_disturbance(x1, yr, dyr):
    """With beta_hat = beta: z1' = x1' - yr' = -(beta/varsigma)(c1 + s1) z1 on x1' = -a0' x1 + beta u."""
    vs = BETA / 2
    u, _, s1, z1 = iss_law(x1, 0.0, yr, dyr, A0P, BETA, vs, 2e4, 10.0)
    dz = -A0P * x1 + BETA * u - dyr
    assert dz == pytest.approx(-effective_gain(BETA, vs, 2e4, s1) * z1, rel=1e-9, abs=1e-18)
    assert s1 == pytest.approx(10.0 * (x1**2 + ((A0P * x1 + dyr) / BETA) ** 2))


def test_du_approximation_is_the_derivative_along_a_trajectory():
    """Section 4 du/dt approximation vs a central difference of u(t) (beta_hat' = 0, y_r'' = 0)."""
    vs = BETA / 2
    x = lambda t: 0.7e-6 + 1e-8 * np.sin(2e3 * t)  # noqa: E731
    v = lambda t: 1e-8 * 2e3 * np.cos(2e3 * t)     # noqa: E731
    yr = lambda t: 0.69e-6 + 2e-5 * t              # noqa: E731
    for t in (1e-4, 3e-4, 7e-4):
        h = 1e-8
        up = iss_law(x(t + h), v(t + h), yr(t + h), 2e-5, A0P, BETA, vs, 2e4, 10.0)[0]
        um = iss_law(x(t - h), v(t - h), yr(t - h), 2e-5, A0P, BETA, vs, 2e4, 10.0)[0]
        du = iss_law(x(t), v(t), yr(t), 2e-5, A0P, BETA, vs, 2e4, 10.0)[1]
        assert du == pytest.approx((up - um) / (2 * h), rel=1e-5)


@pytest.fixture(scope="module")
def poles(cfg):
    return {s.name: loop_poles(cfg, s) for s in TABLE4}


def test_linearised_loop_is_stable_at_the_configured_rate(poles):
    """One pole on the unit circle (the absolute charge offset: a constant on the integrated
    charge, which the observer's charge bias takes up), every other strictly inside. The state is
    what each scenario's switches use (control/board.state_indices): unused state (the reduced
    model without ISS, q_h_hat without compensation) had added poles at 1 of no meaning; measured
    here, the next largest |p| is 1 - 2.6e-6 in every scenario."""
    for name, p in poles.items():
        a = np.sort(np.abs(p))[::-1]
        assert abs(a[0] - 1) < 1e-7, name
        assert a[1] < 1 - 1e-6, name


def test_iss_poles_have_margin(poles):
    """Poles the ISS loop adds to the feedforward loop lie well inside the unit circle."""
    ff = poles["ff"]
    for name in ("iss", "iss_hc"):
        extra = [p for p in poles[name] if np.min(np.abs(ff - p)) > 2e-3]
        assert extra, "the ISS loop must add poles"
        assert max(abs(p) for p in extra) < 0.97, name


def test_varsigma_follows_the_boards_initial_estimate_not_the_truth(cfg):
    """varsigma = varsigma_ratio x beta_hat(0) = ratio b0bar_hat(0) K_q_hat(0) / a0bar' (issue 23: from the
    board's own estimate at the time it is set): it moves when only the board's initial estimates move,
    and not when only the truth plant's hysteresis and b0bar move (a0bar, a1 are the board's fixed nominal
    constants, section 6.4)."""
    from piezorun import config
    from piezorun.control.board import CP, E
    from piezorun.experiments.runner import prepare
    from piezorun.experiments.scenarios import by_name

    s = by_name("iss")
    base = prepare(cfg, s)
    est = base.board.est[:E.size].copy()
    vs = base.board.cp[CP.varsigma]
    a0p = base.board.cp[CP.a0p]
    assert vs == pytest.approx(cfg.iss.varsigma_ratio * est[E.b0bar] * est[E.kq] / a0p, rel=1e-14)
    # only the board's initial estimates change: varsigma scales with b0bar_hat(0) K_q_hat(0)
    moved = est.copy()
    moved[E.kq] *= 1.1
    moved[E.b0bar] *= 1.2
    assert prepare(cfg, s, initial=moved).board.cp[CP.varsigma] == pytest.approx(1.32 * vs, rel=1e-12)
    # only the truth changes (hysteresis and b0bar of the stage), the board starting from the same estimates
    d = cfg.model_dump()
    d["hysteresis"]["beta"] *= 0.9
    d["hysteresis"]["alpha"] *= 1.1
    d["plant"]["b0bar"] *= 1.03
    other = config.from_dict(d, "<truth moved>")
    loop = prepare(other, s, initial=est)
    assert loop.truth["beta_iss_hat"] != pytest.approx(base.truth["beta_iss_hat"], rel=1e-3)
    assert loop.board.cp[CP.varsigma] == vs
    assert loop.board.cp[CP.a0p] == a0p
