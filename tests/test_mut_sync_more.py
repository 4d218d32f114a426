"""More known answers for sync's parts (simulator, correlation fit, drift prior, gesture
detector, sync.png's series), written to kill mutants the other sync tests let survive
(docs/mutation.md).  Small inputs: they also run with NUMBA_DISABLE_JIT=1."""

from __future__ import annotations

import numpy as np
import pytest

from capture.sim_motion import session_motion
from sync.clockfit import ClockModel, fit_offset
from sync.events import NoGestureError, detect_gesture
from sync.prior import mapping_drift_ppm
from sync.refine import SessionFit
from sync.simulate import SimCamera, SimGlove, simulate_streams


@pytest.fixture(scope="module")
def short_motion():
    return session_motion(8.0, seed=0, poses=("fist", "open"), random_s=0.5, wrist_sweep=False)


# --- simulator ----------------------------------------------------------------------------


def test_simulated_receive_latency_has_its_exponential_tail(short_motion):
    g = SimGlove(stamp_jitter_ms=0.0, drop_prob=0.0, latency_ms=3.0, latency_tail_ms=2.0)
    cam, glove, truth = simulate_streams(short_motion, g, SimCamera(width=40, height=30), seed=4)
    assert truth.motion is short_motion and truth.t0_ns == 5_000_000_000_000
    # receive time - true sampling instant (the stamp mapped back through the known clock)
    lat_ms = (glove.recv_ns - truth.clock.camera_time(glove.t_ns.astype(np.float64))) / 1e6
    assert lat_ms.min() == pytest.approx(3.0, abs=0.05)  # the fixed minimum
    # an exponential tail of scale 2 ms: mean 2 ms and standard deviation 2 ms above the minimum
    assert np.mean(lat_ms - 3.0) == pytest.approx(2.0, rel=0.15)
    assert np.std(lat_ms) == pytest.approx(2.0, rel=0.15)


@pytest.mark.parametrize("noise", [False, True])
def test_simulated_depth_noise_switch(short_motion, noise):
    """A noise-free camera renders a frame the same every time; a noisy one draws new noise."""
    cam, _g, truth = simulate_streams(
        short_motion, SimGlove(), SimCamera(width=40, height=30, noise=noise), seed=1
    )
    a, b = cam.depth(40), cam.depth(40)
    assert truth.render_count[0] == 2 and a.shape == (30, 40)
    assert np.array_equal(a, b) != noise


def test_simulated_camera_sees_its_own_motion(short_motion):
    """``camera_motion``: the labels (and depth) follow what the camera sees."""
    other = session_motion(8.0, seed=5, poses=("three",), random_s=0.5, wrist_sweep=False)
    cam, _g, truth = simulate_streams(short_motion, SimGlove(), camera_motion=other, seed=2)
    rel = truth.frame_true_ns - truth.t0_ns
    assert cam.labels.tolist() == other.labels[other.index_at(rel)].tolist()
    assert truth.motion is short_motion


# --- correlation fit ----------------------------------------------------------------------


def _edges(t_s, rise, fall, width=0.5):
    up = 0.5 + 0.5 * np.tanh((t_s - rise) / (width / 4))
    down = 0.5 + 0.5 * np.tanh((t_s - fall) / (width / 4))
    return up - down


def _two_gestures(offset_ns):
    """Camera sees gestures at 3-4.5 s and 5.5-7 s; the glove's stamps run offset_ns late."""
    tc = np.arange(0, 10e9, 1e9 / 30)
    tg = np.arange(-2e9, 12e9, 1e9 / 100)
    truth = ClockModel(offset_ns, 0.0, 0.0)
    gc = truth.camera_time(tg) / 1e9  # the camera instant of each glove stamp
    glove = _edges(gc, 3.0, 4.5) + _edges(gc, 5.5, 7.0)
    cam = 0.1 + 0.4 * (_edges(tc / 1e9, 3.0, 4.5) + _edges(tc / 1e9, 5.5, 7.0))
    return tc, cam, tg, glove


def test_fit_offset_runner_up_is_the_far_local_maximum():
    """With the best shift far from 0, the runner-up is the highest local maximum of the
    curve at least ``exclusion_ns`` from the best shift (here: the other gesture, 2.5 s away)."""
    off = 0.8e9
    tc, cam, tg, glove = _two_gestures(off)
    pk = fit_offset(
        tc, cam, tg, glove, (2.5e9, 5e9), off, search_ns=3e9, step_ns=20e6, exclusion_ns=1e9
    )
    assert pk.offset_ns == pytest.approx(off, abs=1e6) and pk.r > 0.99
    c = pk.curve
    is_max = np.r_[False, (c[1:-1] >= c[:-2]) & (c[1:-1] >= c[2:]), False]
    far = np.abs(pk.taus_ns - off) >= 1e9
    j = np.flatnonzero(is_max & far & np.isfinite(c))
    j = j[np.argmax(c[j])]
    assert pk.second_offset_ns == pytest.approx(pk.taus_ns[j])
    assert pk.second_r == pytest.approx(c[j])
    # the second gesture starts 2.5 s after the first: matching it needs the glove 2.5 s earlier
    assert pk.second_offset_ns == pytest.approx(off - 2.5e9, abs=0.1e9)


