"""What glove drivers hand out: samples and events (plain dataclasses, no driver objects)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class GloveSample:
    """One glove reading.

    Attributes
    ----------
    host_ns : host monotonic time at which the sample's last byte / report was read, ns.
    time_ns : best estimate of the sampling instant on the host clock, ns (the device time
        stamp mapped through ``glove.clock.ClockMapper``, or ``host_ns`` without one).
    device_ns : the device's own time stamp, ns on the device clock (None if the link has none).
    seq : sequence number given by the driver (consecutive over the whole run, reconnects included).
    raw : (n_sensors,) uint16 raw counts.
    raw_max : full-scale count of the link (254 for 8-bit CyberGlove, 4094 for 16-bit, ...).
    status : the status byte (CyberGlove 'U'), or None.
    connection : how many times the driver (re)connected before this sample (0 = first).
    """

    host_ns: int
    time_ns: int
    device_ns: int | None
    seq: int
    raw: np.ndarray
    raw_max: int
    status: int | None = None
    connection: int = 0


@dataclass
class GloveEvent:
    """Something that happened on the link.

    ``kind``: ``connected``, ``reconnected``, ``disconnected``, ``silent``, ``resumed``,
    ``silent_reconnect``, ``reconnect_failed``,
    ``resync`` (garbage skipped), ``error_reply``, ``bad_record``, ``gap`` (samples missing
    between two received ones, counted from the device time stamps), ``stopped``.
    ``lost`` is how many samples this event accounts for (``gap``, and the estimate for a
    ``disconnected``).
    """

    host_ns: int
    kind: str
    message: str = ""
    lost: int = 0
    detail: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "host_ns": self.host_ns,
            "kind": self.kind,
            "message": self.message,
            "lost": self.lost,
            **{k: v for k, v in self.detail.items()},
        }
