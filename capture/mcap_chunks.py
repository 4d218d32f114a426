"""The MCAP file layout of the session writer: chunks, message indexes and the summary.

:class:`ChunkedMcapFile` writes what ``mcap.writer.Writer`` writes, record for record (header,
metadata and attachments with their indexes, chunks each followed by its message indexes,
data end, summary with schemas, channels, statistics, chunk/attachment/metadata indexes and
summary offsets, footer), using the ``mcap`` package's own record classes.  Two things
differ, and they are why this module exists:

- building, compressing and writing are separate steps.  ``add_message`` only gathers the
  message into the open chunk (a list of byte strings and buffer views, no copy into a
  buffer: a payload's pieces are copied once, by the join that ``prepare`` compresses);
  ``take_chunk`` hands the finished chunk over, ``prepare`` compresses it (and takes its
  CRC) and ``write_item`` writes it.  ``prepare`` may run in several threads at once, on
  different chunks (ZSTD, LZ4 and CRC-32 release the GIL; each thread has its own
  compressor), so colour encoding and the compression of successive chunks of a camera
  stream run on all cores.  Items must be written in the order they were taken, by one
  thread at a time.
- the ZSTD level is a parameter of the file (``mcap.writer.Writer`` always compresses at
  ZSTD's default level 3 through the module-level ``zstandard.compress``).

Schema and channel records go into the chunk that receives the channel's first message, so
a reader of a file that was never finished (``NonSeekingReader``, ``capture.mcap_scan``)
finds each channel before its messages.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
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
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

__all__ = ["COMPRESSIONS", "ChunkedMcapFile", "OpenChunk", "PreparedChunk", "RawRecords"]

#: Chunk compressions this writer supports (MCAP's names; "none" is stored as "").
COMPRESSIONS = ("zstd", "lz4", "none")

# Message record: opcode u8, record length u64, channel id u16, sequence u32, log time u64,
# publish time u64, then the payload (the record length counts the 22 field bytes + payload)
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 22
# Chunk record up to its data: opcode, record length, start, end, uncompressed size,
# uncompressed CRC, compression name (length-prefixed), data length
_CHUNK_TIMES = struct.Struct("<BQQQQI")


@dataclass
class OpenChunk:
    """Records gathered for one chunk; ``size`` is the uncompressed byte count."""

    parts: list = field(default_factory=list)
    size: int = 0
    n_messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    #: channel id -> [(log time, offset of the message inside the chunk)]
    index: dict = field(default_factory=dict)
    #: monotonic time (s) of the first message (the owner's at-risk bookkeeping)
    since: float | None = None


@dataclass
class PreparedChunk:
    """A taken chunk compressed by :meth:`ChunkedMcapFile.prepare`, ready to write."""

    chunk: OpenChunk
    uncompressed_size: int
    crc: int
    data: bytes


@dataclass
class RawRecords:
    """Records written outside chunks (metadata, attachment) with the index they add."""

    data: bytes
    kind: str  # "metadata" | "attachment"
    index: MetadataIndex | AttachmentIndex


def _record_bytes(record) -> bytes:
    b = RecordBuilder()
    record.write(b)
    return b.end()


class ChunkedMcapFile:
    """An MCAP file being written to ``out`` (an unbuffered or flushed binary file).

    Parameters
    ----------
    out
        Binary file object, written only by :meth:`start`, :meth:`write_item` and :meth:`finish`.
    compression
        ``"zstd"``, ``"lz4"`` or ``"none"``.
    zstd_level
        ZSTD level of the chunks (any level decodes the same way).
    chunk_size
        A chunk is full once its uncompressed size exceeds this many bytes.
    """

    def __init__(
        self, out: BinaryIO, compression: str = "zstd", zstd_level: int = 3, chunk_size: int = 2**20
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        self._out = out
        self.compression = compression
        self.zstd_level = int(zstd_level)
        self.chunk_size = int(chunk_size)
        self._local = threading.local()  # one ZSTD compressor per thread (they are not shared)
        if compression == "lz4":
            import lz4.frame

            self._lz4 = lz4.frame.compress
        self.offset = 0  # bytes handed to ``out``
        self._chunk = OpenChunk()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.stats = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts=defaultdict(int),
            chunk_count=0,
            message_count=0,
            metadata_count=0,
            message_start_time=0,
            message_end_time=0,
            schema_count=0,
        )

    # ------------------------------------------------------------------ building
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._schemas[sid] = schema
        self.stats.schema_count += 1
        self._append(_record_bytes(schema))
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        cid = len(self._channels) + 1
        channel = Channel(
            id=cid,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata),
        )
        self._channels[cid] = channel
        self.stats.channel_count += 1
        self._append(_record_bytes(channel))
        return cid

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        publish_time: int,
        sequence: int,
        data: bytes | list | tuple,
    ) -> bool:
        """Gather one message into the open chunk; True when the chunk is now full.

        ``data`` is the payload, or a list of its pieces in order (bytes-like objects of
        one-byte items, e.g. ``memoryview(array).cast("B")``): the pieces are kept as they
        are and copied only once, into the chunk that :meth:`prepare` compresses, so the
        caller must not change them until the chunk is written.
        """
        st = self.stats
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        ch = self._chunk
        if ch.n_messages == 0 or log_time < ch.start_ns:
            ch.start_ns = log_time
        if log_time > ch.end_ns:
            ch.end_ns = log_time
        ch.index.setdefault(channel_id, []).append((log_time, ch.size))
        ch.n_messages += 1
        pieces = data if isinstance(data, (list, tuple)) else (data,)
        n = 0
        for b in pieces:
            n += len(b)
        parts = ch.parts
        parts.append(
            _MESSAGE_HEADER.pack(
                Opcode.MESSAGE,
                _MESSAGE_FIELDS + n,
                channel_id,
                sequence,
                log_time,
                publish_time,
            )
        )
        parts.extend(pieces)
        ch.size += _MESSAGE_HEADER.size + n
        return ch.size > self.chunk_size

    def _append(self, b: bytes) -> None:
        self._chunk.parts.append(b)
        self._chunk.size += len(b)

    @property
    def open_chunk(self) -> OpenChunk:
        return self._chunk

    def take_chunk(self) -> OpenChunk | None:
        """Detach the open chunk for writing (None when it holds no message).

        Like ``mcap.writer.Writer``, a chunk without messages is not written: schema and
        channel records waiting in it stay for the next chunk.
        """
        ch = self._chunk
        if ch.n_messages == 0:
            return None
        self._chunk = OpenChunk()
        return ch

    def metadata(self, name: str, data: dict[str, str]) -> RawRecords:
        """A Metadata record (write it with :meth:`write_item`)."""
        self.stats.metadata_count += 1
        rec = _record_bytes(Metadata(name=name, metadata=data))
        return RawRecords(rec, "metadata", MetadataIndex(offset=0, length=len(rec), name=name))

    def attachment(
        self, create_time: int, log_time: int, name: str, media_type: str, data: bytes
    ) -> RawRecords:
        """An Attachment record (write it with :meth:`write_item`)."""
        self.stats.attachment_count += 1
        rec = _record_bytes(
            Attachment(
                create_time=create_time,
                log_time=log_time,
                name=name,
                media_type=media_type,
                data=data,
            )
        )
        index = AttachmentIndex(
            offset=0,
            length=len(rec),
            create_time=create_time,
            log_time=log_time,
            data_size=len(data),
            name=name,
            media_type=media_type,
        )
        return RawRecords(rec, "attachment", index)

    # ------------------------------------------------------------------ writing
    def _write(self, b) -> None:
        view = memoryview(b)
        while view.nbytes:  # a raw file may take fewer bytes than offered
            n = self._out.write(view)
            if n is None:  # non-blocking stream with nothing taken: retry
                continue
            view = view[n:]
            self.offset += n

    def start(self, profile: str, library: str) -> None:
        self._write(MCAP0_MAGIC)
        self._write(_record_bytes(Header(profile=profile, library=library)))

    def _compress(self, raw) -> bytes:
        if self.compression == "zstd":
            z = getattr(self._local, "zstd", None)
            if z is None:
                import zstandard

                z = self._local.zstd = zstandard.ZstdCompressor(level=self.zstd_level)
            return z.compress(raw)
        if self.compression == "lz4":
            return self._lz4(raw)
        return raw

    def prepare(self, chunk: OpenChunk) -> PreparedChunk:
        """Compress a taken chunk (any thread; chunks may be prepared in parallel)."""
        # one copy of the pieces into the chunk; NumPy copies without the GIL (bytes.join
        # holds it), so the caller's thread keeps running meanwhile
        raw = np.concatenate([np.frombuffer(b, np.uint8) for b in chunk.parts])
        chunk.parts = []  # the pieces (and the caller's buffers they hold) are no longer needed
        return PreparedChunk(chunk, raw.nbytes, zlib.crc32(raw), self._compress(raw))

    def write_item(self, item: OpenChunk | PreparedChunk | RawRecords) -> None:
        """Write one item taken from this file (compressing a chunk not yet prepared), in order."""
        if isinstance(item, RawRecords):
            item.index.offset = self.offset
            (
                self._metadata_indexes if item.kind == "metadata" else self._attachment_indexes
            ).append(item.index)
            self._write(item.data)
            return
        prepared = item if isinstance(item, PreparedChunk) else self.prepare(item)
        item, raw_size, crc, data = (
            prepared.chunk,
            prepared.uncompressed_size,
            prepared.crc,
            prepared.data,
        )
        name = "" if self.compression == "none" else self.compression
        name_b = name.encode()
        start = self.offset
        head = _CHUNK_TIMES.pack(
            Opcode.CHUNK,
            8 + 8 + 8 + 4 + 4 + len(name_b) + 8 + len(data),
            item.start_ns,
            item.end_ns,
            raw_size,
            crc,
        )
        self._write(head + struct.pack("<I", len(name_b)) + name_b + struct.pack("<Q", len(data)))
        self._write(data)
        chunk_len = self.offset - start
        index_start = self.offset
        builder = RecordBuilder()
        offsets = {}
        for cid, records in item.index.items():
            offsets[cid] = index_start + builder.count
            MessageIndex(channel_id=cid, records=records).write(builder)
        index_bytes = builder.end()
        self._write(index_bytes)
        self.stats.chunk_count += 1
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=item.start_ns,
                message_end_time=item.end_ns,
                chunk_start_offset=start,
                chunk_length=chunk_len,
                message_index_offsets=offsets,
                message_index_length=len(index_bytes),
                compression=name,
                compressed_size=len(data),
                uncompressed_size=raw_size,
            )
        )

    def finish(self) -> None:
        """Data end, summary (with offsets) and footer; the open chunk must have been written."""
        self._write(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self.offset
        b = RecordBuilder()
        groups = []

        def group(opcode, records):
            start = b.count
            for r in records:
                r.write(b)
            groups.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=b.count - start,
                )
            )

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [self.stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offsets_start = summary_start + b.count
        for g in groups:
            g.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offsets_start), crc
        )
        self._write(summary)
        self._write(
            _record_bytes(
                Footer(
                    summary_start=summary_start,
                    summary_offset_start=offsets_start,
                    summary_crc=crc,
                )
            )
        )
        self._write(MCAP0_MAGIC)
