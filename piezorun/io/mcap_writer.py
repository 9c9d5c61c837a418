"""MCAP recording of a scenario: one protobuf message per sample on one topic.

The schema (``piezorun.Sample``: ``t`` and one double per signal, SI units, listed in the
``units`` metadata) is built in Python as a FileDescriptorSet, so no protoc is needed. Messages
are encoded with numpy, every field present (valid proto3 wire format, fixed length, fast).

The file is built here against the MCAP specification with mcap's public record classes
(``mcap.records``, ``mcap.data_stream.RecordBuilder``); no private state of mcap's ``Writer``
is touched and no module is patched. Layout: magic, header, schema, channel and metadata
records, then zstd chunks (level ``LEVEL``) of whole messages, each followed by its message
index; the summary repeats schema and channel and holds statistics, chunk and metadata indexes
and summary offsets. log_time = publish_time = ``log_start_ns`` + simulation time [ns]
(``log_start_ns`` = 0 by default, so the same run gives the same bytes). Tested with mcap
1.6.0 only (pin ``mcap>=1.6,<2``).
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, Metadata, MetadataIndex, Schema, Statistics,
    SummaryOffset,
)

from . import signals as sig

MAGIC = b"\x89MCAP0\r\n"
# zstd level of the chunks: compression is most of the writer's CPU. On the ISS + HC table (150 000
# messages of 626 bytes, 1 MB chunks; thread CPU per chunk, 2026-12-21): -7 compresses to 0.72 in
# 1.9 ms, -5 to 0.65 in 2.4 ms, -10 to 0.80 in 1.4 ms, 1 to 0.59 in 5.5 ms, the default 3 to 0.59 in
# 7.4 ms: -7 takes ~0.05 s per scenario off the run for a file 10 % larger than at -5
LEVEL = -7
CHUNK_SIZE = 1 << 20   # bytes of messages after which a chunk is closed (mcap's default)

TOPIC = "/piezorun/signals"
SCHEMA_NAME = "piezorun.Sample"
FIELDS = ("t",) + sig.NAMES


PROFILE = "piezorun"
"""The header's profile: one protobuf piezorun.Sample per sample, SI units in the channel metadata."""


def channel_metadata() -> dict[str, str]:
    """The channel's metadata: ``unit.<field>`` (SI unit) and ``description.<field>`` (what it is:
    the subsystem entity it belongs to) of every field of the message."""
    meta = {"unit.t": "s", "description.t": "simulation time since the reference started"}
    for spec in sig.SPECS:
        meta[f"unit.{spec.name}"] = spec.unit
        what = "true value" if spec.column < 0 else "logged signal"
        meta[f"description.{spec.name}"] = f"{spec.name} [{spec.unit}]: {what} of {spec.entity}"
    return meta


