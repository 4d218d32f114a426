"""glove.protocol: record encoding and the resynchronising parser; glove.clock."""

from __future__ import annotations

import numpy as np
import pytest

from glove.clock import ClockMapper
from glove.protocol import (
    LinkFormat,
    ParseEvent,
    Record,
    StreamParser,
    encode_record,
    format_time16,
    parse_time16,
)

FORMATS = [
    LinkFormat("8bit", 22, True, True),
    LinkFormat("8bit", 18, False, False),
    LinkFormat("8bit", 18, True, False),
    LinkFormat("16bit", 22),
    LinkFormat("16bit", 18),
]


def _records(fmt, n, seed=0):
    rng = np.random.default_rng(seed)
    raws = [rng.integers(1, fmt.raw_max + 1, fmt.n_sensors) for _ in range(n)]
    devs = [(k + 1) * 10_000_000 + 12 * 3_600_000_000_000 for k in range(n)]
    return raws, devs, [encode_record(r, fmt, d) for r, d in zip(raws, devs, strict=True)]


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f"{f.protocol}-{f.n_sensors}-{f.timestamp}")
def test_clean_stream_round_trip_byte_by_byte(fmt):
    raws, devs, recs = _records(fmt, 30)
    p = StreamParser(fmt)
    out = []
    for i, b in enumerate(b"".join(recs)):
        out += p.feed(bytes([b]), i)
    out += p.feed(b"S" if fmt.protocol == "8bit" else b"\r", 10**9)  # confirms the last record
    got = [o for o in out if isinstance(o, Record)]
    assert not [o for o in out if isinstance(o, ParseEvent)]
    assert len(got) == 30
    for g, r, d in zip(got, raws, devs, strict=True):
        np.testing.assert_array_equal(g.raw, r)
        if fmt.has_device_time:
            q = 1_000_000 if fmt.protocol == "16bit" else 1_000
            assert abs(g.device_time_ns - d) < q


@pytest.mark.parametrize("fmt", FORMATS, ids=lambda f: f"{f.protocol}-{f.n_sensors}-{f.timestamp}")
def test_faults_cost_at_most_the_damaged_record(fmt):
    raws, devs, recs = _records(fmt, 200, seed=1)
    rng = np.random.default_rng(2)
    stream, expect, damaged = bytearray(), [], 0
    for k, r in enumerate(recs):
        u = rng.random()
        if u < 0.1:  # garbage before the record (no 'e' so it cannot mimic an error reply)
            g = rng.integers(1, 256, int(rng.integers(1, 9))).astype(np.uint8)
            g[g == ord("e")] = 1
            stream += bytes(g)
        if 0.1 <= u < 0.2:  # truncated
            stream += r[
                : int(rng.integers(2, len(r)))
            ]  # (a lone header + a headless record IS a record)
            damaged += 1
            continue
        if 0.2 <= u < 0.25:  # header byte lost
            stream += r[1:]
            damaged += 1
            continue
        if 0.25 <= u < 0.3:
            stream += b"es"
        stream += r
        expect.append(k)
    stream += recs[0][:1]
    p = StreamParser(fmt)
    out = []
    for i in range(0, len(stream), 7):
        out += p.feed(bytes(stream[i : i + 7]), i)
    got = [o for o in out if isinstance(o, Record)]
    errs = [o for o in out if isinstance(o, ParseEvent) and o.kind == "error_reply"]
    assert len(errs) >= 1
    # every intact record is recovered, none invented
    keys = [tuple(g.raw) for g in got]
    assert keys == [tuple(raws[k]) for k in expect]
    assert any(o.kind == "resync" for o in out if isinstance(o, ParseEvent))


def test_poll_reply_without_lookahead():
    fmt = LinkFormat("8bit", 18, False, True)
    rec = encode_record(np.arange(1, 19), fmt, header=b"G")
    out = StreamParser(fmt, lookahead=False).feed(rec, 5)
    assert len(out) == 1 and out[0].header == ord("G") and out[0].status == 1


def test_time16_format():
    t = ((13 * 3600 + 7 * 60 + 9) * 1000 + 456) * 1_000_000
    s = format_time16(t)
    assert s == b"13:07:09:45:6S" and len(s) == 14
    assert parse_time16(s) == t
    assert parse_time16(b"13:07:09:45:6X") is None
    assert parse_time16(b"25:07:09:45:6S") is None


def test_encode_rejects_zero_and_overflow():
    with pytest.raises(ValueError):
        encode_record(np.zeros(22), LinkFormat("8bit", 22))
    with pytest.raises(ValueError):
        encode_record(np.full(22, 4095), LinkFormat("16bit", 22))


@pytest.mark.parametrize("ppm", [-150.0, 0.0, 120.0])
def test_clock_mapper_removes_jitter(ppm):
    rng = np.random.default_rng(4)
    n = 3000
    t_true = np.arange(n) * 10_000_000 + 5_000_000_000
    dev = ((t_true - t_true[0]) * (1 + ppm * 1e-6)).astype(np.int64) + 777_000_000
    lat = 2_000_000 + rng.exponential(6_000_000, n)  # 2 ms fixed + heavy jitter
    host = (t_true + lat).astype(np.int64)
    cm = ClockMapper(rate_error_ppm=200, known_latency_ns=2_000_000)
    mapped = np.array([cm.update(int(h), int(d)) for h, d in zip(host, dev, strict=True)])
    err = (mapped - t_true)[300:] / 1e6
    raw_err = (host - 2_000_000 - t_true)[300:] / 1e6
    assert np.percentile(np.abs(err), 99) < 0.5
    assert np.percentile(raw_err, 99) > 10 * np.percentile(np.abs(err), 99)
    assert np.all(mapped <= host)  # never later than the arrival


def test_clock_mapper_unwraps_and_resets():
    cm = ClockMapper(wrap_ns=1000_000_000, skew_window_s=0)
    a = cm.update(10_000_000_000, 999_000_000)
    b = cm.update(10_002_000_000, 1_000_000)  # wrapped: 2 ms later
    assert b - a == 2_000_000
    cm2 = ClockMapper(skew_window_s=0)
    cm2.update(1_000_000_000, 50_000_000_000)
    cm2.update(1_010_000_000, 5_000_000)  # device rebooted
    assert cm2.resets == 1
