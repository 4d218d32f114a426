"""Small known-answer tests of sync's parts (clock model, correlation fit, gesture detector,
resampling, drift prior, truth report): fast enough to run under mutation testing."""

from __future__ import annotations

import numpy as np
import pytest

from dbtools.aligned import FLAG_GLOVE_GAP, FLAG_OUTSIDE_GLOVE
from dbtools.handmodel import N_ANGLES, N_POSE
from sync.clockfit import ClockModel, OpennessMap, fit_offset, gap_mask, interp_nan
from sync.events import DetectParams, NoGestureError, detect_gesture
from sync.openness import normalise
from sync.prior import (
    DRIVER_PRIOR_SE_PPM,
    PRIOR_BINS,
    PRIOR_QUANTILES,
    mapping_drift_ppm,
    mapping_prior,
)
from sync.resample import glove_flags, resample_angles
from sync.streams import GloveStream
from sync.truth import truth_report


def _gesture_signal(t_s: np.ndarray, rise: float, fall: float, width: float = 0.3) -> np.ndarray:
    """0 (fist) .. 1 (open) .. 0 with smooth edges centred on ``rise`` and ``fall`` (s)."""
    up = 0.5 + 0.5 * np.tanh((t_s - rise) / (width / 4))
    down = 0.5 + 0.5 * np.tanh((t_s - fall) / (width / 4))
    return up - down


def test_clock_model_sign_and_reference():
    c = ClockModel(offset_ns=10e6, drift_ppm=100.0, ref_ns=1e9)
    # at the reference the glove lags by the offset; 10 s later by offset + 1 ms
    assert float(c.glove_time(1e9)) == pytest.approx(1e9 - 10e6)
    assert c.offset_at(11e9) == pytest.approx(10e6 + 1e6)
    assert float(c.glove_time(11e9)) == pytest.approx(11e9 - 11e6)
    assert float(c.camera_time(c.glove_time(7.5e9))) == pytest.approx(7.5e9, abs=1e-3)


def test_gap_mask_and_interp_nan():
    t = np.array([0.0, 10.0, 20.0, 60.0, 70.0])
    s = np.array([0.0, 1.0, 2.0, 6.0, 7.0])
    q = np.array([-1.0, 5.0, 15.0, 40.0, 65.0, 71.0])
    in_gap, outside = gap_mask(t, q, 25.0)
    assert outside.tolist() == [True, False, False, False, False, True]
    assert in_gap.tolist() == [False, False, False, True, False, False]
    v = interp_nan(t, s, q, 25.0)
    assert np.isnan(v[[0, 3, 5]]).all() and np.allclose(v[[1, 2, 4]], [0.5, 1.5, 6.5])
    v2 = interp_nan(t, s, q)  # without a gap limit only the ends are NaN
    assert np.isnan(v2[[0, 5]]).all() and v2[3] == pytest.approx(4.0)
    flags = glove_flags(t, q, 25.0)
    assert flags[0] == FLAG_OUTSIDE_GLOVE and flags[3] == FLAG_GLOVE_GAP and flags[1] == 0


def test_openness_map_fits_a_monotone_curve():
    g = np.linspace(0, 1, 200)
    c = 0.1 + 0.4 * g**2
    h = OpennessMap.fit(g, c, n_knots=8)
    assert h is not None and h.increasing
    assert np.max(np.abs(h(g) - c)) < 0.01
    assert not OpennessMap(np.array([0.0, 1.0]), np.array([1.0, 0.0])).increasing
    assert OpennessMap.fit(g[:5], c[:5]) is None  # too few samples for 8 knots
    assert OpennessMap.fit(np.ones(50), c[:50]) is None  # no spread


