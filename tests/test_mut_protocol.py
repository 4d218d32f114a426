"""CyberGlove record bytes built by hand from docs/glove-protocols.md, against the encoder and
the stream parser (formats are built inside each test so that mutation testing sees them:
docs/mutation.md)."""

from __future__ import annotations

import numpy as np
import pytest

from glove.protocol import (
    HEADER_16,
    LinkFormat,
    ParseEvent,
    Record,
    StreamParser,
    encode_record,
    format_time16,
    parse_time16,
    raw_max_of,
)


def _records(items):
    return [x for x in items if isinstance(x, Record)]


def _events(items, kind=None):
    return [x for x in items if isinstance(x, ParseEvent) and (kind is None or x.kind == kind)]


def test_formats_and_lengths():
    assert raw_max_of("8bit") == 254 and raw_max_of("16bit") == 4094
    with pytest.raises(ValueError, match="protocol must be '8bit' or '16bit', got 'x'"):
        raw_max_of("x")
    f8 = LinkFormat("8bit", 22, True, True)
    assert f8.record_length == 1 + 22 + 5 + 1 + 1 and f8.raw_max == 254 and f8.has_device_time
    f18 = LinkFormat("8bit", 18, timestamp=False, status=False)
    assert f18.record_length == 1 + 18 + 1 and not f18.has_device_time
    assert LinkFormat("8bit", 18, timestamp=False, status=True).record_length == 21
    assert LinkFormat("8bit", 18, timestamp=True, status=False).record_length == 25
    f16 = LinkFormat("16bit", 18, timestamp=False)
    assert f16.record_length == 3 + 14 + 36 and f16.raw_max == 4094 and f16.has_device_time
    assert LinkFormat("16bit", 22).record_length == 61
    assert f16.device_wrap_ns == 24 * 3600 * 10**9
    assert f8.device_wrap_ns == round(2**40 * 1000)
    assert LinkFormat(tick_hz=1000).device_wrap_ns == round(2**40 * 1e6)
    d = LinkFormat()
    assert (d.protocol, d.n_sensors, d.timestamp, d.status, d.tick_hz) == (
        "8bit",
        22,
        True,
        True,
        1_000_000,
    )
    for bad in ({"protocol": "16-bit"}, {"protocol": "8"}):
        with pytest.raises(ValueError, match="protocol must be '8bit' or '16bit'"):
            LinkFormat(**bad)
    for n in (17, 19, 21, 23, 0):
        with pytest.raises(ValueError, match=f"n_sensors must be 18 or 22, got {n}"):
            LinkFormat(n_sensors=n)


def test_encode_8bit_bytes():
    raw = np.arange(1, 19)
    f = LinkFormat("8bit", 18, timestamp=True, status=True, tick_hz=1000)
    # 2.5 s at 1 kHz = 2500 ticks, 5 bytes big-endian
    rec = encode_record(raw, f, device_time_ns=2_500_000_000, status=0x1FE)
    assert rec == b"S" + bytes(range(1, 19)) + (2500).to_bytes(5, "big") + b"\xfe" + b"\x00"
    # the counter wraps at 2^40 ticks; a poll reply header and another terminator
    wrap = encode_record(
        raw, f, device_time_ns=(2**40 + 7) * 1_000_000, header=b"G", terminator=b"e"
    )
    assert wrap[0:1] == b"G" and wrap[19:24] == (7).to_bytes(5, "big") and wrap[-1:] == b"e"
    plain = encode_record(raw, LinkFormat("8bit", 18, timestamp=False, status=False))
    assert plain == b"S" + bytes(range(1, 19)) + b"\x00"
    st = encode_record(raw, LinkFormat("8bit", 18, timestamp=False, status=True))
    assert st == b"S" + bytes(range(1, 19)) + b"\x01\x00"  # default status: plugged in
    with pytest.raises(ValueError, match=r"raw must have shape \(18,\), got \(17,\)"):
        encode_record(raw[:17], f)
    with pytest.raises(ValueError, match=r"raw values must be in 1..254"):
        encode_record(np.r_[raw[:17], 255], f)
    encode_record(np.r_[raw[:17], 254], f)


def test_encode_16bit_bytes():
    raw = np.full(18, 1)
    raw[0], raw[17] = 4094, 0x0102
    f = LinkFormat("16bit", 18)
    t = ((1 * 3600 + 2 * 60 + 3) * 1000 + 456) * 1_000_000
    rec = encode_record(raw, f, device_time_ns=t)
    assert rec[:3] == HEADER_16 == b"\r\n\x00" and rec[3:17] == b"01:02:03:45:6S"
    assert rec[17:19] == b"\x0f\xfe" and rec[-2:] == b"\x01\x02" and len(rec) == 53
    with pytest.raises(ValueError, match=r"1..4094"):
        encode_record(np.full(18, 4095), f)


