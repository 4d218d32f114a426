"""The CyberGlove driver against the emulator through a real pty (no mocks), and bad ports."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty

import numpy as np
import pytest
from conftest import shared_subdir
from test_glove_map import load_libras

from dbtools import glovemap as gm
from dbtools.errors import DeviceError
from glove.calibration import Calibration
from glove.cyberglove import CyberGlove
from glove.emulator import GloveEmulator
from glove.faults import Faults
from glove.samples import GloveSample


def _collect(g, seconds, until=None):
    samples, events = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for it in g.poll(0.02):
            (samples if isinstance(it, GloveSample) else events).append(it)
        if until and until(samples, events):
            break
    samples += g.drain()
    return samples, events


class _Playback:
    """Pose source playing model poses at ``rate_hz``."""

    def __init__(self, angles, extras, rate_hz=100.0):
        self.a, self.e, self.rate = angles, extras, rate_hz

    def __call__(self, t_ns):
        k = min(int(t_ns * self.rate // 1_000_000_000), len(self.a) - 1)
        return self.a[k], self.e[k]


@pytest.fixture(scope="module")
def libras(shared_data):
    return load_libras(shared_subdir(shared_data, "libras-cyberglove"))


@pytest.mark.parametrize("protocol,n", [("8bit", 22), ("16bit", 22), ("8bit", 18), ("16bit", 18)])
def test_libras_round_trip_through_pty(libras, protocol, n):
    """LIBRAS angles -> inverse calibration -> emulator -> pty -> driver -> calibration.

    Every 10th of the 3,100 samples at 200 Hz (the full set at 100 Hz: bench/bench_glove_libras.py).
    """
    s_all = libras[::10]
    a, e = gm.sensor22_to_model(s_all)
    cal = Calibration.spanning(libras).with_sensors(n)  # the data's own sign convention
    rate = 200.0
    with GloveEmulator(_Playback(a, e, rate), n_sensors=n, calibration=cal) as emu:
        g = CyberGlove(str(emu.path), protocol=protocol, rate_hz=rate)
        g.open()
        samples, events = _collect(g, len(a) / rate + 0.4)
        g.close()
    assert not [ev for ev in events if ev.kind in ("gap", "resync", "bad_record")]
    truth = emu.truth
    t_by_dev = dict(zip(truth.device_ns, truth.t_ns, strict=True))
    raw_max = 254 if protocol == "8bit" else 4094
    q = cal.quantisation_rad(raw_max)
    seen = set()
    for smp in samples:
        k = int((t_by_dev[smp.device_ns] - emu.t0_ns) * rate // 1_000_000_000)
        if k >= len(a):
            continue
        seen.add(k)
        sens = cal.sensor_angles((smp.raw - 1.0) / (raw_max - 1.0))
        true_sens = s_all[k] if n == 22 else s_all[k][list(gm.SENSOR18_IN_22)]
        assert np.all(np.abs(sens - true_sens) <= q + 1e-9)
        if n == 22:
            got, _ = cal.raw_to_model(smp.raw, raw_max)
            assert np.max(np.abs(got - a[k])) <= 2 * q.max() + 1e-9
    assert len(seen) > 0.9 * len(a)
    assert [x.seq for x in samples] == list(range(len(samples)))
    err = np.array([x.time_ns - t_by_dev[x.device_ns] for x in samples[20:]]) / 1e6
    assert np.percentile(np.abs(err), 90) < 3.0


def test_poll_mode_and_status():
    with GloveEmulator(n_sensors=18) as emu:
        g = CyberGlove(str(emu.path), mode="poll", rate_hz=50)
        g.open()
        samples, _ = _collect(g, 0.5)
        g.close()
    assert len(samples) > 10
    assert all(s.status & 1 for s in samples)
    assert any(c.startswith(b"G") for c in emu.commands_seen)


def test_unplug_replug_and_silence_detected():
    with GloveEmulator(faults=Faults()) as emu:
        g = CyberGlove(str(emu.path))
        g.open()
        _collect(g, 0.3)
        t_unplug = time.monotonic_ns()
        emu.unplug(0.3)
        s, ev = _collect(
            g, 3.0, until=lambda s, e: any(x.kind == "reconnected" for x in e) and len(s) > 20
        )
        kinds = [x.kind for x in ev]
        assert "disconnected" in kinds or "silent" in kinds
        first = next(x for x in ev if x.kind in ("disconnected", "silent"))
        assert (
            first.host_ns - t_unplug < 100_000_000 + 20_000_000
        )  # within ~100 ms (+ the emulator's drain)
        assert "reconnected" in kinds and len(s) > 20
        assert s[-1].connection == 1
        # a glove that goes silent without being unplugged
        t_stall = time.monotonic_ns()
        emu.stall(0.5)
        s2, ev2 = _collect(
            g, 3.0, until=lambda s, e: any(x.kind == "reconnected" for x in e) and len(s) > 5
        )
        silent = [x for x in ev2 if x.kind == "silent"]
        assert silent and silent[0].host_ns - t_stall < 150_000_000
        assert any(x.kind == "reconnected" for x in ev2) and len(s2) > 5
        g.close()


@pytest.mark.parametrize("mode", ["stream", "poll"])
def test_slow_link_is_not_declared_silent_before_its_first_record(mode):
    """A link delaying every byte by 2x the silence timeout: the first record after a
    (re)connection comes 200 ms after the stream starts. That is not silence: the driver
    counts silence from when data can first arrive (the command replies' delay), so one
    stall costs one reconnection, not a cycle of them (each losing the samples sent while
    it reconnects)."""
    with GloveEmulator(faults=Faults(latency_ms=200.0)) as emu:
        g = CyberGlove(str(emu.path), mode=mode, rate_hz=50 if mode == "poll" else 100)
        g.open()
        s0, ev0 = _collect(g, 1.0)
        assert len(s0) > 20 and not [e.kind for e in ev0 if e.kind != "connected"], ev0
        emu.stall(0.4)
        s, ev = _collect(g, 3.0)
        t_end = time.monotonic_ns()
        g.close()
    kinds = [e.kind for e in ev]
    assert kinds.count("reconnected") == 1, kinds
    after = kinds[kinds.index("reconnected") + 1 :]
    assert "silent" not in after and "silent_reconnect" not in after, kinds
    # and from the reconnection on the samples flow at the glove's rate
    t_back = next(e.host_ns for e in ev if e.kind == "reconnected")
    rate = 50 if mode == "poll" else 100
    late = [x for x in s if x.host_ns > t_back]
    assert len(late) >= 0.8 * rate * ((t_end - t_back) / 1e9 - 0.3), (len(late), t_end - t_back)


def test_no_such_port():
    with pytest.raises(DeviceError, match="no such serial port"):
        CyberGlove("/dev/does-not-exist-glove").open()


def test_nothing_answers():
    m, s = os.openpty()
    tty.setraw(s)
    try:
        with pytest.raises(DeviceError, match="no answer"):
            CyberGlove(os.ttyname(s), reply_timeout_s=0.2).open()
    finally:
        os.close(m)
        os.close(s)


def test_something_else_answers():
    m, s = os.openpty()
    tty.setraw(s)
    stop = threading.Event()

    def modem():
        while not stop.is_set():
            try:
                if os.read(m, 100):
                    os.write(m, b"OK\r\n")
            except OSError:
                return

    th = threading.Thread(target=modem, daemon=True)
    th.start()
    try:
        with pytest.raises(DeviceError, match="not a CyberGlove reply"):
            CyberGlove(os.ttyname(s), reply_timeout_s=0.2).open()
    finally:
        stop.set()
        os.close(s)
        os.close(m)


def test_permission_denied():
    """A port the user may not open (root: run the child without the DAC-override capabilities)."""
    import shutil

    m, s = os.openpty()
    path = os.ttyname(s)
    os.chmod(path, 0o000)
    cmd = [
        sys.executable,
        "-c",
        f"from glove.cyberglove import CyberGlove; CyberGlove({path!r}).open()",
    ]
    if os.geteuid() == 0:
        if not shutil.which("setpriv"):
            os.close(m)
            os.close(s)
            pytest.skip("running as root without setpriv: cannot make a port unreadable")
        cmd = ["setpriv", "--bounding-set=-dac_override,-dac_read_search", *cmd]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        os.close(m)
        os.close(s)
    assert r.returncode != 0
    assert "permission denied" in r.stderr, r.stderr[-500:]


def test_set_low_latency_sets_reports_absent_and_explains_failure(tmp_path):
    from glove.cyberglove import set_low_latency

    knob = str(tmp_path / "{name}" / "latency_timer")
    (tmp_path / "ttyUSB7").mkdir()
    (tmp_path / "ttyUSB7" / "latency_timer").write_text("16\n")
    state, note = set_low_latency("/dev/ttyUSB7", 1, knob=knob)
    assert state == "set" and "16 -> 1 ms" in note
    assert (tmp_path / "ttyUSB7" / "latency_timer").read_text() == "1"
    assert set_low_latency("/dev/ttyUSB8", 1, knob=knob)[0] == "absent"
    (tmp_path / "ttyUSB9" / "latency_timer").mkdir(parents=True)  # unreadable as a file
    state, note = set_low_latency("/dev/ttyUSB9", 1, knob=knob)
    assert state == "failed" and "udev rule" in note and "\n" not in note
