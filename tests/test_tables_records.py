"""io/tables.Records: the Table 4 tables without pandas, byte for byte what pandas writes of the same rows
(pandas is the reference: `to_csv(index=False, na_rep="", lineterminator="\\n", float_format="%.8g")`)."""

import math

import numpy as np
import pandas as pd
import pytest

from piezorun.io.tables import Records, write_table

ROWS = [
    {"scenario": "ff", "label": 'FF, "plain"', "status": "ok", "rms_nm": 24.51605722084623, "ratio": 1.0,
     "count": 7, "mixed": 3, "flag": True, "np_flag": np.bool_(False), "np_float": np.float64(1e-320),
     "np_int": np.int64(20260101), "missing": None, "message": "", "big": 1.2345678901234e30, "neg": -0.0},
    {"scenario": "iss_hc", "label": "ISS+HC\nsecond line", "status": "diverged", "rms_nm": math.nan,
     "ratio": math.inf, "count": 7, "mixed": 2.5, "flag": False, "np_flag": np.bool_(True),
     "np_float": np.float64(-3.25), "np_int": np.int64(-1), "missing": None, "message": "scenario 'x' diverged, at t",
     "big": 1e-5, "neg": 123456789.0},
]


def _both(tmp_path, records, frame, **kw):
    write_table(records, tmp_path / "a.csv", tmp_path / "a.md", **kw)
    write_table(frame, tmp_path / "b.csv", tmp_path / "b.md", **kw)
    return [(tmp_path / f"{x}.{ext}").read_bytes() for ext in ("csv", "md") for x in "ab"]


def test_records_write_what_pandas_writes_of_the_same_dicts(tmp_path):
    a_csv, b_csv, a_md, b_md = _both(tmp_path, Records.from_dicts(ROWS), pd.DataFrame(ROWS), title="T",
                                     notes=["n"])
    assert a_csv == b_csv
    assert a_md == b_md
    text = a_csv.decode()
    assert "24.516057," in text and '"FF, ""plain"""' in text and ",inf," in text   # 8 digits, csv quoting
    assert "nan" not in text.lower()


def test_records_write_what_pandas_writes_of_the_same_rows(tmp_path):
    cols = list(ROWS[0])
    rows = [[r[c] for c in cols] for r in ROWS]
    md = {"scenario": "scenario", "rms_nm": "RMS [nm]", "count": "n", "mixed": "mixed", "flag": "flag",
          "missing": "missing", "message": "message"}
    a_csv, b_csv, a_md, b_md = _both(tmp_path, Records.from_rows(rows, cols), pd.DataFrame(rows, columns=cols),
                                     md_columns=md, digits=3)
    assert a_csv == b_csv and a_md == b_md


@pytest.mark.parametrize("column", [[1, 2], [1, math.nan], [1.5, None], ["a", None], [True, 1], [None, None]])
def test_a_column_takes_the_kind_pandas_gives_it(tmp_path, column):
    """A column's dtype decides its text (int 1 against float 1 -> "1" both, but 1.5 -> "1.5"; a missing
    value turns integers into floats; booleans among numbers stay objects)."""
    rows = [{"x": v, "s": "k"} for v in column]
    a_csv, b_csv, a_md, b_md = _both(tmp_path, Records.from_dicts(rows), pd.DataFrame(rows))
    assert a_csv == b_csv and a_md == b_md
