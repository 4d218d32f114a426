"""CyberGlove link protocols: record encoding and a resynchronising stream parser.

Pure bytes in, records out; shared by the driver (``glove.cyberglove``) and the
emulator (``glove.emulator``).  The protocol facts and their sources are in
``docs/glove-protocols.md``; what is marked UNVERIFIED there is a parameter here.

8-bit records (CyberGlove II, and III in 8-bit mode)::

    header ('S' when streaming, 'G' for a poll reply)
    N sensor bytes, each 1..254 (0 never occurs in a valid record)
    [5 time-stamp bytes if 'D' is on]  40-bit big-endian tick counter, ``tick_hz`` ticks/s (UNVERIFIED layout)
    [1 status byte if 'U' is on]       bit 0 glove plugged in, bit 1 wrist switch, bit 2 light
    0x00 terminator

    An error reply is 'e' + a code letter (``ERROR_CODES``), at a record boundary
    or in place of the terminator.

16-bit records (CyberGlove III USB streaming, started with ``1eu`` then ``1S``)::

    0x0D 0x0A 0x00
    [a stray 'nS' or 'e1S' of at most 3 bytes, ignored]
    14 ASCII bytes 'HH:MM:SS:cc:mS' (time of day; we read cc as centiseconds and
                                     m as the millisecond digit: UNVERIFIED)
    N big-endian uint16 values of a 12-bit ADC, 1..4094

The parser keeps every byte until it is part of a valid record or provably not:
garbage, a truncated record or a lost header byte costs at most the record it
damaged, and it reports how many bytes it skipped.  After any loss of sync, a
candidate record is only accepted when the next record's first byte confirms
the framing, if ``lookahead`` is set (off by default: a record followed by garbage
would be lost).  A 16-bit candidate inside which another header + time stamp
starts is a truncated record and is skipped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

BAUDRATE = 115200
#: USB (vendor, product) ids of the FTDI USB-serial bridges a CyberGlove II/III shows up as
#: (FT232R 0403:6001 as in the open drivers; FT230X 0403:6015 on later adapters).
FTDI_IDS = frozenset({(0x0403, 0x6001), (0x0403, 0x6015)})
RAW_MAX_8BIT = 254
RAW_MAX_12BIT = 4094


def raw_max_of(protocol: str) -> int:
    """Full-scale raw count of a CyberGlove link protocol (``"8bit"`` or ``"16bit"``)."""
    if protocol not in ("8bit", "16bit"):
        raise ValueError(f"protocol must be '8bit' or '16bit', got {protocol!r}")
    return RAW_MAX_8BIT if protocol == "8bit" else RAW_MAX_12BIT


HEADER_16 = b"\r\n\x00"
STOP = b"\x03"
#: Error reply codes: sample error, glove unplugged.
ERROR_CODES = {ord("s"): "sample_error", ord("g"): "glove_unplugged"}
TS8_BYTES = 5
TS16_BYTES = 14
DEFAULT_TICK_HZ = 1_000_000
_TS16_RE = re.compile(rb"(\d\d):([0-5]\d):([0-5]\d):(\d\d):(\d)S")
_DAY_MS = 24 * 3600 * 1000


@dataclass(frozen=True)
class LinkFormat:
    """What the bytes of one record look like.

    Parameters
    ----------
    protocol : ``"8bit"`` or ``"16bit"``.
    n_sensors : 18 or 22.
    timestamp, status : 8-bit only: the 'D' time stamp and 'U' status byte are appended.
    tick_hz : ticks per second of the 8-bit time stamp counter.
    """

    protocol: str = "8bit"
    n_sensors: int = 22
    timestamp: bool = True
    status: bool = True
    tick_hz: int = DEFAULT_TICK_HZ

    def __post_init__(self) -> None:
        if self.protocol not in ("8bit", "16bit"):
            raise ValueError(f"protocol must be '8bit' or '16bit', got {self.protocol!r}")
        if self.n_sensors not in (18, 22):
            raise ValueError(f"n_sensors must be 18 or 22, got {self.n_sensors}")

    @property
    def raw_max(self) -> int:
        return raw_max_of(self.protocol)

    @property
    def has_device_time(self) -> bool:
        return self.protocol == "16bit" or self.timestamp

    @property
    def record_length(self) -> int:
        """Bytes of one record (without a stray 16-bit prefix)."""
        if self.protocol == "16bit":
            return len(HEADER_16) + TS16_BYTES + 2 * self.n_sensors
        return (
            1
            + self.n_sensors
            + (TS8_BYTES if self.timestamp else 0)
            + (1 if self.status else 0)
            + 1
        )

    @property
    def device_wrap_ns(self) -> int:
        """Period after which the device time stamp wraps, ns."""
        if self.protocol == "16bit":
            return _DAY_MS * 1_000_000
        return int(round((1 << 40) * 1e9 / self.tick_hz))


@dataclass
class Record:
    """One parsed sample record.

    ``raw`` (n_sensors,) uint16 counts; ``device_time_ns`` from the record's time
    stamp (None without one); ``status`` the status byte or None; ``host_ns`` the
    host monotonic time at which its last byte was read.
    """

    raw: np.ndarray
    device_time_ns: int | None
    status: int | None
    host_ns: int
    header: int


@dataclass
class ParseEvent:
    """Something the parser saw that is not a sample: ``kind`` is ``"resync"``
    (``nbytes`` skipped), ``"error_reply"`` (``code`` its letter, ``what`` the meaning)
    or ``"bad_record"`` (a framed record with invalid content, ``nbytes`` long)."""

    kind: str
    host_ns: int
    nbytes: int = 0
    code: str = ""
    what: str = ""


# --- encoding ---------------------------------------------------------------------------------------


def _check_raw(raw: np.ndarray, fmt: LinkFormat) -> np.ndarray:
    r = np.asarray(raw)
    if r.shape != (fmt.n_sensors,):
        raise ValueError(f"raw must have shape ({fmt.n_sensors},), got {r.shape}")
    if r.min() < 1 or r.max() > fmt.raw_max:
        raise ValueError(f"raw values must be in 1..{fmt.raw_max}")
    return r.astype(np.int64)


def encode_record(
    raw: np.ndarray,
    fmt: LinkFormat,
    device_time_ns: int = 0,
    status: int = 1,
    header: bytes = b"S",
    terminator: bytes = b"\x00",
) -> bytes:
    """Encode one record in ``fmt`` (``header``/``terminator`` are 8-bit only)."""
    r = _check_raw(raw, fmt)
    if fmt.protocol == "16bit":
        return HEADER_16 + format_time16(device_time_ns) + r.astype(">u2").tobytes()
    out = bytearray(header)
    out += bytes(r.astype(np.uint8))
    if fmt.timestamp:
        ticks = int(device_time_ns * fmt.tick_hz // 1_000_000_000) % (1 << 40)
        out += ticks.to_bytes(TS8_BYTES, "big")
    if fmt.status:
        out.append(status & 0xFF)
    out += terminator
    return bytes(out)


def format_time16(device_time_ns: int) -> bytes:
    """The 14-byte ASCII time stamp 'HH:MM:SS:cc:mS' of a device time (ns since midnight, wraps at 24 h)."""
    ms = (int(device_time_ns) // 1_000_000) % _DAY_MS
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, rem = divmod(rem, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}:{rem // 10:02d}:{rem % 10:d}S".encode()


def parse_time16(ts: bytes) -> int | None:
    """Device time in ns from a 14-byte time stamp, or None if it is not one."""
    m = _TS16_RE.fullmatch(ts)
    if not m:
        return None
    h, mi, s, cc, d = (int(x) for x in m.groups())
    if h > 23:
        return None
    return ((h * 3600 + mi * 60 + s) * 1000 + cc * 10 + d) * 1_000_000


# --- parsing ----------------------------------------------------------------------------------------


class StreamParser:
    """Incremental parser: ``feed(bytes, host_ns)`` returns the records and events completed so far.

    Parameters
    ----------
    fmt : the link format.
    lookahead : require the next record's first byte before accepting a record after a loss of
        sync (stricter, but a record followed by garbage is then lost).
    headers : accepted 8-bit header bytes.
    """

    def __init__(self, fmt: LinkFormat, lookahead: bool = False, headers: bytes = b"SG") -> None:
        self.fmt = fmt
        self.lookahead = lookahead
        self.headers = frozenset(headers)
        self._buf = bytearray()
        self._synced = False
        self._skipped = 0
        self.bytes_in = 0

    @property
    def pending(self) -> int:
        """Bytes held back (an incomplete record, or a candidate waiting for confirmation)."""
        return len(self._buf)

    def reset(self) -> int:
        """Forget buffered bytes (after a disconnect); returns how many were dropped."""
        n = len(self._buf) + self._skipped
        self._buf.clear()
        self._synced = False
        self._skipped = 0
        return n

    def feed(self, data: bytes, host_ns: int) -> list[Record | ParseEvent]:
        self._buf += data
        self.bytes_in += len(data)
        out: list[Record | ParseEvent] = []
        step = self._step16 if self.fmt.protocol == "16bit" else self._step8
        while self._buf:
            r = step(host_ns, out)
            if r is None:  # need more bytes
                break
            if r > 0:  # skip r bytes
                self._skipped += r
                del self._buf[:r]
                self._synced = False
        return out

    def flush_skipped(self, host_ns: int) -> list[ParseEvent]:
        """Report bytes skipped so far (also reported automatically before the next record)."""
        if not self._skipped:
            return []
        ev = ParseEvent("resync", host_ns, nbytes=self._skipped)
        self._skipped = 0
        return [ev]

    def _emit(self, out: list, item: Record | ParseEvent, consumed: int) -> int:
        out.extend(self.flush_skipped(item.host_ns))
        out.append(item)
        del self._buf[:consumed]
        return 0

    def _confirmed(self, at: int) -> bool | None:
        """Whether a record may end at ``at``: True/False, None = wait for more bytes."""
        if self._synced or not self.lookahead:
            return True
        if len(self._buf) <= at:
            return None
        nxt = self._buf[at]
        if self.fmt.protocol == "16bit":
            return self._buf[at : at + 3] == HEADER_16[: len(self._buf) - at] or nxt == ord("e")
        return nxt in self.headers or nxt == ord("e")

    def _error(self, host_ns: int, out: list) -> int | None:
        if len(self._buf) < 2:
            return None
        code = self._buf[1]
        if code in ERROR_CODES:
            return self._emit(
                out, ParseEvent("error_reply", host_ns, 2, chr(code), ERROR_CODES[code]), 2
            )
        return 1

    def _step8(self, host_ns: int, out: list) -> int | None:
        b = self._buf
        first = b[0]
        if first == ord("e"):
            return self._error(host_ns, out)
        if first not in self.headers:
            nxt = [i for i in (b.find(bytes([h]), 1) for h in (*self.headers, ord("e"))) if i > 0]
            return min(nxt) if nxt else len(b)
        f = self.fmt
        n = f.n_sensors
        length = f.record_length
        if len(b) < length:
            return None
        body = b[1 : 1 + n]
        if 0 in body:
            return 1
        term = b[length - 1]
        if term == ord("e"):  # error in place of the terminator: the sample is not valid
            if len(b) < length + 1:
                return None
            if b[length] in ERROR_CODES:
                code = b[length]
                ev = ParseEvent("error_reply", host_ns, length + 1, chr(code), ERROR_CODES[code])
                return self._emit(out, ev, length + 1)
            return 1
        if term != 0:
            return 1
        ok = self._confirmed(length)
        if ok is None:
            return None
        if not ok:
            return 1
        pos = 1 + n
        dev = None
        if f.timestamp:
            ticks = int.from_bytes(b[pos : pos + TS8_BYTES], "big")
            dev = ticks * 1_000_000_000 // f.tick_hz
            pos += TS8_BYTES
        status = b[pos] if f.status else None
        raw = np.frombuffer(bytes(body), dtype=np.uint8).astype(np.uint16)
        self._synced = True
        return self._emit(out, Record(raw, dev, status, host_ns, first), length)

    def _step16(self, host_ns: int, out: list) -> int | None:
        b = self._buf
        if b[0] == ord("e") and not b.startswith(HEADER_16):
            return self._error(host_ns, out)
        if not b.startswith(HEADER_16[: len(b)]):
            i = b.find(HEADER_16, 1)
            j = b.find(b"e", 1)
            cands = [k for k in (i, j) if k > 0]
            if cands:
                return min(cands)
            # keep a possible partial header at the end
            for keep in (2, 1):
                if len(b) >= keep and HEADER_16.startswith(bytes(b[-keep:])):
                    return len(b) - keep if len(b) > keep else None
            return len(b)
        n = self.fmt.n_sensors
        h = len(HEADER_16)
        base = h + TS16_BYTES + 2 * n
        if len(b) < base:
            return None
        dev = None
        prefix = 0
        for prefix in range(0, 4):  # a stray 'nS' / 'e1S' before the time stamp
            if prefix and b[h + prefix - 1] != ord("S"):
                continue
            if len(b) < base + prefix:
                return None
            dev = parse_time16(bytes(b[h + prefix : h + prefix + TS16_BYTES]))
            if dev is not None:
                break
        if dev is None:
            return 1
        length = base + prefix
        inner = b.find(HEADER_16, 1, length + h - 1)
        if inner > 0:  # another record starts inside this one: this one was truncated
            # (inside a valid record a header can only be followed by a value's low byte and a
            # high byte <= 0x0F, never by two digits of a time stamp)
            if len(b) < inner + h + 2:
                return None
            if bytes(b[inner + h : inner + h + 2]).isdigit():
                return inner
        vals = np.frombuffer(bytes(b[h + prefix + TS16_BYTES : length]), dtype=">u2").astype(
            np.uint16
        )
        if vals.min() < 1 or vals.max() > 0x0FFF:
            return 1
        ok = self._confirmed(length)
        if ok is None:
            return None
        if not ok:
            return 1
        self._synced = True
        return self._emit(out, Record(vals, dev, None, host_ns, b[0]), length)
