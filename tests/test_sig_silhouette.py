"""dbtools.silhouette: nearest-object silhouette, inscribed circle, bad frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dbtools.silhouette import (
    SegmentationError,
    border_contact,
    inscribed_circle,
    nearest_silhouette,
)


def _scene(h=120, w=160):
    d = np.full((h, w), 3.0, np.float32)  # background wall at 3 m
    cv2.circle(d, (70, 60), 25, 0.8, -1)  # "palm" at 0.8 m
    cv2.rectangle(d, (66, 5), (74, 40), 0.85, -1)  # a finger
    d[10:14, 140:144] = 0.9  # small blob in the band, not connected
    return d


def test_largest_component_in_band():
    d = _scene()
    m = nearest_silhouette(d, 0.25)
    assert m.dtype == np.uint8
    assert m[60, 70] == 1 and m[20, 70] == 1  # palm and finger
    assert m[12, 142] == 0  # smaller component dropped
    assert m[100, 150] == 0  # background


def test_mm_input_equals_metres():
    d = _scene()
    mm = np.round(d * 1000).astype(np.uint16)
    assert np.array_equal(nearest_silhouette(mm), nearest_silhouette(d))


def test_zero_depth_ignored_and_holes_filled():
    d = _scene()
    d[55:58, 60:64] = 0.0  # missing readings on the palm
    d[:, :3] = 0.0
    m = nearest_silhouette(d)
    assert m[56, 62] == 1
    assert m[:, :3].sum() == 0


def test_flying_pixel_does_not_move_band():
    d = _scene()
    d[100, 20] = 0.3  # one outlier much nearer than the hand
    m = nearest_silhouette(d)
    assert m[60, 70] == 1 and m[100, 20] == 0


def test_inscribed_circle_known_disc():
    m = np.zeros((100, 120), np.uint8)
    cv2.circle(m, (57, 43), 20, 1, -1)
    cv2.rectangle(m, (57, 43), (110, 48), 1, -1)  # an "arm" thinner than the disc
    cx, cy, r = inscribed_circle(m)
    assert abs(cx - 57) <= 1 and abs(cy - 43) <= 1
    assert 19.5 <= r <= 21.5


def test_circle_respects_image_border():
    m = np.ones((40, 60), np.uint8)
    cx, cy, r = inscribed_circle(m)
    assert r <= 20.5 and cy - r >= -1


def test_border_contact():
    m = np.zeros((50, 50), np.uint8)
    cv2.circle(m, (25, 25), 10, 1, -1)
    assert border_contact(m) == 0.0
    m[25:, 22:28] = 1  # forearm leaving through the bottom edge
    f = border_contact(m)
    assert 0.0 < f < 0.15


@pytest.mark.parametrize(
    "depth, words",
    [
        (np.zeros((0, 0), np.float32), "empty"),
        (np.zeros((40, 40), np.float32), "no valid"),
        (np.full((40, 40), 1.2, np.float32), "background"),
        (np.full((40, 40), np.nan, np.float32), "no valid"),
    ],
)
def test_bad_frames(depth, words):
    with pytest.raises(SegmentationError, match=words):
        nearest_silhouette(depth)


def test_too_small():
    d = np.full((40, 40), 3.0, np.float32)
    d[5:10, 5:10] = 0.8  # 25 pixels: above the Dmin rank, below min_pixels
    with pytest.raises(SegmentationError, match="too small"):
        nearest_silhouette(d)