def test_fit_offset_known_shift_and_second_peak():
    tc = np.arange(0, 6e9, 1e9 / 30)  # camera at 30 fps
    tg = np.arange(-1e9, 7e9, 1e9 / 90)  # glove at 90 Hz on its own clock
    lag = 37.3e6  # glove stamps lag the camera by 37.3 ms
    cam = 0.1 + 0.3 * _gesture_signal(tc / 1e9, 2.0, 3.5, width=1.2) ** 1.5
    glove = _gesture_signal((tg + lag) / 1e9, 2.0, 3.5, width=1.2)
    pk = fit_offset(tc, cam, tg, glove, (1.0e9, 4.5e9), 0.0, search_ns=0.3e9)
    assert pk.offset_ns == pytest.approx(lag, abs=1.0e6)
    assert pk.r > 0.99 and pk.n_frames == int(np.sum((tc >= 1e9) & (tc <= 4.5e9)))
    assert pk.map is not None and pk.map.increasing
    assert 0.0 <= pk.ambiguity < 0.9
    # the curve peaks at the best shift
    assert abs(pk.taus_ns[int(np.nanargmax(pk.curve))] - lag) <= 5e6
    # a fixed map fits a single edge
    one = fit_offset(
        tc, cam, tg, glove, (1.5e9, 2.5e9), 10e6, search_ns=0.1e9, fixed_map=pk.map, step_ns=2e6
    )
    assert one.offset_ns == pytest.approx(lag, abs=2.0e6)


def test_fit_offset_without_data_returns_the_guess():
    tc = np.arange(0, 2e9, 1e9 / 30)
    pk = fit_offset(tc, np.full(len(tc), np.nan), tc, np.zeros(len(tc)), (0, 2e9), 5e6)
    assert pk.offset_ns == 5e6 and np.isnan(pk.r) and pk.map is None and pk.ambiguity == 0.0


def test_detect_gesture_times_and_failures():
    t = np.arange(0, 8e9, 1e9 / 90)
    s = _gesture_signal(t / 1e9, 2.0, 4.0)
    g = detect_gesture(t, s, stream="glove", where="here")
    assert g.t_rise / 1e9 == pytest.approx(2.0, abs=0.005)
    assert g.t_fall / 1e9 == pytest.approx(4.0, abs=0.005)
    assert g.centre == pytest.approx(0.5 * (g.t_rise + g.t_fall))
    assert g.start < g.t_rise < g.open[0] < g.open[1] < g.t_fall < g.end
    d = g.to_dict(origin_ns=1e9)
    assert d["rise_s"] == pytest.approx(g.t_rise / 1e9 - 1.0, abs=1e-6)
    assert d["fist1_s"][0] == pytest.approx(g.start / 1e9 - 1.0, abs=1e-6)
    # two gestures: first and last
    s2 = s + _gesture_signal(t / 1e9, 5.5, 7.0)
    assert detect_gesture(t, s2, stream="glove", where="", which="last").t_rise / 1e9 == (
        pytest.approx(5.5, abs=0.01)
    )
    with pytest.raises(NoGestureError, match="never rose above 0.7"):
        detect_gesture(t, 0.5 * s, stream="camera", where="there")
    with pytest.raises(NoGestureError, match="never fell below 0.3"):
        detect_gesture(t, 0.5 + 0.5 * s, stream="camera", where="there")
    # an open hold too short for the detector
    short = _gesture_signal(t / 1e9, 2.0, 2.2, width=0.05)
    with pytest.raises(NoGestureError, match="never fist, open, fist") as e:
        detect_gesture(t, short, stream="glove", where="x", params=DetectParams(min_hold_s=0.5))
    assert e.value.stream == "glove"


def test_normalise_and_resampling():
    assert np.allclose(normalise(np.array([0.1, 0.3, 0.5]), 0.1, 0.5), [0, 0.5, 1])
    with pytest.raises(ValueError):
        normalise(np.zeros(2), 0.2, 0.2)
    t = np.array([0.0, 10.0, 20.0])
    a = np.array([[0.0, 1.0], [1.0, 2.0], [2.0, 3.0]])
    out = resample_angles(t, a, np.array([-5.0, 2.5, 15.0, 25.0]))
    # linear inside, the end samples outside (those frames are flagged, not extrapolated)
    assert np.allclose(out, [[0.0, 1.0], [0.25, 1.25], [1.5, 2.5], [2.0, 3.0]])


