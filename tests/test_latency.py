"""Latency budget (experiments/latency.py) against closed forms and against the lag the simulated
FF+HC loop shows (section 9 decomposition of its error)."""

import math
from dataclasses import replace

import pytest

from piezorun import config
from piezorun.experiments.latency import budget, scan_speed
from piezorun.experiments.rates import at_rate
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.section9 import of_result

from .conftest import ROOT


def test_budget_parts_are_the_closed_forms(cfg):
    b = budget(cfg, use_iss=False)
    T = 1 / cfg.daq.sample_rate_hz
    assert b.delay == pytest.approx(T) and b.hold == pytest.approx(T / 2)
    # 2nd-order Butterworth: sqrt(2)/w_c; first-order amplifier: 1/w_a; mechanics (18): a1/a0bar
    assert b.reconstruction == pytest.approx(math.sqrt(2) / (2 * math.pi * cfg.daq.reconstruction.cutoff_hz), rel=1e-9)
    assert b.anti_aliasing == pytest.approx(math.sqrt(2) / (2 * math.pi * cfg.daq.anti_aliasing.cutoff_hz), rel=1e-9)
    assert b.amplifier == pytest.approx(1 / (2 * math.pi * cfg.amplifier.bandwidth_hz), rel=1e-9)
    assert b.mechanics == pytest.approx(cfg.plant.a1 / cfg.plant.a0bar)
    assert budget(cfg, use_iss=True).true == pytest.approx(b.true - 1 / math.sqrt(cfg.plant.a0bar))
    # issue 15: 78 us at 50 kHz, 1.56 nm at 20 um/s
    assert b.true * 1e6 == pytest.approx(78.2, abs=0.5)
    assert scan_speed(cfg) * b.true * 1e9 == pytest.approx(1.56, abs=0.02)


@pytest.mark.parametrize("fs", (50_000.0, 20_000.0))
def test_ff_hc_lags_by_its_budget(fs):
    """The lag fitted to FF+HC's error (true and measured position) is the budget within 10 %, with the
    estimates exact (a hysteresis residual also changes sign with the direction and would add to it)."""
    cfg = at_rate(config.load(ROOT / "configs" / "ci_short.toml"), fs)
    s = replace(by_name("ff_hc"), parameter_error=0.0)
    r = run_scenario(cfg, s, keep=("error", "error_measured", "yr", "dyr"))
    b = budget(cfg, use_iss=False)
    assert of_result(r, "error").lag == pytest.approx(b.true, rel=0.1)
    assert of_result(r, "error_measured").lag == pytest.approx(b.measured, rel=0.1)
