"""The Table 4 experiment on the short CI config: the paper's claims, determinism, failures."""

import math

import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.cli.main import app
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.table4 import checks, run_table4

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"


@pytest.fixture(scope="module")
def short():
    return config.load(SHORT)


@pytest.fixture(scope="module")
def table(short, tmp_path_factory):
    out = tmp_path_factory.mktemp("t4")
    return run_table4(short, out, study=True), out


def test_paper_claims_hold_on_the_short_config(table):
    """The claims on the measured position (what the paper could measure), and the ordering and the
    order of magnitude on the true position too."""
    run, _ = table
    meas = {r.scenario.name: r.rms_measured for r in run.results}
    true = {r.scenario.name: r.rms for r in run.results}
    for rms in (meas, true):
        assert rms["ff"] > rms["iss"] > max(rms["ff_hc"], rms["iss_hc"])
        assert rms["ff"] / rms["ff_hc"] >= 10
        assert abs(rms["iss_hc"] / rms["ff_hc"] - 1) <= 0.5
    for r in run.results:
        if r.scenario.paper_rms:
            assert 0.5 <= r.rms_measured / r.scenario.paper_rms <= 2.0, r.scenario.name
    assert all(ok for _, ok, _ in run.checks)
    # the preview rows: the latency taken out, FF+HC's measured error drops below its paper row's
    assert meas["ff_hc_preview"] < 0.7 * meas["ff_hc"]


def test_estimates_converge_from_their_initial_error(table):
    run, _ = table
    for r in run.results:
        for p in ("beta_hat", "kq_hat", "b0bar_hat"):
            assert abs(r.final(p) / r.truth[p] - 1) < 0.02, (r.scenario.name, p)
        for p in ("alpha_hat", "gamma_hat"):
            assert abs(r.final(p) / r.truth[p] - 1) < 0.03, (r.scenario.name, p)


def test_section_9_parameter_error_degrades_the_compensated_scenarios(table):
    run, out = table
    rms = {r.scenario.name: r.rms for r in run.study}
    assert rms["iss_hc_err"] > 2 * rms["iss_hc_exact"]
    assert rms["ff_hc_err"] > 2 * rms["ff_hc_exact"]
    assert (out / "parameter_error.csv").read_text().count("\n") == 5


def test_tables_are_written_and_deterministic(short, table, tmp_path):
    _, out = table
    csv = (out / "summary.csv").read_text()
    assert csv.splitlines()[0].startswith("scenario,label,status,rms_nm")
    assert "nan" not in csv.lower()
    run_table4(short, tmp_path, study=True)
    assert (tmp_path / "summary.csv").read_bytes() == (out / "summary.csv").read_bytes()
    assert (tmp_path / "parameter_error.csv").read_bytes() == (out / "parameter_error.csv").read_bytes()
    assert not list(tmp_path.glob(".*.tmp"))


def test_divergence_is_reported_and_the_others_still_run(short, tmp_path):
    d = short.model_dump()
    d["iss"]["kappa1"] = 1.0e7  # 1e6 x the paper's nonlinear damping: s1 frozen over a sample no longer holds
    bad = config.from_dict(d)
    r = run_scenario(bad, by_name("iss"))
    assert r.status == "diverged"
    assert "scenario 'iss' diverged at t = " in r.message and "u_star" in r.message
    assert math.isnan(r.rms)
    run = run_table4(bad, tmp_path, scenarios=[by_name("ff"), by_name("iss")], study=False)
    assert [x.status for x in run.results] == ["ok", "diverged"]
    csv = (tmp_path / "summary.csv").read_text()
    assert "nan" not in csv.lower()
    assert ",diverged," in csv
    md = (tmp_path / "summary.md").read_text()
    assert "diverged at t =" in md


def test_cli_run_one_scenario(tmp_path):
    res = CliRunner().invoke(app, ["run", str(SHORT), "--scenario", "ff_hc", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    lines = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(lines) == 2 and lines[1].startswith("ff_hc,")
    res = CliRunner().invoke(app, ["run", str(SHORT), "--scenario", "nope", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "unknown scenario 'nope'" in res.output


def test_checks_flag_a_broken_ordering():
    class R:
        def __init__(self, name, rms):
            self.scenario = by_name(name)
            self.rms = rms
    fake = [R("ff", 1e-9), R("ff_hc", 1e-9), R("iss", 1e-9), R("iss_hc", 1e-9)]
    for f in fake:
        f.rms_measured = f.rms
    assert not all(ok for _, ok, _ in checks(fake))


def test_shared_sensor_errors_are_only_read(short):
    """run_table4 draws the sensor errors once for all its runs: a run must not write into them,
    and a run with the shared draw is the run that draws its own."""
    import numpy as np

    from piezorun.experiments.runner import scenario_errors

    errors = scenario_errors(short)
    before = {k: getattr(errors, k).copy() for k in ("x", "i", "x_bias", "i_bias", "d")}
    shared = run_scenario(short, by_name("iss_hc"), errors=errors)
    for k, v in before.items():
        assert np.array_equal(getattr(errors, k), v), k
    own = run_scenario(short, by_name("iss_hc"))
    assert np.array_equal(shared.log, own.log, equal_nan=True)


def test_the_command_freezes_the_heap_only_while_it_runs(tmp_path):
    """`run` gc.freeze()s what its imports loaded (cheaper full collections); called in-process, the
    objects are back under the collector afterwards."""
    import gc

    res = CliRunner().invoke(app, ["run", str(SHORT), "--out", str(tmp_path), "--no-record", "--no-study",
                                   "--scenario", "ff"])
    assert res.exit_code == 0, res.output
    assert gc.get_freeze_count() == 0
