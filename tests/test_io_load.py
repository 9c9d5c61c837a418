"""piezorun.load and export: a recording reaches a DataFrame (and Parquet / CSV) in one call."""

import numpy as np
import pandas as pd
import pytest

import piezorun
from piezorun import config
from piezorun.experiments.fig3 import voltage_charge_loop
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.io import signals as sig
from piezorun.io.load import LoadError, export
from piezorun.io.recorder import ScenarioRecorder

from .conftest import ROOT


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("load")
    d = config.load(ROOT / "configs" / "ci_short.toml").model_dump()
    d["reference"]["duration"] = 0.2
    d["experiment"]["warmup"] = 0.1
    cfg = config.from_dict(d)
    rec = ScenarioRecorder(out, cfg, "ff_hc")
    res = run_scenario(cfg, by_name("ff_hc"), sink=rec, chunk=0.03)
    return res, rec.finish(voltage_charge_loop(res, cfg.reference.frequency_hz))


def test_load_mcap_and_rrd_give_the_same_frame_in_si(recorded):
    res, paths = recorded
    a, b = piezorun.load(paths["mcap"]), piezorun.load(paths["rrd"])
    assert list(a.columns) == list(b.columns) == ["t", *sig.NAMES]
    tab = sig.table(res.log, res.truth)
    np.testing.assert_array_equal(a["t"].to_numpy(), res.t)
    np.testing.assert_array_equal(a[list(sig.NAMES)].to_numpy(), tab)
    np.testing.assert_allclose(b[list(sig.NAMES)].to_numpy(), tab, rtol=5e-16, atol=0)
    np.testing.assert_allclose(b["t"].to_numpy(), res.t, rtol=1e-12, atol=1e-15)
    assert a.attrs["units"]["x1"] == b.attrs["units"]["x1"] == "m" and b.attrs["units"]["t"] == "s"


def test_export_parquet_and_csv_read_back(recorded, tmp_path):
    _, paths = recorded
    df = piezorun.load(paths["mcap"])
    pq = export(paths["mcap"], to="parquet", out=tmp_path / "x.parquet")
    back = pd.read_parquet(pq)
    pd.testing.assert_frame_equal(back, df, check_like=False)
    import json

    import pyarrow.parquet as pqm

    assert json.loads(pqm.read_schema(pq).metadata[b"piezorun.units"])["q"] == "C"
    csv = export(paths["rrd"], to="csv", out=tmp_path / "x.csv")
    c = pd.read_csv(csv)
    assert c.columns[0] == "t [s]" and "x1 [m]" in c.columns
    np.testing.assert_array_equal(c["x1 [m]"].to_numpy(), piezorun.load(paths["rrd"])["x1"].to_numpy())
    assert export(paths["mcap"], to="csv") == paths["mcap"].with_suffix(".csv")


def test_load_refuses_what_it_cannot_read_in_one_line(recorded, tmp_path):
    _, paths = recorded
    raw = paths["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(LoadError, match="truncated"):
        piezorun.load(cut)
    with pytest.raises(LoadError, match="unknown recording type"):
        piezorun.load(tmp_path.joinpath("a.txt").write_text("x") and tmp_path / "a.txt")
    with pytest.raises(LoadError, match="no such file"):
        piezorun.load(tmp_path / "none.mcap")
    with pytest.raises(LoadError, match="not a format"):
        export(paths["mcap"], to="xlsx")
