"""Config validation, the paper's consistency checks, and `piezorun check`."""

import tomllib

import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.cli.main import app
from piezorun.plant.parameters import StageParams

from .conftest import DEFAULT


def _data():
    return tomllib.loads(DEFAULT.read_text())


def test_check_7_holds_within_rounding(params):
    """(7): a0bar = a0 + b0 Ka/Ca and b0bar = b0/Ca, with Table 1 given to three digits."""
    # b0bar: 6.235e6 from (7) vs 6.24e6 in Table 1, 0.08 % (within the last digit)
    assert abs(params.b0bar_from_7 / params.b0bar - 1) < 1e-3
    # a0bar: 1.1648e8 vs 1.17e8, 0.44 %: explained by a0 = 1.08e8 +- 0.005e8 alone
    assert abs(params.a0bar_from_7 / params.a0bar - 1) < 5e-3
    assert abs(params.a0bar_from_7 - params.a0bar) <= 0.005e8 + 0.005e8


def test_table3_charge_unit_is_microcoulomb(params):
    """(17): K_q ~ beta must be close to C_a + K_a G(0); true only with beta in uC/V."""
    ratio = params.beta / params.charge_gain_linear
    assert 0.8 < ratio < 1.5  # 0.432 / 0.358 = 1.21
    assert params.beta == pytest.approx(0.432e-6)


def test_shipped_config_is_valid(cfg):
    assert cfg.name == "table4"
    r = cfg.reference
    # the triangle stays inside the interferometer's +-10 V range
    assert r.offset + r.amplitude < 10 * cfg.sensors.interferometer.gain


@pytest.mark.parametrize(
    "edit,needle",
    [
        (lambda d: d["plant"].update(mass=1.0), "plant.mass: unknown key"),
        (lambda d: d["plant"].pop("a1"), "plant.a1: required key missing"),
        (lambda d: d["plant"].update(a1="fast"), "plant.a1"),
        (lambda d: d["plant"].update(Ca=-1e-9), "plant.Ca: must be greater than 0, not -1e-09"),
        (lambda d: d["hysteresis"].update(beta=0.6), "hysteresis: gamma/alpha = 0.520202 must exceed beta"),
        (lambda d: d["hysteresis"].update(alpha=-0.1), "hysteresis.alpha"),
        (lambda d: d["daq"]["anti_aliasing"].update(cutoff_hz=30000.0), "daq.anti_aliasing.cutoff_hz: 30000 Hz must be below Nyquist (daq.sample_rate_hz / 2 = 25000 Hz)"),
        (lambda d: d["reference"].update(frequency_hz=30000.0), "reference.frequency_hz"),
        (lambda d: d["sensors"]["current"].update(noise_density=0.0), "sensors.current.noise_density"),
        (lambda d: d["sensors"]["current"].update(gain=0.0), "sensors.current.gain: must be non-zero"),
        (lambda d: d.update(colour="red"), "colour: unknown key"),
    ],
)
def test_bad_config_names_key_and_constraint(edit, needle):
    d = _data()
    edit(d)
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    msg = str(exc.value)
    assert msg.startswith("x.toml: ")
    assert needle in msg
    assert "\n" not in msg


def test_relaxed_upper_bound_of_section_2_3():
    """gamma/alpha - beta < beta / (1 - exp(-2 alpha U*)): 0.5 fails for U* = 100 V, passes for 5 V."""
    d = _data()
    d["hysteresis"].update(gamma=0.0396 * (0.432 + 0.5), U_star=100.0)
    with pytest.raises(config.ConfigError, match="relaxed bound"):
        config.from_dict(d)
    d["hysteresis"].update(U_star=5.0)
    assert config.from_dict(d).hysteresis.U_star == 5.0


def test_cli_check_valid_and_invalid(tmp_path):
    runner = CliRunner()
    ok = runner.invoke(app, ["check", str(DEFAULT)])
    assert ok.exit_code == 0, ok.output
    assert "K_q (19)" in ok.output and "C/V" in ok.output and "resonance frequency" in ok.output
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT.read_text().replace("a1 = 491.0", "a1 = 491.0\nm = 3"))
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code == 2
    assert "bad.toml: plant.m: unknown key" in res.output
    assert "Traceback" not in res.output
    broken = tmp_path / "broken.toml"
    broken.write_text("seed = ")
    res = runner.invoke(app, ["check", str(broken)])
    assert res.exit_code == 2 and "not valid TOML" in res.output


# ---- issue 16: nothing silent ------------------------------------------------------------------

