"""Fuzz of config values (issue 16): nan, inf, huge, tiny, negative, zero, wrong types, strings.

`piezorun check` (and, for a bounded few, `piezorun run --no-record` on a short ci_short) either
exits 0 with finite results or exits 2 with one error line per problem (each naming the file and
the key) and no traceback. Examples are derandomized and bounded, so CI runs the same cases in
seconds; the CLI is called in-process (CliRunner).
"""

import csv
import math
import tempfile
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from piezorun.cli.main import app
from piezorun.experiments.scenarios import NAMES

from .conftest import DEFAULT
from .test_config import SHORT, set_value

NON_FINITE = ["nan", "-nan", "inf", "-inf", "+inf"]
EXTREME = ["1e308", "-1e308", "1.7976931348623157e308", "1e300", "5e-324", "-5e-324", "1e-300", "0", "0.0",
           "-0.0", "-1", "-1.0", "-1e-9", "9223372036854775807", "-9223372036854775808", "1180591620717411303424"]
WRONG_TYPE = ["true", "false", '"50000"', '"nan"', '""', '"1e9"', "[]", "[1.0, nan]", "{}", "{ a = 1 }",
              "1979-05-27", "07:32:00"]


def _leaves(table: dict, prefix: str = "") -> list[tuple[str, str, object]]:
    """(section, key, value) of every scalar of a parsed config ('' = top level)."""
    out = []
    for k, v in table.items():
        if isinstance(v, dict):
            out += _leaves(v, f"{prefix}.{k}" if prefix else k)
        elif not isinstance(v, list):
            out.append((prefix, k, v))
    return out


LEAVES = _leaves(tomllib.loads(DEFAULT.read_text()))
SHORT_LEAVES = _leaves(tomllib.loads(SHORT.read_text()))

literals = st.one_of(
    st.sampled_from(NON_FINITE),
    st.sampled_from(EXTREME),
    st.sampled_from(WRONG_TYPE),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(min_value=-(2**63), max_value=2**63 - 1).map(str),
    st.text(max_size=12).map(lambda s: '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'),
)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _refused_lines(res, path: Path) -> list[str]:
    lines = res.output.strip().splitlines()
    assert lines and lines[0].startswith("error: "), res.output
    lines = [line.removeprefix("error: ") for line in lines]   # "error: " on the first or on every line
    for line in lines:
        assert line.startswith(f"{path}: ") and line.count(": ") >= 2, res.output
    return lines


def _no_traceback(res) -> None:
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output


def _edit(base: str, edits) -> str:
    text = base
    for (section, key, _), literal in edits:
        text = set_value(text, section, key, literal)
    return text


@settings(max_examples=120, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(LEAVES), literals), min_size=1, max_size=3))
def test_check_is_finite_or_refuses_with_one_line_per_error(edits):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(_edit(DEFAULT.read_text(), edits))
        res = CliRunner().invoke(app, ["check", str(path)])
    _no_traceback(res)
    assert res.exit_code in (0, 2), res.output
    event(f"check exit {res.exit_code}")
    final = {(s, k): lit for (s, k, _), lit in edits}   # a later edit of a key wins
    # an oracle: a number field given a non-number or a non-finite value is refused by its key
    must_refuse = [f"{s}.{k}" if s else k for (s, k, v), lit in edits if final[(s, k)] == lit and _is_number(v)
                   and (lit in NON_FINITE or lit in WRONG_TYPE[:4] or lit.startswith('"'))]
    if res.exit_code == 2:
        lines = _refused_lines(res, path)
        named = [line.split(": ")[1] for line in lines]
        if named == ["not valid TOML"]:     # e.g. a control character in a string
            return
        for where in must_refuse:
            assert where in named or any(n.startswith(where + "[") for n in named), (where, res.output)
        return
    assert not must_refuse, res.output
    for line in _resolved_lines(res.output):
        value = [c for c in line.split("  ") if c.strip()][1]
        assert math.isfinite(float(value)), line


def _resolved_lines(output: str) -> list[str]:
    """check's resolved-parameter rows: after the 'valid' line, up to the list of calibrations."""
    rows = []
    for line in output.splitlines()[1:]:
        if line.startswith("calibrations"):
            break
        rows.append(line)
    return rows


NUMBERS = [(s, k, v) for s, k, v in LEAVES if _is_number(v)]
scales = st.sampled_from([0.0, -1.0, 1e-300, 1e-12, 1e-3, 0.5, 0.999, 1.001, 2.0, 1e3, 1e12, 1e300])


