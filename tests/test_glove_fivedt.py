"""glove.fivedt: product-id decoding, report decoding, the driver against a fake hidapi device."""

from __future__ import annotations

import numpy as np
import pytest

from glove.daemon import GloveDaemon
from glove.fivedt import FiveDTGlove, FiveDTModel, MinMaxCalibration, decode_report, encode_report
from glove.samples import GloveSample

# a report recorded from the byte layout: 16 big-endian int16; channel k = 100*(k+1) + 7
RECORDED = bytes.fromhex(
    "006b00cf0133019701fb025f02c30327038b03ef045304b7051b057f05e30647"
) + bytes(32)


def test_product_ids():
    assert FiveDTModel.from_pid(0x0000) == FiveDTModel(0x0000, 14, False, None)
    assert FiveDTModel.from_pid(0x0011) == FiveDTModel(0x0011, 5, True, None)
    m = FiveDTModel.from_pid(0x0016)
    assert (m.n_sensors, m.left, m.wireless) == (5, False, "B")
    assert FiveDTModel.from_pid(0x0002).wireless == "A"


def test_decode_recorded_report():
    assert len(RECORDED) == 64
    v14 = decode_report(RECORDED, FiveDTModel.from_pid(0))
    np.testing.assert_allclose(v14 * 4096, [100 * (k + 1) + 7 for k in range(14)])
    v5 = decode_report(RECORDED, FiveDTModel.from_pid(0x10))
    np.testing.assert_allclose(v5 * 4096, [107, 407, 707, 1007, 1307])
    with pytest.raises(ValueError, match="64"):
        decode_report(RECORDED[:40], FiveDTModel.from_pid(0))


def test_encode_decode_round_trip_negative_values():
    m = FiveDTModel.from_pid(0)
    v = np.linspace(-0.5, 0.9, 14)
    np.testing.assert_allclose(decode_report(encode_report(v, m), m), np.rint(v * 4096) / 4096)


class FakeHid:
    """hidapi's device interface: read(n, timeout_ms) -> list[int]; a scripted list of reports."""

    def __init__(self, reports):
        self.reports = list(reports)
        self.calls = []

    def read(self, n, timeout_ms=0):
        self.calls.append((n, timeout_ms))
        if not self.reports:
            return []
        r = self.reports.pop(0)
        if isinstance(r, Exception):
            raise r
        return list(r)


def test_driver_with_fake_device_and_minmax():
    m = FiveDTModel.from_pid(0x0001)
    open_hand = np.full(14, 0.1)
    fist = np.full(14, 0.6)
    reps = [
        encode_report(open_hand, m),
        encode_report(fist, m),
        b"\x00" * 10,
        encode_report(0.5 * (open_hand + fist), m),
        OSError("read error"),
    ]
    dev = FakeHid(reps)
    g = FiveDTGlove(dev, product_id=0x0001)
    items = []
    GloveDaemon(g, items.append, poll_timeout_s=0.01).run(duration_s=0.2)
    samples = [i for i in items if isinstance(i, GloveSample)]
    kinds = [i.kind for i in items if not isinstance(i, GloveSample)]
    assert len(samples) == 3 and [s.seq for s in samples] == [0, 1, 2]
    assert "bad_record" in kinds and "disconnected" in kinds and kinds[0] == "connected"
    assert dev.calls[0] == (64, 10)
    cal: MinMaxCalibration = g.cal
    np.testing.assert_allclose(cal.normalise(0.5 * (open_hand + fist)), 0.5, atol=1e-3)
    a_open, a_mid, a_fist = (cal.to_model(v) for v in (open_hand, 0.5 * (open_hand + fist), fist))
    assert a_fist.sum() > a_mid.sum() > a_open.sum()


def test_no_glove_is_a_clear_error():
    from dbtools.errors import DeviceError

    pytest.importorskip("hid")
    with pytest.raises(DeviceError, match="no 5DT glove"):
        FiveDTGlove().open()
