"""What a recording holds: signals with units, sample count, duration; partial MCAP recovery."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

from .records import is_other_drive



class RecordingError(ValueError):
    """An unreadable recording; ``str()`` is one line naming the file."""


@dataclass
class RecordingInfo:
    path: Path
    kind: str
    signals: list[tuple[str, str]]       # (name, unit)
    samples: int
    duration: float                      # s
    complete: bool = True
    notes: list[str] = field(default_factory=list)


def inspect_mcap(path: Path) -> RecordingInfo:
    """From the summary section when the file is complete; else recover the complete chunks."""
    from mcap.reader import make_reader

    from .mcap_writer import message_class, recover

    summary = None
    meta: dict = {}
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            summary = reader.get_summary()
            if summary is not None:
                meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception:  # noqa: BLE001 - a truncated file has no readable summary
        summary = None
    if summary is not None and summary.statistics is not None and summary.schemas:
        schema = next(iter(summary.schemas.values()))
        names = [f.name for f in message_class(schema.data).DESCRIPTOR.fields]
        st = summary.statistics
        units = meta.get("units", {})
        sig = [(n, units.get(n, "V" if is_other_drive(n) else "?")) for n in names if n != "t"]
        dur = (st.message_end_time - st.message_start_time) * 1e-9
        return RecordingInfo(path, "mcap", sig, st.message_count, dur, True, [])
    names, values, complete, meta = recover(path)
    if not names:
        raise RecordingError(f"{path}: not a readable MCAP file (no complete chunk)")
    note = f"recovered {len(values)} complete messages" + (f" (t up to {values[-1, 0]:.6f} s)" if len(values) else "")
    units = meta.get("units", {})
    sig = [(n, units.get(n, "V" if is_other_drive(n) else "?")) for n in names if n != "t"]
    dur = float(values[-1, 0] - values[0, 0]) if len(values) > 1 else 0.0
    return RecordingInfo(path, "mcap", sig, len(values), dur, complete,
                         [("truncated file: " if not complete else "no summary: ") + note])


def inspect_rrd(path: Path) -> RecordingInfo:
    import pyarrow as pa

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from rerun.chunk import RrdReader

        try:
            chunks = list(RrdReader(str(path)).stream().to_chunks())
        except Exception as exc:  # noqa: BLE001
            raise RecordingError(f"{path}: not a readable Rerun recording ({exc})") from None
    names: dict[str, list[str]] = {}
    rows: dict[str, int] = {}
    times: list[int] = []
    for c in chunks:
        rb = c.to_record_batch()
        cols = rb.schema.names
        if "SeriesLines:names" in cols:
            names[c.entity_path] = [str(x) for x in rb.column(cols.index("SeriesLines:names"))[0].as_py()]
        if "Scalars:scalars" in cols and "time" in cols:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + rb.num_rows
            tcol = rb.column(cols.index("time")).cast(pa.int64()).to_numpy()
            if len(tcol):
                times += [int(tcol.min()), int(tcol.max())]
    sig = []
    for entity in sorted(names):
        for label in names[entity]:
            name, _, unit = label.partition(" [")
            sig.append((f"{entity}:{name}", unit.rstrip("]")))
    samples = max(rows.values()) if rows else 0
    dur = (max(times) - min(times)) * 1e-9 if times else 0.0
    if path.name.endswith(".partial"):
        return RecordingInfo(path, "rrd", sig, samples, dur, False,
                             ["incomplete: a .partial file (the run did not finish); read up to its last chunk"])
    return RecordingInfo(path, "rrd", sig, samples, dur)


def _kind(path: Path) -> str | None:
    """'mcap' or 'rrd' from the name: ``x.mcap``, or ``x.mcap.partial``/``x.mcap.<pid>.partial``."""
    parts = path.name.split(".")
    if parts[-1] == "partial":
        parts = parts[:-1]
        if parts and parts[-1].isdigit():
            parts = parts[:-1]
    return parts[-1] if len(parts) > 1 and parts[-1] in ("mcap", "rrd") else None


def inspect(path: str | Path) -> RecordingInfo:
    """What ``path`` holds; notes say when it is incomplete or its folder's manifest disowns it."""
    from .outdir import file_note

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    kind = _kind(path)
    if kind is None:
        raise RecordingError(f"{path}: unknown recording type (expected .rrd or .mcap)")
    info = inspect_mcap(path) if kind == "mcap" else inspect_rrd(path)
    if not path.name.endswith(".partial") and (note := file_note(path)) is not None:
        info.notes.append(note)
    return info
