"""MCAP recordings: the telemetry's rows as messages Foxglove and PlotJuggler decode natively.

The file (https://mcap.dev/spec) holds one channel per concern (``topics_for``):
joint state and reference, torques, the drives' own feedback, the controller's
internals, the tick's timing, the lifecycle; each message is one tick of that
channel's columns (the run time ``t`` first), with a ``ros2msg`` schema of
float64 fields and ``cdr`` encoding: 4 bytes of CDR header, then the fields
as little-endian float64, so that encoding a row is copying its bytes.  The
message's log time is the run's start (wall clock) plus ``t``.

Why not mcap's own Writer: it builds every message in Python, some 10 us each
under the interpreter lock the control loop needs (six channels at 400 Hz:
24 ms of it per second).  Here the messages of a tick are one record of a
preallocated buffer whose constant fields (opcode, length, channel, CDR
header) are filled once; a Numba kernel that runs without the lock fills in
each block's sequence numbers, times and values and the message indexes,
and the chunk's compression (zstd) and CRC release the lock too, so the lock
is held only for a few calls per block.  The records written once per
file (header, schemas, channels, metadata, attachments, the summary and
footer) are mcap's own classes.

Each file is complete on its own: it begins with the header, the schemas,
the channels, the run's metadata (``rtctl.run``) and its config as an
attachment, and ends, when closed, with the summary (the channels again,
statistics, the chunk, metadata and attachment indexes) and the footer.  A
file cut short (SIGKILL, a power cut) ends after its last whole chunk and its
message indexes: readers that scan it (``rtctl.runtime.recording``,
``mcap recover``) read every chunk written.
"""
from __future__ import annotations

import json
import re
import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from numba import njit

import rtctl
from rtctl.model.errors import ConfigError

MAGIC = b"\x89MCAP0\r\n"
CDR_LITTLE_ENDIAN = b"\x00\x01\x00\x00"
LIBRARY = f"rtctl {rtctl.__version__}"
RUN_METADATA = "rtctl.run"          # the metadata record describing the run (robot, period, columns, ...)
COMPRESSIONS = ("zstd", "none")
_FIELD_NAME = re.compile(r"[a-z][a-z0-9_]*")      # a ros2msg field name
_MESSAGE_HEAD = 2 + 4 + 8 + 8                      # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQI")             # opcode, length, start, end, uncompressed size, crc


@dataclass(frozen=True)
class Topic:
    """One channel: its topic, its schema's name, the row's columns it carries (``t`` first)."""

    name: str
    schema: str
    columns: tuple[int, ...]
    metadata: tuple[tuple[str, str], ...] = ()


def topics_for(columns: list[str], groups: list[tuple[str, str, list[str], dict[str, str]]]) -> list[Topic]:
    """The channels of a row ``columns``: ``groups`` of (topic, schema, column names, channel metadata),
    each carrying ``t`` first; a group with no column is left out.  Raises ValueError for a name
    not in ``columns`` or a column in no group (every column is recorded, once)."""
    index = {name: i for i, name in enumerate(columns)}
    topics, seen = [], {0}
    for topic, schema, names, meta in groups:
        if not names:
            continue
        missing = [n for n in names if n not in index]
        if missing:
            raise ValueError(f"topic {topic}: no column {missing[0]}")
        cols = tuple(index[n] for n in names)
        seen.update(cols)
        topics.append(Topic(topic, schema, (0,) + cols, tuple(sorted(meta.items()))))
    left = [columns[i] for i in range(len(columns)) if i not in seen]
    if left:
        raise ValueError(f"column {left[0]} is in no topic")
    return topics


def _schema_text(columns: list[str], topic: Topic) -> bytes:
    lines = []
    for i in topic.columns:
        if not _FIELD_NAME.fullmatch(columns[i]):
            raise ConfigError(f"telemetry column {columns[i]!r} is not a valid message field name")
        lines.append(f"float64 {columns[i]}")
    return ("\n".join(lines) + "\n").encode()


@njit(nogil=True, cache=True)
def _put(buf, at, scratch, n):
    """The first ``n`` bytes of ``scratch`` (one value's little-endian bytes) into buf[at:at + n]."""
    for b in range(n):
        buf[at + b] = scratch[b]


