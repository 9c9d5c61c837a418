"""Issue 16 at the CLI's edge: output paths refused before anything runs, unsafe config names, a
non-UTF-8 sweep file, an unreachable scheduler, and a closed pipe; each one line, no traceback."""

import os
import socket
import subprocess
import sys
import re
import time

import pytest
from typer.testing import CliRunner

from piezorun.cli.main import app

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"
MEASURED = ROOT / "configs" / "measured_run.toml"


def _one_line_exit_2(r, *needles):
    assert r.exit_code == 2, r.output
    # progress heartbeats ('run 0/1: compiling ... (10.1 s)', every 10 s on a slow machine) are not errors
    lines = [ln for ln in r.output.splitlines() if not re.match(r"\w+ \d+/\d+: ", ln)]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "Traceback" not in r.output
    for n in needles:
        assert n in lines[0], r.output


@pytest.fixture
def nothing_runs(monkeypatch):
    """Any simulation, fit or sweep started by the command fails the test."""
    from piezorun.analysis import diagnose
    from piezorun.experiments import simulate, sweep, table4

    def boom(*a, **k):
        raise AssertionError("ran although the output path is unusable")

    for mod, name in ((table4, "run_table4"), (simulate, "simulate_run"), (diagnose, "diagnose"),
                      (sweep, "run_sweep")):
        monkeypatch.setattr(mod, name, boom)


def _sweep_file(tmp_path):
    p = tmp_path / "sw.toml"
    p.write_text(f'base = "{SHORT}"\nscenarios = ["ff"]\n[axes]\n"identification.initial_error" = [0.0]\n')
    return p


def _commands(tmp_path, out):
    csv = tmp_path / "m.csv"
    csv.write_text("t,u,x\n" + "".join(f"{k * 1e-4},{k % 50},{k * 1e-9}\n" for k in range(3000)))
    return {
        "run": ["run", str(SHORT), "--out", str(out)],
        "run --no-record": ["run", str(SHORT), "--out", str(out), "--no-record"],
        "run --plant-effect": ["run", str(SHORT), "--out", str(out), "--plant-effect", "drift"],
        "simulate": ["simulate", str(MEASURED), "--csv", str(out / "m.csv")],
        "diagnose": ["diagnose", str(csv), "--out", str(out)],
        "sweep": ["sweep", str(_sweep_file(tmp_path)), "--out", str(out)],
    }


@pytest.mark.parametrize("name", ["run", "run --no-record", "run --plant-effect", "simulate", "diagnose", "sweep"])
def test_out_under_a_regular_file_is_refused_first(tmp_path, nothing_runs, name):
    f = tmp_path / "file"
    f.write_text("x")
    r = CliRunner().invoke(app, _commands(tmp_path, f / "sub")[name])
    _one_line_exit_2(r, str(f), "is a file, not a folder")


@pytest.mark.parametrize("name", ["run", "diagnose", "sweep"])
def test_out_that_is_a_file_is_refused(tmp_path, nothing_runs, name):
    f = tmp_path / "file"
    f.write_text("x")
    _one_line_exit_2(CliRunner().invoke(app, _commands(tmp_path, f)[name]), "exists and is not a folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.parametrize("name", ["run", "run --no-record", "simulate", "diagnose", "sweep"])
def test_read_only_out_is_refused_first(tmp_path, nothing_runs, name):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        _one_line_exit_2(CliRunner().invoke(app, _commands(tmp_path, ro / "o")[name]), "is not writable")
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("name", ["", "..", "../escaped", "/tmp/anywhere", "a/b", ".hidden"])
def test_unsafe_config_name_never_becomes_a_path(tmp_path, monkeypatch, nothing_runs, name):
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'name = "{name}"\n' + SHORT.read_text().replace('name = "ci_short"\n', ""))
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["run", str(cfg), "--no-record"])
    _one_line_exit_2(r, "name")
    assert not (tmp_path / "results").exists()


def test_non_utf8_sweep_file_is_one_line(tmp_path):
    p = tmp_path / "sw.toml"
    p.write_bytes(f'base = "{SHORT}"\n# Gr\xfc\xdfe\n'.encode("latin-1"))
    _one_line_exit_2(CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "o")]), "not UTF-8")
    assert not (tmp_path / "o").exists()


