"""Closing the loop: effects in the closed-loop truth plant and the compensators of the augmented model.

Compensator designs are held to closed forms; the chain's effects to their exact responses; the
closed loop to before/after gains on the short CI config.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.analysis import diagnosis as dg
from piezorun.cli.main import app
from piezorun.control import effect_compensation as ec
from piezorun.daq import chain as ch
from piezorun.daq.amplifier import drive
from piezorun.lti import DiscreteLTI, first_order, lti_simulate
from piezorun.experiments import plant_effect as pe
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.plant.parameters import StageParams

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"
# effect_estimate's defaults g = 1 m/V, wq = 0 m (used by creep only) passed explicitly: a call from Python
# that omits them takes numba's slow dispatch (~130 us against ~2 us a call, issue 24 item 6) and compiles
# a second signature beside the one board.py's loop uses
NO_CREEP = (1.0, 0.0)


@pytest.fixture(scope="module")
def short():
    return config.load(SHORT)


# ---------------------------------------------------------------- compensator designs (closed forms)

def test_creep_inverse_cancels_the_creep_operator():
    kappas, taus = [0.02, 0.015, -0.01], [0.3, 3.0, 0.05]
    P = ec.creep_inverse(kappas, taus)
    f = np.logspace(-3, 3, 25)
    s = 2j * np.pi * f
    creep = 1 + sum(k / (1 + s * t) for k, t in zip(kappas, taus))
    np.testing.assert_allclose(P.response(f) * creep, 1.0, rtol=1e-10)
    assert np.all(np.linalg.eigvals(P.A).real < 0)


def test_notch_replaces_the_mode_by_a_well_damped_one():
    f2, z2 = 3000.0, 0.01
    N = ec.resonance_notch(f2, z2)
    w = 2 * np.pi * f2
    f = np.logspace(1, 4.5, 40)
    s = 2j * np.pi * f
    mode = w * w / (s * s + 2 * z2 * w * s + w * w)
    damped = w * w / (s * s + 2 * ec.NOTCH_DAMPING * w * s + w * w)
    np.testing.assert_allclose(N.response(f) * mode, damped, rtol=1e-10)
    # its low-frequency delay is 2 (zeta_n - zeta) / w
    assert ec.group_delay(N) == pytest.approx(2 * (ec.NOTCH_DAMPING - z2) / w, rel=1e-6)


def test_discrete_lead_makes_the_slow_drive_sample_like_the_nominal_one():
    T, fa, fn = 2e-5, 800.0, 10000.0
    lead = ec.actuator_lead(fa, fn, T)
    rng = np.random.default_rng(1)
    u = np.cumsum(rng.standard_normal(2000))

    def sampled_lag(f, x):  # first-order drive behind a zero-order hold, exact at the samples
        e = math.exp(-2 * math.pi * f * T)
        return lti_simulate(DiscreteLTI(np.array([[e]]), np.array([1 - e]), np.zeros(1), np.array([1.0]), 0.0), x)

    np.testing.assert_allclose(sampled_lag(fa, lti_simulate(lead, u)), sampled_lag(fn, u), rtol=1e-9, atol=1e-9)


def test_reference_filter_is_exact_on_a_ramp():
    tau = 1e-3
    t = np.arange(2000) * 2e-5
    y, dy = ec.filter_reference(first_order(1.0, 1 / (2 * math.pi * tau)), t, 3.0 * t, np.full(len(t), 3.0))
    np.testing.assert_allclose(y, 3.0 * (t - tau * (1 - np.exp(-t / tau))), rtol=1e-10, atol=1e-15)
    # the filtered rate of a step in slope is the step response 3 (1 - exp(-t/tau)) (ZOH of the step)
    assert dy[-1] == pytest.approx(3.0 * (1 - math.exp(-t[-1] / tau)), rel=1e-3)


def test_drift_estimator_follows_a_ramp_without_lag():
    T = 2e-5
    de = ec.pack_drift(2.0, 1e-4)
    for k in range(200000):
        t = k * T
        now, pred, rate = ec.effect_estimate(de, 5e-9 + 7e-9 * t, 0.0, t, T, *NO_CREEP)
    t = 199999 * T
    assert now == pytest.approx(5e-9 + 7e-9 * t, rel=1e-6)
    assert rate == pytest.approx(7e-9, rel=1e-4)
    assert pred == pytest.approx(5e-9 + 7e-9 * (t + 1e-4), rel=1e-6)


def test_drift_gate_closed_form():
    """The drift estimate reaches the controllers only beyond `gate` standard deviations of the assumed
    bias walk: 0 within, 1 from gate + width, linear between; no assumed walk, no gate."""
    var = (2e-9) ** 2
    assert ec.drift_gate(2.9 * 2e-9, var, 3.0, 0.5) == 0.0
    assert ec.drift_gate(-3.25 * 2e-9, var, 3.0, 0.5) == pytest.approx(0.5, rel=1e-12)
    assert ec.drift_gate(3.5 * 2e-9, var, 3.0, 0.5) == 1.0
    assert ec.drift_gate(1e-12, 0.0, 3.0, 0.5) == 1.0


def test_drift_estimator_passes_on_a_large_ramp_and_not_the_assumed_walk():
    """With the board's assumed walk q [m^2/s]: a ramp far beyond its 3 sigma reaches the controllers
    whole; a walk of that intensity whose level stays within 3 sigma (this seed) reaches them not at all."""
    T, q = 2e-5, 4e-18
    de = ec.pack_drift(2.0, 1e-4, q, 0.05)
    for k in range(100000):
        t = k * T
        now, pred, rate = ec.effect_estimate(de, 20e-9 * t, 0.0, t, T, *NO_CREEP)
    assert pred == pytest.approx(20e-9 * (t + 1e-4), rel=1e-5) and rate == pytest.approx(20e-9, rel=1e-4)
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.standard_normal(100000)) * math.sqrt(q * T)
    sigma = np.sqrt(q * (np.arange(100000) * T + 0.05 / 3))
    assert np.max(np.abs(walk) / sigma) < 2.8   # the draw stays inside the gate (not every draw does)
    de = ec.pack_drift(2.0, 1e-4, q, 0.05)
    passed = [ec.effect_estimate(de, float(w), 0.0, k * T, T, *NO_CREEP)[1] for k, w in enumerate(walk)]
    assert max(abs(v) for v in passed[5000:]) == 0.0


def test_pickup_estimator_locks_onto_the_harmonics_and_predicts_ahead():
    T, f0, lead = 2e-5, 50.2, 1e-4
    de = ec.pack_pickup(f0, 2, 2.0, T, lead)
    d = lambda t: 3e-9 * np.sin(2 * np.pi * f0 * t + 0.4) + 1e-9 * np.sin(4 * np.pi * f0 * t - 1.0)  # noqa: E731
    for k in range(150000):
        t = k * T
        now, pred, rate = ec.effect_estimate(de, float(d(t)) + 2e-9, 0.0, t, T, *NO_CREEP)
    assert abs(now - d(t)) < 0.02e-9
    assert abs(pred - d(t + lead)) < 0.02e-9


# ---------------------------------------------------------------- effects in the simulated chain

def _open_loop(cfg, effect, u):
    c = pe.with_plant_effect(cfg, effect)
    model = ch.ChainModel.from_config(c, None, c.plant_effect)
    errors = ch.SensorErrors.generate(c, len(u))
    CH = model.pack(0.0)
    rec = np.empty((len(u), ch.N_SIG))
    _ = np.empty(len(u))
    ch._open_loop(ch.dac_command(model, u), CH, errors.x, errors.i, errors.d, rec, _, model.T)
    return rec, errors, model


def test_chain_creep_is_the_exact_first_order_step_response(short):
    e = config.PlantEffectConfig(name="creep", creep_gains=[0.02, 0.01], creep_taus=[0.05, 0.2])
    n = 20000
    rec, _, model = _open_loop(short, e, np.full(n, 20.0))
    t = np.arange(1, n + 1) * model.T
    u_act = rec[-1, ch.SIG_UACT]
    p = StageParams.from_config(short)
    g = p.b0bar * ch.operating_kq_of(short, p) / p.a0bar
    # the drive (reconstruction filter + amplifier) delays the step by its group delay d: to first
    # order the creep is the step response shifted by d, the rest is O((d / tau)^2) ~ 1e-6
    d = ec.group_delay(drive(short.daq.reconstruction, short.amplifier.model_copy(update={"gain": 1.0})))
    want = sum(k * g * u_act * (1 - np.exp(-(t - d) / tau)) for k, tau in zip(e.creep_gains, e.creep_taus))
    late = t > 0.002
    np.testing.assert_allclose(rec[late, ch.SIG_XFX], want[late], rtol=2e-5)


def test_chain_second_mode_settles_to_its_static_gain(short):
    e = config.PlantEffectConfig(name="second_resonance", resonance_hz=3000.0, resonance_zeta=0.05, resonance_gain=0.2)
    rec, _, _ = _open_loop(short, e, np.full(5000, 20.0))
    p = StageParams.from_config(short)
    assert rec[-1, ch.SIG_XFX] == pytest.approx(0.2 * p.b0bar / p.a0bar * rec[-1, ch.SIG_Q], rel=1e-6)


def test_chain_disturbance_is_real_displacement(short):
    e = config.PlantEffectConfig(name="periodic_disturbance", pickup_hz=50.0, pickup_amplitudes=[3e-9])
    rec, errors, model = _open_loop(short, e, np.zeros(3000))
    S = model.substeps
    np.testing.assert_array_equal(rec[:, ch.SIG_XFX], errors.d[S::S][: len(rec)])
    assert np.max(np.abs(errors.d)) == pytest.approx(3e-9, rel=1e-3)


def test_no_effect_leaves_the_chain_untouched(short):
    rec0, _, _ = _open_loop(short, None, np.full(500, 10.0))
    assert np.all(rec0[:, ch.SIG_XFX] == 0.0)


# ---------------------------------------------------------------- closed loop: before and after

def _three(cfg, name, scenario):
    e = pe.effect_config(cfg, name)
    c = pe.with_plant_effect(cfg, e)
    s = by_name(scenario)
    return run_scenario(cfg, s).rms, run_scenario(c, s).rms, run_scenario(c, s, augmented=e).rms


@pytest.mark.parametrize("name, scenario, gain", [
    ("creep", "ff_hc", 3.0), ("creep", "iss", 2.0), ("drift", "ff_hc", 5.0), ("drift", "iss_hc", 4.0),
    ("periodic_disturbance", "ff_hc", 1.5), ("actuator_dynamics", "ff_hc", 1.4),
])
def test_augmented_model_cuts_the_tracking_error(short, name, scenario, gain):
    base, before, after = _three(short, name, scenario)
    assert before / after >= gain
    if name == "drift" and scenario != "ff_hc":
        # the drift's floor is the interferometer's bias walk, which no estimator tells from stage drift
        # (README): the ISS+HC without effect (0.94 nm) is below it, so it is held to FF+HC's floor
        e = pe.effect_config(short, name)
        floor = run_scenario(pe.with_plant_effect(short, e), by_name("ff_hc"), augmented=e).rms
        assert after < 1.1 * floor
    else:
        assert after < 2.0 * base


def test_added_error_in_quadrature():
    """'effect adds' of the tables: sign(d) sqrt(|d|), d = rms^2 - rms_without^2 (a 3-4-5 triangle)."""
    assert pe.added(5.0, 3.0) == 4.0 and pe.added(3.0, 5.0) == -4.0 and pe.added(2.0, 2.0) == 0.0
    assert math.isnan(pe.added(math.nan, 1.0))


@pytest.mark.parametrize("scenario", ["ff_hc", "iss_hc"])
def test_drift_estimator_does_no_harm_on_a_clean_stage(short, scenario):
    """No-harm check (issue 23): the drift estimator on the stage without drift within NO_HARM_LIMIT of the
    nominal board (it was 3.4-4.7x worse: it moved the stage by the interferometer's bias walk)."""
    e = pe.effect_config(short, "drift")
    s = by_name(scenario)
    nominal = run_scenario(short, s).rms
    assert run_scenario(short, s, augmented=e).rms <= pe.NO_HARM_LIMIT * nominal


@pytest.mark.parametrize("name", ["actuator_dynamics", "periodic_disturbance"])
def test_augmented_model_restores_the_nominal_stage(short, name):
    base, before, after = _three(short, name, "ff_hc")
    if name == "actuator_dynamics":
        # below the nominal (1.08 against 1.44 nm): the diagnosed delay's aim ahead (40 us) also takes
        # that much of the nominal board's own 78 us latency (the same 1.08 nm with the delay alone on a
        # stage without it)
        assert 0.6 * base < after <= 1.1 * base
    else:
        assert after == pytest.approx(base, rel=0.1)
    assert before > 1.3 * base


def test_notch_does_not_hurt_where_the_mode_hardly_matters(short):
    base, before, after = _three(short, "second_resonance", "iss_hc")
    assert after <= 1.1 * before
    assert before == pytest.approx(base, rel=0.3)   # a 10 Hz triangle barely rings a 3 kHz mode


# ---------------------------------------------------------------- diagnosis -> augmented model

def _diag(tmp_path, effect: str, model=None, *, a0bar=1.2e8, gain_c=3.3 / 1.2e8, gain_b=0.5 / 1.2e8):
    """A diagnosis.json as `piezorun diagnose` writes it (Diagnosis.to_json), with ``model`` as the effect."""
    stage = dg.StageModel(model="dynamic", a=0.04, a0bar=a0bar, a1=500.0, gain_c=gain_c, gain_b=gain_b,
                          gain_qh0=[0.0], x_offset=[5e-9])
    d = dg.Diagnosis(files=["run.csv"], effect=effect, reason="test", model="dynamic", model_reason="test",
                     residual_rms_before=2e-9, residual_rms_after=1e-9, noise_rms=1e-9, whiteness_before=3.0,
                     whiteness_after=1.0, nominal=stage, augmented=dg.AugmentedModel(stage=stage, effect=model),
                     sample_rate_hz=10000.0)
    p = tmp_path / "diagnosis.json"
    p.write_text(d.to_json())
    return p


def test_diagnosis_supplies_the_augmented_model(tmp_path, short):
    g = (3.3 - 0.5) / 1.2e8        # the stage's small-loop static gain [m/V]
    p = _diag(tmp_path, "creep", dg.Creep(gains=[0.03 * g, 0.01 * g], taus=[0.25, 2.5]))
    m = pe.model_from_diagnosis(p, pe.effect_config(short, "creep"), short)
    assert m.creep_gains == pytest.approx([0.03, 0.01], rel=1e-12)
    assert m.creep_taus == [0.25, 2.5]
    p = _diag(tmp_path, "actuator_dynamics", dg.ActuatorDynamics(bandwidth_hz=900.0, delay_samples=1, sample_rate_hz=1e4))
    m = pe.model_from_diagnosis(p, pe.effect_config(short, "actuator_dynamics"), short)
    assert (m.actuator_bandwidth_hz, m.actuator_delay) == (900.0, 5)   # 1 sample at 10 kHz = 5 at 50 kHz
    p = _diag(tmp_path, "second_resonance", dg.SecondResonance(resonance_hz=3100.0, zeta=0.02, gain=0.1,
                                                               gain_c=0.1 * 3.3 / 1.2e8, gain_b=0.0))
    m = pe.model_from_diagnosis(p, pe.effect_config(short, "second_resonance"), short)
    assert (m.resonance_hz, m.resonance_zeta, m.resonance_gain) == (3100.0, 0.02, 0.1)


def test_diagnosis_of_another_effect_or_garbage_is_refused(tmp_path, short):
    p = _diag(tmp_path, "drift", dg.Drift(knot_times=[1.0], knot_values=[1e-9]))
    with pytest.raises(pe.DiagnosisError, match="names 'drift'"):
        pe.model_from_diagnosis(p, pe.effect_config(short, "creep"), short)
    p = _diag(tmp_path, "creep", None)
    with pytest.raises(pe.DiagnosisError, match="carries no fitted model"):
        pe.model_from_diagnosis(p, pe.effect_config(short, "creep"), short)
    p.write_text("{not json")
    with pytest.raises(pe.DiagnosisError, match="not a diagnosis.json"):
        pe.model_from_diagnosis(p, pe.effect_config(short, "creep"), short)
    p.write_text(json.dumps({"effect": "creep", "augmented": {"params": {}, "coefficients": {}}}))  # the old format
    with pytest.raises(pe.DiagnosisError, match="not a diagnosis.json"):
        pe.model_from_diagnosis(p, pe.effect_config(short, "creep"), short)


# ---------------------------------------------------------------- the command

def test_run_plant_effect_writes_before_and_after_deterministically(tmp_path):
    runner = CliRunner()
    outs = []
    for k in range(2):
        out = tmp_path / f"o{k}"
        res = runner.invoke(app, ["run", str(SHORT), "--plant-effect", "drift", "--scenario", "ff_hc",
                                  "--out", str(out), "--record-every", "50"])
        assert res.exit_code == 0, res.output
        outs.append((out / "plant_effect_drift.csv").read_bytes())
    assert outs[0] == outs[1]
    lines = outs[0].decode().splitlines()
    assert lines[0].startswith("scenario,label,rms_no_effect_nm,rms_nominal_nm,rms_augmented_nm")
    row = lines[1].split(",")
    assert float(row[3]) > 5 * float(row[4])
    md = (tmp_path / "o0" / "plant_effect_drift.md").read_text()
    assert "thermal drift" in md and "augmented model from the truth plant's parameters" in md
    # the centred lab proxy with the mean it removed (issue 23 item 1)
    assert "| lab centred: augmented [nm] | lab window mean: augmented [nm] |" in md
    assert (tmp_path / "o0" / "plant_effect_drift" / "ff_hc_augmented.rrd").stat().st_size > 0
    assert (tmp_path / "o0" / "plant_effect_drift" / "ff_hc_nominal.mcap").stat().st_size > 0


@pytest.mark.parametrize("args, text", [
    (["--plant-effect", "wobble"], "unknown effect 'wobble'"),
    (["--diagnosis", "nowhere.json"], "nowhere.json: cannot read"),   # alone: the diagnosed effects are the plant's
    (["--plant-effect", "creep", "--diagnosis", "nowhere.json"], "cannot read"),
])
def test_bad_plant_effect_arguments_exit_2(tmp_path, args, text):
    res = CliRunner().invoke(app, ["run", str(SHORT), "--out", str(tmp_path), "--no-record", *args])
    assert res.exit_code == 2
    assert text in res.output
    assert not list(tmp_path.glob("plant_effect_*.csv"))


def test_two_effects_run_alone_and_together(tmp_path):
    """--plant-effect A --plant-effect B: rows for each effect alone and both (the nominal plant is the
    no-effect column); with both in the plant the nominal board is worse than with either alone, and the
    augmented board (both compensators) takes most of it back."""
    out = tmp_path / "two"
    res = CliRunner().invoke(app, ["run", str(SHORT), "--plant-effect", "periodic_disturbance", "--plant-effect", "creep",
                                   "--scenario", "ff_hc", "--out", str(out), "--no-record"])
    # the inverse creep runs at the scale the board estimates (0 on a stage without creep, the gate
    # closed) and the pickup's estimator passes too: no no-harm FAIL (on main the fixed inverse creep
    # FAILed it, exit 1)
    assert res.exit_code == 0, res.output
    assert "no-harm FAIL" not in res.output
    df = pd.read_csv(out / "plant_effect_creep+periodic_disturbance.csv")
    assert list(df["no_harm"]) == ["pass", "pass", "pass"]
    assert df["rms_no_effect_frozen_nm"].nunique() == 1
    assert list(df["plant"]) == ["creep", "periodic_disturbance", "creep+periodic_disturbance"]
    assert df["rms_no_effect_nm"].nunique() == 1
    both, creep, hum = (df.set_index("plant").loc[k] for k in ("creep+periodic_disturbance", "creep", "periodic_disturbance"))
    assert both.rms_nominal_nm > max(creep.rms_nominal_nm, hum.rms_nominal_nm)
    assert both.rms_augmented_nm < 0.5 * both.rms_nominal_nm
    md = (out / "plant_effect_creep+periodic_disturbance.md").read_text()
    assert "creep elements" in md and "mains hum" in md and "harmonic LMS" in md


def test_diagnosis_with_a_list_of_effects(tmp_path, short):
    g = (3.3 - 0.5) / 1.2e8
    stage = {"model": "dynamic", "a": 0.04, "a0bar": 1.2e8, "a1": 500.0, "lag": None, "gain_c": 3.3 / 1.2e8,
             "gain_b": 0.5 / 1.2e8, "gain_qh0": [0.0], "x_offset": [0.0]}
    d = {"effects": ["creep", "periodic_disturbance"], "augmented": {"stage": stage, "effects": [
        {"effect": "creep", "params": {"gains": [0.03 * g], "taus": [0.25]}},
        {"effect": "periodic_disturbance", "params": {"pickup_hz": 50.4, "amplitudes": [1e-9], "phases": [0.0]}}]}}
    p = tmp_path / "diagnosis.json"
    p.write_text(json.dumps(d))
    truths = [pe.effect_config(short, "creep"), pe.effect_config(short, "periodic_disturbance")]
    m = pe.model_from_diagnosis(p, truths, short)
    assert [e.name for e in m] == ["creep", "periodic_disturbance"]
    assert m[0].creep_gains == pytest.approx([0.03], rel=1e-12) and m[1].pickup_hz == 50.4


def test_impossible_plant_effect_in_the_config_is_one_line(tmp_path):
    text = SHORT.read_text() + '\n[plant_effect]\nname = "actuator_dynamics"\nactuator_delay = 7\n'
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    res = CliRunner().invoke(app, ["run", str(bad), "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "actuator_delay" in res.output and "Traceback" not in res.output
