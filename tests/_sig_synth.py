"""Synthetic depth images of a 'hand' (disc palm, rectangular fingers, forearm) for SIG tests."""

from __future__ import annotations

import cv2
import numpy as np


def _bar(img, c, ang_deg, length, width, value):
    a = np.radians(ang_deg)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    c = np.asarray(c, float)
    p = np.array(
        [
            c + n * width / 2,
            c + n * width / 2 + d * length,
            c - n * width / 2 + d * length,
            c - n * width / 2,
        ]
    )
    cv2.fillPoly(img, [np.round(p * 16).astype(np.int32)], value, lineType=cv2.LINE_8, shift=4)


def synth_hand(
    fingers=(-60, -90, -120),
    *,
    size=(240, 320),
    centre=(160, 130),
    radius=22.0,
    rotation=0.0,
    finger_len=2.3,
    arm_deg=90.0,
    arm_len=3.0,
    depth=0.8,
    finger_depths=None,
) -> np.ndarray:
    """Depth (H, W) float32 metres: background 3 m, hand at ``depth``.

    Angles in degrees in image coordinates (0 = +x, 90 = down); ``rotation`` turns the whole
    hand in the image plane about ``centre``.
    """
    h, w = size
    img = np.full((h, w), 3.0, np.float32)
    r = float(radius)
    _bar(img, centre, arm_deg + rotation, arm_len * r, 1.5 * r, depth + 0.01)
    for k, f in enumerate(fingers):
        fd = depth - (finger_depths[k] if finger_depths is not None else 0.0)
        _bar(img, centre, f + rotation, finger_len * r, 0.42 * r, fd)
    cv2.circle(img, (int(round(centre[0])), int(round(centre[1]))), int(round(r)), depth, -1)
    return img


def random_signature(rng, k, lo=0.2, hi=0.8):
    """A random SIG signature of k segments whose supports start in [lo, hi) turns (columns as
    ``recognizers.sig.signature.SIG_COLUMNS``)."""
    a = np.sort(rng.uniform(lo, hi, k))
    e = rng.uniform(0.01, 0.12, k)
    S = np.zeros((k, 7))
    S[:, 0], S[:, 1], S[:, 2] = a, (a + e) % 1.0, (a + e / 2) % 1.0
    S[:, 3] = 1 + rng.uniform(0, 2, k)
    S[:, 4] = rng.uniform(0, 1.5, k)
    S[:, 5] = rng.uniform(0.01, 0.3, k)
    S[:, 6] = rng.uniform(-40, 10, k)
    return S