@njit(nogil=True, cache=True)
def fill_messages(buf, size, rows, offsets, cols, counts, start_ns, seq0, index):
    """Tick k's message of topic j lies at k * size + offsets[j] of ``buf`` (bytes): write its sequence,
    log and publish time (start_ns + t) and its columns cols[j, :counts[j]] of row k, and its entry
    (log time, offset) into index[j, k].  Returns the first and last log time."""
    value = np.zeros(1)
    value_bytes = value.view(np.uint8)
    word = np.zeros(1, dtype=np.int64)
    word_bytes = word.view(np.uint8)
    first = last = 0
    for k in range(rows.shape[0]):
        log = start_ns + np.int64(np.rint(rows[k, 0] * 1e9))
        if k == 0 or log < first:
            first = log
        if k == 0 or log > last:
            last = log
        for j in range(offsets.shape[0]):
            at = k * size + offsets[j]
            word[0] = (seq0 + k) & 0xFFFFFFFF
            _put(buf, at + 11, word_bytes, 4)
            word[0] = log
            _put(buf, at + 15, word_bytes, 8)
            _put(buf, at + 23, word_bytes, 8)
            data = at + 35
            for c in range(counts[j]):
                value[0] = rows[k, cols[j, c]]
                _put(buf, data + 8 * c, value_bytes, 8)
            index[j, k, 0] = log
            index[j, k, 1] = at
    return first, last


def frame_dtype(topics: list[Topic]) -> np.dtype:
    """One tick's messages, one record per topic, packed as they lie in the chunk."""
    fields = []
    for j, topic in enumerate(topics):
        fields += [(f"op{j}", "u1"), (f"len{j}", "<u8"), (f"ch{j}", "<u2"), (f"seq{j}", "<u4"),
                   (f"log{j}", "<u8"), (f"pub{j}", "<u8"), (f"cdr{j}", "u1", (4,)),
                   (f"data{j}", "<f8", (len(topic.columns),))]
    return np.dtype(fields)     # no align: packed, as MCAP records are


