"""The whole-session clock fit under outliers and per-gesture errors (no rendering).

Known answers: events placed on a known line with chosen errors; the two edges of a
gesture carry its openness-map errors (a level error moves the rise and the fall in
opposite directions), and the synthetic streams of ``tests/_sync_synth.py`` with one
gesture seen through a different camera scale (a hand farther from the camera).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from _sync_synth import mapping_error_ms, synthetic_streams

from capture.sim_motion import session_motion
from sync.clockfit import ClockModel
from sync.pipeline import sync_streams
from sync.refine import RefineParams, TimingEvent, robust_clock_fit
from sync.simulate import SimGlove
from sync.streams import CameraStream, SyncParams

TRUE = ClockModel(-42e6, 130.0, 15e9)


def _events(offsets_ms: dict[int, float], n: int = 10, seed: int = 5) -> list[TimingEvent]:
    """n events over 30 s on TRUE with 0.3 ms scatter; ``offsets_ms``: index -> error added."""
    rng = np.random.default_rng(seed)
    out = []
    for k, t in enumerate(np.linspace(0, 30e9, n)):
        y = TRUE.offset_at(t) + rng.normal(0, 0.3e6) + offsets_ms.get(k, 0.0) * 1e6
        out.append(TimingEvent(t, y, 0.99, 1.0))
    return out


def _check_two_rejected(ev: list[TimingEvent], bad: set[int]) -> None:
    fit = robust_clock_fit(ev, 15e9)
    assert fit is not None, "two outliers of ten must not make the fit give up"
    assert {i for i, e in enumerate(ev) if not e.inlier} == bad
    res = fit.residuals_ns()
    good = [i for i in range(len(ev)) if i not in bad]
    assert np.abs(res[good]).max() < 1.5e6  # the good events sit on the line
    assert np.all(np.abs(res[list(bad)]) > 35e6)
    assert fit.clock.offset_ns == pytest.approx(TRUE.offset_ns, abs=0.5e6)
    assert fit.clock.drift_ppm == pytest.approx(TRUE.drift_ppm, abs=40)


@pytest.mark.parametrize("bad", [(2, 7), (4, 5), (0, 9)], ids=["spread", "adjacent", "ends"])
def test_two_outliers_on_the_same_side(bad):
    _check_two_rejected(_events({bad[0]: 40.0, bad[1]: 40.0}), set(bad))


@pytest.mark.parametrize("bad", [(2, 7), (0, 9)], ids=["spread", "ends"])
def test_two_outliers_on_opposite_sides(bad):
    # least squares tilts the line between them (drift -580 ppm): judged against it, nothing is
    # an outlier and good events sit 11 ms off; a high-breakdown start line is not tilted
    _check_two_rejected(_events({bad[0]: 40.0, bad[1]: -40.0}), set(bad))


def _gestures(errors_ms: list[tuple[float, float]], hold_s: float = 1.2) -> list[TimingEvent]:
    """A gesture every 5 s (rise, then fall ``hold_s`` later) with (rise, fall) errors."""
    ev = []
    for g, (er, ef) in enumerate(errors_ms):
        t = 2e9 + g * 5e9
        for edge, dt, err in (("rise", 0.0, er), ("fall", hold_s * 1e9, ef)):
            y = TRUE.offset_at(t + dt) + err * 1e6
            ev.append(TimingEvent(t + dt, y, 0.99, 1.0, group=g, edge=edge))
    return ev


def test_gesture_edges_are_kept_or_rejected_together():
    # a level error of the openness map moves a rise and a fall in opposite directions: the
    # gesture's mean is right even where one edge alone looks like an outlier
    ev = _gestures([(0.2, -0.2), (7.0, -6.6), (-0.3, 0.1), (0.4, 0.0), (30.0, 1.0), (15, 16)])
    fit = robust_clock_fit(ev, 15e9)
    assert fit is not None
    flags = [(ev[2 * g].inlier, ev[2 * g + 1].inlier) for g in range(6)]
    assert all(a == b for a, b in flags), flags  # never one edge of a gesture without the other
    assert [a for a, _ in flags] == [True, True, True, True, False, False]
    # the mean of each kept gesture's edges is on the line: the line is the true one
    for t in (2e9, 28e9):
        assert fit.clock.offset_at(t) == pytest.approx(TRUE.offset_at(t), abs=0.3e6)
    # the events' scatter is the gestures' (their half rise-fall differences), not the
    # far-off edges' individual residuals
    assert 0.3e6 <= fit.sigma_ns < 5e6


def test_gesture_split_beyond_limit_rejects_the_gesture():
    ev = _gestures([(0.0, 0.0), (12.0, -12.0), (0.0, 0.0), (0.0, 0.0)])
    fit = robust_clock_fit(ev, 15e9, params=RefineParams(max_split_ms=20.0))
    assert fit is not None and not ev[2].inlier and not ev[3].inlier and fit.n_inliers == 6
    fit = robust_clock_fit(ev, 15e9, params=RefineParams(max_split_ms=30.0))
    assert fit is not None and fit.n_inliers == 8  # its mean is on the line


def test_one_gesture_with_a_prior_is_a_fit_and_its_disagreement_counts():
    ev = _gestures([(1.5, -1.5)])
    fit = robust_clock_fit(ev, 2.6e9, prior=(130.0, 2.0))
    assert fit is not None and fit.n_inliers == 2
    assert fit.clock.offset_ns == pytest.approx(TRUE.offset_at(2.6e9), abs=0.1e6)
    # an edge's scatter from the half rise-fall difference (1.5 ms; one degree of freedom) and
    # the offset's error that of the mean of two such edges
    assert fit.sigma_ns == pytest.approx(np.sqrt(2) * 1.5e6, rel=1e-6)
    assert np.sqrt(fit.cov[0, 0]) == pytest.approx(1.5e6, rel=0.05)
    assert robust_clock_fit(ev, 2.6e9) is None  # without a prior one gesture fixes no drift


# --- per-gesture openness maps -----------------------------------------------------------


@pytest.fixture(scope="module")
def far_closing():
    """Gestures at both ends, the closing one seen through another openness map (the hand
    farther and turned: the hull deficit grows as s^0.6 of the glove openness s, not s^1.6)."""
    motion = session_motion(24.0, seed=3, poses=("fist", "open", "three"), random_s=2.0)
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=-70.0, drift_ppm=90.0))
    rel = (cam.t_ns - cam.t_ns[0]) / 1e9
    raw = cam.openness.copy()
    end = rel > rel[-1] - 5.0
    s = np.clip((raw[end] - 0.1) / 0.35, 0.0, None) ** (1 / 1.6)  # camera_scale inverted
    raw[end] = 0.1 + 0.35 * s**0.6
    return CameraStream(cam.t_ns, cam.seq, openness=raw, labels=cam.labels), glove, truth


def _closing_edges(r):
    c = r.gestures["end"]["camera"]
    return [e for e in r.session_fit.events if abs(e.t_ns - c.t_rise) < 0.5e9] + [
        e for e in r.session_fit.events if abs(e.t_ns - c.t_fall) < 0.5e9
    ]


def test_each_gesture_timed_with_its_own_map(far_closing):
    cam, glove, truth = far_closing
    shared = sync_streams(cam, glove, SyncParams(refine=replace(RefineParams(), own_map=False)))
    own = sync_streams(cam, glove)

    def split_ms(r):
        ev = _closing_edges(r)
        err = [(e.offset_ns - truth.clock.offset_at(e.t_ns)) / 1e6 for e in ev]
        return ev, err

    ev_s, err_s = split_ms(shared)
    ev_o, err_o = split_ms(own)
    # through the opening gesture's map the closing rise and fall are off in opposite
    # directions; through its own map both are on time, and they are one gesture
    assert len(ev_o) == 2 and ev_o[0].group is not None and ev_o[0].group == ev_o[1].group
    assert [e.edge for e in ev_o] == ["rise", "fall"]
    assert max(np.abs(err_o)) < 2.0 and all(e.inlier for e in ev_o)
    assert len(err_s) == 2 and min(np.abs(err_s)) > 10.0 and err_s[0] * err_s[1] < 0
    assert np.abs(mapping_error_ms(own, truth, cam.t_ns)).max() < 1.0