def file_descriptor_set(fields=FIELDS) -> descriptor_pb2.FileDescriptorSet:
    fdp = descriptor_pb2.FileDescriptorProto(name="piezorun_sample.proto", package="piezorun", syntax="proto3")
    msg = fdp.message_type.add(name="Sample")
    for i, name in enumerate(fields, start=1):
        msg.field.add(name=name, number=i, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    return descriptor_pb2.FileDescriptorSet(file=[fdp])


def message_class(schema_data: bytes):
    """Python message class from a serialised FileDescriptorSet (for reading back)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(SCHEMA_NAME))


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _layout(n_fields: int) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Tag bytes of every field (wire type 1, fixed 64-bit) and the offsets of their payloads."""
    row = bytearray()
    spans = []
    for i in range(1, n_fields + 1):
        row += _varint((i << 3) | 1)
        spans.append((len(row), len(row) + 8))
        row += b"\0" * 8
    return np.frombuffer(bytes(row), dtype=np.uint8), spans


def encode(values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(n, fields) doubles -> (n, bytes) uint8: one serialised Sample per row (into ``out``,
    rows of the record array, if given)."""
    values = np.ascontiguousarray(values, dtype="<f8")
    n, m = values.shape
    tmpl, _ = _layout(m)
    if out is None:
        out = np.empty((n, len(tmpl)), dtype=np.uint8)
    out[:] = tmpl
    raw = values.view(np.uint8).reshape(n, m, 8)
    # fields 1-15 have a one-byte tag, 16-2047 a two-byte one: two runs of fixed-stride payloads,
    # each copied at once
    k = min(m, 15)
    out[:, :9 * k].reshape(n, k, 9)[:, :, 1:] = raw[:, :k]
    if m > k:
        out[:, 9 * k:].reshape(n, m - k, 10)[:, :, 2:] = raw[:, k:]
    return out


class McapWriter:
    """Streams chunks of the signal table into an .mcap file (see the module docstring).

    ``log_start_ns``: log time of t = 0 [ns since the Unix epoch]; 0 keeps files byte-identical
    across runs, a wall-clock start makes viewers show dates instead of 1970."""

    def __init__(self, path: str | Path, *, metadata: dict[str, dict[str, str]], log_start_ns: int = 0,
                 chunk_size: int = CHUNK_SIZE):
        self._fh = open(path, "wb")
        self._start_ns = int(log_start_ns)
        self._chunk_size = int(chunk_size)
        self._zstd = zstandard.ZstdCompressor(level=LEVEL)
        self._fields = len(FIELDS)
        self._size = len(_layout(self._fields)[0]) + 31   # bytes of one message record
        self._per_chunk = self._chunk_size // self._size + 1   # mcap closes a chunk once it exceeds chunk_size
        # the next chunk's message records, filled in place (the varying bytes only: sequence, times, values)
        # and compressed from there: one copy of the values per message, no concatenation, no bytes copy
        self._buf: np.ndarray | None = None
        self._n_pending = 0                                      # rows of _buf filled
        self.schema = Schema(id=1, name=SCHEMA_NAME, encoding="protobuf",
                             data=file_descriptor_set().SerializeToString())
        self.channel = Channel(id=1, topic=TOPIC, message_encoding="protobuf", schema_id=1,
                               metadata=channel_metadata())
        self.cid = self.channel.id
        self.seq = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._n_messages = 0
        self._t_first: int | None = None
        self._t_last = 0
        b = RecordBuilder()
        # a custom profile (the MCAP spec's "ros1"/"ros2" do not apply): a reader knows the conventions below
        Header(profile=PROFILE, library="piezorun").write(b)
        self.schema.write(b)
        self.channel.write(b)
        for name, record in metadata.items():
            start = b.count
            Metadata(name=name, metadata={k: str(v) for k, v in record.items()}).write(b)
            self._metadata_indexes.append(MetadataIndex(offset=len(MAGIC) + start, length=b.count - start, name=name))
        self._fh.write(MAGIC + b.end())

    def write(self, t: np.ndarray, tab: np.ndarray) -> None:
        """Append one message per row of ``tab`` at times ``t`` [s]; every full chunk is compressed and
        written at once."""
        self.write_rows(np.c_[t, tab])

    def write_rows(self, values: np.ndarray) -> None:
        """Append one message per row of ``values`` ((n, len(FIELDS)) doubles: t [s], then the signal
        table); every full chunk is compressed and written at once."""
        n = len(values)
        if n == 0:
            return
        values = np.ascontiguousarray(values, dtype="<f8")
        if values.shape[1] != self._fields:
            raise ValueError(f"McapWriter: rows of {values.shape[1]} values, the schema has {self._fields} fields")
        ns = (sig.time_ns(values[:, 0]) + self._start_ns).astype("<u8")
        done = 0
        while done < n:
            m = min(n - done, self._per_chunk - self._n_pending)
            self._fill(values[done:done + m], ns[done:done + m])
            done += m
            if self._n_pending == self._per_chunk:
                self._chunk(self._per_chunk)

    def _records(self) -> np.ndarray:
        """The chunk buffer, its constant bytes (opcode, length, channel, field tags) written once."""
        if self._buf is None:
            buf = np.empty((self._per_chunk, self._size), dtype=np.uint8)
            buf[:, 0] = int(Opcode.MESSAGE)
            buf[:, 1:9] = np.frombuffer(np.uint64(self._size - 9).tobytes(), np.uint8)
            buf[:, 9:11] = np.frombuffer(np.uint16(self.cid).tobytes(), np.uint8)
            buf[:, 31:] = _layout(self._fields)[0]
            self._buf = buf
        return self._buf

    def _fill(self, values: np.ndarray, ns: np.ndarray) -> None:
        """Message records of ``values`` (rows of doubles) at log times ``ns`` into the chunk buffer
        (the bytes encode() and the record header would give: sequence, log and publish time, payload)."""
        n, m = values.shape
        rec = self._records()[self._n_pending:self._n_pending + n]
        rec[:, 11:15] = (self.seq + np.arange(n)).astype("<u4").view(np.uint8).reshape(n, 4)
        t8 = ns.view(np.uint8).reshape(n, 8)
        rec[:, 15:23] = t8
        rec[:, 23:31] = t8
        raw = values.view(np.uint8).reshape(n, m, 8)
        # fields 1-15 have a one-byte tag, 16-2047 a two-byte one: two runs of fixed-stride payloads
        k = min(m, 15)
        p = rec[:, 31:]
        p[:, :9 * k].reshape(n, k, 9)[:, :, 1:] = raw[:, :k]
        if m > k:
            p[:, 9 * k:].reshape(n, m - k, 10)[:, :, 2:] = raw[:, k:]
        self.seq += n
        self._n_pending += n

    def _chunk(self, m: int) -> None:
        rows = self._buf[:m]
        times = rows[:, 15:23].copy().view("<u8").ravel()
        t0, t1 = int(times.min()), int(times.max())
        chunk = Chunk(compression="zstd", data=self._zstd.compress(rows), message_start_time=t0,
                      message_end_time=t1, uncompressed_crc=zlib.crc32(rows), uncompressed_size=rows.nbytes)
        self._n_pending = 0
        b = RecordBuilder()
        chunk.write(b)
        chunk_length = b.count
        # the chunk's message index: (log_time, offset in the chunk) per message, written as one block
        pairs = np.empty((m, 2), "<u8")
        pairs[:, 0] = times
        pairs[:, 1] = self._size * np.arange(m, dtype=np.uint64)
        b.start_record(Opcode.MESSAGE_INDEX)
        b.write2(self.cid)
        b.write4(pairs.nbytes)
        b.write(pairs.tobytes())
        b.finish_record()
        start = self._fh.tell()
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=start, chunk_length=chunk_length,
            message_index_offsets={self.cid: start + chunk_length}, message_index_length=b.count - chunk_length,
            compression="zstd", compressed_size=len(chunk.data), uncompressed_size=rows.nbytes))
        self._fh.write(b.end())
        self._t_first = t0 if self._t_first is None else min(self._t_first, t0)
        self._t_last = max(self._t_last, t1)
        self._n_messages += m

    def close(self) -> None:
        """Write the last chunk, the data end, the summary and the footer; close the file."""
        if self._n_pending:
            self._chunk(self._n_pending)
        b = RecordBuilder()
        DataEnd(data_section_crc=0).write(b)
        self._fh.write(b.end())
        summary_start = self._fh.tell()
        groups = []

        def group(opcode, records):
            begin = s.count
            for r in records:
                r.write(s)
            groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                        group_length=s.count - begin))

        s = RecordBuilder()
        group(Opcode.SCHEMA, [self.schema])
        group(Opcode.CHANNEL, [self.channel])
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._n_messages, schema_count=1, channel_count=1, attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_first or 0, message_end_time=self._t_last,
            channel_message_counts={self.cid: self._n_messages} if self._n_messages else {})])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offsets_start = summary_start + s.count
        for g in groups:
            g.write(s)
        summary = s.end()
        # the footer's CRC covers the summary and the footer up to the CRC field (specification)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start), zlib.crc32(summary))
        f = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc).write(f)
        self._fh.write(summary + f.end() + MAGIC)
        self._fh.close()


class McapReadError(ValueError):
    """An MCAP file that cannot be read as a whole; ``str()`` is one line naming the file and
    what it is (truncated, no samples, not MCAP)."""


def _message_rows(data: bytes, size: int) -> tuple[list, np.ndarray | None]:
    """A chunk's records: (leading non-message records as (opcode, bytes), message records as an
    (n, size) uint8 array) when every message has ``size`` bytes; (all records, None) otherwise."""
    buf = memoryview(data)
    k = 0
    lead = []
    while k < len(buf) and buf[k] != Opcode.MESSAGE:
        length = struct.unpack_from("<Q", buf, k + 1)[0]
        lead.append((buf[k], bytes(buf[k + 9:k + 9 + length])))
        k += 9 + length
    rest = np.frombuffer(data, np.uint8, offset=k)
    if size and len(rest) % size == 0:
        rows = rest.reshape(-1, size)
        if np.all(rows[:, 0] == Opcode.MESSAGE) and np.all(
                rows[:, 1:9].copy().view("<u8").ravel() == size - 9):
            return lead, rows
    while k < len(buf):   # records of any size: one by one
        length = struct.unpack_from("<Q", buf, k + 1)[0]
        lead.append((buf[k], bytes(buf[k + 9:k + 9 + length])))
        k += 9 + length
    return lead, None


def _decoder(schema: Schema):
    """(field names, message record size or 0, decode(rows) -> values) for a channel's schema:
    piezorun's fixed layout of doubles decoded with numpy, anything else with protobuf."""
    cls = message_class(schema.data)
    names = [f.name for f in cls.DESCRIPTOR.fields]
    doubles = all(f.type == f.TYPE_DOUBLE and f.number == k for k, f in enumerate(cls.DESCRIPTOR.fields, start=1))
    m = len(names)
    tmpl, _ = _layout(m)
    if not doubles:
        return names, 0, None, cls
    k = min(m, 15)   # fields 1-15: one tag byte and 8 payload bytes; from 16 on: two tag bytes
    tags1 = tmpl[:9 * k].reshape(k, 9)[:, :1]
    tags2 = tmpl[9 * k:].reshape(m - k, 10)[:, :2]

    def decode(rows: np.ndarray) -> np.ndarray:
        n = len(rows)
        p = rows[:, 31:]
        if p.shape[1] != len(tmpl):
            raise ValueError("not piezorun's fixed message layout")
        one, two = p[:, :9 * k].reshape(n, k, 9), p[:, 9 * k:].reshape(n, m - k, 10)
        if not (np.array_equal(one[:, :, :1], np.broadcast_to(tags1, (n, k, 1)))
                and np.array_equal(two[:, :, :2], np.broadcast_to(tags2, (n, m - k, 2)))):
            raise ValueError("not piezorun's fixed message layout")
        out = np.empty((n, m), "<f8")
        raw = out.view(np.uint8).reshape(n, m, 8)
        raw[:, :k] = one[:, :, 1:]
        raw[:, k:] = two[:, :, 2:]
        return out

    return names, len(tmpl) + 31, decode, cls


def _scan(path: str | Path, strict: bool) -> tuple[list[str], np.ndarray, bool, dict[str, dict[str, str]]]:
    """Every message of the file's first channel, in file order: (names, values, complete?, metadata).

    Chunks are decompressed and their CRCs checked here; messages of piezorun's layout are decoded
    as one numpy view per chunk (protobuf only for other layouts). ``strict``: a truncated or
    corrupt file raises McapReadError; otherwise what was read up to the damage is returned."""
    schemas: dict[int, Schema] = {}
    channel: Channel | None = None
    meta: dict[str, dict[str, str]] = {}
    blocks: list[np.ndarray] = []
    names: list[str] = []
    size, decode, cls = 0, None, None
    complete = False
    zd = zstandard.ZstdDecompressor()

    def messages(records_rows):
        nonlocal channel, names, size, decode, cls
        lead, rows = records_rows
        single = []
        for op, body in lead:
            if op == Opcode.SCHEMA:
                r = Schema.read(_stream(body))
                schemas[r.id] = r
            elif op == Opcode.CHANNEL and channel is None:
                channel = Channel.read(_stream(body))
            elif op == Opcode.MESSAGE and channel is not None:
                m = Message.read(_stream(body), len(body))
                if m.channel_id == channel.id:
                    single.append(m.data)
        if channel is not None and cls is None and channel.schema_id in schemas:
            names, size, decode, cls = _decoder(schemas[channel.schema_id])
        if single:
            blocks.append(np.array([[getattr(cls.FromString(d), n) for n in names] for d in single]))
        if rows is not None and len(rows):
            if decode is not None and int(rows[0, 9]) | int(rows[0, 10]) << 8 == channel.id:
                blocks.append(decode(rows))
            else:
                blocks.append(np.array([[getattr(cls.FromString(r[31:].tobytes()), n) for n in names]
                                        for r in rows]))

    with open(path, "rb") as fh:
        try:
            if fh.read(len(MAGIC)) != MAGIC:
                raise ValueError("no MCAP magic at the start")
            for rec in _records(fh):
                if isinstance(rec, Chunk):
                    if rec.compression == "zstd":
                        data = zd.decompress(rec.data, max_output_size=rec.uncompressed_size)
                    elif rec.compression == "":
                        data = rec.data
                    else:
                        raise ValueError(f"chunk compression {rec.compression!r} not supported")
                    if rec.uncompressed_crc and zlib.crc32(data) != rec.uncompressed_crc:
                        raise ValueError("chunk CRC check failed")
                    messages(_message_rows(data, size or _size_hint(schemas, channel)))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    if channel is None:
                        channel = rec
                        if channel.schema_id in schemas:
                            names, size, decode, cls = _decoder(schemas[channel.schema_id])
                elif isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message) and channel is not None and rec.channel_id == channel.id:
                    blocks.append(np.array([[getattr(cls.FromString(rec.data), n) for n in names]]))
                elif isinstance(rec, Footer):
                    complete = True
        except Exception as exc:  # noqa: BLE001 - truncation or damage surfaces as any decoding error
            if strict:
                got = sum(len(b) for b in blocks)
                raise McapReadError(
                    f"{path}: truncated or damaged MCAP recording ({exc}) after {got} complete messages; "
                    "`piezorun inspect` recovers them") from None
    if strict and not names:
        raise McapReadError(f"{path}: MCAP recording without a channel or messages")
    values = np.concatenate(blocks) if blocks else np.zeros((0, len(names)))
    return names, values, complete, meta


