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


def _timer(fail_pair_at=()):
    """A stand-in for event_offsets' correlation timer: a pair fit (no map given) returns an
    increasing map at the guess; an edge timed with that map returns offset 1000 + c0 / 1e6."""
    from types import SimpleNamespace

    gesture_map = SimpleNamespace(increasing=True)
    calls = []

    def timed(c0, c1, guess, fixed):
        calls.append((c0, c1, fixed is None))
        if fixed is None:
            if c0 in fail_pair_at:
                return None
            return SimpleNamespace(offset_ns=guess, r=0.97, map=gesture_map)
        assert fixed is gesture_map
        return SimpleNamespace(offset_ns=1000.0 + c0 / 1e6, r=0.98, map=fixed)

    return timed, calls


def _edges(spec):
    """Events and spans from (edge, window index, camera start s, camera end s)."""
    ev = [TimingEvent(0.5 * (a + b) * 1e9, 7.0, 0.9, 1.0, edge=e) for e, _, a, b in spec]
    spans = [((a * 1e9, b * 1e9), i) for _, i, a, b in spec]
    return ev, spans


def test_gestures_are_an_opening_then_a_closing_in_neighbouring_windows():
    """Rise+fall in windows 0, 1 (held 2 s): gesture 0; fall+rise (2, 3): no gesture; rise+fall
    in windows 4, 6 (not neighbours): none; rise+fall (7, 8) held 7 s (> max_hold_s 6): none;
    rise+fall (9, 10) and (11, 12): gestures 1 and 2. Grouped edges are timed again with the gesture's map."""
    from sync.refine import _time_gestures

    ev, spans = _edges(
        [
            ("rise", 0, 1.0, 2.0),
            ("fall", 1, 4.0, 5.0),
            ("fall", 2, 8.0, 9.0),
            ("rise", 3, 10.0, 11.0),
            ("rise", 4, 14.0, 15.0),
            ("fall", 6, 16.0, 17.0),
            ("rise", 7, 20.0, 21.0),
            ("fall", 8, 28.0, 29.0),
            ("rise", 9, 32.0, 33.0),
            ("fall", 10, 35.0, 36.0),
            ("rise", 11, 40.0, 41.0),
            ("fall", 12, 42.0, 43.0),
        ]
    )
    timed, calls = _timer()
    _time_gestures(ev, spans, timed, RefineParams())
    assert [e.group for e in ev] == [0, 0, None, None, None, None, None, None, 1, 1, 2, 2]
    assert [e.offset_ns for e in ev] == [2000, 5000, 7, 7, 7, 7, 7, 7, 33000, 36000, 41000, 43000]
    assert [e.r for e in ev] == [0.98, 0.98] + [0.9] * 6 + [0.98] * 4
    # one pair fit per gesture (over both windows), then each edge on its own window
    assert calls == [
        (1e9, 5e9, True), (1e9, 2e9, False), (4e9, 5e9, False),
        (32e9, 36e9, True), (32e9, 33e9, False), (35e9, 36e9, False),
        (40e9, 43e9, True), (40e9, 41e9, False), (42e9, 43e9, False),
    ]  # fmt: skip


def test_a_failed_gesture_fit_leaves_its_edges_alone():
    """The first rise+fall's pair fit fails: both edges stay ungrouped with their timing; the
    next rise+fall (windows 2, 3) is gesture 0."""
    from sync.refine import _time_gestures

    ev, spans = _edges(
        [
            ("rise", 0, 1.0, 2.0),
            ("fall", 1, 3.0, 4.0),
            ("rise", 2, 6.0, 7.0),
            ("fall", 3, 8.0, 9.0),
        ]
    )
    timed, _ = _timer(fail_pair_at=(1e9,))
    _time_gestures(ev, spans, timed, RefineParams())
    assert [e.group for e in ev] == [None, None, 0, 0]
    assert [e.offset_ns for e in ev] == [7, 7, 7000, 9000]


def test_three_events_sigma_has_one_degree_of_freedom():
    """Three single events, no prior: the line has one degree of freedom left, and the scatter
    is the residual sum of squares over 1 (np.polyfit's line), above the 0.3 ms floor."""
    c = ClockModel(1e6, -20.0, 0.0)
    t = np.array([0.0, 10e9, 20e9])
    y = np.array([c.offset_at(x) for x in t]) + np.array([2e6, -4e6, 2e6])
    fit = robust_clock_fit([TimingEvent(a, b, 0.99, 1.0) for a, b in zip(t, y, strict=True)], 0.0)
    p = np.polyfit(t * 1e-6, y, 1)
    res = y - np.polyval(p, t * 1e-6)
    assert fit.clock.drift_ppm == pytest.approx(p[0], rel=1e-9)
    assert fit.sigma_ns == pytest.approx(np.sqrt(np.sum(res**2) / 1), rel=1e-9)


def test_gesture_scatter_pools_the_half_rise_fall_differences():
    """Four gestures (rise 1 s before, fall 1 s after each centre) on 2 ms + 100 ppm, each rise
    +delta and each fall -delta off the line (delta 1, 2, 1, 2 ms): the unit means lie on the
    line (no unit residual, 2 degrees of freedom), each gesture's half difference is its delta
    once the line's own slope between the edges is removed, so the pooled scatter is
    sqrt(2 sum delta^2 / (2 + 4)), and the line is exact."""
    c = ClockModel(2e6, 100.0, 0.0)
    ev = []
    for g, (centre, delta) in enumerate(
        zip((0.0, 20.0, 40.0, 60.0), (1e6, 2e6, 1e6, 2e6), strict=True)
    ):
        for side, sign, edge in ((-1.0, 1.0, "rise"), (1.0, -1.0, "fall")):
            t = (centre + side) * 1e9
            ev.append(TimingEvent(t, c.offset_at(t) + sign * delta, 0.99, 1.0, group=g, edge=edge))
    fit = robust_clock_fit(ev, 30e9)
    assert fit.n_inliers == 8
    assert fit.clock.offset_at(0.0) == pytest.approx(2e6, abs=1e-3)
    assert fit.clock.drift_ppm == pytest.approx(100.0, abs=1e-9)
    assert fit.sigma_ns == pytest.approx(np.sqrt(2 * (1 + 4 + 1 + 4) * 1e12 / 6), rel=1e-9)
