"""`piezorun simulate` (experiments/simulate.py): a measured run is the chain's open-loop record of the
truth unit, with the sensor errors the config states and nothing else."""

import numpy as np
import pytest

from piezorun import config
from piezorun.analysis import model as mo
from piezorun.daq.sensors import white_sigma
from piezorun.experiments.simulate import recording_config, simulate_run, with_effect
from piezorun.lti import interpolate

from .conftest import ROOT

EXCITATION = [
    {"kind": "triangle", "amplitude_v": 20.0, "offset_v": 30.0, "frequency_hz": 5.0, "duration": 0.4},
    {"kind": "steps", "levels_v": [10.0, 45.0], "duration": 0.1, "ramp": 0.005},
    {"kind": "multisine", "amplitude_v": 2.0, "offset_v": 30.0, "f_min_hz": 5.0, "f_max_hz": 3000.0, "duration": 0.2},
]


def _config(effect: dict | None = None, seed: int = 4):
    d = config.load(ROOT / "configs" / "measured_run.toml").model_dump()
    d["measurement"]["excitation"] = EXCITATION
    return with_effect(config.from_dict(d), effect or {"name": "none"}, seed)


def _model_x(cols, truth, fine: int, delay: int = 0) -> np.ndarray:
    T = cols["t"][1] - cols["t"][0]
    u = mo.delay_samples(cols["u"], delay)
    return mo.displacement(interpolate(u, fine), T / fine, fine, truth)


def test_same_seed_same_run_other_seed_other_noise():
    a, _ = simulate_run(_config())
    b, _ = simulate_run(_config())
    c, _ = simulate_run(_config(seed=5))
    for k in ("t", "u", "x", "i"):
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["x"], c["x"])


def test_columns_are_what_the_daq_records():
    cfg = _config()
    cols, _ = simulate_run(cfg)
    fs = cfg.measurement.sample_rate_hz
    np.testing.assert_allclose(np.diff(cols["t"]), 1 / fs, rtol=1e-9)
    rc = recording_config(cfg)
    dac, adc = rc.daq.dac, rc.daq.adc
    # u = DAC output x amplifier gain, x and i = ADC codes x sensor gains
    for v, lsb, lo in ((cols["u"] / rc.amplifier.gain, dac.lsb, dac.v_min),
                       (cols["x"] / rc.sensors.interferometer.gain, adc.lsb, adc.v_min),
                       (cols["i"] / rc.sensors.current.gain, adc.lsb, adc.v_min)):
        code = (v - lo) / lsb
        np.testing.assert_allclose(code, np.round(code), rtol=0, atol=1e-6)
        assert code.min() > 0 and code.max() < 2**adc.bits - 1      # never clipped


def test_displacement_is_the_model_plus_bias_and_white_noise():
    """x - model(u) of the truth unit: the interferometer's (constant) bias and its white noise on the
    plant grid (no anti-aliasing filter)."""
    cfg = _config()
    cols, truth = simulate_run(cfg)
    fine = cfg.measurement.fine
    r = cols["x"] - _model_x(cols, truth, fine)
    s = cfg.sensors.interferometer
    sigma = white_sigma(s.noise_density, 1 / (cfg.measurement.sample_rate_hz * fine))
    assert np.mean(r) == pytest.approx(s.bias, abs=4 * sigma / np.sqrt(len(r)))
    assert np.std(r) == pytest.approx(sigma, rel=0.03)


def test_current_is_the_charge_rate_plus_bias_noise_and_adc_steps():
    cfg = _config()
    cols, truth = simulate_run(cfg)
    T = 1 / cfg.measurement.sample_rate_hz
    u = cols["u"]
    q = truth.c * u + (truth.b * mo.charge_columns(u, mo.total_variation(u), truth.a)[:, 1]
                       + truth.qh0 * np.exp(-truth.a * mo.total_variation(u)))
    i_true = np.diff(q, prepend=q[0]) / T
    # where the current sweeps many ADC steps the rounding error is uniform; held voltages give a
    # current of ~0 that the noise (far below one step) does not dither
    moving = np.abs(i_true) > 1e-5
    moving[0] = False
    assert moving.mean() > 0.5
    r = (cols["i"] - i_true)[moving]
    rc = recording_config(cfg)
    s = rc.sensors.current
    lsb = rc.daq.adc.lsb * abs(s.gain)
    sigma = np.hypot(white_sigma(s.noise_density, T), lsb / np.sqrt(12))
    assert np.mean(r) == pytest.approx(s.bias, abs=4 * sigma / np.sqrt(len(r)))
    assert np.std(r) == pytest.approx(sigma, rel=0.05)


def test_sensor_quadratic_bends_the_reading_only():
    plain, _ = simulate_run(_config())
    bent, _ = simulate_run(_config({"name": "sensor_quadratic", "quadratic": 0.02}))
    np.testing.assert_array_equal(bent["u"], plain["u"])
    np.testing.assert_allclose(bent["x"], plain["x"] + 0.02 * plain["x"] ** 2 / 1e-6, rtol=1e-15, atol=0)


def test_loop_delay_delays_the_actuator_not_the_record():
    plain, truth = simulate_run(_config())
    late, _ = simulate_run(_config({"name": "actuator_dynamics", "actuator_delay": 2}))
    np.testing.assert_array_equal(late["u"], plain["u"])
    sigma = np.std(plain["x"] - _model_x(plain, truth, 1))
    assert np.std(late["x"] - _model_x(late, truth, 1, delay=2)) == pytest.approx(sigma, rel=0.03)
    assert np.std(late["x"] - _model_x(late, truth, 1)) > 10 * sigma


def test_no_measurement_section_is_refused(cfg):
    with pytest.raises(ValueError, match="measurement"):
        simulate_run(cfg)


def test_recording_daq_is_the_configs_unit_without_filters():
    cfg = _config()
    rc = recording_config(cfg)
    m = cfg.measurement
    assert rc.daq.sample_rate_hz == m.sample_rate_hz * m.fine and rc.daq.substeps == 1
    assert rc.daq.reconstruction.order == rc.daq.anti_aliasing.order == 0 and rc.amplifier.bandwidth_hz == 0
    assert rc.plant == cfg.plant and rc.hysteresis == cfg.hysteresis and rc.daq.adc == cfg.daq.adc
    assert rc.sensors.interferometer.noise_density == cfg.sensors.interferometer.noise_density
    assert rc.seed != cfg.seed and recording_config(cfg, 5).seed != rc.seed
