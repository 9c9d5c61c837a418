"""Measured-run files (io/records.py, analysis/measured.py) and the checks before fitting
(analysis/record_checks.py): what labs write is read, what cannot be used is refused with its row."""

import gzip

import numpy as np
import pytest

from piezorun.analysis.measured import MIN_SAMPLES, MeasuredError, read_run
from piezorun.analysis.record_checks import check_record
from piezorun.io import signals as sig
from piezorun.io.mcap_writer import McapWriter, recover


def sine_record(n=4000, fs=5000.0, seed=0, f=2.0):
    """A slow-sine record: x follows u (100 nm/V) with 5 nm noise, i the charge's derivative."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    u = 50 + 50 * np.sin(2 * np.pi * f * t)
    x = 1e-7 * u + 5e-9 * rng.standard_normal(n)
    i = 1e-6 * np.gradient(u, t) + 1e-8 * rng.standard_normal(n)
    return t, u, x, i


def write(path, cols, fmt="%.17g", header=None, comments=()):
    names = header or ",".join(cols)
    lines = [f"# {c}" for c in comments] + [names]
    arr = np.stack(list(cols.values()), axis=1)
    lines += [",".join(fmt % v for v in row) for row in arr]
    path.write_text("\n".join(lines) + "\n")
    return path


def refused(path, needle):
    with pytest.raises(MeasuredError) as exc:
        read_run(path, check=True)
    msg = str(exc.value)
    assert msg.startswith(str(path)) and needle in msg and "\n" not in msg, msg
    return msg


# ----- formats labs have -----

def test_same_values_as_the_text(tmp_path):
    t, u, x, i = sine_record()
    p = write(tmp_path / "r.csv", {"t": t, "u": u, "x": x, "i": i})
    run = read_run(p)
    ref = np.loadtxt(p, delimiter=",", skiprows=1)
    assert np.array_equal(run.u, ref[:, 1]) and np.array_equal(run.x, ref[:, 2]) and np.array_equal(run.i, ref[:, 3])
    assert run.T == pytest.approx(2e-4, rel=1e-12) and np.allclose(run.t, t, rtol=0, atol=1e-15)


def test_bom_quoted_header_units_comments_extra_columns_gzip(tmp_path):
    t, u, x, i = sine_record()
    text = '\ufeff"t [s]","temp","u [V]","x [m]"\n' + "".join(
        f"{a:.6f},{20 + k % 3},{float(b)!r},{float(c)!r}\n" + ("# operator note\n\n" if k == 100 else "")
        for k, (a, b, c) in enumerate(zip(t, u, x)))
    p = tmp_path / "lab.csv.gz"
    p.write_bytes(gzip.compress(("# exported by the lab\n" + text).encode("utf-8")))
    run = read_run(p)
    assert len(run.t) == len(t) and run.i is None
    assert np.array_equal(run.x, x)


def test_rows_are_file_lines_past_comments(tmp_path):
    t, u, x, _ = sine_record()
    lines = ["# a", "t,u,x"] + [f"{a:.6f},{float(b)!r},{float(c)!r}" for a, b, c in zip(t, u, x)]
    lines.insert(50, "# mid-file comment")
    lines[2000] = lines[2000].replace(",", ",oops", 1)
    p = tmp_path / "c.csv"
    p.write_text("\n".join(lines) + "\n")
    refused(p, "row 2001: column u: not a number: 'oops")
    lines[2000] = lines[2000].replace("oops", "") + ",7"
    p.write_text("\n".join(lines) + "\n")
    refused(p, "row 2001: 4 cells, header has 3")


def test_timestamps_printed_to_four_digits_are_uniform(tmp_path):
    """The issue's case: a 0.021 s step printed to 4 digits read as steps of 0.0211 and 0.021."""
    fs = 1 / 0.0210526        # 47.5 Hz would be refused for its rate: 95 Hz with the same rounding
    fs = 2 * fs
    n = 6000
    t = np.arange(n) / fs
    rng = np.random.default_rng(1)
    u = 50 + 50 * np.sin(2 * np.pi * 0.5 * t)
    x = 1e-7 * u + 1e-9 * rng.standard_normal(n)
    p = write(tmp_path / "r4.csv", {"t": t, "u": u, "x": x}, fmt="%.4f")
    # u and x printed to 4 decimals too: x of 1e-5 m would be zero, so write x with full precision
    text = "t,u,x\n" + "".join(f"{a:.4f},{b:.4f},{float(c)!r}\n" for a, b, c in zip(t, u, x))
    p.write_text(text)
    run = read_run(p)
    assert run.T == pytest.approx(1 / fs, rel=1e-6)
    assert any("printed to 0.0001 s" in w for w in run.warnings)
    # a lost row is still a lost row
    lines = text.splitlines()
    del lines[4000]
    p.write_text("\n".join(lines) + "\n")
    refused(p, "row 4001: non-uniform sampling")