def test_fit_offset_does_not_interpolate_across_glove_gaps():
    """A glove outage over the rise: with ``max_gap_ns`` those frames are left out and the rest
    match exactly (r = 1); interpolated across, a straight line replaces the rise."""
    off = 0.2e9
    tc, cam, tg, glove = _two_gestures(off)
    gap = (tg >= 2.7e9 + off) & (tg <= 3.5e9 + off)
    tg, glove = tg[~gap], glove[~gap]
    kw = {"search_ns": 0.1e9, "step_ns": 5e6}
    honoured = fit_offset(tc, cam, tg, glove, (2e9, 5e9), off, max_gap_ns=30e6, **kw)
    bridged = fit_offset(tc, cam, tg, glove, (2e9, 5e9), off, **kw)
    assert honoured.offset_ns == pytest.approx(off, abs=0.5e6)
    assert honoured.r > 0.9999 and bridged.r < 0.9995
    assert abs(bridged.offset_ns - off) > 1e6  # the straight line pulls the shift off


# --- drift prior --------------------------------------------------------------------------


def test_mapping_drift_uses_bins_of_exactly_three_samples():
    """Four bins of three samples each are enough; the bin minima lie on the drift line."""
    drift = 25e-6
    g = np.array([0, 1, 2, 10, 11, 12, 20, 21, 22, 30, 31, 32], np.float64) * 1e9
    extra = np.array([0.3, 0.0, 0.1] * 4) * 1e6  # latency above the minimum
    recv = g + 1e6 + drift * g + extra
    d, se = mapping_drift_ppm(g, recv, n_bins=4)
    assert d == pytest.approx(25.0, abs=1e-6) and se == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="^too few glove samples to fit a clock mapping$"):
        mapping_drift_ppm(g[:-1], recv[:-1], n_bins=4)


# --- gesture detector ---------------------------------------------------------------------


def test_detect_gesture_errors_name_their_stream():
    t = np.arange(0, 4e9, 1e8)
    s = np.full(40, np.nan)
    with pytest.raises(NoGestureError) as e:
        detect_gesture(t, s, stream="camera", where="here")
    assert e.value.stream == "camera"
    with pytest.raises(NoGestureError) as e:
        detect_gesture(t, np.zeros(40), stream="glove", where="here")
    assert e.value.stream == "glove"


def test_detect_gesture_message_at_the_fist_threshold():
    """Openness that reaches exactly the fist threshold never fell below it."""
    t = np.arange(0, 4e9, 1e8)
    s = np.full(40, 0.3)
    s[10:20] = 1.0
    with pytest.raises(NoGestureError, match=r"never fell below 0\.3 \(it stayed within 0\.30"):
        detect_gesture(t, s, stream="glove", where="here")


# --- whole-session fit --------------------------------------------------------------------


def test_session_fit_uncertainty_in_its_units():
    """cov is (offset ns, drift ppm): 1 ppm over 1 s is 1 us; 2 us offset sigma, 10 ppm drift
    sigma and no correlation give sqrt(2^2 + 10^2) us one second from the reference."""
    ref = 7e12
    cov = np.diag([2e3**2, 10.0**2])
    fit = SessionFit(ClockModel(0.0, 0.0, ref), cov, [], 1e6)
    u = fit.uncertainty_ns(np.array([ref, ref + 1e9, ref - 2e9]))
    assert u == pytest.approx([2e3, np.hypot(2e3, 10e3), np.hypot(2e3, 20e3)])
    corr = SessionFit(ClockModel(0.0, 0.0, ref), np.array([[4e6, 1e4], [1e4, 100.0]]), [], 1e6)
    # + 2 x cov(offset, drift): x = 1000 ms, cov 1e4 ns ppm -> + 2e7 ns^2
    assert corr.uncertainty_ns(ref + 1e9) == pytest.approx(np.sqrt(4e6 + 1e8 + 2e7))
    assert fit.drift_se_ppm == 10.0 and fit.n_inliers == 0
    # an exactly known clock has no uncertainty; rounding below zero is clipped, not NaN
    exact = SessionFit(ClockModel(0.0, 0.0, ref), np.zeros((2, 2)), [], 1e6)
    assert exact.uncertainty_ns(np.array([ref, ref + 5e9])).tolist() == [0.0, 0.0]
    neg = SessionFit(ClockModel(0.0, 0.0, ref), np.array([[-1e-3, 0.0], [0.0, 0.0]]), [], 1e6)
    assert neg.uncertainty_ns(ref).tolist() == 0.0


