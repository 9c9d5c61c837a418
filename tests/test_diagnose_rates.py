"""Records at low and at different sample rates (issue 22 item 4): a record sampled below 2.5 x the
20 Hz floor of the first-resonance search is fitted quasi-static with a plain reason (no library
message), and several records of one unit at different rates share its parameters, each simulated
at its own sample time. Seeded simulations of known stages (tests/synthetic_stages.py)."""

import warnings

import numpy as np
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
