"""Low-rate records (issue 22 item 4): quasi-static records down to 1 Hz sampling are read and fitted
with the mechanics not identified.

A PNZT-like creep hold at 3.6 Hz (1400 s; a step and a partial return), seeded: x = 80 nm/V u plus two
first-order creep lags (30 s, 300 s; 3 and 5 nm/V), 0.5 nm noise. The mode cannot be resolved at
3.6 Hz (0.45 fs = 1.6 Hz, below the 20 Hz floor of a first resonance): the fit is quasi-static, the
resonance and damping are named not identified, and the creep (the lags, well inside the record) is
found with the residual near the noise floor.
"""

import json

import numpy as np
import pytest
from scipy.signal import lfilter
from typer.testing import CliRunner

from piezorun.analysis.diagnose import decision as dc
from piezorun.analysis.measured import MIN_RATE_HZ, read_run, write_csv
from piezorun.cli.main import app


def creep_hold(fs=3.6, seconds=1400.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(seconds * fs))) / fs
    u = np.where(t < 20, 0.0, 100.0)
    u = np.where(t > 700, 50.0, u)
    x = 80e-9 * u
    for tau, g in ((30.0, 3e-9), (300.0, 5e-9)):
        a = np.exp(-1 / (fs * tau))
        x = x + lfilter([g * (1 - a)], [1, -a], u)
    return t, u, x + 0.5e-9 * rng.standard_normal(len(t))


def test_one_hertz_is_the_floor():
    assert MIN_RATE_HZ == 1.0


def test_creep_hold_at_3_6_hz_read_and_checked(tmp_path):
    t, u, x = creep_hold()
    p = tmp_path / "hold.csv"
    write_csv(p, {"t": t, "u": u, "x": x})
    run = read_run(p, check=True)
    assert run.fs == pytest.approx(3.6, rel=1e-9) and len(run.u) == 5040


def test_creep_hold_diagnosed_quasi_static_with_the_mechanics_not_identified(tmp_path):
    t, u, x = creep_hold()
    p = tmp_path / "hold.csv"
    write_csv(p, {"t": t, "u": u, "x": x})
    r = CliRunner().invoke(app, ["diagnose", str(p), "--out", str(tmp_path / "d"), "--no-record"])
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "d" / "diagnosis.json").read_text())
    assert d["model"] == "quasi_static" and d["sample_rate_hz"] == pytest.approx(3.6)
    assert "resonance_hz" in d["not_identified"] and "zeta" in d["not_identified"]
    assert d["effect"] == "creep"
    # the floor is the record's 0.5 nm noise (measured 0.5055 nm; 0.544 nm before it was re-estimated on
    # the first round's fits: the nominal's 119 nm misfit had entered its first differences)
    assert d["noise_rms"] == pytest.approx(0.5e-9, rel=0.1)
    # the creep fit leaves 0.6125 nm, 1.22 x the noise (not traced: the bank's elements sit at 31.6 / 316 s,
    # the lags at 30 / 300 s), within what the tool calls consistent with the noise
    assert d["residual_rms_after"] < dc.NOISE_FACTOR_OK * 0.5e-9
