"""Fuzz of measured-run CSV files against `piezorun diagnose` (issue 16).

The contract: exit 0 with finite results (the printed residuals, and diagnosis.json strict JSON
with finite numbers), or exit 2 with one line naming the file and no traceback; never an answer
on non-finite input. The base file is a short simulated run (0.26 s at 10 kHz of the shipped
measured-run unit, no effect); the CLI is called in-process. Cases that break the contract
today are marked xfail (strict=False) with the reason, so they pass once fixed.
"""

import gzip
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from piezorun import config
from piezorun.cli.main import app

from .conftest import ROOT

ROWS = 2600   # MIN_SAMPLES of analysis/measured.py is 500


@pytest.fixture(scope="module")
def base_csv(tmp_path_factory) -> str:
    from piezorun.analysis.measured import write_csv
    from piezorun.experiments.simulate import simulate_run

    d = config.load(ROOT / "configs" / "measured_run.toml").model_dump()
    d["measurement"]["excitation"] = [
        {"kind": "triangle", "amplitude_v": 20.0, "offset_v": 30.0, "frequency_hz": 20.0, "duration": 0.15},
        {"kind": "multisine", "amplitude_v": 2.0, "offset_v": 30.0, "f_min_hz": 20.0, "f_max_hz": 3000.0,
         "duration": 0.07},
    ]
    d["measurement"]["effect"] = {"name": "none"}
    cols, _ = simulate_run(config.from_dict(d))
    p = tmp_path_factory.mktemp("base") / "base.csv"
    write_csv(p, cols)
    text = p.read_text()
    assert text.startswith("t,u,x,i\n") and len(text.splitlines()) - 1 >= 2000
    return text


def _diagnose(tmp_path: Path, data: bytes | str, name: str = "run.csv"):
    p = tmp_path / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    out = tmp_path / "diag"
    res = CliRunner().invoke(app, ["diagnose", str(p), "--out", str(out), "--no-record"])
    return p, out, res


def _finite_json(path: Path):
    def bad_constant(name):
        raise AssertionError(f"{path}: {name} is not strict JSON")

    def walk(v):
        if isinstance(v, float):
            assert math.isfinite(v), path
        elif isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(json.loads(path.read_text(), parse_constant=bad_constant))


def assert_contract(p: Path, out: Path, res, expect: str = "either") -> str:
    """Exit 0 with finite results or exit 2 with one line; ``expect`` "refuse" or "accept" requires one."""
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    if expect == "accept":
        assert res.exit_code == 0, res.output
    if expect == "refuse" or res.exit_code != 0:
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.output.strip().splitlines() if not ln.startswith("warning: ")]
        assert len(lines) == 1 and lines[0].startswith(f"error: {p}"), res.output
        return lines[0]
    numbers = re.findall(r"(\S+) nm\b", res.output)     # residuals and noise floor [nm]
    assert numbers and all(math.isfinite(float(v)) for v in numbers), res.output
    _finite_json(out / "diagnosis.json")
    return res.output


def _table(text: str) -> tuple[str, np.ndarray]:
    lines = text.splitlines()
    return lines[0], np.array([[float(c) for c in ln.split(",")] for ln in lines[1:]])


def _write(header: str, a: np.ndarray) -> str:
    return header + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in a)


def _column(col: int, fn):
    def edit(text):
        header, a = _table(text)
        a[:, col] = fn(a[:, col])
        return _write(header, a)
    return edit


def _cell(row: int, col: int, token: str):
    def edit(text):
        lines = text.splitlines(keepends=True)
        cells = lines[row].rstrip("\n").split(",")
        cells[col] = token
        lines[row] = ",".join(cells) + "\n"
        return "".join(lines)
    return edit


T, U, X, I = range(4)

