"""Recordings: every signal in Rerun and MCAP, read back equal; decimation; determinism; interruption."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from piezorun import config
from piezorun.experiments.fig3 import voltage_charge_loop
from piezorun.cli.main import app
from piezorun.experiments.loop import LOG_SIGNALS
from piezorun.experiments.runner import run_scenario, scenario_samples
from piezorun.experiments.scenarios import by_name
from piezorun.experiments.table4 import run_table4
from piezorun.io import rerun_writer as rw
from piezorun.io import signals as sig
from piezorun.io.inspect import inspect
from piezorun.io.load import read_rrd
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


def _rrd_chunks(path):
    """entity -> list of (names, times or None for static, values) of a recording."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from rerun.chunk import RrdReader

        chunks = list(RrdReader(str(path)).stream().to_chunks())
    names, data = {}, {}
    for c in chunks:
        rb = c.to_record_batch()
        cols = rb.schema.names
        if "SeriesLines:names" in cols:
            names[c.entity_path] = rb.column(cols.index("SeriesLines:names"))[0].as_py()
        if "Scalars:scalars" in cols:
            t = rb.column(cols.index("time")).cast("int64").to_numpy() if "time" in cols else None
            v = np.array(rb.column(cols.index("Scalars:scalars")).to_pylist())
            data.setdefault(c.entity_path, []).append((t, v))
    return names, data


def test_rrd_holds_every_signal_and_reads_back_equal(recorded):
    """Every signal, in viewer units, read back to SI within the rounding of the unit factor."""
    cfg, res, paths = recorded
    names, t, values, units = read_rrd(paths["rrd"])
    assert names == list(sig.NAMES)
    np.testing.assert_array_equal(np.round(t * 1e9).astype(np.int64), sig.time_ns(res.t))
    tab = sig.table(res.log, res.truth)
    np.testing.assert_allclose(values, tab, rtol=5e-16, atol=0)
    assert units["x1"] == "m" and units["alpha_true"] == "1/V"


def test_rrd_viewer_units_static_constants_and_convergence(recorded):
    """nm / µC / mA in names and values, names in words with the symbol; every varying signal a series
    of one entity on one time column; constants logged once, static; convergence in %."""
    cfg, res, paths = recorded
    labels, data = _rrd_chunks(paths["rrd"])
    tab = sig.table(res.log, res.truth)
    col = {n: tab[:, j] for j, n in enumerate(sig.NAMES)}
    names = labels[rw.SIGNALS]
    assert "stage position (x1) [nm]" in names and "charge (q) [µC]" in names and "current (i) [mA]" in names
    t, v = data[rw.SIGNALS][0]
    np.testing.assert_array_equal(v[:, names.index("stage position (x1) [nm]")], col["x1"][: len(v)] * 1e9)
    temporal = [e for e, parts in data.items() if any(t is not None for t, _ in parts) and not e.startswith("/loop")]
    assert sorted(temporal) == sorted([rw.SIGNALS, rw.CONVERGENCE])   # one time column for every signal
    # constant over the run: one static value, on its own entity (true values; x_effect: no effect here)
    for name, entity in (("alpha_true", "/estimates/alpha/alpha_true"), ("x_effect", "/plant/position/x_effect")):
        (t, v), = data[entity]
        assert t is None and v.shape == (1, 1) and np.all(col[name] == col[name][0])
    assert labels["/plant/position/x_effect"] == ["displacement of the plant effect (x_effect) [nm]"]
    statics = sum(1 for parts in data.values() for t, _ in parts if t is None)
    assert statics >= len(sig.ESTIMATES) + 1
    est = {"alpha": "alpha_hat", "beta": "beta_hat", "gamma": "gamma_hat", "kq": "kq_hat", "b0bar": "b0bar_hat"}
    conv = np.concatenate([p[1] for p in data[rw.CONVERGENCE]])
    every = rw.CONVERGENCE_EVERY
    for p in rw.CONVERGENCE_PARAMS:
        k = [n.partition("(")[2].partition(")")[0] for n in labels[rw.CONVERGENCE]].index(p)
        want = (col[est[p]] / col[f"{p}_true"] - 1) * 100
        np.testing.assert_allclose(conv[:, k], want[::every][: len(conv)], rtol=1e-12)


