"""The session writer compresses successive chunks in parallel threads and still writes the
file in order: the same chunks as the one-thread writer, byte for byte."""

from __future__ import annotations

import threading
import time

import numpy as np
from mcap.reader import NonSeekingReader, make_reader

from capture import messages as M
from capture.mcap_chunks import ChunkedMcapFile
from capture.mcap_scan import scan
from capture.mcap_writer import McapDeviceWriter


def _write(path, n=60, **kw):
    rng = np.random.default_rng(3)
    with McapDeviceWriter(path, "camera", flush_interval_s=1e9, chunk_size=20_000, **kw) as w:
        for i in range(n):
            t = 10**12 + i * 33_333_333
            depth = rng.integers(400, 900, (60, 80), dtype=np.uint16)
            w.write_proto(M.TOPIC_DEPTH, M.depth_image(depth, t), t + 3, t)
            w.write_json(M.TOPIC_EVENTS, {"i": i}, t + 2, t)
    return path


def _chunk_records(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            out.append(f.read(ci.chunk_length))
    return out


def test_parallel_compression_writes_the_same_chunks_as_one_thread(tmp_path):
    inline = _write(tmp_path / "inline.mcap", background_flush=False)
    parallel = _write(tmp_path / "parallel.mcap", compress_threads=2)
    a, b = _chunk_records(inline), _chunk_records(parallel)
    assert len(a) > 5 and a == b
    with open(parallel, "rb") as f:
        r = make_reader(f, validate_crcs=True, decoder_factories=M.decoder_factories())
        assert r.get_summary().statistics.message_count == 120
        assert [m.log_time for _s, _c, m in r.iter_messages()] == sorted(
            t for i in range(60) for t in (10**12 + i * 33_333_333 + 2, 10**12 + i * 33_333_333 + 3)
        )


def test_chunks_compress_at_the_same_time_and_land_in_order(tmp_path, monkeypatch):
    """Two chunks are inside ``prepare`` at once (a barrier that one thread alone cannot
    pass); the first one finishes last, and the file still holds them in write order."""
    real = ChunkedMcapFile.prepare
    barrier = threading.Barrier(2, timeout=10)
    calls = []
    lock = threading.Lock()

    def slow_first(self, chunk):
        with lock:
            k = len(calls)
            calls.append(threading.current_thread().name)
        if k < 2:
            barrier.wait()  # raises BrokenBarrierError if the chunks were compressed one by one
            if k == 0:
                time.sleep(0.3)
        return real(self, chunk)

    monkeypatch.setattr(ChunkedMcapFile, "prepare", slow_first)
    p = _write(tmp_path / "order.mcap", n=20, compress_threads=2)
    assert len(set(calls[:2])) == 2  # two compressing threads
    with open(p, "rb") as f:  # file order: chunk after chunk (log-time order inside a chunk)
        seen = [m.log_time for _s, _c, m in NonSeekingReader(f).iter_messages()]
    want = [10**12 + i * 33_333_333 + d for i in range(20) for d in (2, 3)]
    assert seen == want  # a chunk written out of turn would break the order
    with open(p, "rb") as f:
        starts = [ci.message_start_time for ci in make_reader(f).get_summary().chunk_indexes]
    assert len(starts) > 2 and starts == sorted(starts)
    assert scan(p).ok
