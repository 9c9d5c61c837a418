"""Causes of the misses on synthetic stages unlike the paper's (issue 14): the start-up transient,
drift knots on short records, the drift candidate's own hysteresis rate, a static nonlinearity of
the sensor. Each test simulates a short record (a few seconds to diagnose)."""

import math
from pathlib import Path

import numpy as np
import pytest

from piezorun.analysis.diagnose import Problem, by_name, diagnose
from piezorun.analysis.frequency_response import first_look
from piezorun.analysis.measured import MeasuredRun, read_run, write_csv
from piezorun.analysis.validation import settle_samples
from piezorun.experiments.simulate import simulate_run

from .synthetic_stages import diagnosed, fitted_values, random_stage, stage_config, truth_values


def _run(tmp_path, stage, fs, drive, effect=None, seed=1, current=False):
    cfg = stage_config(stage, fs=fs, drive=drive, current=current, scale=0.5, effect=effect, seed=seed)
    cols, truth = simulate_run(cfg)
    write_csv(tmp_path / "run.csv", cols)
    return read_run(tmp_path / "run.csv"), truth


# ---------------------------------------------------------------- the start-up transient

def _slow_record(fs=5000.0, seconds=2.0, ring=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(fs * seconds)) / fs
    x = 1e-6 * np.sin(2 * np.pi * 2.0 * t) + 0.5e-9 * rng.standard_normal(len(t))
    # a lightly damped 800 Hz mode rung by the start (decay time 1 / (zeta w) = 10 ms)
    x += ring * np.exp(-t / 0.01) * np.sin(2 * np.pi * 800.0 * t)
    return t, x


def test_settle_window_covers_a_start_up_ringing_and_nothing_else():
    fs = 5000.0
    t, x = _slow_record(fs, ring=10e-9)
    s, why = settle_samples(x, fs, band_top_hz=30.0)
    # 10 nm decays to the 0.5 nm noise in ln(20) * 10 ms = 30 ms: the window ends after that, within 10 %
    assert 0.03 <= s / fs <= 0.2, (s, why)
    assert "start-up transient" in why
    t, x = _slow_record(fs, ring=0.0)
    s, why = settle_samples(x, fs, band_top_hz=30.0)
    assert s == 0, why


def test_settle_window_ignores_ringing_that_repeats_through_the_record():
    # ringing at every corner of a 5 Hz triangle, the first corner as strong as the others: not a start-up
    fs = 10000.0
    t = np.arange(int(4 * fs)) / fs
    rng = np.random.default_rng(3)
    x = 0.5e-9 * rng.standard_normal(len(t))
    for tc in np.arange(0.0, 4.0, 0.1):
        on = t >= tc
        x[on] += 5e-9 * np.exp(-(t[on] - tc) / 0.003) * np.sin(2 * np.pi * 1500.0 * (t[on] - tc))
    s, why = settle_samples(x, fs, band_top_hz=200.0)
    assert s == 0, why


def test_creep_on_a_slow_sine_is_named_despite_the_start_up_ramp(tmp_path):
    """Stage 0 / creep of the benchmark: the quasi-static model has no mode to ring at the start-up
    ramp; with the transient left out the creep fit reaches the noise floor (was: unexplained)."""
    stage = {"f1": 708.0, "zeta": 0.066, "gain": 2.7, "duhem": [1.0, 1.17, 0.94]}
    eff = {"name": "creep", "creep_gains": [0.021, 0.029], "creep_taus": [0.37, 3.7]}
    # the record of test_creep_sign's unflipped creep test: one diagnosis for both
    res, _ = diagnosed(stage_config(stage, fs=5000.0, drive="sine_2hz", current=False, scale=0.5, effect=eff, seed=700),
                       tmp_path)
    assert res.segments["settle_samples"][0] > 0, res.segments["settle"]
    assert res.effect == "creep", res.reason
    assert res.residual_rms_after <= 1.25 * res.noise_rms


# ---------------------------------------------------------------- drift

def test_drift_knots_are_a_drive_period_apart_on_a_short_record():
    fs = 5000.0
    t = np.arange(int(2.0 * fs)) / fs
    u = 30 + 20 * np.sin(2 * np.pi * 2.0 * t)
    x = 2e-8 * u
    run = MeasuredRun(Path("short.csv"), t, u, x, None, sample_time=1 / fs)
    pb = Problem([run], look=first_look(u, x, fs), quasi_static=True)
    degrees = pb.data(by_name("drift"))["degrees"]
    spacing = (t[-1] - t[0]) / degrees[0]
    # a 2 s record of a 2 Hz drive: at most four straight pieces (was: at least four whatever the
    # record), each at least one drive period long
    assert degrees[0] <= 4 and spacing >= 0.5 * (1 - 1e-3)
    t1 = t[: int(0.9 * fs)]
    run = MeasuredRun(Path("shorter.csv"), t1, u[:len(t1)], x[:len(t1)], None, sample_time=1 / fs)
    pb = Problem([run], look=first_look(run.u, run.x, fs), quasi_static=True)
    assert pb.data(by_name("drift"))["degrees"][0] <= 2


