"""More mutation tests for ``sync.pipeline._lowpass`` (the glove's band limit, 1701e7d /
c2520f7), beside the brute-force comparison of ``tests/test_mut_sync_new.py``."""

from __future__ import annotations

import numpy as np
import pytest

from sync.pipeline import _lowpass


def test_a_step_of_exactly_max_gap_is_bridged():
    """ "never across a gap longer than max_gap_ns": a step equal to it is no gap.  A step
    40 ms in a 10 ms series: at max_gap 40 ms the two sides are smoothed together (the value
    next to the step moves towards the other side), at 39.999999 ms they are fitted apart
    (a side that is constant stays exactly constant)."""
    t = np.r_[np.arange(10) * 10e6, 130e6 + np.arange(10) * 10e6]  # one step of 40 ms
    x = np.r_[np.zeros(10), np.ones(10)]
    apart = _lowpass(t, x, 15e6, 40e6 - 1)
    assert np.allclose(apart, x, rtol=0, atol=1e-12)
    together = _lowpass(t, x, 15e6, 40e6)
    assert 0.01 < together[9] < 0.5 and 0.5 < together[10] < 0.99
    assert np.allclose(together[[0, -1]], [0.0, 1.0], atol=1e-3)


def test_short_series_uses_every_neighbour_within_3_sigma():
    """Four samples 10 ms apart at sigma 20 ms: every pair is within 3 sigma, the first and last
    too (u = 1.5, weight 0.32); the smoothed first sample is the weighted line through all
    four, evaluated at it (solved here with numpy's weighted least squares)."""
    t = np.array([0.0, 10e6, 20e6, 30e6])
    x = np.array([0.0, 1.0, -1.0, 2.0])
    got = _lowpass(t, x, 20e6, 40e6)
    for i in range(4):
        u = (t - t[i]) / 20e6
        sw = np.sqrt(np.exp(-0.5 * u * u))
        a = np.stack([np.ones(4), u], 1) * sw[:, None]
        want = np.linalg.lstsq(a, x * sw, rcond=None)[0][0]
        assert got[i] == pytest.approx(want, abs=1e-12), i


def test_samples_with_one_stamp_get_their_mean():
    """Three samples with the same stamp, alone in their segment: no line through them is
    defined (all at u = 0), so each gets their mean; the lone sample after the gap its value."""
    t = np.array([0.0, 0.0, 0.0, 100e6])
    got = _lowpass(t, np.array([1.0, 2.0, 6.0, 5.0]), 8.8e6, 40e6)
    assert np.allclose(got, [3.0, 3.0, 3.0, 5.0], rtol=0, atol=1e-12)
    two = _lowpass(t, np.array([[1.0, 10.0], [2.0, 20.0], [6.0, 60.0], [5.0, 50.0]]), 8.8e6, 40e6)
    assert np.allclose(two, [[3.0, 30.0]] * 3 + [[5.0, 50.0]], rtol=0, atol=1e-12)
