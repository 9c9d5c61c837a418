"""Recordings: every signal in Rerun and MCAP, read back equal; decimation; determinism; interruption."""

import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.analysis.fig3 import voltage_charge_loop
from piezorun.cli.main import app
from piezorun.experiments.loop import LOG_SIGNALS
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.table4 import run_table4
from piezorun.io import signals as sig
from piezorun.io.inspect import inspect
from piezorun.io.mcap_writer import FIELDS, read, recover
from piezorun.io.recorder import ScenarioRecorder

from .conftest import ROOT

SHORT = ROOT / "configs" / "ci_short.toml"
RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


def _tiny(duration=0.2, **extra):
    d = config.load(SHORT).model_dump()
    d["reference"]["duration"] = duration
    d["experiment"]["warmup"] = duration / 2
    for k, v in extra.items():
        d[k].update(v)
    return config.from_dict(d)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    cfg = _tiny()
    rec = ScenarioRecorder(out, cfg, "iss_hc")
    res = run_scenario(cfg, by_name("iss_hc"), sink=rec, chunk=0.03)
    paths = rec.finish(voltage_charge_loop(res, cfg.reference.frequency_hz))
    return cfg, res, paths


def _rrd_scalars(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from rerun.chunk import RrdReader

        chunks = list(RrdReader(str(path)).stream().to_chunks())
    names, data = {}, {}
    for c in chunks:
        rb = c.to_record_batch()
        cols = rb.schema.names
        if "SeriesLines:names" in cols:
            names[c.entity_path] = [s.split(" [")[0] for s in rb.column(cols.index("SeriesLines:names"))[0].as_py()]
        if "Scalars:scalars" in cols:
            t = rb.column(cols.index("time")).cast("int64").to_numpy()
            v = np.array(rb.column(cols.index("Scalars:scalars")).to_pylist())
            data.setdefault(c.entity_path, []).append((t, v))
    return names, data


def test_every_signal_of_the_loop_is_recorded():
    loop_names = {n for n, _, _ in LOG_SIGNALS}
    assert loop_names <= set(sig.NAMES)
    assert set(sig.NAMES) - loop_names == {f"{p}_true" for p in sig.ESTIMATES.values()}
    assert FIELDS == ("t",) + sig.NAMES
    assert len(set(sig.NAMES)) == len(sig.NAMES)


def test_rrd_holds_every_signal_and_reads_back_equal(recorded):
    cfg, res, paths = recorded
    names, data = _rrd_scalars(paths["rrd"])
    assert sorted(n for v in names.values() for n in v) == sorted(sig.NAMES)
    tab = sig.table(res.log, res.truth)
    tns = sig.time_ns(res.t)
    for entity, idx in sig.entities().items():
        t = np.concatenate([x[0] for x in data[entity]])
        v = np.concatenate([x[1] for x in data[entity]])
        order = np.argsort(t, kind="stable")
        np.testing.assert_array_equal(t[order], tns)
        np.testing.assert_array_equal(v[order], tab[:, idx])
        assert names[entity] == [sig.SPECS[j].name for j in idx]


def test_rrd_verifies(recorded):
    _, _, paths = recorded
    out = subprocess.run([RERUN, "rrd", "verify", str(paths["rrd"])], capture_output=True, text=True,
                         env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert out.returncode == 0, out.stderr


def test_mcap_reads_back_equal_with_crcs_and_metadata(recorded):
    cfg, res, paths = recorded
    names, values, meta = read(paths["mcap"])
    assert tuple(names) == FIELDS
    np.testing.assert_array_equal(values[:, 0], res.t)
    np.testing.assert_array_equal(values[:, 1:], sig.table(res.log, res.truth))
    assert meta["piezorun"]["scenario"] == "iss_hc"
    assert config.Config.model_validate_json(meta["config"]["toml_json"]) == cfg
    assert meta["units"]["x1"] == "m"


def test_truncated_mcap_recovers_complete_chunks(recorded, tmp_path):
    _, res, paths = recorded
    raw = paths["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])
    names, values, complete, _ = recover(cut)
    assert not complete
    assert 0 < len(values) < len(res.t)
    np.testing.assert_array_equal(values[:, 0], res.t[: len(values)])
    info = inspect(cut)
    assert not info.complete and "recovered" in info.notes[0]


def test_record_every_decimates_recordings_not_tables(tmp_path):
    cfg = _tiny()
    run = run_table4(cfg, tmp_path, scenarios=[by_name("ff")], study=False, record_every=7, figures=False)
    n = len(run.results[0].t)
    info = inspect(tmp_path / "ff.mcap")
    assert info.samples == -(-n // 7)
    assert inspect(tmp_path / "ff.rrd").samples == -(-n // 7)
    run2 = run_table4(cfg, tmp_path / "b", scenarios=[by_name("ff")], study=False, record=False, figures=False)
    assert run2.results[0].rms == run.results[0].rms
    assert not list((tmp_path / "b").glob("*.mcap"))


def test_same_config_and_seed_give_identical_tables_and_mcap(tmp_path):
    cfg = _tiny()
    for d in ("a", "b"):
        run_table4(cfg, tmp_path / d, scenarios=[by_name("ff_hc")], study=False, figures=False)
    for f in ("summary.csv", "ff_hc.mcap"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_inspect_and_view_commands(recorded):
    _, _, paths = recorded
    runner = CliRunner()
    r = runner.invoke(app, ["inspect", str(paths["mcap"])])
    assert r.exit_code == 0 and "x1" in r.output and "[m]" in r.output
    r = runner.invoke(app, ["inspect", str(paths["rrd"])])
    assert r.exit_code == 0 and "/plant/position:x1" in r.output
    r = runner.invoke(app, ["inspect", str(paths["rrd"].with_suffix(".txt"))])
    assert r.exit_code == 2
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = runner.invoke(app, ["view", str(paths["rrd"].parent)], env=env)
    assert r.exit_code == 0 and "no display" in r.output and "iss_hc.rrd" in r.output


def _start_long_run(tmp_path):
    """A 30 s run of one scenario in a child process, slowed so that it is surely still running when stopped."""
    d = config.load(SHORT).model_dump()
    d["reference"]["duration"] = 30.0
    d["experiment"]["warmup"] = 1.0
    d["daq"]["substeps"] = 40
    cfg_path = tmp_path / "long.toml"
    cfg_path.write_text(_toml(d))
    out = tmp_path / "out"
    # a job started in the background without job control inherits SIGINT ignored (and Python then
    # installs no KeyboardInterrupt handler): the child gets the default disposition, as at a terminal
    proc = subprocess.Popen([sys.executable, "-m", "piezorun.cli", "run", str(cfg_path), "--out", str(out),
                             "--scenario", "ff"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for_data(out / f"ff.mcap.{proc.pid}.partial", proc)
    return proc, out


def test_interrupted_run_keeps_readable_recordings_and_no_table(tmp_path):
    """SIGINT mid-run: recordings closed and kept as *.interrupted.*, no summary table."""
    proc, out = _start_long_run(tmp_path)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert not (out / "summary.csv").exists()
    info = inspect(out / "ff.interrupted.mcap")
    assert info.complete and 0 < info.duration < 30.0
    v = subprocess.run([RERUN, "rrd", "verify", str(out / "ff.interrupted.rrd")], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr


def test_killed_run_leaves_recoverable_partial_mcap(tmp_path):
    """SIGKILL mid-run (a crash): no table, and the partial MCAP yields its complete chunks."""
    proc, out = _start_long_run(tmp_path)
    proc.kill()
    proc.communicate()
    assert not (out / "summary.csv").exists()
    info = inspect(out / f"ff.mcap.{proc.pid}.partial")
    assert not info.complete and info.samples > 0
    rrd = inspect(out / f"ff.rrd.{proc.pid}.partial")
    assert not rrd.complete and "incomplete" in rrd.notes[0]


def _wait_for_data(path, proc, size=3 << 20, timeout=180):
    """Until the partial recording holds a few complete 1 MiB chunks (fails at once if the run ended)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and path.stat().st_size > size:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {path} grew")
        time.sleep(0.1)
    raise AssertionError(f"{path} never grew past {size} bytes")


def _toml(d, prefix=""):
    """Minimal TOML writer for nested dicts of scalars (test helper)."""
    lines, tables = [], []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        else:
            lines.append(f"{k} = {v!r}")
    out = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}{k}"
        out += f"\n[{name}]\n" + _toml(v, name + ".")
    return out


def test_mcap_opens_in_rerun(recorded, tmp_path):
    """Rerun's own MCAP tools: structural check, and conversion (protobuf decoder) to a valid .rrd."""
    _, _, paths = recorded
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    chk = subprocess.run([RERUN, "mcap", "check", str(paths["mcap"])], capture_output=True, text=True, env=env)
    assert chk.returncode == 0 and "/piezorun/signals" in chk.stdout + chk.stderr
    conv = tmp_path / "conv.rrd"
    c = subprocess.run([RERUN, "mcap", "convert", str(paths["mcap"]), "-o", str(conv)], capture_output=True, text=True, env=env)
    assert c.returncode == 0, c.stderr
    v = subprocess.run([RERUN, "rrd", "verify", str(conv)], capture_output=True, text=True, env=env)
    assert v.returncode == 0, v.stderr


def test_bulk_mcap_writer_equals_per_message_writer(tmp_path):
    """The numpy bulk path writes byte for byte what mcap's Writer.add_message writes one by one."""
    from piezorun.io import mcap_writer as mw

    rng = np.random.default_rng(3)
    n = 30000
    t = np.arange(n) * 2e-5
    tab = rng.standard_normal((n, len(sig.SPECS)))
    meta = {"piezorun": {"k": "v"}}
    fast = tmp_path / "fast.mcap"
    w = mw.McapWriter(fast, metadata=meta)
    w.write(t[:12345], tab[:12345])   # two calls: chunk boundaries must carry over
    w.write(t[12345:], tab[12345:])
    w.close()
    slow = tmp_path / "slow.mcap"
    w = mw.McapWriter(slow, metadata=meta)
    ns = sig.time_ns(t)
    rows = mw.encode(np.c_[t, tab])
    for k in range(n):
        w.w.add_message(channel_id=w.cid, log_time=int(ns[k]), publish_time=int(ns[k]), data=rows[k].tobytes(),
                        sequence=k)
    w.close()
    assert fast.read_bytes() == slow.read_bytes()


def test_encoded_rows_are_the_protobuf_serialisation():
    """encode() writes what protobuf writes for a Sample with every field set."""
    from piezorun.io import mcap_writer as mw

    rng = np.random.default_rng(11)
    v = rng.standard_normal((40, len(FIELDS))) * 10.0 ** rng.integers(-12, 3, (40, len(FIELDS)))
    cls = mw.message_class(mw.file_descriptor_set().SerializeToString())
    rows = mw.encode(v)
    for k in range(len(v)):
        msg = cls(**{f: v[k, j] for j, f in enumerate(FIELDS)})
        assert rows[k].tobytes() == msg.SerializeToString(deterministic=True)


def test_a_failing_writer_stops_the_run_and_keeps_what_was_written(tmp_path, monkeypatch):
    """A writer thread's error reaches the run (one message naming the scenario); both files
    are closed as .interrupted, not left looking complete."""
    from piezorun.experiments.table4 import run_recorded
    from piezorun.io.mcap_writer import McapWriter

    calls = {"n": 0}
    original = McapWriter.write

    def failing(self, t, tab):
        calls["n"] += 1
        if calls["n"] == 2:   # the tiny run has two chunks
            raise OSError("disk full")
        original(self, t, tab)

    monkeypatch.setattr(McapWriter, "write", failing)
    cfg = _tiny()
    with pytest.raises(RuntimeError, match="recordings of 'ff'.*disk full"):
        run_recorded(cfg, by_name("ff"), tmp_path, "ff")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ff.interrupted.mcap", "ff.interrupted.rrd"]
    assert inspect(tmp_path / "ff.interrupted.mcap").samples > 0
    # the command: one line, exit 1, no table
    calls["n"] = 0
    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text(_toml(cfg.model_dump()))
    out = tmp_path / "cli"
    res = CliRunner().invoke(app, ["run", str(cfg_path), "--out", str(out), "--scenario", "ff"])
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "recordings of 'ff' failed: disk full" in lines[0]
    assert not (out / "summary.csv").exists()


def test_compact_result_keeps_the_named_signals():
    cfg = _tiny()
    full = run_scenario(cfg, by_name("ff"))
    small = full.compact(("error", "u", "alpha_hat"))
    assert small.log.shape == (len(full.t), 3)
    np.testing.assert_array_equal(small.signal("u"), full.signal("u"))
    assert small.rms == full.rms and small.final("alpha_hat") == full.final("alpha_hat")
    with pytest.raises(KeyError, match="x1"):
        small.signal("x1")
    # estimates kept as their final value only
    tiny = full.compact(("error",), finals=("alpha_hat", "beta_hat"))
    assert tiny.log.shape == (len(full.t), 1)
    assert tiny.final("alpha_hat") == full.final("alpha_hat") and tiny.final("beta_hat") == full.final("beta_hat")
    with pytest.raises(KeyError, match="beta_hat"):
        tiny.signal("beta_hat")


def test_a_run_in_chunks_logs_what_a_run_in_one_piece_logs():
    """The loop continued across chunks (as when recording) gives the same log, row for row: the
    chain's record that belongs to a chunk's first row comes from the previous chunk's last sample."""
    cfg = _tiny()

    class Sink:
        def write(self, t, log, truth):
            pass

    whole = run_scenario(cfg, by_name("iss_hc"))
    chunked = run_scenario(cfg, by_name("iss_hc"), sink=Sink(), chunk=0.03)
    from piezorun.daq.chain import N_SIG

    assert not np.isnan(chunked.log[:, :N_SIG]).any()
    np.testing.assert_array_equal(chunked.log, whole.log)


def test_a_run_keeping_some_signals_holds_what_compact_keeps():
    """keep/finals: the loop logs chunk by chunk into one buffer; the result is compact(keep, finals)
    of the whole run, value for value (the memory no longer grows with every signal's log)."""
    cfg = _tiny()
    keep, finals = ("error", "u_act", "x1", "q_meas"), ("alpha_hat", "kq_hat")
    whole = run_scenario(cfg, by_name("iss_hc")).compact(keep, finals)
    kept = run_scenario(cfg, by_name("iss_hc"), chunk=0.03, keep=keep, finals=finals)
    assert kept.columns == whole.columns and kept.finals == whole.finals
    np.testing.assert_array_equal(kept.log, whole.log)
    assert kept.rms == whole.rms
    # only the tracking errors kept: the loop logs the other signals on each chunk's last row only
    errs = run_scenario(cfg, by_name("iss_hc"), chunk=0.03, log_all=False, keep=("error", "error_measured"),
                        finals=finals)
    assert errs.rms == whole.rms and errs.finals == whole.finals
    np.testing.assert_array_equal(errs.signal("error"), whole.signal("error"))
