"""The preview rows at 20 kHz (issue 15): the reference slope the board holds over a sample, the ISS+HC
preview that no longer biases the identification, and the paper's claims per rate in a sweep summary."""

import math

import numpy as np
import pandas as pd
import pytest

from piezorun import config
from piezorun.control.reference import scan
from piezorun.experiments.latency import budget, preview
from piezorun.experiments.rates import at_rate
from piezorun.experiments.runner import reference_slope, run_scenario, scenario_errors
from piezorun.experiments.scenarios import RUN, by_name
from piezorun.experiments.sweep import claim_lines, claims_table
from piezorun.experiments.table4 import claims

from .conftest import ROOT

A, OFF, F = 0.5e-6, 0.7e-6, 10.0


@pytest.mark.parametrize("fs", (50_000.0, 20_000.0, 10_000.0))
@pytest.mark.parametrize("lead_samples", (-1, 0, 1, 2))
def test_the_held_slope_is_the_slope_of_the_coming_sample(fs, lead_samples):
    """Over [t_k, t_k + T] the board integrates y_r as a ramp of the slope it holds: that slope must be
    the one y_r actually has there, at every corner too (scan(t + lead) alone puts some corner samples
    on the old piece by rounding)."""
    T = 1.0 / fs
    t = np.arange(int(0.6 * fs)) * T + lead_samples * T
    y = scan(t, A, OFF, F)[0]
    dy = reference_slope(t, T, A, OFF, F)
    actual = np.diff(y) / T
    assert np.allclose(dy[:-1], actual, rtol=1e-6, atol=1e-9)


@pytest.fixture(scope="module")
def at20():
    cfg = at_rate(config.load(ROOT / "configs" / "ci_short.toml"), 20_000.0)
    err = scenario_errors(cfg)
    return cfg, {s.name: run_scenario(cfg, s, errors=err, keep=("error", "error_measured"), finals=("alpha_hat",))
                 for s in RUN}


def test_iss_hc_preview_keeps_the_identification_and_gains_at_20khz(at20):
    """The cause of the dropped row (true error 3.1 nm against 1.1 without preview): the old slope at a
    corner made u overshoot it for a sample; alpha_hat went 3.6 % off, the observer's position 3 nm.
    Now the preview's estimates converge as without it, and its true and measured errors are lower."""
    cfg, r = at20
    a, p = r["iss_hc"], r["iss_hc_preview"]
    for x in (a, p):
        assert abs(x.final("alpha_hat") / x.truth["alpha_hat"] - 1) < 0.015, x.scenario.name
    assert p.rms < a.rms and p.rms_measured < a.rms_measured
    # the ISS's preview is the chain's latency less what its reduced model anticipates: one sample here,
    # the feedforward's two; at 50 kHz the ISS already leads and gets none (a preview never delays)
    T = 1.0 / cfg.daq.sample_rate_hz
    assert preview(cfg, True) == pytest.approx(T) and preview(cfg, False) == pytest.approx(2 * T)
    assert budget(cfg, True).true > 0
    c50 = at_rate(cfg, 50_000.0)
    assert budget(c50, True).true < 0 and preview(c50, True) == 0.0 and preview(c50, False) == pytest.approx(4 / 50e3)


def test_the_paper_claims_at_20khz_with_preview(at20):
    """On the lab proxy (interferometer zeroed over the quiet segment) with the preview rows in place of
    FF+HC and ISS+HC at 20 kHz: every claim holds (ISS+HC preview 0.89x FF+HC preview: Table 4's sign
    reversed, printed as such); as the paper describes them FF/(FF+HC) does not reach 10 (the chain's latency,
    151 us: 7.5), with preview it does (11.7). On the true position the preview rows give the paper's
    sign (1.49)."""
    _, r = at20
    lab = {n: x.rms_measured for n, x in r.items()}
    pre = claims(lab, preview=True)
    failed = [name for name, ok, _ in pre if not ok]
    assert len(pre) == 7 and failed == [] and "REVERSED" in pre[2][2], pre
    assert lab["ff"] / lab["ff_hc"] < 10 <= lab["ff"] / lab["ff_hc_preview"]
    true = {n: x.rms for n, x in r.items()}
    assert claims(true, preview=True)[2][1]


def test_a_sweep_summary_checks_the_claims_per_point():
    """claims_table/claim_lines on a sweep summary: one verdict per point and claim set, with numbers."""
    rows = []
    # ISS+HC about the same as FF+HC (within 50 %), its sign printed (tests/test_table4.py)
    vals = {50e3: (25.0, 2.2, 5.2, 2.3, 1.2, 1.5), 10e3: (28.0, 5.5, 8.4, 5.7, 1.7, 2.0)}
    for fs, v in vals.items():
        for name, x in zip(("ff", "ff_hc", "iss", "iss_hc", "ff_hc_preview", "iss_hc_preview"), v):
            rows.append({"scenario": name, "daq.sample_rate_hz": fs, "cases": 1, "failed": 0, "rms_mean_nm": x,
                         "rms_std_nm": math.nan, "rms_median_nm": x, "rms_p2.5_nm": x, "rms_p97.5_nm": x,
                         "rms_measured_mean_nm": x, "rms_measured_std_nm": math.nan})
    t = claims_table(pd.DataFrame(rows))
    assert len(t) == 2 * 2 * 2 * 7
    lines = claim_lines(t)
    assert len(lines) == 8   # points x claim sets x positions (true, lab)
    by = {ln.split("]")[0]: ln for ln in lines}
    for pos in ("true", "lab"):
        assert by[f"PASS [daq.sample_rate_hz = 50000; paper, {pos}"]
        assert "FAIL FF / (FF+HC) >= 10" in by[f"FAIL [daq.sample_rate_hz = 10000; paper, {pos}"]
        assert "(5.09)" in by[f"FAIL [daq.sample_rate_hz = 10000; paper, {pos}"]
        assert by[f"PASS [daq.sample_rate_hz = 10000; preview, {pos}"]
    assert claims_table(pd.DataFrame(rows[:3])).empty


def test_summarize_writes_the_claims_beside_the_summary(tmp_path):
    """summarize (the sweep's tables): claims.csv/md per point, and the verdict lines in summary.md."""
    from piezorun.experiments.sweep import summarize

    rows = []
    for seed in (1, 2):
        for name, x in zip(("ff", "ff_hc", "iss", "iss_hc"), (25.0, 2.2 + 0.1 * seed, 5.2, 2.4)):
            rows.append({"case": f"c{seed}", "axis:daq.sample_rate_hz": 50e3, "seed": seed, "scenario": name,
                         "status": "ok", "error": "", "rms_nm": x, "rms_measured_nm": x})
    summarize(pd.DataFrame(rows), tmp_path)
    claims_csv = pd.read_csv(tmp_path / "claims.csv")
    assert set(claims_csv["claims"]) == {"paper"} and (claims_csv["result"] == "PASS").all()
    # FF / (FF+HC) on the mean over seeds: 25 / 2.35
    assert claims_csv[claims_csv["claim"].str.startswith("FF /")]["detail"].iloc[0] == "10.6"
    md = (tmp_path / "summary.md").read_text()
    assert "- PASS [daq.sample_rate_hz = 50000; paper, lab]" in md
