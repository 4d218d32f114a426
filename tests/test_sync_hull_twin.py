"""The hull-area channel is timed against the glove's own hull area (``glove_hull_openness``).

A timing event measures the shift that makes the camera openness follow ``h`` of the glove
openness; where the hand leaves the fist-open path (fingers spread or closed together, the
thumb in or out) a glove signal that does not see the change while the camera does turns it
into a time shift.  The glove-side twin of the camera's hull area (the hull of the hand model
projected on the palm plane) sees what the camera's hull sees, to a few per cent.
"""

from __future__ import annotations

import numpy as np
import pytest
from _sync_synth import four_gesture_motion, synthetic_streams

from capture.sim_motion import FOREARM_DIR, NEUTRAL, WRIST_POS_MM, Keyframe, render_keyframes
from capture.sim_render import SensorNoise, SimRenderer
from dbtools.camera import Intrinsics
from dbtools.handmodel import DOF_INDEX, N_ANGLES, N_POSE, N_WRIST
from dbtools.refposes import reference_angles
from sync.clockfit import interp_nan
from sync.gestures import CameraSignal
from sync.openness import camera_channels, glove_hull_openness, glove_openness
from sync.pipeline import sync_streams
from sync.refine import refine_clock, transition_windows
from sync.simulate import SimCamera, SimGlove, motion_angles, simulate_streams
from sync.streams import CameraStream, SyncParams

FIST, OPEN = reference_angles("fist"), reference_angles("open")


def _with(a: np.ndarray, **deg: float) -> np.ndarray:
    out = a.copy()
    for name, v in deg.items():
        out[DOF_INDEX[name] - N_WRIST] = np.deg2rad(v)
    return out


def _fingers(a: np.ndarray, spread_deg: float) -> np.ndarray:
    """``a`` with the four fingers' MCP abduction set to fan them by ``spread_deg`` each."""
    return _with(
        a,
        index_mcp_abd=-spread_deg,
        middle_mcp_abd=0.0,
        ring_mcp_abd=spread_deg,
        little_mcp_abd=2 * spread_deg,
    )


def test_glove_hull_openness_scale():
    assert np.allclose(glove_hull_openness(np.stack([FIST, OPEN])), [0.0, 1.0])
    # spreading the fingers of the open hand grows the hull; the fingertips' reach barely moves
    a = np.stack([_fingers(OPEN, -5.0), _fingers(OPEN, 10.0)])
    assert np.diff(glove_hull_openness(a))[0] > 0.06
    assert abs(np.diff(glove_openness(a))[0]) < 0.03
    with pytest.raises(ValueError):
        glove_hull_openness(np.zeros((3, N_ANGLES - 1)))
    with pytest.raises(ValueError):
        glove_hull_openness(np.zeros(N_ANGLES))


def test_glove_hull_predicts_the_rendered_hull_off_the_fist_open_path():
    """The camera's hull area x depth^2 of rendered poses, predicted from the glove by the line
    through the fist and the open hand: the twin is within 7.5 % of the fist-open range for
    hands off that path (fingers together, thumb in, spread half-open; measured 1.3 / 6.2 /
    4.2 %), where the fingertip extension misses each by 10 % or more (12.8 / 15.6 / 11.5 %:
    it does not see abduction)."""
    rend = SimRenderer(Intrinsics.default(320, 240), seed=0, noise=SensorNoise(enabled=False))

    def camera_hull(a: np.ndarray) -> float:
        p = np.zeros(N_POSE)
        p[:3], p[3:6], p[N_WRIST:] = NEUTRAL.as_rotvec(), WRIST_POS_MM, a
        return camera_channels(rend.render(p, FOREARM_DIR).depth)[1]

    off_path = {
        "together": _fingers(OPEN, 0.0),
        "thumb_in": _with(OPEN, thumb_tm_abd=0.0),
        "half_spread": _fingers(0.5 * (FIST + OPEN), 15.0),
    }
    lo, hi = camera_hull(FIST), camera_hull(OPEN)
    seen = {k: (camera_hull(a) - lo) / (hi - lo) for k, a in off_path.items()}
    assert seen["together"] < 0.93 and seen["thumb_in"] < 0.93  # the camera sees them
    for k, a in off_path.items():
        assert abs(glove_hull_openness(a[None])[0] - seen[k]) < 0.075, k
        assert abs(glove_openness(a[None])[0] - seen[k]) > 0.1, k


