"""Mutation tests for survivors of the random ``sync/`` sample of docs/mutation.md (seed 3, at
cb5ea93): known answers on small synthetic inputs."""

from __future__ import annotations

import numpy as np
import pytest
from _sync_synth import four_gesture_motion, synthetic_streams
from test_mut_sync_more import _two_gestures

from capture.sim_motion import Motion
from dbtools.handmodel import N_ANGLES, N_POSE, N_WRIST
from sync.clockfit import fit_offset
from sync.openness import camera_channels, camera_features, glove_openness
from sync.pipeline import sync_streams
from sync.refine import RefineParams, transition_windows
from sync.simulate import SimGlove, motion_angles
from sync.streams import CameraStream, GloveStream, SyncParams


def _two_blocks() -> np.ndarray:
    """A 40 x 40 px block at 0.50 m touching a 40 x 40 px block at 0.62 m (float metres)."""
    d = np.zeros((120, 160), np.float32)
    d[40:80, 40:80] = 0.50
    d[40:80, 80:120] = 0.62
    return d


def test_tau_reaches_the_silhouette():
    """``tau_m`` is the depth band of the silhouette: 0.1 m keeps the near block alone, the
    default 0.25 m takes both (they touch)."""
    d = _two_blocks()
    assert camera_features(d, 0.1)[2] == 1600
    assert camera_features(d, 0.25)[2] == 3200
    # hull of the near block's pixel centres: 39 x 39 px, at 0.5 m
    assert camera_channels(d, 0.1)[1] == pytest.approx(39 * 39 * 0.25, rel=1e-6)
    assert camera_channels(d, 0.25)[1] == pytest.approx(79 * 39 * 0.56**2, rel=1e-6)


def test_fit_offset_refines_an_optimum_at_the_first_grid_point():
    """The true shift 2 ms inside the search's lower end (grid step 5 ms): the best grid point
    is the first one, and the continuous refinement between it and the next finds the shift."""
    off = 0.2e9
    tc, cam, tg, glove = _two_gestures(off)
    pk = fit_offset(tc, cam, tg, glove, (2e9, 5e9), off + 0.098e9, search_ns=0.1e9, step_ns=5e6)
    assert int(np.nanargmax(pk.curve)) == 0
    assert pk.offset_ns == pytest.approx(off, abs=0.3e6)
    assert pk.r > 0.9999


def test_motion_angles_are_interpolated_to_the_end_and_clipped_beyond():
    """A three-sample track (0, 10, 20 ms) of linearly changing angles: the simulator reads it
    linearly up to its last sample and holds the first / last sample outside it."""
    t = np.array([0, 10_000_000, 20_000_000], np.int64)
    poses = np.zeros((3, N_POSE))
    poses[:, N_WRIST:] = np.array([0.0, 1.0, 3.0])[:, None] * np.linspace(0.1, 0.5, N_ANGLES)
    wrist = np.array([[0.0, 0.0], [0.1, -0.1], [0.3, -0.3]])
    m = Motion(t, poses, np.array(["a"] * 3), np.tile([0.0, 0.0, 1.0], (3, 1)), wrist)
    a, w = motion_angles(m, np.array([-5e6, 0.0, 15e6, 20e6, 30e6]))
    k = np.array([0.0, 0.0, 2.0, 3.0, 3.0])  # the per-sample factor at those times
    assert np.allclose(a, k[:, None] * np.linspace(0.1, 0.5, N_ANGLES), atol=1e-12)
    assert np.allclose(w, k[:, None] * [0.1, -0.1], atol=1e-12)


def test_camera_stream_messages():
    """Each malformed camera stream is refused with its own message (whole, not a part)."""
    t = np.arange(4) * 33_000_000
    seq = np.arange(4)
    cases = [
        (
            dict(t_ns=t, seq=seq[:3], openness=np.zeros(4)),
            "camera t_ns (4,) and seq (3,) must be (N,)",
        ),
        (dict(t_ns=t, seq=seq), "camera stream needs depth frames or a precomputed openness"),
        (
            dict(t_ns=t, seq=seq, openness=np.zeros(3)),
            "camera openness must have one value per frame",
        ),
        (
            dict(t_ns=t, seq=seq, openness=np.zeros(4), hull_area=np.zeros(5)),
            "camera hull_area must have one value per frame",
        ),
    ]
    for kw, msg in cases:
        with pytest.raises(ValueError) as e:
            CameraStream(**kw)
        assert str(e.value) == msg
    assert len(CameraStream(t, seq, openness=np.zeros(4), hull_area=np.ones(4)).hull_area) == 4


