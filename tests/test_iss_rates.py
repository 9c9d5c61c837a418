"""The ISS at 10, 20 and 50 kHz: the board's reduced loop integrated exactly, the linearised sampled
loop's poles over the scan's range of u, no divergence, and a du/dt consistent with u."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from piezorun.control.iss import exact_pole, iss_law, reduced_loop, zoh_pole
from piezorun.control.reference import scan
from piezorun.experiments.rates import at_rate, rate_fields
from piezorun.experiments.runner import prepare, run_scenario, scenario_errors
from piezorun.experiments.scenarios import TABLE4, by_name
from piezorun.experiments.stability import loop_poles

RATES = (50_000.0, 20_000.0, 10_000.0)
# accuracy of loop_poles' finite differences (rel 1e-6 over the 8-sample map) on a pole's magnitude: FF's
# pole at 1 comes out at 1 to 1e-9, the ISS loops' at 1 - 5.1e-8 .. 1 + 3.5e-8 (ci_short, 50, 20 and 10 kHz)
FD_POLE_ERROR = 5e-8
A0P = math.sqrt(1.17e8)
BETA = 6.24e6 * 4.48e-7 / A0P


def _u_range(cfg):
    """Voltage range [V] the scan reaches under feedforward: (offset -+ amplitude) / static gain."""
    g = cfg.plant.b0bar * 4.48e-7 / cfg.plant.a0bar
    r = cfg.reference
    return (r.offset - r.amplitude) / g, (r.offset + r.amplitude) / g


def test_reduced_loop_is_the_exact_solution_over_a_sample():
    """reduced_loop's x(t+T) against a fine integration of model (24) closed by (25) with s1 frozen."""
    vs, c1, k1, T = BETA / 2, 2e4, 10.0, 1e-4
    for x0, yr, dyr, e, xd, bm in ((0.7e-6, 0.69e-6, 2e-5, 1e-9, 2e-9, BETA), (0.3e-6, 0.35e-6, -2e-5, 0.0, 0.0, 0.9 * BETA)):
        u0, du0, s1, z1, x1 = reduced_loop(x0, yr, dyr, e, xd, A0P, bm, BETA, vs, c1, k1, T)
        k = (c1 + s1) / vs

        def rhs(t, x):
            u = (A0P * x[0] + dyr) / BETA - k * (x[0] + e - (yr + dyr * t))
            return [-A0P * (x[0] - xd) + bm * u]

        sol = solve_ivp(rhs, (0, T), [x0], rtol=1e-12, atol=1e-20, method="DOP853")
        assert x1 == pytest.approx(sol.y[0, -1], rel=1e-9, abs=1e-18)
        # u and du/dt at t are (25) and its derivative with w1' the model's own derivative
        dx = rhs(0.0, [x0])[0]
        assert (u0, du0) == pytest.approx(iss_law(x0, dx, yr, dyr, A0P, BETA, vs, c1, k1, e)[:2], rel=1e-12)


@pytest.mark.parametrize("fs", RATES)
def test_exact_pole_has_margin_where_the_held_input_did_not(cfg, fs):
    """Over the scan's whole u range: exp(-lambda T) <= 0.5 at every rate; the zero-order hold of u over
    the model (the previous board integration) leaves the unit circle at 20 and 10 kHz (issue 15)."""
    vs = cfg.iss.varsigma_ratio * BETA
    T = 1.0 / fs
    us = np.linspace(*_u_range(cfg), 50)
    exact = [exact_pole(BETA, vs, cfg.iss.c1, cfg.iss.kappa1, u, T) for u in us]
    held = [zoh_pole(BETA, vs, A0P, cfg.iss.c1, cfg.iss.kappa1, u, T) for u in us]
    assert max(exact) <= 0.5
    if fs <= 20_000:
        assert max(abs(p) for p in held) > 1.0
    else:
        assert max(abs(p) for p in held) < 1.0


def _operating_times(cfg, fs):
    """Times after the warm-up where y_r is at 10, 50, 90 % of its span, rising and falling."""
    r = cfg.reference
    t = cfg.experiment.warmup + np.arange(int(fs / r.frequency_hz)) / fs
    yr, dyr = scan(t, r.amplitude, r.offset, r.frequency_hz)
    out = []
    for frac in (0.1, 0.5, 0.9):
        target = r.offset - r.amplitude + 2 * frac * r.amplitude
        for sign in (1, -1):
            out.append(float(t[np.argmin(np.where(sign * dyr > 0, np.abs(yr - target), np.inf))]))
    return out


