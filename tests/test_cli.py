"""The CLI's conventions (Typer's documented ways): help texts, -h, --version, completion, one error
style, the Enums of its choices, the progress display, and what importing piezorun leaves alone."""

import json
import os
import re
import subprocess
import sys

import pytest
from typer.main import get_command
from typer.testing import CliRunner

import piezorun
from piezorun.cli.main import app
from piezorun.cli.progress import Progress
from piezorun.experiments.scenarios import NAMES

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"
COMMANDS = sorted(get_command(app).commands)
BRACKETED = re.compile(r"\[[^\]\n]+\]")


def _flat(text: str) -> str:
    return " ".join(text.split())


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "NUMBA_CACHE_DIR",
                                                             "MALLOC_ARENA_MAX")}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def test_the_commands_are_all_there():
    assert COMMANDS == sorted(["check", "run", "view", "inspect", "compare", "simulate", "diagnose", "sweep",
                               "export"])


@pytest.mark.parametrize("name", COMMANDS)
def test_help_keeps_every_bracketed_word(name):
    """Rich markup would delete "[measurement]", "[plant_effect]", "[default: ...]": every bracketed
    word of a command's docstring and option help appears in its --help."""
    cmd = get_command(app).commands[name]
    texts = [cmd.help or ""] + [p.help or "" for p in cmd.params if getattr(p, "help", None)]
    words = [w for t in texts for w in BRACKETED.findall(t)]
    out = CliRunner().invoke(app, [name, "--help"])
    assert out.exit_code == 0, out.output
    for w in words:
        assert _flat(w) in _flat(out.output), (name, w)


def test_the_bracketed_words_the_issue_names():
    sim = _flat(CliRunner().invoke(app, ["simulate", "--help"]).output)
    assert "config with a [measurement] section" in sim
    run = _flat(CliRunner().invoke(app, ["run", "--help"]).output)
    assert "[plant_effect]" in run and "[default: results/<config name>/]" in run
    assert "[default: strict]" in run


@pytest.mark.parametrize("args", [[], *[[c] for c in COMMANDS]])
def test_h_is_help(args):
    h = CliRunner().invoke(app, [*args, "-h"])
    long = CliRunner().invoke(app, [*args, "--help"])
    assert h.exit_code == 0 and h.output == long.output and "Usage:" in h.output