MEASURED = DEFAULT.parent / "measured_run.toml"
SHORT = DEFAULT.parent / "ci_short.toml"


def set_value(text: str, section: str, key: str, literal: str) -> str:
    """``text`` (a TOML file) with ``key`` under ``[section]`` set to the TOML ``literal`` ('' = top
    level; ``[[...]]`` headers count as their first table); the key is added if absent."""
    lines = text.splitlines()
    start = 0
    if section:
        heads = [k for k, ln in enumerate(lines) if ln.split("#")[0].strip() in (f"[{section}]", f"[[{section}]]")]
        if not heads:
            return text + f"\n[{section}]\n{key} = {literal}\n"
        start = heads[0] + 1
    end = next((k for k in range(start, len(lines)) if lines[k].lstrip().startswith("[")), len(lines))
    for k in range(start, end):
        if lines[k].split("=")[0].strip() == key:
            comment = lines[k].split("#", 1)[1] if "#" in lines[k] else ""
            lines[k] = f"{key} = {literal}" + (f"  # {comment.strip()}" if comment else "")
            return "\n".join(lines) + "\n"
    lines.insert(end, f"{key} = {literal}")
    return "\n".join(lines) + "\n"


def _check(tmp_path, text: str):
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p, CliRunner().invoke(app, ["check", str(p)])


def _one_error_line(res, path) -> str:
    """The single 'error:' line of a refused config (exit 2, no traceback)."""
    assert res.exit_code == 2, res.output
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1, res.output
    assert lines[0].startswith(f"error: {path}: ")
    return lines[0]


PLANT_EFFECT = "\n[plant_effect]\nname = \"drift\"\ndrift_walk = 1e-9\ndrift_quadratic = 3e-8\n"

# the cases issue 16 lists as passing validation: (file, section, key, literal, key path in the message)
NAMED = [
    (DEFAULT, "plant", "a1", "inf", "plant.a1"),
    (DEFAULT, "sensors.interferometer", "bias", "nan", "sensors.interferometer.bias"),
    (DEFAULT, "sensors.current", "noise_density", "inf", "sensors.current.noise_density"),
    (DEFAULT, "reference", "duration", "inf", "reference.duration"),
    (DEFAULT, "reference", "offset", "nan", "reference.offset"),
    (DEFAULT, "amplifier", "gain", "nan", "amplifier.gain"),
    (DEFAULT, "sensors.interferometer", "gain", "nan", "sensors.interferometer.gain"),
    (DEFAULT, "hysteresis", "qh0", "nan", "hysteresis.qh0"),
    (DEFAULT, "daq.dac", "v_max", "inf", "daq.dac.v_max"),
    (DEFAULT, "plant_effect", "drift_quadratic", "nan", "plant_effect.drift_quadratic"),
    (MEASURED, "measurement.excitation", "offset_v", "nan", "measurement.excitation[0].offset_v"),
]


@pytest.mark.parametrize("path,section,key,literal,where", NAMED, ids=[f"{c[4]}={c[3]}" for c in NAMED])
def test_named_non_finite_values_are_refused_with_one_line(tmp_path, path, section, key, literal, where):
    text = path.read_text() + (PLANT_EFFECT if section == "plant_effect" else "")
    assert config.from_dict(tomllib.loads(text))  # valid before the edit
    p, res = _check(tmp_path, set_value(text, section, key, literal))
    line = _one_error_line(res, p)
    assert f": {where}: must be a finite number, not {literal}" in line


@pytest.mark.parametrize("literal,kind", [('"50000"', "a string '50000'"), ("true", "a boolean true")])
def test_strings_and_booleans_are_not_numbers(tmp_path, literal, kind):
    p, res = _check(tmp_path, set_value(DEFAULT.read_text(), "daq", "sample_rate_hz", literal))
    assert _one_error_line(res, p).endswith(f"daq.sample_rate_hz: must be a number, not {kind}")
    p, res = _check(tmp_path, set_value(DEFAULT.read_text(), "daq", "substeps", literal))
    assert "daq.substeps: must be an integer" in _one_error_line(res, p)


def test_integers_read_as_floats_and_integral_floats_as_integers():
    d = _data()
    d["reference"]["duration"] = 3          # an integer for a float field: 3.0
    d["daq"]["substeps"] = 4.0              # an integral float for an integer field: 4 (sweep grids)
    cfg = config.from_dict(d)
    assert type(cfg.reference.duration) is float and type(cfg.daq.substeps) is int
    assert config.config_hash(cfg) == config.config_hash(config.load(DEFAULT).model_copy(update={"name": "table4"}))
    d["daq"]["substeps"] = 4.5
    with pytest.raises(config.ConfigError, match=r"daq.substeps: must be an integer, not a float 4.5"):
        config.from_dict(d)