def test_unreachable_scheduler_is_one_line_quickly(tmp_path):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()   # nothing listens there now
    t0 = time.monotonic()
    r = CliRunner().invoke(app, ["sweep", str(_sweep_file(tmp_path)), "--out", str(tmp_path / "o"),
                                 "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 15
    assert r.exit_code == 2 and "Traceback" not in r.output
    err = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(err) == 1 and f"--scheduler tcp://127.0.0.1:{port}: no Dask scheduler reachable" in err[0]
    assert not (tmp_path / "o").exists()


def test_a_closed_pipe_ends_quietly():
    """`piezorun check CONFIG | head -0`: the reader is gone before the first line; exit 0, nothing on stderr."""
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "piezorun.cli", "check", str(SHORT)], stdout=w,
                           stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    finally:
        os.close(w)
    assert p.returncode == 0 and p.stderr == ""


def test_inspect_into_head_exits_0(tmp_path):
    from piezorun import config
    from piezorun.experiments.scenarios import by_name
    from piezorun.experiments.table4 import run_table4

    d = config.load(SHORT).model_dump()
    d["reference"]["duration"] = 0.1
    d["experiment"]["warmup"] = 0.05
    run_table4(config.from_dict(d), tmp_path, scenarios=[by_name("ff")], study=False, figures=False)
    cmd = f"'{sys.executable}' -m piezorun.cli inspect '{tmp_path / 'ff.mcap'}' | head -n 1"
    p = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0 and p.stderr == "" and "ff.mcap" in p.stdout


@pytest.mark.parametrize("name", ["run", "run --no-record", "simulate", "diagnose", "sweep"])
def test_a_folder_the_os_calls_unwritable_is_refused_first(tmp_path, monkeypatch, nothing_runs, name):
    """The read-only case where root would write anyway: the check asks the OS (access(2)), as a
    read-only mount answers it."""
    import piezorun.cli.common as common

    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(common.os, "access", lambda p, mode: False if os.fspath(p) == str(ro) else real(p, mode))
    _one_line_exit_2(CliRunner().invoke(app, _commands(tmp_path, ro / "o")[name]), str(ro), "is not writable")


# ---- designs that fail on a config `check` accepts (issue 25 item 1) ------------------------------

def _tiny(tmp_path, section, key, literal):
    from .test_config import set_value

    text = SHORT.read_text()
    text = set_value(text, "reference", "duration", "0.2")
    text = set_value(text, "experiment", "warmup", "0.1")
    p = tmp_path / "tiny.toml"
    p.write_text(set_value(text, section, key, literal))
    assert CliRunner().invoke(app, ["check", str(p)]).exit_code == 0
    return p


@pytest.mark.parametrize("literal", ["1e10", "1e30", "1e300"])
def test_an_observer_design_that_fails_names_its_key(tmp_path, literal):
    """observer.q_x2 = 1e30 raised LinAlgError (or ran on a non-finite observer) through `run`."""
    p = _tiny(tmp_path, "observer", "q_x2", literal)
    r = CliRunner().invoke(app, ["run", str(p), "--out", str(tmp_path / "o"), "--no-record", "--no-study",
                                 "-s", "iss"])
    _one_line_exit_2(r, f"error: {p}: observer.q_x2: the observer's Kalman design (section 3) failed",
                     f"q_x2 {float(literal):.3g}")
    assert not (tmp_path / "o" / "summary.csv").exists()


def test_a_filter_below_the_scan_is_refused_before_any_design(tmp_path):
    """A filter cut-off of 8e-297 Hz passed check and made a singular matrix in the board's filter
    model (the charge's sampling gain): check and run now refuse it in one line naming the key."""
    from .test_config import set_value

    text = set_value(SHORT.read_text(), "daq.anti_aliasing", "cutoff_hz", "8e-297")
    p = tmp_path / "tiny.toml"
    p.write_text(text)
    for cmd in (["check", str(p)], ["run", str(p), "--out", str(tmp_path / "o"), "--no-record", "--no-study"]):
        r = CliRunner().invoke(app, cmd)
        _one_line_exit_2(r, f"error: {p}: daq.anti_aliasing.cutoff_hz: 8e-297 Hz must be above the scan's "
                            "reference.frequency_hz")
    assert not (tmp_path / "o" / "summary.csv").exists()


def test_a_server_that_is_not_a_scheduler_is_named_so(tmp_path):
    """Issue 25: a web server at --scheduler read as 'MemoryError: Unable to allocate 3.07 EiB'."""
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(20)
    port = srv.getsockname()[1]
    stop = threading.Event()

    def answer():
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            try:
                conn.sendall(b"HTTP/1.0 400 Bad Request\r\nContent-Length: 0\r\n\r\n" * 4)
                time.sleep(0.2)
            except OSError:
                pass
            conn.close()

    th = threading.Thread(target=answer, daemon=True)
    th.start()
    try:
        r = CliRunner().invoke(app, ["sweep", str(_sweep_file(tmp_path)), "--out", str(tmp_path / "o"),
                                     "--scheduler", f"tcp://127.0.0.1:{port}"])
    finally:
        stop.set()
        srv.close()
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    err = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(err) == 1 and "no Dask scheduler reachable" in err[0], r.stderr
    assert "EiB" not in r.stderr and "MemoryError" not in r.stderr, r.stderr


def test_a_sweep_with_invalid_cases_exits_1_after_writing_them(tmp_path):
    """Issue 25: a sweep whose cases are invalid (a nan axis value, a frequency above Nyquist) exited 0."""
    p = tmp_path / "sw.toml"
    p.write_text(f'base = "{SHORT}"\nscenarios = ["ff"]\n[axes]\n"iss.position_crossover_hz" = [40000.0, nan]\n')
    r = CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    assert (tmp_path / "o" / "cases.parquet").exists()
    err = [line for line in r.stderr.splitlines() if line.startswith("error: case ")]
    assert len(err) == 2, r.stderr
    assert any("position_crossover_hz = 40000.0, seed = 20260101) ff: invalid:" in e and "must be below Nyquist" in e for e in err)
    assert any("position_crossover_hz = nan, seed = 20260101) ff: invalid:" in e for e in err), err
    assert "FAIL: 2 case(s) failed or were invalid" in r.stderr


def test_saturation_is_counted_warned_and_fails_strict(tmp_path):
    """Issue 25: amplifier.gain = 2 (the loop needs ~8-50 V at the stack: 4-25 V from a +-10 V DAC) ran
    'ok' at hundreds of nm. Now: status saturated with the DAC's clipped share, a warning, exit 1."""
    import csv

    p = _tiny(tmp_path, "amplifier", "gain", "2.0")
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["run", str(p), "--out", str(out), "--no-record", "--no-study", "-s", "ff"])
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    warn = [line for line in r.stderr.splitlines() if line.startswith("warning: scenario 'ff' saturated: DAC clipped ")]
    assert len(warn) == 1, r.stderr
    share = float(warn[0].split("DAC clipped ")[1].split(" %")[0])
    assert 10 < share <= 100, warn
    assert "FAIL: 1 of 1 scenarios saturated or diverged (ff saturated)" in r.stderr
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [row["status"] for row in rows] == ["saturated"]
    r = CliRunner().invoke(app, ["run", str(p), "--out", str(out), "--no-record", "--no-study", "-s", "ff",
                                 "--no-strict"])
    assert r.exit_code == 0, r.output


def test_a_loop_within_range_counts_no_saturation():
    """The counters read zero when no converter clips (the nominal short config)."""
    from piezorun import config
    from piezorun.experiments.runner import run_scenario
    from piezorun.experiments.scenarios import by_name

    from .test_config import set_value

    text = set_value(set_value(SHORT.read_text(), "reference", "duration", "0.2"), "experiment", "warmup", "0.1")
    cfg = config.from_dict({**__import__("tomllib").loads(text), "name": "t"})
    r = run_scenario(cfg, by_name("ff"), log_all=False, keep=("error", "error_measured"))
    assert r.status == "ok" and r.saturation == {}