def test_drift_is_named_when_the_nominal_fit_bent_the_hysteresis_rate(tmp_path):
    """Stage 0 / drift of the benchmark (1 Hz sine, quasi-static): the nominal fit follows the drift
    with a at its lower bound; the drift candidate searches its own rate (was: unexplained)."""
    stage = {"f1": 2459.0, "zeta": 0.03, "gain": 1.0, "duhem": [1.0, 1.0, 1.0]}
    eff = {"name": "drift", "drift_walk": 1.4e-9, "drift_quadratic": 3e-8}
    run, _ = _run(tmp_path, stage, 5000.0, "sine_1hz", eff, seed=700)
    res = diagnose(run)
    assert res.effect == "drift", res.reason
    assert res.residual_rms_before / res.residual_rms_after >= 2 or res.residual_rms_after <= 1.25 * res.noise_rms


# ---------------------------------------------------------------- a static nonlinearity of the sensor

@pytest.mark.parametrize("drive, fs", [("triangle_5hz", 5000.0), ("sine_2hz", 10000.0)])
def test_quadratic_sensor_is_unexplained_and_said_to_be_static(tmp_path, drive, fs):
    """A small stroke (gain x0.4): the hysteresis absorbs most of x^2 and the residual is within
    1.15x the noise (was: none / drift); the static-function probe sees it."""
    stage = {"f1": 1084.0, "zeta": 0.015, "gain": 0.41, "duhem": [1.5, 0.73, 0.95]}
    run, _ = _run(tmp_path, stage, fs, drive, {"name": "sensor_quadratic", "quadratic": -0.014}, seed=700)
    res = diagnose(run)
    assert res.effect == "unexplained", res.reason
    st = res.residual_description["static_function_of_x"]
    assert st["explains_best"] and st["bic_gain"] >= 25
    assert "static function of x" in res.residual_description["summary"]


def test_null_record_of_the_same_stage_is_none(tmp_path):
    stage = {"f1": 1084.0, "zeta": 0.015, "gain": 0.41, "duhem": [1.5, 0.73, 0.95]}
    run, _ = _run(tmp_path, stage, 5000.0, "triangle_5hz", None, seed=700)
    res = diagnose(run)
    assert res.effect == "none", res.reason
    assert math.isfinite(res.noise_rms)


# ---------------------------------------------------------------- what the nominal fit calls identified

@pytest.mark.parametrize("seed, fs, drive", [(4, 10000.0, "sine_1hz"), (5, 20000.0, "sine_2hz")])
def test_identified_parameters_are_within_2_percent(tmp_path, seed, fs, drive):
    """Null runs 4 and 5 of the benchmark: on a constant-amplitude slow sine the hysteresis rate
    trades against gain_b (33 % / 2.9 % off); run 5's conditional standard error of gain_b (a held)
    was below 0.5 %, so it was called identified; the marginal one lists it as not identified."""
    stage = random_stage(np.random.default_rng(30_000 + seed))
    run, truth = _run(tmp_path, stage, fs, drive, None, seed=900 + seed, current=bool(seed % 2))
    res = diagnose(run)
    want, got = truth_values(truth), fitted_values(res.nominal)
    for k, v in want.items():
        if k not in res.not_identified and k in got:
            assert got[k] == pytest.approx(v, rel=0.02), (k, res.relative_std_error.get(k))
    assert "gain_c" not in res.not_identified


# ---------------------------------------------------------------- mains pickup of the odd harmonics on a short record

def test_pickup_of_harmonics_1_3_5_on_a_short_sine_record_is_named(tmp_path):
    """Issue 22's blind set: 60 Hz -0.2 % pickup, harmonics 1, 3, 5, 6x the noise RMS, on a 2 s record of
    a 2 Hz sine: answered `none` (the band noise estimator took the 60 Hz line at its lower edge for
    noise: a floor of 4.96 nm against 0.8 nm), then, once named, a second mode on top (the staged fit
    had left the nominal parameters biased by the pickup: 1.07 nm against 0.82 nm clean)."""
    cfg = stage_config(random_stage(np.random.default_rng(5)), fs=10000.0, drive="sine_2hz", scale=0.5, seed=5)
    cols, _ = simulate_run(cfg)
    t = cols["t"]
    f0 = 60.0 * 0.998
    hum = (np.sin(2 * np.pi * f0 * t + 0.3) + 0.6 * np.sin(2 * np.pi * 3 * f0 * t + 1.1)
           + 0.4 * np.sin(2 * np.pi * 5 * f0 * t + 2.0))
    sigma = 0.8e-9                                         # the record's noise RMS (about)
    amp = 6 * sigma / np.std(hum)
    write_csv(tmp_path / "run.csv", dict(cols, x=cols["x"] + amp * hum))
    res = diagnose(read_run(tmp_path / "run.csv"))
    assert res.verdict == "periodic_disturbance", res.reason
    assert res.noise_rms < 1.2e-9
    p = res.effects[0].params
    assert p.pickup_hz == pytest.approx(f0, abs=0.02)
    assert p.amplitudes[0] == pytest.approx(amp, rel=0.05) and p.amplitudes[2] == pytest.approx(0.6 * amp, rel=0.05)
    assert p.amplitudes[4] == pytest.approx(0.4 * amp, rel=0.1)
    assert res.residual_rms_after <= 1.25 * res.noise_rms
