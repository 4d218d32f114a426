"""Transition windows, edge directions, the four-unit rejection and long-session event times,
each against an answer worked out by hand (mutation tests)."""

from __future__ import annotations

import numpy as np
import pytest

from sync.clockfit import ClockModel
from sync.events import Gesture
from sync.refine import RefineParams, TimingEvent, _direction, robust_clock_fit, transition_windows

DT = 10_000_000  # 100 Hz glove


def _steps():
    """Openness 0 until 1 s, 1 from 1 s to 3 s, 0 after: one opening and one closing step."""
    t = np.arange(500) * float(DT)
    s = ((t >= 1e9) & (t < 3e9)).astype(np.float64)
    return t, s


def test_transition_windows_of_two_steps_to_the_sample():
    """At 100 Hz the smoothing is a 5-sample box (50 ms), so a step at sample i0 becomes a ramp
    over samples i0-2 .. i0+2 and its central-difference rate is non-zero (and above min_rate)
    on samples i0-3 .. i0+2: a window from t[i0-3] - pad to t[i0+2] + pad, change 1."""
    t, s = _steps()
    pad = RefineParams().pad_s * 1e9
    w = transition_windows(t, s)
    assert len(w) == 2
    for (w0, w1, change), i0 in zip(w, (100, 300), strict=True):
        assert w0 == pytest.approx(t[i0 - 3] - pad, abs=1.0)
        assert w1 == pytest.approx(t[i0 + 2] + pad, abs=1.0)
        assert change == pytest.approx(1.0)


def test_transition_window_moving_from_the_first_sample():
    """A step two samples into the recording: the movement starts at sample 0, the window at
    t[0] - pad; a step two samples before the end: it ends at the last sample."""
    pad = RefineParams().pad_s * 1e9
    t = np.arange(200) * float(DT)
    up = (np.arange(200) >= 2).astype(np.float64)  # moving on samples 0 .. 4 (i0 - 3 clipped)
    (w,) = transition_windows(t, up)
    assert w[0] == pytest.approx(t[0] - pad, abs=1.0)
    assert w[1] == pytest.approx(t[4] + pad, abs=1.0)
    down = (np.arange(200) < 198).astype(np.float64)  # moving on samples 195 .. 199
    (w,) = transition_windows(t, down)
    assert w[0] == pytest.approx(t[195] - pad, abs=1.0)
    assert w[1] == pytest.approx(t[199] + pad, abs=1.0)


def test_edge_direction_of_each_window():
    t, s = _steps()
    (a0, a1, _), (b0, b1, _) = transition_windows(t, s)
    assert _direction(t, s, a0, a1) == "rise"
    assert _direction(t, s, b0, b1) == "fall"
    assert _direction(t, 1.0 - s, a0, a1) == "fall"
    assert _direction(t, s, 0.0, 0.5 * DT) == ""  # one sample: no direction


def test_four_events_one_outlier_rejected():
    """Four single events on offset 2 ms + 50 ppm, the third 40 ms off: the Theil-Sen start
    (median of six pairwise slopes: three exact, two above, one below) is the true line, the
    outlier is beyond 5 ms and rejected, and the line through the other three is exact."""
    c = ClockModel(2e6, 50.0, 0.0)
    ev = [TimingEvent(s * 1e9, c.offset_at(s * 1e9), 0.99, 1.0) for s in (0.0, 10.0, 20.0, 30.0)]
    ev[2].offset_ns += 40e6
    fit = robust_clock_fit(ev, 0.0)
    assert [e.inlier for e in ev] == [True, True, False, True]
    assert fit.clock.offset_ns == pytest.approx(2e6, abs=1e-3)
    assert fit.clock.drift_ppm == pytest.approx(50.0, abs=1e-9)


def test_gesture_times_exact_an_hour_into_a_session():
    """Event times late in a long session keep the microsecond (seconds are ns / 1e9)."""
    h = 3600e9
    g = Gesture("glove", (h, h + 1e9), (h + 2e9, h + 3e9), (h + 4e9, h + 5e9), h + 1.5e9, h + 3.5e9)
    assert g.to_dict(origin_ns=-0.25e9) == {
        "stream": "glove",
        "fist1_s": [3600.25, 3601.25],
        "open_s": [3602.25, 3603.25],
        "fist2_s": [3604.25, 3605.25],
        "rise_s": 3601.75,
        "fall_s": 3603.75,
    }
