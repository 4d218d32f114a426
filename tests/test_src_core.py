"""Xu et al. SRC: Fourier invariances, SRC class recovery, K-SVD monotonicity, methods and frame errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recognizers.base import FrameError, make_method, method_names
from recognizers.src.classifiers import NearestSubspace, SRCClassifier
from recognizers.src.features import FeatureExtractor, split_length
from recognizers.src.fourier import fourier_descriptor, frequency_order, mask_fourier_descriptor
from recognizers.src.ksvd import ksvd
from recognizers.src.sparse import SparseCoder, class_residuals


def _star(n=400):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 1 + 0.35 * np.cos(5 * t) + 0.12 * np.sin(2 * t + 0.3)
    return np.stack([r * np.cos(t) * 50, r * np.sin(t) * 31], 1)  # deliberately anisotropic


def test_fourier_invariant_to_shift_scale_rotation_start_and_direction():
    P = _star()
    a = fourier_descriptor(P, 20)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    Q = np.roll((P @ R.T) * 3.1 + [250.0, -40.0], 123, axis=0)[::-1]
    b = fourier_descriptor(Q, 20)
    assert np.allclose(a, b, atol=1e-3)
    # and it is discriminative: another shape differs
    c = fourier_descriptor(P * [1.0, 0.5], 20)
    assert np.abs(a - c).max() > 0.05


def test_fourier_known_answer_square():
    # a square traversed at constant speed has harmonics only at k = 1 (mod 4), |F_k| / |F_1| = 1 / k^2
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    c = fourier_descriptor(sq, 10, n_samples=1024)
    order = frequency_order(10)
    assert order.tolist() == [-1, 2, -2, 3, -3, 4, -4, 5, -5, 6]
    expect = np.array([1.0 / k**2 if (k - 1) % 4 == 0 else 0.0 for k in order])
    assert np.allclose(c, expect, atol=2e-4)
    # a circle: nothing but F_1
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    assert np.all(fourier_descriptor(np.stack([np.cos(t), np.sin(t)], 1), 6) < 1e-4)


def test_fourier_on_raster_masks_rotated_and_scaled():
    P = _star() + 200.0
    m1 = np.zeros((400, 400), np.uint8)
    cv2.fillPoly(m1, [np.round(P).astype(np.int32)], 1)
    th = np.deg2rad(33)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    Q = (P - 200.0) @ R.T * 1.6 + 200.0
    m2 = np.zeros((400, 400), np.uint8)
    cv2.fillPoly(m2, [np.round(Q).astype(np.int32)], 1)
    a, b = mask_fourier_descriptor(m1, 12), mask_fourier_descriptor(m2, 12)
    assert np.abs(a - b).max() < 0.01


def test_src_recovers_class_of_sparse_combination():
    rng = np.random.default_rng(3)
    m, k, per = 40, 8, 25
    H = rng.normal(size=(m, k * per))
    H /= np.linalg.norm(H, axis=0)
    cls = np.repeat(np.arange(k), per)
    coder = SparseCoder(H, lam=0.005)
    for trial in range(24):
        c = trial % k
        cols = rng.choice(np.nonzero(cls == c)[0], 3, replace=False)
        h = H[:, cols] @ rng.uniform(0.5, 1.5, 3)
        h /= np.linalg.norm(h)
        t = coder.code(h)
        r = class_residuals(H, h, t, cls, k)
        assert int(np.argmin(r)) == c
        # the code concentrates on the right class
        assert np.abs(t[cls == c]).sum() > 0.8 * np.abs(t).sum()


def test_ksvd_error_decreases_every_iteration_and_updates_negative_atoms():
    rng = np.random.default_rng(5)
    D0 = rng.normal(size=(20, 30))
    D0 /= np.linalg.norm(D0, axis=0)
    G0 = np.zeros((30, 300))
    for j in range(300):
        G0[rng.choice(30, 3, replace=False), j] = rng.normal(size=3)  # signed coefficients
    X = D0 @ G0 + 0.01 * rng.normal(size=(20, 300))
    D, G, err = ksvd(X, 30, 3, 12, seed=1)
    assert len(err) == 13
    assert all(b <= a + 1e-9 for a, b in zip(err, err[1:], strict=False))
    assert err[-1] < 0.6 * err[0]
    assert np.allclose(np.linalg.norm(D, axis=0), 1.0)
    assert np.linalg.norm(X - D @ G) == pytest.approx(err[-1], rel=1e-9)


def test_src_classifier_with_ksvd_and_nearest_subspace_on_clusters():
    rng = np.random.default_rng(7)
    centres = rng.normal(size=(5, 30))
    X = np.vstack([c + 0.15 * rng.normal(size=(60, 30)) for c in centres])
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    y = np.repeat(np.arange(5), 60)
    src = SRCClassifier(lam=0.01, ksvd_atoms=12).fit(X, y)
    assert src.H.shape == (30, 60)
    ns = NearestSubspace(3).fit(X, y)
    for c in range(5):
        h = centres[c] + 0.15 * rng.normal(size=30)
        h /= np.linalg.norm(h)
        assert src.predict_one(h)[0] == c
        assert ns.predict_one(h)[0] == c


def test_methods_registered_and_split():
    names = set(method_names())
    assert {
        "src",
        "src-bof",
        "src-fourier",
        "nn-joint",
        "ns-joint",
        "svm-bof",
        "svm-joint",
    } <= names
    assert split_length(60, 0.6) == (24, 36)
    r = make_method("src")
    assert (r.p, r.q) == (24, 36)
    assert (make_method("src-fourier").p, make_method("svm-bof").q) == (60, 60)


def _hand_pair(textured=True):
    d = np.full((120, 100), 3.0, np.float32)
    col = np.zeros((120, 100, 3), np.uint8)
    mask = np.zeros((120, 100), np.uint8)
    cv2.ellipse(mask, (50, 70), (22, 28), 0, 0, 360, 1, -1)
    for x in (34, 44, 54, 64):
        cv2.line(mask, (x, 60), (x, 20), 1, 7)
    d[mask > 0] = 0.8
    if textured:
        rng = np.random.default_rng(0)
        col[:] = rng.integers(0, 255, (120, 100, 3), dtype=np.uint8)
    return d, col


def test_frame_errors_for_bad_input():
    fx = FeatureExtractor(p_max=20, min_keypoints=3)
    d, col = _hand_pair()
    raw = fx.raw(d, col)
    assert raw.fd.shape == (20,) and len(raw.sift) >= 3
    with pytest.raises(FrameError, match="no valid reading"):
        fx.raw(np.zeros_like(d), col)  # no hand
    with pytest.raises(FrameError, match="differ in size"):
        fx.raw(d, np.zeros((60, 50, 3), np.uint8))
    with pytest.raises(FrameError, match="too few SIFT keypoints"):
        fx.raw(d, np.zeros_like(col))  # flat color: no keypoints
    with pytest.raises(FrameError, match="no color"):
        fx.raw(d, None)
    half = np.full((120, 100), 3.0, np.float32)
    half[:, :40] = 0.8  # a "hand" cut by the border along most of its outline
    with pytest.raises(FrameError, match="border"):
        FeatureExtractor(p_max=20, max_border=0.3).raw(half, col)


class _S:
    def __init__(self, label, depth, color):
        self.label, self.depth_m, self.color, self.intrinsics = label, depth, color, None


def test_recognizer_predict_counts_frame_errors_and_goes_on():
    rng = np.random.default_rng(2)
    train = []
    for lab, fingers in (("two", (44, 54)), ("four", (34, 44, 54, 64))):
        for i in range(12):
            d = np.full((120, 100), 3.0, np.float32)
            m = np.zeros((120, 100), np.uint8)
            cv2.ellipse(m, (50, 72), (22 + i % 3, 28), 0, 0, 360, 1, -1)
            for x in fingers:
                cv2.line(m, (x, 60), (x + i % 2, 18 + i % 4), 1, 7)
            d[m > 0] = 0.8
            train.append(_S(lab, d, rng.integers(0, 255, (120, 100, 3), dtype=np.uint8)))
    rec = make_method("src-fourier", ksvd_atoms=6).fit(train)
    bad = _S("two", np.zeros((120, 100), np.float32), None)
    preds = rec.predict([train[1], bad, train[20]])
    assert preds[0].label == "two" and preds[2].label == "four"
    assert preds[1].error and preds[1].label is None
    # 100x120 crops: no detection, counted (fit from the cache of a second method too)
    assert rec.info()["segmentation"] == {"crop input": 26, "nearest silhouette": 26}
    again = make_method("src-fourier:ksvd_atoms=6").fit(train)
    assert again.info()["segmentation"]["crop input"] == 24


def test_crop_reason_by_geometry():
    from dbtools.camera import Intrinsics
    from recognizers.src.features import crop_reason

    small = np.full((130, 90), 0.8, np.float32)
    assert "crop input" in crop_reason(small, None)  # smaller than a 320x240 frame
    assert crop_reason(np.full((480, 640), 0.8, np.float32), None) is None
    k = Intrinsics(640, 480, 575.8, 575.8, 319.5, 239.5)
    assert crop_reason(np.full((480, 640), 0.8, np.float32), k) is None  # 890 mm wide at 0.8 m
    k2 = Intrinsics(160, 120, 575.8, 575.8, 79.5, 59.5)
    assert "mm wide" in crop_reason(np.full((120, 160), 0.8, np.float32), k2)  # 222 mm: a crop


def test_median_valid_has_no_phantom_depths():
    from numpy.lib.stride_tricks import sliding_window_view

    from dbtools.handseg import median_filter, median_filter_valid

    rng = np.random.default_rng(3)
    d = np.where(rng.random((30, 40)) < 0.3, 0.0, rng.uniform(0.8, 0.9, (30, 40))).astype(
        np.float32
    )
    d[:, :8] = 0.0  # a hole: its rim mixes 0 and 0.8-0.9 m
    out = median_filter_valid(d)
    win = sliding_window_view(np.pad(d, ((1, 2), (1, 2)), mode="edge"), (4, 4)).reshape(30, 40, 16)
    for r, c in [(5, 7), (10, 9), (20, 30)]:
        v = win[r, c][win[r, c] > 0]
        expect = np.median(v) if 2 * len(v) >= 16 else 0.0
        assert out[r, c] == pytest.approx(expect)
    assert np.all((out == 0) | (out >= 0.8))  # no reading between 0 and the surface
    assert np.any((median_filter(d, 4) > 0) & (median_filter(d, 4) < 0.8))  # the plain one has them


class _Seq:
    def __init__(self, depth, seq, frame, intr):
        self.label, self.depth_m, self.color, self.intrinsics = "x", depth, None, intr
        self.sequence, self.frame, self.time_ns = seq, frame, None


def test_whole_frame_pipeline_detects_once_then_tracks_a_sequence():
    from dbtools.camera import Intrinsics
    from dbtools.handseg.templates import TemplateBank

    bank = TemplateBank(lengths_px=(120.0,), angles_deg=(0.0,))
    t = bank.templates[0]
    f = 120.0 * 900.0 / bank.hand_length_mm
    intr = Intrinsics(640, 480, f, f * 1.002, 319.5, 239.5)

    def frame(dx):
        d = np.full((480, 640), 2.5, np.float32)
        d[300:, 100:200] = 1.8  # clutter behind the hand
        x0, y0 = 260 + dx, 140
        sub = d[y0 : y0 + t.mask.shape[0], x0 : x0 + t.mask.shape[1]]
        sub[t.mask > 0] = 0.9
        return d

    fx = FeatureExtractor(p_max=20, use_color=False)  # segment="auto": whole frames
    fds = [fx.raw_sample(_Seq(frame(4 * i), "s1", i, intr)).fd for i in range(5)]
    assert fx.counts["whole frame: detected"] == 1 and fx.counts["whole frame: tracked"] == 4
    assert np.abs(fds[0] - fds[-1]).max() < 0.05  # the same hand, moved
    fx.raw_sample(_Seq(frame(0), "s2", 5, intr))  # another sequence: detect again
    fx.raw_sample(_Seq(frame(0), "s2", 9, intr))  # a gap in the frame numbers: detect again
    assert fx.counts["whole frame: detected"] == 3
    # a frame padded after capture (as the robustness suite's turns do): still a whole frame
    big = np.pad(frame(0), ((40, 40), (30, 30)), constant_values=2.5)
    assert fx.raw_sample(_Seq(big, "s3", 0, intr)).segmentation == ("whole frame: detected",)
    nofx = FeatureExtractor(p_max=20, use_color=False, track=False)
    for i in range(3):
        nofx.raw_sample(_Seq(frame(4 * i), "s1", i, intr))
    assert nofx.counts["whole frame: detected"] == 3


def test_compiled_lasso_path_is_scikit_learns():
    import warnings

    from sklearn.linear_model import lars_path_gram

    from recognizers.src.lasso import lasso_path_end

    rng = np.random.default_rng(11)
    for trial in range(30):
        m, n = 60, int(rng.integers(20, 250))
        H = rng.normal(size=(m, n))
        if trial % 2:  # near-duplicate atoms: the path drops coefficients
            k = n // 2
            H[:, k : 2 * k] = H[:, :k] + 0.05 * rng.normal(size=(m, k))
        H /= np.linalg.norm(H, axis=0)
        h = H[:, :5] @ rng.random(5) + 0.05 * rng.normal(size=m)
        h /= np.linalg.norm(h)
        lam, max_iter = [(0.001, 60), (0.01, 60), (0.05, 60), (0.01, 8)][trial % 4]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = lars_path_gram(
                H.T @ h, H.T @ H, n_samples=m, alpha_min=lam / m, method="lasso", max_iter=max_iter
            )[2][:, -1]
        mine = lasso_path_end(H.T @ h, H.T @ H, m, lam / m, max_iter)
        assert np.abs(mine - ref).max() < 1e-9, trial
        assert np.count_nonzero(mine) <= max_iter