@pytest.mark.parametrize("fs", RATES)
def test_linearised_loop_is_stable_at_each_rate_over_the_scan(short_cfg, fs):
    """Poles of the linearised sampled loop (stability.py) at six points of the scan: one pole at 1 that
    the loop without the ISS has too (FF: a state the loop does not move; the finite differences put it
    at most 5e-8 above 1), every other one inside the unit circle by at least half the distance from 1 of
    the observer's slowest designed mode (the eigenvalues of its exp(A* T), a closed form of the
    design: 2.6e-6 at 50 kHz, 1.3e-5 at 10 kHz; the old bound accepted 1 + 1e-6), and the ISS adds none slower than its
    own designed filters (position crossover f_c, charge deviation): the high-gain loop itself is far
    inside."""
    cfg = at_rate(short_cfg, fs)
    T = 1.0 / fs
    ff = loop_poles(cfg, by_name("ff"))
    slowest = max(math.exp(-2 * math.pi * f * T) for f in (cfg.iss.position_crossover_hz,
                                                               cfg.iss.disturbance_bandwidth_hz))
    unit = FD_POLE_ERROR
    assert np.sum(np.abs(np.abs(ff) - 1) < unit) == 1
    for name in ("iss", "iss_hc"):
        for t_op in _operating_times(cfg, fs):
            loop = prepare(cfg, replace(by_name(name), parameter_error=0.0))
            observer = np.max(np.abs(np.linalg.eigvals(loop.observer.Phi)))   # closed form of the design, < 1
            p = loop_poles(cfg, by_name(name), t_op=t_op)
            mag = np.sort(np.abs(p))[::-1]
            # the structural pole: above 1 by at most the finite differences' error (the stability bound);
            # below it by up to 5.1e-8 at 20 kHz (it is inside then: the lower side only names the pole)
            assert 1 - 4 * unit < mag[0] < 1 + unit, (name, t_op, mag[0])
            # the ISS couples the observer's slow bias pair to the loop and moves it by ~2e-7 (FF: the
            # design's to 1e-9): every other pole stays inside by half the design's distance from 1
            assert mag[1] < 1 - 0.5 * (1 - observer) and observer < 1 - 1e-6, (name, t_op, mag[1], observer)
            extra = [abs(q) for q in p if np.min(np.abs(ff - q)) > 2e-3]
            assert extra and max(extra) <= slowest + 1e-4, (name, t_op, max(extra))


@pytest.fixture(scope="module")
def short_cfg():
    from piezorun import config

    from .conftest import ROOT

    return config.load(ROOT / "configs" / "ci_short.toml")


@pytest.fixture(scope="module")
def runs(short_cfg):
    out = {}
    for fs in (20_000.0, 10_000.0):
        cfg = at_rate(short_cfg, fs)
        err = scenario_errors(cfg)
        out[fs] = {s.name: run_scenario(cfg, s, errors=err, keep=("error", "error_measured", "u", "du"))
                   for s in TABLE4}
    return out


@pytest.mark.parametrize("fs", (20_000.0, 10_000.0))
def test_no_scenario_diverges(runs, fs):
    for name, r in runs[fs].items():
        assert r.status == "ok", (fs, name, r.message)
        assert math.isfinite(r.rms_measured)


@pytest.mark.parametrize("fs", (20_000.0, 10_000.0))
def test_du_is_the_derivative_of_u(runs, fs, short_cfg):
    """du/dt of the ISS (the reduced model's derivative) changes sign twice per period, like the
    triangle, and has the sign of u's increments (issue 15: the observer's x2 gave ~142 changes)."""
    for name in ("iss", "iss_hc"):
        r = runs[fs][name]
        du = r.signal("du")[r.window]
        w = r.window[1:]
        inc = np.diff(r.signal("u"))[w]
        periods = (r.t[r.window][-1] - r.t[r.window][0]) * short_cfg.reference.frequency_hz
        changes = np.sum(np.diff(np.sign(du)) != 0)
        assert changes <= 2 * math.ceil(periods) + 1, (name, changes)
        agree = np.mean(np.sign(r.signal("du")[1:][w]) == np.sign(inc))
        assert agree > 0.99, (name, agree)


def test_rate_rule():
    """The rule of the rate study: plant grid 200 kHz, filters min(8 kHz, 0.4 f_s)."""
    assert rate_fields(50_000.0)["daq.substeps"] == 4 and rate_fields(50_000.0)["daq.anti_aliasing.cutoff_hz"] == 8000
    assert rate_fields(20_000.0)["daq.substeps"] == 10 and rate_fields(20_000.0)["daq.reconstruction.cutoff_hz"] == 8000
    assert rate_fields(10_000.0)["daq.substeps"] == 20 and rate_fields(10_000.0)["daq.anti_aliasing.cutoff_hz"] == 4000
