"""sync's session-folder functions (``sync.session_io``) on small sessions recorded with the real
MCAP writer (``_sync_session``): what is read back is what was written, the gesture windows
decide which frames get a camera openness, bad sessions fail with one clear line, and the
outputs written are the ones the pipeline computed."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _sync_session import (
    GLOVE_NAMES,
    PALM_ARCH,
    hand_depth,
    record_session,
    write_session,
)

from capture import sync_mcap as SM
from capture.session import SessionReader
from capture.sim_motion import session_motion
from dbtools.aligned import EXCLUDE_FLAGS
from dbtools.errors import DataError
from dbtools.handmodel import ANGLE_DOF, N_ANGLES
from sync.align import aligned_table
from sync.openness import camera_channels
from sync.pipeline import sync_streams
from sync.report import sync_summary
from sync.session_io import load_session_streams, sync_session, write_outputs
from sync.streams import SyncParams
from sync.truth import TRUTH_FILENAME


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    motion = session_motion(20.0, seed=3, poses=("fist", "open", "three"), random_s=1.5)
    return record_session(tmp_path_factory.mktemp("rec") / "session", motion)


@pytest.fixture(scope="module")
def loaded(recorded):
    return load_session_streams(recorded.path)


# --- reading a session -------------------------------------------------------------------


def test_streams_read_back_what_was_recorded(recorded, loaded):
    cam, glove, reader = loaded
    assert reader.path == recorded.path
    np.testing.assert_array_equal(cam.t_ns, recorded.camera.t_ns)
    np.testing.assert_array_equal(cam.seq, recorded.camera.seq)
    assert cam.labels.tolist() == [str(x) for x in recorded.camera.labels]
    assert "" not in cam.labels.tolist() and len(set(cam.labels.tolist())) >= 5
    # whole-session sync: every frame has both camera channels, computed from its own depth
    want = np.array([camera_channels(hand_depth(s)) for s in recorded.frame_openness])
    np.testing.assert_array_equal(cam.openness, want[:, 0])
    np.testing.assert_array_equal(cam.hull_area, want[:, 1])
    assert np.ptp(cam.openness) > 0.1  # the hand opens and closes
    g = recorded.glove
    np.testing.assert_array_equal(glove.t_ns, g.t_ns)
    np.testing.assert_array_equal(glove.recv_ns, g.recv_ns)
    np.testing.assert_allclose(glove.angles, g.angles, rtol=0, atol=1e-12)
    np.testing.assert_allclose(glove.wrist, g.wrist, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(glove.palm_arch, np.full(len(g.t_ns), PALM_ARCH))


def _spans_frames(t, spans):
    return np.array([any(a <= x <= b for a, b in spans) for x in t])


@pytest.mark.parametrize("end_window_s", [3.0, 0.0])
def test_gesture_windows_choose_the_frames_measured(recorded, end_window_s):
    p = SyncParams(
        whole_session=False, window_s=(1.0, 4.0), end_window_s=end_window_s, max_offset_s=0.5
    )
    cam, _glove, _r = load_session_streams(recorded.path, p)
    t = recorded.camera.t_ns
    t0, t1, mo = t[0], t[-1], 1.5e9  # max offset + 1 s on both sides of a window
    spans = [(t0 + 1e9 - mo, t0 + 4e9 + mo)]
    if end_window_s:
        spans.append((t1 - 3e9 - mo, t1 + mo))
    inside = _spans_frames(t, spans)
    assert 0 < inside.sum() < len(t)
    assert (np.isfinite(cam.openness) == inside).all()
    assert (np.isfinite(cam.hull_area) == inside).all()
    want = np.array([camera_channels(hand_depth(s)) for s in recorded.frame_openness[inside]])
    np.testing.assert_array_equal(cam.openness[inside], want[:, 0])
    np.testing.assert_array_equal(cam.hull_area[inside], want[:, 1])


def _pose_sample(t, names=GLOVE_NAMES, value=0.1, wrist=(0.2, -0.3)):
    vals = {n: value for n in names}
    for n, v in zip(("wrist_flex", "wrist_abd"), wrist, strict=True):
        if n in vals:
            vals[n] = v
    return (t, t + 3_000_000, tuple(names), [vals[n] for n in names])


def _frames(times, seqs=None):
    seqs = range(len(times)) if seqs is None else seqs
    return [(q, t, hand_depth(0.5 + 0.01 * q)) for q, t in zip(seqs, times, strict=True)]


def test_frames_and_samples_sorted_and_duplicate_stamps_dropped(tmp_path):
    base = 10_000_000_000
    times = [base + 66e6, base, base + 33e6, base + 33e6, base + 99e6]
    frames = _frames([int(x) for x in times], seqs=[2, 0, 1, 7, 3])
    glove = [_pose_sample(base + d, value=0.01 * d / 1e6) for d in (20e6, 0, 10e6, 10e6, 30e6)]
    glove = [(int(t), int(r), n, v) for t, r, n, v in glove]
    glove[3] = (glove[3][0], glove[3][1], glove[3][2], [9.0] * len(GLOVE_NAMES))  # a duplicate
    write_session(tmp_path / "s", frames, glove)
    cam, g, _ = load_session_streams(tmp_path / "s")
    assert cam.t_ns.tolist() == [base, base + 33_000_000, base + 66_000_000, base + 99_000_000]
    assert cam.seq.tolist() == [0, 1, 2, 3]  # the first of two frames with one stamp is kept
    want = [camera_channels(hand_depth(0.5 + 0.01 * q))[0] for q in (0, 1, 2, 3)]
    np.testing.assert_array_equal(cam.openness, want)
    assert cam.labels.tolist() == [""] * 4  # no prompts
    assert g.t_ns.tolist() == [base, base + 10_000_000, base + 20_000_000, base + 30_000_000]
    np.testing.assert_allclose(g.angles[:, 0], [0.0, 0.1, 0.2, 0.3])
    assert g.angles.shape == (4, N_ANGLES)
    np.testing.assert_allclose(g.wrist, [[0.2, -0.3]] * 4)
    assert g.recv_ns.tolist() == [t + 3_000_000 for t in g.t_ns.tolist()]


def test_glove_columns_by_name_with_fallbacks(tmp_path):
    """Model angles are picked by name (any order); the wrist from the first name present
    that is not all NaN; no wrist or palm-arch joint gives zeros / None."""
    names = ("wrist_pitch", "wrist_abd", *reversed(ANGLE_DOF), "wrist_flex", "wrist_yaw")
    t = 10_000_000_000
    vals = [0.7, np.nan, *[0.01 * k for k in range(N_ANGLES)][::-1], np.nan, 0.4]
    glove = [(t + k * 10_000_000, t + k * 10_000_000 + 1, names, vals) for k in range(3)]
    write_session(tmp_path / "a", _frames([t, t + 33_000_000]), glove)
    _, g, _ = load_session_streams(tmp_path / "a")
    np.testing.assert_allclose(g.angles, [[0.01 * k for k in range(N_ANGLES)]] * 3)
    np.testing.assert_allclose(g.wrist, [[0.7, 0.4]] * 3)
    assert g.palm_arch is None
    glove = [
        (t + k * 10_000_000, t + k * 10_000_000, ANGLE_DOF, [0.2] * N_ANGLES) for k in range(3)
    ]
    write_session(tmp_path / "b", _frames([t, t + 33_000_000]), glove)
    _, g, _ = load_session_streams(tmp_path / "b")
    np.testing.assert_array_equal(g.wrist, np.zeros((3, 2)))
    assert g.palm_arch is None


def test_bad_sessions_fail_with_one_clear_line(tmp_path):
    t = 10_000_000_000
    frames = _frames([t, t + 33_000_000])
    ok = [_pose_sample(t), _pose_sample(t + 10_000_000)]
    changed = [ok[0], _pose_sample(t + 10_000_000, names=GLOVE_NAMES[:-1])]
    write_session(tmp_path / "names", frames, changed)
    with pytest.raises(DataError, match=r"glove\.mcap: glove joint names change within"):
        load_session_streams(tmp_path / "names")
    write_session(tmp_path / "empty", frames, [])
    with pytest.raises(DataError, match=r"empty: no glove samples \(/glove/joints\)"):
        load_session_streams(tmp_path / "empty")
    lacking = [_pose_sample(t, names=GLOVE_NAMES[2:])]
    write_session(tmp_path / "lack", frames, lacking)
    with pytest.raises(DataError, match=r"lack: glove joints lack mcp_flex_thumb|lack: glove"):
        load_session_streams(tmp_path / "lack")
    with pytest.raises(DataError) as e:
        load_session_streams(tmp_path / "lack")
    missing = ", ".join(ANGLE_DOF[:2])
    assert str(e.value).endswith(f"glove joints lack {missing} (not model angles)")
    write_session(tmp_path / "noframes", [], ok)
    with pytest.raises(DataError, match=r"noframes: no camera frames in the session"):
        load_session_streams(tmp_path / "noframes")


def test_frames_without_depth_or_unknown_stamps_get_no_openness(tmp_path, monkeypatch):
    """Frames read back with no depth image stay NaN; so do frame_info stamps no frame has."""
    t = 10_000_000_000
    write_session(tmp_path / "s", _frames([t, t + 33_000_000, t + 66_000_000]), [_pose_sample(t)])
    frames = SessionReader.frames

    def some_without_depth(self, color=True, depth=True):
        for i, fr in enumerate(frames(self, color=color, depth=depth)):
            if i == 1:
                fr.depth = None
            if i == 2:
                fr.host_ns += 1  # a frame whose stamp is not in frame_info
            yield fr

    monkeypatch.setattr(SessionReader, "frames", some_without_depth)
    cam, _, _ = load_session_streams(tmp_path / "s")
    assert np.isfinite(cam.openness).tolist() == [True, False, False]
    assert np.isfinite(cam.hull_area).tolist() == [True, False, False]


def _json(d):
    return json.loads(json.dumps(d, default=float))


# --- writing the outputs -----------------------------------------------------------------


@pytest.fixture(scope="module")
def synced(recorded, loaded):
    cam, glove, reader = loaded
    params = SyncParams(whole_session=False)  # the gestures' clock: enough here, and faster
    result = sync_streams(cam, glove, params)
    return cam, glove, reader, params, result


@pytest.fixture
def plots(monkeypatch):
    """The calls of sync.png's plot (its content is tested with the report; drawing it
    takes seconds, too slow for the tests mutation testing runs per mutant)."""
    import sync.session_io as io

    calls = []
    monkeypatch.setattr(io, "plot_sync", lambda *a, **k: calls.append((a, k)))
    return calls


def _check_plot_call(plots, path, result, cam, glove):
    ((args, kw),) = plots
    assert kw == {} and args[0] == path and args[1] is result
    assert args[2] is cam.t_ns and args[3] is glove.t_ns


def test_write_outputs_writes_what_was_computed(synced, tmp_path, plots):
    cam, glove, reader, params, result = synced
    extra = {"session": "x", "glove_samples": 3}
    summary = write_outputs(tmp_path, cam, glove, result, params, extra, reader=reader)
    _check_plot_call(plots, tmp_path / "sync.png", result, cam, glove)
    table = pd.read_parquet(tmp_path / "aligned.parquet")
    pd.testing.assert_frame_equal(table, aligned_table(cam, glove, result))
    assert not list(tmp_path.glob(".*tmp"))
    on_disk = json.loads((tmp_path / "sync.json").read_text())
    truth = json.loads((tmp_path / TRUTH_FILENAME).read_text())
    assert _json(summary) == {**on_disk, "truth_error": truth}
    want = sync_summary(result, params, table, extra)
    assert on_disk["offset_ms"] == pytest.approx(want["offset_ms"])
    assert on_disk["session"] == "x" and on_disk["glove_samples"] == 3
    sig = SM.read_openness(tmp_path / SM.FILENAME)
    keep = np.isfinite(result.camera_open)
    np.testing.assert_array_equal(sig["camera"][0], cam.t_ns[keep])
    np.testing.assert_allclose(sig["camera"][1], result.camera_open[keep])
    gt = np.round(result.clock.camera_time(glove.t_ns)).astype(np.int64)
    np.testing.assert_array_equal(sig["glove"][0], gt)
    np.testing.assert_allclose(sig["glove"][1], result.glove_open)
    # the truth report: every frame has truth; the glove aligned to it is close
    usable = (table["flags"].to_numpy() & EXCLUDE_FLAGS) == 0
    assert truth["frames"] == usable.sum() > 0.9 * len(table)
    assert truth["fingertip_mm"]["median"] < 2.0


def test_write_outputs_without_truth(synced, tmp_path, plots):
    cam, glove, _reader, params, result = synced
    summary = write_outputs(tmp_path, cam, glove, result, params)
    assert "truth_error" not in summary and not (tmp_path / TRUTH_FILENAME).exists()
    assert json.loads((tmp_path / "sync.json").read_text()) == _json(summary)
    assert "session" not in summary and summary["frames"] == len(cam.t_ns)
    for name in ("aligned.parquet", SM.FILENAME):
        assert (tmp_path / name).stat().st_size > 0
    _check_plot_call(plots, tmp_path / "sync.png", result, cam, glove)


def test_write_outputs_of_a_session_without_truth(synced, tmp_path, plots):
    """The reader of a session without ground truth (a real one) adds no truth report."""
    cam, glove, _reader, params, result = synced
    t = 10_000_000_000
    real = write_session(tmp_path / "real", _frames([t, t + 33_000_000]), [_pose_sample(t)])
    out = tmp_path / "out"
    out.mkdir()
    summary = write_outputs(out, cam, glove, result, params, reader=SessionReader(real))
    assert "truth_error" not in summary and not (out / TRUTH_FILENAME).exists()
    assert (out / "sync.json").exists()


# --- the whole command -------------------------------------------------------------------


def test_sync_session_writes_into_the_session(recorded, plots):
    p = SyncParams(
        whole_session=False, window_s=(0.0, 5.0), end_window_s=5.0, max_offset_s=0.5, max_gap_ms=40
    )
    out = sync_session(recorded.path, p, offset_ms=-25.0)
    assert out["offset_ms"] == pytest.approx(-25.0) and out["override"]
    assert out["parameters"]["whole_session"] is False
    assert out["parameters"]["max_gap_ms_used"] == 40.0  # the fit got the params too
    assert out["session"] == str(recorded.path.resolve())
    assert out["glove_samples"] == len(recorded.glove.t_ns)
    assert json.loads((recorded.path / "sync.json").read_text()) == _json(
        {k: v for k, v in out.items() if k != "truth_error"}
    )
    assert out["truth_error"] == json.loads((recorded.path / TRUTH_FILENAME).read_text())
    table = pd.read_parquet(recorded.path / "aligned.parquet")
    assert len(table) == len(recorded.camera.t_ns)
    ((args, _kw),) = plots
    assert args[0] == recorded.path / "sync.png"
    # the camera openness was measured in the gesture windows only (the params reached it)
    assert np.isnan(args[1].camera_raw).any() and np.isfinite(args[1].camera_raw).any()


def test_recorded_session_refines_in_both_camera_channels(recorded, loaded):
    """A recorded session carries both camera channels: the whole-session clock is the
    average of the hull-deficit and the hull-area channels' fits, and it is right."""
    cam, glove, _reader = loaded
    r = sync_streams(cam, glove)
    assert r.session_fit is not None
    assert "averaged with the hull-area channel" in r.drift_source
    assert r.clock.offset_at(r.clock.ref_ns) / 1e6 == pytest.approx(-40.0, abs=1.5)
    assert r.clock.drift_ppm == pytest.approx(60.0, abs=15.0)