@pytest.fixture(scope="module")
def four_gestures():
    """Camera and glove streams of ``four_gesture_motion``, with the truth."""
    return synthetic_streams(four_gesture_motion(), SimGlove(offset_ms=15.0, drift_ppm=40.0))


def test_opening_gesture_is_the_first_in_its_window(four_gestures):
    cam, glove, _ = four_gestures
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    win = transition_windows(glove.t_ns, glove_openness(glove.angles))
    assert len(win) == 8  # four openings, four closings
    g = r.gestures["start"]["glove"]
    assert win[0][0] < g.t_rise < win[0][1] and win[1][0] < g.t_fall < win[1][1]
    g = r.gestures["end"]["glove"]
    assert win[-2][0] < g.t_rise < win[-2][1] and win[-1][0] < g.t_fall < win[-1][1]


def test_shared_timing_floor_is_added_to_the_offset_variance(four_gestures):
    """``shared_floor_frames`` (a fraction of a frame period) is a standard deviation: its
    square (ns^2) is added to the offset's variance, the drift's left alone."""
    cam, glove, _ = four_gestures
    r = sync_streams(cam, glove)
    big = sync_streams(cam, glove, SyncParams(refine=RefineParams(shared_floor_frames=0.5)))
    p = r.frame_period_ns
    want = (0.5 * p) ** 2 - (RefineParams().shared_floor_frames * p) ** 2
    d = big.mapping_cov - r.mapping_cov
    assert d[0, 0] == pytest.approx(want, rel=1e-9)
    assert d[0, 1] == d[1, 0] == 0.0 and d[1, 1] == 0.0


def test_residual_openness_is_reported(four_gestures):
    """The gestures' camera-vs-mapped-glove RMS: finite, about the camera noise (0.004 on a
    0.1..0.45 scale: 0.011), not None."""
    cam, glove, _ = four_gestures
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    assert r.residual_openness is not None
    assert 0.005 < r.residual_openness < 0.05


def test_camera_stream_stores_int64_stamps_and_sequence_numbers():
    t = np.arange(3, dtype=np.uint32) * 33
    s = CameraStream(t, np.array([7, 8, 9], np.uint16), openness=np.zeros(3))
    assert s.t_ns.dtype == np.int64 and s.seq.dtype == np.int64
    assert int(s.seq[0] - 8) == -1  # no unsigned wrap below 0


def test_sync_streams_passes_max_gap_to_the_refinement(four_gestures):
    """A 250 ms glove outage over the first half of the second opening: the whole-session
    events keep the offsets they have without the outage (the frames in it are left out),
    where a glove line interpolated across it would move the second gesture by ~7 ms."""
    cam, glove, _ = four_gestures
    full = sync_streams(cam, glove)
    tg = glove.t_ns.astype(np.float64)
    w0, w1, _ = transition_windows(glove.t_ns, glove_openness(glove.angles))[2]
    keep = ~((tg > 0.5 * (w0 + w1) - 0.25e9) & (tg < 0.5 * (w0 + w1)))
    cut = GloveStream(glove.t_ns[keep], glove.angles[keep], recv_ns=glove.recv_ns[keep])
    r = sync_streams(cam, cut)
    ref = {round(e.t_ns / 1e8): e.offset_ns for e in full.session_fit.events}
    got = {round(e.t_ns / 1e8): e.offset_ns for e in r.session_fit.events}
    assert len(got) >= 6 and set(got) <= set(ref)
    assert max(abs(v - ref[k]) for k, v in got.items()) < 0.5e6


def test_glove_band_limit_reaches_the_first_channel():
    """With glove angle noise, low-passing the glove (``glove_lowpass``) changes the timing of
    the hull-deficit channel's events, not only the hull-area channel's."""
    cam, glove, _ = synthetic_streams(
        four_gesture_motion(), SimGlove(offset_ms=15.0, drift_ppm=40.0, angle_noise_deg=0.5)
    )

    def deficit_offsets(lowpass):
        r = sync_streams(cam, glove, SyncParams(glove_lowpass=lowpass))
        return [e.offset_ns for e in r.session_fit.events if e.channel == "hull_deficit"]

    a, b = deficit_offsets(True), deficit_offsets(False)
    assert len(a) == len(b) >= 6
    assert np.abs(np.subtract(a, b)).max() > 0.05e6
