"""The Table 4 experiment on the short CI config: the paper's claims, determinism, failures."""

import math

import numpy as np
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


def test_paper_claims_on_the_short_config(table):
    """The claims on the true position (the primary table) and on the lab proxy (the interferometer zeroed
    over the quiet segment), as they come out on ci_short (results/ci_short/summary.md): the ordering and
    the factor-2 rows hold on both; FF/(FF+HC) >= 10 holds on the true position and on the centred proxy,
    and fails on the zeroed proxy by the bias walk since the quiet segment (most of the proxy's excess);
    ISS+HC is better than FF+HC on every quantity (Table 4's sign reversed, printed as such) but within 50 %,
    which is the claim: every claim on the true position PASSes."""
    from piezorun.experiments.table4 import lab_columns

    run, _ = table
    by = {r.scenario.name: r for r in run.results}
    true = {n: r.rms for n, r in by.items()}
    lab = {n: r.rms_measured for n, r in by.items()}
    centred = {n: r.rms_measured_centred for n, r in by.items()}
    for rms in (true, lab, centred):
        assert rms["ff"] > rms["iss"] > max(rms["ff_hc"], rms["iss_hc"])
        assert rms["iss_hc"] < rms["ff_hc"]            # reversed against the paper (1.55 / 1.53)
        assert rms["iss_hc"] / rms["ff_hc"] > 0.5      # but within 50 %
    for r in run.results:
        if r.scenario.paper_rms:
            for v in (r.rms, r.rms_measured):
                assert 0.5 <= v / r.scenario.paper_rms <= 2.0, r.scenario.name
    assert true["ff"] / true["ff_hc"] >= 10 and centred["ff"] / centred["ff_hc"] >= 10
    assert lab["ff"] / lab["ff_hc"] < 10
    c = lab_columns(by["ff_hc"])
    excess = (c["rms_measured_nm"] ** 2 - c["rms_nm"] ** 2) ** 0.5
    assert c["walk_share_nm"] > 0.5 * excess
    failed = [name for name, ok, _ in run.checks if not ok]
    assert failed == []
    sign = [d for name, _, d in run.checks if name.startswith("ISS+HC about the same")]
    assert len(sign) == 1 and "REVERSED" in sign[0]
    # the preview rows: the latency taken out, FF+HC's error drops (true, and the centred proxy)
    assert true["ff_hc_preview"] < 0.7 * true["ff_hc"]
    assert centred["ff_hc_preview"] < 0.7 * centred["ff_hc"]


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
    assert not all(ok for _, ok, _ in checks(fake, "lab"))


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


def test_the_lab_proxy_holds_no_controller_state(short):
    """error_measured is the interferometer reading minus its quiet-segment mean minus y_r, sample for
    sample (no observer state in it: issue 23), and the walk's share plus the rest rebuild it."""
    import numpy as np

    from piezorun.experiments.table4 import lab_columns

    r = run_scenario(short, by_name("iss_hc"), keep=("error", "error_measured", "x_meas", "yr", "x1b_true"))
    assert np.array_equal(r.signal("error_measured"), r.signal("x_meas") - r.x_zero - r.signal("yr"))
    c = lab_columns(r)
    w = r.window
    e = r.signal("error_measured")[w]
    assert c["measured_mean_nm"] == pytest.approx(np.mean(e) * 1e9, rel=1e-12)
    assert c["rms_measured_centred_nm"] ** 2 + c["measured_mean_nm"] ** 2 == pytest.approx(c["rms_measured_nm"] ** 2,
                                                                                           rel=1e-9)
    # the interferometer's true bias at the quiet segment is what the zero removed (within its white noise)
    assert abs(r.x_zero - r.bias_zero) < 1e-9


