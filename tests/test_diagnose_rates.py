"""Records at low and at different sample rates (issue 22 item 4): a record sampled below 2.5 x the
20 Hz floor of the first-resonance search is fitted quasi-static with a plain reason (no library
message), and several records of one unit at different rates share its parameters, each simulated
at its own sample time. Seeded simulations of known stages (tests/synthetic_stages.py)."""

import warnings

import pytest

from piezorun.analysis.diagnose import diagnose
from piezorun.analysis.measured import read_run, write_csv
from piezorun.experiments.simulate import simulate_run

from .synthetic_stages import stage_config

STAGE = {"f1": 1500.0, "zeta": 0.03, "gain": 1.0, "duhem": [1.0, 1.0, 1.0]}


def _decimated(tmp_path, fs_out: float, fs_sim: float = 1000.0, drive: str = "sine_0.1hz", seed: int = 3):
    """A slow sine simulated at fs_sim (the config's floor is 1 kHz) and kept every fs_sim / fs_out-th
    sample: what a slow tester records (white sensor noise stays white)."""
    cols, truth = simulate_run(stage_config(STAGE, fs=fs_sim, drive=drive, current=False, scale=0.5, seed=seed))
    step = int(round(fs_sim / fs_out))
    path = tmp_path / f"low_{fs_out:g}.csv"
    write_csv(path, {k: v[::step] for k, v in cols.items()})
    return path, truth


@pytest.mark.parametrize("fs", [25.0, 40.0])
def test_record_below_the_resonance_search_is_quasi_static_without_a_library_message(tmp_path, capfd, fs):
    path, _ = _decimated(tmp_path, fs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # a leaked RuntimeWarning / OptimizeWarning fails the test
        d = diagnose(read_run(path))
    assert d.model == "quasi_static"
    # 0.45 fs and fs / 2.5 are both under the 20 Hz floor: the dynamic fit is not tried
    assert "resolves no first resonance" in d.model_reason, d.model_reason
    assert "bound must be" not in d.model_reason and "failed" not in d.model_reason, d.model_reason
    assert "resonance_hz" in d.not_identified and "zeta" in d.not_identified
    assert d.verdict == "none", d.reason              # a unit without any effect
    out, err = capfd.readouterr()
    assert err == "", err


def _pair(tmp_path, effect=None, stages=(STAGE, STAGE), rates=(10000.0, 2000.0)):
    """Records of one unit (the config's own parameters in both: spread 0) at two rates: the shipped
    mixed drive at rates[0], a 5 Hz triangle at rates[1]."""
    from piezorun import config

    runs, truths = [], []
    for k, (st, fs, drive) in enumerate(zip(stages, rates, ("mixed", "triangle_5hz"))):
        # scale 0.25 (a 3.5 s mixed record, a 1 s triangle; was 0.5): the same assertions in half the time
        d = stage_config(st, fs=fs, drive=drive, scale=0.25, seed=40 + k, current=False, effect=effect).model_dump()
        d["measurement"]["spread"] = 0.0
        cols, truth = simulate_run(config.from_dict(d))
        write_csv(tmp_path / f"r{k}.csv", cols)
        runs.append(read_run(tmp_path / f"r{k}.csv"))
        truths.append(truth)
    return runs, truths


def test_records_at_different_rates_share_the_parameters_of_one_unit(tmp_path):
    from .synthetic_stages import fitted_values, truth_values

    runs, (truth, _) = _pair(tmp_path)
    assert runs[0].T != runs[1].T
    res = diagnose(*runs)        # refused before (one sample rate for all records)
    assert [r.sample_rate_hz for r in res.records] == [10000.0, 2000.0]
    assert res.model == "dynamic"                   # the 10 kHz record resolves the 1.5 kHz mode
    want, got = truth_values(truth), fitted_values(res.nominal)
    for k, v in want.items():                       # the single-record tolerance (test_diagnose.py)
        assert got[k] == pytest.approx(v, rel=0.02), k     # measured: all within 0.05 %
    assert res.verdict == "none", res.reason
    # the floor pooled over samples as the residual is (0.695 nm against an unweighted 0.552 nm before)
    assert res.residual_rms_before < 1.15 * res.noise_rms


def test_an_effect_in_records_at_different_rates_is_named_once(tmp_path):
    eff = {"name": "creep", "creep_gains": [0.026, 0.026], "creep_taus": [0.3, 2.5]}
    runs, _ = _pair(tmp_path, effect=eff)
    res = diagnose(*runs)
    assert [e.effect for e in res.effects] == ["creep"], res.reason
    for r in res.records:       # creep removes the excess of both records (6.5 -> 0.71 nm, 5.1 -> 0.32 nm)
        assert r.residual_rms_after < 0.2 * r.residual_rms_before
