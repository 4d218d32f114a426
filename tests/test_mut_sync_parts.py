"""Known answers for sync's small parts (resampling, aligned table, openness, streams, drift
prior, correlation fit, gesture detector, camera signal), written to kill the mutants that the
broader sync tests let survive (docs/mutation.md).  Small inputs: they also run with
NUMBA_DISABLE_JIT=1 under mutation testing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Slerp
from test_mut_sync_more import _plain_result

from dbtools.aligned import (
    ANGLE_COLUMNS,
    FLAG_CAMERA_GAP,
    FLAG_GLOVE_GAP,
    FLAG_INIT_MOTION,
    FLAG_OUTSIDE_GLOVE,
    POSITION_COLUMNS,
)
from dbtools.errors import DataError
from dbtools.fk import forward_kinematics
from dbtools.handmodel import N_ANGLES, N_POSE, N_WRIST
from dbtools.refposes import reference_angles
from sync.align import aligned_table, gesture_labels
from sync.clockfit import ClockModel, OpennessMap, PeakInfo, _pearson, fit_offset, interp_nan
from sync.events import (
    DetectParams,
    Gesture,
    NoGestureError,
    _crossing,
    _median3,
    _runs,
    describe_window,
    detect_gesture,
)
from sync.gestures import CameraSignal, find_gesture_pair, gesture_levels
from sync.openness import camera_features, camera_openness, glove_openness, normalise
from sync.prior import DRIVER_PRIOR_SE_PPM, mapping_drift_ppm, mapping_prior
from sync.resample import (
    _bracket,
    glove_flags,
    resample_angles,
    resample_wrist,
    wrist_angles,
    wrist_rotation,
)
from sync.streams import CameraStream, GloveStream, SyncParams

# --- helpers ------------------------------------------------------------------------------


def _gesture(stream, t0, scale=1e9):
    """A gesture with holds [t0, t0+1], [t0+2, t0+3], [t0+4, t0+5] (s) and edges at +1.5, +3.5."""
    s = lambda x: (t0 + x) * scale  # noqa: E731
    return Gesture(stream, (s(0), s(1)), (s(2), s(3)), (s(4), s(5)), s(1.5), s(3.5))


def _result(clock, gestures, period=1e8, max_gap=25e6):
    return _plain_result(clock=clock, gestures=gestures, frame_period_ns=period, max_gap_ns=max_gap)


def _square_depth(h=60, w=80, box=(20, 40, 20, 60), z=500):
    d = np.zeros((h, w), np.uint16)
    y0, y1, x0, x1 = box
    d[y0:y1, x0:x1] = z
    return d


def _l_depth():
    """An L of two 20x20 squares joined into a 40x40 corner (area 3/4 of its hull minus a bit)."""
    d = np.zeros((80, 80), np.uint16)
    d[20:60, 20:40] = 500
    d[40:60, 40:60] = 500
    return d


# --- resampling ---------------------------------------------------------------------------


def test_bracket_weights_and_clipping():
    t = np.array([0.0, 10.0, 30.0])
    i, w = _bracket(t, np.array([-5.0, 0.0, 5.0, 10.0, 20.0, 30.0, 40.0]))
    assert i.tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert np.allclose(w, [0.0, 0.0, 0.5, 0.0, 0.5, 1.0, 1.0])
    # a repeated time has zero span: weight 0, no division by zero
    i2, w2 = _bracket(np.array([0.0, 0.0, 1.0]), np.array([0.0]))
    assert i2.tolist() == [1] and w2.tolist() == [0.0]


def test_resample_angles_wraps_through_pi():
    t = np.array([0.0, 10.0])
    a = np.array([[np.pi - 0.1], [-np.pi + 0.1]])  # 0.2 rad apart across +-pi
    out = resample_angles(t, a, np.array([2.5, 5.0]))
    assert np.angle(np.exp(1j * (out[0, 0] - (np.pi - 0.05)))) == pytest.approx(0.0, abs=1e-12)
    assert abs(out[1, 0]) == pytest.approx(np.pi, abs=1e-12)
    assert np.all(np.abs(out) <= np.pi)


def test_wrist_rotation_convention_and_inverse():
    flex, abd = np.array([0.3, -0.2]), np.array([0.1, 0.4])
    r = wrist_rotation(flex, abd)
    # R = Rz(-abd) Rx(flex)
    for k in range(2):
        cz, sz = np.cos(-abd[k]), np.sin(-abd[k])
        cx, sx = np.cos(flex[k]), np.sin(flex[k])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        assert np.allclose(r[k].as_matrix(), rz @ rx)
    f2, a2 = wrist_angles(r)
    assert np.allclose(f2, flex) and np.allclose(a2, abd)


def test_resample_wrist_is_slerp():
    t = np.array([0.0, 10.0, 20.0])
    flex = np.array([0.0, 0.6, 0.2])
    abd = np.array([0.3, -0.1, 0.0])
    q = np.array([-1.0, 2.5, 10.0, 17.0, 25.0])
    f, a = resample_wrist(t, flex, abd, q)
    sl = Slerp(t, wrist_rotation(flex, abd))
    fe, ae = wrist_angles(sl(np.clip(q, 0, 20)))
    assert np.allclose(f, fe, atol=1e-9) and np.allclose(a, ae, atol=1e-9)


def test_glove_flags_both_bits():
    t = np.array([0.0, 10.0, 100.0, 110.0])
    flags = glove_flags(t, np.array([-1.0, 5.0, 50.0, 105.0, 111.0]), 20.0)
    assert flags.tolist() == [FLAG_OUTSIDE_GLOVE, 0, FLAG_GLOVE_GAP, 0, FLAG_OUTSIDE_GLOVE]


# --- aligned table ------------------------------------------------------------------------


def test_gesture_labels_by_step():
    t = np.arange(0, 20.5e9, 0.5e9)
    res = _result(
        ClockModel(0.0),
        {
            "start": {"camera": _gesture("camera", 1.0), "glove": _gesture("glove", 1.0)},
            "end": {"camera": _gesture("camera", 12.0), "glove": _gesture("glove", 12.0)},
        },
    )
    labels, inside = gesture_labels(t, res, np.array(["x"] * len(t), dtype=object))
    lab = dict(zip((t / 1e9).round(1), labels, strict=True))
    ins = dict(zip((t / 1e9).round(1), inside, strict=True))
    assert lab[0.5] == "x" and not ins[0.5]
    assert lab[1.0] == "init_fist1" and lab[2.0] == "init_fist1" and ins[1.0]
    assert lab[2.5] == "init_open" and lab[4.0] == "init_open"
    assert lab[4.5] == "init_fist2" and lab[6.0] == "init_fist2" and ins[6.0]
    assert lab[6.5] == "x" and not ins[6.5]
    assert lab[13.0] == "end_fist1" and lab[14.0] == "end_open" and lab[16.5] == "end_fist2"
    assert lab[17.5] == "x"
    assert labels.dtype.kind == "U"


def _glove_stream(n=200, period=10e6, seed=0, palm=False):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * period
    ang = np.cumsum(rng.normal(0, 0.01, (n, N_ANGLES)), axis=0)
    wrist = np.stack([np.linspace(-0.3, 0.3, n), np.linspace(0.2, -0.1, n)], 1)
    return GloveStream(t, ang, wrist, np.linspace(0, 1, n) if palm else None)


def test_aligned_table_maps_through_the_clock():
    g = _glove_stream(palm=True)
    clock = ClockModel(offset_ns=-35e6, drift_ppm=200.0, ref_ns=0.5e9)
    seq = np.array([0, 1, 2, 3, 5, 6, 7, 8, 9, 10])  # frame 4 dropped
    t = (seq * 100e6 + 50e6).astype(np.int64)
    t[7] += 60e6  # a late frame: 160 ms after the previous one (> 1.5 periods)
    cam = CameraStream(t, seq, openness=np.zeros(len(t)), labels=np.array(["p"] * len(t)))
    res = _result(clock, {}, period=100e6, max_gap=25e6)
    tab = aligned_table(cam, g, res)
    q = clock.glove_time(t.astype(np.float64))
    assert tab["glove_time_ns"].tolist() == np.round(q).astype(np.int64).tolist()
    assert tab["frame_index"].tolist() == list(range(len(t)))
    assert tab["frame_seq"].tolist() == seq.tolist()
    assert tab["frame_time_ns"].tolist() == t.tolist()
    for k in (0, 7, 20):
        expect = np.interp(q, g.t_ns.astype(float), g.angles[:, k])
        assert np.allclose(tab[ANGLE_COLUMNS[k]], expect, atol=1e-12)
    assert np.allclose(tab["palm_arch"], np.interp(q, g.t_ns.astype(float), g.palm_arch))
    flex, abd = resample_wrist(g.t_ns.astype(float), g.wrist[:, 0], g.wrist[:, 1], q)
    assert np.allclose(tab["wrist_flex"], flex) and np.allclose(tab["wrist_abd"], abd)
    poses = np.zeros((len(t), N_POSE))
    poses[:, N_WRIST:] = tab[list(ANGLE_COLUMNS)].to_numpy()
    pos = forward_kinematics(poses).reshape(len(t), -1)
    assert np.allclose(tab[list(POSITION_COLUMNS)].to_numpy(), pos)
    gap = (tab["flags"].to_numpy() & FLAG_CAMERA_GAP) > 0
    assert np.flatnonzero(gap).tolist() == [4, 7]  # after the dropped frame, and the late one
    assert (tab["label"] == "p").all()
    # the first frame lies before the glove's first sample once mapped (offset > 0 shift back)
    assert ((tab["flags"].to_numpy() & FLAG_OUTSIDE_GLOVE) > 0).tolist() == (
        ((q < 0) | (q > g.t_ns[-1])).tolist()
    )


def test_aligned_table_without_palm_arch_or_labels():
    g = _glove_stream(palm=False)
    t = np.arange(10) * 100e6 + 50e6
    cam = CameraStream(t, np.arange(10), openness=np.zeros(10))
    res = _result(
        ClockModel(0.0),
        {"start": {"camera": _gesture("camera", 0.2, 1e8), "glove": _gesture("glove", 0.2, 1e8)}},
        period=100e6,
    )
    tab = aligned_table(cam, g, res)
    assert tab["palm_arch"].isna().all()
    init = (tab["flags"].to_numpy() & FLAG_INIT_MOTION) > 0
    # gesture from 20 ms to 70 ms (scale 1e8 ns): frames at 50 ms only... and up to 0.7e9
    assert init.tolist() == [(0.2e8 <= x <= 5.2e8) for x in t]
    assert tab["label"].tolist()[0] == "init_fist1" and tab["label"].tolist()[-1] == ""


# --- openness -----------------------------------------------------------------------------


def test_glove_openness_reference_scale():
    a = np.stack([reference_angles("fist"), reference_angles("open")])
    assert np.allclose(glove_openness(a), [0.0, 1.0])
    half = 0.5 * (a[0] + a[1])
    assert 0.05 < glove_openness(half[None])[0] < 0.95
    with pytest.raises(ValueError, match="shape"):
        glove_openness(np.zeros((3, N_ANGLES - 1)))
    with pytest.raises(ValueError, match="shape"):
        glove_openness(np.zeros(N_ANGLES))


def test_camera_features_square_and_l_shape():
    d, beyond, area = camera_features(_square_depth())
    assert area == 20 * 40 and d == pytest.approx(0.0, abs=0.01)
    # the 20x40 box: inscribed circle radius ~10 px; pixels beyond 16 px of its centre
    assert 0 < beyond < 10
    d2, _b2, area2 = camera_features(_l_depth())
    assert area2 == 20 * 40 + 20 * 20
    # hull of the L: the 40x40 square minus the triangle cut by the diagonal (~1400 px^2)
    assert d2 == pytest.approx(1 - 1200 / 1400, abs=0.03)
    nan3 = camera_features(np.zeros((40, 40), np.uint16))
    assert all(np.isnan(x) for x in nan3)


def test_camera_openness_list_and_callable():
    frames = [_square_depth(), _l_depth(), np.zeros((40, 40), np.uint16)]
    v = camera_openness(frames)
    assert v.shape == (3,) and v[1] > v[0] + 0.05 and np.isnan(v[2])
    seen = []

    def depth(i):
        seen.append(i)
        return frames[i]

    v2 = camera_openness(depth, indices=np.array([1, 0]))
    assert seen == [1, 0] and np.allclose(v2, v[[1, 0]])
    assert isinstance(seen[0], int)
    with pytest.raises(ValueError, match="indices"):
        camera_openness(depth)


def test_normalise_rejects_non_finite_levels():
    for lo, hi in ((np.nan, 1.0), (0.0, np.inf), (0.5, 0.5)):
        with pytest.raises(ValueError, match="cannot normalise"):
            normalise(np.zeros(3), lo, hi)
    assert np.isnan(normalise(np.array([np.nan]), 0.0, 2.0)[0])
    assert normalise(np.array([3.0]), 1.0, 2.0)[0] == 2.0  # not clipped


# --- streams ------------------------------------------------------------------------------


def test_camera_stream_validation():
    with pytest.raises(ValueError, match="must be"):
        CameraStream(np.arange(3), np.arange(4), openness=np.zeros(3))
    with pytest.raises(ValueError, match="must be"):
        CameraStream(np.zeros((2, 2)), np.zeros((2, 2)), openness=np.zeros(2))
    with pytest.raises(ValueError, match="depth frames or a precomputed openness"):
        CameraStream(np.arange(3), np.arange(3))
    with pytest.raises(ValueError, match="one value per frame"):
        CameraStream(np.arange(3), np.arange(3), openness=np.zeros(2))
    c = CameraStream([1.7, 2.2, 3.9], [0, 1, 2], openness=np.zeros(3))
    assert c.t_ns.dtype == np.int64 and c.seq.dtype == np.int64 and c.t_ns.tolist() == [1, 2, 3]
    assert CameraStream(np.arange(2), np.arange(2), depth=[0, 0]).openness is None


def test_glove_stream_validation_and_defaults():
    g = GloveStream(np.arange(4), np.zeros((4, N_ANGLES)))
    assert g.wrist.shape == (4, 2) and not g.wrist.any() and g.recv_ns is None
    assert g.angles.dtype == np.float64 and g.t_ns.dtype == np.int64
    with pytest.raises(ValueError, match=r"glove angles must be \(4, 21\)"):
        GloveStream(np.arange(4), np.zeros((4, N_ANGLES - 1)))
    with pytest.raises(ValueError, match=r"glove wrist must be \(4, 2\)"):
        GloveStream(np.arange(4), np.zeros((4, N_ANGLES)), np.zeros((4, 3)))
    g2 = GloveStream(np.arange(4), np.zeros((4, N_ANGLES)), recv_ns=[1.5, 2.5, 3.5, 4.5])
    assert g2.recv_ns.dtype == np.int64


def test_sync_params_defaults_documented():
    p = SyncParams()
    d = p.to_dict()
    assert d["window_s"] == (0.0, 12.0) and d["end_window_s"] == 12.0
    assert d["max_offset_s"] == 2.0 and d["search_s"] == 1.0 and d["pad_s"] == 0.8
    assert d["min_camera_contrast"] == 0.08 and d["max_gap_ms"] is None
    assert d["ambiguity_warn"] == 0.85 and d["min_r"] == 0.8 and d["whole_session"] is True
    assert d["detect"]["low"] == 0.3 and d["refine"]["reject_k"] == 3.0


# --- drift prior --------------------------------------------------------------------------


def _stamps(drift_ppm, n=1500, seed=5, span=30e9):
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0, span, n))
    stamp = (s - 2e6 - drift_ppm * 1e-6 * s).astype(np.int64)
    recv = (s + 0.5e6 + rng.exponential(2e6, n)).astype(np.int64)
    return stamp, recv


def test_mapping_drift_rejects_a_bad_bin_minimum():
    stamp, recv = _stamps(-40.0)
    d0, _ = mapping_drift_ppm(stamp, recv)
    # one sample received impossibly early (a host-clock step): the lower envelope dips 20 ms in one bin
    recv2 = recv.copy()
    recv2[len(recv) // 3] -= 20_000_000
    d1, se1 = mapping_drift_ppm(stamp, recv2)
    # recv - stamp grows by the glove's 40 ppm: the envelope slope is -40 ppm
    assert d0 == pytest.approx(-40.0, abs=3) and d1 == pytest.approx(-40.0, abs=3)
    assert se1 < 3
    # bins: 4 of them are enough, 3 are not
    assert np.isfinite(mapping_drift_ppm(stamp, recv, n_bins=4)[0])
    with pytest.raises(ValueError):
        mapping_drift_ppm(stamp, recv, n_bins=3)


def test_mapping_drift_standard_error_matches_the_scatter():
    rng = np.random.default_rng(1)
    g = np.linspace(0, 20e9, 20 * 40)
    recv = g + 7e-6 * g + 1e6 + rng.uniform(0, 0.05e6, len(g))
    d, se = mapping_drift_ppm(g, recv, n_bins=20)
    assert d == pytest.approx(7.0, abs=0.5)
    # bin minima scatter by ~1 us over 20 s: the slope is known to a small fraction of a ppm
    assert 0 < se < 0.5


def test_mapping_prior_needs_more_than_100_samples():
    stamp, recv = _stamps(30.0, n=101)
    ang = np.zeros((101, N_ANGLES))
    p = mapping_prior(GloveStream(stamp, ang, recv_ns=recv, mapping_drift_ppm=3.0))
    assert p.source.startswith("clock mapping")
    p100 = mapping_prior(
        GloveStream(stamp[:100], ang[:100], recv_ns=recv[:100], mapping_drift_ppm=3.0)
    )
    assert p100.drift_ppm == 3.0 and p100.source == "glove driver clock mapping"
    assert p100.se_ppm == DRIVER_PRIOR_SE_PPM == 50.0
    # receive times too sparse for 4 bins: the driver's figure
    few = np.r_[np.arange(95) * 1_000_000, [10e9, 10.1e9, 20e9, 20.1e9, 30e9, 30.1e9]]
    few = few.astype(np.int64)
    fr = few + 1_000_000
    p2 = mapping_prior(GloveStream(few, np.zeros((101, N_ANGLES)), recv_ns=fr, mapping_drift_ppm=4))
    assert p2.drift_ppm == 4.0 and isinstance(p2.drift_ppm, float)


# --- correlation fit ----------------------------------------------------------------------


def test_clock_model_inverse_and_defaults():
    c = ClockModel(3e6)
    assert c.drift_ppm == 0.0 and c.ref_ns == 0.0
    c2 = ClockModel(-4e6, -150.0, 2e9)
    g = c2.glove_time(np.array([0.0, 9e9]))
    assert np.allclose(c2.camera_time(g), [0.0, 9e9], atol=1e-3)
    assert c2.offset_at(2e9) == -4e6 and c2.offset_at(12e9) == pytest.approx(-4e6 - 1.5e6)


def test_pearson_known_values():
    a = np.arange(10.0)
    assert _pearson(a, 2 * a + 1) == pytest.approx(1.0)
    assert _pearson(a, -a) == pytest.approx(-1.0)
    assert np.isnan(_pearson(a, np.ones(10)))  # no spread
    b = a.copy()
    b[[0, 1]] = np.nan
    assert _pearson(a, b) == pytest.approx(1.0)  # 8 finite pairs suffice
    b[2] = np.nan
    assert np.isnan(_pearson(a, b))
    x = np.array([1.0, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    y = np.array([2.0, 1, 4, 3, 6, 5, 8, 7, 10, 9])
    assert _pearson(x, y) == pytest.approx(np.corrcoef(x, y)[0, 1])


def test_interp_nan_edges_are_inside():
    t = np.array([0.0, 10.0])
    v = interp_nan(t, np.array([1.0, 3.0]), np.array([0.0, 10.0, 10.5]))
    assert v[:2].tolist() == [1.0, 3.0] and np.isnan(v[2])


def test_openness_map_knots_and_decreasing():
    g = np.linspace(0, 1, 101)
    h = OpennessMap.fit(g, 2 - g, n_knots=4)
    inner = g[1:-1]
    assert not h.increasing and np.allclose(h(inner), 2 - inner, atol=0.005)
    assert np.allclose(h.knots, np.linspace(0.01, 0.99, 4))
    assert OpennessMap.fit(g[:16], g[:16], n_knots=8) is not None  # exactly 2 per knot
    assert OpennessMap.fit(g[:15], g[:15], n_knots=8) is None
    gn = g.copy()
    gn[::2] = np.nan
    assert OpennessMap.fit(gn[:32], g[:32], n_knots=8) is not None
    assert OpennessMap.fit(gn[:30], g[:30], n_knots=8) is None
    eq = OpennessMap(np.array([0.0, 1.0]), np.array([1.0, 1.0]))
    assert not eq.increasing


def test_peak_ambiguity_cases():
    z = np.zeros(1)
    mk = lambda r, s: PeakInfo(0.0, r, 1.0, s, z, z)  # noqa: E731
    assert mk(0.8, None).ambiguity == 0.0
    assert mk(0.8, np.nan).ambiguity == 0.0
    assert mk(0.0, 0.5).ambiguity == 0.0
    assert mk(-0.2, 0.5).ambiguity == 0.0
    assert mk(0.8, -0.3).ambiguity == 0.0
    assert mk(0.8, 0.4).ambiguity == pytest.approx(0.5)
    assert PeakInfo(0.0, 1.0, None, None, z, z).n_frames == 0


def _edges_signal(t_s, rise, fall, width=0.3):
    up = 0.5 + 0.5 * np.tanh((t_s - rise) / (width / 4))
    down = 0.5 + 0.5 * np.tanh((t_s - fall) / (width / 4))
    return up - down


def test_fit_offset_with_drift_and_second_peak():
    tc = np.arange(0, 10e9, 1e9 / 30)
    tg = np.arange(-1e9, 11e9, 1e9 / 100)
    clock = ClockModel(21.0e6, 300.0, 5e9)
    gc = clock.camera_time(tg)  # camera instant of each glove stamp
    glove = _edges_signal(gc / 1e9, 3.0, 5.0, 0.6) + _edges_signal(gc / 1e9, 6.2, 8.2, 0.6)
    cam = (
        0.2
        + 0.3 * _edges_signal(tc / 1e9, 3.0, 5.0, 0.6)
        + 0.3 * _edges_signal(tc / 1e9, 6.2, 8.2, 0.6)
    )
    win = (2.0e9, 6.0e9)
    pk = fit_offset(tc, cam, tg, glove, win, 0.0, search_ns=0.1e9, drift_ppm=300.0, ref_ns=5e9)
    assert pk.offset_ns == pytest.approx(21e6, abs=1e6) and pk.r > 0.99
    assert pk.n_frames == int(((tc >= win[0]) & (tc <= win[1])).sum())
    assert len(pk.taus_ns) == 41 and pk.taus_ns[0] == -0.1e9 and pk.taus_ns[-1] == 0.1e9
    # the same window with a wide search sees the second gesture (3.2 s later) as a runner-up
    wide = fit_offset(
        tc, cam, tg, glove, win, 0.0, search_ns=3.4e9, drift_ppm=300, ref_ns=5e9, step_ns=20e6
    )
    assert abs(wide.offset_ns - 21e6) < 5e6
    assert wide.second_offset_ns is not None and abs(wide.second_offset_ns - 21e6) >= 0.25e9
    # a missing-ref window uses its own centre: a 300 ppm drift moves the offset there by 0.6 ms
    own = fit_offset(tc, cam, tg, glove, win, 0.0, search_ns=0.1e9, drift_ppm=300.0)
    assert own.offset_ns == pytest.approx(clock.offset_at(4e9), abs=1e6)
    # a glove gap over the rise: the shift is still found from the fall, r stays high
    many = fit_offset(tc, cam, tg, glove, win, 15e6, search_ns=0.05e9, drift_ppm=300, ref_ns=5e9)
    assert many.offset_ns == pytest.approx(21e6, abs=1e6)


def test_fit_offset_exclusion_keeps_the_runner_up_away():
    tc = np.arange(0, 8e9, 1e9 / 30)
    tg = np.arange(-2e9, 10e9, 1e9 / 100)
    cam = 0.1 + 0.4 * _edges_signal(tc / 1e9, 3.0, 4.5, 0.5)
    glove = _edges_signal(tg / 1e9, 3.0, 4.5, 0.5)
    pk = fit_offset(tc, cam, tg, glove, (2e9, 5.5e9), 0.0, search_ns=0.6e9, exclusion_ns=0.4e9)
    assert pk.offset_ns == pytest.approx(0.0, abs=1e6)
    if pk.second_offset_ns is not None:
        assert abs(pk.second_offset_ns) >= 0.4e9
        k = int(np.argmin(np.abs(pk.taus_ns - pk.second_offset_ns)))
        assert pk.second_r == pytest.approx(pk.curve[k])
        assert pk.second_r < pk.r


# --- gesture detector ---------------------------------------------------------------------


def test_median3_and_runs():
    s = np.array([0.0, 5.0, 0.0, 0.0, 1.0, 1.0])
    assert _median3(s, 3).tolist() == [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    assert _median3(s, 1) is s and _median3(s[:2], 3) is not None
    assert _median3(s[:2], 3).tolist() == [0.0, 5.0]  # shorter than the filter: unchanged
    assert _median3(s, 5).tolist() == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    assert _runs(np.array([], int)) == []
    assert _runs(np.array([1, 1, -1, 0, 0, 0])) == [(1, 0, 1), (-1, 2, 2), (0, 3, 5)]
    assert _runs(np.array([4])) == [(4, 0, 0)]


def test_crossing_interpolates_the_last_crossing():
    t = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    s = np.array([0.0, 1.0, 0.0, 0.2, 1.0])
    assert _crossing(t, s, 0, 4, 0.5, rising=True) == pytest.approx(30.0 + 10 * 0.3 / 0.8)
    assert _crossing(t, s, 0, 2, 0.5, rising=False) == pytest.approx(15.0)
    assert _crossing(t, s, 3, 3, 0.5, rising=True) == 30.0  # none: the span's middle
    assert _crossing(t, np.zeros(5), 1, 3, 0.5, rising=True) == 20.0


def test_detect_gesture_hold_lengths_and_transitions():
    t = np.arange(0, 10e9, 1e7)  # 100 Hz
    ts = t / 1e9
    s = np.where((ts >= 3) & (ts < 5), 1.0, 0.0)
    g = detect_gesture(t, s, stream="glove", where="w", params=DetectParams(median=1))
    assert g.fist1 == (0.0, 2.99e9) and g.open == (3e9, 4.99e9) and g.fist2 == (5e9, 9.99e9)
    assert g.t_rise == pytest.approx(2.995e9) and g.t_fall == pytest.approx(4.995e9)
    # an open hold of exactly min_hold_s counts (its samples span min_hold - dt, plus dt)
    s2 = np.where((ts >= 3) & (ts < 3.25), 1.0, 0.0)
    p = DetectParams(min_hold_s=0.25, median=1)
    assert detect_gesture(t, s2, stream="g", where="w", params=p).open == (3e9, 3.24e9)
    s3 = np.where((ts >= 3) & (ts < 3.24), 1.0, 0.0)
    with pytest.raises(NoGestureError, match="0 open hold"):
        detect_gesture(t, s3, stream="g", where="w", params=p)
    # a slow transition (1.6 s between the holds) is not a gesture; 1.4 s is
    # (a ramp over T s spends 0.4 T between the 0.3 and 0.7 thresholds)
    ramp = np.clip((ts - 1.0) / 4.0, 0, 1) * (ts < 6)
    with pytest.raises(NoGestureError, match="transitions under 1.5 s"):
        detect_gesture(t, ramp, stream="g", where="w", params=DetectParams(median=1))
    ramp2 = np.clip((ts - 1.0) / 3.5, 0, 1) * (ts < 6)
    assert detect_gesture(t, ramp2, stream="g", where="w", params=DetectParams(median=1))
    # a short dip of the open hold is bridged: still one gesture with one open hold
    s4 = s.copy()
    s4[(ts >= 3.9) & (ts < 4.0)] = 0.0
    g4 = detect_gesture(t, s4, stream="g", where="w", params=DetectParams(median=1))
    assert g4.open == (3e9, 4.99e9)


def test_detect_gesture_messages():
    t = np.arange(0, 4e9, 1e8)
    with pytest.raises(NoGestureError, match=r"glove: no usable openness samples here \(4 of 40"):
        s = np.full(40, np.nan)
        s[:4] = 0.0
        detect_gesture(t, s, stream="glove", where="here", hint="do X")
    with pytest.raises(NoGestureError, match="do X$"):
        detect_gesture(t, np.zeros(40), stream="glove", where="here", hint="do X")
    with pytest.raises(NoGestureError, match=r"within 0.00\.\.0.00"):
        detect_gesture(t, np.zeros(40), stream="glove", where="here")
    five = np.zeros(40)
    five[:35] = np.nan
    with pytest.raises(NoGestureError, match="never rose above 0.7"):
        detect_gesture(t, five, stream="camera", where="")
    e = NoGestureError("m")
    assert e.stream == "" and isinstance(e, DataError) and str(e) == "m"
    assert describe_window(3.04e9, 9.96e9, 1e9) == "between 2.0 and 9.0 s of the session"


def test_detect_gesture_ignores_nan_samples_and_picks_first_or_last():
    t = np.arange(0, 12e9, 1e7)
    ts = t / 1e9
    s = np.where(((ts >= 2) & (ts < 3)) | ((ts >= 7) & (ts < 8)), 1.0, 0.0)
    s[(ts > 5) & (ts < 5.5)] = np.nan
    p = DetectParams(median=1)
    first = detect_gesture(t, s, stream="g", where="", params=p)
    last = detect_gesture(t, s, stream="g", where="", params=p, which="last")
    assert first.t_rise == pytest.approx(1.995e9) and last.t_rise == pytest.approx(6.995e9)
    assert last.to_dict()["open_s"] == [7.0, 7.99]
    assert last.to_dict()["stream"] == "g" and last.to_dict()["fall_s"] == 7.995


# --- camera signal and gesture pairs ------------------------------------------------------


def test_camera_signal_computes_only_what_is_asked():
    frames = [_square_depth() if i % 2 else _l_depth() for i in range(6)]
    calls = []

    def depth(i):
        calls.append(i)
        return frames[i]

    cam = CameraStream(np.arange(6) * 100, np.arange(6), depth=depth)
    sig = CameraSignal(cam)
    assert np.isnan(sig.raw).all() and not sig.done.any()
    sel = sig.ensure(100, 300)
    assert sel.tolist() == [False, True, True, True, False, False] and calls == [1, 2, 3]
    sig.ensure(0, 300)
    assert calls == [1, 2, 3, 0] and sig.done.tolist() == [True] * 4 + [False] * 2
    assert sig.raw[2] > sig.raw[1] + 0.05 and np.isnan(sig.raw[5])
    # a list of frames works the same
    cam2 = CameraStream(np.arange(6) * 100, np.arange(6), depth=frames)
    s2 = CameraSignal(cam2)
    s2.ensure(0, 1000)
    assert np.allclose(s2.raw, camera_openness(frames))
    # precomputed openness: nothing to compute, and it is a copy
    o = np.linspace(0, 1, 6)
    s3 = CameraSignal(CameraStream(np.arange(6), np.arange(6), openness=o))
    assert s3.done.all()
    s3.raw[0] = 5
    assert o[0] == 0.0


def _pair_streams(cam_has=True, glove_has=True, lag_s=0.05, cam_open=None):
    t = np.arange(0, 10e9, 1e9 / 30)
    ts = t / 1e9
    s = 0.1 + 0.4 * _edges_signal(ts, 3.0, 5.0) if cam_has else np.full(len(t), 0.2)
    cam = CameraStream(t, np.arange(len(t)), openness=s if cam_open is None else cam_open)
    tg = np.arange(-1e9, 11e9, 1e7)
    go = _edges_signal(tg / 1e9 + lag_s, 3.0, 5.0) if glove_has else np.zeros(len(tg))
    return cam, tg, go


def test_find_gesture_pair_names_the_stream_that_lacks_it():
    p = SyncParams()
    cam, tg, go = _pair_streams()
    sig = CameraSignal(cam)
    g, c = find_gesture_pair(cam, sig, tg, go, (0, 10e9), "first", p, 0.0, "hint!")
    assert c.t_rise == pytest.approx(3.0e9, abs=20e6) and g.t_rise == pytest.approx(2.95e9, 2e7)
    lo, hi = gesture_levels(sig, c)
    assert lo == pytest.approx(0.1, abs=0.01) and hi == pytest.approx(0.5, abs=0.01)
    cam2, tg2, go2 = _pair_streams(glove_has=False)
    with pytest.raises(NoGestureError, match=r"motion found only in the camera \(at 4.0") as e:
        find_gesture_pair(cam2, CameraSignal(cam2), tg2, go2, (0, 10e9), "first", p, 0.0, "h")
    assert e.value.stream == "glove"
    cam3, tg3, go3 = _pair_streams(cam_has=False)
    with pytest.raises(NoGestureError, match=r"only in the glove \(at 3.95 s\).*varied only") as e:
        find_gesture_pair(cam3, CameraSignal(cam3), tg3, go3, (0, 10e9), "first", p, 0.0, "h")
    assert e.value.stream == "camera"
    cam4, tg4, go4 = _pair_streams(cam_has=False, glove_has=False)
    with pytest.raises(NoGestureError, match="either stream between 0.0 and 10.0 s") as e:
        find_gesture_pair(cam4, CameraSignal(cam4), tg4, go4, (0, 10e9), "first", p, 0.0, "h")
    assert e.value.stream == "both"


def test_camera_gesture_needs_silhouettes_and_contrast():
    p = SyncParams()
    n = 300
    cam_open = np.full(n, np.nan)
    cam_open[:100] = 0.2
    cam, tg, go = _pair_streams(cam_open=cam_open)
    with pytest.raises(NoGestureError, match=r"no hand silhouette in 200 of 300 frames") as e:
        find_gesture_pair(cam, CameraSignal(cam), tg, go, (0, 10e9), "first", p, 0.0, "h")
    assert e.value.stream == "camera"
    # contrast: 0.07 apart is too little at the default 0.08
    t = np.arange(0, 10e9, 1e9 / 30)
    low = 0.1 + 0.07 * _edges_signal(t / 1e9, 3.0, 5.0)
    cam5 = CameraStream(t, np.arange(len(t)), openness=low)
    with pytest.raises(NoGestureError, match=r"0.10\.\.0.17 \(< 0.08 apart"):
        find_gesture_pair(cam5, CameraSignal(cam5), tg, go, (0, 10e9), "first", p, 0.0, "h")
    ok = SyncParams(min_camera_contrast=0.05)
    assert find_gesture_pair(cam5, CameraSignal(cam5), tg, go, (0, 10e9), "first", ok, 0.0, "h")


def test_find_gesture_pair_searches_the_camera_near_the_glove_gesture():
    # two gestures in the camera, one in the glove: the camera's is the one near the glove's
    t = np.arange(0, 20e9, 1e9 / 30)
    ts = t / 1e9
    cam_s = 0.1 + 0.4 * (_edges_signal(ts, 3.0, 5.0) + _edges_signal(ts, 13.0, 15.0))
    cam = CameraStream(t, np.arange(len(t)), openness=cam_s)
    tg = np.arange(-1e9, 21e9, 1e7)
    # the glove opens at 13 s after a fist from 10 s (open before): its gesture spans 10..21 s
    go = np.where(tg < 10e9, 1.0, 0.0) + _edges_signal(tg / 1e9, 13.0, 15.0)
    p = SyncParams()
    g, c = find_gesture_pair(cam, CameraSignal(cam), tg, go, (0, 20e9), "first", p, 0.0, "h")
    assert g.start == pytest.approx(10e9, abs=20e6)
    assert c.t_rise == pytest.approx(13e9, abs=40e6)
