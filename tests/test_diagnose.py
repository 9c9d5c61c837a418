"""Diagnosis on measured runs whose effect nobody declared (fast subset; benchmarks/ has the many-seed version)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import MeasuredError, read_run, write_csv
from piezorun.cli.main import app
from piezorun.experiments.simulate import random_effect, simulate_run, with_effect

from .conftest import ROOT

MEASURED = ROOT / "configs" / "measured_run.toml"


def short_config():
    """The shipped measured-run config with every excitation segment halved (CI speed)."""
    d = config.load(MEASURED).model_dump()
    for seg in d["measurement"]["excitation"]:
        seg["duration"] = seg["duration"] / 2
    return config.from_dict(d)


def _diagnose(tmp_path, effect: dict, seed: int, current: bool = True):
    cfg = with_effect(short_config(), effect, seed)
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
    res = _diagnose(tmp_path, random_effect(name, np.random.default_rng(seed)), seed)
    assert res["effect"] == name, res["reason"]
    before, after, noise = res["residual_rms_before"], res["residual_rms_after"], res["noise_rms"]
    assert before / after >= 3 or after <= 1.2 * noise, (before, after, noise)
    assert res["whiteness_after"] < res["whiteness_before"]


@pytest.mark.parametrize("seed", [21, 22])
def test_null_runs_give_none(tmp_path, seed):
    res = _diagnose(tmp_path, {"name": "none"}, seed)
    assert res["effect"] == "none", res["reason"]
    assert res["residual_rms_before"] <= 1.15 * res["noise_rms"]


def test_effect_outside_the_library_is_unexplained(tmp_path):
    res = _diagnose(tmp_path, {"name": "sensor_quadratic", "quadratic": 0.02}, 31)
    assert res["effect"] == "unexplained", res["reason"]


def test_without_current_the_hysteresis_comes_from_displacement(tmp_path):
    res = _diagnose(tmp_path, random_effect("creep", np.random.default_rng(5)), 5, current=False)
    assert res["effect"] == "creep"
    assert "displacement alone" in res["hysteresis"]["identified_from"]


def test_nominal_fit_recovers_the_unit(tmp_path):
    """A null run: the fitted mechanics and hysteresis rate match the simulated unit, not the tables."""
    cfg = with_effect(short_config(), {"name": "none"}, 41)
    cols, truth = simulate_run(cfg)
    path = tmp_path / "null.csv"
    write_csv(path, cols)
    res = diagnose(read_run(path))
    p = res["nominal"]["params"]
    assert p["a0bar"] == pytest.approx(truth.a0bar, rel=2e-3)
    assert p["a"] == pytest.approx(truth.a, rel=2e-2)
    h = res["hysteresis"]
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
    d = json.loads((tmp_path / "diag" / "diagnosis.json").read_text())
    for key in ("effect", "candidates", "residual_rms_before", "residual_rms_after", "noise_rms",
                "whiteness_before", "whiteness_after", "augmented"):
        assert key in d
    assert d["effect"] == "creep"
    for f in ("report.md", "residual_time.png", "residual_spectrum.png", "measured_vs_model.png", "diagnosis.rrd"):
        assert (tmp_path / "diag" / f).exists(), f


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
    text = "t,u,x,i\n" + "".join(f"{k * 1e-4:.6f},{10 + k % 7},{0.5 + (k % 5) * 0.2},{(k % 3) * 0.5}\n" for k in range(3000))
    p = tmp_path / "um.csv"
    p.write_text("# comment line\n" + text)
    run = read_run(p)
    assert any("micrometres" in w for w in run.warnings)
    assert any("microamperes" in w for w in run.warnings)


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