def test_refine_clock_times_against_the_timing_signal():
    """Windows come from ``glove_open``, the timing from ``glove_timing``: a timing signal that
    runs 6 ms early moves every event's offset by 6 ms and leaves the transitions found alone."""
    motion = four_gesture_motion()
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=15.0, drift_ppm=40.0))
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    go = glove_openness(glove.angles)
    tg = glove.t_ns.astype(np.float64)
    early = interp_nan(tg, go, tg + 6e6)  # what go will be 6 ms later
    early[~np.isfinite(early)] = go[~np.isfinite(early)]
    hmap = r.peaks["start"].map
    args = (cam.t_ns, r.camera_open, glove.t_ns, go, r.clock)
    fit0 = refine_clock(*args, hmap=hmap)
    fit1 = refine_clock(*args, hmap=hmap, glove_timing=early)
    assert len(transition_windows(glove.t_ns, go)) == len(fit0.events) == len(fit1.events) >= 6
    shift = np.array(
        [b.offset_ns - a.offset_ns for a, b in zip(fit0.events, fit1.events, strict=True)]
    )
    assert np.allclose(shift, 6e6, atol=0.5e6)


def _gestures(open_keys) -> object:
    """Two fist-open-fist gestures whose open phase is ``open_keys``: (angles, hold) pairs
    reached in turn after the opening; no tremor."""
    keys = [Keyframe(0.0, FIST, "init_fist1", hold=1.0)]
    t = 1.0
    for g in range(2):
        for k, (a, hold) in enumerate(open_keys):
            keys.append(Keyframe(t + 0.45 + 0.7 * k, a, "init_open", hold=hold))
        t_close = t + 0.45 + 0.7 * (len(open_keys) - 1) + open_keys[-1][1] + 0.45
        keys.append(Keyframe(t_close, FIST, "init_fist2", hold=2.0 if g == 0 else 1.0))
        t = t_close + (2.0 if g == 0 else 1.0)
    return render_keyframes(keys, seed=1, tremor_deg=0.0)


def _hull_events_ms(cam, glove, truth, twin: bool) -> np.ndarray:
    r = sync_streams(cam, glove, SyncParams(hull_twin=twin))
    err = [
        (e.offset_ns - truth.clock.offset_at(e.t_ns)) / 1e6
        for e in r.session_fit.events
        if e.channel == "hull_area"
    ]
    assert len(err) == 4  # both edges of both gestures
    return np.array(err)


def test_hull_channel_timed_with_the_glove_hull_when_the_camera_sees_the_hull():
    """Gestures whose fingers close together while the hand is held open, a camera whose hull
    channel is the hand's hull (``_hull_area`` of the true hand at each frame, what the rendered
    hull follows to a few per cent, see above) and whose deficit channel follows the fingertip
    extension: with the glove's hull as its timing signal the hull channel's edges are within
    0.6 ms RMS of the truth (measured 0.36); against the fingertip extension (``hull_twin=False``,
    the old rule) the abduction the extension does not see is taken for a time shift (1.37)."""
    from sync.openness import _hull_area

    motion = _gestures([(_fingers(OPEN, 10.0), 0.3), (_fingers(OPEN, -5.0), 0.3)])
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=-60.0, drift_ppm=90.0))
    a, _ = motion_angles(motion, (truth.frame_true_ns - truth.t0_ns).astype(np.float64))
    rng = np.random.default_rng(8)
    hull = 1e-4 * _hull_area(a) * (1 + rng.normal(0, 0.002, len(a)))
    cam = CameraStream(cam.t_ns, cam.seq, openness=cam.openness, hull_area=hull)
    twin = _hull_events_ms(cam, glove, truth, True)
    old = _hull_events_ms(cam, glove, truth, False)
    assert np.sqrt(np.mean(twin**2)) < 0.6
    assert np.sqrt(np.mean(old**2)) > 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_glove_band_limited_before_its_hull(seed):
    """0.5 deg of glove angle noise (white, 90 Hz) through the hull moves a gesture's timing:
    with the angles low-passed at the frames' Nyquist the hull channel's edges are within
    0.45 ms RMS and at most 0.6 of the error without (measured 0.14-0.32 vs 0.40-0.75 ms), on
    gestures whose camera hull is the hand's own (``_hull_area`` of the true hand)."""
    from sync.openness import _hull_area

    motion = _gestures([(OPEN, 0.6)])
    glove_cfg = SimGlove(offset_ms=-60.0, drift_ppm=90.0, angle_noise_deg=0.5)
    cam, glove, truth = synthetic_streams(motion, glove_cfg, seed=seed)
    a, _ = motion_angles(motion, (truth.frame_true_ns - truth.t0_ns).astype(np.float64))
    cam = CameraStream(cam.t_ns, cam.seq, openness=cam.openness, hull_area=1e-4 * _hull_area(a))
    rms = []
    for lowpass in (True, False):
        r = sync_streams(cam, glove, SyncParams(glove_lowpass=lowpass))
        err = [
            (e.offset_ns - truth.clock.offset_at(e.t_ns)) / 1e6
            for e in r.session_fit.events
            if e.channel == "hull_area"
        ]
        rms.append(float(np.sqrt(np.mean(np.square(err)))))
    assert rms[0] < 0.45 and rms[0] < 0.6 * rms[1]


