"""A scenario whose run inputs equal an earlier one's is run once (issue 24 item 3): iss_hc_preview at
50 kHz, whose preview is 0 samples (latency.preview), is iss_hc bit for bit; with a preview of one or more
samples both run."""

import json

import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.cli.main import app
from piezorun.experiments import table4
from piezorun.experiments.latency import preview
from piezorun.experiments.rates import at_rate
from piezorun.experiments.runner import run_inputs, run_scenario, scenario_errors
from piezorun.experiments.scenarios import by_name
from piezorun.io.outdir import listing

from .conftest import ROOT


def _tiny(rate=None):
    d = config.load(ROOT / "configs" / "ci_short.toml").model_dump()
    d["reference"]["duration"], d["experiment"]["warmup"] = 0.2, 0.1
    cfg = config.from_dict(d)
    return at_rate(cfg, rate) if rate else cfg


def _same_bits(a, b):
    return a.t.tobytes() == b.t.tobytes() and a.log.tobytes() == b.log.tobytes()


def test_a_preview_of_0_samples_runs_bit_for_bit_as_without_it():
    """Run apart, every signal of every sample of iss_hc_preview at 50 kHz equals iss_hc's bit for bit
    (nan included); ff_hc_preview (4 samples ahead) differs from ff_hc, and its run inputs say so."""
    cfg = _tiny()
    assert preview(cfg, True) == 0.0 and preview(cfg, False) > 0.0
    err = scenario_errors(cfg)
    run = {n: run_scenario(cfg, by_name(n), errors=err) for n in ("iss_hc", "iss_hc_preview", "ff_hc", "ff_hc_preview")}
    assert run_inputs(cfg, by_name("iss_hc")) == run_inputs(cfg, by_name("iss_hc_preview"))
    assert _same_bits(run["iss_hc"], run["iss_hc_preview"]) and run["iss_hc"].status == "ok"
    assert run_inputs(cfg, by_name("ff_hc")) != run_inputs(cfg, by_name("ff_hc_preview"))
    assert not _same_bits(run["ff_hc"], run["ff_hc_preview"])
    # the run inputs tell the scenarios of Table 4 apart
    assert run_inputs(cfg, by_name("iss_hc")) != run_inputs(cfg, by_name("ff_hc"))
    assert run_inputs(cfg, by_name("iss_hc")) != run_inputs(cfg, by_name("iss"))


def _counted(monkeypatch):
    calls = []
    real = table4.run_scenario

    def counting(cfg, scenario, **kw):
        calls.append(scenario.name)
        return real(cfg, scenario, **kw)
    monkeypatch.setattr(table4, "run_scenario", counting)
    return calls


def test_run_table4_runs_and_records_an_identical_run_once(tmp_path, monkeypatch):
    """At 50 kHz: iss_hc_preview is not run again; its row holds the numbers of its own run apart; one
    pair of recordings, and the manifest sends `view -s iss_hc_preview` to iss_hc's."""
    cfg = _tiny()
    calls = _counted(monkeypatch)
    run = table4.run_table4(cfg, tmp_path, scenarios=[by_name("iss_hc"), by_name("iss_hc_preview")], study=False,
                            figures=False)
    assert calls == ["iss_hc"] and run.same_run == {"iss_hc_preview": "iss_hc"}
    a, b = run.results
    assert (a.scenario.name, b.scenario.name) == ("iss_hc", "iss_hc_preview")
    apart = run_scenario(cfg, by_name("iss_hc_preview"), errors=scenario_errors(cfg))
    assert b.rms == apart.rms == a.rms and b.rms_measured == apart.rms_measured
    assert b.final("alpha_hat") == float(apart.signal("alpha_hat")[-1])
    rows = {r["scenario"]: r for r in table4.summary_rows(cfg, run.results)}
    assert rows["iss_hc_preview"]["label"] == by_name("iss_hc_preview").label
    # Table 4's value is iss_hc's only
    own = ("scenario", "label", "paper_rms_nm", "ratio_to_paper", "measured_ratio_to_paper")
    assert {k: v for k, v in rows["iss_hc_preview"].items() if k not in own} == \
        {k: v for k, v in rows["iss_hc"].items() if k not in own}
    assert sorted(p.name for p in tmp_path.glob("*.rrd")) + sorted(p.name for p in tmp_path.glob("*.mcap")) == \
        ["iss_hc.rrd", "iss_hc.mcap"]
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["same_run"] == {"iss_hc_preview": "iss_hc"} and m["status"] == "complete"
    files, notes = listing(tmp_path, ".rrd", "iss_hc_preview")
    assert files == [tmp_path / "iss_hc.rrd"] and "same run as iss_hc" in notes[0]
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = CliRunner().invoke(app, ["view", str(tmp_path), "-s", "iss_hc_preview"])
    assert r.exit_code == 0 and f"rerun {tmp_path / 'iss_hc.rrd'}" in r.stdout, r.output


def test_a_preview_of_one_sample_runs_both(tmp_path, monkeypatch):
    """At 20 kHz the ISS's preview is one sample: both rows run, each with its own recordings."""
    cfg = _tiny(20_000.0)
    assert preview(cfg, True) == pytest.approx(1 / 20_000.0)
    calls = _counted(monkeypatch)
    run = table4.run_table4(cfg, tmp_path, scenarios=[by_name("iss_hc"), by_name("iss_hc_preview")], study=False,
                            figures=False)
    assert calls == ["iss_hc", "iss_hc_preview"] and run.same_run == {}
    assert run.results[0].rms != run.results[1].rms
    assert "same_run" not in json.loads((tmp_path / "manifest.json").read_text())
    assert {p.name for p in tmp_path.glob("*.mcap")} == {"iss_hc.mcap", "iss_hc_preview.mcap"}


def test_a_recording_of_its_own_ends_the_manifests_same_run(tmp_path):
    """A later run of the same config that records iss_hc_preview itself: the manifest no longer sends it
    to iss_hc's recordings."""
    cfg = _tiny()
    table4.run_table4(cfg, tmp_path, scenarios=[by_name("iss_hc"), by_name("iss_hc_preview")], study=False,
                      figures=False)
    table4.run_table4(cfg, tmp_path, scenarios=[by_name("iss_hc_preview")], study=False, figures=False)
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert "same_run" not in m and "iss_hc_preview.rrd" in m["files"] and "iss_hc.rrd" in m["files"]
    assert listing(tmp_path, ".rrd", "iss_hc_preview")[0] == [tmp_path / "iss_hc_preview.rrd"]