_READ = {Opcode.CHUNK: Chunk, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata,
         Opcode.FOOTER: Footer}


def _records(fh):
    """The data section's records of interest, read with mcap's record classes; message indexes
    and the summary are skipped unread (mcap's StreamReader parses every index entry in Python)."""
    while True:
        head = fh.read(9)
        if len(head) < 9:
            raise ValueError("file ends inside a record header" if head else "file ends without a footer")
        op, length = head[0], struct.unpack("<Q", head[1:])[0]
        if op == Opcode.DATA_END:
            fh.seek(length, 1)
            continue
        if op in _READ or op == Opcode.MESSAGE:
            body = fh.read(length)
            if len(body) < length:
                raise ValueError(f"file ends inside a record (opcode {op:#x}, {length} bytes announced)")
            rec = Message.read(_stream(body), length) if op == Opcode.MESSAGE else _READ[op].read(_stream(body))
            yield rec
            if op == Opcode.FOOTER:
                if fh.read(len(MAGIC)) != MAGIC:
                    raise ValueError("no MCAP magic after the footer")
                return
        else:
            here = fh.tell()
            if fh.seek(0, 2) < here + length:
                raise ValueError(f"file ends inside a record (opcode {op:#x}, {length} bytes announced)")
            fh.seek(here + length)


def _size_hint(schemas: dict[int, Schema], channel: Channel | None) -> int:
    if channel is None or channel.schema_id not in schemas:
        return 0
    return _decoder(schemas[channel.schema_id])[1]


def _stream(body: bytes):
    from io import BytesIO

    from mcap.data_stream import ReadDataStream

    return ReadDataStream(BytesIO(body))


def read(path: str | Path) -> tuple[list[str], np.ndarray, dict[str, dict[str, str]]]:
    """(field names, (n, fields) values, metadata) of a complete file, chunk CRCs validated;
    McapReadError (one line) if it is truncated or damaged."""
    names, values, _, meta = _scan(path, strict=True)
    return names, values, meta


def recover(path: str | Path) -> tuple[list[str], np.ndarray, bool, dict[str, dict[str, str]]]:
    """Every complete chunk's messages of a possibly truncated file: (names, values, complete?, metadata)."""
    return _scan(path, strict=False)
