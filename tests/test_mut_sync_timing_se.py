"""``sync.refine._timing_se`` at its edges: which frames of a span count, glove gaps, and the
glove series' ends (mutation tests; the value itself is checked against the scatter of fitted
shifts in test_sync_signal_se.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sync.clockfit import OpennessMap
from sync.refine import _timing_se

H = OpennessMap(np.array([0.0, 1.0]), np.array([0.0, 1.0]))
DQ = 2e6  # the shift _timing_se differentiates over (ns)


def _glove(t0=0.0, t1=4e9, step=10e6, gap=None):
    t = np.arange(t0, t1 + 1, step)
    if gap is not None:
        t = t[(t <= gap[0]) | (t >= gap[1])]
    return t, 0.5 + 0.5 * np.sin(2 * np.pi * t / 1.3e9)


def _camera(t, seed=0):
    g = 0.5 + 0.5 * np.sin(2 * np.pi * t / 1.3e9)
    return 0.8 * g + 0.1 + 0.01 * np.random.default_rng(seed).standard_normal(len(t))


def test_span_ends_are_inclusive_and_eight_frames_are_enough():
    tg, go = _glove()
    tc = 1e9 + np.arange(12) * 33_333_333.0
    co = _camera(tc)
    # exactly eight frames, the first at the span's start and the last at its end
    se8 = _timing_se(tc, co, tg, go, (tc[2], tc[9]), 0.0, 0.0, H, None)
    assert np.isfinite(se8) and se8 > 0
    # seven: too few for a shift, a gain and a level with a residual to judge them by
    assert np.isnan(_timing_se(tc, co, tg, go, (tc[2], tc[8]), 0.0, 0.0, H, None))
    assert np.isnan(_timing_se(tc, co, tg, go, (tc[3], tc[9]), 0.0, 0.0, H, None))


def test_frames_whose_glove_reading_falls_in_a_gap_do_not_count():
    gap = (1.6e9, 1.9e9)  # 300 ms without glove samples, longer than the 100 ms allowed
    tg, go = _glove(gap=gap)
    tc = 1e9 + np.arange(40) * 33_333_333.0
    co = _camera(tc, seed=1)
    got = _timing_se(tc, co, tg, go, (tc[0], tc[-1]), 0.0, 0.0, H, 100e6)
    # the same frames with those whose reading or its +-DQ neighbours lie in the gap left out
    # by hand, and no gap handling: the glove is continuous everywhere else
    near = (tc + DQ > gap[0]) & (tc - DQ < gap[1])
    assert near.sum() >= 8
    ref = _timing_se(tc, np.where(near, np.nan, co), tg, go, (tc[0], tc[-1]), 0.0, 0.0, H, None)
    assert np.isfinite(got) and got == ref
    across = _timing_se(tc, co, tg, go, (tc[0], tc[-1]), 0.0, 0.0, H, None)
    assert across != got  # interpolating across the gap uses frames the glove never saw


def test_a_span_starting_at_the_glove_series_start_still_has_an_error():
    # the first frames' reading DQ earlier lies before the glove's first sample: those frames
    # drop out, the rest give a finite error
    tg, go = _glove(t0=1e9)
    tc = 1e9 + np.arange(20) * 33_333_333.0
    co = _camera(tc, seed=2)
    se = _timing_se(tc, co, tg, go, (tc[0], tc[-1]), 0.0, 0.0, H, None)
    ref = _timing_se(tc[1:], co[1:], tg, go, (tc[1], tc[-1]), 0.0, 0.0, H, None)
    assert np.isfinite(se) and se == ref


def test_known_answer_of_the_docstring_formula():
    # a quadratic glove openness sampled every 1 ms and frames on whole milliseconds: the
    # interpolation and the +-DQ central difference are exact, so the error is the docstring's
    # s / sqrt(sum (dp/dt - mean)^2) with s on n - 3 degrees of freedom, computed here with
    # np.polyfit and the quadratic's own derivative
    tg = np.arange(0.0, 3e9 + 1, 1e6)
    u = tg / 3e9
    go = 0.1 + 0.8 * u * u
    tc = 1e9 + np.arange(24) * 33e6
    uc = tc / 3e9
    g = 0.1 + 0.8 * uc * uc
    c = 0.7 * g + 0.05 + 0.01 * np.random.default_rng(3).standard_normal(len(tc))
    got = _timing_se(tc, c, tg, go, (tc[0], tc[-1]), 0.0, 0.0, H, None)
    gain, level = np.polyfit(g, c, 1)
    res = c - (gain * g + level)
    slope = gain * 1.6 * uc / 3e9  # d prediction / d shift, per ns
    want = np.sqrt(np.sum(res**2) / (len(tc) - 3) / np.sum((slope - slope.mean()) ** 2))
    assert got == pytest.approx(want, rel=1e-6)


def test_a_glove_that_does_not_move_gives_no_error():
    tg = np.arange(0.0, 3e9 + 1, 10e6)
    tc = 1e9 + np.arange(24) * 33e6
    c = 0.5 + 0.01 * np.random.default_rng(4).standard_normal(len(tc))
    assert np.isnan(_timing_se(tc, c, tg, np.full(len(tg), 0.4), (tc[0], tc[-1]), 0, 0, H, None))
