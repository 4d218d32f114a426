"""Crash-safe MCAP writer for one capture device (one file per device daemon).

Flush policy
------------
Messages go into an MCAP chunk (ZSTD level 1 by default).  A chunk is finished when it
exceeds ``chunk_size`` bytes or when its oldest message has waited ``flush_interval_s``
(checked at every write and by the background thread while the device is idle).  A finished
chunk is compressed by one of ``compress_threads`` threads (successive chunks in parallel)
and written to the OS, in order, by the background thread; so the colour encoding in the
caller's thread and the compression of the depth-heavy chunks run on all cores (OpenCV's
JPEG encoder, ZSTD and CRC-32 release the GIL).  At most ``max_pending_chunks`` finished
chunks wait for the background thread; a faster producer blocks, so memory stays flat (at
most ``max_pending_chunks + 2`` chunks in flight).

Data that has reached the OS survives a ``kill -9`` of the process, so the data at risk at
any moment is bounded by ``flush_interval_s`` plus one background period
(``flush_interval_s / 4``) plus the compression of the chunks ahead of it: about 0.26 s with
the defaults, under the 0.5 s budget.  The measured worst case is kept in
:attr:`McapDeviceWriter.stats` (``max_at_risk_s``: age of a chunk's first message when the
chunk reached the OS).  ``fsync_interval_s`` and ``fsync_bytes`` additionally bound what a
power cut can lose: the file is fsynced once that much time has passed or that many bytes
were written since the last fsync.  With the background thread, the fsync runs in a thread
of its own while the writing goes on (it waits for the disk, not the CPU), so a slow disk
does not stall the chunks behind it, and closing fsyncs only the last ``fsync_bytes``.

Schema and channel records are written inside the chunk that holds a channel's first
message, so a ``NonSeekingReader`` (``log_time_order=False``) reading a file that was never
finished recovers every flushed chunk; see :func:`capture.mcap_scan.iter_records`.  The file
layout (:mod:`capture.mcap_chunks`) is the one ``mcap.writer.Writer`` writes.
"""

from __future__ import annotations

import errno
import json
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_protobuf.schema import build_file_descriptor_set

from capture.diskio import GuardedFile
from capture.mcap_chunks import (
    COMPRESSIONS,
    ChunkedMcapFile,
    OpenChunk,
    PreparedChunk,
    RawRecords,
)
from dbtools.errors import UserError
from dbtools.provenance import versions

#: A permissive JSON schema used for JSON channels when the caller gives none.
_ANY_OBJECT_SCHEMA = json.dumps({"type": "object"}).encode()

#: ZSTD level of the chunks.  Level 1 compresses 16-bit depth about twice as fast as MCAP's
#: default level 3 for a slightly larger file (bench/bench_depth_codecs.py measures both on
#: real depth); any level decodes the same way.
DEFAULT_ZSTD_LEVEL = 1


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


#: (message type, field name) -> (field number, the field's key as a varint)
_PAYLOAD_FIELDS: dict[tuple[type, str], tuple[int, bytes]] = {}