def test_unix_epoch_time_at_10_khz(tmp_path):
    """float64 holds 1.7e9 s to 2.4e-7 s, 0.24 % of the step: the first timestamp is taken off the text."""
    n = 3000
    t, u, x, _ = sine_record(n, fs=10000.0)
    text = "t,u,x\n" + "".join(f"1734200000.{k:04d},{float(b)!r},{float(c)!r}\n" for k, (b, c) in enumerate(zip(u, x)))
    p = tmp_path / "epoch.csv"
    p.write_text(text)
    run = read_run(p)
    assert run.T == pytest.approx(1e-4, rel=1e-9)
    assert run.t_origin == 1734200000.0 and run.t[0] == pytest.approx(0.0, abs=1e-9)
    assert any("absolute clock" in w for w in run.warnings)


def test_short_and_slow_records_accepted_down_to_the_limits(tmp_path):
    # 1 Hz: a quasi-static tester's rate (issue 22 item 4; a creep hold at 3.6 Hz is well above it)
    t, u, x, _ = sine_record(MIN_SAMPLES, fs=1.0, f=0.01)
    assert len(read_run(write(tmp_path / "ok.csv", {"t": t, "u": u, "x": x})).t) == MIN_SAMPLES
    refused(write(tmp_path / "short.csv", {"t": t[:-1], "u": u[:-1], "x": x[:-1]}), "too short to fit: 499 samples")
    refused(write(tmp_path / "slow.csv", {"t": t * 1.25, "u": u, "x": x}), "sample rate 0.8 Hz is below 1 Hz")


def test_not_text(tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"t,u,x\n\xff\xfe\x00" * 100)
    refused(p, "not a text (CSV) file")


# ----- MCAP -----

def mcap(path, n=6000, fs=5000.0):
    t, u, x, i = sine_record(n, fs)
    tab = np.zeros((n, len(sig.NAMES)))
    col = {s: k for k, s in enumerate(sig.NAMES)}
    tab[:, col["u_act"]], tab[:, col["x_meas"]], tab[:, col["i_meas"]] = u, x, i
    tab[:10, col["x_meas"]] = np.nan    # start-up rows without a measurement
    w = McapWriter(path, metadata={})
    for s in range(0, n, 1000):
        w.write(t[s:s + 1000], tab[s:s + 1000])
    w.close()
    return t, u, x, i


def test_mcap_same_values(tmp_path):
    t, u, x, i = mcap(tmp_path / "r.mcap")
    run = read_run(tmp_path / "r.mcap")
    assert np.array_equal(run.x, x[10:]) and np.array_equal(run.i, i[10:]) and run.warnings == []


