"""piezorun sweep on a Dask LocalCluster (2 workers, loopback): tiny sweep, resume, bad axis, diverging case."""

import pandas as pd
import pytest
from typer.testing import CliRunner

from piezorun.cli.main import app
from piezorun.experiments.sweep import SweepError, load_sweep, run_sweep

from .conftest import ROOT

BASE = ROOT / "configs" / "ci_short.toml"


def _sweep(tmp_path, axes: str, seeds=2, scenarios='["ff_hc"]'):
    p = tmp_path / "sweep.toml"
    p.write_text(f'base = "{BASE}"\nseeds = {seeds}\nscenarios = {scenarios}\n[axes]\n{axes}\n')
    return p


def test_tiny_sweep_then_resume(tmp_path):
    sw = _sweep(tmp_path, '"identification.initial_error" = [0.0, 0.02]\n"iss.kappa1" = [10.0, 1.0e7]',
                scenarios='["ff", "iss"]')
    out = tmp_path / "out"
    calls = []
    out_dir, ran, skipped = run_sweep(sw, out, workers=2, progress=lambda d, t, f: calls.append((d, t, f)))
    assert (ran, skipped) == (8, 0)
    df = pd.read_parquet(out / "cases.parquet")
    assert len(df) == 8 * 2 and set(df["scenario"]) == {"ff", "iss"}
    assert {"axis:identification.initial_error", "axis:iss.kappa1", "seed", "rms_nm", "status"} <= set(df.columns)
    # a nonlinear damping gain 1e6 x the paper's (s1 frozen over a sample no longer holds): its ISS rows are recorded as diverged, the sweep went on
    bad = df[(df["axis:iss.kappa1"] == 1.0e7) & (df["scenario"] == "iss")]
    assert (bad["status"] == "diverged").all() and bad["error"].str.contains("diverged at t =").all()
    assert (df[df["scenario"] == "ff"]["status"] == "ok").all()
    assert calls[-1][0] == 8 and calls[-1][2] == 4
    summary = (out / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("scenario,identification.initial_error,iss.kappa1,cases,failed,saturated,rms_mean_nm")
    _, ran, skipped = run_sweep(sw, out, workers=2)
    assert (ran, skipped) == (0, 8)
    assert len(pd.read_parquet(out / "cases.parquet")) == 16


def test_bad_axis_name_fails_before_submitting(tmp_path):
    sw = _sweep(tmp_path, '"identification.initial_eror" = [0.0]')
    with pytest.raises(SweepError, match="unknown config field 'identification.initial_eror'"):
        load_sweep(sw)
    r = CliRunner().invoke(app, ["sweep", str(sw), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown config field" in r.output
    assert not (tmp_path / "o").exists()


def test_impossible_value_is_a_failed_case(tmp_path):
    sw = _sweep(tmp_path, '"sensors.current.noise_density" = [-1.0]', seeds=1)
    _, cases = load_sweep(sw)[1:]
    assert cases[0].config_json is None and "noise_density" in cases[0].error
    out = tmp_path / "out"
    run_sweep(sw, out, workers=1)
    df = pd.read_parquet(out / "cases.parquet")
    assert (df["status"] == "invalid").all()


def test_shipped_sweep_expands(tmp_path):
    sw, base, cases = load_sweep(ROOT / "configs" / "sweep_table4.toml")
    assert len(cases) == 20 * 4 * 2 and sw.scenarios == ["ff", "ff_hc", "iss", "iss_hc"]
    assert len({c.key for c in cases}) == len(cases)


def test_a_case_row_is_the_scenario_run():
    """A case's row (the loop logging only what the row reads) holds the full run's RMS and estimates."""
    from piezorun import config
    from piezorun.experiments.runner import run_scenario
    from piezorun.experiments.scenarios import by_name
    from piezorun.experiments.sweep import run_case

    cfg = config.load(ROOT / "configs" / "ci_short.toml")
    row = run_case(cfg.model_dump_json(), ["ff_hc"])[0]
    r = run_scenario(cfg, by_name("ff_hc"))
    assert row["status"] == "ok" and row["rms_nm"] == r.rms * 1e9 and row["rms_measured_nm"] == r.rms_measured * 1e9
    for p in ("alpha_hat", "kq_hat", "b0bar_hat"):
        assert row[f"{p}_err_pct"] == (r.final(p) / r.truth[p] - 1) * 100


def test_seed_and_scenarios_override_the_sweep_file(tmp_path):
    sw_path = _sweep(tmp_path, '"identification.initial_error" = [0.0]', seeds=2)
    _, base, cases = load_sweep(sw_path)
    sw, base5, cases5 = load_sweep(sw_path, seed=5, scenarios=["iss"])
    assert [c.values["seed"] for c in cases5] == [5, 6] and base5.seed == 5
    assert sw.scenarios == ["iss"]
    assert {c.key for c in cases}.isdisjoint(c.key for c in cases5)   # other configs, other keys


def test_cli_sweep_reports_each_case_on_stderr(tmp_path):
    sw = _sweep(tmp_path, '"identification.initial_error" = [0.0, 0.01]', seeds=1, scenarios='["ff"]')
    r = CliRunner().invoke(app, ["sweep", str(sw), "--out", str(tmp_path / "o"), "--workers", "1", "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert "2 cases run, 0 already done" in r.stdout
    lines = [line for line in r.stderr.splitlines() if line.startswith("sweep ")]
    assert lines[-1].startswith("sweep 2/2: cases (0 failed)"), r.stderr
    df = pd.read_parquet(tmp_path / "o" / "cases.parquet")
    assert sorted(df["seed"]) == [3, 3] and (df["status"] == "ok").all()


def test_default_out_does_not_double_the_sweep_prefix():
    from piezorun.experiments.sweep import default_out

    assert default_out("configs/sweep_rate.toml").as_posix() == "results/sweep_rate"
    assert default_out("configs/grid.toml").as_posix() == "results/sweep_grid"
