"""piezorun compare: the CI gate on summary tables."""

from typer.testing import CliRunner

from piezorun.cli.main import app

from .conftest import ROOT

COMMITTED = ROOT / "results" / "ci_short" / "summary.csv"


def _edit(tmp_path, fn, name="b.csv"):
    lines = COMMITTED.read_text().splitlines()
    p = tmp_path / name
    p.write_text("\n".join(fn(lines)) + "\n")
    return p


def test_identical_tables_pass():
    r = CliRunner().invoke(app, ["compare", str(COMMITTED), str(COMMITTED)])
    assert r.exit_code == 0 and "same within rtol" in r.output


def test_changed_rms_fails_beyond_rtol(tmp_path):
    def scale(lines):
        cols = lines[0].split(",")
        k = cols.index("rms_nm") if "rms_nm" in cols else cols.index("rms_um")
        row = lines[1].split(",")
        row[k] = repr(float(row[k]) * 1.10)
        return [lines[0], ",".join(row), *lines[2:]]

    b = _edit(tmp_path, scale)
    assert CliRunner().invoke(app, ["compare", str(COMMITTED), str(b)]).exit_code == 1
    assert CliRunner().invoke(app, ["compare", str(COMMITTED), str(b), "--rtol", "0.2"]).exit_code == 0


def test_missing_or_added_scenario_fails(tmp_path):
    b = _edit(tmp_path, lambda lines: lines[:-1])
    r = CliRunner().invoke(app, ["compare", str(COMMITTED), str(b)])
    assert r.exit_code == 1 and "only in A" in r.output


def test_unreadable_input_exits_2(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    r = CliRunner().invoke(app, ["compare", str(COMMITTED), str(bad)])
    assert r.exit_code == 2 and "not a piezorun summary table" in r.output
    r = CliRunner().invoke(app, ["compare", str(COMMITTED), str(tmp_path / "nope.csv")])
    assert r.exit_code == 2 and "cannot read" in r.output


def test_old_and_new_format_compare_in_nm(tmp_path):
    """A table of RMS in µm at 4 digits (older format) against one in nm at full precision."""
    new = tmp_path / "new.csv"
    new.write_text("scenario,label,status,rms_nm,rms_measured_nm\nff,FF,ok,24.5213,25.1389\n"
                   "iss,ISS,ok,4.02093,4.69871\n")
    old = tmp_path / "old.csv"
    old.write_text("scenario,label,status,rms_um,rms_measured_um\nff,FF,ok,0.02452,0.02514\n"
                   "iss,ISS,ok,0.004021,0.004699\n")
    r = CliRunner().invoke(app, ["compare", str(old), str(new), "--rtol", "1e-3"])
    assert r.exit_code == 0 and "same within rtol" in r.output, r.output
    far = tmp_path / "far.csv"
    far.write_text(old.read_text().replace("0.02452", "0.02552"))
    assert CliRunner().invoke(app, ["compare", str(far), str(new), "--rtol", "1e-3"]).exit_code == 1


def test_compare_columns_are_aligned_and_headers_apart(tmp_path):
    """Issue 25: compare's hand-padded headers ran together ('rms_nm Brel diff')."""
    r = CliRunner().invoke(app, ["compare", str(COMMITTED), str(COMMITTED)])
    lines = r.output.splitlines()
    header = lines[0]
    assert "Brel" not in header and "rms_nm A" in header and "rms_measured_nm rel diff" in header
    rows = [line for line in lines[1:] if not line.startswith(("same", "DIFFERENT", "note"))]
    assert rows and all(len(line) == len(header) for line in rows), r.output