def test_every_error_is_shown_one_line_each(tmp_path):
    text = DEFAULT.read_text()
    for section, key, literal in (("plant", "a1", "inf"), ("sensors.current", "bias", "nan"),
                                  ("daq", "sample_rate_hz", '"50000"'), ("iss", "c1", "-1.0"),
                                  ("plant", "mass", "1.0")):
        text = set_value(text, section, key, literal)
    p = tmp_path / "many.toml"
    p.write_text(text)
    with pytest.raises(config.ConfigError) as exc:
        config.load(p)
    lines = str(exc.value).splitlines()
    assert lines == list(exc.value.lines)
    assert sorted(line.split(": ")[1] for line in lines) == sorted(
        ["plant.a1", "sensors.current.bias", "daq.sample_rate_hz", "iss.c1", "plant.mass"])
    assert all(line.startswith(f"{p}: ") for line in lines)
    res = CliRunner().invoke(app, ["check", str(p)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    # the CLI prints "error: " before the first line (or every line); every line is one complete error
    shown = res.output.strip().splitlines()
    assert shown[0] == "error: " + lines[0]
    assert [line.removeprefix("error: ") for line in shown] == lines


def test_cross_field_problems_are_each_named():
    d = _data()
    d["daq"]["sample_rate_hz"] = 2000.0     # every cut-off above Nyquist, and the amplifier above the grid's
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    assert exc.value.lines == (
        "x.toml: daq.reconstruction.cutoff_hz: 8000 Hz must be below Nyquist (daq.sample_rate_hz / 2 = 1000 Hz)",
        "x.toml: daq.anti_aliasing.cutoff_hz: 8000 Hz must be below Nyquist (daq.sample_rate_hz / 2 = 1000 Hz)",
        "x.toml: amplifier.bandwidth_hz: 10000 Hz must be below the plant grid's Nyquist "
        "(daq.sample_rate_hz * daq.substeps / 2 = 4000 Hz)",
    )
    d = _data()
    d["hysteresis"]["qh0"] = 3.0            # b/a = 2.227 uC
    with pytest.raises(config.ConfigError, match=r"^<config>: hysteresis.qh0: \|qh0\| = 3 must not exceed b/a = 2.22"):
        config.from_dict(d)


def test_bias_crossover_must_be_below_the_position_crossover():
    d = _data()
    d["iss"]["bias_crossover_hz"] = d["iss"]["position_crossover_hz"]
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    assert len(exc.value.lines) == 1
    assert exc.value.lines[0].startswith("x.toml: iss.bias_crossover_hz: 20 must be < position_crossover_hz (20)")
    d["iss"]["bias_crossover_hz"] = 19.0
    assert config.from_dict(d).iss.bias_crossover_hz == 19.0


@pytest.mark.parametrize("name", ["", ".", "..", "../up", "a/b", "/abs", "C:\\x", "a\\b", ".hidden", "x\n", "x ",
                                  "x" * 101])
def test_unsafe_names_are_refused(name):
    d = _data()
    d["name"] = name
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    assert len(exc.value.lines) == 1 and exc.value.lines[0].startswith("x.toml: name: ")
    assert "is not a safe folder name" in exc.value.lines[0]


@pytest.mark.parametrize("name", ["table4", "ci_short", "run 2", "v1.2-b", "Versuch_ä"])
def test_safe_names_pass(name):
    d = _data()
    d["name"] = name
    assert config.from_dict(d).name == name


def test_derived_timing():
    cfg = config.load(DEFAULT)
    assert cfg.daq.T == 1 / 50000.0 and cfg.daq.h == cfg.daq.T / 4 == 5e-6
    assert cfg.run_samples == (2500, 150000)
    from piezorun.experiments.runner import scenario_samples

    assert cfg.run_samples == scenario_samples(cfg)   # until the runner reads cfg.run_samples
    a, b, c = cfg.hysteresis.abc        # (16) in uC: a = alpha, c = gamma/alpha, b = c - beta
    assert a == 0.0396 and c == pytest.approx(0.0206 / 0.0396, rel=1e-15) and b == pytest.approx(c - 0.432, rel=1e-14)


def _leaf_fields(model, prefix=""):
    from pydantic import BaseModel

    for name, f in model.model_fields.items():
        ann = f.annotation
        sub = next((a for a in (ann, *getattr(ann, "__args__", ())) if isinstance(a, type) and issubclass(a, BaseModel)),
                   None)
        if sub is not None:
            yield from _leaf_fields(sub, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", f


def test_every_field_documents_its_unit():
    import re

    leaves = list(_leaf_fields(config.Config))
    assert len(leaves) > 80
    for path, f in leaves:
        assert f.description and re.search(r"\[[^\]]+\]", f.description), f"{path}: no [unit] in its description"


# ---- resource limits ----------------------------------------------------------------------------

def test_memory_limit_refuses_what_cannot_fit(tmp_path):
    assert config.memory_limit() <= config.MEMORY_CAP
    for path in (DEFAULT, SHORT, MEASURED):
        cfg = config.load(path)
        assert config.estimate_memory(cfg) < 0.05 * config.memory_limit()
    p, res = _check(tmp_path, set_value(DEFAULT.read_text(), "daq", "sample_rate_hz", "1e9"))
    line = _one_error_line(res, p)
    assert "daq.sample_rate_hz: a run of 3.05e+09 samples" in line and "daq.substeps" in line
    assert "above the limit of" in line
    p, res = _check(tmp_path, set_value(DEFAULT.read_text(), "reference", "duration", "1e300"))
    assert "reference.duration" in _one_error_line(res, p)
    p, res = _check(tmp_path, set_value(MEASURED.read_text(), "measurement", "sample_rate_hz", "1e9"))
    assert ": measurement.sample_rate_hz: the measured run of" in _one_error_line(res, p)


def _short(duration: float, **daq):
    d = tomllib.loads(SHORT.read_text())
    d["reference"]["duration"], d["experiment"]["warmup"] = duration, duration / 2
    d["daq"].update(daq)
    return config.from_dict(d)


def _peak(fn, *args, **kw) -> int:
    import tracemalloc

    tracemalloc.start()
    try:
        fn(*args, **kw)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_estimate_bounds_the_measured_peak(tmp_path):
    """estimate_memory is at least the traced peak of the Table 4 command's run (scenarios and
    study; its figures add ~7 MB at 4 s, inside RUN_OVERHEAD_BYTES, and triple the time under the
    trace) and of one scenario with its whole log, and within 3x of the larger."""
    from piezorun.experiments.runner import run_scenario
    from piezorun.experiments.scenarios import TABLE4
    from piezorun.experiments.table4 import run_table4

    run_table4(_short(0.2), tmp_path / "warm", record=False, figures=False)   # compile outside the trace
    for substeps in (4, 12):
        cfg = _short(1.0, substeps=substeps)
        table4 = _peak(run_table4, cfg, tmp_path / f"t{substeps}", record=False, figures=False)
        whole = _peak(run_scenario, cfg, TABLE4[3])
        est = config.estimate_memory(cfg)
        assert est >= table4 and est >= whole
        assert est <= 3 * max(table4, whole)


def test_measurement_memory_estimate_bounds_the_measured_peak():
    from piezorun.experiments.simulate import simulate_run

    d = tomllib.loads(MEASURED.read_text())
    d["measurement"]["fine"] = 8
    d["measurement"]["effect"] = {"name": "second_resonance"}   # the heaviest truth plant
    cfg = config.from_dict(d)
    simulate_run(cfg)
    peak = _peak(simulate_run, cfg)
    est = config.estimate_measurement_memory(cfg.measurement)
    assert peak <= est <= 3 * peak


@pytest.mark.parametrize("edit,where", [
    ({"amplitude": 5e-307}, "reference.amplitude: 5e-307 m must be at least one interferometer LSB"),
    ({"offset": 2.0e-6}, "reference.offset: the scan 1.5e-06 .. 2.5e-06 m (offset -+ amplitude) must lie inside "
                         "the interferometer's range -2.4e-06 .. 2.4e-06 m"),
])
def test_the_scan_must_be_measurable(edit, where):
    """A scan below one interferometer LSB (7.3e-11 m) or beyond its +-10 V range cannot be measured
    (the first also divided by zero in K_q (19) of `check`)."""
    d = _data()
    d["reference"].update(edit)
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    assert exc.value.lines == (f"x.toml: {where}",) or exc.value.lines[0].startswith(f"x.toml: {where}")


def test_recording_section_is_optional_and_its_start_time_an_integer_of_ns():
    d = _data()
    assert "recording" not in d
    base = config.from_dict(d)
    assert base.recording.log_start_ns == 0
    d["recording"] = {"log_start_ns": 1_700_000_000_000_000_000}
    cfg = config.from_dict(d)
    assert cfg.recording.log_start_ns == 1_700_000_000_000_000_000
    # the default section hashes as a config without it; a start time is part of the hash
    assert config.config_hash(config.from_dict({**d, "recording": {"log_start_ns": 0}})) == config.config_hash(base)
    assert config.config_hash(cfg) != config.config_hash(base)
    for bad, why in ((-1, "greater than or equal to 0"), (1.5, "must be an integer"), ("soon", "integer")):
        d["recording"] = {"log_start_ns": bad}
        with pytest.raises(config.ConfigError, match=rf"recording.log_start_ns: .*{why}"):
            config.from_dict(d)


def test_stage_params_scale_table3_to_coulombs(cfg, params):
    """plant.StageParams.from_config: Table 3's beta, gamma, q_h0 in hysteresis.charge_unit, read in C."""
    s = config.charge_scale(cfg.hysteresis.charge_unit)
    assert s == 1e-6
    assert (params.beta, params.gamma, params.alpha) == (cfg.hysteresis.beta * s, cfg.hysteresis.gamma * s, cfg.hysteresis.alpha)
    assert params.b0bar == cfg.plant.b0bar and params.a0bar == cfg.plant.a0bar
    # config's effect checks (below plant/) take the scan's static gain from the same closed forms
    r = cfg.reference
    lo, hi = r.offset - r.amplitude, r.offset + r.amplitude
    assert config._operating_gain(cfg, lo, hi) == params.operating_gain(lo, hi) == StageParams.from_config(cfg).operating_gain(lo, hi)


# ---- one Nyquist rule for every frequency field (issue 25 item 3, issue 23 item 6) ----------------

def _measured_data():
    return tomllib.loads(MEASURED.read_text())


@pytest.mark.parametrize("edit, key, limit", [
    (lambda d: d["iss"].update(position_crossover_hz=40000.0), "iss.position_crossover_hz", "25000 Hz"),
    (lambda d: d["iss"].update(disturbance_bandwidth_hz=40000.0), "iss.disturbance_bandwidth_hz", "25000 Hz"),
    (lambda d: d["iss"].update(bias_crossover_hz=30000.0, position_crossover_hz=0.0), "iss.bias_crossover_hz",
     "25000 Hz"),
    (lambda d: d.update(plant_effect={"name": "periodic_disturbance", "pickup_hz": 9000.0,
                                      "pickup_amplitudes": [1e-9]}), "plant_effect.pickup_harmonics", "25000 Hz"),
    (lambda d: d.update(plant_effect={"name": "drift", "drift_bandwidth_hz": 25000.0}),
     "plant_effect.drift_bandwidth_hz", "25000 Hz"),
    (lambda d: d.update(plant_effect={"name": "actuator_dynamics", "actuator_bandwidth_hz": 2e5}),
     "plant_effect.actuator_bandwidth_hz", "100000 Hz"),
])
def test_every_board_frequency_is_checked_against_nyquist(edit, key, limit):
    d = _data()
    edit(d)
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "x.toml")
    assert [line for line in exc.value.lines if f": {key}: " in line and f"= {limit})" in line], exc.value.lines


@pytest.mark.parametrize("edit, key", [
    (lambda m: m["excitation"][0].update(frequency_hz=6000.0), "measurement.excitation[0].frequency_hz"),
    (lambda m: m["excitation"][3].update(f_max_hz=6000.0), "measurement.excitation[3].f_max_hz"),
    (lambda m: m.update(effect={"name": "second_resonance", "resonance_hz": 6000.0}),
     "measurement.effect.resonance_hz"),
])
def test_measured_run_frequencies_are_checked_against_its_nyquist(edit, key):
    d = _measured_data()
    assert d["measurement"]["sample_rate_hz"] == 10000.0 and d["measurement"]["fine"] == 1
    edit(d["measurement"])
    with pytest.raises(config.ConfigError) as exc:
        config.from_dict(d, "m.toml")
    assert [line for line in exc.value.lines if f": {key}: 6000 Hz must be below" in line], exc.value.lines


def test_frequencies_that_are_off_are_not_checked():
    d = _data()
    d["iss"].update(position_crossover_hz=0.0, bias_crossover_hz=0.0)
    d["amplifier"]["bandwidth_hz"] = 0.0
    config.from_dict(d)
