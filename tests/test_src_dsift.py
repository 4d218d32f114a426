"""Grid dense SIFT (recognizers.src.dsift) against OpenCV's SIFT on the same keypoints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recognizers.src.bof import SiftParams, sift_descriptors
from recognizers.src.dsift import dense_sift


def _scene(seed=0, h=128, w=112):
    """A textured gray image: smooth blobs, edges at several angles, a little noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w))
    for _ in range(12):
        cy, cx, s, a = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(4, 20), rng.uniform(-1, 1)
        img += 80 * a * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))
    for _ in range(5):
        th, off = rng.uniform(0, np.pi), rng.uniform(-40, 40)
        img += 30 * ((np.cos(th) * (xx - w / 2) + np.sin(th) * (yy - h / 2)) > off)
    img += rng.normal(0, 2, img.shape)
    return np.clip(img - img.min() + 20, 0, 255).astype(np.uint8)


def _cv2_desc(img, ys, xs, size):
    kps = [cv2.KeyPoint(float(x), float(y), float(size)) for x, y in zip(xs, ys, strict=True)]
    return cv2.SIFT_create().compute(img, kps)[1]


@pytest.mark.parametrize("size", [16.0, 8.0])
def test_grid_sift_is_opencv_sift_on_the_same_keypoints(size):
    for seed in range(3):
        img = _scene(seed)
        ys, xs = np.mgrid[3:128:6, 3:112:6]
        ys, xs = ys.ravel(), xs.ravel()
        ref = _cv2_desc(img, ys, xs, size)
        mine = dense_sift(img, ys, xs, size)
        assert mine.shape == ref.shape == (len(ys), 128)
        # same scale as OpenCV's (unit norm x 512 after the clip at 0.2 of the norm, integers)
        assert np.allclose(np.linalg.norm(mine, axis=1), 512, rtol=1e-2)
        assert np.array_equal(mine, np.rint(mine))
        # and the same entries are 0 (what RootSIFT's square root would magnify)
        assert np.mean((mine == 0) == (ref == 0)) > 0.97
        assert abs(float(mine.max()) - float(ref.max())) < 0.1 * float(ref.max())
        a = ref - ref.mean(1, keepdims=True)
        b = mine - mine.mean(1, keepdims=True)
        corr = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        assert np.median(corr) > 0.99 and corr.min() > 0.9
        # each descriptor's nearest OpenCV descriptor is its own keypoint's
        d2 = ((mine[:, None, :] - ref[None, :, :].astype(np.float32)) ** 2).sum(-1)
        assert np.mean(d2.argmin(1) == np.arange(len(ys))) > 0.97


def test_grid_sift_layout_and_rotation_sense():
    # a vertical step edge (dark left, bright right): gradient along +x = orientation bin 0;
    # a horizontal one (bright on top): gradient along +y (up) = bin 2 of 8 (90 degrees)
    img = np.zeros((64, 64), np.uint8)
    img[:, 32:] = 200
    d = dense_sift(img, np.array([32]), np.array([32]), 16.0)[0].reshape(4, 4, 8)
    assert d[..., 0].sum() > 0.9 * d.sum()
    img2 = np.zeros((64, 64), np.uint8)
    img2[:32, :] = 200
    d2 = dense_sift(img2, np.array([32]), np.array([32]), 16.0)[0].reshape(4, 4, 8)
    assert d2[..., 2].sum() > 0.9 * d2.sum()
    # the subset and the order of the keypoints do not change a keypoint's descriptor
    img3 = _scene(5)
    all_ = dense_sift(img3, np.array([10, 50, 90]), np.array([20, 60, 30]))
    one = dense_sift(img3, np.array([90]), np.array([30]))
    assert np.allclose(all_[2], one[0], atol=1e-3)


def test_dense_modes_agree_on_a_masked_hand_box():
    img = cv2.cvtColor(_scene(7, 200, 180), cv2.COLOR_GRAY2BGR)
    mask = np.zeros((200, 180), np.uint8)
    cv2.ellipse(mask, (90, 100), (60, 80), 15, 0, 360, 1, -1)
    fast = sift_descriptors(img, mask, SiftParams(mode="dense"))
    ref = sift_descriptors(img, mask, SiftParams(mode="dense-opencv"))
    assert fast.shape == ref.shape and len(fast) > 100
    # RootSIFT of both: unit L2 rows
    assert np.allclose(np.linalg.norm(fast, axis=1), 1, atol=1e-4)
    corr = np.sum(fast * ref, 1) / np.linalg.norm(ref, axis=1)
    assert np.median(corr) > 0.99
    with pytest.raises(ValueError, match="sift mode"):
        SiftParams(mode="grid")