def test_time16_round_trip_and_rejects():
    assert format_time16(0) == b"00:00:00:00:0S"
    t = ((23 * 3600 + 59 * 60 + 58) * 1000 + 987) * 1_000_000
    assert format_time16(t) == b"23:59:58:98:7S" and parse_time16(format_time16(t)) == t
    assert format_time16(t + 24 * 3600 * 10**9) == format_time16(t)  # wraps at 24 h
    assert format_time16(1_999_999) == b"00:00:00:00:1S"  # ms truncated
    assert parse_time16(b"24:00:00:00:0S") is None
    assert parse_time16(b"23:60:00:00:0S") is None and parse_time16(b"23:00:60:00:0S") is None
    assert parse_time16(b"01:02:03:45:6X") is None and parse_time16(b"01:02:03:45:6S ") is None
    assert parse_time16(b"01:02:03:45:6S") == ((3723 * 1000) + 456) * 1_000_000


def test_parse_8bit_fields_and_counters():
    f = LinkFormat("8bit", 18, timestamp=True, status=True, tick_hz=1000)
    raw = np.arange(10, 28)
    rec = encode_record(raw, f, device_time_ns=1_234_000_000, status=5)
    p = StreamParser(f)
    out = p.feed(rec[:10], 1)
    assert out == [] and p.pending == 10 and p.bytes_in == 10
    out = p.feed(rec[10:], 2)
    (r,) = out
    assert r.raw.tolist() == raw.tolist() and r.raw.dtype == np.uint16
    assert r.device_time_ns == 1_234_000_000 and r.status == 5 and r.host_ns == 2
    assert r.header == ord("S") and p.pending == 0 and p.bytes_in == len(rec)
    g = StreamParser(LinkFormat("8bit", 18, timestamp=False, status=False))
    (r2,) = g.feed(encode_record(raw, g.fmt, header=b"G"), 9)
    assert r2.device_time_ns is None and r2.status is None and r2.header == ord("G")
    only_s = StreamParser(g.fmt, headers=b"S")
    out = only_s.feed(encode_record(raw, g.fmt, header=b"G") + encode_record(raw, g.fmt), 3)
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes == 20


def test_parse_8bit_errors_and_resync():
    f = LinkFormat("8bit", 18, timestamp=False, status=False)
    raw = np.arange(1, 19)
    good = encode_record(raw, f)
    p = StreamParser(f)
    out = p.feed(b"es" + b"eg", 4)
    assert [(e.kind, e.code, e.what, e.nbytes, e.host_ns) for e in out] == [
        ("error_reply", "s", "sample_error", 2, 4),
        ("error_reply", "g", "glove_unplugged", 2, 4),
    ]
    assert p.feed(b"e", 5) == [] and p.pending == 1  # wait for the code letter
    out = p.feed(b"x" + good, 6)  # 'ex' is no error reply: one byte skipped, then 'x' skipped
    assert _events(out, "resync")[0].nbytes == 2 and _events(out, "resync")[0].host_ns == 6
    assert len(_records(out)) == 1
    # a zero inside the body: not a record
    bad = bytearray(good)
    bad[5] = 0
    out = p.feed(bytes(bad) + good, 7)
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes >= 1
    # error in place of the terminator: that sample is invalid, the error is reported
    err = good[:-1] + b"eg"
    out = p.feed(err + good, 8)
    ev = _events(out, "error_reply")
    assert len(ev) == 1 and ev[0].nbytes == len(good) + 1 and ev[0].code == "g"
    assert len(_records(out)) == 1
    assert p.feed(good[:-1] + b"e", 9) == [] and p.pending == len(good)  # waits for the code
    out = p.feed(b"z" + good, 10)  # 'e' + 'z': not an error reply -> skipped
    assert len(_records(out)) == 1
    # a wrong terminator
    out = p.feed(good[:-1] + b"\x07" + good, 11)
    assert len(_records(out)) == 1 and _events(out, "resync")
    # garbage without any header: all of it skipped, reported on flush
    assert p.feed(b"\x01\x02\x03", 12) == [] and p.pending == 0
    assert p.flush_skipped(13) == [ParseEvent("resync", 13, nbytes=3)]
    assert p.flush_skipped(14) == []


