"""The record's u->x delay is a nuisance parameter of the nominal model, not an effect (issue 22):
a clean record whose only change is the timing of u against x answers `none` with the delay fitted;
an amplifier's bandwidth is still named actuator_dynamics (a pure delay is not a bandwidth)."""

import numpy as np
import pytest

from piezorun import config
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv
from piezorun.analysis.model import Drive, drive_path, shift_fine
from piezorun.experiments import simulate
from piezorun.experiments.simulate import with_effect
from piezorun.lti import interpolate

from .test_diagnose import short_config


FINE = 4   # chain samples per recorded sample: d on a quarter-sample grid


def _diagnose(tmp_path, monkeypatch, effect: dict, seed: int, d_samples: float):
    """Diagnose a simulated record whose actuator voltage lags the logged u by d samples: the chain's
    DAC path (u linear between samples, FINE updates per sample) delayed by d; u is logged from the
    same run undelayed (the chain logs the voltage it drives: the same seed gives the same noise)."""
    d = short_config().model_dump()
    d["measurement"]["fine"] = FINE
    cfg = with_effect(config.from_dict(d), effect, seed)
    steps = int(round(d_samples * FINE))
    assert steps == d_samples * FINE
    logged, _ = simulate.simulate_run(cfg)
    monkeypatch.setattr(simulate, "interpolate", lambda u, R: shift_fine(interpolate(u, R), steps))
    cols, _ = simulate.simulate_run(cfg)
    monkeypatch.undo()
    cols["u"] = logged["u"]
    path = tmp_path / f"run_{effect['name']}_{d_samples:g}.csv"
    write_csv(path, cols)
    return diagnose(read_run(path))


def test_shift_moves_the_fine_grid_drive_by_whole_fine_steps():
    u = np.array([0.0, 1.0, 3.0, 2.0])
    base, _ = drive_path(u, 1e-4, 4)
    late, _ = drive_path(u, 1e-4, 4, Drive(shift=2))
    early, _ = drive_path(u, 1e-4, 4, Drive(shift=-3))
    assert np.array_equal(late[2:], base[:-2]) and np.all(late[:2] == u[0])
    assert np.array_equal(early[:-3], base[3:]) and np.all(early[-3:] == u[-1])


@pytest.mark.parametrize("d_samples", [0.0, 0.5, 2.0])
def test_a_record_whose_only_change_is_timing_answers_none_with_its_delay(tmp_path, monkeypatch, d_samples):
    res = _diagnose(tmp_path, monkeypatch, {"name": "none"}, 21, d_samples)
    assert res.effect == "none", res.reason
    assert res.residual_rms_before <= 1.15 * res.noise_rms, (res.residual_rms_before, res.noise_rms)
    # the chain itself has no delay: d is what the record was given, within 1/8 sample
    assert abs(res.nominal.delay_s * res.sample_rate_hz - d_samples) <= 1 / 8, res.nominal.delay_s
    js = res.to_json()
    assert '"delay_s"' in js and res.to_dict()["units"]["StageModel.delay_s"] == "s"


def test_an_amplifier_bandwidth_is_still_actuator_dynamics(tmp_path, monkeypatch):
    # 500 Hz at 10 kHz (0.05 fs): a real bandwidth, not a pure delay
    eff = {"name": "actuator_dynamics", "actuator_bandwidth_hz": 500.0, "actuator_delay": 0}
    res = _diagnose(tmp_path, monkeypatch, eff, 11, 0.0)
    assert res.effect == "actuator_dynamics", res.reason
    bw = res.augmented.effect.bandwidth_hz
    assert 0.8 * 500.0 <= bw <= 1.25 * 500.0, bw