@pytest.mark.xfail(
    strict=True,
    reason="defect: the palm-plane hull leaves out the forearm and perspective; on rendered "
    "gestures that open spread by 5 deg and close together its hull channel is off by "
    "2.4 ms RMS (the fingertip extension: 0.6 ms). A twin with both fixes this (0.75 ms) but "
    "was worse on bench_sync_offsets (85 % within 1 ms on the standard set)",
)
def test_hull_channel_on_rendered_spread_gestures():
    """Rendered (160x120, no sensor noise) gestures that open with the fingers spread by 5 deg
    and close with them together by 5 deg: the hull-area channel's edges within 1.5 ms RMS."""
    g = SimGlove(
        offset_ms=40.0, drift_ppm=50.0, stamp_jitter_ms=0.0, angle_noise_deg=0.0, drop_prob=0.0
    )
    motion = _gestures([(_fingers(OPEN, 5.0), 0.3), (_fingers(OPEN, -5.0), 0.3)])
    cam, glove, truth = simulate_streams(
        motion, g, SimCamera(width=160, height=120, noise=False), seed=3
    )
    sig = CameraSignal(cam)
    sig.ensure(-np.inf, np.inf)
    cam = CameraStream(cam.t_ns, cam.seq, openness=sig.raw, hull_area=sig.hull)
    assert np.sqrt(np.mean(_hull_events_ms(cam, glove, truth, True) ** 2)) < 1.5


def test_lowpass_is_zero_phase_and_keeps_ramps_through_dropped_samples():
    """The glove's band limit: a ramp sampled unevenly (a dropped sample, jitter) comes out
    unchanged (no lag, no bias where a neighbour is missing), white noise loses more than half
    its variance at the 30 fps Nyquist band, and a jump across a gap is not smeared over it."""
    from sync.pipeline import _lowpass

    rng = np.random.default_rng(4)
    t = np.arange(400) * 1e9 / 90 + rng.normal(0, 0.5e6, 400)
    t = np.delete(t, [100, 101, 250])  # two dropped samples, then one more
    sigma = 0.265 * 1e9 / 30
    ramp = np.stack([t * 1e-9, -3 * t * 1e-9], 1)
    assert np.allclose(_lowpass(t, ramp, sigma, 40e6), ramp, atol=1e-9)
    noise = rng.normal(0, 1, (len(t), 2))
    assert np.var(_lowpass(t, noise, sigma, 40e6)) < 0.5 * np.var(noise)
    # a 60 ms outage between two constant levels: each side keeps its own level
    tg = np.r_[np.arange(50), 55.4 + np.arange(50)] * 1e9 / 90
    step = np.r_[np.zeros(50), np.ones(50)]
    assert np.allclose(_lowpass(tg, step, sigma, 40e6), step, atol=1e-12)
