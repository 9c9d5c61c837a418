"""piezorun/effects/: the registry, one module per effect, several effects in one plant."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from piezorun import config, effects as fx
from piezorun.control import effect_compensation as ec
from piezorun.lti import foh, state_space
from piezorun.plant.truth_effects import TruthEffects, displacement

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "piezorun"
SHORT = ROOT / "configs" / "ci_short.toml"
# analysis/diagnose.py holds the fit side (bases, start values, candidates by name), being moved onto
# the registry by the diagnosis helper (issue 21 item 4); until then it is the one known exception
PENDING = {LIB / "analysis" / "diagnose.py"}


def _own(name: str) -> set[Path]:
    return {LIB / "effects" / f"{name}.py", LIB / "effects" / "__init__.py"}


@pytest.mark.parametrize("name", fx.names(library_only=False))
def test_an_effect_is_named_only_in_its_module_and_the_registry(name):
    """No string literal "name" / 'name' of a registered effect in library code elsewhere, and (as
    `grep -rln NAME piezorun/`) no mention at all of the longer names outside them."""
    quoted = re.compile(rf"[\"']{name}[\"']")
    bare = re.compile(rf"\b{name}\b")
    for path in LIB.rglob("*.py"):
        if path in _own(name) or path in PENDING:
            continue
        text = path.read_text()
        assert not quoted.search(text), f"{path.relative_to(ROOT)} names the effect {name!r} as a string"
        if "_" in name:   # 'creep' and 'drift' are also plain words of the physics
            assert not bare.search(text), f"{path.relative_to(ROOT)} mentions {name}"


def test_registry_declares_every_module_once_in_physical_sides():
    assert fx.names() == ("creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance",
                          "rate_dependent_hysteresis")
    assert "sensor_quadratic" in fx.names(library_only=False) and not fx.get("sensor_quadratic").library
    for n, spec in fx.REGISTRY.items():
        m = spec.module
        assert m.NAME == n and spec.side in fx.SIDES
        assert spec.Params.model_fields["name"].annotation.__args__ == (n,)
        for f in ("truth", "describe", "random", "TYPICAL"):
            assert hasattr(m, f), f"{n} lacks {f}"
        if spec.library:
            assert spec.Result.name == n and callable(m.compensator) and callable(m.from_result)
            assert isinstance(m.COMPENSATOR, str) and m.COMPENSATOR


@pytest.mark.parametrize("name", fx.names(library_only=False))
def test_params_document_units_and_refuse_unknown_keys(name):
    P = fx.get(name).Params
    for key, f in P.model_fields.items():
        assert f.description and re.search(r"\[[^\]]+\]", f.description), f"{name}.{key}: no [unit]"
    typical = fx.typical(name)
    assert type(typical) is P
    with pytest.raises(ValidationError, match="extra"):
        fx.parse(name=name, wobble=1.0)


@pytest.mark.parametrize("name, key, bad", [
    ("creep", "creep_taus", [-1.0]), ("creep", "creep_gains", [-0.6]),
    ("second_resonance", "resonance_zeta", 1.0), ("second_resonance", "resonance_hz", 0.0),
    ("actuator_dynamics", "actuator_delay", 11), ("actuator_dynamics", "actuator_bandwidth_hz", -1.0),
    ("drift", "drift_walk", -1e-9), ("drift", "drift_bandwidth_hz", 0.0),
    ("periodic_disturbance", "pickup_harmonics", 9), ("periodic_disturbance", "pickup_hz", 0.0),
    ("rate_dependent_hysteresis", "rate_width", 2e-2), ("rate_dependent_hysteresis", "rate_width", -1e-4),
])
def test_params_bounds(name, key, bad):
    fields = {"creep_gains": [0.02], "creep_taus": [1.0]} if name == "creep" else {}
    fields[key] = bad
    with pytest.raises(ValidationError):
        fx.parse(name=name, **fields)


# ---------------------------------------------------------------- truth contributions

class _Stage:
    """A stage's static gain b0bar K / a0bar (plant.StageParams.static_gain) with b0bar/a0bar = 2e-8 m/C."""

    @staticmethod
    def static_gain(k):
        return 2e-8 * k


