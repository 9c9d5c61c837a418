"""`piezorun diagnose` on a real record: an excerpt of the CubeSpec fine-steering mirror (tests/data/README.md).

Effects nobody declared, three piezos of which one is recorded as the input: the first resonance
must be found where the record's own frequency response puts it (scipy csd / welch here, with
another segment length than the tool's), not at a bound, and no degenerate candidate accepted.
"""

import json

import numpy as np
import pytest
from scipy import signal
from typer.testing import CliRunner

from piezorun.analysis.diagnosis import Diagnosis
from piezorun.analysis.measured import write_csv
from piezorun.cli.main import app

from .conftest import ROOT

FS = 6400.0


@pytest.fixture(scope="module")
def fsm(tmp_path_factory):
    u, x = np.load(ROOT / "tests" / "data" / "fsm_u0_y0_excerpt.npy")
    tmp = tmp_path_factory.mktemp("fsm")
    csv = tmp / "fsm.csv"
    write_csv(csv, {"t": np.arange(len(u)) / FS, "u": u, "x": x})
    r = CliRunner().invoke(app, ["diagnose", str(csv), "--out", str(tmp / "diag"), "--no-record"])
    assert r.exit_code == 0, r.output
    text = (tmp / "diag" / "diagnosis.json").read_text()
    return u, x, json.loads(text), Diagnosis.from_json(text)


def test_first_resonance_where_the_frequency_response_puts_it(fsm):
    u, x, _, diag = fsm
    f, Pux = signal.csd(u, x, fs=FS, nperseg=1024)
    _, Puu = signal.welch(u, fs=FS, nperseg=1024)
    band = (f > 100) & (f < 0.45 * FS)
    peak = f[band][np.argmax(np.abs(Pux / Puu)[band])]
    assert diag.model == "dynamic"
    assert diag.nominal.resonance_hz == pytest.approx(peak, rel=0.03)
    assert "resonance_hz" not in diag.at_bound and "zeta" not in diag.at_bound
    assert diag.first_look["method"] == "frequency_response"


def test_no_degenerate_candidate_accepted(fsm):
    _, _, d, diag = fsm
    assert diag.effect not in diag.rejected
    for c in d["candidates"]:
        assert (c["effect"] in diag.rejected) == bool(c["rejected"])
    assert diag.first_look["drive_periods_s"] == []     # a random-phase multisine has no drive period


def test_json_is_strict_and_round_trips(fsm):
    _, _, d, diag = fsm
    assert json.loads(diag.to_json()) == json.loads(Diagnosis.from_json(diag.to_json()).to_json())
    assert d["units"]["residual_rms_before"] == "m"
