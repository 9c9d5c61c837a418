"""Diagnosis on measured runs whose effect nobody declared (fast subset; benchmarks/ has the many-seed version)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.analysis import diagnose as dgn
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.diagnosis import Diagnosis
from piezorun.analysis.measured import MeasuredError, read_run, write_csv
from piezorun.cli.main import app
from piezorun.experiments.simulate import random_effect, simulate_run, with_effect

from .conftest import ROOT
from .synthetic_stages import fitted_values, random_stage, stage_config, truth_values

MEASURED = ROOT / "configs" / "measured_run.toml"


def short_config(factor: float = 0.5):
    """The shipped measured-run config with every excitation segment's duration times ``factor``
    (CI speed; halved: a 7 s record)."""
    d = config.load(MEASURED).model_dump()
    for seg in d["measurement"]["excitation"]:
        seg["duration"] = seg["duration"] * factor
    return config.from_dict(d)


def _diagnose(tmp_path, effect: dict, seed: int, current: bool = True, factor: float = 0.5):
    cfg = with_effect(short_config(factor), effect, seed)
    if not current:
        d = cfg.model_dump()
        d["measurement"]["record_current"] = False
        cfg = config.from_dict(d)
    cols, _ = simulate_run(cfg)
    path = tmp_path / f"run_{effect['name']}_{seed}.csv"
    write_csv(path, cols)
    return diagnose(read_run(path))  # the file only: nothing about the truth


CASES = ["creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance"]


@pytest.mark.parametrize("name", CASES)
def test_names_an_undeclared_effect_and_cuts_the_residual(tmp_path, name):
    seed = 11
    # a quarter of the shipped run's segments (3.5 s): each effect is still named and cut (half the time)
    res = _diagnose(tmp_path, random_effect(name, np.random.default_rng(seed)), seed, factor=0.25)
    assert res.effect == name, res.reason
    before, after, noise = res.residual_rms_before, res.residual_rms_after, res.noise_rms
    assert before / after >= 3 or after <= 1.2 * noise, (before, after, noise)
    assert res.whiteness_after < res.whiteness_before
    assert res.effect not in res.rejected and res.augmented.effect.name == name
    assert res.model == "dynamic" and not res.at_bound


@pytest.mark.parametrize("seed", [21, 22])
def test_null_runs_give_none(tmp_path, seed):
    res = _diagnose(tmp_path, {"name": "none"}, seed)
    assert res.effect == "none", res.reason
    assert res.residual_rms_before <= 1.15 * res.noise_rms
    assert res.augmented.effect is None


def test_effect_outside_the_library_is_unexplained(tmp_path):
    res = _diagnose(tmp_path, {"name": "sensor_quadratic", "quadratic": 0.02}, 31)
    assert res.effect == "unexplained", res.reason


def test_without_current_the_hysteresis_comes_from_displacement(tmp_path):
    res = _diagnose(tmp_path, random_effect("creep", np.random.default_rng(5)), 5, current=False, factor=0.25)
    assert res.effect == "creep"
    assert "displacement alone" in res.hysteresis["identified_from"]


def test_nominal_fit_recovers_the_unit(tmp_path):
    """A null run: the fitted mechanics and hysteresis rate match the simulated unit, not the tables."""
    cfg = with_effect(short_config(), {"name": "none"}, 41)
    cols, truth = simulate_run(cfg)
    path = tmp_path / "null.csv"
    write_csv(path, cols)
    res = diagnose(read_run(path))
    p = res.nominal
    assert p.a0bar == pytest.approx(truth.a0bar, rel=2e-3)
    assert p.a == pytest.approx(truth.a, rel=2e-2)
    h = res.hysteresis
    assert h["c"] == pytest.approx(truth.c, rel=1e-2)
    assert h["b0bar"] == pytest.approx(truth.b0bar, rel=1e-2)


def test_cli_simulate_then_diagnose(tmp_path):
    runner = CliRunner()
    csv = tmp_path / "run.csv.gz"
    cfgp = tmp_path / "short.toml"
    # the shipped config, shortened through the CLI path: write a small TOML override
    text = MEASURED.read_text()
    for dur in ("duration = 4.0", "duration = 2.0"):
        text = text.replace(dur, "duration = 1.0")
    cfgp.write_text(text)
    r = runner.invoke(app, ["simulate", str(cfgp), "--out", str(csv)])
    assert r.exit_code == 0, r.output
    assert "creep" not in csv.read_bytes().decode("latin-1")  # the file says nothing about the truth
    r = runner.invoke(app, ["diagnose", str(csv), "--out", str(tmp_path / "diag")])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "diag" / "report.md").read_text()
    assert "all parameters free" not in md and "- model: `dynamic`" in md and "first look" in md
    assert "noise floor estimator: `" in md
    d = json.loads((tmp_path / "diag" / "diagnosis.json").read_text())
    for key in ("effect", "candidates", "residual_rms_before", "residual_rms_after", "noise_rms",
                "whiteness_before", "whiteness_after", "augmented", "model", "at_bound", "rejected",
                "not_identified", "first_look", "records", "units", "noise_method", "noise_detail"):
        assert key in d
    assert d["model"] == "dynamic" and d["augmented"]["effect"] == "creep"
    taus = d["augmented"]["params"]["taus"]      # the fixed log-spaced bank: distinct by construction
    assert len(taus) >= 2 and len(set(taus)) == len(taus) and taus == sorted(taus)
    assert d["effect"] == "creep"
    for f in ("report.md", "residual_time.png", "residual_spectrum.png", "measured_vs_model.png", "diagnosis.rrd"):
        assert (tmp_path / "diag" / f).exists(), f


# ---------------------------------------------------------------- the typed result (issue 13)

def _minimal(**kw):
    st = dgn.StageModel(model="dynamic", a=0.04, a0bar=1.2e8, a1=500.0, gain_c=2e-8, gain_b=3e-9,
                        gain_qh0=[0.0], x_offset=[1e-9])
    base = dict(files=["a.csv"], effect="creep", reason="r", model="dynamic", model_reason="m",
                residual_rms_before=4e-9, residual_rms_after=1e-9, noise_rms=1e-9, whiteness_before=9.0,
                whiteness_after=1.1, nominal=st,
                augmented=dgn.AugmentedModel(stage=st, effect=dgn.Creep(gains=[4e-10, 3e-10], taus=[0.3, 3.0])))
    base.update(kw)
    return Diagnosis(**base)


def test_diagnosis_json_is_strict_and_round_trips():
    d = _minimal(whiteness_after=float("nan"), relative_std_error={"zeta": float("inf")})
    text = d.to_json()
    j = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert j["whiteness_after"] is None and j["relative_std_error"]["zeta"] is None
    assert set(j["nulls"]) == {"whiteness_after", "relative_std_error.zeta"}
    assert "not a finite number" in j["nulls"]["whiteness_after"]
    back = Diagnosis.from_json(text)
    assert back.augmented.effect == d.augmented.effect            # typed effect, not coefficient names
    assert back.augmented.stage.static_gain == pytest.approx(2e-8 - 3e-9)
    assert back.nominal.resonance_hz == pytest.approx(np.sqrt(1.2e8) / (2 * np.pi))
    assert j["units"]["residual_rms_before"] == "m" and j["units"]["creep.taus"] == "s"


# ---------------------------------------------------------------- stages unlike the paper's (issue 14 item 7)

STAGES = [  # (stage seed, sample rate [Hz], drive, current)
    (3, 10000.0, "mixed", True),
    (2, 20000.0, "triangle_5hz", False),      # the triangle's corners ring the 1.3 kHz mode
    (0, 5000.0, "sine_1hz", False),
]


def _stage_run(tmp_path, seed, fs, drive, current, effect=None, name="run"):
    stage = random_stage(np.random.default_rng(seed))
    cfg = stage_config(stage, fs=fs, drive=drive, current=current, scale=0.5, effect=effect, seed=100 + seed)
    cols, truth = simulate_run(cfg)
    path = tmp_path / f"{name}.csv"
    write_csv(path, cols)
    return read_run(path), truth, stage


@pytest.mark.parametrize("seed, fs, drive, current", STAGES)
def test_nominal_fit_recovers_what_the_record_identifies(tmp_path, seed, fs, drive, current):
    run, truth, stage = _stage_run(tmp_path, seed, fs, drive, current)
    res = diagnose(run)
    want, got = truth_values(truth), fitted_values(res.nominal)
    for k, v in want.items():
        if k in res.not_identified:
            continue
        assert got[k] == pytest.approx(v, rel=0.02), (k, res.relative_std_error.get(k))
    if drive == "sine_1hz":
        # a 1 Hz sine cannot resolve a kHz mode: said, and the quasi-static model fitted
        assert res.model == "quasi_static" and "resonance_hz" in res.not_identified
        assert "second_resonance" in res.rejected and "actuator_dynamics" in res.rejected
    else:
        assert res.model == "dynamic" and "resonance_hz" not in res.not_identified
    assert "a" not in res.not_identified and "gain_c" not in res.not_identified
    assert res.effect == "none", res.reason


def test_quadratic_sensor_on_another_stage_is_unexplained(tmp_path):
    run, _, _ = _stage_run(tmp_path, 8, 10000.0, "triangle_5hz", True, {"name": "sensor_quadratic", "quadratic": 0.02})
    assert diagnose(run).effect == "unexplained"


def test_several_records_of_one_unit_share_its_parameters(tmp_path):
    stage = random_stage(np.random.default_rng(12))
    runs = []
    for k, drive in enumerate(("triangle_5hz", "mixed")):
        cfg = stage_config(stage, fs=10000.0, drive=drive, scale=0.5, seed=40 + k)
        d = cfg.model_dump()
        d["measurement"]["spread"] = 0.0          # one unit: the config's own parameters in both records
        cols, truth = simulate_run(config.from_dict(d))
        write_csv(tmp_path / f"r{k}.csv", cols)
        runs.append(read_run(tmp_path / f"r{k}.csv"))
    res = diagnose(*runs)
    assert len(res.records) == 2 and len(res.nominal.x_offset) == 2 and len(res.nominal.gain_qh0) == 2
    want, got = truth_values(truth), fitted_values(res.nominal)
    for k, v in want.items():
        if k not in res.not_identified:
            assert got[k] == pytest.approx(v, rel=0.02), k
    assert res.effect == "none", res.reason
    for r in res.records:
        assert r.residual_rms_before == pytest.approx(r.residual_rms_after)   # nothing to explain
        assert r.residual_rms_before < 2 * res.noise_rms


# ---------------------------------------------------------------- degenerate candidates (issue 14 item 3)

def test_cancelling_second_mode_on_a_slow_drive_is_refused(tmp_path):
    """The issue's example: a 'mode' at the search bound whose gain cancels a b0bar c grown 170x."""
    run, _, _ = _stage_run(tmp_path, 5, 5000.0, "sine_1hz", True)
    pb = dgn.Problem([run], look=dgn.first_look(run.u, run.x, 1 / run.T), quasi_static=False)
    nominal = dgn.fit_nominal(pb)
    f_hi = dgn.F_MAX_FS / run.T
    nl = np.r_[nominal.nl, np.log([f_hi, 0.094])]
    _, lo, hi = dgn._bounds_nominal(pb)
    fake = pb.fit((dgn.by_name("second_resonance"),), nl, np.r_[lo, np.log([1e3, 1e-3])], np.r_[hi, np.log([f_hi, 0.5])],
                  max_nfev=0)
    p1 = nominal.coef["b0bar*c"]
    a0bar = nominal.params["a0bar"]
    fake.coef.update({"b0bar*c": 170 * p1, "mode2_u": -169 * p1 / a0bar})
    why = dgn.degenerate(pb, fake, nominal, pb.tangent(nominal), dgn._cancellation(pb, nominal)[0])
    assert "upper bound" in why
    fake.lo, fake.hi = fake.lo - 1.0, fake.hi + 1.0    # off the bound: the cancellation still refuses it
    why = dgn.degenerate(pb, fake, nominal, pb.tangent(nominal), dgn._cancellation(pb, nominal)[0])
    assert "nearly cancel" in why and "b0bar*c" in why