def test_truncated_mcap_read_as_inspect_recovers_it(tmp_path):
    mcap(tmp_path / "r.mcap", n=60000)
    data = (tmp_path / "r.mcap").read_bytes()
    p = tmp_path / "killed.mcap"
    p.write_bytes(data[: len(data) * 2 // 3])
    names, values, complete, _ = recover(p)
    run = read_run(p)
    assert not complete and len(run.t) == len(values) - 10 > 0
    assert any("truncated MCAP recording" in w and "piezorun inspect" in w for w in run.warnings)
    p.write_bytes(data[:400])
    refused(p, "truncated MCAP recording with no samples")
    p.write_bytes(b"PK\x03\x04" + bytes(1000))
    refused(p, "not an MCAP file")


# ----- degenerate records (issue 16) -----

def run_of(tmp_path, t, u, x, i=None, name="d.csv"):
    cols = {"t": t, "u": u, "x": x} | ({"i": i} if i is not None else {})
    return write(tmp_path / name, cols)


def test_good_records_pass_the_checks(tmp_path):
    t, u, x, i = sine_record()
    run = read_run(run_of(tmp_path, t, u, x, i), check=True)
    assert run.i is not None and run.warnings == []
    # a step and a long hold with creep: the input excites no band for long, the correlation carries it
    n, fs = 20000, 1000.0
    t = np.arange(n) / fs
    u = np.where(t > 1.0, 100.0, 0.0)
    x = 1e-7 * u * (1 + 0.1 * (1 - np.exp(-np.maximum(t - 1.0, 0) / 5.0))) + 2e-9 * np.random.default_rng(2).standard_normal(n)
    assert read_run(run_of(tmp_path, t, u, x, name="step.csv"), check=True).warnings == []


@pytest.mark.parametrize("case,needle", [
    ("x_constant", "column x is constant"),
    ("x_noise", "column x does not respond to u"),
    ("u_zero", "column u is zero in every row"),
    ("u_constant", "column u is constant"),
    ("x_huge", "column x: 1e+300 m is outside a physical range"),
    ("x_metres", "column x: 2 m is outside a physical range"),
    ("u_huge", "column u: 200000 V is outside a physical range"),
])
def test_degenerate_records_refused_before_fitting(tmp_path, case, needle):
    t, u, x, i = sine_record()
    rng = np.random.default_rng(3)
    if case == "x_constant":
        x = np.full_like(x, 3e-6)
    elif case == "x_noise":
        x = 5e-8 * rng.standard_normal(len(x))
    elif case == "u_zero":
        u = np.zeros_like(u)
    elif case == "u_constant":
        u = np.full_like(u, 12.5)
    elif case == "x_huge":
        x = x.copy()
        x[1234] = 1e300
    elif case == "x_metres":
        x = x.copy()
        x[1234] = 2.0
    elif case == "u_huge":
        u = u.copy()
        u[99] = 2e5
    msg = refused(run_of(tmp_path, t, u, x, i), needle)
    if case in ("x_huge", "x_metres"):
        assert "row 1236" in msg     # header on line 1, sample 0 on line 2
    if case == "u_huge":
        assert "row 101" in msg


@pytest.mark.parametrize("case", ["zero", "constant", "noise"])
def test_dead_current_dropped_with_a_warning(tmp_path, case):
    t, u, x, i = sine_record()
    i = {"zero": np.zeros_like(i), "constant": np.full_like(i, 1e-6),
         "noise": 1e-6 * np.random.default_rng(4).standard_normal(len(i))}[case]
    run = read_run(run_of(tmp_path, t, u, x, i))
    warnings = check_record(run)
    assert run.i is None and any("current column i" in w and "displacement alone" in w for w in warnings)


def test_noise_unrelated_to_u_is_refused_for_multisines_too(tmp_path):
    rng = np.random.default_rng(5)
    n, fs = 20000, 10000.0
    t = np.arange(n) / fs
    u = 20 * rng.standard_normal(n)
    x_resp = np.convolve(u, np.exp(-np.arange(50) / 10.0) * 1e-8, mode="same")
    assert read_run(run_of(tmp_path, t, u, x_resp + 1e-8 * rng.standard_normal(n), name="ok.csv"), check=True)
    refused(run_of(tmp_path, t, u, 1e-8 * rng.standard_normal(n), name="bad.csv"), "does not respond to u")


# ----- long records (issue 14 item 10, the reading side) -----

def test_reading_holds_each_column_once(tmp_path, monkeypatch):
    """numpy's allocations (traced) peak near one float64 copy of the four columns, not several."""
    import tracemalloc

    from piezorun.analysis import measured
    from piezorun.io import records

    # the fixed-size working blocks made small beside the record, so what scales with it shows
    monkeypatch.setattr(records, "CHUNK_ROWS", 8192)
    monkeypatch.setattr(records, "LINE_BLOCK", 1 << 16)
    monkeypatch.setattr(measured, "_BLOCK", 8192)
    n = 200000
    t, u, x, i = sine_record(n, fs=10000.0)
    p = write(tmp_path / "long.csv", {"t": t, "u": u, "x": x, "i": i})
    data = 4 * 8 * n
    read_run(write(tmp_path / "warm.csv", dict(zip("tuxi", sine_record(MIN_SAMPLES)))))   # imports done
    tracemalloc.start()
    try:
        run = read_run(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(run.t) == n
    # measured 1.21: the columns once plus ~1.4 MB of pandas' buffers that do not grow with the record
    assert peak < 1.3 * data, peak / data


def test_long_mcap_decoded_per_chunk(tmp_path):
    """Per-chunk numpy decoding gives the values the recording's own reader gives (speed: benchmarks)."""
    from piezorun.io.mcap_writer import read

    n = 40000
    t, u, x, i = mcap(tmp_path / "r.mcap", n=n)
    run = read_run(tmp_path / "r.mcap")
    names, values, _ = read(tmp_path / "r.mcap")
    assert np.array_equal(run.x, values[10:, names.index("x_meas")])


def test_mcap_found_by_its_bytes_not_its_name(tmp_path):
    """A killed run's `<scenario>.mcap.<pid>.partial`, or a recording renamed to .csv, is still an MCAP."""
    t, u, x, i = mcap(tmp_path / "r.mcap")
    for name in ("ff.mcap.4242.partial", "renamed.csv"):
        p = tmp_path / name
        p.write_bytes((tmp_path / "r.mcap").read_bytes())
        assert np.array_equal(read_run(p).x, x[10:])
    refused(tmp_path, "not a file")


# ----- fuzz (issue 16): a usable record or one line, never a traceback -----

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_BASE = None


def _base_lines():
    global _BASE
    if _BASE is None:
        t, u, x, i = sine_record(MIN_SAMPLES + 100)
        _BASE = ["t,u,x,i"] + [f"{a!r},{float(b)!r},{float(c)!r},{float(d)!r}" for a, b, c, d in zip(t, u, x, i)]
    return list(_BASE)


CELLS = ["", "nan", "inf", "-inf", "1e309", "abc", '"', "0x10", "1e300", "-0", " 5 ", "1,2", "\x00", "é"]
MUTATION = st.one_of(
    st.tuples(st.just("cell"), st.integers(1, 599), st.integers(0, 3), st.sampled_from(CELLS)),
    st.tuples(st.just("delete"), st.integers(0, 599)),
    st.tuples(st.just("duplicate"), st.integers(1, 599)),
    st.tuples(st.just("swap"), st.integers(1, 599), st.integers(1, 599)),
    st.tuples(st.just("comment"), st.integers(0, 599)),
    st.tuples(st.just("truncate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("bytes"), st.integers(0, 599), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("crlf")),
    st.tuples(st.just("bom")),
)


def _mutate(lines, muts) -> bytes:
    extra = b""
    crlf = bom = False
    cut = None
    for m in muts:
        kind = m[0]
        if kind == "cell" and m[1] < len(lines):
            cells = lines[m[1]].split(",")
            cells[m[2] % len(cells)] = m[3]
            lines[m[1]] = ",".join(cells)
        elif kind == "delete" and m[1] < len(lines):
            del lines[m[1]]
        elif kind == "duplicate" and m[1] < len(lines):
            lines.insert(m[1], lines[m[1]])
        elif kind == "swap" and max(m[1], m[2]) < len(lines):
            lines[m[1]], lines[m[2]] = lines[m[2]], lines[m[1]]
        elif kind == "comment":
            lines.insert(min(m[1], len(lines)), "# note")
        elif kind == "truncate":
            cut = m[1]
        elif kind == "bytes" and m[1] < len(lines):
            extra = m[2]
            lines[m[1]] = lines[m[1]] + "\ue000"
        elif kind == "crlf":
            crlf = True
        elif kind == "bom":
            bom = True
    text = ("\r\n" if crlf else "\n").join(lines) + "\n"
    data = text.encode("utf-8").replace("\ue000".encode(), extra)
    if bom:
        data = b"\xef\xbb\xbf" + data
    if cut is not None:
        data = data[: int(len(data) * cut)]
    return data


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(MUTATION, min_size=1, max_size=3))
def test_fuzz_csv_mutations(tmp_path, muts):
    p = tmp_path / "fuzz.csv"
    p.write_bytes(_mutate(_base_lines(), muts))
    try:
        run = read_run(p, check=True)
    except MeasuredError as exc:
        msg = str(exc)
        assert msg.startswith(str(p)) and "\n" not in msg and "Traceback" not in msg
        return
    for v in (run.t, run.u, run.x) + ((run.i,) if run.i is not None else ()):
        assert np.all(np.isfinite(v))
    assert len(run.t) >= MIN_SAMPLES and run.T > 0


def test_mcap_of_another_protobuf_writer(tmp_path):
    """Messages serialised by protobuf itself (proto3 leaves zero fields out: sizes vary) through mcap's
    own Writer: decoded per message, the same values."""
    from mcap.writer import Writer

    from piezorun.io.mcap_writer import SCHEMA_NAME, TOPIC, file_descriptor_set, message_class

    n = 3000
    t, u, x, i = sine_record(n)
    u = np.round(u)                       # some samples exactly 0 V: left out of their message
    fds = file_descriptor_set().SerializeToString()
    cls = message_class(fds)
    p = tmp_path / "other.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name=SCHEMA_NAME, encoding="protobuf", data=fds)
        cid = w.register_channel(topic=TOPIC, message_encoding="protobuf", schema_id=sid)
        for k in range(n):
            msg = cls(t=t[k], u_act=u[k], x_meas=x[k], i_meas=i[k]).SerializeToString()
            w.add_message(cid, log_time=int(t[k] * 1e9), data=msg, publish_time=int(t[k] * 1e9))
        w.finish()
    run = read_run(p)
    assert np.array_equal(run.u, u) and np.array_equal(run.x, x) and np.array_equal(run.i, i)


def test_written_csv_has_the_usual_mode(tmp_path):
    import os

    from piezorun.analysis.measured import write_csv

    t, u, x, i = sine_record(600)
    write_csv(tmp_path / "w.csv.gz", {"t": t, "u": u, "x": x})
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "w.csv.gz").stat().st_mode & 0o777 == 0o666 & ~mask
    assert np.array_equal(read_run(tmp_path / "w.csv.gz").x, x)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flip=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_fuzz_damaged_mcap(tmp_path, cut, flip):
    """A recording cut anywhere or with a byte flipped: its complete chunks, or one line."""
    src = tmp_path / "src.mcap"
    if not src.exists():
        mcap(src, n=20000)
    data = bytearray(src.read_bytes())
    if flip is not None:
        data[int(flip * (len(data) - 1))] ^= 0x5A
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data[: max(1, int(cut * len(data)))]))
    try:
        run = read_run(p, check=True)
    except MeasuredError as exc:
        assert str(exc).startswith(str(p)) and "\n" not in str(exc)
        return
    assert np.all(np.isfinite(run.x)) and np.all(np.isfinite(run.u)) and len(run.t) >= MIN_SAMPLES
