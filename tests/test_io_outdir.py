"""Output folders: atomic writes, one run at a time per folder, the manifest."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from piezorun.io import atomic
from piezorun.io.inspect import inspect
from piezorun.io.outdir import MANIFEST, OutputBusyError, RunFolder, listing, read_manifest, verify

from .conftest import ROOT

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


def test_atomic_writes_get_the_umask_mode_and_leave_no_temporary(tmp_path):
    old = os.umask(0o027)
    try:
        atomic.write_text(tmp_path / "a.txt", "x\n")
        with atomic.atomic_path(tmp_path / "b.bin") as tmp:
            assert tmp.suffix == ".bin" and tmp.parent == tmp_path and not tmp.name.startswith(".")
            tmp.write_bytes(b"\0")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "b.bin").stat().st_mode & 0o777 == 0o640
    with pytest.raises(ZeroDivisionError):
        with atomic.atomic_path(tmp_path / "c.bin") as tmp:
            tmp.write_bytes(b"half")
            1 / 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin"]
    assert atomic.temp_name(tmp_path / "x.csv") != atomic.temp_name(tmp_path / "x.csv")


def test_a_held_folder_refuses_another_holder_and_lists_what_was_written(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, config_hash="h1"):
        atomic.write_text(out / "summary.csv", "a\n1\n")
        child = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
            from piezorun.io.outdir import RunFolder, OutputBusyError
            try:
                RunFolder({str(out)!r}, config_hash="h1").__enter__()
            except OutputBusyError as e:
                print(e); raise SystemExit(2)
            """)], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert child.returncode == 2 and "another piezorun run" in child.stdout
        assert f"pid {os.getpid()}" in child.stdout
        assert read_manifest(out).status == "incomplete"
        with RunFolder(out, config_hash="h1"):   # re-entrant in this process
            atomic.write_text(out / "sub" / "t.md", "x\n")
        with pytest.raises(OutputBusyError):
            RunFolder(out, config_hash="other").__enter__()
    m = read_manifest(out)
    assert m.status == "complete" and set(m.files) == {"summary.csv", "sub/t.md"}
    assert verify(out) == []
    (out / "summary.csv").write_text("a\n2\n")
    assert "SHA-256" in verify(out)[0]


def test_another_config_removes_the_old_files_and_marks_unknown_ones(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, config_hash="h1"):
        atomic.write_text(out / "summary.csv", "old\n")
        atomic.write_text(out / "old_only.md", "old\n")
    (out / "foreign.rrd").write_bytes(b"x")
    with RunFolder(out, config_hash="h2"):
        atomic.write_text(out / "summary.csv", "new\n")
    m = read_manifest(out)
    assert m.config_hash == "h2" and set(m.files) == {"summary.csv"} and m.stale == ["foreign.rrd"]
    assert set(m.removed) == {"summary.csv", "old_only.md"} and not (out / "old_only.md").exists()
    files, notes = listing(out)
    assert files == [] and "foreign.rrd" in notes[0]
    # a failed run stays incomplete
    with pytest.raises(RuntimeError):
        with RunFolder(out, config_hash="h2"):
            raise RuntimeError
    assert read_manifest(out).status == "incomplete"
    assert json.loads((out / MANIFEST).read_text())["files"]["summary.csv"]["bytes"] == 4


RUN = """
import sys
from piezorun import config
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.table4 import run_table4
from piezorun.io.outdir import OutputBusyError
d = config.load(sys.argv[1]).model_dump()
d["reference"]["duration"] = 0.3
d["experiment"]["warmup"] = 0.15
try:
    run_table4(config.from_dict(d), sys.argv[2], scenarios=[by_name("ff"), by_name("iss")], study=False)
except OutputBusyError as e:
    print(e)
    raise SystemExit(2)
"""


def test_two_concurrent_runs_into_one_folder_end_complete_or_refused(tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-c", RUN, str(ROOT / "configs" / "ci_short.toml"), str(out)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    results = [(p.wait(timeout=600), *p.communicate()) for p in procs]
    codes = sorted(r[0] for r in results)
    assert codes in ([0, 0], [0, 2]), results
    for code, stdout, _ in results:
        if code == 2:
            assert len(stdout.strip().splitlines()) == 1 and "another piezorun run" in stdout
    assert verify(out) == []
    m = read_manifest(out)
    assert {"ff.rrd", "ff.mcap", "iss.rrd", "iss.mcap", "summary.csv", "summary.md"} <= set(m.files)
    assert not [p for p in out.iterdir() if p.name.endswith((".partial", ".tmp"))]
    for name in m.files:
        if name.endswith(".mcap"):
            info = inspect(out / name)
            # nothing noted but the manifest's own line (listed, size matching, run complete)
            assert info.complete and [n for n in info.notes if not n.startswith("manifest.json:")] == [], info.notes
            assert any("matching the file" in n and "run complete" in n for n in info.notes), info.notes
        if name.endswith(".rrd"):
            v = subprocess.run([RERUN, "rrd", "verify", str(out / name)], capture_output=True, text=True,
                               env={**os.environ, "RERUN_ANALYTICS": "0"})
            assert v.returncode == 0, v.stderr