def test_checks_print_a_reversal_of_the_paper_sign():
    """ISS+HC / FF+HC: about the same, within 50 % (Table 4: 1.55 / 1.53); a ratio below 1 passes the claim
    but is printed as a reversal of Table 4's sign (it was hidden inside |ratio - 1| <= 0.5)."""
    from piezorun.experiments.table4 import claims

    rms = {"ff": 25e-9, "ff_hc": 1.6e-9, "iss": 4.6e-9, "iss_hc": 1.2e-9}
    line = [c for c in claims(rms) if c[0].startswith("ISS+HC")][0]
    assert line[1] and "REVERSED" in line[2] and line[2].startswith("0.75")
    rms["iss_hc"] = 1.62e-9
    line = [c for c in claims(rms) if c[0].startswith("ISS+HC")][0]
    assert line[1] and "Table 4's sign" in line[2] and "REVERSED" not in line[2]
    rms["iss_hc"] = 2.5e-9
    assert not [c for c in claims(rms) if c[0].startswith("ISS+HC")][0][1]
    rms["iss_hc"] = 0.7e-9                                  # 0.44: more than 50 % better fails too
    assert not [c for c in claims(rms) if c[0].startswith("ISS+HC")][0][1]


def test_check_lists_every_calibration():
    """`piezorun check` lists the # CALIBRATION tags; the project's choices named in issue 23 are all tagged."""
    res = CliRunner().invoke(app, ["check", str(ROOT / "configs" / "table4.toml")])
    assert res.exit_code == 0, res.output
    listed = res.output.split("calibrations (")[1]
    for key in ("daq.reconstruction.cutoff_hz", "daq.anti_aliasing.cutoff_hz", "amplifier.bandwidth_hz",
                "sensors.interferometer.noise_density", "sensors.interferometer.bias_random_walk",
                "sensors.current.bias", "observer.q_x2", "observer.q_x1b", "identification.forgetting",
                "identification.R0", "identification.initial_error", "experiment.computation_delay",
                "hysteresis.U_star", "daq.sample_rate_hz", "reference.amplitude", "iss.varsigma_ratio",
                "iss.bias_crossover_hz", "(code): the projection box",
                # the project's choices the first list missed (issue 23 audit): the scan's frequency and offset,
                # the ISS's two bandwidths, the observer's zero Q entries, the quiet segment, the plant grid
                "reference.offset", "reference.frequency_hz", "iss.disturbance_bandwidth_hz",
                "iss.position_crossover_hz", "observer.q_x1", "observer.q_qb", "experiment.quiet", "daq.substeps"):
        assert f"  {key}" in listed, key


def test_section_9_mechanism_on_its_numbers(table):
    """The paper's section 9: a 1 % estimate error 'typically lead[s] to poor velocity estimation, which
    again produced a poor reproduction of the time derivative of the control signal'. On ci_short the 1 %
    error degrades FF+HC and ISS+HC more than 2x, but the velocity estimate's error does not grow (within
    10 %) and the du/dt sign mismatch stays below 0.1 %: the degradation is the offset / static-gain terms
    of the orthogonal decomposition, not the paper's mechanism (README, Section 9)."""
    from piezorun.experiments.section9 import of_result
    from piezorun.experiments.table4 import _du_sign_mismatch, _velocity_error

    run, _ = table
    by = {r.scenario.name: r for r in run.study}
    for key in ("ff_hc", "iss_hc"):
        a, b = by[f"{key}_exact"], by[f"{key}_err"]
        assert b.rms > 2 * a.rms
        assert _velocity_error(b) < 1.1 * _velocity_error(a), key
        assert _du_sign_mismatch(b) < 0.1 and _du_sign_mismatch(a) < 0.1, key
        da, db = of_result(a), of_result(b)
        inc = db.rms**2 - da.rms**2
        static = (db.offset_rms**2 - da.offset_rms**2) + (db.gain_rms**2 - da.gain_rms**2)
        assert static > 0.8 * inc, key


