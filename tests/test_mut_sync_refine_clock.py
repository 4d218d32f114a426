"""Mutation tests for ``sync.refine.refine_clock``: every argument it is given reaches the step
that uses it (the thresholds of ``params`` reach the windows, the level check and the line fit;
``max_gap_ns`` reaches the timing), on a short synthetic session of four fist-open-fist
gestures (camera openness precomputed, no rendering)."""

from __future__ import annotations

import numpy as np
import pytest
from _sync_synth import four_gesture_motion, synthetic_streams

from dbtools.refposes import reference_angles
from sync.openness import glove_openness
from sync.pipeline import sync_streams
from sync.refine import RefineParams, event_offsets, refine_clock, transition_windows
from sync.simulate import SimGlove
from sync.streams import SyncParams

FIST, OPEN = reference_angles("fist"), reference_angles("open")


@pytest.fixture(scope="module")
def session():
    """(camera times, camera openness, glove times, glove openness, coarse clock, map, truth)."""
    motion = four_gesture_motion()
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=15.0, drift_ppm=40.0))
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    go = glove_openness(glove.angles)
    return cam.t_ns, r.camera_open, glove.t_ns, go, r.clock, r.peaks["start"].map, truth


def test_params_reach_the_transition_windows(session):
    tc, co, tg, go, coarse, hmap, _ = session
    assert refine_clock(tc, co, tg, go, coarse, hmap=hmap) is not None
    # the open hand is at openness 1: no transition goes above 1.2, so there is nothing to time
    high = RefineParams(high=1.2)
    assert transition_windows(tg, go, high) == []
    assert refine_clock(tc, co, tg, go, coarse, hmap=hmap, params=high) is None


def test_params_reach_the_level_check(session):
    tc, co, tg, go, coarse, hmap, _ = session
    # no gesture edges given: min_level_rms alone decides, and no event follows h within 1e-6
    strict = RefineParams(min_level_rms=1e-6)
    assert refine_clock(tc, co, tg, go, coarse, hmap=hmap, params=strict) is None


def test_params_reach_the_line_fit(session):
    tc, co, tg, go, coarse, hmap, _ = session
    fit = refine_clock(tc, co, tg, go, coarse, hmap=hmap)
    assert fit.sigma_ns < 4e6
    # the event scatter is never taken below floor_ms
    floored = refine_clock(tc, co, tg, go, coarse, hmap=hmap, params=RefineParams(floor_ms=6.0))
    assert floored.sigma_ns >= 6e6
    assert floored.drift_se_ppm > fit.drift_se_ppm


def test_max_gap_reaches_the_timing(session):
    """A 250 ms glove gap over the first half of the second opening: with ``max_gap_ns`` the
    frames in the gap are left out and every event keeps the offset it has without the gap; a
    glove line interpolated across the gap (an opening that starts too early) moves the gesture's
    closing by about 7 ms."""
    tc, co, tg, go, coarse, hmap, truth = session
    t = tg.astype(np.float64)
    w0, w1, _ = transition_windows(tg, go)[2]
    c = 0.5 * (w0 + w1)
    keep = ~((t > c - 0.25e9) & (t < c))
    full = refine_clock(tc, co, tg, go, coarse, hmap=hmap, max_gap_ns=40e6)
    ref = {round(e.t_ns / 1e8): e.offset_ns for e in full.events}

    def moved_ms(max_gap):
        fit = refine_clock(tc, co, tg[keep], go[keep], coarse, hmap=hmap, max_gap_ns=max_gap)
        got = {round(e.t_ns / 1e8): e.offset_ns for e in fit.events}
        assert len(got) >= 6 and set(got) <= set(ref)
        return max(abs(v - ref[k]) for k, v in got.items()) / 1e6, fit

    moved, fit = moved_ms(40e6)
    assert moved < 0.5
    err = (fit.clock.glove_time(tc.astype(float)) - truth.clock.glove_time(tc.astype(float))) / 1e6
    assert np.abs(err).max() < 1.0
    # the same gap interpolated across: the test above can tell
    assert moved_ms(None)[0] > 3.0


def test_a_failed_second_pass_keeps_the_first(session):
    """A drift prior 2 % off (held to its 1 ppm floor) bends the first pass's line so far that
    the second pass, searching around it, times too few events to fit: the first pass's fit is
    returned (the caller gets a clock, not None)."""
    tc, co, tg, go, coarse, hmap, _ = session
    prior = (20040.0, 0.001)
    fit = refine_clock(tc, co, tg, go, coarse, hmap=hmap, prior=prior)
    assert fit is not None and fit.prior == (20040.0, 1.0)
    assert fit.clock.drift_ppm == pytest.approx(20040.0, abs=5.0)
    assert len(fit.events) == len(transition_windows(tg, go))
    # a first pass from that clock (what the second pass was) finds no fit
    assert refine_clock(tc, co, tg, go, fit.clock, hmap=hmap, prior=prior) is None


def test_a_window_the_camera_sees_little_of_gives_no_event(session):
    """The correlation does not see the amplitude: a camera that follows every transition at
    0.4 of its fist-open scale still times each at r >= 0.95, but a window counts only if the
    camera spans ``min_camera_span`` (0.5) of its scale there."""
    tc, co, tg, go, coarse, hmap, _ = session
    win = transition_windows(tg, go)

    def events(scale, span=0.5):
        c = 0.5 + scale * (np.asarray(co) - 0.5)
        p = RefineParams(min_camera_span=span)
        return event_offsets(tc, c, tg, go, win, coarse, hmap=hmap, params=p)

    assert len(events(1.0)) == len(win)
    assert len(events(0.6)) == len(win)
    assert events(0.4) == []
    assert len(events(0.4, span=0.3)) == len(win)
