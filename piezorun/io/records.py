"""Measured-record files read into columns: CSV (optionally gzip) via pandas, and piezorun MCAP.

Reading only: what the file holds, with the file line (CSV) or message number (MCAP) of every
sample, so that a caller's checks can name the row. A file that cannot be read raises
:class:`RecordFileError`, one line naming the file and the row.

Memory: the CSV is parsed in chunks of ``CHUNK_ROWS`` rows into one float64 array per column sized
from the file's line count; the MCAP chunk by chunk with only those four fields decoded with numpy,
into arrays sized from its summary. Each column is held once (a 36 M-sample record: 4 x 288 MB, no
row objects, no second copy).
"""

from __future__ import annotations

import gzip
import io
import os
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import signals as _signals

COLUMNS = ("t", "u", "x", "i")
REQUIRED = ("t", "u", "x")
CHUNK_ROWS = 1 << 18
LINE_BLOCK = 1 << 24      # bytes read at once to count lines
# float64 cannot resolve steps of timestamps this many times larger than the step (Unix epoch at
# 10 kHz: 1.7e9 s / 1e-4 s = 1.7e13; float64's ulp at 1.7e9 is 2.4e-7 s, 0.24 % of the step)
_EPOCH_RATIO = 1e9
MCAP_FIELDS = {"t": "t", "u": "u_act", "x": "x_meas", "i": "i_meas"}


class RecordFileError(ValueError):
    """A record file that cannot be read; ``str()`` is one line naming the file (and row)."""


def is_other_drive(name: str) -> bool:
    """A column / field named ``u_*`` (``u_2``, ``u_3``, ...) that is no signal of piezorun's own schema
    (``u_act``, ``u_star``, ``u_cmd`` are the recorded drive and controller signals, not other drives)."""
    return name.startswith("u_") and len(name) > 2 and name not in _signals.UNIT


@dataclass(frozen=True)
class OtherDrives:
    """Other measured drives of the same unit (issue 22): ``names`` (the columns, e.g. ``u_2``, in file
    order) and ``values`` (n, m) [V], one column per name; empty (m = 0) when none was recorded."""

    names: tuple[str, ...] = ()
    values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def __len__(self) -> int:
        return len(self.names)

    def __bool__(self) -> bool:
        return len(self.names) > 0

    def take(self, k) -> "OtherDrives":
        """The drives at sample index / slice / mask ``k`` (the rows a subset of the record keeps)."""
        if not self.names:
            return self
        return OtherDrives(self.names, np.ascontiguousarray(self.values[k]))

    @staticmethod
    def from_columns(cols: dict[str, np.ndarray]) -> "OtherDrives":
        if not cols:
            return OtherDrives()
        return OtherDrives(tuple(cols), np.stack([np.asarray(v, dtype=np.float64) for v in cols.values()], axis=1))


@dataclass
class RecordColumns:
    """The columns of a record file, SI units as the file states them.

    t [s] is relative to ``t_origin`` (the first timestamp, subtracted in extended precision when
    float64 could not resolve the steps; 0 otherwise). ``t_resolution`` [s]: the resolution the
    timestamps were printed with, set by the sampling check (0 until then). ``row(k)`` is the file
    line (CSV, 1-based) or message number (MCAP, 1-based) of sample k.
    """

    path: Path
    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    i: np.ndarray | None
    t_origin: float = 0.0
    t_resolution: float = 0.0
    row_word: str = "row"
    notes: list[str] = field(default_factory=list)
    _line_of: object = None
    drives: OtherDrives = field(default_factory=OtherDrives)

    def row(self, k: int) -> int:
        """File line / message number (1-based) of sample k."""
        return int(self._line_of(k)) if self._line_of is not None else int(k) + 1

    def where(self, k: int) -> str:
        return f"{self.row_word} {self.row(k)}"


def _err(path: Path, msg: str) -> RecordFileError:
    return RecordFileError(f"{path}: {msg}")