def test_a_digested_result_gives_the_numbers_of_the_whole_one(short):
    """table4.digest drops the log (ScenarioResult.slim) after computing what the tables and figures read:
    every such number equals the one computed from the whole result, and the log is gone (what a 10 s
    scan's six results no longer hold until the end)."""
    from dataclasses import replace

    from piezorun.experiments.section9 import of_result
    from piezorun.experiments.table4 import (CLAMP_SIGNALS, FINALS, TABLE_SIGNALS, _loop, clamp_counts, digest,
                                             lab_columns, latency_table, summary_table)
    from piezorun.experiments.fig3 import LOOP_SIGNALS

    d = short.model_dump()
    d["reference"]["duration"] = 0.3
    d["experiment"]["warmup"] = 0.1
    cfg = config.from_dict(d)
    f = cfg.reference.frequency_hz
    whole = run_scenario(cfg, by_name("ff_hc"), keep=TABLE_SIGNALS + CLAMP_SIGNALS + LOOP_SIGNALS, finals=FINALS)
    fresh = lambda: replace(whole, derived={})   # noqa: E731 - nothing memoised: computed from the log
    slim = digest(cfg, replace(whole, derived={}))
    assert slim.log.size == 0 and not slim.columns
    with pytest.raises(KeyError):
        slim.signal("error")
    assert clamp_counts(slim) == clamp_counts(fresh()) and clamp_counts(slim)[0] > 0
    assert lab_columns(slim) == lab_columns(fresh())
    for s in ("error", "error_measured"):
        assert of_result(slim, s) == of_result(fresh(), s)
    assert summary_table(cfg, [slim]).equals(summary_table(cfg, [fresh()]))
    assert latency_table(cfg, [slim])[0].equals(latency_table(cfg, [fresh()])[0])
    for a, b in zip(_loop(slim, f), _loop(fresh(), f)):
        np.testing.assert_array_equal(a, b)
    figure, full = slim.derived["shown"], fresh()
    w = full.t >= full.t[-1] - 2.0 / f       # what io/figures.time_series draws of the whole result
    v = figure.t >= figure.t[-1] - 2.0 / f   # ... and of the digested one's rows
    np.testing.assert_array_equal(figure.t[v], full.t[w])
    for n in ("yr", "x1", "error"):
        np.testing.assert_array_equal(figure.signal(n)[v], full.signal(n)[w])


def test_a_claim_failing_on_the_lab_proxy_gives_its_cause_in_numbers():
    """Issue 23 item 1: where a claim fails on the proxy, summary.md gives the cause in numbers. A stage whose
    true errors pass FF/(FF+HC) >= 10 (24 / 1.5 nm) under an interferometer bias walk of 5 nm (the proxy reads
    FF+HC ~5.2 nm): the lab line fails and says the true position PASSes, with FF+HC's walk and true parts."""
    from piezorun.experiments.runner import ScenarioResult
    from piezorun.experiments.table4 import claim_lines, lab_causes

    n = 4000
    t = np.arange(n) * 1e-4
    sq = np.sign(np.sin(2 * np.pi * 10 * t))             # an error of the scan's shape (a lag on a triangle)
    walk = 5e-9 * np.sign(np.cos(2 * np.pi * 10 * t))     # RMS 5 nm, mean 0, orthogonal to the error: the bias walk
    out = []
    for name, amp in (("ff", 24e-9), ("ff_hc", 1.5e-9), ("iss", 5e-9), ("iss_hc", 1.4e-9)):
        e = amp * sq
        log = np.stack([e, e + walk, walk], axis=1)
        out.append(ScenarioResult(scenario=by_name(name), t=t, log=log, window=np.ones(n, bool), status="ok",
                                  columns={"error": 0, "error_measured": 1, "x1b_true": 2}))
    lab = claim_lines(out, "lab")
    line = [x for x in lab if "FF / (FF+HC)" in x][0]
    assert line.startswith("fail:") and "on the true position 16: PASS" in line, line
    assert "ff_hc 5.22 (true 1.5, walk 5, rest " in line, line   # sqrt(1.5^2 + 5^2): the walk is the cause
    assert [x for x in lab if "ordering" in x][0].startswith("pass:")
    # the centred proxy: the walk without its window mean (here the same: its mean is 0)
    cause = [x for x in lab_causes(out, "lab_centred") if x.startswith("ff_hc:")][0]
    assert "lab centred 5.219 nm: true 1.5, bias walk since the quiet segment 5," in cause, cause


def test_lab_parts_survive_the_digest(table):
    """run_table4 keeps each result without its log (table4.digest): the proxies' parts summary.md prints,
    the centred ones included, are computed before the log goes (a 20 kHz rerun of table4.toml printed
    nan for every centred part before)."""
    from piezorun.experiments.table4 import lab_causes

    run, _ = table
    for q in ("lab", "lab_centred"):
        lines = lab_causes(run.results, q)
        assert len(lines) == len(run.results) and not any("nan" in x for x in lines), lines
