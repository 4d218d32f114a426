"""Passive device-clock -> host-clock mapping (Olson 2010, "A passive solution to the sensor
synchronization problem"; the minimum-offset estimator with bounded drift).

Every sample that arrives gives an upper bound on the offset ``host - device``:
``host_receive - device_time >= offset + transport latency``.  The estimator keeps
the lowest such bound, and lets it rise by at most ``rate_error`` x (device time
elapsed), the largest drift the two clocks may have.  So latency jitter (the
FTDI latency timer, a busy host) only ever delays arrivals and never enters the
mapped times, as long as some samples arrive with close to the minimum latency
now and then.

On top of that (``skew_window_s`` > 0) the relative clock rate is estimated by
the linear-programming skew estimator of Moon, Skelly & Towsley (1999): the
line that lies below every (device time, host - device) point of the last
``skew_window_s`` seconds (per-bin minima) with the smallest total distance to
them.  The mapped offset is the lower of Olson's bound and that line, so a
known drift no longer has to be covered by the ``rate_error`` allowance.  A
fixed latency is invisible to any passive method: give what is
known of it (the record's transmission time at the baud rate) as
``known_latency_ns``.
"""

from __future__ import annotations


class ClockMapper:
    """Map device time stamps (ns, possibly wrapping) onto the host monotonic clock (ns).

    Parameters
    ----------
    rate_error_ppm : the bound on the relative drift between the two clocks.
    wrap_ns : the device clock's wrap period (None: no wrap).
    known_latency_ns : fixed part of the transport latency, subtracted from arrivals.
    reset_jump_ns : a device time that jumps back by more than this (after unwrapping), or forward
        by more than this, resets the estimator (device rebooted / replugged).
    """

    def __init__(
        self,
        rate_error_ppm: float = 200.0,
        wrap_ns: int | None = None,
        known_latency_ns: int = 0,
        reset_jump_ns: int = 10_000_000_000,
        skew_window_s: float = 60.0,
        skew_bin_s: float = 0.25,
    ) -> None:
        if rate_error_ppm < 0:
            raise ValueError("rate_error_ppm must be >= 0")
        self.rate_error = rate_error_ppm * 1e-6
        self.wrap_ns = wrap_ns
        self.known_latency_ns = int(known_latency_ns)
        self.reset_jump_ns = int(reset_jump_ns)
        self.resets = 0
        self.skew_window_ns = int(skew_window_s * 1e9)
        self.skew_bin_ns = max(1, int(skew_bin_s * 1e9))
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (after a reconnect: the device clock may have restarted)."""
        self._offset: float | None = None
        self._last_dev: int | None = None
        self._wraps = 0
        self._bins: list[list[float]] = []  # [bin index, device ns, min obs]
        self._line: tuple[float, float, float] | None = None  # (d0, offset at d0, rate)

    @property
    def offset_ns(self) -> float | None:
        """Current estimate of ``host - device`` (ns), None before the first sample."""
        return self._offset

    def unwrap(self, device_ns: int) -> int:
        d = int(device_ns)
        if self.wrap_ns and self._last_dev is not None:
            d += self._wraps * self.wrap_ns
            if d < self._last_dev - self.wrap_ns // 2:
                self._wraps += 1
                d += self.wrap_ns
        return d

    def update(self, host_ns: int, device_ns: int) -> int:
        """Feed one arrival; returns the sample's time on the host clock (ns)."""
        d = self.unwrap(device_ns)
        obs = float(host_ns - self.known_latency_ns - d)
        if self._offset is not None and self._last_dev is not None:
            dd = d - self._last_dev
            if dd < -self.reset_jump_ns or dd > self.reset_jump_ns:
                self.resets += 1
                self.reset()
                d = int(device_ns)
        if self._offset is None or self._last_dev is None:
            self._offset = obs
        else:
            dd = max(0, d - self._last_dev)
            self._offset = min(obs, self._offset + self.rate_error * dd)
        self._last_dev = max(d, self._last_dev) if self._last_dev is not None else d
        off = self._offset
        if self.skew_window_ns > 0:
            self._add_bin(d, obs)
            if self._line is not None:
                d0, o0, r = self._line
                off = min(off, o0 + r * (d - d0))
        return int(round(d + off))

    def _add_bin(self, d: int, obs: float) -> None:
        b = d // self.skew_bin_ns
        if self._bins and self._bins[-1][0] == b:
            if obs < self._bins[-1][2]:
                self._bins[-1][1:] = [d, obs]
            return
        if self._bins:  # a bin was completed: refit the skew line
            self._fit_line()
        self._bins.append([b, d, obs])
        while self._bins and d - self._bins[0][1] > self.skew_window_ns:
            self._bins.pop(0)

    def _fit_line(self) -> None:
        import numpy as np

        if len(self._bins) < 8 or self._bins[-1][1] - self._bins[0][1] < 2e9:
            self._line = None
            return
        pts = np.array([(x[1], x[2]) for x in self._bins], dtype=np.float64)
        d0 = pts[-1, 0]
        x, y = pts[:, 0] - d0, pts[:, 1]
        rates = np.linspace(-self.rate_error, self.rate_error, 81)
        # for each rate, the highest line of that slope below every point, and its mean distance
        m = np.min(y[None, :] - rates[:, None] * x[None, :], axis=1)
        cost = np.mean(y[None, :] - (m[:, None] + rates[:, None] * x[None, :]), axis=1)
        k = int(np.argmin(cost))
        self._line = (d0, float(m[k]), float(rates[k]))

    def map(self, device_ns: int) -> int:
        """Map an (unwrapped) device time with the current estimate, without updating it.

        Used to re-map samples held back for a moment: later arrivals have tightened the bound.
        """
        if self._offset is None:
            raise ValueError("no clock estimate yet")
        d = int(device_ns)
        off = self._offset
        if self._line is not None:
            d0, o0, r = self._line
            off = min(off, o0 + r * (d - d0))
        return int(round(d + off))