def join(parts: list[np.ndarray]) -> np.ndarray:
    """One float64 array from the chunks, each freed once copied (peak: the result plus one chunk,
    not twice the column as np.concatenate). Empties ``parts``."""
    if len(parts) == 1:
        return np.asarray(parts.pop(), dtype=np.float64)
    out = np.empty(sum(len(p) for p in parts), dtype=np.float64)
    pos = 0
    parts.reverse()
    while parts:
        p = parts.pop()
        out[pos:pos + len(p)] = p
        pos += len(p)
    return out


class _Column:
    """A float64 column filled chunk by chunk into one allocation (chunks held in a list and joined
    leave their freed memory in the heap: the process then peaks near twice the data)."""

    def __init__(self, capacity: int):
        self.buf = np.empty(max(capacity, 1), dtype=np.float64)
        self.n = 0

    def append(self, a: np.ndarray) -> None:
        if self.n + len(a) > len(self.buf):      # the line count was short (cannot happen for plain files)
            self.buf = np.resize(self.buf, max(2 * len(self.buf), self.n + len(a)))
        self.buf[self.n:self.n + len(a)] = a
        self.n += len(a)

    def array(self) -> np.ndarray:
        return self.buf[: self.n]


def _line_count(path: Path, gz: bool) -> int:
    """Newlines in the file (an upper bound of its data rows), counted in blocks of LINE_BLOCK bytes."""
    opener = gzip.open if gz else open
    count = 0
    with opener(path, "rb") as fh:
        while True:
            block = fh.read(LINE_BLOCK)
            if not block:
                break
            count += block.count(b"\n")
    return count + 1


# ----- CSV -----

def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(2) == b"\x1f\x8b"


def _text_lines(path: Path, gz: bool):
    """The file's lines as text (for row numbers and the raw cell of an error only)."""
    fh = gzip.open(path, "rt", encoding="utf-8-sig", newline="") if gz else open(
        path, "rt", encoding="utf-8-sig", newline="")
    with fh:
        yield from fh