def test_mapping_prior_sources():
    rng = np.random.default_rng(3)
    s = np.sort(rng.uniform(0, 20e9, 2000))
    stamp = (s - 5e6 + 60e-6 * s).astype(np.int64)
    recv = (s + 1e6 + rng.exponential(3e6, len(s))).astype(np.int64)
    d, se = mapping_drift_ppm(stamp, recv)
    assert d == pytest.approx(-60.0, abs=5) and 0 < se < 10
    ang = np.zeros((len(s), N_ANGLES))
    p = mapping_prior(GloveStream(stamp, ang, recv_ns=recv))
    d_q, se_q = mapping_drift_ppm(stamp, recv, PRIOR_BINS, PRIOR_QUANTILES)
    assert p is not None and "receive times" in p.source
    assert p.drift_ppm == pytest.approx(d_q) and p.se_ppm == pytest.approx(se_q)
    p2 = mapping_prior(GloveStream(stamp, ang, mapping_drift_ppm=12.0))
    assert p2.drift_ppm == 12.0 and p2.se_ppm == DRIVER_PRIOR_SE_PPM
    assert mapping_prior(GloveStream(stamp, ang)) is None
    with pytest.raises(ValueError, match="too few"):
        mapping_drift_ppm(stamp[:6], recv[:6])


def test_truth_report_known_errors():
    import pandas as pd

    from dbtools.aligned import ANGLE_COLUMNS

    n = 40
    rng = np.random.default_rng(0)
    poses = np.zeros((n, N_POSE))
    poses[:, 3:6] = [10.0, -20.0, 400.0]  # a wrist in front of the camera
    poses[:, 6:] = rng.uniform(0.0, 0.6, (n, N_ANGLES))
    glove = poses[:, 6:].copy()
    glove[7] += np.deg2rad(10.0)  # one frame off by 10 degrees everywhere
    d = {
        "frame_index": np.arange(n),
        "frame_seq": np.arange(n) + 100,
        "label": ["x"] * n,
        "flags": np.zeros(n, np.int64),
    }
    d["flags"][3] = FLAG_GLOVE_GAP  # excluded
    d.update({c: glove[:, i] for i, c in enumerate(ANGLE_COLUMNS)})
    rep = truth_report(pd.DataFrame(d), np.arange(n) + 100, poses)
    assert rep["frames"] == n - 1 and rep["frames_in_table"] == n
    assert rep["angle_deg"]["median"] == pytest.approx(0.0, abs=1e-9)
    assert rep["angle_deg"]["max"] == pytest.approx(10.0)
    assert rep["worst_frames"][0]["frame_index"] == 7
    assert rep["fingertip_mm"]["max"] > 5.0 and rep["fingertip_mm"]["median"] < 1e-6
    assert rep["joint_mm"]["max"] < rep["fingertip_mm"]["max"]


def test_pearson_ignores_nans_and_needs_eight_pairs():
    from sync.clockfit import _pearson

    a = np.arange(12.0)
    b = 2 * a + 1
    b[[2, 5]] = np.nan
    a[7] = np.nan
    assert _pearson(a, b) == pytest.approx(1.0)
    assert _pearson(-a, b) == pytest.approx(-1.0)
    assert np.isnan(_pearson(a[:8], b[:8]))  # 6 valid pairs
    assert _pearson(np.arange(8.0), np.arange(8.0)) == pytest.approx(1.0)  # exactly 8
    assert np.isnan(_pearson(np.ones(10), np.arange(10.0)))  # no spread


def test_last_of_three_gestures():
    t = np.arange(0, 12e9, 1e9 / 90)
    s = sum(_gesture_signal(t / 1e9, a, a + 1.2) for a in (1.5, 5.0, 8.5))
    first = detect_gesture(t, s, stream="glove", where="")
    last = detect_gesture(t, s, stream="glove", where="", which="last")
    assert first.t_rise / 1e9 == pytest.approx(1.5, abs=0.01)
    assert last.t_rise / 1e9 == pytest.approx(8.5, abs=0.01)
