"""handseg: even median filter, chamfer detection, region growing, tracking, extractor errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from dbtools.camera import Intrinsics
from dbtools.handseg import HandExtractor, HandSegError, median_filter, median_filter_even
from dbtools.handseg.chamfer import detect_candidates
from dbtools.handseg.regiongrow import region_grow, wrist_cut
from dbtools.handseg.templates import TemplateBank
from dbtools.handseg.tracking import KalmanTracker3D


def test_median_4x4_matches_brute_force_with_documented_anchor():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 2000, (23, 31)).astype(np.float32)
    a[rng.random(a.shape) < 0.25] = 0
    ref = np.median(
        sliding_window_view(np.pad(a, ((1, 2), (1, 2)), mode="edge"), (4, 4)).reshape(23, 31, 16),
        axis=-1,
    )
    assert np.array_equal(median_filter_even(a), ref.astype(np.float32))
    # generic path (even and odd) agrees with numpy too
    ref3 = np.median(sliding_window_view(np.pad(a, 1, mode="edge"), (3, 3)).reshape(23, 31, 9), -1)
    assert np.array_equal(median_filter(a, 3), ref3.astype(np.float32))


def test_median_fills_isolated_hole_and_keeps_step():
    d = np.full((20, 20), 800.0, np.float32)
    d[:, 10:] = 1200.0
    d[5, 4] = 0.0
    out = median_filter_even(d)
    assert out[5, 4] == 800.0
    assert np.all(out[:, :9] == 800.0) and np.all(out[:, 11:] == 1200.0)


def _paste_template_scene(seed=0):
    """A cluttered depth image (boxes, disks, noise) with the hand silhouette pasted in front."""
    rng = np.random.default_rng(seed)
    h, w = 240, 320
    d = np.full((h, w), 2500.0, np.float32) + rng.normal(0, 3, (h, w)).astype(np.float32)
    for _ in range(12):  # clutter at various depths, some nearer than the hand
        x, y = rng.integers(0, w - 40), rng.integers(0, h - 40)
        z = rng.uniform(500, 2200)
        if rng.random() < 0.5:
            d[y : y + rng.integers(10, 40), x : x + rng.integers(10, 40)] = z
        else:
            cv2.circle(d, (int(x), int(y)), int(rng.integers(5, 20)), float(z), -1)
    bank = TemplateBank(lengths_px=(60.0,), angles_deg=(0.0, 40.0, 80.0))
    t = bank.templates[1]
    x0, y0 = 180 - t.anchor[0], 110 - t.anchor[1]
    sub = d[y0 : y0 + t.mask.shape[0], x0 : x0 + t.mask.shape[1]]
    sub[t.mask > 0] = 900.0
    return d, bank, (180, 110)


def test_chamfer_finds_pasted_template_in_clutter():
    d, bank, (x, y) = _paste_template_scene()
    # f chosen so that the hand length 60 px is consistent with 900 mm
    f = 60.0 * 900.0 / bank.hand_length_mm
    cands = detect_candidates(d, bank, f, v_max_mm=4000.0, n_candidates=8)
    best = cands[0]
    assert abs(best.x - x) <= 3 and abs(best.y - y) <= 3
    assert bank.templates[best.template].angle_deg == 40.0
    assert best.d_cham < 1.0


def test_region_grow_mean_criterion_stops_at_depth_step_and_radius():
    d = np.full((60, 60), 1500.0, np.float32)
    d[10:50, 10:40] = 700.0
    d[10:50, 40:50] = 760.0  # +60 mm: inside t_mean=70 but a step of 60 > t_step
    m = region_grow(d, (20, 20), t_mean_mm=70, t_step_mm=20)
    assert m[10:50, 10:40].all() and not m[:, 40:].any()
    m2 = region_grow(d, (20, 20), t_mean_mm=70, t_step_mm=100)
    assert m2[10:50, 10:50].all() and not m2[:, 50:].any()
    m3 = region_grow(d, (25, 30), t_mean_mm=70, t_step_mm=20, max_radius_px=5)
    ys, xs = np.nonzero(m3)
    assert np.all((xs - 25) ** 2 + (ys - 30) ** 2 <= 25)
    assert not region_grow(np.zeros((5, 5), np.float32), (2, 2)).any()


def _grow_reference(d, seed, t_mean, t_step, running_mean=True):
    """Eq. (4) ring by ring, written out in plain Python from the regiongrow module docs."""
    sx, sy = seed
    h, w = d.shape
    z0 = d[sy, sx]
    region = {}
    frontier = []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            x, y = sx + dx, sy + dy
            if 0 <= x < w and 0 <= y < h and d[y, x] > 0 and abs(d[y, x] - z0) < t_step:
                region[(x, y)] = True
                frontier.append((x, y))
    while frontier:
        mean = np.mean([d[y, x] for x, y in region]) if running_mean else z0
        nxt = []
        for px, py in frontier:
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    x, y = px + dx, py + dy
                    if not (0 <= x < w and 0 <= y < h) or (x, y) in region or d[y, x] <= 0:
                        continue
                    if abs(d[y, x] - mean) < t_mean and abs(d[y, x] - d[py, px]) < t_step:
                        region[(x, y)] = True
                        nxt.append((x, y))
        frontier = nxt
    out = np.zeros((h, w), np.uint8)
    for x, y in region:
        out[y, x] = 1
    return out


def test_region_grow_follows_the_running_mean_of_eq4():
    """On a smooth bowl (every step far below t_step) only the mean criterion stops the growth;
    the mask equals an independent ring-by-ring reading of eq. (4) with A's mean updated after
    each ring, and differs from a growth against the seed depth or without the criterion."""
    yy, xx = np.mgrid[0:48, 0:56]
    rng = np.random.default_rng(5)
    d = (700.0 + 0.06 * ((xx - 20.0) ** 2 + 1.7 * (yy - 26.0) ** 2)).astype(np.float32)
    d += rng.normal(0, 0.5, d.shape).astype(np.float32)
    d[30:33, 5:9] = 0  # a hole without readings
    m = region_grow(d, (20, 26), t_mean_mm=25.0, t_step_mm=20.0)
    ref = _grow_reference(d, (20, 26), 25.0, 20.0)
    np.testing.assert_array_equal(m, ref)
    seed_only = _grow_reference(d, (20, 26), 25.0, 20.0, running_mean=False)
    assert np.count_nonzero(ref != seed_only) > 20  # the running mean matters here
    assert 0.1 * d.size < m.sum() < 0.8 * d.size  # the criterion binds
    assert not m[30:33, 5:9].any()
    # without the mean criterion the whole connected image is taken
    assert region_grow(d, (20, 26), t_mean_mm=1e6, t_step_mm=20.0).sum() == (d > 0).sum()


def test_wrist_cut_removes_forearm_at_the_pinch():
    m = np.zeros((200, 200), np.uint8)
    cv2.circle(m, (100, 60), 30, 1, -1)  # palm, r = 30
    m[60:200, 82:118] = 1  # forearm, 36 px wide, leaving downwards
    m[85:100, 86:114] = 1
    cut = wrist_cut(m, (100, 60), px_per_mm=1.0, area_range_mm2=(1000.0, 1e6))
    assert cut.arm_dir is not None and cut.arm_dir[1] > 0.9
    ys, _ = np.nonzero(cut.mask)
    assert ys.max() < 60 + 2.0 * 30 + 2  # cut within two palm radii of the centre
    assert cut.mask[60, 100] == 1


def test_kalman_constant_velocity_prediction():
    kf = KalmanTracker3D(meas_sigma_mm=1.0)
    for i in range(10):
        kf.predict(0.1) if kf.initialised else None
        kf.correct(np.array([10.0 * i, 0.0, 600.0 - 5.0 * i]))
    p = kf.predict(0.1)
    assert np.allclose(p, [100.0, 0.0, 550.0], atol=2.0)
    assert np.allclose(kf.velocity, [100.0, 0.0, -50.0], atol=15.0)


def test_extractor_bad_inputs_raise_clear_errors():
    intr = Intrinsics(160, 120, 120.0, 121.0, 80.0, 60.0)
    ex = HandExtractor(intr, work_width=160)
    with pytest.raises(HandSegError, match="all zero"):
        ex.extract(np.zeros((120, 160), np.uint16))
    flat = np.full((120, 160), 2000, np.uint16)
    with pytest.raises(HandSegError, match="no hand"):
        ex.extract(flat)
    with pytest.raises(HandSegError, match="differ in size"):
        ex.extract(flat, color=np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(HandSegError, match="intrinsics"):
        ex.extract(np.full((100, 100), 2000, np.uint16))


def test_lazy_median_is_median_filter_valid_where_read():
    from dbtools.handseg import median_filter_valid
    from dbtools.handseg.median import LazyMedian

    rng = np.random.default_rng(4)
    d = rng.uniform(700, 900, (40, 50)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = 0
    d[:, :6] = 0
    ref = median_filter_valid(d, 4)
    lm = LazyMedian(d, 4)
    assert np.all(lm.values < 0)  # nothing computed yet
    assert np.array_equal(lm.box(5, 12, 3, 20), ref[5:12, 3:20])
    assert np.all(lm.values[20:] < 0)  # only the box was filtered
    assert np.array_equal(lm.full(), ref)
    # region growing through the lazy filter == on the whole filtered image, and it reads
    # only a neighbourhood of what it grows
    scene = np.full((120, 160), 2000.0, np.float32)
    cv2.circle(scene, (80, 60), 25, 800.0, -1)
    scene[rng.random(scene.shape) < 0.2] = 0
    lazy = LazyMedian(scene, 4)
    a = region_grow(lazy, (80, 60), 70.0, 20.0)
    b = region_grow(median_filter_valid(scene, 4), (80, 60), 70.0, 20.0)
    assert np.array_equal(a, b) and a.sum() > 1500
    done = lazy.values >= 0
    assert done.sum() < 0.3 * done.size
    assert np.all(cv2.dilate(a, np.ones((3, 3), np.uint8))[done] | (lazy.values[done] >= 0))


def test_extractor_hole_rims_make_no_phantom_near_points():
    # a far wall with a big hole and a hand-sized disc: with zeros taking part in the median
    # the hole's rim comes out at ~750 mm, nearer than the hand; the whole-frame extractor's
    # median uses the valid readings only, so nothing is made between 0 and the surfaces
    from dbtools.handseg.median import LazyMedian

    intr = Intrinsics(320, 240, 290.0, 290.0, 159.5, 119.5)
    d = np.full((240, 320), 1500, np.uint16)
    d[40:200, 20:90] = 0  # a big hole (out of range / absorbing)
    d[::7, 200:] = 0  # scattered missing readings on the wall
    cv2.ellipse(d, (220, 120), (20, 27), 0, 0, 360, 1000, -1)
    plain = median_filter(d.astype(np.float32), 4)
    assert np.count_nonzero((plain > 0) & (plain < 1000)) > 50
    valid = LazyMedian(d, 4).full()
    assert np.all((valid == 0) | (valid >= 1000))
    for det in ("handloc", "handloc+chamfer"):
        hm = HandExtractor(intr, work_width=320, detector=det, track=False).extract(d)
        ys, xs = np.nonzero(hm.mask)
        assert abs(xs.mean() - 220) < 3 and abs(ys.mean() - 120) < 3, det
        assert hm.depth_mm == pytest.approx(1000.0) and hm.detected
    with pytest.raises(ValueError, match="detector"):
        HandExtractor(intr, detector="nearest")
