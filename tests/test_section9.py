"""Section 9 error decomposition (experiments/section9.py): offset, gain, lag and residual told apart,
on synthetic errors and on the closed loop with a known gain error and a known extra delay."""

from dataclasses import replace

import numpy as np
import pytest

from piezorun import config
from piezorun.control.board import E
from piezorun.control.reference import scan
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.section9 import decompose, of_result

from .conftest import ROOT


def _scan():
    # ten whole periods of the steady triangle (the scan's start-up ramp from 0 is before t = 1 s)
    t = np.arange(1.0, 2.0, 2e-5)
    return scan(t, 0.5e-6, 0.7e-6, 10.0)


def test_a_gain_error_is_not_a_velocity_error():
    yr, dyr = _scan()
    rng = np.random.default_rng(1)
    noise = 1e-10 * rng.standard_normal(len(yr))
    g = decompose(0.01 * yr + 2e-9 + noise, yr, dyr)
    # centred: the offset is the window mean, the gain error's share on y_r's mean included
    assert g.gain == pytest.approx(0.01, rel=1e-3) and abs(g.lag) < 1e-6
    assert g.offset == pytest.approx(2e-9 + 0.01 * np.mean(yr), rel=1e-2)
    v = decompose(-80e-6 * dyr + noise, yr, dyr)   # a position 80 us late
    assert v.lag == pytest.approx(80e-6, rel=1e-3) and abs(v.gain) < 1e-5
    assert g.residual_rms == pytest.approx(1e-10, rel=0.05) and v.residual_rms == pytest.approx(1e-10, rel=0.05)


def test_the_terms_are_orthogonal_and_their_squares_add_up_to_the_total():
    """Offset, gain, lag and residual of any error (here: a gain error, a lag, an offset, a corner
    transient and noise, on a scan window that is not whole periods, so y_r and dy_r/dt are not
    orthogonal by themselves): sum of squares = total's, to 1e-9 relative; the lag equals the joint
    least-squares coefficient of -dy_r/dt."""
    yr, dyr = _scan()
    yr, dyr = yr[1234:40000], dyr[1234:40000]   # not whole periods
    rng = np.random.default_rng(7)
    e = (3e-9 - 0.017 * yr + 90e-6 * -dyr + 2e-9 * np.exp(-((np.arange(len(yr)) % 5000) / 200.0))
         + 5e-10 * rng.standard_normal(len(yr)))
    d = decompose(e, yr, dyr)
    total = d.rms**2
    assert sum(p**2 for p in d.parts_rms()) == pytest.approx(total, rel=1e-9)
    X = np.column_stack([np.ones_like(yr), yr, -dyr])
    coef = np.linalg.lstsq(X, e, rcond=None)[0]
    assert d.lag == pytest.approx(coef[2], rel=1e-9)
    assert d.offset == pytest.approx(np.mean(e), rel=1e-12)
    # no term exceeds the total (the uncentred split's "gain" term did: 13.5 nm of 9.04 nm)
    assert max(d.parts_rms()) <= d.rms


@pytest.fixture(scope="module")
def short():
    return config.load(ROOT / "configs" / "ci_short.toml")


def test_closed_loop_gain_error_and_delay_are_separated(short):
    """FF+HC with exact frozen estimates; then b0bar_hat 1 % high (static gain g 1 % high, u 1 % low:
    gain -1 %, lag unchanged); then one more sample of computation delay (lag + T, gain unchanged)."""
    s = replace(by_name("ff_hc"), parameter_error=0.0)
    keep = ("error", "yr", "dyr")
    base = of_result(run_scenario(short, s, keep=keep))
    from piezorun.experiments import runner

    orig = runner.prepare

    def gain_error(*a, **k):
        loop = orig(*a, **k)
        loop.board.est[E.b0bar] *= 1.01
        return loop

    runner.prepare = gain_error
    try:
        g = of_result(run_scenario(short, s, keep=keep))
    finally:
        runner.prepare = orig
    d = short.model_dump()
    d["experiment"]["computation_delay"] += 1
    lag = of_result(run_scenario(config.from_dict(d), s, keep=keep))
    T = 1 / short.daq.sample_rate_hz
    assert g.gain - base.gain == pytest.approx(1 / 1.01 - 1, rel=0.05)
    assert abs(g.lag - base.lag) < 0.1 * T
    assert lag.lag - base.lag == pytest.approx(T, rel=0.1)
    assert abs(lag.gain - base.gain) < 5e-4