def test_lookahead_and_reset():
    f = LinkFormat("8bit", 18, timestamp=False, status=False)
    good = encode_record(np.arange(1, 19), f)
    p = StreamParser(f, lookahead=True)
    assert p.feed(b"\x05" + good, 1) == []  # after garbage: wait for the next record's header
    assert p.pending == len(good)
    out = p.feed(b"S", 2)
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes == 1
    out = p.feed(good[1:], 3)  # in sync now: no confirmation needed
    assert len(_records(out)) == 1 and p.pending == 0
    q = StreamParser(f, lookahead=True)
    q.feed(b"\x05" + good, 1)
    out = q.feed(b"e", 2)  # an error reply also confirms the framing
    assert len(_records(out)) == 1
    r = StreamParser(f, lookahead=True)
    r.feed(b"\x05" + good, 1)
    out = r.feed(b"\x09", 2)  # anything else: the candidate is not a record
    assert _records(out) == []
    s = StreamParser(f)
    s.feed(b"\x01\x02" + good[:7], 1)
    assert s.reset() == 2 + 7 and s.pending == 0 and s.flush_skipped(2) == []
    out = s.feed(good, 3)
    assert len(_records(out)) == 1 and not _events(out)


def _rec16(raw, t_ms=1000, prefix=b""):
    f = LinkFormat("16bit", 18)
    r = encode_record(raw, f, device_time_ns=t_ms * 1_000_000)
    return r[:3] + prefix + r[3:]


def test_parse_16bit_records_prefixes_and_truncation():
    f = LinkFormat("16bit", 18)
    raw = np.arange(100, 118)
    p = StreamParser(f)
    (r,) = p.feed(_rec16(raw, 3_723_456), 1)
    assert r.raw.tolist() == raw.tolist() and r.device_time_ns == 3_723_456_000_000
    assert r.status is None and r.header == 0x0D
    for prefix in (b"nS", b"e1S", b"S"):
        (r,) = p.feed(_rec16(raw, 5, prefix), 2)
        assert r.device_time_ns == 5_000_000
    out = p.feed(_rec16(raw, 5, b"xyz"), 3)  # not a stray 'S' prefix: no time stamp found
    assert _records(out) == []
    p.reset()
    # a record cut short by the next one's header + time stamp: skipped, the next one parsed
    full = _rec16(raw, 7)
    out = p.feed(full[:30] + full, 4)
    recs = _records(out)
    assert len(recs) == 1 and recs[0].device_time_ns == 7_000_000
    assert _events(out, "resync")[0].nbytes == 30
    # values out of the 12-bit range
    hi = bytearray(_rec16(raw))
    hi[17:19] = b"\x10\x00"
    out = p.feed(bytes(hi) + _rec16(raw), 5)
    assert len(_records(out)) == 1
    zero = bytearray(_rec16(raw))
    zero[-2:] = b"\x00\x00"
    out = p.feed(bytes(zero) + _rec16(raw), 6)
    assert len(_records(out)) == 1
    edge = np.full(18, 0x0FFF)
    edge[0] = 1
    rr = bytearray(_rec16(raw))
    rr[17:] = edge.astype(">u2").tobytes()
    (r,) = _records(p.feed(bytes(rr), 7))
    assert r.raw.max() == 0x0FFF and r.raw.min() == 1


def test_parse_16bit_garbage_partial_header_and_errors():
    f = LinkFormat("16bit", 18)
    raw = np.arange(1, 19)
    good = _rec16(raw)
    p = StreamParser(f)
    assert p.feed(b"abc\r", 1) == [] and p.pending == 1  # a possible header start is kept
    assert p.feed(b"\n", 2) == [] and p.pending == 2
    out = p.feed(good[2:], 3)
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes == 3
    assert p.feed(b"\r\n", 4) == [] and p.pending == 2
    p.reset()
    assert p.feed(b"\x01\x02\x03", 5) == [] and p.pending == 0
    assert p.flush_skipped(6)[0].nbytes == 3
    out = p.feed(b"eg" + good, 7)
    assert [e.code for e in _events(out, "error_reply")] == ["g"] and len(_records(out)) == 1
    out = p.feed(b"zz" + b"es", 8)
    assert _events(out, "error_reply")[0].code == "s"
    assert p.feed(good[:20], 9) == [] and p.pending == 20  # incomplete record: wait
    (r,) = _records(p.feed(good[20:], 10))
    assert r.host_ns == 10
    q = StreamParser(f, lookahead=True)
    q.feed(b"\x01" + good, 1)
    assert q.pending == len(good)
    out = q.feed(b"\r", 2)
    assert len(_records(out)) == 1
    q2 = StreamParser(f, lookahead=True)
    q2.feed(b"\x01" + good, 1)
    assert _records(q2.feed(b"Q", 2)) == []