def test_rrd_is_no_larger_than_the_mcap(recorded):
    """Issue 24 item 4: the .rrd at most the .mcap's size for the same signals (it had been 2x: an
    entity per quantity, each with its own row ids and time column)."""
    _, _, paths = recorded
    assert paths["rrd"].stat().st_size <= paths["mcap"].stat().st_size


def test_a_signal_constant_at_first_is_recorded_from_the_start():
    """A candidate for static data (constant in the first batch) that changes later is sent with
    its past: every sample is in the recording."""
    import tempfile

    n = 60
    t = np.arange(n) * 1e-3
    tab = np.ones((n, len(sig.SPECS)))
    j = sig.NAMES.index("x_effect")
    tab[40:, j] = 2.0
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "a.rrd")
        w = rw.RerunWriter(path, config_hash="h", scenario="s", properties={})
        w.BATCH = 20
        for k in range(0, n, 10):
            w.write(t[k:k + 10], tab[k:k + 10])
        w.close()
        names, tt, values, _ = read_rrd(path)
    np.testing.assert_allclose(values[:, names.index("x_effect")], tab[:, j], rtol=5e-16)
    np.testing.assert_allclose(values[:, names.index("x1")], 1.0, rtol=5e-16)
    assert len(tt) == n


def test_the_rrd_writer_keeps_no_chunk_it_has_sent():
    """A chunk handed to the writer is not held after it was sent: the times kept for a late-changing
    constant's past are a copy, not views of the caller's chunk table (t and the table in one array)."""
    import gc
    import tempfile
    import weakref

    n = 30
    with tempfile.TemporaryDirectory() as d:
        w = rw.RerunWriter(os.path.join(d, "a.rrd"), config_hash="h", scenario="s", properties={})
        w.BATCH = 10
        refs = []
        for k in range(0, n, 10):
            rows = np.ones((10, 1 + len(sig.SPECS)))   # t and the table in one array, as the recorder hands them
            rows[:, 0] = (k + np.arange(10)) * 1e-3
            refs.append(weakref.ref(rows))
            w.write(rows[:, 0], rows[:, 1:])
            del rows
        gc.collect()
        assert w._held   # constant columns wait for close, with the times sent so far
        assert all(r() is None for r in refs)
        w.close()


def test_blueprint_holds_the_views_it_should():
    bp = rw.blueprint()
    left, right = bp.root_container.contents
    views = [(v.class_identifier, str(v.name), str(v.origin)) for c in (left, right) for v in c.contents]
    assert views == [
        ("TimeSeries", "reference (yr, grey) and stage position (x1, blue) [nm]", rw.SIGNALS),
        ("TimeSeries", "tracking error (error = x1 - yr) [nm]", rw.SIGNALS),
        ("TimeSeries", "control signal (u, blue) and compensated command (u_star, orange) [V]", rw.SIGNALS),
        ("TimeSeries", "parameter convergence: estimate vs true value [%]", rw.CONVERGENCE),
        ("2D", "Fig. 3: actuator voltage vs charge", "/loop"),
    ]


