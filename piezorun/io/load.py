"""A recording as a pandas DataFrame, and its export to Parquet or CSV.

``load("ff.mcap")`` or ``load("ff.rrd")``: one row per recorded sample, column ``t`` [s] and one
column per signal in SI units (``df.attrs["units"]`` maps each column to its unit), the same
for both formats (the .rrd's viewer units are converted back; its derived ``/convergence``
series are not signals and are left out).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from . import signals as sig
from .atomic import atomic_path
from .records import is_other_drive


class LoadError(ValueError):
    """A file that cannot be loaded; ``str()`` is one line naming it."""


def read_rrd(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray, dict[str, str]]:
    """(signal names, t [s], (n, signals) values in SI, units) of a piezorun .rrd.

    Reads the chunks with rerun's RrdReader; rows are ordered by time per entity (a recording's
    chunk order is not fixed). Signals logged as static (constant over the run) are repeated."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rerun.chunk import RrdReader

        try:
            chunks = list(RrdReader(str(path)).stream().to_chunks())
        except Exception as exc:  # noqa: BLE001 - the SDK's errors name no type of their own
            raise LoadError(f"{path}: not a readable Rerun recording ({exc})") from None
    labels: dict[str, list[str]] = {}
    temporal: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    static: dict[str, np.ndarray] = {}
    for c in chunks:
        if c.entity_path.startswith(("/loop", "/__")):
            continue
        rb = c.to_record_batch()
        cols = rb.schema.names
        if "SeriesLines:names" in cols:
            labels[c.entity_path] = [str(x) for x in rb.column(cols.index("SeriesLines:names"))[0].as_py()]
        if "Scalars:scalars" in cols:
            col = rb.column(cols.index("Scalars:scalars"))
            v = np.asarray(col.values.to_numpy(zero_copy_only=False), dtype=float).reshape(rb.num_rows, -1)
            if "time" in cols:
                t = rb.column(cols.index("time")).cast("int64").to_numpy()
                temporal.setdefault(c.entity_path, []).append((t, v))
            else:
                static[c.entity_path] = v[-1]
    t_ns = None
    series: dict[str, np.ndarray] = {}
    for entity, parts in temporal.items():
        t = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        order = np.argsort(t, kind="stable")
        if t_ns is None or len(t) > len(t_ns):
            t_ns = t[order]
        for k, label in enumerate(labels.get(entity, [])):
            series[label] = v[order, k]
    if t_ns is None:
        raise LoadError(f"{path}: no time series in this recording")
    for entity, v in static.items():
        for k, label in enumerate(labels.get(entity, [])):
            series[label] = np.full(len(t_ns), v[k])
    by_name = {label.partition(" [")[0]: (label, arr) for label, arr in series.items()}
    names = [s.name for s in sig.SPECS if s.name in by_name]
    if not names:
        raise LoadError(f"{path}: not a piezorun recording (no signal of piezorun's schema)")
    values = np.empty((len(t_ns), len(names)))
    units = {}
    for j, name in enumerate(names):
        label, arr = by_name[name]
        if len(arr) != len(t_ns):
            raise LoadError(f"{path}: signal {name} has {len(arr)} samples, the recording {len(t_ns)}")
        unit = sig.SPECS[sig.NAMES.index(name)].unit
        values[:, j] = arr / sig.display(unit)[1]
        units[name] = unit
    return names, t_ns * 1e-9, values, units


def load(path: str | Path) -> pd.DataFrame:
    """A piezorun recording (.mcap or .rrd) as a DataFrame: ``t`` [s] and every signal [SI];
    units in ``df.attrs["units"]``. A truncated .mcap raises LoadError (``piezorun inspect``
    recovers its complete chunks)."""
    from .mcap_writer import McapReadError, read

    path = Path(path)
    if not path.is_file():
        raise LoadError(f"{path}: no such file")
    if path.suffix == ".mcap":
        try:
            names, values, meta = read(path)
        except McapReadError as exc:
            raise LoadError(str(exc)) from None
        # another writer's other drives u_2, u_3, ... are volts like u (io/records.is_other_drive)
        units = {n: meta.get("units", {}).get(n, "s" if n == "t" else "V" if is_other_drive(n) else "")
                 for n in names}
        df = pd.DataFrame(values, columns=names)
    elif path.suffix == ".rrd":
        names, t, values, units = read_rrd(path)
        df = pd.DataFrame(values, columns=names)
        df.insert(0, "t", t)
        units = {"t": "s", **units}
    else:
        raise LoadError(f"{path}: unknown recording type (expected .mcap or .rrd)")
    df.attrs["units"] = units
    df.attrs["source"] = str(path)
    return df


def export(path: str | Path, to: str = "parquet", out: str | Path | None = None) -> Path:
    """Write the recording ``path`` as ``to`` ("parquet" or "csv") to ``out`` (default: beside it,
    with that suffix); written atomically. Parquet keeps the units as column metadata of the file
    (key ``piezorun.units``); the CSV's header names them (``x1 [m]``). Returns the path written."""
    if to not in ("parquet", "csv"):
        raise LoadError(f"--to: {to!r} is not a format (choose parquet or csv)")
    df = load(path)
    dst = Path(out) if out is not None else Path(path).with_suffix(f".{to}")
    units = df.attrs["units"]
    with atomic_path(dst) as tmp:
        if to == "parquet":
            import json

            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            meta = dict(table.schema.metadata or {})
            meta[b"piezorun.units"] = json.dumps(units).encode()
            pq.write_table(table.replace_schema_metadata(meta), tmp)
        else:
            df.rename(columns={c: f"{c} [{units.get(c, '')}]" for c in df.columns}).to_csv(
                tmp, index=False, float_format="%.17g", lineterminator="\n")
    return dst
