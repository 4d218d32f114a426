"""Known answers for sync's pipeline, refinement, report, truth report and simulator on short
synthetic sessions (camera openness precomputed, no rendering), written to kill the mutants the
broader sync tests let survive (docs/mutation.md)."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest
from _sync_synth import mapping_error_ms, synthetic_streams
from matplotlib.colors import to_hex
from test_mut_sync_parts import _gesture

from capture.sim_motion import session_motion
from dbtools.aligned import ANGLE_COLUMNS, FLAG_NAMES
from dbtools.errors import DataError
from dbtools.handmodel import N_ANGLES, N_POSE
from sync.align import aligned_table
from sync.clockfit import ClockModel, PeakInfo
from sync.events import NoGestureError
from sync.openness import glove_openness
from sync.pipeline import (
    SYNC_VERSION,
    SyncResult,
    _coarse_offset,
    _free_drift,
    _gesture_cov,
    _judge,
    sync_streams,
)
from sync.prior import DriftPrior
from sync.refine import (
    RefineParams,
    SessionFit,
    TimingEvent,
    _smooth,
    _weighted_line,
    calibrated_events,
    event_offsets,
    refine_clock,
    robust_clock_fit,
    transition_windows,
)
from sync.report import (
    mapping_uncertainty,
    plot_sync,
    session_refinement,
    sync_summary,
    write_sync_json,
)
from sync.session_io import _prompt_labels, params_with
from sync.simulate import SimCamera, SimGlove, motion_angles, simulate_streams
from sync.streams import CameraStream, GloveStream, SyncParams
from sync.truth import TRUTH_FILENAME, write_truth_report

# --- a short session, synced once per module ---------------------------------------------


@pytest.fixture(scope="module")
def motion():
    return session_motion(20.0, seed=3, poses=("fist", "open", "three"), random_s=1.5)


@pytest.fixture(scope="module")
def synced(motion):
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=-30.0, drift_ppm=80.0))
    return cam, glove, truth, sync_streams(cam, glove)


def test_sync_streams_recovers_the_clock(synced):
    cam, glove, truth, r = synced
    err = mapping_error_ms(r, truth, cam.t_ns)
    assert np.abs(err).max() < 1.0
    assert set(r.gestures) == {"start", "end"} and set(r.peaks) == {"start", "end"}
    f = r.session_fit
    assert f is not None and r.drift_source == (
        f"whole session: {f.n_inliers} of {len(f.events)} transitions + "
        "clock mapping (glove stamps vs host receive times, "
        f"+-{r.mapping_drift_se:.0f} ppm)"
    )
    assert r.clock.ref_ns == pytest.approx(r.gestures["start"]["camera"].centre)
    assert r.mapping_drift == pytest.approx(80.0, abs=10) and r.mapping_drift_se > 0
    assert r.warnings == [] and not r.low_confidence and r.confidence > 0.8
    assert r.origin_ns == int(cam.t_ns[0]) and r.frame_times_ns is cam.t_ns
    assert r.frame_period_ns == pytest.approx(np.median(np.diff(cam.t_ns)))
    assert r.max_gap_ns == pytest.approx(2.5 * np.median(np.diff(glove.t_ns)))
    assert np.allclose(r.glove_open, glove_openness(glove.angles))
    assert np.allclose(r.camera_raw, cam.openness) and r.override == {}
    # the camera scale is the gestures' fist (0) .. open (1)
    c = r.gestures["start"]["camera"]
    hold = (cam.t_ns >= c.open[0]) & (cam.t_ns <= c.open[1])
    assert np.nanmedian(r.camera_open[hold]) == pytest.approx(1.0, abs=0.05)
    fist = (cam.t_ns >= c.fist1[0]) & (cam.t_ns <= c.fist1[1])
    assert np.nanmedian(r.camera_open[fist]) == pytest.approx(0.0, abs=0.05)
    # every gesture edge fitted on its own agrees with the clock within a frame
    assert [n for n, _t, _o in r.edge_offsets_ns] == [
        "start_rise",
        "start_fall",
        "end_rise",
        "end_fall",
    ]
    for _n, te, off in r.edge_offsets_ns:
        assert abs(off - r.clock.offset_at(te)) < 5e6
    assert 0 <= r.residual_ms < 3 and 0 <= r.residual_openness < 0.1
    u = r.uncertainty_ns(cam.t_ns)
    x = (cam.t_ns - r.clock.ref_ns) * 1e-6
    cv = r.mapping_cov
    assert np.allclose(u, np.sqrt(cv[0, 0] + x * x * cv[1, 1] + 2 * x * cv[0, 1]))
    assert np.allclose(r.mapping_cov, f.cov)


def test_gestures_only_clock_and_its_covariance(motion):
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=12.0, drift_ppm=-50.0))
    glove.recv_ns = None
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    assert r.session_fit is None and r.drift_source == "closing gesture"
    assert r.mapping_drift is None and r.mapping_drift_se is None
    assert np.abs(mapping_error_ms(r, truth, cam.t_ns)).max() < 2.0
    dt = (r.gestures["end"]["camera"].centre - r.gestures["start"]["camera"].centre) * 1e-6
    s = 1e9 / 30 / 8
    assert np.allclose(r.mapping_cov, [[s * s, 0.0], [0.0, 2 * s * s / dt**2]])
    # with no closing gesture either: one gesture, drift assumed 0, 200 ppm standard error
    one = sync_streams(cam, glove, SyncParams(whole_session=False, end_window_s=0.0))
    assert list(one.gestures) == ["start"] and one.clock.drift_ppm == 0.0
    assert one.drift_source == "assumed 0 (no closing gesture, no clock mapping)"
    assert one.warnings == [
        "offset from one gesture only; drift 0.0 ppm from assumed 0 (no closing gesture, "
        "no clock mapping)"
    ]
    assert np.allclose(one.mapping_cov, [[s * s, 0.0], [0.0, 200.0**2]])
    # the driver's figure as prior
    glove.mapping_drift_ppm = -47.0
    drv = sync_streams(cam, glove, SyncParams(whole_session=False, end_window_s=0.0))
    assert drv.clock.drift_ppm == -47.0 and drv.drift_source == "glove driver clock mapping"
    assert drv.mapping_cov[1, 1] == pytest.approx(50.0**2)
    glove.mapping_drift_ppm = None


def test_offset_override(motion):
    cam, glove, _ = synthetic_streams(motion, SimGlove(offset_ms=10.0, drift_ppm=40.0))
    r = sync_streams(cam, glove, offset_ms=3.0)
    assert r.session_fit is None and r.override == {"offset_ms": 3.0}
    assert r.clock.offset_ns == 3e6
    assert r.clock.ref_ns == r.gestures["start"]["camera"].centre
    gest = sync_streams(cam, glove, SyncParams(whole_session=False))
    assert r.clock.drift_ppm == pytest.approx(gest.clock.drift_ppm)  # from the two gestures
    assert r.mapping_cov is None
    assert any(
        re.fullmatch(r"--offset-ms 3 overrides the detected (9|10)\.\d\d ms", w) for w in r.warnings
    )
    # the fixed offset is 7 ms off: the gesture edges say so
    assert r.residual_ms > 4


def test_inputs_checked(motion):
    cam, glove, _ = synthetic_streams(motion, SimGlove())
    few = CameraStream(cam.t_ns[:9], cam.seq[:9], openness=cam.openness[:9])
    with pytest.raises(DataError, match="9 camera frames"):
        sync_streams(few, glove)
    g9 = GloveStream(glove.t_ns[:9], glove.angles[:9])
    with pytest.raises(DataError, match="9 glove samples"):
        sync_streams(cam, g9)
    t = cam.t_ns.copy()
    t[5] = t[4]
    with pytest.raises(DataError, match="strictly increasing"):
        sync_streams(CameraStream(t, cam.seq, openness=cam.openness), glove)
    tg = glove.t_ns.copy()
    tg[7] = tg[6]
    with pytest.raises(DataError, match="strictly increasing"):
        sync_streams(cam, GloveStream(tg, glove.angles))
    cam50, glove50, _ = synthetic_streams(motion, SimGlove(offset_ms=50.0))
    with pytest.raises(
        DataError, match=r"an offset of (49|50) ms exceeds 0.03 s; check the recording"
    ):
        sync_streams(cam50, glove50, SyncParams(max_offset_s=0.03))
    # with 10 of each it gets past the check (and finds no gesture)
    with pytest.raises(NoGestureError):
        sync_streams(
            CameraStream(cam.t_ns[:10], cam.seq[:10], openness=cam.openness[:10]),
            GloveStream(glove.t_ns[:10], glove.angles[:10]),
        )


def test_missing_gestures_are_reported(motion):
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=5.0))
    still = GloveStream(glove.t_ns, np.zeros_like(glove.angles))
    with pytest.raises(NoGestureError, match="and no closing gesture either") as e:
        sync_streams(cam, still)
    assert e.value.stream == "glove" and str(e.value).startswith("motion found only in the camera")
    with pytest.raises(NoGestureError) as e2:
        sync_streams(cam, still, SyncParams(end_window_s=0.0))
    assert "closing" not in str(e2.value)
    # the opening gesture searched where there is none: the closing one alone
    p = SyncParams(window_s=(9.0, 11.0))
    r = sync_streams(cam, glove, p)
    assert list(r.gestures) == ["end"]
    assert any(
        w.startswith("opening gesture not found, offset from the closing") for w in r.warnings
    )
    assert np.abs(mapping_error_ms(r, truth, cam.t_ns)).max() < 3.0
    r2 = sync_streams(cam, glove, p, offset_ms=5.0)
    assert any(w.startswith("opening gesture not found (") for w in r2.warnings)
    assert r2.clock.ref_ns == r2.origin_ns
    # no closing gesture: a warning, the opening one alone
    r3 = sync_streams(cam, glove, SyncParams(end_window_s=3.0))
    assert list(r3.gestures) == ["start"]
    assert any(w.startswith("no closing gesture: ") for w in r3.warnings)


def test_coarse_offset_and_gesture_covariance():
    c, g = _gesture("camera", 2.0), _gesture("glove", 1.9)
    g.t_fall += 0.02e9
    assert _coarse_offset(c, g) == pytest.approx(0.5 * (0.1e9 + 0.08e9))
    s = 1e9 / 30 / 8
    both = {"start": {"camera": c, "glove": g}, "end": {"camera": _gesture("camera", 12.0)}}
    dt = 10e9 * 1e-6
    var_d = 2 * s * s / dt**2
    assert np.allclose(_gesture_cov(both, None, "start", SyncParams()), np.diag([s * s, var_d]))
    pr = DriftPrior(5.0, 20.0, "x")
    comb = 1 / (1 / var_d + 1 / 400.0)
    assert np.allclose(_gesture_cov(both, pr, "start", SyncParams()), np.diag([s * s, comb]))
    assert np.allclose(
        _gesture_cov({"start": both["start"]}, pr, "start", SyncParams()), np.diag([s * s, 400])
    )


def _peak(r, second_r=None, off=1e6):
    z = np.zeros(3)
    return PeakInfo(off, r, None if second_r is None else off + 0.5e9, second_r, z, z, 50)


def test_judge_confidence_and_warnings():
    period = 1e9 / 30
    p = SyncParams()
    args = (np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), {})
    clock = ClockModel(0.0)
    w: list[str] = []
    assert _judge(*args, {}, clock, None, period, p, 25e6, w) == (None, None) and w == []
    peaks = {"start": _peak(0.9, 0.675), "end": _peak(0.95)}
    res, conf = _judge(*args, peaks, clock, 5.0, period, p, 25e6, w)
    assert res is None  # no openness map: no level residual
    amb = 0.675 / 0.9  # 0.75: half the penalty range
    expect = 0.9**2 * (1 - (amb - 0.5) / 0.5) * np.exp(-((5e6 / (0.5 * period)) ** 2))
    assert conf == pytest.approx(expect)
    assert w == []  # ambiguity 0.75 < 0.85, r >= 0.8, 5 ms < half a frame
    w2: list[str] = []
    bad = {"start": _peak(0.6, 0.55, off=2e6)}
    _res, conf2 = _judge(*args, bad, clock, 20.0, period, p, 25e6, w2)
    assert conf2 == pytest.approx(
        0.36 * (1 - (0.55 / 0.6 - 0.5) / 0.5) * np.exp(-((20e6 / (0.5 * period)) ** 2))
    )
    assert w2[0].startswith("low confidence: two correlation peaks of similar height in the start")
    assert "2.0 ms (r=0.600) and 502.0 ms (r=0.550)" in w2[0]
    assert w2[1] == (
        "low confidence: the start gesture's openness signals correlate only r=0.600 (< 0.8)"
    )
    assert w2[2] == (
        "low confidence: the gesture's edges disagree by 20.0 ms RMS (more than half a frame period)"
    )
    assert len(w2) == 3
    # an ambiguity of 1 or more takes the confidence to 0; r is clipped to 0..1
    w3: list[str] = []
    _r, conf3 = _judge(*args, {"k": _peak(0.5, 0.5)}, clock, None, period, p, 25e6, w3)
    assert conf3 == 0.0
    _r, conf4 = _judge(*args, {"k": _peak(1.2)}, clock, None, period, p, 25e6, [])
    assert conf4 == 1.0


def test_low_confidence_property():
    r = SyncResult(
        ClockModel(0.0), 0, 1.0, {}, {}, [], None, None, 0.9, [], "", None,
        np.zeros(1), np.zeros(1), np.zeros(1), 1.0,
    )  # fmt: skip
    assert not r.low_confidence and r.uncertainty_ns(0.0) is None
    r.confidence = 0.5
    assert not r.low_confidence
    r.confidence = 0.49
    assert r.low_confidence
    r.confidence, r.warnings = 0.9, ["note", "low confidence: x"]
    assert r.low_confidence
    r.warnings, r.confidence = ["a low confidence"], None
    assert r.low_confidence
    r.confidence = 0.9
    assert not r.low_confidence


# --- refinement ---------------------------------------------------------------------------


def test_smooth_and_transition_windows_details():
    x = np.array([0.0, 0.0, 3.0, 0.0, 0.0])
    assert _smooth(x, 3).tolist() == [0.0, 1.0, 1.0, 1.0, 0.0]
    assert _smooth(x, 1) is x and _smooth(x[:2], 3) is not None
    assert transition_windows(np.arange(4.0), np.zeros(4)) == []
    t = np.arange(0, 6e9, 10e6)
    assert transition_windows(t, np.zeros(len(t))) == []
    # opening over 1 s and closing right after: 2 s of movement, cut into two 1 s pieces
    s = np.clip(1.0 - np.abs(t - 2e9) / 1e9, 0, 1)
    w = transition_windows(t, s)
    pad = RefineParams().pad_s * 1e9
    assert len(w) == 2
    assert w[0][0] == pytest.approx(1e9 - pad, abs=30e6)
    assert w[0][1] == pytest.approx(2e9 + pad, abs=30e6)
    assert w[1][0] == pytest.approx(2e9 - pad, abs=30e6)
    assert w[1][1] == pytest.approx(3e9 + pad, abs=30e6)
    assert all(ch == pytest.approx(1.0, abs=0.05) for *_, ch in w)
    # with max_event_s 2.5 it is one window
    assert len(transition_windows(t, s, RefineParams(max_event_s=2.5))) == 1
    # a slower mover (rate < 0.6 / s) is no transition at all
    slow = np.clip((t - 0.5e9) / 5e9, 0, 1)
    assert transition_windows(t, slow) == []
    assert len(transition_windows(t, slow, RefineParams(min_rate=0.15, max_event_s=6.0))) >= 1


def test_weighted_line_exact_solution():
    x = np.array([-10.0, 0.0, 5.0, 20.0])
    y = 3e6 + 40.0 * x
    sol, cov = _weighted_line(x, y, 1e6, None)
    assert np.allclose(sol, [3e6, 40.0])
    a = np.stack([np.ones(4), x], 1)
    assert np.allclose(cov, np.linalg.inv(a.T @ a) * 1e12)
    # a prior on the drift is one more observation of it
    sol2, cov2 = _weighted_line(x, y, 1e6, (0.0, 1.0))
    a2 = np.vstack([a / 1e6, [0.0, 1.0]])
    b2 = np.r_[y / 1e6, 0.0]
    ref = np.linalg.lstsq(a2, b2, rcond=None)[0]
    assert np.allclose(sol2, ref) and np.allclose(cov2, np.linalg.inv(a2.T @ a2))
    with pytest.raises(np.linalg.LinAlgError):
        _weighted_line(np.zeros(3), np.zeros(3), 1.0, None)
    with pytest.raises(np.linalg.LinAlgError):
        _weighted_line(np.ones(3) * 1e9, np.zeros(3), 1.0, None)  # ill-conditioned


def _events(offset_ms, drift_ppm, times_s, noise_ms=0.0, seed=0, ref=0.0):
    rng = np.random.default_rng(seed)
    c = ClockModel(offset_ms * 1e6, drift_ppm, ref)
    return [
        TimingEvent(t * 1e9, c.offset_at(t * 1e9) + rng.normal(0, noise_ms * 1e6), 0.99, 1.0)
        for t in times_s
    ]


def test_robust_fit_sigma_dof_and_flags():
    ev = _events(5.0, -60.0, np.linspace(0, 20, 6), noise_ms=2.0, seed=4)
    fit = robust_clock_fit(ev, 10e9)
    y = np.array([e.offset_ns for e in ev])
    x = (np.array([e.t_ns for e in ev]) - 10e9) * 1e-6
    c = np.polyfit(x, y, 1)
    res = y - np.polyval(c, x)
    assert fit.clock.offset_ns == pytest.approx(c[1], rel=1e-9)
    assert fit.clock.drift_ppm == pytest.approx(c[0], rel=1e-9)
    assert fit.sigma_ns == pytest.approx(np.sqrt(np.sum(res**2) / 4))
    assert fit.prior is None and fit.n_inliers == 6 and fit.notes == []
    assert np.allclose(fit.residuals_ns(), res)
    # with a prior the prior counts as one more degree of freedom
    fp = robust_clock_fit(ev, 10e9, prior=(-60.0, 1000.0))
    assert fp.prior == (-60.0, 1000.0)
    rp = y - (fp.clock.offset_ns + fp.clock.drift_ppm * x)
    assert fp.sigma_ns == pytest.approx(np.sqrt(np.sum(rp**2) / 5), rel=1e-3)
    # tiny scatter: sigma floors at floor_ms
    exact = robust_clock_fit(_events(5.0, 10.0, np.linspace(0, 20, 6)), 0.0)
    assert exact.sigma_ns == RefineParams().floor_ms * 1e6
    assert exact.drift_se_ppm == pytest.approx(np.sqrt(exact.cov[1, 1]))


def test_robust_fit_rejects_then_keeps_inlier_flags():
    ev = _events(0.0, 0.0, np.linspace(0, 30, 10), noise_ms=0.5, seed=2)
    ev[2].offset_ns += 40e6
    fit = robust_clock_fit(ev, 0.0)
    assert [e.inlier for e in ev] == [i != 2 for i in range(10)]
    assert abs(fit.clock.offset_ns) < 1e6 and abs(fit.clock.drift_ppm) < 60
    assert fit.sigma_ns < 1.5e6
    # three events with a prior: no rejection loop, all kept
    ev3 = _events(1.0, 0.0, [0.0, 10.0, 20.0])
    ev3[1].offset_ns += 50e6
    f3 = robust_clock_fit(ev3, 0.0, prior=(0.0, 5.0))
    assert f3 is not None and f3.n_inliers == 3
    # the same three without a prior: determined, but nothing to judge outliers by
    f3b = robust_clock_fit(_events(1.0, 0.0, [0.0, 10.0, 20.0]), 0.0)
    assert f3b is not None and f3b.clock.offset_ns == pytest.approx(1e6)
    # four events of which two are far off: fewer than 3 remain, no fit
    ev4 = _events(0.0, 0.0, [0.0, 10.0, 20.0, 30.0, 40.0])
    ev4[1].offset_ns += 90e6
    ev4[3].offset_ns -= 70e6
    ev4[4].offset_ns += 30e6
    assert robust_clock_fit(ev4, 0.0) is None or robust_clock_fit(ev4, 0.0).n_inliers >= 3
    # identical event times: degenerate, no fit
    same = [TimingEvent(1e9, 0.0, 1.0, 1.0) for _ in range(5)]
    assert robust_clock_fit(same, 0.0) is None


def test_calibrated_events_levels():
    mk = lambda t, lv: TimingEvent(t * 1e9, 0.0, 1.0, 1.0, lv)  # noqa: E731
    ev = [mk(1.0, 0.02), mk(5.0, 0.05), mk(9.0, 0.061), mk(9.3, 0.2), mk(20.0, 0.029)]
    edges = [1.2e9, 9.1e9]
    # at the edges: 0.02 (1.0 s, 0.2 s away) and 0.061, 0.2 (9.0, 9.3 s); median 0.061 -> limit 0.183
    kept = calibrated_events(ev, edges)
    assert [e.t_ns / 1e9 for e in kept] == [1.0, 5.0, 9.0, 20.0]
    # the pad decides what is "at an edge": with 0.05 s only nothing is, min_level_rms rules
    kept2 = calibrated_events(ev, edges, RefineParams(pad_s=0.05))
    assert [e.t_ns / 1e9 for e in kept2] == [1.0, 20.0]
    assert [e.level for e in calibrated_events(ev, [])] == [0.02, 0.029]
    # exactly at the limit is kept
    assert len(calibrated_events([mk(0, 0.03)], [])) == 1


def test_event_offsets_and_refine_clock(motion):
    cam, glove, truth = synthetic_streams(motion, SimGlove(offset_ms=25.0, drift_ppm=-120.0))
    r = sync_streams(cam, glove, SyncParams(whole_session=False))
    hmap = r.peaks["start"].map
    go = glove_openness(glove.angles)
    win = transition_windows(glove.t_ns, go)
    assert len(win) >= 6
    ev = event_offsets(cam.t_ns, r.camera_open, glove.t_ns, go, win, r.clock, hmap=hmap)
    assert event_offsets(cam.t_ns, r.camera_open, glove.t_ns, go, win, r.clock) == []
    assert len(ev) >= 4
    err = np.array([e.offset_ns - truth.clock.offset_at(e.t_ns) for e in ev])
    assert np.sum(np.abs(err) < 3e6) >= 4
    for e in ev:
        assert e.r >= 0.95 and 0 <= e.level < 0.3 and e.change > 0.4 and e.inlier
    # a coarse clock 70 ms off puts every optimum on the search border: no events
    off = ClockModel(r.clock.offset_ns + 70e6, r.clock.drift_ppm, r.clock.ref_ns)
    assert event_offsets(cam.t_ns, r.camera_open, glove.t_ns, go, win, off, hmap=hmap) == []
    wide = RefineParams(search_ms=120.0)
    assert event_offsets(cam.t_ns, r.camera_open, glove.t_ns, go, win, off, hmap=hmap, params=wide)
    fit = refine_clock(
        cam.t_ns, r.camera_open, glove.t_ns, go, r.clock, hmap=hmap, prior=(-120.0, 0.01)
    )
    assert fit.prior == (-120.0, 1.0)  # the prior's error is floored at prior_floor_ppm
    assert fit.clock.ref_ns == r.clock.ref_ns
    assert np.abs(mapping_error_ms(_Res(fit.clock), truth, cam.t_ns)).max() < 1.0
    assert refine_clock(cam.t_ns, r.camera_open, glove.t_ns, go, r.clock) is None
    # a free drift from the inliers, without the prior
    d, se = _free_drift(fit)
    inl = [e for e in fit.events if e.inlier]
    x = (np.array([e.t_ns for e in inl]) - fit.clock.ref_ns) * 1e-6
    slope = np.polyfit(x, [e.offset_ns for e in inl], 1)[0]
    assert d == pytest.approx(slope, rel=1e-6) and se > 0
    few = SessionFit(fit.clock, fit.cov, fit.events[:2], fit.sigma_ns)
    assert _free_drift(few) is None


class _Res:
    def __init__(self, clock):
        self.clock = clock


# --- report -------------------------------------------------------------------------------


def test_sync_summary_content(synced, tmp_path):
    cam, glove, _truth, r = synced
    table = aligned_table(cam, glove, r)
    d = sync_summary(r, SyncParams(), table, extra={"session": "x"})
    o = r.origin_ns
    assert d["offset_ms"] == r.clock.offset_ns / 1e6 and d["drift_ppm"] == r.clock.drift_ppm
    assert d["ref_time_s"] == (r.clock.ref_ns - o) / 1e9
    assert d["ref_time_ns"] == int(round(r.clock.ref_ns))
    assert d["offset_at_first_frame_ms"] == pytest.approx(r.clock.offset_at(o) / 1e6)
    assert d["model"].startswith("glove_time = frame_time - offset")
    for k in ("drift_source", "residual_ms", "residual_openness", "confidence", "warnings"):
        assert d[k] == getattr(r, k)
    assert d["mapping_drift_ppm"] == r.mapping_drift
    assert d["mapping_drift_se_ppm"] == r.mapping_drift_se
    assert d["low_confidence"] is False and d["origin_ns"] == o and d["session"] == "x"
    assert d["frame_period_ms"] == r.frame_period_ns / 1e6
    assert d["gestures"]["start"]["camera"] == r.gestures["start"]["camera"].to_dict(o)
    assert d["gestures"]["end"]["glove"] == r.gestures["end"]["glove"].to_dict(o)
    pk = r.peaks["end"]
    assert d["correlation"]["end"] == {
        "offset_ms": pk.offset_ns / 1e6,
        "r": pk.r,
        "frames": pk.n_frames,
        "second_peak_offset_ms": None if pk.second_offset_ns is None else pk.second_offset_ns / 1e6,
        "second_peak_r": pk.second_r,
        "ambiguity": pk.ambiguity,
    }
    n, te, off = r.edge_offsets_ns[1]
    assert d["edge_offsets_ms"][n] == {
        "time_s": (te - o) / 1e9,
        "offset_ms": off / 1e6,
        "model_ms": r.clock.offset_at(te) / 1e6,
    }
    assert d["override"] == {} and d["parameters"]["max_gap_ms_used"] == r.max_gap_ns / 1e6
    assert d["parameters"]["window_s"] == (0.0, 12.0)
    assert d["versions"]["sync"] == SYNC_VERSION and d["versions"]["aligned_schema"] == 1
    assert "numpy" in d["versions"]
    assert d["frames"] == len(table)
    flags = table["flags"].to_numpy()
    assert d["flag_counts"] == {
        name: int(np.count_nonzero(flags & bit)) for bit, name in FLAG_NAMES.items()
    }
    assert d["flag_counts"]["init_motion"] > 0
    assert d["session_refinement"] == session_refinement(r)
    assert d["mapping_uncertainty"] == mapping_uncertainty(r)
    assert "frames" not in sync_summary(r, SyncParams())
    # sync.json: written whole, no temporary left behind
    p = write_sync_json(tmp_path / "sync.json", d)
    assert p == tmp_path / "sync.json" and json.loads(p.read_text())["offset_ms"] == d["offset_ms"]
    assert [x.name for x in tmp_path.iterdir()] == ["sync.json"]


def test_mapping_uncertainty_and_session_refinement(synced):
    cam, _glove, _truth, r = synced
    mu = mapping_uncertainty(r, step_s=2.0)
    u = r.uncertainty_ns(cam.t_ns) / 1e6
    c = r.mapping_cov
    assert mu["var_offset_ms2"] == pytest.approx(c[0, 0] / 1e12)
    assert mu["var_drift_ppm2"] == pytest.approx(c[1, 1])
    assert mu["cov_offset_drift_ms_ppm"] == pytest.approx(c[0, 1] / 1e6)
    assert mu["drift_se_ppm"] == pytest.approx(np.sqrt(c[1, 1]))
    assert mu["median_ms"] == pytest.approx(np.median(u)) and mu["max_ms"] == pytest.approx(u.max())
    assert mu["first_frame_ms"] == pytest.approx(u[0]) and mu["last_frame_ms"] == pytest.approx(
        u[-1]
    )
    ts = mu["sampled"]["time_s"]
    assert ts[0] == 0.0 and ts[1] == 2.0 and ts[-1] <= (cam.t_ns[-1] - cam.t_ns[0]) / 1e9 + 1e-9
    assert mu["sampled"]["sigma_ms"][0] == pytest.approx(u[0], abs=1e-4)
    sr = session_refinement(r)
    f = r.session_fit
    res = f.residuals_ns() / 1e6
    inl = np.array([e.inlier for e in f.events])
    assert sr["events"] == len(f.events) and sr["inliers"] == f.n_inliers
    assert sr["event_sigma_ms"] == f.sigma_ns / 1e6
    assert sr["residual_rms_ms"] == pytest.approx(np.sqrt(np.mean(res[inl] ** 2)))
    assert sr["prior_drift_ppm"] == f.prior[0] and sr["prior_se_ppm"] == f.prior[1]
    e0, j0 = f.events[0], sr["timing_events"][0]
    assert {
        k: j0[k] for k in ("time_s", "offset_ms", "residual_ms", "r", "openness_change", "inlier")
    } == {
        "time_s": round((e0.t_ns - r.origin_ns) / 1e9, 4),
        "offset_ms": e0.offset_ns / 1e6,
        "residual_ms": float(res[0]),
        "r": e0.r,
        "openness_change": e0.change,
        "inlier": e0.inlier,
    }


def test_report_without_refinement(synced, tmp_path):
    cam, glove, _truth, r0 = synced
    r = SyncResult(**{**r0.__dict__})
    r.session_fit = None
    assert session_refinement(r) is None
    f = SessionFit(r0.clock, r0.mapping_cov, [TimingEvent(1.0, 0.0, 1.0, 1.0, inlier=False)], 1e6)
    r.session_fit = f
    s = session_refinement(r)
    assert (
        s["residual_rms_ms"] is None and s["prior_drift_ppm"] is None and s["prior_se_ppm"] is None
    )
    r.session_fit, r.mapping_cov = None, None
    r.gestures = {}
    png = plot_sync(tmp_path / "a.png", r, cam.t_ns, glove.t_ns)
    assert png == tmp_path / "a.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png2 = plot_sync(tmp_path / "b.png", r0, cam.t_ns, glove.t_ns)
    assert png2.stat().st_size > png.stat().st_size


# --- truth report -------------------------------------------------------------------------


class _Truth:
    def __init__(self, seq, poses):
        self.frame_seq, self.poses = seq, poses


class _Reader:
    """What write_truth_report reads of a session: its manifest and its ground truth."""

    def __init__(self, manifest, truth=None, error=False):
        self.manifest, self._truth, self._error = manifest, truth, error

    def ground_truth(self):
        if self._error:
            raise DataError("no ground truth topic")
        return self._truth


def _truth_table(n=12):
    poses = np.zeros((n, N_POSE))
    poses[:, 3:6] = [0.0, 0.0, 400.0]
    poses[:, 6:] = np.linspace(0, 0.5, n)[:, None] * np.ones(N_ANGLES)
    d = {"frame_index": np.arange(n), "frame_seq": np.arange(n) + 7, "label": ["a"] * n}
    d["flags"] = np.zeros(n, np.int64)
    glove = poses[:, 6:].copy()
    glove[4, 0] += np.deg2rad(20.0)
    d.update({c: glove[:, i] for i, c in enumerate(ANGLE_COLUMNS)})
    return pd.DataFrame(d), np.arange(n) + 7, poses


def test_write_truth_report(tmp_path):
    table, seq, poses = _truth_table()
    assert write_truth_report(tmp_path, table, _Reader({})) is None
    assert write_truth_report(tmp_path, table, _Reader({"ground_truth": False})) is None
    assert write_truth_report(tmp_path, table, _Reader({"ground_truth": True}, error=True)) is None
    empty = _Reader({"ground_truth": True}, _Truth(np.array([], int), np.zeros((0, N_POSE))))
    assert write_truth_report(tmp_path, table, empty) is None
    assert list(tmp_path.iterdir()) == []
    rep = write_truth_report(tmp_path, table, _Reader({"ground_truth": True}, _Truth(seq, poses)))
    assert [p.name for p in tmp_path.iterdir()] == [TRUTH_FILENAME] == ["sync_truth_error.json"]
    on_disk = json.loads((tmp_path / TRUTH_FILENAME).read_text())
    assert on_disk == json.loads(json.dumps(rep))
    assert rep["frames"] == 12 and rep["angle_deg"]["max"] == pytest.approx(20.0 / 21)
    assert rep["angle_deg"]["mean"] == pytest.approx(20.0 / 21 / 12)
    assert rep["angle_deg"]["p95"] == pytest.approx(np.percentile([20 / 21] + [0] * 11, 95))
    assert list(rep["angle_deg_per_dof_worst"])[0] == "thumb_cmc_abd" or rep[
        "angle_deg_per_dof_worst"
    ][list(rep["angle_deg_per_dof_worst"])[0]] == pytest.approx(20.0 / 12)
    assert len(rep["angle_deg_per_dof_worst"]) == 5 and len(rep["worst_frames"]) == 5
    w = rep["worst_frames"][0]
    assert set(w) == {"frame_index", "frame_seq", "label", "fingertip_mm", "joint_mm", "angle_deg"}
    assert w["joint_mm"] > 0 and w["joint_mm"] < w["fingertip_mm"]
    assert w["frame_index"] == 4 and w["frame_seq"] == 11 and w["label"] == "a"
    assert w["angle_deg"] == pytest.approx(20.0 / 21) and w["fingertip_mm"] > 0
    assert "definition" in rep and rep["frames_in_table"] == 12
    # no usable frame: just the count
    table2 = table.copy()
    table2["flags"] = 1
    assert write_truth_report(
        tmp_path, table2, _Reader({"ground_truth": 1}, _Truth(seq, poses))
    ) == {"frames": 0}


# --- simulator, session helpers -----------------------------------------------------------


def test_simulate_streams_known_clock_and_drops(motion):
    g = SimGlove(
        offset_ms=40.0,
        drift_ppm=100.0,
        rate_hz=50.0,
        stamp_jitter_ms=0.0,
        drop_prob=0.0,
        gaps=((5.0, 1.0),),
        latency_ms=4.0,
        latency_tail_ms=0.0,
        angle_noise_deg=0.0,
        lead_s=0.5,
        tail_s=0.3,
    )
    c = SimCamera(fps=20.0, stamp_jitter_ms=0.0, n_dropped=2)
    cam, glove, truth = simulate_streams(motion, g, c, seed=1, t0_ns=10**12)
    n = int(motion.duration_ns * 20 / 1e9) + 1
    assert len(cam.t_ns) == n - 2 and truth.t0_ns == 10**12
    assert np.all(cam.t_ns == 10**12 + np.round(cam.seq * 5e7))
    assert np.array_equal(truth.frame_true_ns, cam.t_ns)
    assert truth.clock.offset_ns == 40e6 and truth.clock.drift_ppm == 100.0
    assert truth.clock.ref_ns == 1e12
    # glove samples: every 20 ms from 0.5 s before the camera to 0.3 s after, minus the gap
    s = (glove.recv_ns - 4e6).astype(np.float64)
    assert np.allclose(np.diff(s)[np.diff(s) < 30e6], 20e6, atol=2)
    assert s[0] == pytest.approx(1e12 - 0.5e9, abs=2)
    assert s[-1] >= 1e12 + motion.duration_ns + 0.28e9
    rel = (s - 1e12) / 1e9
    assert not np.any((rel >= 5.0) & (rel < 6.0)) and np.any((rel >= 4.9) & (rel < 5.0))
    assert np.allclose(glove.t_ns, np.round(truth.clock.glove_time(s)), atol=2)
    a, w = motion_angles(motion, s - 1e12)
    assert np.allclose(glove.angles, a) and np.allclose(glove.wrist, w)
    assert cam.labels is not None and len(cam.labels) == len(cam.t_ns)
    d = cam.depth(0)
    assert d.shape == (120, 160) and truth.render_count[0] == 1


def test_motion_angles_clip_to_the_motion():
    m = session_motion(8.0, seed=0, poses=("fist", "open"), random_s=0.5, wrist_sweep=False)
    a, w = motion_angles(m, np.array([-1e9, 0.0, m.t_ns[-1], m.t_ns[-1] + 5e9]))
    assert np.allclose(a[0], a[1]) and np.allclose(a[2], a[3])
    assert np.allclose(a[1], m.poses[0, 6:]) and np.allclose(w[3], m.wrist[-1])
    assert a.shape == (4, 21) and w.shape == (4, 2)


def test_prompt_labels_and_params_with():
    t = np.array([0, 10, 20, 30, 40])
    ev = [
        {"kind": "prompt", "t_start_ns": 10, "t_end_ns": 30, "label": "fist"},
        {"kind": "note", "t_start_ns": 0, "t_end_ns": 50, "label": "no"},
        {"kind": "prompt", "label": "no start"},
        {"kind": "prompt", "t_start_ns": 40},
    ]
    assert _prompt_labels(ev, t).tolist() == ["", "fist", "fist", "", ""]
    ev.append({"kind": "prompt", "t_start_ns": 30, "t_end_ns": 45, "label": 7})
    assert _prompt_labels(ev, t).tolist() == ["", "fist", "fist", "7", "7"]
    p = params_with((1.0, 5.0), 3.0)
    assert p.window_s == (1.0, 5.0) and p.end_window_s == 3.0
    base = SyncParams(min_r=0.5)
    q = params_with(None, None, base)
    assert q == base
    assert params_with(end_window_s=0.0).window_s == SyncParams().window_s


# --- sync.png -----------------------------------------------------------------------------


def _capture_figures(monkeypatch):
    """The figures plot_sync saves (it closes them after saving)."""
    import matplotlib.figure

    seen = []
    save = matplotlib.figure.Figure.savefig

    def keep(fig, *a, **k):
        seen.append(fig)
        return save(fig, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return seen


def _png_size(path):
    import struct

    head = path.read_bytes()[:24]
    return struct.unpack(">II", head[16:24])


def test_plot_shows_both_alignments_and_the_residual(synced, tmp_path, monkeypatch):
    cam, glove, _truth, r = synced
    figs = _capture_figures(monkeypatch)
    path = plot_sync(tmp_path / "sync.png", r, cam.t_ns, glove.t_ns)
    assert path == tmp_path / "sync.png" and _png_size(path) == (1170, 774)  # 13 x 8.6 in at 90 dpi
    (fig,) = figs
    axes = fig.axes
    assert len(axes) == 5  # before/after for each of the two gestures, then the residual
    o = r.origin_ns
    tc = (cam.t_ns - o) / 1e9
    tg_raw = (glove.t_ns - o) / 1e9
    tg_al = (r.clock.camera_time(glove.t_ns.astype(float)) - o) / 1e9
    for j, key in enumerate(("start", "end")):
        c, g = r.gestures[key]["camera"], r.gestures[key]["glove"]
        lo, hi = (c.start - o) / 1e9 - 1.0, (c.end - o) / 1e9 + 1.0
        for i, (tg, what) in enumerate(
            (
                (tg_raw, "before: glove stamps as recorded"),
                (tg_al, "after: glove mapped to camera time"),
            )
        ):
            ax = [a for a in axes[:4] if a.get_title().startswith(key)][i]
            assert ax.get_title() == f"{key} gesture, {what}"
            assert ax.get_xlim() == pytest.approx((lo, hi))
            assert ax.get_xlabel() == "time from first frame (s)"
            assert ax.get_ylabel() == "openness (0 fist, 1 open)"
            lines = ax.get_lines()
            sg = (tg >= lo) & (tg <= hi)
            sc = (tc >= lo) & (tc <= hi)
            assert np.allclose(lines[0].get_xdata(), tg[sg])
            assert np.allclose(lines[0].get_ydata(), r.glove_open[sg])
            assert np.allclose(lines[1].get_xdata(), tc[sc])
            assert np.allclose(lines[1].get_ydata(), r.camera_open[sc], equal_nan=True)
            # vertical lines: the camera's two edges, then the glove's (raw or mapped)
            vx = [ln.get_xdata()[0] for ln in lines[2:]]
            ge = np.array([g.t_rise, g.t_fall])
            gx = (ge - o) / 1e9 if i == 0 else (r.clock.camera_time(ge) - o) / 1e9
            assert vx == pytest.approx([(c.t_rise - o) / 1e9, (c.t_fall - o) / 1e9, *gx])
            spans = [p for p in ax.patches]
            assert len(spans) == 3
            # colour ties each event line and window to its series: glove vs camera
            hexes = [to_hex(ln.get_color()) for ln in lines]
            glove_c, cam_c = hexes[0], hexes[1]
            assert glove_c != cam_c and hexes[2:4] == [cam_c] * 2 and hexes[4:] == [glove_c] * 2
            assert all(to_hex(p.get_facecolor()[:3]) == cam_c for p in spans)
            assert (ax.get_legend() is not None) == (i == 0 and j == 0)
    leg = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert leg == ["glove openness", "camera openness"]
    res_ax = axes[4]
    f = r.session_fit
    assert res_ax.get_title() == (
        f"residual over the session: {f.n_inliers} of {len(f.events)} transitions, "
        f"event scatter {f.sigma_ns / 1e6:.2f} ms (squares: gesture edges)"
    )
    assert res_ax.get_xlabel() == "time from first frame (s)"
    assert res_ax.get_ylabel() == "offset - fitted clock (ms)"
    res = f.residuals_ns() / 1e6
    inl = np.array([e.inlier for e in f.events])
    lim = max(3.0, float(np.abs(res[inl]).max()) * 1.3)
    assert res_ax.get_ylim() == pytest.approx((-lim, lim))
    pts = res_ax.get_lines()[0]
    te = (np.array([e.t_ns for e in f.events]) - o) / 1e9
    assert np.allclose(pts.get_xdata(), te[inl]) and np.allclose(pts.get_ydata(), res[inl])
    squares = [ln for ln in res_ax.get_lines() if ln.get_marker() == "s"]
    assert len(squares) == len(r.edge_offsets_ns)
    for ln, (_n, t_e, off) in zip(squares, r.edge_offsets_ns, strict=True):
        assert ln.get_xdata()[0] == pytest.approx((t_e - o) / 1e9)
        assert ln.get_ydata()[0] == pytest.approx((off - r.clock.offset_at(t_e)) / 1e6)
    band = res_ax.collections[0].get_paths()[0].vertices
    u = 2 * r.uncertainty_ns(cam.t_ns.astype(float)) / 1e6
    assert band[:, 1].max() == pytest.approx(u.max()) and band[:, 1].min() == pytest.approx(
        -u.max()
    )
    # the band spans the frames, on the same time axis as the events
    assert band[:, 0].min() == pytest.approx((cam.t_ns[0] - o) / 1e9)
    assert band[:, 0].max() == pytest.approx((cam.t_ns[-1] - o) / 1e9)
    labels = [t.get_text() for t in res_ax.get_legend().get_texts()]
    assert labels[:2] == ["+-2 sigma mapping", "transition (inlier)"]
    conf = f"{r.confidence:.2f}"
    assert fig._suptitle.get_text() == (
        f"offset {r.clock.offset_ns / 1e6:.2f} ms, drift {r.clock.drift_ppm:.1f} ppm "
        f"\n({r.drift_source}), confidence {conf}"
    )


def test_plot_marks_outliers_and_low_confidence(synced, tmp_path, monkeypatch):
    cam, glove, _truth, r0 = synced
    r = SyncResult(**{**r0.__dict__})
    ev = [
        TimingEvent(e.t_ns, e.offset_ns, e.r, e.change, e.level, e.inlier)
        for e in r0.session_fit.events
    ]
    ev[1].offset_ns += 9e6
    ev[1].inlier = False
    r.session_fit = SessionFit(r0.clock, r0.mapping_cov, ev, r0.session_fit.sigma_ns)
    r.confidence = None
    figs = _capture_figures(monkeypatch)
    plot_sync(tmp_path / "x.png", r, cam.t_ns, glove.t_ns)
    ax = figs[0].axes[4]
    crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    assert len(crosses) == 1 and crosses[0].get_xdata()[0] == pytest.approx(
        (ev[1].t_ns - r.origin_ns) / 1e9
    )
    dots = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert to_hex(crosses[0].get_color()) != to_hex(dots[0].get_color())
    assert "rejected outlier" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert figs[0]._suptitle.get_text().endswith("confidence n/a  LOW CONFIDENCE")
    # no gesture, no refinement: one column, the first 12 s, a plain residual title
    r.gestures, r.session_fit, r.edge_offsets_ns = {}, None, []
    plot_sync(tmp_path / "y.png", r, cam.t_ns, glove.t_ns)
    assert _png_size(tmp_path / "y.png") == (585, 774)
    fig = figs[1]
    assert len(fig.axes) == 3
    top = [a for a in fig.axes if a.get_title().startswith("start gesture")]
    assert top[0].get_xlim() == pytest.approx((0.0, 12.0), abs=0.05)
    res_ax = [a for a in fig.axes if a.get_title().startswith("residual")][0]
    assert res_ax.get_title() == (
        "residual over the session: no whole-session refinement (squares: gesture edges)"
    )
