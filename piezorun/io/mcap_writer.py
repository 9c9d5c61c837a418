"""MCAP recording of a scenario: one protobuf message per sample on one topic.

The schema (``piezorun.Sample``: ``t`` and one double per signal) is built in Python
as a FileDescriptorSet, so no protoc is needed. Messages are encoded with numpy,
every field present (valid proto3 wire format, fixed length, fast), written in
zstd-compressed chunks with log_time = publish_time = simulation time [ns].
The resolved config and the run metadata are MCAP metadata records.
"""

from __future__ import annotations

from pathlib import Path

import mcap.writer as _mcap_writer
import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.opcode import Opcode
from mcap.records import Channel, Message, MessageIndex, Metadata, Schema
from mcap.writer import CompressionType, Writer

from . import signals as sig


# zstd level of the chunks; on the ISS + HC table (89 MB of messages): -5 ratio 1.52 in 0.12 s,
# -1 1.65 in 0.25 s, the default 3 1.65 in 0.46 s
LEVEL = -5


class _FastZstd:
    """Stands in for the ``zstandard`` module in mcap's writer, which compresses every chunk with
    ``zstandard.compress(data)`` (level 3): the signal table's doubles compress about as well at
    zstd's fast level ``LEVEL``, several times faster. Readers see plain zstd."""

    @staticmethod
    def compress(data: bytes) -> bytes:
        return zstandard.compress(data, level=LEVEL)


_mcap_writer.zstandard = _FastZstd

TOPIC = "/piezorun/signals"
SCHEMA_NAME = "piezorun.Sample"
FIELDS = ("t",) + sig.NAMES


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


class _MessageIndex(MessageIndex):
    """A chunk's message index kept as numpy blocks of (log_time, offset) pairs and written in one
    piece (mcap's own writes two struct-packed integers per message)."""

    def write(self, stream) -> None:
        pairs = np.concatenate(self.records) if self.records else np.zeros((0, 2), "<u8")
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(pairs.nbytes)
        stream.write(pairs.tobytes())
        stream.finish_record()


class McapWriter:
    """Streams chunks of the signal table into an .mcap file."""

    def __init__(self, path: str | Path, *, metadata: dict[str, dict[str, str]]):
        self._fh = open(path, "wb")
        self._chunk_size = 1 << 20
        self.w = Writer(self._fh, compression=CompressionType.ZSTD, chunk_size=self._chunk_size)
        self.w.start(profile="", library="piezorun")
        schema = file_descriptor_set().SerializeToString()
        sid = self.w.register_schema(name=SCHEMA_NAME, encoding="protobuf", data=schema)
        self.cid = self.w.register_channel(topic=TOPIC, message_encoding="protobuf", schema_id=sid)
        for name, record in metadata.items():
            self.w.add_metadata(name, {k: str(v) for k, v in record.items()})
        self.seq = 0

    def write(self, t: np.ndarray, tab: np.ndarray) -> None:
        """Append one message per row; the records are built with numpy and handed to the writer's
        chunk builder in runs that fill a chunk, the same layout ``Writer.add_message`` makes one
        message at a time (the equivalence is tested byte for byte)."""
        if len(t) == 0:
            return
        ns = sig.time_ns(t).astype("<u8")
        values = np.c_[t, tab]
        L = len(_layout(values.shape[1])[0])
        n = len(t)
        body = 2 + 4 + 8 + 8 + L
        rec = np.empty((n, 9 + body), dtype=np.uint8)
        encode(values, out=rec[:, 31:])
        rec[:, 0] = int(Opcode.MESSAGE)
        rec[:, 1:9] = np.frombuffer(np.uint64(body).tobytes(), np.uint8)
        rec[:, 9:11] = np.frombuffer(np.uint16(self.cid).tobytes(), np.uint8)
        seq = (self.seq + np.arange(n)).astype("<u4")
        rec[:, 11:15] = seq.view(np.uint8).reshape(n, 4)
        rec[:, 15:23] = ns.view(np.uint8).reshape(n, 8)
        rec[:, 23:31] = ns.view(np.uint8).reshape(n, 8)
        self.seq += n
        w = self.w
        cb = w._Writer__chunk_builder
        st = w._Writer__statistics
        size = rec.shape[1]
        i = 0
        while i < n:
            room = self._chunk_size - cb.count
            m = min(n - i, max(room // size + 1, 1))
            times = ns[i:i + m]
            start = cb.count
            if cb.num_messages == 0:
                cb.message_start_time = int(times[0])
            else:
                cb.message_start_time = min(cb.message_start_time, int(times.min()))
            cb.message_end_time = max(cb.message_end_time, int(times.max()))
            idx = cb.message_indices.get(self.cid)
            if not idx:
                idx = cb.message_indices[self.cid] = _MessageIndex(channel_id=self.cid, records=[])
            idx.records.append(np.c_[times, start + size * np.arange(m, dtype=np.uint64)].astype("<u8"))
            cb.num_messages += m
            cb.record_writer.write(rec[i:i + m].data)   # contiguous rows, copied once by the builder
            if st.message_count == 0:
                st.message_start_time = int(times[0])
            else:
                st.message_start_time = min(st.message_start_time, int(times.min()))
            st.message_end_time = max(st.message_end_time, int(times.max()))
            st.channel_message_counts[self.cid] += m
            st.message_count += m
            w._Writer__maybe_finalize_chunk()
            i += m

    def close(self) -> None:
        self.w.finish()
        self._fh.close()


def read(path: str | Path) -> tuple[list[str], np.ndarray, dict[str, dict[str, str]]]:
    """(field names, (n, fields) values, metadata) of a complete file, CRCs validated."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        cls = None
        names: list[str] = []
        rows = []
        for schema, _, msg in reader.iter_messages(topics=[TOPIC]):
            if cls is None:
                cls = message_class(schema.data)
                names = [f.name for f in cls.DESCRIPTOR.fields]
            m = cls.FromString(msg.data)
            rows.append([getattr(m, n) for n in names])
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return names, np.array(rows), meta


def recover(path: str | Path) -> tuple[list[str], np.ndarray, bool, dict[str, dict[str, str]]]:
    """Every complete message of a possibly truncated file: (names, values, complete?, metadata)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    rows = []
    names: list[str] = []
    cls = None
    complete = False
    meta: dict[str, dict[str, str]] = {}
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    if cls is None:
                        cls = message_class(schemas[channels[rec.channel_id].schema_id].data)
                        names = [f.name for f in cls.DESCRIPTOR.fields]
                    m = cls.FromString(rec.data)
                    rows.append([getattr(m, n) for n in names])
            complete = True
        except Exception:  # noqa: BLE001 - truncation surfaces as any decoding error
            complete = False
    return names, np.array(rows), complete, meta