def test_truth_contributions_are_the_old_codes_numbers():
    h, g = 5e-6, 2.4e-8
    cr = fx.parse(name="creep", creep_gains=[0.02, 0.015], creep_taus=[0.3, 3.0])
    assert fx.get("creep").module.truth(cr, stage=None, gain=g, h=h).creep == ((0.02 * g, 0.3), (0.015 * g, 3.0))
    m2 = fx.parse(name="second_resonance", resonance_hz=3000.0, resonance_zeta=0.01, resonance_gain=0.15)
    got = fx.get("second_resonance").module.truth(m2, stage=_Stage, gain=g, h=h).mode2
    w2 = 2 * math.pi * 3000.0
    ref = foh(*state_space(w2 * w2, 2 * 0.01 * w2, 2e-8 * 0.15 * w2 * w2), h)
    for f in ("Phi", "G0", "G1"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f))
    ad = fx.parse(name="actuator_dynamics", actuator_bandwidth_hz=800.0, actuator_delay=2)
    part = fx.get("actuator_dynamics").module.truth(ad, stage=None, gain=g, h=h)
    assert (part.amplifier_bandwidth_hz, part.delay) == (800.0, 2)
    ideal = fx.parse(name="actuator_dynamics", actuator_delay=1)
    assert fx.get("actuator_dynamics").module.truth(ideal, stage=None, gain=g, h=h).amplifier_bandwidth_hz is None
    rt = fx.parse(name="rate_dependent_hysteresis", rate_width=2e-4)
    assert fx.get("rate_dependent_hysteresis").module.truth(rt, stage=None, gain=g, h=h).rate_width == 2e-4


def test_several_effects_merge_into_one_truth_block():
    h, g = 5e-6, 2.4e-8
    es = [fx.parse(name="rate_dependent_hysteresis", rate_width=1e-4), fx.typical("second_resonance"),
          fx.parse(name="creep", creep_gains=[0.02], creep_taus=[0.3]), fx.typical("drift")]
    te = TruthEffects.from_effects(es, _Stage, g, h)
    assert te.creep == ((0.02 * g, 0.3),) and te.mode2 is not None and te.disturbance and te.rate_width == 1e-4
    alone = [TruthEffects.from_effects([e], _Stage, g, h) for e in es]
    # the packed block of all of them holds each one's part (FX flags, RATE, CREEP, the mode's FOH)
    assert len(te.pack(h)) == 4 + 1 + 4 + (len(alone[1].pack(h)) - 4)