def _scaled(value, factor: float) -> str:
    new = value * factor
    if isinstance(value, int) and new == int(new):
        return repr(int(new))
    return repr(float(new))


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(NUMBERS), scales), min_size=1, max_size=3))
def test_check_of_finite_extremes_is_finite_or_refused(edits):
    """Finite but extreme values (scaled by 0, -1, 1e+-300, ...): valid ones resolve to finite numbers."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(_edit(DEFAULT.read_text(), [(leaf, _scaled(leaf[2], f)) for leaf, f in edits]))
        res = CliRunner().invoke(app, ["check", str(path)])
    _no_traceback(res)
    event(f"check exit {res.exit_code}")
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        _refused_lines(res, path)
        return
    for line in _resolved_lines(res.output):
        value = [c for c in line.split("  ") if c.strip()][1]
        assert math.isfinite(float(value)), line


# ---- a bounded few closed-loop runs ---------------------------------------------------------------

RUN_NUMBERS = [(s, k, v) for s, k, v in SHORT_LEAVES if _is_number(v) and s not in ("reference", "experiment")]
# finite values a user might mistype, and a few the validation must refuse
factors = st.sampled_from([0.0, -1.0, 1e-6, 0.1, 10.0, 1e6, 1e300])


def _short_text() -> str:
    text = SHORT.read_text()
    text = set_value(text, "reference", "duration", "0.2")   # two periods of the 10 Hz scan
    text = set_value(text, "experiment", "warmup", "0.1")
    return text


def _finite_table(path: Path) -> list[dict]:
    rows = list(csv.DictReader(path.open()))
    assert rows, path
    for row in rows:
        for col, cell in row.items():
            assert cell.strip().lower() not in ("nan", "inf", "-inf", "+inf"), (col, row)
        if row["status"] == "ok":
            for col in ("rms_nm", "rms_measured_nm"):
                assert row[col] != "" and math.isfinite(float(row[col])), (col, row)
    return rows


@settings(max_examples=6, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(leaf=st.sampled_from(RUN_NUMBERS), factor=factors)
def test_run_is_finite_or_refuses_with_one_line(leaf, factor):
    section, key, value = leaf
    literal = _scaled(value, factor)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(set_value(_short_text(), section, key, literal))
        out = Path(tmp) / "out"
        res = CliRunner().invoke(app, ["run", str(path), "--no-record", "--no-study", "--out", str(out)])
        _no_traceback(res)
        event(f"run exit {res.exit_code}")
        if res.exit_code == 2:
            assert len(_refused_lines(res, path)) == 1, res.output
            return
        # 0, or a non-zero code for FAILed Table 4 claims: the tables exist and hold finite numbers
        rows = _finite_table(out / "summary.csv")
        assert {r["scenario"] for r in rows} == set(NAMES)   # what `piezorun run` runs (scenarios.RUN)
        for line in res.output.splitlines():
            if " RMS " in line and line.strip().endswith(" um"):
                assert math.isfinite(float(line.split("RMS")[1].split()[0])), line


# ---- what `check` accepts runs to a result or one line (issue 25 item 1) --------------------------

DESIGN_NUMBERS = [(s, k, v) for s, k, v in SHORT_LEAVES if _is_number(v) and v != 0
                  and s.split(".")[0] in ("observer", "plant", "sensors", "amplifier", "daq", "iss")]
magnitudes = st.sampled_from([1e-300, 1e-30, 1e-10, 1e10, 1e30, 1e280])


@settings(max_examples=8, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(leaf=st.sampled_from(DESIGN_NUMBERS), factor=magnitudes)
def test_what_check_accepts_runs_or_is_one_line(leaf, factor):
    """A value scaled by decades that `check` accepts: `run` (a tiny one, the observer-based scenario)
    ends with a result (exit 0 or 1: saturated, diverged, a claim) or one error line naming the file
    (exit 2), never a traceback (observer.q_x2 = 1e30 raised LinAlgError through run)."""
    section, key, value = leaf
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(set_value(_short_text(), section, key, _scaled(value, factor)))
        if CliRunner().invoke(app, ["check", str(path)]).exit_code != 0:
            event("refused by check")
            return
        res = CliRunner().invoke(app, ["run", str(path), "--no-record", "--no-study", "-s", "iss_hc",
                                       "--out", str(Path(tmp) / "out")])
        _no_traceback(res)
        event(f"run exit {res.exit_code}")
        assert res.exit_code in (0, 1, 2), res.output
        if res.exit_code == 2:
            assert len(_refused_lines(res, path)) == 1, res.output