def test_views_show_their_series_in_a_range_without_the_start_transient(tmp_path):
    """Issue 25 item 5: each view shows only its series (visible_series of the one entity), its y range
    is set by the data after the warm-up (a start transient 30x the steady error does not set it); the
    convergence view keeps the start, with headroom above for its legend (top right, off the data)."""
    n = 2000
    t = np.arange(n) * 1e-3
    tab = np.ones((n, len(sig.SPECS)))
    rng = np.random.default_rng(0)
    for name in ("x1", "yr", "u", "u_star", "alpha_hat"):
        tab[:, sig.NAMES.index(name)] = rng.standard_normal(n)
    e = sig.NAMES.index("error")
    tab[:, e] = 1e-9 * np.sin(t * 50)          # +-1 nm steady error
    tab[:50, e] = 30e-9                        # the start transient, inside the warm-up
    w = rw.RerunWriter(tmp_path / "a.rrd", config_hash="h", scenario="s", properties={}, settle_s=0.5)
    w.write(t, tab)
    w.close()
    shown = [[w.names[k] for k, v in enumerate(vis) if v] for vis in w._visible]
    assert sorted(shown[0]) == ["reference (yr) [nm]", "stage position (x1) [nm]"]
    assert shown[1] == ["tracking error (error) [nm]"]
    assert sorted(shown[2]) == ["compensated command (u_star) [V]", "control signal (u) [V]"]
    assert not any(w._visible[3]) and len(w.conv_names) == len(rw.CONVERGENCE_PARAMS)   # its own entity
    lo, hi = w.ranges()[1]
    steady = tab[t >= 0.5, e] * 1e9
    span = steady.max() - steady.min()
    assert lo == pytest.approx(steady.min() - 0.05 * span) and hi == pytest.approx(steady.max() + 0.05 * span)
    assert hi < 5.0                            # not the 30 nm transient
    conv = (tab[:, sig.NAMES.index("alpha_hat")] / tab[:, sig.NAMES.index("alpha_true")] - 1) * 100
    c = conv[::rw.CONVERGENCE_EVERY]
    assert w.ranges()[3] == pytest.approx((c.min() - 0.05 * np.ptp(c), c.max() + rw.HEADROOM * np.ptp(c)))


def test_same_run_gives_rrd_files_equal_unordered_not_bytes(tmp_path):
    """What the writer's docstring says: same data (rerun rrd compare --unordered), other bytes."""
    cfg = _tiny()
    paths = []
    for d in ("a", "b"):
        rec = ScenarioRecorder(tmp_path / d, cfg, "ff")
        res = run_scenario(cfg, by_name("ff"), sink=rec, chunk=0.03)
        paths.append(rec.finish(voltage_charge_loop(res, cfg.reference.frequency_hz))["rrd"])
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    c = subprocess.run([RERUN, "rrd", "compare", "--unordered", str(paths[0]), str(paths[1])],
                       capture_output=True, text=True, env=env)
    assert c.returncode == 0, c.stdout + c.stderr
    assert paths[0].read_bytes() != paths[1].read_bytes()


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
    n = scenario_samples(cfg)[1]   # the run's samples (a digested result keeps no time grid)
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
    assert r.exit_code == 0 and f"{rw.SIGNALS}:x1" in r.output
    r = runner.invoke(app, ["inspect", str(paths["rrd"].with_suffix(".txt"))])
    assert r.exit_code == 2
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = runner.invoke(app, ["view", str(paths["rrd"].parent)], env=env)
    assert r.exit_code == 0 and "no display" in r.output and "iss_hc.rrd" in r.output