def test_two_disturbances_add_in_registry_order():
    d1, d2 = fx.typical("drift"), fx.typical("periodic_disturbance")
    n, h = 4001, 1e-4
    both = displacement([d2, d1], n, h, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    ref = fx.get("drift").module.displacement(d1, n, h, rng)
    ref = ref + fx.get("periodic_disturbance").module.displacement(d2, n, h, rng)
    np.testing.assert_array_equal(both, ref)
    assert displacement([fx.typical("creep")], n, h, rng) is None


# ---------------------------------------------------------------- Result -> Params

def test_from_result_round_trips():
    g = 2.8e-8
    cases = [
        (fx.Creep(gains=[0.03 * g, 0.01 * g], taus=[0.25, 2.5]), {"creep_gains": [0.03, 0.01], "creep_taus": [0.25, 2.5]}),
        (fx.SecondResonance(resonance_hz=3100.0, zeta=0.02, gain=0.1, gain_c=1e-9, gain_b=0.0),
         {"resonance_hz": 3100.0, "resonance_zeta": 0.02, "resonance_gain": 0.1}),
        (fx.ActuatorDynamics(bandwidth_hz=900.0, delay_samples=1, sample_rate_hz=1e4),
         {"actuator_bandwidth_hz": 900.0, "actuator_delay": 5}),
        (fx.PeriodicDisturbance(pickup_hz=50.3, amplitudes=[1e-9], phases=[0.0]), {"pickup_hz": 50.3}),
        (fx.RateDependentHysteresis(width=5e-5), {"rate_width": 5e-5}),
        (fx.Drift(knot_times=[1.0], knot_values=[1e-9]), {}),
    ]
    for r, want in cases:
        base = fx.typical(r.name)
        p = fx.params_from_result(r, base, static_gain=g, rate_hz=5e4)
        for k, v in want.items():
            assert getattr(p, k) == pytest.approx(v, rel=1e-12), (r.name, k)
        assert p.model_dump(exclude=set(want)) == base.model_dump(exclude=set(want))
    with pytest.raises(ValueError, match="zero static gain"):
        fx.params_from_result(cases[0][0], fx.typical("creep"), static_gain=0.0, rate_hz=5e4)


def test_diagnosis_json_single_and_list():
    stage = {"gain_c": 3e-8, "gain_b": 0.5e-8}
    single = {"effect": "creep", "augmented": {"effect": "creep", "stage": stage,
                                               "params": {"gains": [1e-10], "taus": [0.3]}}}
    named, res, g = fx.augmented_from_json(single)
    assert named == ["creep"] and res["creep"].taus == [0.3] and g == pytest.approx(2.5e-8, rel=1e-15)
    several = {"effects": ["creep", "drift"], "augmented": {"stage": stage, "effects": [
        {"effect": "creep", "params": {"gains": [1e-10], "taus": [0.3]}},
        {"effect": "drift", "params": {"knot_times": [1.0], "knot_values": [0.0]}}]}}
    named, res, _ = fx.augmented_from_json(several)
    assert named == ["creep", "drift"] and set(res) == {"creep", "drift"}


# ---------------------------------------------------------------- config

def _with(text: str, tmp_path) -> config.Config:
    p = tmp_path / "c.toml"
    p.write_text(SHORT.read_text() + text)
    return config.load(p)


def test_old_single_section_and_new_lists_load(tmp_path):
    old = _with('\n[plant_effect]\nname = "creep"\ncreep_gains = [0.02]\ncreep_taus = [0.3]\n', tmp_path)
    assert [e.name for e in old.truth_effects] == ["creep"] and old.plant_effects == []
    new = _with('\n[[plant_effects]]\nname = "periodic_disturbance"\npickup_amplitudes = [3e-9]\n'
                '\n[[plant_effects]]\nname = "creep"\ncreep_gains = [0.02]\ncreep_taus = [0.3]\n', tmp_path)
    assert [e.name for e in new.truth_effects] == ["creep", "periodic_disturbance"]   # physical order
    assert config.estimate_memory(new) > config.estimate_memory(old)                 # the disturbance path
    assert config.config_hash(old) != config.config_hash(new)


@pytest.mark.parametrize("text, line", [
    ('\n[[plant_effects]]\nname = "creep"\ncreep_gainz = [0.1]\n', "plant_effects[0].creep_gainz: unknown key"),
    ('\n[plant_effect]\nname = "drift"\npickup_hz = 50.0\n', "plant_effect.pickup_hz: unknown key"),
    ('\n[plant_effect]\nname = "wobble"\n', "plant_effect: name: unknown effect 'wobble'"),
    ('\n[[plant_effects]]\ndrift_walk = 1e-9\n', "plant_effects[0]: required key `name` missing"),
    ('\n[plant_effect]\nname = "drift"\n\n[[plant_effects]]\nname = "drift"\n',
     "plant_effects: effect 'drift' given more than once"),
    ('\n[plant_effect]\nname = "actuator_dynamics"\n\n[[plant_effects]]\nname = "rate_dependent_hysteresis"\n',
     "plant_effects: at most one effect with a prefilter on the board per plant"),
    ('\n[plant_effect]\nname = "rate_dependent_hysteresis"\nrate_width = 5e-3\n',
     "plant_effect.rate_width: 0.005 s/V makes the stage active"),
    ('\n[[plant_effects]]\nname = "second_resonance"\nresonance_hz = 40000.0\n',
     "plant_effects[0].resonance_hz: 40000 Hz must be below Nyquist"),
])
def test_bad_effect_tables_give_one_line_with_the_key_path(tmp_path, text, line):
    with pytest.raises(config.ConfigError) as exc:
        _with(text, tmp_path)
    lines = exc.value.lines
    assert len(lines) == 1 and line in lines[0], lines


def test_passivity_bound_is_b_one_plus_w_rate_below_c_over_two():
    """The limit is where b (1 + w |du/dt|) = c / 2 (plant/hysteresis.rate_b, section 2.3)."""
    m = fx.get("rate_dependent_hysteresis").module
    b_over_c, du = 0.16955, 837.3
    w = m.passive_limit(b_over_c, du)
    assert b_over_c * (1 + w * du) == pytest.approx(0.5, rel=1e-12)
    ok = fx.parse(name="rate_dependent_hysteresis", rate_width=0.99 * w)
    bad = fx.parse(name="rate_dependent_hysteresis", rate_width=1.01 * w)
    assert m.check(ok, b_over_c=b_over_c, du_max=du) == [] and len(m.check(bad, b_over_c=b_over_c, du_max=du)) == 1


# ---------------------------------------------------------------- the board's estimator chain

def test_estimator_chain_is_each_estimator_on_the_residual_left_by_the_others():
    """The disturbance estimators on the residual less the creep the creep model gave last sample, then
    the creep model on the residual less the disturbances (effect_compensation.effect_chain), to the bit."""
    T, lead, gain, wq = 2e-5, 1e-4, 3e-8, 7e-7
    creep = ec.pack_creep_model([0.02, 0.01], [0.05, 0.5], T, walk=4e-18, quiet=0.05)
    pick = ec.pack_pickup(50.0, 3, 2.0, T, lead)
    chain = ec.pack_chain([creep.copy(), pick.copy()])
    a, b = creep.copy(), pick.copy()
    rng = np.random.default_rng(0)
    for k in range(3000):
        r, u, t = 1e-9 * rng.standard_normal() + 0.6e-9 * (k * T), 10.0 + math.sin(k * T * 60), k * T
        now, pred, rate = ec.effect_chain(chain, r, u, t, T, gain, wq)
        # g, wq: the defaults, given (an omitted default is numba's slow dispatch and a second signature)
        p_now, p_pred, p_rate = ec.effect_estimate(b, r - a[ec.DE_CREEP_BLOCK.last], u, t, T, 1.0, 0.0)
        c_now, c_pred, c_rate = ec.effect_estimate(a, r - p_now, u, t, T, gain, wq)
        assert (now, pred, rate) == (p_now + c_now, p_pred + c_pred, p_rate + c_rate)
    np.testing.assert_array_equal(chain[ec.DE_CHAIN_BLOCK.blocks:], np.concatenate([a, b]))


def test_effects_sit_below_config():
    """effects/ imports only the standard library, numpy, numba, pydantic and piezorun's bottom layer
    (signals, layout, lti, jit, closed_forms); higher-layer objects are passed in (BoardContext, the stage)."""
    import ast

    allowed_pkg = {"numpy", "numba", "pydantic", "scipy", "__future__", "dataclasses", "typing", "types", "math"}
    for path in (LIB / "effects").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level == 1:
                    continue   # within effects/
                if node.level == 2:
                    assert mod.split(".")[0] in ("lti", "layout", "jit", "signals", "closed_forms"), f"{path.name}: from ..{mod}"
                else:
                    assert mod.split(".")[0] in allowed_pkg, f"{path.name}: from {mod}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    assert a.name.split(".")[0] in allowed_pkg, f"{path.name}: import {a.name}"
