"""CyberGlove II / III serial driver (pyserial, imported lazily).

``CyberGlove(port).open()`` finds or opens the port (115200 8N1), stops a
stream that may still be running, asks the sensor count ('?S'), configures
status byte / time stamp / filter / sample period, and starts streaming in the
8-bit ('S') or the CyberGlove III 16-bit USB ('1eu', '1S') protocol, or polls
with 'G'.  ``poll(timeout_s)`` returns the samples and events that arrived:

* framing is done by ``glove.protocol.StreamParser`` (resynchronises within a
  record after garbage, truncation or a lost header byte);
* device time stamps are mapped onto the host clock with the passive
  minimum-offset estimator of ``glove.clock`` (the USB latency jitter does not
  end up in ``GloveSample.time_ns``), and gaps between consecutive time stamps
  are reported as ``gap`` events with the number of samples missing;
* a glove that falls silent for ``silence_timeout_s`` (default 0.1 s) is reported
  at once (``silent``; ``resumed`` if data comes back on its own), and if it stays
  silent it is reconnected at the back-off times; a port that fails is reported
  (``disconnected``) and reconnected with exponential back-off, re-detected and
  re-configured, without raising.  Records that arrive while a reconnection
  drains the port are parsed, not thrown away; the device clock is kept across
  a reconnection unless its time stamps show that the glove restarted.

The first ``open()`` raises ``DeviceError`` with a one-line reason: no such
port, permission denied, nothing answering, or something that is not a
CyberGlove answering.
"""

from __future__ import annotations

import errno
import time
from collections import deque

import numpy as np

from dbtools.errors import DeviceError

from .calibration import Calibration
from .clock import ClockMapper
from .driver import GloveDriver
from .protocol import (
    BAUDRATE,
    DEFAULT_TICK_HZ,
    FTDI_IDS,
    STOP,
    LinkFormat,
    ParseEvent,
    Record,
    StreamParser,
    raw_max_of,
)  # fmt: skip
from .samples import GloveEvent, GloveSample

#: sysfs knob of a USB-serial port's FTDI latency timer ({name} = ttyUSB0, ...)
LATENCY_KNOB = "/sys/bus/usb-serial/devices/{name}/latency_timer"


def set_low_latency(port: str, ms: int = 1, knob: str = LATENCY_KNOB) -> tuple[str, str]:
    """Lower the FTDI latency timer of a ttyUSB port (sysfs; 16 ms by default) to ``ms``.

    The FTDI bridge hands received bytes to the host when its 62-byte buffer fills or the
    timer expires, so at 16 ms an 8-bit record waits up to 16 ms in the adapter
    (docs/glove-protocols.md, "FTDI latency timer").  Returns ``(state, note)``: state
    ``"set"``, ``"absent"`` (not an FTDI port: a pty, another adapter) or ``"failed"``
    (e.g. no write permission), note one line saying what happened and what to do.
    """
    import os

    name = os.path.basename(os.path.realpath(port))
    path = knob.format(name=name)
    if not os.path.exists(path):
        return "absent", f"{port}: no FTDI latency timer ({path} absent)"
    try:
        with open(path) as f:
            old = f.read().strip()
        if old != str(ms):
            with open(path, "w") as f:
                f.write(str(ms))
        return "set", f"{port}: FTDI latency timer {old} -> {ms} ms"
    except OSError as e:
        return "failed", (
            f"{port}: could not lower the FTDI latency timer from 16 ms to {ms} ms ({e.strerror}); "
            f"arrival times will jitter by up to 16 ms. Fix: a udev rule "
            f'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{{latency_timer}}="{ms}"'
        )