GOOD = "t,u,x,i\n" + "".join(f"{k * 1e-4:.6f},{k * 1e-3:.6f},{k * 1e-10:.6e},0\n" for k in range(3000))


@pytest.mark.parametrize("text,needle", [
    ("t,u\n" + "0,1\n" * 3000, "row 1: missing column(s) x"),
    (GOOD.replace(",0.100000,", ",0.100000x,", 1), "row 102: column u: not a number"),
    (GOOD.replace("1.000000e-07", "nan", 1), "row 1002: column x: nan is not a finite number"),
    (GOOD.replace("0.1000,", "0.0999,", 1).replace("\n0.100000,", "\n0.099000,", 1), "row 1002: time is not increasing"),
    (GOOD.replace("\n0.100000,", "\n0.100050,", 1), "row 1002: non-uniform sampling"),
    ("t,u,x\n" + "".join(f"{k * 1e-4},{k},0\n" for k in range(100)), "too short to fit: 100 samples"),
])
def test_malformed_files_are_rejected_with_file_and_row(tmp_path, text, needle):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(MeasuredError) as exc:
        read_run(p)
    assert str(exc.value).startswith(str(p)) and needle in str(exc.value), str(exc.value)
    r = CliRunner().invoke(app, ["diagnose", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and needle in r.output and "Traceback" not in r.output


def test_unit_mistakes_warn(tmp_path):
    """x written in micrometres, i in microamperes: physical records otherwise (x follows u, i its rate)."""
    k = np.arange(3000)
    u = 10 + 5 * np.sin(2 * np.pi * 5 * k * 1e-4)
    text = "t,u,x,i\n" + "".join(f"{kk * 1e-4:.6f},{uu:.6f},{0.05 * uu:.6f},{0.5 * np.cos(2 * np.pi * 5 * kk * 1e-4):.6f}\n"
                                 for kk, uu in zip(k, u))
    p = tmp_path / "um.csv"
    p.write_text("# comment line\n" + text)
    run = read_run(p, check=True)
    assert any("micrometres" in w for w in run.warnings)
    assert any("microamperes" in w for w in run.warnings)


def test_cli_refuses_a_displacement_unrelated_to_u(tmp_path):
    """x that does not follow u (noise of a sensor on another stage): one line, exit 2 (issue 16)."""
    rng = np.random.default_rng(3)
    n = 3000
    cols = {"t": np.arange(n) * 1e-4, "u": 30 + 20 * np.sin(2 * np.pi * 5 * np.arange(n) * 1e-4),
            "x": 1e-6 + 1e-8 * rng.standard_normal(n)}
    good = dict(cols, x=2e-7 * cols["u"] + 1e-9 * rng.standard_normal(n))
    write_csv(tmp_path / "noise.csv", cols)
    write_csv(tmp_path / "good.csv", good)
    r = CliRunner().invoke(app, ["diagnose", str(tmp_path / "good.csv"), str(tmp_path / "noise.csv"),
                                 "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert "noise.csv: column x does not respond to u" in r.output and len(r.output.strip().splitlines()) == 1


def test_reads_piezorun_mcap(tmp_path):
    from piezorun.experiments.scenarios import by_name
    from piezorun.experiments.table4 import run_table4

    d = config.load(ROOT / "configs" / "ci_short.toml").model_dump()
    d["reference"]["duration"] = 0.1
    d["experiment"]["warmup"] = 0.05
    run_table4(config.from_dict(d), tmp_path, scenarios=[by_name("ff")], study=False, figures=False)
    run = read_run(tmp_path / "ff.mcap")
    assert len(run.t) == 5000 and run.i is not None
    assert np.ptp(run.x) > 1e-8