def _start_long_run(tmp_path):
    """A 30 s run of one scenario in a child process: its recordings alone (300 chunks of 0.1 s, ~7 s of the
    writers' time) keep it running long after the first chunks are on disk. (With 40 substeps its sensor
    errors were 60 M samples, 1.9 GB drawn before the first chunk: 180 s at a load of 20.)"""
    d = config.load(SHORT).model_dump()
    d["reference"]["duration"] = 30.0
    d["experiment"]["warmup"] = 1.0
    cfg_path = tmp_path / "long.toml"
    cfg_path.write_text(_toml(d))
    out = tmp_path / "out"
    # a job started in the background without job control inherits SIGINT ignored (and Python then
    # installs no KeyboardInterrupt handler): the child gets the default disposition, as at a terminal
    proc = subprocess.Popen([sys.executable, "-m", "piezorun.cli", "run", str(cfg_path), "--out", str(out),
                             "--scenario", "ff"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait_for_data(out / f"ff.mcap.{proc.pid}.partial", proc)
    except BaseException:
        proc.kill()   # a failed wait leaves no 30 s run behind
        proc.communicate()
        raise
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


def test_mcap_file_holds_what_mcaps_own_writer_holds(tmp_path):
    """The file built from mcap's public records holds, read by mcap's own reader (CRCs checked),
    the messages, metadata and statistics that mcap's Writer.add_message writes one by one."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from piezorun.io import mcap_writer as mw

    rng = np.random.default_rng(3)
    n = 30000
    t = np.arange(n) * 2e-5
    tab = rng.standard_normal((n, len(sig.SPECS)))
    meta = {"piezorun": {"k": "v"}, "units": {"x1": "m"}}
    fast = tmp_path / "fast.mcap"
    w = mw.McapWriter(fast, metadata=meta, log_start_ns=1_700_000_000 * 10**9)
    w.write(t[:12345], tab[:12345])   # two calls: chunk boundaries must carry over
    w.write(t[12345:], tab[12345:])
    w.close()
    slow = tmp_path / "slow.mcap"
    with open(slow, "wb") as fh:
        ref = Writer(fh, compression=CompressionType.ZSTD)
        ref.start(profile=mw.PROFILE, library="piezorun")
        sid = ref.register_schema(name=mw.SCHEMA_NAME, encoding="protobuf",
                                  data=mw.file_descriptor_set().SerializeToString())
        cid = ref.register_channel(topic=mw.TOPIC, message_encoding="protobuf", schema_id=sid,
                                   metadata=mw.channel_metadata())
        for name, record in meta.items():
            ref.add_metadata(name, record)
        ns = sig.time_ns(t) + 1_700_000_000 * 10**9
        rows = mw.encode(np.c_[t, tab])
        for k in range(n):
            ref.add_message(channel_id=cid, log_time=int(ns[k]), publish_time=int(ns[k]), data=rows[k].tobytes(),
                            sequence=k)
        ref.finish()

    def content(path):
        with open(path, "rb") as fh:
            r = make_reader(fh, validate_crcs=True)
            s = r.get_summary()
            msgs = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for _, c, m in r.iter_messages()]
            md = {m.name: dict(m.metadata) for m in r.iter_metadata()}
            return msgs, md, s.statistics, [(x.name, x.data) for x in s.schemas.values()], \
                [ci.uncompressed_size for ci in s.chunk_indexes]

    a, b = content(fast), content(slow)
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]
    # chunks close, as mcap's do, at the first message past CHUNK_SIZE (mcap's first chunk also
    # holds schema and channel: here they precede the chunks, so that the boundaries shift)
    size = len(mw.encode(np.c_[t[:1], tab[:1]])[0]) + 31
    assert a[4][:-1] == [(mw.CHUNK_SIZE // size + 1) * size] * (len(a[4]) - 1) and len(a[4]) == len(b[4])
    names, values, _ = mw.read(fast)
    np.testing.assert_array_equal(values, np.c_[t, tab])
    np.testing.assert_array_equal(mw.read(slow)[1], values)   # mcap's layout (schema in the chunk) reads too


def test_mcap_start_time_and_default_bytes(tmp_path):
    from piezorun.io import mcap_writer as mw

    t = np.arange(100) * 1e-3
    tab = np.zeros((100, len(sig.SPECS)))
    out = []
    for k, start in enumerate((0, 0, 5 * 10**9)):
        p = tmp_path / f"{k}.mcap"
        w = mw.McapWriter(p, metadata={}, log_start_ns=start)
        w.write(t, tab)
        w.close()
        out.append(p)
    assert out[0].read_bytes() == out[1].read_bytes()
    from mcap.reader import make_reader

    with open(out[2], "rb") as fh:
        st = make_reader(fh).get_summary().statistics
    assert st.message_start_time == 5 * 10**9 and st.message_end_time == 5 * 10**9 + 99 * 10**6
    assert mw.read(out[2])[1][-1, 0] == t[-1]   # the field t stays simulation time


def test_truncated_mcap_read_says_what_it_is(recorded, tmp_path):
    from piezorun.io.mcap_writer import McapReadError

    _, _, paths = recorded
    raw = paths["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(McapReadError, match="truncated .* complete messages; `piezorun inspect` recovers"):
        read(cut)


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
    original = McapWriter.write_rows   # what the recorder calls (t and the signal table in one array)

    def failing(self, rows):
        calls["n"] += 1
        if calls["n"] == 2:   # the tiny run has two chunks
            raise OSError("disk full")
        original(self, rows)

    monkeypatch.setattr(McapWriter, "write_rows", failing)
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


def test_config_log_start_sets_the_mcap_log_time(tmp_path):
    """[recording] log_start_ns: the MCAP's first message is logged at that time (default 0)."""
    from mcap.reader import make_reader

    from piezorun import config
    from piezorun.experiments.scenarios import by_name
    from piezorun.experiments.table4 import run_table4

    d = config.load(Path(__file__).resolve().parents[1] / "configs" / "ci_short.toml").model_dump()
    d["reference"]["duration"], d["experiment"]["warmup"] = 0.1, 0.05
    d["recording"] = {"log_start_ns": 1765000000000000000}
    run_table4(config.from_dict(d), tmp_path, scenarios=[by_name("ff")], study=False, figures=False)
    with open(tmp_path / "ff.mcap", "rb") as f:
        first = next(iter(make_reader(f).iter_messages()))[2]
    assert first.log_time == 1765000000000000000


def test_inspect_of_a_partial_rrd_prints_no_raw_sdk_warning(tmp_path, monkeypatch, capfd):
    """Issue 25: `inspect` of a killed run's .rrd.partial printed the SDK's RerunWarning ('RRD file has no
    footer/manifest ... legacy format'); the incompleteness is the inspect note's to say."""
    import rerun.chunk as rchunk

    from piezorun.io import inspect as insp

    class Reader:
        def __init__(self, path):
            warnings.warn("RRD file has no footer/manifest: legacy format", UserWarning, stacklevel=2)

        def stream(self):
            return self

        def to_chunks(self):
            return iter(())

    monkeypatch.setattr(rchunk, "RrdReader", Reader)
    p = tmp_path / "ff.rrd.123.partial"
    p.write_bytes(b"")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        info = insp.inspect(p)
    assert not info.complete and "a .partial file" in info.notes[0]
    assert "footer" not in capfd.readouterr().err


def test_inspect_says_what_the_manifest_says_of_the_file(tmp_path, monkeypatch):
    """Issue 25: README promised it; inspect printed nothing of the manifest when all was well."""
    import rerun.chunk as rchunk

    from piezorun.io import inspect as insp
    from piezorun.io.outdir import MANIFEST, Manifest

    class Reader:
        def __init__(self, path):
            pass

        def stream(self):
            return self

        def to_chunks(self):
            return iter(())

    monkeypatch.setattr(rchunk, "RrdReader", Reader)
    p = tmp_path / "ff.rrd"
    p.write_bytes(b"12345")
    m = Manifest(config_hash="abcd" * 4, config_name="ci_short", status="complete", files={"ff.rrd": {"bytes": 5}})
    (tmp_path / MANIFEST).write_text(m.to_json())
    notes = insp.inspect(p).notes
    assert f"{MANIFEST}: ff.rrd listed, 5 bytes (matching the file); run complete, config ci_short (abcdabcdabcdabcd)" in notes


def test_mcap_channel_carries_units_and_descriptions_and_a_profile(tmp_path):
    """Issue 25: the channel metadata was empty (units only in a file-level record), the header profile ''."""
    from mcap.reader import make_reader

    from piezorun.io import mcap_writer as mw

    p = tmp_path / "m.mcap"
    w = mw.McapWriter(p, metadata={"units": {}})
    w.write(np.arange(3) * 2e-5, np.zeros((3, len(sig.SPECS))))
    w.close()
    with open(p, "rb") as fh:
        r = make_reader(fh, validate_crcs=True)
        header = r.get_header()
        (channel,) = r.get_summary().channels.values()
    assert header.profile == "piezorun"
    for spec in sig.SPECS:
        assert channel.metadata[f"unit.{spec.name}"] == spec.unit
        assert channel.metadata[f"description.{spec.name}"].startswith(f"{spec.name} [{spec.unit}]: ")
    assert channel.metadata["unit.t"] == "s"
