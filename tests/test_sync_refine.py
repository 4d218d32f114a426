"""Whole-session sync refinement on streams with a known camera openness (no rendering).

Known answers come from the simulator's injected clock; the camera's openness
is a known non-linear function of the true hand (``tests/_sync_synth.py``), so
these tests run in a second or two and can be run under mutation testing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _sync_synth import mapping_error_ms, synthetic_streams

from capture.sim_motion import session_motion
from dbtools.aligned import EXCLUDE_FLAGS, angles_of
from sync.align import aligned_table
from sync.clockfit import ClockModel
from sync.pipeline import sync_streams
from sync.refine import (
    RefineParams,
    TimingEvent,
    robust_clock_fit,
    transition_windows,
)
from sync.report import mapping_uncertainty, plot_sync, sync_summary, write_sync_json
from sync.simulate import SimGlove, motion_angles
from sync.streams import CameraStream, SyncParams


@pytest.fixture(scope="module")
def cycling():
    """Gestures at both ends and fist / open / 'three' held in turn between them."""
    return session_motion(24.0, seed=3, poses=("fist", "open", "three"), random_s=2.0)


def _line_events(offset_ms, drift_ppm, times_s, noise_ms=0.0, seed=0):
    rng = np.random.default_rng(seed)
    c = ClockModel(offset_ms * 1e6, drift_ppm, 0.0)
    return [
        TimingEvent(t * 1e9, c.offset_at(t * 1e9) + rng.normal(0, noise_ms * 1e6), 0.99, 1.0)
        for t in times_s
    ]


# --- robust line -------------------------------------------------------------------------


def test_robust_fit_known_line_and_outlier():
    ev = _line_events(-42.0, 130.0, np.linspace(0, 30, 12), noise_ms=0.3, seed=1)
    ev[5].offset_ns += 25e6  # one event 25 ms off the line
    fit = robust_clock_fit(ev, ref_ns=15e9)
    assert fit is not None
    assert [e.inlier for e in ev].count(False) == 1 and not ev[5].inlier
    assert fit.clock.ref_ns == 15e9
    assert fit.clock.offset_ns / 1e6 == pytest.approx(-42.0 + 130e-6 * 15e3, abs=0.4)
    assert fit.clock.drift_ppm == pytest.approx(130.0, abs=25)
    # the event scatter is estimated from the inliers: about the injected 0.3 ms
    assert 0.15e6 < fit.sigma_ns < 0.6e6
    res = fit.residuals_ns()
    assert abs(res[5]) > 20e6 and np.all(np.abs(np.delete(res, 5)) < 1.5e6)


def test_robust_fit_prior_pulls_drift_and_shrinks_its_error():
    ev = _line_events(10.0, 0.0, [0.0, 1.0, 20.0, 21.0], noise_ms=1.0, seed=2)
    free = robust_clock_fit(ev, 10e9)
    tight = robust_clock_fit(ev, 10e9, prior=(0.0, 1.0))
    wrong = robust_clock_fit(ev, 10e9, prior=(300.0, 1.0))
    assert free is not None and tight is not None and wrong is not None
    assert tight.drift_se_ppm < free.drift_se_ppm
    assert abs(tight.clock.drift_ppm) < 1.5
    assert wrong.clock.drift_ppm > 250  # a tight prior dominates a few events
    # the uncertainty grows away from the reference instant
    u = tight.uncertainty_ns(np.array([10e9, 30e9]))
    assert u[1] > u[0] > 0


def test_robust_fit_needs_enough_events():
    ev = _line_events(0.0, 0.0, [1.0, 2.0])
    assert robust_clock_fit(ev, 0.0) is None
    assert robust_clock_fit(ev[:1], 0.0, prior=(0.0, 5.0)) is None
    assert robust_clock_fit(ev, 0.0, prior=(0.0, 5.0)) is not None


def test_small_scatter_never_rejected():
    # every residual within reject_min_ms: nothing is an outlier, however small the MAD
    ev = _line_events(0.0, 0.0, np.linspace(0, 10, 9))
    ev[3].offset_ns += 3e6
    fit = robust_clock_fit(ev, 0.0, params=RefineParams(reject_min_ms=5.0))
    assert fit is not None and fit.n_inliers == 9
    fit = robust_clock_fit(ev, 0.0, params=RefineParams(reject_min_ms=1.0))
    assert fit is not None and fit.n_inliers == 8


# --- transitions -------------------------------------------------------------------------


def test_transition_windows_only_fist_open_changes():
    t = np.arange(0, 12e9, 10e6)
    s = np.zeros(len(t))
    s[(t >= 2e9) & (t < 4e9)] = 1.0  # fist -> open -> fist
    s[(t >= 6e9) & (t < 8e9)] = 0.5  # half-open: not a fist/open transition
    s[(t >= 9e9) & (t < 10e9)] = 1.0
    s = np.convolve(s, np.ones(30) / 30, mode="same")  # 0.3 s transitions
    w = transition_windows(t, s)
    centres = [0.5 * (a + b) / 1e9 for a, b, _ in w]
    assert len(w) == 4
    assert np.allclose(centres, [2.0, 4.0, 9.0, 10.0], atol=0.15)
    assert all(ch > 0.9 for *_, ch in w)
    # each window keeps both plateaus
    assert all(b - a > 2 * RefineParams().pad_s * 1e9 for a, b, _ in w)


# --- the pipeline on whole sessions ------------------------------------------------------


def test_whole_session_recovers_drift_without_any_prior(cycling):
    cam, glove, truth = synthetic_streams(cycling, SimGlove(offset_ms=-120.0, drift_ppm=170.0))
    glove.recv_ns = None  # no clock mapping: the drift must come from the openness alone
    r = sync_streams(cam, glove)
    f = r.session_fit
    assert f is not None and f.n_inliers >= 8
    assert r.drift_source.startswith("whole session")
    err = mapping_error_ms(r, truth, cam.t_ns)
    assert np.max(np.abs(err)) < 1.0
    assert r.clock.drift_ppm == pytest.approx(170.0, abs=40)
    # the reported uncertainty is honest: the worst error within 4 sigma plus a frame's jitter
    u = r.uncertainty_ns(cam.t_ns) / 1e6
    assert np.all(np.abs(err) <= 4 * u + 0.3)
    assert u.max() < 2.0


def test_gestures_only_vs_whole_session(cycling):
    cam, glove, truth = synthetic_streams(cycling, SimGlove(offset_ms=60.0, drift_ppm=-190.0))
    glove.recv_ns = None
    whole = sync_streams(cam, glove)
    gest = sync_streams(cam, glove, SyncParams(whole_session=False))
    assert gest.session_fit is None and gest.drift_source == "closing gesture"
    e_whole = np.abs(mapping_error_ms(whole, truth, cam.t_ns)).max()
    assert e_whole < 1.0
    assert len(whole.session_fit.events) > 4  # more than the gestures' four edges


def test_transition_the_camera_sees_late_is_rejected(cycling):
    glove_cfg = SimGlove(offset_ms=30.0, drift_ppm=50.0)
    cam, glove, truth = synthetic_streams(cycling, glove_cfg)
    clean = sync_streams(cam, glove)
    times = [e.t_ns for e in clean.session_fit.events]
    # delay the camera by 40 ms around one mid-session transition
    mid = times[len(times) // 2]
    a = (mid - truth.t0_ns) / 1e9 - 0.5
    cam2, glove2, _ = synthetic_streams(cycling, glove_cfg, delay_windows=((a, a + 1.0, 40.0),))
    r = sync_streams(cam2, glove2)
    out = [e for e in r.session_fit.events if not e.inlier]
    assert len(out) == 1 and abs(out[0].t_ns - mid) < 0.3e9
    assert abs(out[0].offset_ns - r.clock.offset_at(out[0].t_ns)) > 30e6
    assert np.abs(mapping_error_ms(r, truth, cam.t_ns)).max() < 1.0


def test_prior_from_clock_mapping_is_used(cycling):
    cam, glove, truth = synthetic_streams(cycling, SimGlove(offset_ms=-5.0, drift_ppm=-80.0))
    r = sync_streams(cam, glove)
    assert r.mapping_drift is not None and r.mapping_drift_se is not None
    assert r.session_fit.prior is not None
    assert "clock mapping" in r.drift_source
    assert r.clock.drift_ppm == pytest.approx(-80.0, abs=15)
    assert not any("disagree" in w for w in r.warnings)


def test_disagreeing_prior_is_reported(cycling):
    cam, glove, truth = synthetic_streams(cycling, SimGlove(offset_ms=0.0, drift_ppm=150.0))
    glove.recv_ns = None
    glove.mapping_drift_ppm = -150.0  # a driver that claims the opposite drift
    r = sync_streams(cam, glove)
    assert any("disagree" in w for w in r.warnings)


def test_offset_override_skips_refinement(cycling):
    cam, glove, _ = synthetic_streams(cycling, SimGlove(offset_ms=10.0))
    r = sync_streams(cam, glove, offset_ms=3.0)
    assert r.session_fit is None and r.clock.offset_ns == pytest.approx(3e6)


def test_aligned_table_broken_clock_fails_by_a_wide_margin(cycling):
    """The aligned angles against the truth: p95 small with the fitted clock, large when the
    clock is not applied or its sign is flipped (the median alone would not show it)."""
    cam, glove, truth = synthetic_streams(cycling, SimGlove(offset_ms=-150.0, drift_ppm=120.0))
    r = sync_streams(cam, glove)
    true_a, _ = motion_angles(truth.motion, truth.frame_true_ns - truth.t0_ns)

    def p95_deg(result):
        table = aligned_table(cam, glove, result)
        good = (table["flags"].to_numpy() & EXCLUDE_FLAGS) == 0
        return float(np.percentile(np.rad2deg(np.abs(angles_of(table)[good] - true_a[good])), 95))

    ok = p95_deg(r)
    c = r.clock
    r.clock = ClockModel(0.0, 0.0, c.ref_ns)  # offset not applied
    not_applied = p95_deg(r)
    r.clock = ClockModel(-c.offset_ns, -c.drift_ppm, c.ref_ns)  # sign flipped
    flipped = p95_deg(r)
    assert ok < 3.0
    assert not_applied > 5 * ok and flipped > 5 * ok
    assert min(not_applied, flipped) > 10.0


def test_sync_json_and_png_report_uncertainty_and_residual(cycling, tmp_path):
    cam, glove, _ = synthetic_streams(cycling, SimGlove(offset_ms=20.0, drift_ppm=-60.0))
    r = sync_streams(cam, glove)
    s = sync_summary(r, SyncParams(), aligned_table(cam, glove, r))
    write_sync_json(tmp_path / "sync.json", s)
    d = json.loads((tmp_path / "sync.json").read_text())
    mu = d["mapping_uncertainty"]
    assert 0 < mu["median_ms"] <= mu["max_ms"] < 5
    assert mu["max_ms"] == pytest.approx(max(mu["first_frame_ms"], mu["last_frame_ms"]), rel=0.05)
    assert len(mu["sampled"]["time_s"]) == len(mu["sampled"]["sigma_ms"]) > 10
    sr = d["session_refinement"]
    assert sr["inliers"] == r.session_fit.n_inliers and len(sr["timing_events"]) == sr["events"]
    assert sr["prior_drift_ppm"] == pytest.approx(r.mapping_drift)
    assert d["versions"]["sync"] == "5"
    png = plot_sync(tmp_path / "sync.png", r, cam.t_ns, glove.t_ns)
    assert png.stat().st_size > 10_000
    # no covariance, no uncertainty (and no crash)
    r.mapping_cov = None
    assert mapping_uncertainty(r) is None and r.uncertainty_ns(cam.t_ns) is None


# --- two camera channels -----------------------------------------------------------------


def test_hull_area_channel_does_not_change_with_distance():
    from sync.openness import camera_channels

    def square(side_px: int, z_mm: int) -> np.ndarray:
        d = np.zeros((120, 160), np.uint16)
        d[30 : 30 + side_px, 40 : 40 + side_px] = z_mm
        return d

    near_def, near = camera_channels(square(40, 500))
    far_def, far = camera_channels(square(20, 1000))  # the same square twice as far
    assert near == pytest.approx(far, rel=0.12)  # without the depth^2 factor: 4x apart
    assert near_def == pytest.approx(0.0, abs=0.02) and far_def == pytest.approx(0.0, abs=0.02)
    el = square(40, 500)
    el[30:55, 52:68] = 0  # a notch from the top: concave (a deficit), the same convex hull
    el_def, el_hull = camera_channels(el)
    assert el_def > 0.2 and el_hull == pytest.approx(near, rel=0.05)
    assert all(np.isnan(camera_channels(np.zeros((40, 40), np.uint16))))


def test_two_channels_are_averaged(cycling):
    """The hull-area channel seeing the hand 4 ms late pulls the clock half-way (2 ms)."""
    glove_cfg = SimGlove(offset_ms=40.0, drift_ppm=50.0)
    cam_a, glove, truth = synthetic_streams(cycling, glove_cfg, seed=5)
    cam_b, _, _ = synthetic_streams(cycling, glove_cfg, seed=5, delay_windows=((0, 100, 4.0),))
    # the synthetic hull-area channel follows the fingertip extension (like the deficit), so
    # every channel here is timed against that one raw signal: two equally good channels
    same = SyncParams(hull_twin=False, glove_lowpass=False)
    one = sync_streams(cam_a, glove, same)
    late = sync_streams(CameraStream(cam_b.t_ns, cam_b.seq, openness=cam_b.openness), glove, same)
    both_cam = CameraStream(
        cam_a.t_ns, cam_a.seq, openness=cam_a.openness, hull_area=1e3 * cam_b.openness + 5.0
    )
    both = sync_streams(both_cam, glove, same)
    ref = both.clock.ref_ns
    o1, o2, ob = (r.clock.offset_at(ref) / 1e6 for r in (one, late, both))
    assert o2 - o1 == pytest.approx(4.0, abs=0.5)  # the late channel alone shows the delay
    w = (ob - o1) / (o2 - o1)  # the hull-area channel's weight: equally good, about half
    assert 0.35 < w < 0.65
    assert {e.channel for e in both.session_fit.events} == {"hull_deficit", "hull_area"}
    assert {e.channel for e in one.session_fit.events} == {"hull_deficit"}
    assert "hull-area" in both.drift_source and "hull-area" not in one.drift_source
    # the stated covariance is the weighted mean of the two channels' own plus their
    # disagreement's (a two-point spread: w (1 - w) times the difference squared): the 4 ms
    # delay is a 2 ms sigma
    between = w * (1 - w) * ((o2 - o1) * 1e6) ** 2
    assert both.mapping_cov[0, 0] == pytest.approx(
        (1 - w) * one.mapping_cov[0, 0] + w * late.mapping_cov[0, 0] + between, rel=0.3
    )
    err = (ob - truth.clock.offset_at(ref) / 1e6) / (both.uncertainty_ns(ref) / 1e6)
    assert abs(err) < 2.0  # the channel disagreement covers the 2 ms error of their mean


def test_the_channel_whose_events_scatter_more_weighs_less(cycling):
    """Inverse-variance weights: a hull-area channel seen 4 ms late and with ten times the
    openness noise pulls the clock less than half-way."""
    glove_cfg = SimGlove(offset_ms=40.0, drift_ppm=50.0)
    cam_a, glove, truth = synthetic_streams(cycling, glove_cfg, seed=5)
    cam_b, _, _ = synthetic_streams(
        cycling, glove_cfg, seed=6, noise=0.04, delay_windows=((0, 100, 4.0),)
    )
    same = SyncParams(hull_twin=False, glove_lowpass=False)  # one raw signal, as above
    one = sync_streams(cam_a, glove, same)
    late = sync_streams(CameraStream(cam_b.t_ns, cam_b.seq, openness=cam_b.openness), glove, same)
    both = sync_streams(
        CameraStream(cam_a.t_ns, cam_a.seq, openness=cam_a.openness, hull_area=cam_b.openness),
        glove,
        same,
    )
    ref = both.clock.ref_ns
    o1, o2, ob = (r.clock.offset_at(ref) / 1e6 for r in (one, late, both))
    assert late.mapping_cov[0, 0] > one.mapping_cov[0, 0]
    w = (ob - o1) / (o2 - o1)
    assert 0.0 < w < 0.45