def list_serial_ports() -> list[dict[str, str]]:
    """USB serial ports (``kind`` ``cyberglove`` for the FTDI bridges of ``FTDI_IDS``, else
    ``serial``); empty when pyserial is not installed.  No port is opened."""
    try:
        from serial.tools import list_ports
    except ImportError:
        return []
    out = []
    for p in list_ports.comports():
        if p.vid is None:
            continue
        out.append(
            {
                "kind": "cyberglove" if (p.vid, p.pid) in FTDI_IDS else "serial",
                "id": p.device,
                "usb": f"{p.vid:04x}:{p.pid:04x}",
                "description": p.description or "",
            }
        )
    return out


def find_ports() -> list[str]:
    """Serial ports behind the FTDI bridges (``FTDI_IDS``) that CyberGloves use."""
    return [d["id"] for d in list_serial_ports() if d["kind"] == "cyberglove"]


class CyberGlove(GloveDriver):
    """A CyberGlove on a serial port.

    Parameters
    ----------
    port : device path; None = the first FTDI port (``glove.protocol.FTDI_IDS``).
    protocol : ``"8bit"`` or ``"16bit"`` (CyberGlove III USB streaming).
    mode : ``"stream"`` or ``"poll"`` (8-bit only).
    rate_hz : sample rate set with 'T' (period = a*b/115200 s, a = 115200/rate, b = 1).
    filter, status, timestamp : the 'F', 'U', 'D' settings (status/timestamp: 8-bit only).
    tick_hz : ticks per second of the 8-bit time stamp.
    reply_timeout_s : how long to wait for a command's reply.
    silence_timeout_s : a streaming glove silent this long is reported and reconnected.
    reconnect : reconnect after a failure (False: report and stop).
    backoff_s : (first, maximum) delay between reconnection attempts; doubles each time.
    rate_error_ppm : drift bound of the clock mapping.
    hold_s : samples with a device time stamp are handed out this much after their arrival, mapped
        with the estimate of that moment (later arrivals can only tighten it); 0 = at once.
    open_timeout_s : how long the first connection keeps asking a glove that does not answer
        (just switched on, a loaded machine), with back-off, before giving up.
    calibration : raw -> model angles for ``to_model`` (default ``Calibration.default`` for the
        sensor count the glove reports).
    low_latency_ms : lower an FTDI adapter's latency timer to this at every connection
        (``set_low_latency``; the outcome is in the ``connected`` event); None = leave it.
    """

    def __init__(
        self,
        port: str | None = None,
        *,
        protocol: str = "8bit",
        mode: str = "stream",
        rate_hz: float = 100.0,
        filter: bool = False,
        status: bool = True,
        timestamp: bool = True,
        tick_hz: int = DEFAULT_TICK_HZ,
        reply_timeout_s: float = 0.3,
        silence_timeout_s: float = 0.1,
        reconnect: bool = True,
        backoff_s: tuple[float, float] = (0.02, 1.0),
        rate_error_ppm: float = 200.0,
        hold_s: float = 0.2,
        calibration: Calibration | None = None,
        low_latency_ms: int | None = 1,
        open_timeout_s: float = 5.0,
    ) -> None:
        if protocol not in ("8bit", "16bit"):
            raise ValueError(f"protocol must be '8bit' or '16bit', got {protocol!r}")
        if mode not in ("stream", "poll") or (mode == "poll" and protocol == "16bit"):
            raise ValueError(f"mode must be 'stream' or (8-bit only) 'poll', got {mode!r}")
        if not 1.0 <= rate_hz <= 200.0:
            raise ValueError(f"rate_hz must be in 1..200, got {rate_hz}")
        self.port = port
        self.protocol, self.mode, self.rate_hz = protocol, mode, float(rate_hz)
        self.filter, self.status, self.timestamp, self.tick_hz = filter, status, timestamp, tick_hz
        self.reply_timeout_s, self.silence_timeout_s = reply_timeout_s, silence_timeout_s
        self.reconnect, self.backoff_s = reconnect, backoff_s
        self.open_timeout_s = float(open_timeout_s)
        self.rate_error_ppm = rate_error_ppm
        self.period_ns = int(round(1e9 * round(BAUDRATE / rate_hz) / BAUDRATE))
        self._n_sensors: int | None = None
        self.calibration = calibration
        self.low_latency_ms = low_latency_ms
        self.latency_timer: tuple[str, str] = ("absent", "")
        self.fmt: LinkFormat | None = None
        self.connections = 0
        self.seq = 0
        self._ser = None
        self._parser: StreamParser | None = None
        self._clock: ClockMapper | None = None
        self._next_attempt = 0.0
        self._backoff = backoff_s[0]
        self._last_rx = 0
        self._link_delay_ns = 0  # the slowest command reply of the last connection
        self._last_dev: int | None = None
        self._last_time_ns: int | None = None
        self._poll_sent: int | None = None
        self._failed = False
        self._pending: list[GloveSample | GloveEvent] = []
        self._held: deque[tuple[GloveSample, int]] = deque()
        self._ready: list[GloveSample] = []
        self._last_out_ns: int | None = None
        self.hold_ns = int(hold_s * 1e9)
        self._fresh = True
        self._silent_since: int | None = None
        self._dev_unwrapped = 0

    @property
    def raw_max(self) -> int:
        return self.fmt.raw_max if self.fmt else raw_max_of(self.protocol)

    @property
    def n_sensors(self) -> int | None:
        return self._n_sensors

    def to_model(self, raw) -> np.ndarray:
        n = len(raw)
        if self.calibration is None or self.calibration.n_sensors != n:
            self.calibration = (self.calibration or Calibration.default(22)).with_sensors(n)
        angles, extras = self.calibration.raw_to_model(raw, self.raw_max)
        return np.concatenate([angles, extras])

    @property
    def connected(self) -> bool:
        return self._ser is not None

    # --- connection ---------------------------------------------------------------------------------
    def open(self) -> list[GloveEvent]:
        """Connect for the first time; raises ``DeviceError`` when that fails.

        A glove that does not answer (or answers garbage while it boots) is asked again with
        doubling pauses for up to ``open_timeout_s``; the error then says how long it tried.
        A port that does not exist, is busy or is not permitted fails at once.
        """
        start = time.monotonic()
        pause, attempts = max(self.backoff_s[0], 0.05), 0
        while True:
            attempts += 1
            try:
                self._connect()
                break
            except DeviceError as e:
                text = str(e)
                retry = "no answer to" in text or "not a CyberGlove reply" in text
                waited = time.monotonic() - start
                if not retry or waited + pause > self.open_timeout_s:
                    if attempts == 1:
                        raise
                    raise DeviceError(
                        f"{text} (tried {attempts} times over {waited:.1f} s)"
                    ) from None
                time.sleep(pause)
                pause = min(pause * 2, 1.0)
        state, note = self.latency_timer
        return [
            GloveEvent(
                time.monotonic_ns(),
                "connected",
                f"{self.port}: {self.n_sensors} sensors, {self.protocol} {self.mode}"
                + (f"; {note}" if state != "absent" else ""),
                detail={
                    "port": str(self.port),
                    "n_sensors": self.n_sensors,
                    "latency_timer": state,
                    "latency_note": note,
                },
            )
        ]

    def _open_port(self):
        import serial

        if self.port is None:
            ports = find_ports()
            if not ports:
                ids = ", ".join(f"{v:04x}:{p:04x}" for v, p in sorted(FTDI_IDS))
                raise DeviceError(
                    f"no CyberGlove found (no FTDI {ids} serial port); give the port, e.g. cyberglove:/dev/ttyUSB0"
                )
            self.port = ports[0]
        try:
            return serial.Serial(
                str(self.port),
                BAUDRATE,
                bytesize=8,
                parity="N",
                stopbits=1,
                timeout=0,
                exclusive=True,
            )
        except serial.SerialException as e:
            code = e.errno
            if code == errno.ENOENT:
                raise DeviceError(f"{self.port}: no such serial port") from None
            if code == errno.EACCES:
                raise DeviceError(
                    f"{self.port}: permission denied (add the user to the 'dialout' group)"
                ) from None
            if code == errno.EBUSY or "lock" in str(e).lower():
                raise DeviceError(
                    f"{self.port}: port is busy (another program has it open)"
                ) from None
            raise DeviceError(f"{self.port}: cannot open serial port: {e}") from None

    def _read_for(self, ser, seconds: float, until: bytes | None = None, nbytes: int = 0) -> bytes:
        buf = bytearray()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            ser.timeout = max(0.0, min(0.01, deadline - time.monotonic()))
            chunk = ser.read(max(1, ser.in_waiting))
            buf += chunk
            if until is not None and until in buf and len(buf) - buf.index(until) >= nbytes:
                break
        return bytes(buf)

    def _transact(self, ser, cmd: bytes, expect: bytes, nbytes: int, what: str) -> bytes:
        sent = time.monotonic_ns()
        ser.write(cmd)
        got = self._read_for(ser, self.reply_timeout_s, expect, nbytes)
        # a reply crosses the same link as the stream: its delay bounds when data can first arrive
        self._link_delay_ns = max(self._link_delay_ns, time.monotonic_ns() - sent)
        i = got.find(expect)
        if i < 0 or len(got) - i < nbytes:
            if not got:
                raise DeviceError(
                    f"{self.port}: no answer to {what} {cmd!r} within {self.reply_timeout_s:.1f} s (is the glove switched on?)"
                )
            raise DeviceError(
                f"{self.port}: answered {got[:24]!r} to {what} {cmd!r}, which is not a CyberGlove reply"
            )
        return got[i : i + nbytes]

    def _connect(self) -> None:
        ser = self._open_port()
        self._link_delay_ns = 0
        if self.low_latency_ms is not None:  # the kernel resets the timer when the adapter replugs
            self.latency_timer = set_low_latency(str(self.port), self.low_latency_ms)
        try:
            ser.write(STOP + b"^c")  # stop a stream left running; then drain
            drained = self._read_for(ser, 0.05)
            if drained and self._parser is not None:  # records still on their way: keep them
                for item in self._parser.feed(drained, time.monotonic_ns()):
                    self._pending.extend(self._handle(item))
            ser.reset_input_buffer()
            reply = self._transact(ser, b"?S", b"?S", 4, "the sensor-count query")
            n = reply[2]
            if n not in (18, 22) or reply[3] != 0:
                raise DeviceError(
                    f"{self.port}: reports {n} sensors (expected 18 or 22); not a supported CyberGlove"
                )
            a = int(round(BAUDRATE / self.rate_hz))
            self._transact(
                ser,
                b"T" + a.to_bytes(2, "big") + (1).to_bytes(2, "big"),
                b"T\0",
                2,
                "the period command",
            )
            self._transact(ser, b"F" + bytes([int(self.filter)]), b"F\0", 2, "the filter command")
            if self.protocol == "8bit":
                self._transact(
                    ser, b"U" + bytes([int(self.status)]), b"U\0", 2, "the status command"
                )
                self._transact(
                    ser, b"D" + bytes([int(self.timestamp)]), b"D\0", 2, "the time-stamp command"
                )
                fmt = LinkFormat("8bit", n, self.timestamp, self.status, self.tick_hz)
            else:
                fmt = LinkFormat("16bit", n)
            if self.mode == "stream":
                ser.write(b"S" if self.protocol == "8bit" else b"1eu1S")
        except BaseException:
            ser.close()
            raise
        same = self.fmt == fmt
        self._ser, self._n_sensors, self.fmt = ser, n, fmt
        self._parser = StreamParser(fmt)
        lat = int(fmt.record_length * 10 * 1e9 / BAUDRATE)
        if not same or self._clock is None:  # else keep the clock: the glove may not have rebooted
            self._clock = ClockMapper(self.rate_error_ppm, known_latency_ns=lat)
            self._last_dev = None
            self._dev_unwrapped = 0
        self._fresh = True
        self._silent_since = None
        # silence is counted from when the first record can arrive: a link that delays the
        # replies by more than the silence timeout (a loaded USB hub, a long transport delay)
        # would otherwise be declared silent, and reconnected, before its first record
        self._last_rx = time.monotonic_ns() + self._link_delay_ns
        self._poll_sent = None
        self._backoff = self.backoff_s[0]

    def _drop(self, kind: str, message: str, now: int) -> list[GloveEvent]:
        lost = 0
        if kind == "disconnected" and self._last_time_ns is not None and self.mode == "stream":
            # samples the glove made after the last one we got, up to now, died in the link
            lost = max(0, int((now - self._last_time_ns) // self.period_ns))
        self._ready.extend(self._release(None))
        partial = self._parser.reset() if self._parser else 0
        try:
            self._ser.close()
        except Exception:
            pass
        self._ser = None
        self._last_time_ns = None
        self._next_attempt = time.monotonic()
        if not self.reconnect:
            self._failed = True
        return [GloveEvent(now, kind, message, lost, {"partial_bytes": partial, "estimated": True})]

    def _try_reconnect(self, timeout_s: float) -> list[GloveEvent]:
        if self._failed:
            time.sleep(timeout_s)
            return []
        wait = self._next_attempt - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, timeout_s))
            if wait > timeout_s:
                return []
        try:
            self._connect()
        except DeviceError as e:
            self._next_attempt = time.monotonic() + self._backoff
            self._backoff = min(self._backoff * 2, self.backoff_s[1])
            return [
                GloveEvent(
                    time.monotonic_ns(),
                    "reconnect_failed",
                    str(e),
                    detail={"retry_in_s": self._backoff},
                )
            ]
        self.connections += 1
        salvaged, self._pending = self._pending, []
        return salvaged + [
            GloveEvent(
                time.monotonic_ns(),
                "reconnected",
                f"{self.port}: {self.n_sensors} sensors",
                detail={"connection": self.connections},
            )
        ]

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.write(STOP)
                self._ser.flush()
            except Exception:
                pass
            self._ser.close()
            self._ser = None

    # --- reading ------------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.05) -> list[GloveSample | GloveEvent]:
        """Read what has arrived (waiting up to ``timeout_s`` for the first byte)."""
        items = self._poll(timeout_s)
        flushed, self._ready = self._ready, []
        released = self._release(time.monotonic_ns()) if self._clock is not None else []
        return flushed + released + items

    def drain(self) -> list[GloveSample]:
        """Every sample still held back (call before ``close``; the daemon does)."""
        flushed, self._ready = self._ready, []
        return flushed + (self._release(None) if self._clock is not None else [])

    def _poll(self, timeout_s: float) -> list[GloveSample | GloveEvent]:
        import serial

        if self._ser is None:
            return self._try_reconnect(timeout_s)
        ser = self._ser
        try:
            if self.mode == "poll":
                self._send_poll()
            ser.timeout = timeout_s
            data = ser.read(1)
            now = time.monotonic_ns()
            if data and ser.in_waiting:
                data += ser.read(ser.in_waiting)
                now = time.monotonic_ns()
        except (serial.SerialException, OSError) as e:
            return self._drop("disconnected", f"{self.port}: {e}", time.monotonic_ns())
        out: list[GloveSample | GloveEvent] = self._pending
        self._pending = []
        if data:
            if self._silent_since is not None:
                out.append(
                    GloveEvent(
                        now,
                        "resumed",
                        f"{self.port}: data again after {(now - self._last_rx) / 1e6:.0f} ms",
                    )
                )
                self._silent_since = None
            self._last_rx = now
            for item in self._parser.feed(data, now):
                out.extend(self._handle(item))
        elif now - self._last_rx > self.silence_timeout_s * 1e9 and (
            self.mode == "stream" or self._poll_sent
        ):
            if (
                self._silent_since is None
            ):  # report at once; keep listening until the back-off says retry
                self._silent_since = now
                self._next_attempt = time.monotonic() + self._backoff
                out.append(
                    GloveEvent(
                        now,
                        "silent",
                        f"{self.port}: no data for {(now - self._last_rx) / 1e6:.0f} ms",
                    )
                )
            elif time.monotonic() >= self._next_attempt:
                out.extend(
                    self._drop("silent_reconnect", f"{self.port}: still silent; reconnecting", now)
                )
        return out

    def _send_poll(self) -> None:
        now = time.monotonic_ns()
        if self._poll_sent is None or now - self._poll_sent >= self.period_ns:
            if self._poll_sent is None:  # the first reply cannot come before the link's delay
                self._last_rx = now + self._link_delay_ns
            self._ser.write(b"G")
            self._poll_sent = now

    def _handle(self, item: Record | ParseEvent) -> list[GloveSample | GloveEvent]:
        if isinstance(item, ParseEvent):
            msg = {
                "resync": f"skipped {item.nbytes} bytes to resynchronise",
                "error_reply": f"glove replied error '{item.code}' ({item.what})",
            }.get(item.kind, item.kind)
            return [
                GloveEvent(
                    item.host_ns, item.kind, msg, detail={"nbytes": item.nbytes, "code": item.code}
                )
            ]
        out: list[GloveSample | GloveEvent] = []
        dev = item.device_time_ns
        if dev is not None:
            wrap = self.fmt.device_wrap_ns
            if self._last_dev is not None:
                step = (dev - self._last_dev) % wrap
                if self._fresh and (step == 0 or step > min(wrap // 2, 60_000_000_000)):
                    self._last_dev = None  # the glove rebooted: a new device clock
                    self._ready.extend(self._release(None))
                    self._clock.reset()
                    return self._handle(item)
                if step == 0 or step > min(wrap // 2, 60_000_000_000):
                    return [
                        GloveEvent(
                            item.host_ns,
                            "bad_record",
                            "time stamp not after the previous one; record dropped",
                            detail={"device_ns": dev},
                        )
                    ]
                self._dev_unwrapped += step
                missing = int(round(step / self.period_ns)) - 1
                if missing > 0 and self.mode == "stream":
                    out.append(
                        GloveEvent(
                            item.host_ns,
                            "gap",
                            f"{missing} samples missing",
                            missing,
                            {"device_ns": dev},
                        )
                    )
            else:
                self._dev_unwrapped = dev
            self._last_dev = dev
            self._fresh = False
            t = self._clock.update(item.host_ns, self._dev_unwrapped)
        elif self.mode == "poll" and self._poll_sent is not None:
            t = (self._poll_sent + item.host_ns) // 2
        else:
            t = item.host_ns - self._clock.known_latency_ns
        self._last_time_ns = t
        s = GloveSample(
            item.host_ns,
            t,
            dev,
            self.seq,
            item.raw,
            self.fmt.raw_max,
            item.status,
            self.connections,
        )
        self.seq += 1
        if dev is not None:  # held back briefly, then re-mapped with the tighter later estimate
            self._held.append((s, self._dev_unwrapped))
        else:
            out.append(s)
        return out

    def _release(self, now: int | None) -> list[GloveSample]:
        """Samples held for ``hold_s`` (all of them if ``now`` is None), with their final times."""
        out = []
        lat = self._clock.known_latency_ns if self._clock else 0
        while self._held and (now is None or self._held[0][0].host_ns <= now - self.hold_ns):
            s, d = self._held.popleft()
            t = min(self._clock.map(d), s.host_ns - lat, s.time_ns)
            if self._last_out_ns is not None and t <= self._last_out_ns:
                t = self._last_out_ns + 1000  # keep the mapped times strictly increasing
            s.time_ns = self._last_out_ns = t
            out.append(s)
        return out
