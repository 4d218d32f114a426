"""aligned.parquet's flags, integer columns and palm arch, on streams built by hand (mutation tests).

Every expected value is derived from the stream layout (``dbtools.aligned``'s schema): which
frames lie in a glove gap or outside the glove span, which frame follows a dropped camera frame.
"""

from __future__ import annotations

import numpy as np
from test_mut_sync_more import _plain_result

from dbtools.aligned import (
    FLAG_CAMERA_GAP,
    FLAG_GLOVE_GAP,
    FLAG_INIT_MOTION,
    FLAG_OUTSIDE_GLOVE,
)
from dbtools.handmodel import N_ANGLES
from sync.align import aligned_table
from sync.clockfit import ClockModel
from sync.events import Gesture
from sync.streams import CameraStream, GloveStream

MS = 1_000_000


def _glove(t_ms, palm_arch=None):
    t = np.asarray(t_ms, np.int64) * MS
    return GloveStream(t, np.zeros((len(t), N_ANGLES)), palm_arch=palm_arch)


def test_flags_of_glove_gaps_span_and_camera_drops_combine():
    """Camera frames every 100 ms (seq 0..9, seq 6 lost without a time gap, a 300 ms time gap
    before the last frame); glove samples every 10 ms from 150 ms to 1300 ms with a 200 ms hole
    (400..600 ms). Clock: identity. Expected flags per frame, from the layout alone."""
    t_cam = np.array([0, 100, 200, 300, 400, 500, 600, 700, 800, 1100]) * MS
    seq = np.array([0, 1, 2, 3, 4, 5, 7, 8, 9, 12])
    cam = CameraStream(t_cam, seq, openness=np.zeros(10))
    tg = np.r_[np.arange(150, 401, 10), np.arange(600, 1301, 10)]
    glove = _glove(tg)
    r = _plain_result(clock=ClockModel(0.0), max_gap_ns=25e6, frame_period_ns=100e6)
    flags = aligned_table(cam, glove, r)["flags"].to_numpy()
    expected = np.zeros(10, np.int64)
    expected[[0, 1]] |= FLAG_OUTSIDE_GLOVE  # before the first glove sample (150 ms)
    expected[[4, 5]] |= FLAG_GLOVE_GAP  # in [400, 600) ms, the hole between two glove samples
    expected[[6]] |= FLAG_CAMERA_GAP  # seq 5 -> 7 at the regular 100 ms step
    expected[[9]] |= FLAG_CAMERA_GAP  # 300 ms after the previous frame (and seq 9 -> 12)
    assert flags.tolist() == expected.tolist()


def test_camera_gap_does_not_hide_a_glove_flag_on_the_same_frame():
    """A frame after a dropped camera frame that is also in a glove hole carries both bits."""
    t_cam = np.array([0, 100, 200, 400, 500]) * MS
    cam = CameraStream(t_cam, np.array([0, 1, 2, 4, 5]), openness=np.zeros(5))
    glove = _glove(np.r_[np.arange(0, 301, 10), np.arange(450, 501, 10)])
    r = _plain_result(clock=ClockModel(0.0), max_gap_ns=25e6, frame_period_ns=100e6)
    flags = aligned_table(cam, glove, r)["flags"].tolist()
    assert flags == [0, 0, 0, FLAG_CAMERA_GAP | FLAG_GLOVE_GAP, 0]


def test_glove_flags_use_the_mapped_glove_time():
    """The flags judge the glove-clock time of each frame: with the glove 250 ms behind (offset
    +250 ms) a frame at camera time 250 ms is glove time 0 ms, inside the glove span, and one
    at 200 ms is outside it; the identity clock puts every frame inside."""
    t_cam = np.array([200, 250, 300, 350]) * MS
    cam = CameraStream(t_cam, np.arange(4), openness=np.zeros(4))
    glove = _glove(np.arange(0, 401, 10))
    shifted = _plain_result(clock=ClockModel(250e6), frame_period_ns=50e6)
    flags = aligned_table(cam, glove, shifted)["flags"].tolist()
    assert flags == [FLAG_OUTSIDE_GLOVE, 0, 0, 0]
    same = _plain_result(clock=ClockModel(0.0), frame_period_ns=50e6)
    assert aligned_table(cam, glove, same)["flags"].tolist() == [0, 0, 0, 0]


def test_integer_columns_are_exact_int64():
    """frame_seq and frame_time_ns are the camera's own integers, exactly (int64 in the schema;
    a float64 round trip would move a stamp near 2^60 ns by up to 128 ns)."""
    t0 = 2**60 + 7  # float64 spacing is 256 ns here: t0 itself is not representable
    t = t0 + np.arange(4) * 100_000_003
    seq = np.array([2**55 + 1, 2**55 + 2, 2**55 + 3, 2**55 + 4])
    cam = CameraStream(t, seq, openness=np.zeros(4))
    glove = GloveStream(t0 - 10 * MS + np.arange(60) * 10 * MS, np.zeros((60, N_ANGLES)))
    r = _plain_result(clock=ClockModel(0.0, 0.0, float(t0)))
    table = aligned_table(cam, glove, r)
    for col, want in (("frame_time_ns", t), ("frame_seq", seq), ("frame_index", np.arange(4))):
        assert table[col].dtype == np.int64, col
        assert table[col].tolist() == [int(x) for x in want], col


def test_palm_arch_interpolated_at_glove_time_or_nan():
    """palm_arch is linear in glove time; without a palm-arch sensor the column is float NaN."""
    tg = np.arange(0, 1001, 100)
    arch = (tg / 1000.0).astype(np.float32)  # 0 .. 1 over the second
    cam = CameraStream(np.array([150, 420, 900]) * MS, np.arange(3), openness=np.zeros(3))
    r = _plain_result(clock=ClockModel(50e6), frame_period_ns=300e6)  # glove time = t - 50 ms
    table = aligned_table(cam, _glove(tg, palm_arch=arch), r)
    assert np.allclose(table["palm_arch"].to_numpy(), [0.10, 0.37, 0.85], atol=1e-6)
    plain = aligned_table(cam, _glove(tg), r)["palm_arch"]
    assert plain.dtype == np.float64
    assert np.isnan(plain.to_numpy()).all()


def test_gesture_frames_flagged_and_labelled_from_the_camera_gesture():
    """Frames between a camera gesture's start and end get FLAG_INIT_MOTION and its step names;
    the others keep the camera's labels and no flag."""
    g = Gesture("camera", (100e6, 200e6), (300e6, 400e6), (500e6, 600e6), 250e6, 450e6)
    t_cam = np.arange(0, 800, 100) * MS
    cam = CameraStream(t_cam, np.arange(8), openness=np.zeros(8), labels=np.array(["x"] * 8))
    glove = _glove(np.arange(0, 801, 10))
    r = _plain_result(
        clock=ClockModel(0.0), frame_period_ns=100e6, gestures={"end": {"camera": g, "glove": g}}
    )
    table = aligned_table(cam, glove, r)
    assert table["label"].tolist() == [
        "x", "end_fist1", "end_fist1", "end_open", "end_open", "end_fist2", "end_fist2", "x"
    ]  # fmt: skip
    assert table["flags"].tolist() == [0] + [FLAG_INIT_MOTION] * 6 + [0]