# (id, edit of the text, "refuse" / "accept" / "either", xfail reason or None)
CASES = [
    ("nan_cell", _cell(500, X, "nan"), "refuse", None),
    ("inf_cell", _cell(500, U, "inf"), "refuse", None),
    ("minus_inf_cell", _cell(7, I, "-inf"), "refuse", None),
    ("nan_time", _cell(9, T, "NaN"), "refuse", None),
    ("empty_cell", _cell(11, X, ""), "refuse", None),
    ("text_cell", _cell(13, U, "1.0V"), "refuse", None),
    ("short_row", lambda s: s.replace("\n", "\n0.5,1\n", 1), "refuse", None),
    ("missing_column", lambda s: s.replace("t,u,x,i", "t,u,y,i", 1), "refuse", None),
    ("too_short", lambda s: "\n".join(s.splitlines()[:400]) + "\n", "refuse", None),
    ("duplicate_row", lambda s: "\n".join((lambda ls: ls[:100] + [ls[99]] + ls[100:])(s.splitlines())) + "\n",
     "refuse", None),
    ("swapped_rows", lambda s: "\n".join((lambda ls: ls[:50] + [ls[51], ls[50]] + ls[52:])(s.splitlines())) + "\n",
     "refuse", None),
    ("header_only", lambda s: s.splitlines()[0] + "\n", "refuse", None),
    ("empty_file", lambda s: "", "refuse", None),
    ("binary", lambda s: b"\x00\xff\xfe" * 100, "refuse", None),
    ("corrupt_gzip", lambda s: gzip.compress(s.encode())[:200], "refuse", None),
    # what a lab's file may look like and must be read: gzip, CRLF, a comment, an extra column,
    # a subnormal and a negative zero (one case: each accepted file costs a full diagnosis)
    ("lab_file", lambda s: gzip.compress(("# lab run\r\n" + "\r\n".join(
        ln + (",temp" if k == 0 else ",21.5") for k, ln in enumerate(
            _cell(300, X, "1e-320")(_cell(301, U, "-0")(s)).splitlines())) + "\r\n").encode()), "accept", None),
    ("utf8_bom", lambda s: "\ufeff" + s, "accept", None),
    ("excel_quoted_header", lambda s: s.replace("t,u,x,i", '"t","u","x","i"', 1), "accept",
     None),
    ("epoch_time", _column(T, lambda t: t + 1.7e9), "accept",
     None),
    ("huge_values", _column(X, lambda x: x * 1e300), "refuse",
     None),
    ("dead_displacement_sensor", _column(X, lambda x: np.full_like(x, x[0])), "refuse",
     None),
    ("zero_input", _column(U, lambda u: np.zeros_like(u)), "refuse",
     None),
    # a dead current channel is dropped with a warning: the record is still diagnosed from x
    ("dead_current_channel", _column(I, lambda i: np.zeros_like(i)), "either",
     None),
    ("noise_only_displacement", _column(X, lambda x: np.random.default_rng(5).standard_normal(len(x)) * 1e-9), "refuse",
     None),
]


def _param(case):
    name, edit, expect, reason = case
    marks = [pytest.mark.xfail(strict=False, reason=reason)] if reason else []
    return pytest.param(edit, expect, id=name, marks=marks)


@pytest.mark.parametrize("edit,expect", [_param(c) for c in CASES])
def test_mutated_csv_gives_finite_results_or_one_line(tmp_path, base_csv, edit, expect):
    data = edit(base_csv)
    name = "run.csv.gz" if isinstance(data, bytes) and data[:2] == b"\x1f\x8b" else "run.csv"
    p, out, res = _diagnose(tmp_path, data, name)
    assert_contract(p, out, res, expect)


TOKENS = ["nan", "-nan", "inf", "-inf", "", " ", "abc", "1e400", "0x10", "1,5", '"1"', "--1", "1e",
          "\u2212" + "1"]


@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(cells=st.lists(st.tuples(st.integers(1, ROWS - 1), st.integers(0, 3), st.sampled_from(TOKENS)),
                      min_size=1, max_size=3))
def test_bad_cells_are_refused_with_one_line(tmp_path, base_csv, cells):
    """A non-numeric or non-finite cell anywhere (or a cell split by a comma) is refused by its row."""
    text = base_csv
    for row, col, token in cells:
        text = _cell(row, col, token)(text)
    p, out, res = _diagnose(tmp_path, text)
    line = assert_contract(p, out, res, "refuse")
    assert re.search(r": row \d+: ", line), line