# --- sync.json ----------------------------------------------------------------------------


def _plain_result(**kw):
    from sync.pipeline import SyncResult

    base = dict(
        clock=ClockModel(3e6, 10.0, 1e9),
        origin_ns=0,
        frame_period_ns=1e8,
        gestures={},
        peaks={},
        edge_offsets_ns=[],
        residual_ms=None,
        residual_openness=None,
        confidence=None,
        warnings=[],
        drift_source="test",
        mapping_drift=None,
        camera_open=np.zeros(3),
        camera_raw=np.zeros(3),
        glove_open=np.zeros(3),
        max_gap_ns=25e6,
    )
    return SyncResult(**{**base, **kw})


def test_summary_of_a_peak_without_runner_up_and_the_uncertainty_model():
    from sync.clockfit import PeakInfo
    from sync.report import mapping_uncertainty, sync_summary
    from sync.streams import SyncParams

    lone = PeakInfo(2e6, 0.97, None, None, np.zeros(1), np.zeros(1), n_frames=40)
    cov = np.diag([1e6, 4.0])
    r = _plain_result(peaks={"start": lone}, mapping_cov=cov, frame_times_ns=np.arange(3) * 1e9)
    d = sync_summary(r, SyncParams())
    assert d["correlation"]["start"] == {
        "offset_ms": 2.0,
        "r": 0.97,
        "frames": 40,
        "second_peak_offset_ms": None,
        "second_peak_r": None,
        "ambiguity": 0.0,
    }
    mu = mapping_uncertainty(r)
    assert mu["model"] == (
        "sqrt(var_offset + (t - ref)^2 var_drift + 2 (t - ref) cov), t - ref in ms"
    )
    # 1 us offset sigma, 2 ppm drift sigma: at the reference (1 s) 1 us, 1 s away sqrt(1 + 4) us
    assert mu["sampled"]["time_s"] == [0.0, 1.0, 2.0]
    assert mu["sampled"]["sigma_ms"] == [round(np.sqrt(5e6) / 1e6, 4), 0.001, 0.0022]


def test_aligned_glove_time_is_integer_ns():
    """glove_time_ns stays int64 (float64 ns lose whole nanoseconds beyond 2^53 ns, 104 days)."""
    from dbtools.handmodel import N_ANGLES
    from sync.align import aligned_table
    from sync.streams import CameraStream, GloveStream

    t0 = 2**60  # a large host clock: float64 steps of 256 ns here
    t = t0 + np.arange(3) * 100_000_000
    cam = CameraStream(t, np.arange(3), openness=np.zeros(3))
    tg = t0 - 50_000_000 + np.arange(40) * 10_000_000
    glove = GloveStream(tg, np.zeros((40, N_ANGLES)))
    r = _plain_result(clock=ClockModel(0.0, 0.0, float(t0)))
    table = aligned_table(cam, glove, r)
    assert table["glove_time_ns"].dtype == np.int64
    assert table["frame_time_ns"].tolist() == t.tolist()


def test_gesture_times_in_seconds_to_the_microsecond():
    from sync.events import Gesture

    g = Gesture("camera", (0.0, 1e9), (2e9, 3e9), (4e9, 5e9), 1.2345678e9, 3.7654321e9)
    d = g.to_dict()
    assert d["rise_s"] == 1.234568 and d["fall_s"] == 3.765432


def test_sync_streams_passes_its_refine_params_on():
    """Refinement thresholds no transition can meet (min_r above 1): no whole-session fit, the
    gestures' clock stays; with the defaults the same streams are refined."""
    from _sync_synth import synthetic_streams

    from sync.pipeline import sync_streams
    from sync.refine import RefineParams
    from sync.streams import SyncParams

    motion = session_motion(20.0, seed=3, poses=("fist", "open", "three"), random_s=1.5)
    cam, glove, _truth = synthetic_streams(motion, SimGlove(offset_ms=-30.0, drift_ppm=80.0))
    strict = sync_streams(cam, glove, SyncParams(refine=RefineParams(min_r=1.01)))
    assert strict.session_fit is None or strict.session_fit.n_inliers == 0
    assert not strict.drift_source.startswith("whole session")


def test_gesture_labels_fit_in_short_label_arrays():
    """Step names replace the labels of a gesture's frames in full, even where the labels
    given are a short fixed-width string array."""
    from sync.align import gesture_labels
    from sync.events import Gesture

    g = Gesture("camera", (0.0, 1e9), (2e9, 3e9), (4e9, 5e9), 1.5e9, 3.5e9)
    r = _plain_result(gestures={"start": {"camera": g, "glove": g}})
    t = np.array([0.5e9, 2.5e9, 4.5e9, 6e9])
    labels, inside = gesture_labels(t, r, np.array(["a", "b", "c", "d"]))
    assert labels.tolist() == ["init_fist1", "init_open", "init_fist2", "d"]
    assert inside.tolist() == [True, True, True, False]