def _read_varint(wire: bytes, pos: int) -> tuple[int, int]:
    """The varint at ``wire[pos]`` and the offset just after it."""
    value, shift = 0, 0
    while True:
        b = wire[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return value, pos


def _fields_before(wire: bytes, number: int) -> int:
    """Byte offset in a serialised message where its first field numbered above ``number`` starts.

    Protobuf serialisers write known fields in field-number order, so the bytes field
    ``number`` belongs at this offset.
    """
    pos, n = 0, len(wire)
    while pos < n:
        start = pos
        key, pos = _read_varint(wire, pos)
        if key >> 3 > number:
            return start
        kind = key & 7
        if kind == 0:  # varint
            _, pos = _read_varint(wire, pos)
        elif kind == 1:  # 64-bit
            pos += 8
        elif kind == 5:  # 32-bit
            pos += 4
        elif kind == 2:  # length-delimited
            size, pos = _read_varint(wire, pos)
            pos += size
        else:
            raise ValueError(f"unexpected protobuf wire type {kind} in a serialised message")
    return n


def _with_payload(message: Any, field_name: str, payload: Any) -> list:
    """The pieces of ``message`` serialised with the bytes field ``field_name`` = ``payload``."""
    cls = type(message)
    spec = _PAYLOAD_FIELDS.get((cls, field_name))
    if spec is None:
        fd = cls.DESCRIPTOR.fields_by_name.get(field_name)
        if fd is None or fd.type != fd.TYPE_BYTES or fd.is_repeated:
            raise TypeError(f"{cls.DESCRIPTOR.full_name} has no single bytes field {field_name!r}")
        spec = _PAYLOAD_FIELDS[(cls, field_name)] = (fd.number, _varint(fd.number << 3 | 2))
    if getattr(message, field_name):
        raise ValueError(f"{field_name!r} of the message must be empty when a payload is given")
    view = payload if isinstance(payload, bytes) else memoryview(payload).cast("B")
    wire = message.SerializeToString()
    if not len(view):  # proto3 leaves an empty bytes field out
        return [wire]
    cut = _fields_before(wire, spec[0])
    return [wire[:cut], spec[1], _varint(len(view)), view, wire[cut:]]


class McapDeviceWriter:
    """Write one device's stream(s) to an MCAP file with at most ``flush_interval_s`` at risk.

    Parameters
    ----------
    path
        The file to create; it must not exist (the writer never overwrites).
    device_name
        Name of the device (``"camera"``, ``"glove"``, ...), stored in the ``device`` metadata.
    metadata
        ``{record name: {key: value}}`` of strings, written as MCAP Metadata records at the start.
    flush_interval_s
        Maximum age (s) of a buffered message before its chunk is written to the OS.
    chunk_size
        Maximum uncompressed chunk size (bytes) before a chunk is finished early.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    fsync_interval_s
        ``os.fsync`` at most this often (None: never fsync during recording, only at close).
    fsync_bytes
        Also fsync once this many bytes were written since the last fsync (None: by time only).
    background_flush
        Compress and write finished chunks in a background thread, which also flushes a
        chunk that waits too long while the device is idle.  False: everything happens in
        the caller's thread (single-threaded measurements, short-lived files).
    zstd_level
        ZSTD level of the chunks of this file.
    max_pending_chunks
        Finished chunks that may wait for the background thread before a write blocks.
    compress_threads
        Threads that compress finished chunks in parallel (0: the background thread
        compresses each chunk itself).  Default: 2, or 1 on a one-core machine.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        device_name: str,
        metadata: dict[str, dict[str, str]] | None = None,
        *,
        flush_interval_s: float = 0.2,
        chunk_size: int = 2 * 1024 * 1024,
        compression: str = "zstd",
        fsync_interval_s: float | None = 5.0,
        fsync_bytes: int | None = 16 * 1024 * 1024,
        background_flush: bool = True,
        zstd_level: int = DEFAULT_ZSTD_LEVEL,
        max_pending_chunks: int = 2,
        compress_threads: int | None = None,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise UserError(f"unknown MCAP compression {compression!r} (use zstd, lz4 or none)")
        if flush_interval_s <= 0:
            raise UserError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self.device_name = device_name
        self.flush_interval_s = float(flush_interval_s)
        self.fsync_interval_s = fsync_interval_s
        try:
            self._file = GuardedFile(open(self.path, "xb", buffering=0))
        except FileExistsError:
            raise UserError(
                f"{self.path}: already exists; the MCAP writer never overwrites"
            ) from None
        self._lock = threading.RLock()  # the open chunk and the registries
        self._mcap = ChunkedMcapFile(self._file, compression, zstd_level, chunk_size)
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._schemas: dict[tuple[str, str], int] = {}  # (encoding, name) -> schema id
        self._sequence: dict[str, int] = {}
        self.fsync_bytes = None if fsync_bytes is None else int(fsync_bytes)
        self._last_fsync = time.monotonic()
        self._fsynced_at = 0  # bytes written when the last fsync was asked for
        self._fsync_due = threading.Event()
        self._fsync_thread: threading.Thread | None = None
        self._closed = False
        self._error: OSError | None = None
        self.stats: dict[str, Any] = {
            "messages": 0,
            "bytes_in": 0,
            "flushes": 0,
            "max_at_risk_s": 0.0,
            "per_topic": {},
        }
        prov = versions("mcap")
        self._mcap.start(profile="", library=f"handdb/{prov['handdb']} mcap-python")
        base = {
            "device_name": device_name,
            "handdb_version": prov["handdb"],
            **{f"version_{k}": v for k, v in prov.items()},
            "created_unix_ns": str(time.time_ns()),
            "created_monotonic_ns": str(time.monotonic_ns()),
            "flush_interval_s": str(self.flush_interval_s),
            "chunk_size": str(chunk_size),
            "compression": compression,
            "zstd_level": str(zstd_level),
        }
        self._mcap.write_item(self._mcap.metadata("device", base))
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._pool = None
        self._stop = threading.Event()
        if compress_threads is None:
            compress_threads = min(2, len(os.sched_getaffinity(0)))
        if background_flush and compress_threads > 0:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(
                int(compress_threads), thread_name_prefix=f"mcap-compress-{device_name}"
            )
        if background_flush:
            self._queue = queue.Queue(maxsize=max(1, int(max_pending_chunks)))
            self._thread = threading.Thread(
                target=self._background, name=f"mcap-writer-{device_name}", daemon=True
            )
            self._thread.start()
            if fsync_interval_s is not None or self.fsync_bytes is not None:
                self._fsync_thread = threading.Thread(
                    target=self._fsyncer, name=f"mcap-fsync-{device_name}", daemon=True
                )
                self._fsync_thread.start()
        for name, record in (metadata or {}).items():
            self.add_metadata(name, record)
        self.flush()

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "McapDeviceWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ public API
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the OS so far (the file size once flushed)."""
        return self._mcap.offset

    def add_metadata(self, name: str, record: dict[str, str]) -> None:
        """Write one MCAP Metadata record; values are converted with ``str``."""
        if not isinstance(record, dict):
            raise TypeError(
                f"metadata {name!r} must be a dict of strings, got {type(record).__name__}"
            )
        with self._lock:
            self._check_open()
            self._submit(self._mcap.metadata(name, {str(k): str(v) for k, v in record.items()}))

    def write_proto(
        self,
        topic: str,
        message: Any,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int | None = None,
        *,
        payload: Any = None,
        payload_field: str = "data",
    ) -> None:
        """Write a protobuf message; its schema (full FileDescriptorSet) is registered on first use.

        ``sequence`` defaults to a per-topic counter starting at 1.

        ``payload`` (any C-contiguous buffer: bytes, a NumPy array, a memoryview) is the value
        of the bytes field ``payload_field``, which ``message`` must leave empty.  The message
        is then written without copying the payload: the record holds the bytes
        ``SerializeToString`` gives for the message with that field set, but the big buffer
        is copied only once, into its chunk.  The writer keeps a reference to ``payload``
        until the chunk is compressed, so the caller must not change it afterwards (pass a
        fresh buffer per message, as ``cv2.imencode`` gives).
        """
        name = type(message).DESCRIPTOR.full_name
        if payload is None:
            data = message.SerializeToString()
        else:
            data = _with_payload(message, payload_field, payload)
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                self._check_open()
                key = (SchemaEncoding.Protobuf, name)
                if key not in self._schemas:
                    fds = build_file_descriptor_set(type(message)).SerializeToString()
                    self._schemas[key] = self._mcap.register_schema(
                        name, SchemaEncoding.Protobuf, fds
                    )
                channel = self._register(topic, MessageEncoding.Protobuf, self._schemas[key], name)
            elif channel[1] != name:
                raise TypeError(f"topic {topic!r} carries {channel[1]}, cannot write a {name}")
            self._add(topic, channel[0], data, log_time_ns, publish_time_ns, sequence)

    def write_json(
        self,
        topic: str,
        obj: Any,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int | None = None,
        schema_name: str | None = None,
    ) -> None:
        """Write a JSON-serialisable object on a JSON channel (permissive ``jsonschema``)."""
        data = json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()
        name = schema_name or "handdb" + topic.replace("/", ".")
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                self._check_open()
                key = (SchemaEncoding.JSONSchema, name)
                if key not in self._schemas:
                    self._schemas[key] = self._mcap.register_schema(
                        name, SchemaEncoding.JSONSchema, _ANY_OBJECT_SCHEMA
                    )
                channel = self._register(topic, MessageEncoding.JSON, self._schemas[key], name)
            self._add(topic, channel[0], data, log_time_ns, publish_time_ns, sequence)

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Store a file (calibration, config, ...) as an MCAP attachment; written to the OS at once."""
        now = time.monotonic_ns()
        with self._lock:
            self._check_open()
            self._submit(self._mcap.attachment(time.time_ns(), now, name, media_type, bytes(data)))
        self.flush()

    def flush(self) -> None:
        """Finish the current chunk and hand everything to the OS now (returns once written)."""
        with self._lock:
            if self._closed:
                return
            self._check_open()
            self._finish_chunk()
        if self._queue is not None:
            self._queue.join()
        self._check_open()

    def close(self) -> None:
        """Finish the file (summary, indexes, footer), fsync and close it. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            if self._error is None:
                try:
                    self._finish_chunk()
                except OSError:
                    pass  # kept in self._error; the file is closed below without a summary
        if self._thread is not None:
            self._queue.join()
            self._stop.set()
            self._queue.put((None, None))  # wakes the thread now, not at its next period
            self._thread.join(timeout=5.0)
        if self._fsync_thread is not None:
            self._fsync_due.set()  # wakes it to see the stop flag (an fsync under way ends first)
            self._fsync_thread.join()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self._error is None:
                    self._mcap.finish()
                    os.fsync(self._file.fileno())
            finally:
                try:
                    self._file.close()
                except OSError:
                    pass

    # ------------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        e = self._error
        if e is not None:
            raise OSError(e.errno, f"{self.path}: an earlier write failed: {e.strerror or e}")

    def _register(
        self, topic: str, encoding: str, schema_id: int, schema_name: str
    ) -> tuple[int, str]:
        cid = self._mcap.register_channel(topic, encoding, schema_id, {"device": self.device_name})
        self._channels[topic] = (cid, schema_name)
        self.stats["per_topic"][topic] = 0
        return self._channels[topic]

    def _add(
        self, topic: str, cid: int, data: bytes | list, log_ns: int, pub_ns: int, seq: int | None
    ) -> None:
        self._check_open()
        if seq is None:
            seq = self._sequence.get(topic, 0) + 1
        self._sequence[topic] = seq
        now = time.monotonic()
        chunk = self._mcap.open_chunk
        if chunk.since is None:
            chunk.since = now
        full = self._mcap.add_message(cid, int(log_ns), int(pub_ns), int(seq) & 0xFFFFFFFF, data)
        stats = self.stats
        stats["messages"] += 1
        stats["bytes_in"] += len(data) if isinstance(data, bytes) else sum(map(len, data))
        stats["per_topic"][topic] += 1
        if full or now - chunk.since >= self.flush_interval_s:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Hand the open chunk (if it holds messages) to the writing thread (or write it here)."""
        chunk = self._mcap.take_chunk()
        if chunk is not None:
            self._submit(chunk)

    def _submit(self, item: OpenChunk | RawRecords) -> None:
        if self._queue is None:
            self._write(item)
            return
        # the lock is held (the order of items is the file's order); a full queue blocks the
        # producer until the background thread has written one item.  A chunk starts
        # compressing now, beside the chunks ahead of it; the background thread writes it
        # when its turn comes.
        job = None
        if self._pool is not None and isinstance(item, OpenChunk):
            job = self._pool.submit(self._mcap.prepare, item)
        self._queue.put((item, job))

    def _write(self, item: OpenChunk | PreparedChunk | RawRecords) -> None:
        """Write one item to the OS (the background thread, or the caller's without one)."""
        try:
            self._mcap.write_item(item)
            now = time.monotonic()
            chunk = item.chunk if isinstance(item, PreparedChunk) else item
            if isinstance(chunk, OpenChunk):
                self.stats["flushes"] += 1
                if chunk.since is not None:
                    self.stats["max_at_risk_s"] = max(
                        self.stats["max_at_risk_s"], now - chunk.since
                    )
            if (
                self.fsync_interval_s is not None
                and now - self._last_fsync >= self.fsync_interval_s
            ) or (
                self.fsync_bytes is not None
                and self._mcap.offset - self._fsynced_at >= self.fsync_bytes
            ):
                self._last_fsync, self._fsynced_at = now, self._mcap.offset
                if self._fsync_thread is not None:
                    self._fsync_due.set()
                else:
                    os.fsync(self._file.fileno())
        except OSError as e:
            self._error = e
            if self._queue is None:
                raise

    def _fsyncer(self) -> None:
        """fsync the file when the writing thread asks, beside the writing (one at a time)."""
        while True:
            self._fsync_due.wait()
            self._fsync_due.clear()
            if self._stop.is_set():
                return
            try:
                os.fsync(self._file.fileno())
            except OSError as e:  # kept, and raised to the owner at its next call
                if self._error is None:
                    self._error = e

    def _background(self) -> None:
        """Write queued items in order; finish a chunk whose first message waited too long."""
        q = self._queue
        period = self.flush_interval_s / 4
        while True:
            try:
                item, job = q.get(timeout=period)
                if item is None:  # closing
                    q.task_done()
                    return
            except queue.Empty:
                if self._stop.is_set():
                    return
                # never wait for the lock here: its holder may be waiting for this thread (a
                # full queue); a busy holder is writing and checks the chunk's age itself
                if self._lock.acquire(blocking=False):
                    try:
                        chunk = self._mcap.open_chunk
                        if (
                            not self._closed
                            and self._error is None
                            and chunk.since is not None
                            and time.monotonic() - chunk.since >= self.flush_interval_s
                        ):
                            self._finish_chunk()
                    finally:
                        self._lock.release()
                continue
            try:
                if self._error is None:  # after a failed write, later items are dropped
                    self._write(job.result() if job is not None else item)
            except Exception as e:  # noqa: BLE001 - kept, and raised to the owner at its next call
                self._error = OSError(errno.EIO, f"{type(e).__name__}: {e}")
            finally:
                q.task_done()