def test_version():
    r = CliRunner().invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output == f"piezorun {piezorun.__version__}\n"
    p = subprocess.run([sys.executable, "-m", "piezorun.cli", "--version"], capture_output=True, text=True,
                       env=_env(), cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == f"piezorun {piezorun.__version__}"


def test_shell_completion(tmp_path):
    env = _env(_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION="1", HOME=str(tmp_path))
    cli = [sys.executable, "-m", "piezorun.cli"]
    show = subprocess.run([*cli, "--show-completion", "bash"], capture_output=True, text=True, env=env)
    assert show.returncode == 0 and "complete -o default -F _piezorun_completion piezorun" in show.stdout
    inst = subprocess.run([*cli, "--install-completion", "bash"], capture_output=True, text=True, env=env)
    assert inst.returncode == 0, inst.stderr
    assert "piezorun.sh" in (tmp_path / ".bashrc").read_text()
    # the completion itself: commands, then the Enum's scenario names (in this process: the same click
    # completion of the same app the entry point above runs, without two more CLI start-ups)
    comp = {"_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1", "_PIEZORUN_COMPLETE": "complete_bash"}
    words = CliRunner().invoke(app, [], env={**comp, "COMP_WORDS": "piezorun ru", "COMP_CWORD": "1"},
                               prog_name="piezorun")
    assert words.exit_code == 0 and words.output.split() == ["run"]
    words = CliRunner().invoke(app, [], env={**comp, "COMP_WORDS": "piezorun run c -s ", "COMP_CWORD": "4"},
                               prog_name="piezorun")
    assert words.exit_code == 0 and words.output.split() == list(NAMES)


@pytest.mark.parametrize("args, text", [
    (["run"], "Missing argument 'CONFIG'"),
    (["run", str(SHORT), "--bogus"], "No such option: --bogus"),
    (["run", str(SHORT), "-s", "nope"], f"--scenario/-s: unknown scenario 'nope' (choose from {', '.join(NAMES)})"),
    (["run", str(SHORT), "--plant-effect", "wobble"], "--plant-effect: unknown effect 'wobble'"),
    (["run", str(SHORT), "--seed", "x"], "--seed: "),
    (["run", str(SHORT), "--record-every", "0"], "--record-every: "),
    (["export", "f.mcap", "--to", "xlsx"], "--to: unknown format 'xlsx' (choose from parquet, csv)"),
    (["frobnicate"], "No such command 'frobnicate'"),
    (["check", "nowhere.toml"], "nowhere.toml: cannot read"),   # a domain error, for comparison
])
def test_usage_and_domain_errors_look_alike(args, text):
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2
    lines = r.output.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and text in lines[0], r.output
    assert "Traceback" not in r.output and "╭" not in r.output


def test_the_enums_are_the_library_names():
    from piezorun.cli.choices import EffectName, ScenarioName
    from piezorun.experiments.plant_effect import EFFECT_NAMES
    assert tuple(s.value for s in ScenarioName) == NAMES
    assert tuple(e.value for e in EffectName) == EFFECT_NAMES
    assert all(isinstance(s, str) for s in ScenarioName)


def test_progress_off_a_terminal_is_a_line_per_step(capsys):
    with Progress("run", 3) as p:
        p.step("ff: ok")
        p.warn("something odd")
        p.step("iss: diverged")
        p.update(3, 3, "done")
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 4
    # no ETA from the first step alone: it includes compiling the kernels (issue 25)
    assert lines[0].startswith("run 1/3: ff: ok (") and "eta" not in lines[0]
    assert lines[1] == "warning: something odd"
    assert lines[2].startswith("run 2/3: iss: diverged (") and ", eta " in lines[2]
    assert lines[3].startswith("run 3/3: done (") and "eta" not in lines[3]


def test_run_exit_code_follows_the_claims(tmp_path, monkeypatch):
    """Exit 1 on a FAILed Table 4 claim by default (the tables are written first), 0 with --no-strict."""
    from piezorun.experiments import table4

    def fake(cfg, out, scenarios, study, progress, **kw):
        return table4.Table4Run([], [], [("ordering", True, "a > b"), ("factor 2", False, "2.5")])

    monkeypatch.setattr(table4, "run_table4", fake)
    args = ["run", str(SHORT), "--out", str(tmp_path), "--no-record"]
    strict = CliRunner().invoke(app, args)
    assert strict.exit_code == 1
    assert "PASS  ordering" in strict.stdout and "FAIL  factor 2" in strict.stdout
    assert "FAIL: 1 of 2 Table 4 claims; exit 1" in strict.stderr
    assert CliRunner().invoke(app, [*args, "--no-strict"]).exit_code == 0
    monkeypatch.setattr(table4, "run_table4", lambda *a, **k: table4.Table4Run([], [], [("x", True, "")]))
    assert CliRunner().invoke(app, args).exit_code == 0


def test_run_seed_replaces_the_config_seed(tmp_path):
    r = CliRunner().invoke(app, ["run", str(SHORT), "-s", "ff", "--seed", "7", "--out", str(tmp_path),
                                 "--no-record", "--no-study"])
    assert r.exit_code == 0, r.output
    header, row = (tmp_path / "summary.csv").read_text().splitlines()
    assert row.split(",")[header.split(",").index("seed")] == "7"
    # progress went to stderr, one line per scenario; stdout holds the results
    assert "run 1/1: ff: ok" in r.stderr and "run 1/1" not in r.stdout


def test_simulate_out_is_the_old_name_of_csv(tmp_path):
    r = CliRunner().invoke(app, ["simulate", str(SHORT), "--csv", str(tmp_path / "a.csv"),
                                 "--out", str(tmp_path / "b.csv")])
    assert r.exit_code == 2 and "--out is the old name of --csv" in r.stderr
    r = CliRunner().invoke(app, ["simulate", str(SHORT)])
    assert r.exit_code == 2 and "simulate needs --csv" in r.stderr


def test_export_calls_the_loader(tmp_path):
    from piezorun import config
    from piezorun.experiments.scenarios import by_name
    from piezorun.experiments.table4 import run_table4

    d = config.load(SHORT).model_dump()
    d["reference"]["duration"] = 0.1
    d["experiment"]["warmup"] = 0.05
    run_table4(config.from_dict(d), tmp_path, scenarios=[by_name("ff")], study=False, figures=False)
    for fmt in ("csv", "parquet"):
        r = CliRunner().invoke(app, ["export", str(tmp_path / "ff.mcap"), "--to", fmt, "--out", str(tmp_path / "x")])
        assert r.exit_code == 0, r.output
        assert (tmp_path / "x" / f"ff.{fmt}").stat().st_size > 0


def test_export_of_a_missing_file_is_one_line(tmp_path):
    r = CliRunner().invoke(app, ["export", str(tmp_path / "f.mcap"), "--to", "csv"])
    assert r.exit_code == 2 and r.output.startswith("error: ") and len(r.output.splitlines()) == 1


# ------------------------------------------------------------------ process settings

PROBE = """
import json, os, sys
import {module}
import numba
print(json.dumps({{"blas": os.environ.get("OPENBLAS_NUM_THREADS"), "env": os.environ.get("NUMBA_CACHE_DIR"),
                  "numba": numba.config.CACHE_DIR, "arenas": os.environ.get("MALLOC_ARENA_MAX")}}))
"""


def _probes(*calls: tuple[str, dict]) -> list[dict]:
    """PROBE of each (module, env) in its own child process, all started at once (each is a cold start
    of numba and the package: run side by side they take the time of about one per core)."""
    procs = [subprocess.Popen([sys.executable, "-c", PROBE.format(module=module)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=_env(**env), cwd=ROOT) for module, env in calls]
    out = []
    for p in procs:
        stdout, stderr = p.communicate()
        assert p.returncode == 0, stderr
        out.append(json.loads(stdout))
    return out


def test_importing_piezorun_leaves_the_process_settings_alone():
    """A notebook that imports the library (kernels included) keeps its BLAS threads, numba cache and malloc."""
    plain, mine = _probes(("piezorun, piezorun.experiments.table4, piezorun.analysis.diagnose", {}),
                          ("piezorun.experiments.table4", {"OPENBLAS_NUM_THREADS": "8", "NUMBA_CACHE_DIR": "/tmp/mine"}))
    assert plain == {"blas": None, "env": None, "numba": "", "arenas": None}
    assert mine == {"blas": "8", "env": "/tmp/mine", "numba": "/tmp/mine", "arenas": None}


def test_the_cli_sets_them_before_the_kernels_load(tmp_path):
    digest = piezorun.source_hash()
    fresh, based, again = _probes(
        ("piezorun.cli.main", {"XDG_CACHE_HOME": str(tmp_path)}),
        ("piezorun.cli.main", {"OPENBLAS_NUM_THREADS": "4", "NUMBA_CACHE_DIR": str(tmp_path / "c"),
                               "MALLOC_ARENA_MAX": "8"}),
        ("piezorun.cli.main", {"NUMBA_CACHE_DIR": str(tmp_path / "c" / digest)}))
    want = str(tmp_path / "piezorun" / "numba" / digest)
    assert fresh == {"blas": "1", "env": want, "numba": want, "arenas": "2"}
    # a caller's choices are the base: its thread count and arenas kept, its cache folder keyed by the sources
    assert based == {"blas": "4", "env": str(tmp_path / "c" / digest), "numba": str(tmp_path / "c" / digest),
                     "arenas": "8"}
    # idempotent, and worker processes inherit it as it is
    assert again["numba"] == str(tmp_path / "c" / digest)


def test_view_takes_repeatable_scenarios(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for s in ("ff", "iss"):
        (tmp_path / f"{s}.rrd").write_bytes(b"")
    r = CliRunner().invoke(app, ["view", str(tmp_path), "-s", "ff", "-s", "iss"])
    assert r.exit_code == 0 and f"rerun {tmp_path / 'ff.rrd'} {tmp_path / 'iss.rrd'}" in r.stdout
    r = CliRunner().invoke(app, ["view", str(tmp_path), "-s", "ff_hc"])
    assert r.exit_code == 2 and len(r.output.splitlines()) == 1 and "no recording ff_hc.rrd" in r.output


@pytest.mark.parametrize("command", ["check", "run", "simulate", "diagnose", "sweep", "export", "inspect", "view",
                                     "compare"])
def test_usage_lines_are_plain(command):
    """Issue 25: usage lines rendered {CONFIG} and FILE... <list[Path]>; simulate's --csv was not marked required."""
    from typer.testing import CliRunner

    from piezorun.cli.main import app

    r = CliRunner().invoke(app, [command, "-h"], prog_name="piezorun")
    assert r.exit_code == 0, r.output
    usage = r.output.splitlines()[0]
    assert usage.startswith(f"Usage: piezorun {command} [OPTIONS] ") and "{" not in usage, usage
    assert "list[" not in r.output and "<list" not in r.output, r.output
    if command == "simulate":
        assert any(line.strip().startswith("--csv") and "[required]" in line for line in r.output.splitlines())


def test_export_of_a_csv_names_the_path_once(tmp_path):
    """Issue 25: `export run.csv` printed 'error: run.csv: run.csv: unknown recording type'."""
    p = tmp_path / "run.csv"
    p.write_text("t,u,x\n0,1,2\n")
    r = CliRunner().invoke(app, ["export", str(p), "--to", "parquet"])
    assert r.exit_code == 2 and r.output.count(str(p)) == 1, r.output
    assert r.output.startswith(f"error: {p}: unknown recording type")


def test_progress_off_a_terminal_prints_the_phase_while_a_step_runs(capsys):
    """Issue 25: `run` printed nothing for 157 s (the first step compiles), then a wrong ETA."""
    import time

    with Progress("run", 2, heartbeat=0.3) as p:
        p.phase("compiling the kernels and simulating ff")
        time.sleep(1.2)
        p.step("ff: ok")
        p.phase("writing tables")
        time.sleep(0.8)
    _, err = capsys.readouterr()
    beats = [line for line in err.splitlines() if line.endswith(" s)") and " ... (" in line]
    assert any(b.startswith("run 0/2: compiling the kernels and simulating ff ... (") for b in beats), err
    assert any(b.startswith("run 1/2: writing tables ... (") for b in beats), err
    assert "eta" not in err


@pytest.mark.parametrize("with_manifest", [False, True])
def test_view_of_a_plant_effect_folder_finds_the_recordings_one_level_down(tmp_path, monkeypatch, with_manifest):
    """Issue 25: `view` of a --plant-effect output folder said 'no .rrd recordings'."""
    from piezorun.io.outdir import MANIFEST, Manifest

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    sub = tmp_path / "plant_effect_creep"
    sub.mkdir()
    names = ["ff_nominal.rrd", "ff_augmented.rrd", "iss_nominal.rrd"]
    for n in names:
        (sub / n).write_bytes(b"")
    if with_manifest:
        m = Manifest(config_hash="0" * 16, status="complete",
                     files={f"plant_effect_creep/{n}": {"bytes": 0} for n in names})
        (tmp_path / MANIFEST).write_text(m.to_json())
    r = CliRunner().invoke(app, ["view", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert all(str(sub / n) in r.stdout for n in names), r.stdout
    r = CliRunner().invoke(app, ["view", str(tmp_path), "-s", "ff"])
    assert r.exit_code == 0 and str(sub / "ff_nominal.rrd") in r.stdout and "iss_nominal" not in r.stdout, r.output


def test_run_with_every_scenario_diverged_exits_1(tmp_path, monkeypatch):
    """Issue 25: every scenario 'diverged' still exited 0 without --no-strict."""
    from types import SimpleNamespace

    from piezorun.experiments import table4

    def result(name):
        return SimpleNamespace(scenario=SimpleNamespace(name=name), status="diverged", rms=float("nan"),
                               message=f"scenario '{name}' diverged at t = 0.1 s")

    monkeypatch.setattr(table4, "run_table4", lambda *a, **k: table4.Table4Run([result("ff"), result("iss")], [], []))
    args = ["run", str(SHORT), "--out", str(tmp_path), "--no-record", "-s", "ff", "-s", "iss"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1, r.output
    assert "FAIL: 2 of 2 scenarios saturated or diverged (ff diverged, iss diverged)" in r.stderr
    assert CliRunner().invoke(app, [*args, "--no-strict"]).exit_code == 0


def test_an_interrupt_names_the_files_that_exist(tmp_path, monkeypatch):
    """Issue 25: SIGINT during the section 9 study named '<scenario>.interrupted.*', files that did not exist."""
    from piezorun.experiments import table4

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(table4, "run_table4", interrupted)
    args = ["run", str(SHORT), "--out", str(tmp_path), "--no-record"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 130 and "<scenario>" not in r.stderr
    assert "interrupted: no partial recording left; no summary table written" in r.stderr
    (tmp_path / "ff.interrupted.mcap").write_bytes(b"")
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 130 and f"recordings so far kept as {tmp_path / 'ff.interrupted.mcap'}" in r.stderr


def test_run_without_recordings_imports_no_rerun(tmp_path):
    """`run --no-record` imports neither Rerun's SDK nor pyarrow (~60 MB, ~1 s of CPU); with recordings
    they are the recorder process's (io/recorder_process), not the run's."""
    code = ("import sys\nfrom piezorun.cli.main import main\n"
            f"sys.argv = ['piezorun', 'run', {str(SHORT)!r}, '--no-record', '--no-study', '--scenario', 'ff', "
            f"'--no-strict', '--out', {str(tmp_path / 'out')!r}]\n"
            "try:\n    main()\nexcept SystemExit as exc:\n    assert not exc.code, exc.code\n"
            "print('loaded:', sorted(m for m in ('rerun', 'pyarrow', 'mcap') if m in sys.modules))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "loaded: []", r.stdout