class _Lines:
    """Maps a data-row index to its 1-based line in the file (pandas skips comments and blank lines)."""

    def __init__(self, path: Path, gz: bool):
        self.path, self.gz = path, gz
        self._cache: dict[int, tuple[int, str]] = {}

    def find(self, k: int) -> tuple[int, str]:
        if k in self._cache:
            return self._cache[k]
        seen_header = False
        j = -1
        for lineno, line in enumerate(_text_lines(self.path, self.gz), start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            if not seen_header:
                seen_header = True
                continue
            j += 1
            if j == k:
                self._cache[k] = (lineno, line.rstrip("\r\n"))
                return self._cache[k]
        return (-1, "")

    def __call__(self, k: int) -> int:
        return self.find(k)[0]


def _clean(name: str) -> str:
    """Header cell -> column name: BOM, quotes, blanks and a unit suffix ("t [s]", "x (m)") dropped."""
    s = str(name).replace("\ufeff", "").strip().strip('"').strip("'").strip()
    for sep in (" [", "[", " (", "("):
        if sep in s and s.endswith("]" if "[" in sep else ")"):
            s = s[: s.index(sep)].strip()
    return s


def read_csv_columns(path: str | Path) -> RecordColumns:
    """Columns t, u, x[, i] and other drives ``u_*`` [V] of a CSV (gzip read transparently); extra columns
    ignored, ``#`` lines skipped; a column named twice (``u_2`` and ``u_2 [V]``) refused."""
    import pandas as pd

    path = Path(path)
    gz = _is_gzip(path)
    lines = _Lines(path, gz)
    common = dict(comment="#", skip_blank_lines=True, encoding="utf-8-sig", compression="gzip" if gz else None,
                  skipinitialspace=True)
    try:
        head = pd.read_csv(path, nrows=5, dtype=str, **common)
    except UnicodeDecodeError:
        raise _err(path, "not a text (CSV) file (not UTF-8)") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise _err(path, f"corrupt gzip data ({exc})") from None
    except pd.errors.EmptyDataError:
        raise _err(path, "no header row") from None
    except pd.errors.ParserError as exc:
        raise _err(path, _parser_message(exc)) from None
    names = {_clean(c): c for c in head.columns}
    _refuse_duplicates(path, gz, common)
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        hl = _header_line(path, gz)
        raise _err(path, f"row {hl}: missing column(s) {', '.join(missing)} "
                         "(need t [s], u [V], x [m]; optional i [A])")
    if head.empty:
        raise _err(path, "no data rows")
    use = [c for c in COLUMNS if c in names]
    drives = [c for c in names if is_other_drive(c)]
    use += drives
    try:
        cap = _line_count(path, gz)
    except (OSError, EOFError, zlib.error) as exc:
        raise _err(path, f"corrupt gzip data ({exc})") from None
    cols = {c: _Column(cap) for c in use}
    n = 0
    try:
        # every column is tokenised (usecols would let a row with extra cells pass unseen); only
        # t, u, x, i are kept from each chunk, copied into one array per column sized from the line count
        reader = pd.read_csv(path, chunksize=CHUNK_ROWS, **common)
        for chunk in reader:
            for c in use:
                cols[c].append(_numeric(path, chunk[names[c]], c, n, lines))
            n += len(chunk)
    except UnicodeDecodeError:
        raise _err(path, "not a text (CSV) file (not UTF-8)") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise _err(path, f"corrupt gzip data ({exc})") from None
    except pd.errors.ParserError as exc:
        raise _err(path, _parser_message(exc)) from None
    data = {c: cols[c].array() for c in use}
    del cols
    t = data["t"]
    origin = 0.0
    if len(t) > 1:
        step = abs(float(t[-1] - t[0])) / (len(t) - 1)
        big = float(np.max(np.abs(t[[0, -1]])))
        if step == 0.0 or big / step > _EPOCH_RATIO or big * np.finfo(float).eps > 1e-4 * step:
            t, origin = _relative_time(path, names["t"], common, lines)
    return RecordColumns(path, t, data["u"], data["x"], data.get("i"), t_origin=origin,
                         row_word="row", _line_of=lines,
                         drives=OtherDrives.from_columns({c: data[c] for c in drives}))


def _refuse_duplicates(path: Path, gz: bool, common: dict) -> None:
    """A column of the record named twice in the header (pandas would rename the second ``u_2.1``)."""
    import pandas as pd

    raw = pd.read_csv(path, header=None, nrows=1, dtype=str, **common)
    seen: dict[str, int] = {}
    for k, cell in enumerate(raw.iloc[0].tolist(), start=1):
        c = _clean("" if cell is None or (isinstance(cell, float) and np.isnan(cell)) else cell)
        if c in COLUMNS or is_other_drive(c):
            if c in seen:
                raise _err(path, f"row {_header_line(path, gz)}: column {c} appears twice in the header "
                                 f"(cells {seen[c]} and {k}): which one is the record is ambiguous")
            seen[c] = k


def _header_line(path: Path, gz: bool) -> int:
    for lineno, line in enumerate(_text_lines(path, gz), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            return lineno
    return 1


def _parser_message(exc) -> str:
    import re

    m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
    if m:
        return f"row {m.group(2)}: {m.group(3)} cells, header has {m.group(1)}"
    return f"not a readable CSV ({str(exc).strip().splitlines()[0]})"


def _numeric(path: Path, s, name: str, offset: int, lines: _Lines) -> np.ndarray:
    """A column chunk as finite float64; the first bad cell named by its file line."""
    import pandas as pd

    if s.dtype.kind != "f" and s.dtype.kind not in "iu":
        v = pd.to_numeric(s, errors="coerce")
        bad = np.nonzero((v.isna() & s.notna()).to_numpy())[0]
        if len(bad):
            k = offset + int(bad[0])
            lineno, _ = lines.find(k)
            raise _err(path, f"row {lineno}: column {name}: not a number: {str(s.iloc[bad[0]]).strip()!r}")
        s = v
    # a copy: a view would keep the chunk's whole block (every column of a wide file) alive
    a = s.to_numpy(dtype=np.float64, na_value=np.nan, copy=True)
    fin = np.isfinite(a)
    if not fin.all():
        j = int(np.argmin(fin))
        lineno, raw = lines.find(offset + j)
        cell = _cell(raw, name, path, lines)
        what = f"{cell} is not a finite number" if cell else "empty cell"
        raise _err(path, f"row {lineno}: column {name}: {what}")
    return a


def _cell(raw: str, name: str, path: Path, lines: _Lines) -> str:
    """The text of column ``name`` in the raw line ``raw`` (for messages)."""
    header = None
    for line in _text_lines(lines.path, lines.gz):
        s = line.strip()
        if s and not s.startswith("#"):
            header = [_clean(c) for c in s.split(",")]
            break
    cells = [c.strip().strip('"') for c in raw.split("#")[0].split(",")]
    if header and name in header and header.index(name) < len(cells):
        return cells[header.index(name)]
    return ""


def _relative_time(path: Path, tname: str, common: dict, lines: _Lines) -> tuple[np.ndarray, float]:
    """t minus the first timestamp, from the text: integer and fraction parts subtracted apart, so
    steps of 1e-4 s on a Unix-epoch clock (1.7e9 s) keep their digits (float64 alone keeps 2.4e-7 s)."""
    import pandas as pd

    parts = []
    origin_int = origin_frac = None
    k0 = 0
    for chunk in pd.read_csv(path, usecols=[tname], chunksize=CHUNK_ROWS, dtype=str, **common):
        s = chunk[tname].str.strip()
        sci = s.str.contains("[eE]", regex=True)
        if sci.any():
            # an exponent form carries few digits: float64 is as exact as the text
            ip = pd.to_numeric(s, errors="coerce").to_numpy()
            fp = np.zeros(len(s))
        else:
            sp = s.str.partition(".")
            neg = sp[0].str.startswith("-").to_numpy()
            ip = pd.to_numeric(sp[0], errors="coerce").to_numpy(dtype=np.float64)
            fp = pd.to_numeric("0." + sp[2].where(sp[2] != "", "0"), errors="coerce").to_numpy(dtype=np.float64)
            fp = np.where(neg, -fp, fp)
        bad = ~np.isfinite(ip) | ~np.isfinite(fp)
        if bad.any():
            j = int(np.argmax(bad))
            raise _err(path, f"row {lines(k0 + j)}: column t: not a number: {s.iloc[j]!r}")
        if origin_int is None:
            origin_int, origin_frac = float(ip[0]), float(fp[0])
        # integers below 2^53 subtract exactly; the fractions are each exact to 1e-16 s
        parts.append((ip - origin_int) + (fp - origin_frac))
        k0 += len(s)
    return join(parts), origin_int + origin_frac


# ----- MCAP -----

def is_mcap(path: str | Path) -> bool:
    """The file starts with MCAP's magic bytes (whatever its name: a renamed or .partial recording)."""
    with open(path, "rb") as fh:
        return fh.read(5) == b"\x89MCAP"


def read_mcap_columns(path: str | Path) -> RecordColumns:
    """t, u_act, x_meas[, i_meas] (and other drives ``u_*`` [V], fields another writer may add) of a piezorun MCAP, chunk by chunk (a truncated file: its complete
    chunks, as ``piezorun inspect`` recovers them, with a note saying so)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    from .mcap_writer import TOPIC

    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    dec = _Decoder(_message_count(path))
    complete = False
    problem = ""
    with open(path, "rb") as fh:
        magic = fh.read(8)
        fh.seek(0)
        if magic[:5] != b"\x89MCAP":
            raise _err(path, "not an MCAP file (no MCAP magic bytes at the start)")
        try:
            for rec in StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Chunk):
                    dec.chunk(rec, schemas, channels, TOPIC)
                elif isinstance(rec, Message):
                    dec.records([rec], schemas, channels, TOPIC)
                elif isinstance(rec, Footer):
                    complete = True
        except (McapError, EOFError, ValueError, OSError, zlib.error) as exc:
            problem = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        except Exception as exc:  # noqa: BLE001 - truncation surfaces as any decoding error of the reader
            problem = type(exc).__name__
    n = dec.count()
    if n == 0 and not complete:
        raise _err(path, "truncated MCAP recording with no samples: the run was stopped before its first "
                         "chunk was written, so there is nothing to recover (`piezorun inspect` says the same); "
                         "record the run again")
    if not dec.names:
        raise _err(path, f"MCAP file with no piezorun samples (no messages on {TOPIC}): not a piezorun recording")
    if dec.names and any(MCAP_FIELDS[c] not in dec.names for c in REQUIRED):
        missing = [MCAP_FIELDS[c] for c in REQUIRED if MCAP_FIELDS[c] not in dec.names]
        raise _err(path, f"MCAP recording has no field {', '.join(missing)} (not a piezorun scenario recording)")
    cols = dec.columns()
    notes = []
    if not complete:
        state = "damaged" if "crc" in problem.lower() else "truncated"
        notes.append(f"{state} MCAP recording ({problem or 'no footer'}): read its {n} complete messages "
                     f"(t up to {cols['t'][-1]:.6g} s), as `piezorun inspect` recovers them")
    if "i" in cols and not np.isfinite(cols["i"]).any():
        cols.pop("i")                  # no current recorded
    # the recorder writes every sample, NaN where a signal is not defined yet (start-up): drop those rows
    keep = np.ones(n, bool)
    for c in cols.values():
        keep &= np.isfinite(c)
    if not keep.all():
        idx = np.nonzero(keep)[0]
        cols = {k: v[keep] for k, v in cols.items()}
        line_of = lambda k, idx=idx: int(idx[k]) + 1  # noqa: E731
    else:
        line_of = None
    drives = OtherDrives.from_columns({c: v for c, v in cols.items() if is_other_drive(c)})
    return RecordColumns(path, cols["t"], cols["u"], cols["x"], cols.get("i"), row_word="message",
                         notes=notes, _line_of=line_of, drives=drives)


def _message_count(path: Path) -> int:
    """Messages a complete file's summary counts (the columns' capacity); a guess for a truncated one."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is not None and summary.statistics is not None:
            return int(summary.statistics.message_count)
    except Exception:  # noqa: BLE001 - a truncated file has no summary; the columns then grow
        pass
    return max(1 << 16, path.stat().st_size // 256)


class _Decoder:
    """Decodes the chunks' Sample messages into the four columns with numpy: every message of a piezorun
    recording has every field present at a fixed offset (io/mcap_writer.py's encode); the first
    message of each chunk is checked against protobuf's own decoding."""

    def __init__(self, capacity: int = 1 << 16):
        self.capacity = capacity
        self.names: list[str] = []
        self.parts: dict[str, _Column] = {}
        self.offsets: dict[str, int] = {}
        self.fieldmap: dict[str, str] = {}
        self.size = 0
        self.cls = None

    def count(self) -> int:
        return self.parts["t"].n if "t" in self.parts else 0

    def columns(self) -> dict[str, np.ndarray]:
        return {c: col.array() for c, col in self.parts.items()}

    def _schema(self, schema) -> None:
        from .mcap_writer import message_class

        self.cls = message_class(schema.data)
        fields = list(self.cls.DESCRIPTOR.fields)
        self.names = [f.name for f in fields]
        pos = 0
        offs = {}
        for f in sorted(fields, key=lambda f: f.number):
            pos += 1 if f.number < 16 else 2
            offs[f.name] = pos
            pos += 8
        self.size = pos
        # the record's four fields and any other drive ``u_*`` (a field of another writer's schema)
        self.fieldmap = {c: m for c, m in MCAP_FIELDS.items() if m in offs}
        self.fieldmap.update({m: m for m in self.names if is_other_drive(m)})
        self.offsets = {c: offs[m] for c, m in self.fieldmap.items()}
        self.parts = {c: _Column(self.capacity) for c in self.offsets}

    def chunk(self, chunk, schemas, channels, topic) -> None:
        if chunk.compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        else:
            data = chunk.data
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise ValueError("chunk CRC mismatch")
        self._walk(memoryview(data), schemas, channels, topic)

    def _walk(self, buf: memoryview, schemas, channels, topic) -> None:
        from mcap.records import Channel, Schema

        pos, n = 0, len(buf)
        while pos + 9 <= n:
            op = buf[pos]
            length = int.from_bytes(buf[pos + 1:pos + 9], "little")
            body = buf[pos + 9:pos + 9 + length]
            if op == 0x05:  # message: a run of equal-size messages is decoded at once
                size = 9 + length
                m = (n - pos) // size
                block = np.frombuffer(buf[pos:pos + m * size], np.uint8).reshape(m, size)
                # same opcode, length and channel as the first
                same = (block[:, 0] == 0x05) & np.all(block[:, 1:11] == block[0, 1:11], axis=1)
                m = int(np.argmin(same)) if not same.all() else m
                cid = int.from_bytes(body[0:2], "little")
                ch = channels.get(cid)
                if ch is not None and ch.topic == topic:
                    if self.cls is None:
                        self._schema(schemas[ch.schema_id])
                    self._decode(block[:m], 9 + 22)
                pos += m * size
                continue
            if op == 0x03:
                schemas_rec = Schema.read(_stream(body))
                schemas[schemas_rec.id] = schemas_rec
            elif op == 0x04:
                ch = Channel.read(_stream(body))
                channels[ch.id] = ch
            pos += 9 + length

    def records(self, msgs, schemas, channels, topic) -> None:
        for msg in msgs:
            ch = channels.get(msg.channel_id)
            if ch is None or ch.topic != topic:
                continue
            if self.cls is None:
                self._schema(schemas[ch.schema_id])
            m = self.cls.FromString(msg.data)
            for c, name in self.fieldmap.items():
                self.parts[c].append(np.array([getattr(m, name)]))

    def _decode(self, block: np.ndarray, data_start: int, fixed: bool = True) -> None:
        if not fixed or block.shape[1] - data_start != self.size:
            # not the fixed layout (another writer): protobuf per message
            for row in block:
                m = self.cls.FromString(row[data_start:].tobytes())
                for c, name in self.fieldmap.items():
                    self.parts[c].append(np.array([getattr(m, name)]))
            return
        first = self.cls.FromString(block[0, data_start:].tobytes())
        cols = {}
        for c, off in self.offsets.items():
            col = np.ascontiguousarray(block[:, data_start + off:data_start + off + 8]).view("<f8").ravel()
            ref = getattr(first, self.fieldmap[c])
            if not (col[0] == ref or (np.isnan(col[0]) and np.isnan(ref))):
                # not piezorun's fixed layout after all (another writer): protobuf per message
                self._decode(block, data_start, fixed=False)
                return
            cols[c] = col
        for c, col in cols.items():
            self.parts[c].append(col)


def _stream(body: memoryview):
    """A record body as the stream mcap's record classes read from."""
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(bytes(body)))


# ----- writing -----

def write_csv(path: str | Path, cols: dict[str, np.ndarray], comment: str = "") -> None:
    """Atomic CSV (gzip if the name ends in .gz) with a header row; full double precision."""
    path = Path(path)
    names = list(cols)
    arr = np.stack([cols[n] for n in names], axis=1)
    buf = io.StringIO()
    if comment:
        for line in comment.splitlines():
            buf.write(f"# {line}\n")
    buf.write(",".join(names) + "\n")
    np.savetxt(buf, arr, delimiter=",", fmt="%.17g")
    data = buf.getvalue().encode()
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)     # mkstemp's 0600 would make the record private to its writer
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
