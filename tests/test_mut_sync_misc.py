"""An --offset-ms session without gestures, and the drift prior's standard error (mutation tests)."""

from __future__ import annotations

import numpy as np
import pytest

from dbtools.aligned import FLAG_INIT_MOTION
from dbtools.handmodel import N_ANGLES
from sync.align import aligned_table
from sync.pipeline import sync_streams
from sync.prior import mapping_drift_ppm
from sync.streams import CameraStream, GloveStream


def test_offset_override_without_gestures_gives_a_full_table():
    """No fist-open-fist anywhere, offset given: the clock is that offset, the camera openness
    is unknown (NaN) on every frame, and the aligned table has every frame, none in a gesture."""
    t = np.arange(60) * 50_000_000
    cam = CameraStream(t, np.arange(60), openness=np.full(60, 0.3))
    glove = GloveStream(np.arange(400) * 10_000_000, np.zeros((400, N_ANGLES)))
    r = sync_streams(cam, glove, offset_ms=12.0)
    assert r.gestures == {}
    assert r.clock.offset_ns == 12e6 and r.clock.drift_ppm == 0.0
    assert np.shape(r.camera_open) == (60,) and np.isnan(r.camera_open).all()
    table = aligned_table(cam, glove, r)
    assert len(table) == 60
    assert table["glove_time_ns"].tolist() == (t - 12_000_000).tolist()
    assert not (table["flags"].to_numpy() & FLAG_INIT_MOTION).any()


def test_mapping_drift_standard_error_is_the_least_squares_one():
    """Twenty bins of 3 samples; in each the fastest sample (the bin's minimum of recv - stamp)
    lies on 1 ms + 40 ppm with a few hundred ns of scatter, the other two 2-3 ms later. None is
    rejected, so drift and standard error are those of the least-squares line through the 20
    minima (np.polyfit's covariance: residual sum of squares over n - 2)."""
    rng = np.random.default_rng(5)
    n_bins = 20
    span = 60e9
    edges = np.linspace(0, span, n_bins + 1)
    w = span / n_bins
    stamp = np.concatenate([np.linspace(a + 0.1 * w, a + 0.9 * w, 3) for a in edges[:-1]])
    stamp[0], stamp[-1] = 0.0, span  # the first and last bins start and end on a sample
    fast = np.zeros(3 * n_bins, bool)  # one fast sample per bin
    fast[np.arange(n_bins) * 3 + rng.integers(0, 3, n_bins)] = True
    line = 1e6 + 40e-6 * stamp
    lat = np.where(fast, rng.normal(0, 300, 3 * n_bins), rng.uniform(2e6, 3e6, 3 * n_bins))
    d, se = mapping_drift_ppm(stamp, stamp + line + lat, n_bins=n_bins)
    x, y = stamp[fast], (line + lat)[fast]
    c, cov = np.polyfit(x - x[0], y, 1, cov=True)
    assert d == pytest.approx(c[0] * 1e6, rel=1e-9)
    assert se == pytest.approx(np.sqrt(cov[0, 0]) * 1e6, rel=1e-6)
    assert d == pytest.approx(40.0, abs=0.1)


def _glove_gesture_at(t_ns, t0_s):
    """Glove angles: fist, except an open hand held from t0 + 1 s to t0 + 2.5 s (0.5 s moves)."""
    from dbtools.refposes import reference_angles

    s = t_ns / 1e9 - t0_s
    w = np.clip(np.minimum(2 * (s - 0.5), 2 * (3.0 - s)), 0.0, 1.0)[:, None]
    return (1 - w) * reference_angles("fist")[None] + w * reference_angles("open")[None]


def test_glove_gesture_outside_the_search_windows_is_not_used():
    """The glove's only fist-open-fist is at 20-23 s of a 40 s session, the camera sees no
    motion: the opening gesture is searched in 0..12 s (glove 0..14 s, the largest offset
    added) and the closing one in the last 12 s, so neither stream has one there ("both");
    with the window moved over it, the glove's is found and only the camera lacks one."""
    from sync.events import NoGestureError
    from sync.streams import SyncParams

    t = np.arange(800) * 50_000_000
    cam = CameraStream(t, np.arange(800), openness=np.full(800, 0.3))
    tg = np.arange(4000) * 10_000_000
    glove = GloveStream(tg, _glove_gesture_at(tg.astype(float), 20.0))
    with pytest.raises(NoGestureError) as e:
        sync_streams(cam, glove)
    assert e.value.stream == "both"
    where = "between 0.0 and 12.0 s of the session"  # each stream's message says where it looked
    assert f"glove: no fist-open-fist gesture {where}" in str(e.value)
    assert f"camera: no fist-open-fist gesture {where}" in str(e.value)
    with pytest.raises(NoGestureError) as e:
        sync_streams(cam, glove, SyncParams(window_s=(16.0, 28.0)))
    assert e.value.stream == "camera" and "motion found only in the glove" in str(e.value)


def test_sync_json_records_the_numeric_library_versions():
    """sync.json's provenance names the installed numpy, scipy and pandas (the fit's numbers
    depend on them) and the sync and aligned-schema versions."""
    from importlib.metadata import version

    from test_mut_sync_more import _plain_result

    from dbtools.aligned import SCHEMA_VERSION
    from sync.report import SYNC_VERSION, sync_summary
    from sync.streams import SyncParams

    v = sync_summary(_plain_result(), SyncParams())["versions"]
    for pkg in ("numpy", "scipy", "pandas"):
        assert v[pkg] == version(pkg), pkg
    assert v["sync"] == SYNC_VERSION and v["aligned_schema"] == SCHEMA_VERSION


def test_offset_search_without_glove_data_reports_its_frames():
    """A window whose glove openness is unknown everywhere: no correlation at any shift, the
    coarse guess is returned with r NaN, and the peak still counts the camera frames it had."""
    from sync.clockfit import fit_offset

    t_cam = np.arange(30) * 33_000_000
    s_cam = np.linspace(0.0, 1.0, 30)
    tg = np.arange(200) * 5_000_000
    pk = fit_offset(t_cam, s_cam, tg, np.full(200, np.nan), (0.0, 495e6), 4e6, search_ns=20e6)
    assert pk.offset_ns == 4e6 and np.isnan(pk.r)
    assert pk.n_frames == 16  # frames at 0, 33, ..., 495 ms
    assert pk.second_offset_ns is None and pk.map is None


def test_degenerate_silhouette_has_no_hull_deficit():
    """A silhouette whose hull has no area (a line of pixels) has no deficit (NaN), not a
    division by zero; a filled square has deficit 0."""
    from sync.openness import _deficit

    line = np.array([[[0, 0]], [[5, 0]]], np.int32)
    assert np.isnan(_deficit(line, 0.0))
    square = np.array([[[0, 0]], [[10, 0]], [[10, 10]], [[0, 10]]], np.int32)
    assert _deficit(square, 100.0) == pytest.approx(0.0)


def test_prompt_without_a_label_leaves_its_frames_unlabelled():
    from sync.session_io import _prompt_labels

    t = np.array([0, 10, 20, 30])
    ev = [{"kind": "prompt", "t_start_ns": 0, "t_end_ns": 20}]
    assert _prompt_labels(ev, t).tolist() == ["", "", "", ""]
    ev.append({"kind": "prompt", "t_start_ns": 10, "t_end_ns": 40, "label": "open"})
    assert _prompt_labels(ev, t).tolist() == ["", "open", "open", "open"]
