"""Other measured drives of one unit (issue 22): CSV columns / MCAP fields ``u_2``, ``u_3``, ... [V].

Read into ``MeasuredRun.drives`` (names + an (n, m) array), the same values as the text / the
messages; validated like u (finite, not constant, in a physical range); a column named twice is
refused in one line naming it; records without them read as before; inspect and export keep them.
"""

import numpy as np
import pytest

from piezorun.analysis.measured import MeasuredError, read_run, write_csv
from piezorun.io.records import is_other_drive


def record(n=3000, fs=2000.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    u = 50 + 50 * np.sin(2 * np.pi * 3 * t)
    u2 = 20 * np.sin(2 * np.pi * 7 * t + 0.3)
    u3 = rng.standard_normal(n)
    x = 1e-7 * u + 3e-8 * u2 + 2e-9 * rng.standard_normal(n)
    return t, u, x, u2, u3


def refused(path, needle, check=False):
    with pytest.raises(MeasuredError) as exc:
        read_run(path, check=check)
    msg = str(exc.value)
    assert needle in msg and msg.startswith(str(path)) and "\n" not in msg, msg


def test_names_that_are_other_drives():
    assert is_other_drive("u_2") and is_other_drive("u_y") and is_other_drive("u_3")
    # piezorun's own controller / chain signals and the drive itself are not
    assert not any(is_other_drive(c) for c in ("u", "u_", "u_act", "u_star", "u_cmd", "x", "du"))


def test_csv_other_drives_same_values_in_file_order(tmp_path):
    t, u, x, u2, u3 = record()
    p = tmp_path / "r.csv.gz"
    write_csv(p, {"t": t, "u_3": u3, "u": u, "x": x, "u_2 [V]": u2})
    run = read_run(p, check=True)
    assert run.drives.names == ("u_3", "u_2")
    assert run.drives.values.shape == (len(t), 2)
    assert np.array_equal(run.drives.values[:, 0], u3) and np.array_equal(run.drives.values[:, 1], u2)
    assert np.array_equal(run.u, u)
    # a subset of the record keeps its rows of the drives
    assert np.array_equal(run.drives.take(slice(10, 20)).values, run.drives.values[10:20])


def test_record_without_other_drives_reads_as_before(tmp_path):
    t, u, x, _, _ = record()
    p = tmp_path / "r.csv"
    write_csv(p, {"t": t, "u": u, "x": x, "u_star": u, "note": x})
    run = read_run(p, check=True)
    assert not run.drives and len(run.drives) == 0 and run.drives.names == ()


@pytest.mark.parametrize("header, needle", [
    ("t,u,x,u_2,u_2", "column u_2 appears twice in the header (cells 4 and 5)"),
    ("t,u,x,u_2 [V],u_2", "column u_2 appears twice in the header (cells 4 and 5)"),
    ("t,u,x,u,u_2", "column u appears twice in the header (cells 2 and 4)"),
])
def test_duplicate_columns_refused_naming_them(tmp_path, header, needle):
    t, u, x, u2, _ = record()
    p = tmp_path / "dup.csv"
    p.write_text("# a comment\n" + header + "\n" + "".join(f"{a!r},{b!r},{c!r},{d!r},{d!r}\n"
                                                           for a, b, c, d in zip(t, u, x, u2)))
    refused(p, "row 2: " + needle)


def test_other_drive_validated_like_u(tmp_path):
    t, u, x, u2, _ = record()
    write_csv(tmp_path / "const.csv", {"t": t, "u": u, "x": x, "u_2": np.full(len(t), 3.0)})
    refused(tmp_path / "const.csv", "column u_2 is constant (3 V in every row)", check=True)
    big = u2.copy()
    big[100] = 2e5
    write_csv(tmp_path / "big.csv", {"t": t, "u": u, "x": x, "u_2": big})
    refused(tmp_path / "big.csv", "row 102: column u_2: 200000 V is outside a physical range", check=True)
    lines = (tmp_path / "big.csv").read_text().splitlines()
    lines[51] = ",".join(lines[51].split(",")[:3] + ["nan"])
    (tmp_path / "nan.csv").write_text("\n".join(lines) + "\n")
    refused(tmp_path / "nan.csv", "row 52: column u_2: nan is not a finite number")


def other_writer_mcap(path, t, u, x, u2, u3):
    """An MCAP of another protobuf writer whose schema adds fields u_2, u_3 (mcap's own Writer)."""
    from mcap.writer import Writer

    from piezorun.io.mcap_writer import FIELDS, SCHEMA_NAME, TOPIC, file_descriptor_set, message_class

    fds = file_descriptor_set(FIELDS + ("u_2", "u_3")).SerializeToString()
    cls = message_class(fds)
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(name=SCHEMA_NAME, encoding="protobuf", data=fds)
        cid = w.register_channel(topic=TOPIC, message_encoding="protobuf", schema_id=sid)
        for k in range(len(t)):
            msg = cls(t=t[k], u_act=u[k], x_meas=x[k], u_2=u2[k], u_3=u3[k]).SerializeToString()
            w.add_message(cid, log_time=int(round(t[k] * 1e9)), data=msg, publish_time=int(round(t[k] * 1e9)))
        w.finish()


def test_mcap_fields_u2_u3_read_inspected_and_exported(tmp_path):
    from piezorun.io.inspect import inspect_mcap
    from piezorun.io.load import export, load

    t, u, x, u2, u3 = record(n=1500)
    p = tmp_path / "other.mcap"
    other_writer_mcap(p, t, u, x, u2, u3)
    run = read_run(p, check=True)
    assert run.drives.names == ("u_2", "u_3")
    assert np.array_equal(run.drives.values, np.c_[u2, u3]) and np.array_equal(run.u, u)
    info = inspect_mcap(p)
    assert ("u_2", "V") in info.signals and ("u_3", "V") in info.signals
    df = load(p)
    assert np.array_equal(df["u_2"].to_numpy(), u2) and df.attrs["units"]["u_3"] == "V"
    out = export(p, to="csv", out=tmp_path / "other.csv")
    assert "u_2 [V]" in out.read_text().splitlines()[0]
