"""The session writer's copy-free payloads and its fsync thread.

A payload given beside its message must give the very record bytes that
``SerializeToString`` of the whole message gives; the fsync cadence by bytes must fsync
while the file is written, in a thread of its own.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from capture import messages as M
from capture.mcap_scan import scan
from capture.mcap_writer import McapDeviceWriter, _fields_before, _with_payload


def _depth(seed=0, shape=(48, 64)):
    return np.random.default_rng(seed).integers(0, 9000, shape).astype(np.uint16)


@pytest.mark.parametrize("n", [0, 1, 127, 128, 300, 70_000])
def test_payload_pieces_are_the_serialised_message(n):
    """Both image kinds, payload lengths around the varint steps, frame_id after the data."""
    rng = np.random.default_rng(n)
    blob = rng.integers(0, 256, n, dtype=np.uint8)
    full = CompressedImage(frame_id="cam", format="jpeg", data=blob.tobytes())
    full.timestamp.seconds, full.timestamp.nanos = 1234, 567_890
    head = CompressedImage(frame_id="cam", format="jpeg")
    head.timestamp.CopyFrom(full.timestamp)
    assert b"".join(_with_payload(head, "data", blob)) == full.SerializeToString()
    assert b"".join(_with_payload(head, "data", blob.tobytes())) == full.SerializeToString()
    raw = RawImage(frame_id="camera_color", width=n, height=1, encoding="mono8", step=n)
    ref = RawImage()
    ref.CopyFrom(raw)
    ref.data = blob.tobytes()
    assert b"".join(_with_payload(raw, "data", blob)) == ref.SerializeToString()


def test_image_parts_give_the_messages_of_the_one_call_helpers():
    depth = _depth(1)
    msg, rows = M.depth_image_parts(depth, 10**12 + 5)
    assert rows is depth  # little-endian and contiguous: no copy
    want = M.depth_image(depth, 10**12 + 5).SerializeToString()
    assert b"".join(_with_payload(msg, "data", rows)) == want
    strided = np.asfortranarray(depth)
    msg, rows = M.depth_image_parts(strided, 7)
    assert b"".join(_with_payload(msg, "data", rows)) == M.depth_image(depth, 7).SerializeToString()
    color = np.random.default_rng(2).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    for fmt in ("jpeg", "png"):
        msg, buf = M.compressed_image_parts(color, 99, fmt=fmt)
        got = b"".join(_with_payload(msg, "data", buf))
        assert got == M.compressed_image(color, 99, fmt=fmt).SerializeToString()


def test_payload_misuse_is_refused():
    msg = CompressedImage(format="jpeg", data=b"x")
    with pytest.raises(ValueError, match="must be empty"):
        _with_payload(msg, "data", b"y")
    with pytest.raises(TypeError, match="no single bytes field 'format'"):
        _with_payload(CompressedImage(), "format", b"y")
    with pytest.raises(TypeError, match="no single bytes field 'nope'"):
        _with_payload(CompressedImage(), "nope", b"y")


def test_fields_before_walks_every_wire_type():
    # field 1 varint 300, field 2 fixed64, field 3 bytes "abc", field 5 fixed32, field 9 varint
    wire = b"\x08\xac\x02" + b"\x11" + bytes(8) + b"\x1a\x03abc" + b"\x2d" + bytes(4) + b"\x48\x01"
    assert _fields_before(wire, 0) == 0
    assert _fields_before(wire, 1) == 3
    assert _fields_before(wire, 2) == 12
    assert _fields_before(wire, 4) == 17
    assert _fields_before(wire, 8) == 22
    assert _fields_before(wire, 9) == len(wire)


def test_payload_messages_round_trip_through_the_mcap_reader(tmp_path):
    """Payload writes and plain writes of the same frames give the same file, byte for byte."""
    color = np.random.default_rng(3).integers(0, 256, (48, 64, 3), dtype=np.uint8)

    def record(path, parts):
        with McapDeviceWriter(path, "camera", background_flush=False, chunk_size=30_000) as w:
            for i in range(30):
                t = 10**12 + i * 33_333_333
                d = _depth(i)
                if parts:
                    msg, rows = M.depth_image_parts(d, t)
                    w.write_proto(M.TOPIC_DEPTH, msg, t, t, payload=rows)
                    msg, buf = M.compressed_image_parts(color, t)
                    w.write_proto(M.TOPIC_COLOR, msg, t, t, payload=buf)
                else:
                    w.write_proto(M.TOPIC_DEPTH, M.depth_image(d, t), t, t)
                    w.write_proto(M.TOPIC_COLOR, M.compressed_image(color, t), t, t)
            stats = dict(w.stats)
        return stats

    a = record(tmp_path / "parts.mcap", True)
    b = record(tmp_path / "plain.mcap", False)
    assert a["bytes_in"] == b["bytes_in"]
    # the device metadata holds the creation time, so the files are compared chunk by chunk
    chunks = []
    for name in ("parts.mcap", "plain.mcap"):
        with open(tmp_path / name, "rb") as f:
            out = []
            for ci in make_reader(f).get_summary().chunk_indexes:
                f.seek(ci.chunk_start_offset)
                out.append(f.read(ci.chunk_length))
            chunks.append(out)
    assert len(chunks[0]) > 3 and chunks[0] == chunks[1]
    with open(tmp_path / "parts.mcap", "rb") as f:
        r = make_reader(f, validate_crcs=True, decoder_factories=M.decoder_factories())
        got = [(c.topic, m.log_time, d) for _s, c, m, d in r.iter_decoded_messages()]
    assert len(got) == 60
    for i in range(30):
        t = 10**12 + i * 33_333_333
        depths = [d for topic, lt, d in got if topic == M.TOPIC_DEPTH and lt == t]
        assert len(depths) == 1 and np.array_equal(M.decode_depth_image(depths[0]), _depth(i))
    assert scan(tmp_path / "parts.mcap").ok


def test_fsync_by_bytes_runs_in_its_own_thread(tmp_path, monkeypatch):
    calls = []
    real = os.fsync

    def counting(fd):
        calls.append(threading.current_thread().name)
        return real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    path = tmp_path / "f.mcap"
    with McapDeviceWriter(
        path, "camera", chunk_size=50_000, fsync_interval_s=None, fsync_bytes=200_000
    ) as w:
        for i in range(40):
            msg, rows = M.depth_image_parts(_depth(i, (120, 160)), i)
            w.write_proto(M.TOPIC_DEPTH, msg, i, i, payload=rows)
            w.flush()  # the chunk is written (and its fsync asked for) when this returns
            # requests made while an fsync runs are served by one more fsync (by design);
            # waiting until the thread took this one up keeps every request its own fsync,
            # whatever the machine's load (the deadline only bounds a broken thread)
            deadline = time.monotonic() + 10.0
            while w._fsync_due.is_set() and time.monotonic() < deadline:
                time.sleep(0.001)
        during = list(calls)
    size = path.stat().st_size
    # ~1.5 MB raw (compressing to about 1 MB) at one fsync per 200 kB: several, all in the
    # fsync thread (the last may not have started when the count is taken), then one at close
    assert len(during) >= 2 and set(during) == {"mcap-fsync-camera"}
    assert calls[-1] == threading.current_thread().name
    assert size > 400_000 and scan(path).ok


def test_no_fsync_during_recording_when_both_cadences_are_off(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(os, "fsync", lambda fd: calls.append(fd))
    with McapDeviceWriter(
        tmp_path / "n.mcap", "camera", chunk_size=50_000, fsync_interval_s=None, fsync_bytes=None
    ) as w:
        assert w._fsync_thread is None
        for i in range(20):
            w.write_proto(M.TOPIC_DEPTH, M.depth_image(_depth(i, (120, 160)), i), i, i)
        w.flush()
        assert calls == []
    assert len(calls) == 1  # at close