def test_8bit_skips_exactly_one_byte_after_a_false_header():
    """A byte that looks like a header but starts no valid record costs that byte only: the
    record (or error reply) right behind it is kept."""
    f = LinkFormat("8bit", 18, timestamp=False, status=False)
    good = encode_record(np.arange(1, 19), f)
    p = StreamParser(f)
    out = p.feed(b"S" + good, 1)  # the false record's terminator is a raw byte, not 0
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes == 1
    out = p.feed(b"S" + b"es" + bytes(20), 2)  # zero in the false body; an error reply behind it
    ev = _events(out, "error_reply")
    assert len(ev) == 1 and ev[0].code == "s" and ev[0].host_ns == 2
    p.reset()
    # garbage, then an error reply: skipped up to the 'e'
    out = p.feed(b"\x01\x02eg", 3)
    assert [e.kind for e in out] == ["resync", "error_reply"] and out[0].nbytes == 2
    # error in place of the terminator, exactly the bytes of it: reported at once
    out = p.feed(good[:-1] + b"eg", 4)
    assert len(out) == 1 and out[0].kind == "error_reply"
    assert (out[0].host_ns, out[0].code, out[0].what, out[0].nbytes) == (
        4,
        "g",
        "glove_unplugged",
        len(good) + 1,
    )
    # 'e' in place of the terminator, then no code: one byte skipped, the next record kept
    out = p.feed(good[:-1] + b"e" + good, 5)
    assert len(_records(out)) == 1 and _events(out, "resync")[0].nbytes == len(good)


def test_8bit_device_time_is_an_integer_floor():
    f = LinkFormat("8bit", 18, timestamp=True, status=False, tick_hz=7)
    t = 10 * 10**9 // 7 + 1  # encodes as 10 ticks
    (r,) = _records(StreamParser(f).feed(encode_record(np.arange(1, 19), f, device_time_ns=t), 1))
    assert r.device_time_ns == 10 * 10**9 // 7 and isinstance(r.device_time_ns, int)


def test_reset_requires_confirmation_again():
    f = LinkFormat("8bit", 18, timestamp=False, status=False)
    good = encode_record(np.arange(1, 19), f)
    p = StreamParser(f, lookahead=True)
    p.feed(good + good[:1], 1)
    assert len(_records(p.feed(good[1:], 2))) == 1  # in sync: no wait
    p.reset()
    assert p.feed(good, 3) == [] and p.pending == len(good)  # after a reset: wait again


def test_16bit_error_reply_times():
    f = LinkFormat("16bit", 18)
    p = StreamParser(f)
    (ev,) = p.feed(b"es", 42)
    assert (ev.kind, ev.host_ns, ev.code, ev.what, ev.nbytes) == (
        "error_reply",
        42,
        "s",
        "sample_error",
        2,
    )


def test_16bit_byte_by_byte_with_prefix_and_several_records_at_once():
    f = LinkFormat("16bit", 18)
    raw = np.arange(200, 218)
    p = StreamParser(f)
    rec = _rec16(raw, 9, b"e1S")
    out = []
    for k in range(len(rec)):
        out += p.feed(rec[k : k + 1], k)
    (r,) = _records(out)
    assert r.raw.dtype == np.uint16 and r.raw.tolist() == raw.tolist() and r.host_ns == len(rec) - 1
    assert not _events(out)
    # three records behind garbage in one read: all three, in order
    recs = [_rec16(raw, t) for t in (1, 2, 3)]
    out = p.feed(b"\x07\x07" + b"".join(recs), 50)
    assert [x.device_time_ns for x in _records(out)] == [1_000_000, 2_000_000, 3_000_000]
    assert _events(out, "resync")[0].nbytes == 2
    # garbage, an error reply, then a record
    out = p.feed(b"\x07es" + recs[0], 51)
    assert [type(x).__name__ for x in out] == ["ParseEvent", "ParseEvent", "Record"]
    assert out[1].code == "s"
    # a stray prefix of 4 bytes is not one
    assert _records(p.feed(_rec16(raw, 4, b"abcS"), 52)) == []


def test_16bit_truncated_record_fed_byte_by_byte():
    f = LinkFormat("16bit", 18)
    raw = np.arange(300, 318)
    full = _rec16(raw, 11)
    data = full[:25] + full + full
    p = StreamParser(f)
    out = []
    for k in range(len(data)):
        out += p.feed(data[k : k + 1], k)
    assert [x.device_time_ns for x in _records(out)] == [11_000_000, 11_000_000]
    assert [e.nbytes for e in _events(out, "resync")] == [25]