class McapEncoder:
    """The bytes of MCAP files, block by block (the interface of rtctl.runtime.telemetry's encoders).

    ``columns``: the row's names; ``topics``: from :func:`topics_for`; ``run``: the run's metadata
    (strings; the columns are added, as JSON); ``attachments``: (name, media type, bytes) put in every
    file (the run's config); ``chunk_rows``: the most rows of a block; ``start_ns``: the wall-clock time of run time 0.
    """

    suffix = ".mcap"

    def __init__(self, columns, topics: list[Topic], *, run: dict[str, str], attachments=(),
                 chunk_rows: int = 400, compression: str = "zstd", start_ns: int | None = None):
        if compression not in COMPRESSIONS:
            raise ConfigError(f"telemetry.compression: {compression!r} is not one of {', '.join(COMPRESSIONS)}")
        self.columns, self.topics = list(columns), topics
        self.run = {**run, "columns": json.dumps(self.columns)}     # the row's order, for a reader's table
        self.attachments = list(attachments)
        self.compression = "" if compression == "none" else compression
        self.start_ns = time.time_ns() if start_ns is None else start_ns
        self._schemas = [Schema(id=j + 1, name=t.schema, encoding="ros2msg", data=_schema_text(self.columns, t))
                         for j, t in enumerate(topics)]
        self._channels = [Channel(id=j + 1, schema_id=j + 1, topic=t.name, message_encoding="cdr",
                                  metadata=dict(t.metadata)) for j, t in enumerate(topics)]
        frame = np.zeros(chunk_rows, frame_dtype(topics))
        for j, topic in enumerate(topics):
            frame[f"op{j}"] = Opcode.MESSAGE
            frame[f"len{j}"] = _MESSAGE_HEAD + 4 + 8 * len(topic.columns)
            frame[f"ch{j}"] = j + 1
            frame[f"cdr{j}"] = np.frombuffer(CDR_LITTLE_ENDIAN, np.uint8)
        self._size = frame.dtype.itemsize
        self._buf = frame.view(np.uint8)            # the chunk's records, rewritten in place each block
        self._offsets = np.array([frame.dtype.fields[f"op{j}"][1] for j in range(len(topics))], dtype=np.int64)
        self._counts = np.array([len(t.columns) for t in topics], dtype=np.int64)
        self._cols = np.zeros((len(topics), max(self._counts, default=0)), dtype=np.int64)
        for j, topic in enumerate(topics):
            self._cols[j, :len(topic.columns)] = topic.columns
        self._index = np.zeros((len(topics), chunk_rows, 2), dtype=np.int64)
        # compiled now, before the first tick: Numba compiles holding the lock
        fill_messages(self._buf, self._size, np.zeros((0, len(self.columns))), self._offsets, self._cols, self._counts,
              self.start_ns, 0, self._index)
        self._zstd = zstandard.ZstdCompressor(level=3)
        self.sequence = 0               # messages per channel written so far, over all files
        self._begin_state()

    def _begin_state(self) -> None:
        self._pos = 0
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._messages = 0
        self._chunks = 0
        self._first = self._last = None

    # --- the encoder interface ------------------------------------------------

    def begin(self) -> bytes:
        """A new file's first bytes: magic, header, schemas, channels, the run's metadata, the attachments."""
        self._begin_state()
        out = RecordBuilder()
        out.write(MAGIC)
        Header(profile="", library=LIBRARY).write(out)
        for record in self._schemas + self._channels:
            record.write(out)
        self._metadata(out, RUN_METADATA, self.run)
        for name, media_type, data in self.attachments:
            offset = out.count
            Attachment(create_time=self.start_ns, log_time=self.start_ns, name=name, media_type=media_type,
                       data=data).write(out)
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=out.count - offset, log_time=self.start_ns, create_time=self.start_ns,
                data_size=len(data), name=name, media_type=media_type))
        data = out.end()
        self._pos = len(data)
        return data

    def rows(self, rows: np.ndarray) -> bytes:
        """One chunk holding every channel's message of each row, then its message indexes."""
        n = rows.shape[0]
        start, end = fill_messages(self._buf, self._size, rows, self._offsets, self._cols, self._counts, self.start_ns,
                           self.sequence, self._index)
        records = memoryview(self._buf[:n * self._size])
        compressed = self._zstd.compress(records) if self.compression else records    # the lock is released
        crc = zlib.crc32(records)                                                       # here too
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(self.compression) + 8 + len(compressed),
                                start, end, len(records), crc)
        chunk = b"".join((head, struct.pack("<I", len(self.compression)), self.compression.encode(),
                          struct.pack("<Q", len(compressed)), compressed))
        indexes, offsets = self._message_indexes(n, self._pos + len(chunk))
        self._chunk_indexes.append(self._chunk_index(start, end, len(chunk), offsets, len(indexes),
                                                     len(compressed), len(records)))
        self._pos += len(chunk) + len(indexes)
        self.sequence += n
        self._messages += n * len(self.topics)
        self._chunks += 1
        self._first = start if self._first is None else min(self._first, start)
        self._last = end if self._last is None else max(self._last, end)
        return chunk + indexes

    def end(self, metadata: dict[str, dict[str, str]] | None = None) -> bytes:
        """The last bytes: ``metadata`` records, data end, the summary, the footer, magic."""
        out = RecordBuilder()
        for name, values in (metadata or {}).items():
            self._metadata(out, name, values, base=self._pos)
        DataEnd(data_section_crc=0).write(out)
        data = out.end()
        summary_start = self._pos + len(data)
        summary, offsets_start = self._summary(summary_start)
        footer = RecordBuilder()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start), crc)
        Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc).write(footer)
        return data + summary + footer.end() + MAGIC

    # --- pieces -----------------------------------------------------------------

    def _metadata(self, out: RecordBuilder, name: str, values: dict[str, str], base: int = 0) -> None:
        offset = out.count
        Metadata(name=name, metadata={str(k): str(v) for k, v in values.items()}).write(out)
        self._metadata_indexes.append(MetadataIndex(offset=base + offset, length=out.count - offset, name=name))

    def _message_indexes(self, n: int, at: int) -> tuple[bytes, dict[int, int]]:
        """Each channel's MessageIndex record (log time, offset of the message in the chunk's records),
        from the entries fill_messages wrote."""
        parts, offsets, pos = [], {}, at
        for j in range(len(self.topics)):
            entries = self._index[j, :n].tobytes()
            record = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), j + 1, len(entries)) + entries
            offsets[j + 1] = pos
            pos += len(record)
            parts.append(record)
        return b"".join(parts), offsets

    def _chunk_index(self, start, end, length, offsets, index_length, compressed, uncompressed) -> bytes:
        out = RecordBuilder()
        ChunkIndex(message_start_time=start, message_end_time=end, chunk_start_offset=self._pos,
                   chunk_length=length, message_index_offsets=offsets, message_index_length=index_length,
                   compression=self.compression, compressed_size=compressed,
                   uncompressed_size=uncompressed).write(out)
        return out.end()

    def _summary(self, start: int) -> tuple[bytes, int]:
        """The summary section at file offset ``start``, and where its SummaryOffset records begin."""
        out = RecordBuilder()
        groups = []

        def group(opcode, records):
            begin = out.count
            for record in records:
                if isinstance(record, bytes):
                    out.write(record)
                else:
                    record.write(out)
            if out.count > begin:
                groups.append(SummaryOffset(group_opcode=opcode, group_start=start + begin,
                                            group_length=out.count - begin))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        per_channel = self._messages // len(self.topics) if self.topics else 0
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._messages, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes), metadata_count=len(self._metadata_indexes),
            chunk_count=self._chunks, message_start_time=self._first or 0, message_end_time=self._last or 0,
            channel_message_counts={c.id: per_channel for c in self._channels})])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offsets_start = start + out.count
        for offset in groups:
            offset.write(out)
        return out.end(), offsets_start
