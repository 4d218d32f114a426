"""Wrong fits found against the session (``dbtools.annotate.outliers``) and the model's
self-occlusion test (``refine.self_occluded``): known answers built by hand."""

import numpy as np
from scipy.spatial.transform import Rotation

from dbtools.annotate.outliers import (
    JUMP_TOL_MM,
    MAX_HAND_ACCEL,
    MIN_FRAMES,
    flag_outlier_rows,
    outlier_frames,
)
from dbtools.annotate.refine import hidden_points, self_occluded, surface_points
from dbtools.annotate.result import FLAG_ALIGNED_EXCLUDED, FLAG_OUTLIER
from dbtools.annotate.surface import HandSurface
from dbtools.handmodel import HandModel
from dbtools.refposes import reference_angles


def _session(n=60, seed=0):
    rng = np.random.default_rng(seed)
    res = 2.7 + 0.2 * rng.standard_normal(n)
    cov = np.clip(0.99 + 0.005 * rng.standard_normal(n), 0, 1)
    return res, cov


def test_residual_and_coverage_outliers_are_flagged_and_only_they():
    res, cov = _session()
    res[[7, 31]] = [5.5, 6.0]
    cov[45] = 0.80
    ok = np.ones(len(res), bool)
    out, why = outlier_frames(res, cov, ok)
    assert sorted(np.flatnonzero(out)) == [7, 31, 45]
    assert "residual" in why[7] and "coverage" in why[45]
    # an already flagged frame is neither judged nor part of the reference
    ok[31] = False
    out, _ = outlier_frames(res, cov, ok)
    assert not out[31] and out[7]


def test_statistics_need_enough_frames():
    res, cov = _session(MIN_FRAMES - 1)
    res[3] = 9.0
    out, _ = outlier_frames(res, cov, np.ones(len(res), bool))
    assert not out.any()
    res, cov = _session(MIN_FRAMES)
    res[3] = 9.0
    out, _ = outlier_frames(res, cov, np.ones(len(res), bool))
    assert out[3] and out.sum() == 1


def test_scatter_of_identical_fits_is_not_flagged():
    # a session of near-identical fits: the spread floor keeps ordinary scatter unflagged
    res = np.full(40, 2.5)
    res[::2] += 0.05
    res[5] = 2.6
    cov = np.full(40, 1.0)
    cov[9] = 0.985
    out, _ = outlier_frames(res, cov, np.ones(40, bool))
    assert not out.any()


def _trajectory(n=30, fps=30.0, speed_mm_s=2000.0):
    t = np.arange(n) / fps
    wrist = np.stack([speed_mm_s * t, np.zeros(n), np.full(n, 550.0)], 1)
    pts = np.repeat(wrist[:, None, :], 6, axis=1)
    pts[:, 1:, 1] += 180.0  # fingertips ahead of the wrist
    return t, pts


def test_a_jump_away_from_both_neighbours_is_flagged():
    t, pts = _trajectory()
    res, cov = _session(len(t))
    pts[12, :, 0] += 40.0
    out, why = outlier_frames(res, cov, np.ones(len(t), bool), t, pts)
    assert np.flatnonzero(out).tolist() == [12]
    assert "jump" in why[12]


def test_fast_smooth_motion_and_the_motion_bound():
    # constant velocity 2 m/s and a turn at the hand's largest acceleration: nothing flagged
    t, pts = _trajectory(speed_mm_s=2000.0)
    dt = t[1] - t[0]
    bend = 0.5 * MAX_HAND_ACCEL * (t - t[len(t) // 2]) ** 2
    pts[:, :, 1] += bend[:, None]
    res, cov = _session(len(t))
    out, _ = outlier_frames(res, cov, np.ones(len(t), bool), t, pts)
    assert not out.any()
    # on a straight path, a displacement of one frame just under / over the bound
    t, straight = _trajectory(speed_mm_s=2000.0)
    lim = MAX_HAND_ACCEL * dt * dt / 2 + JUMP_TOL_MM
    for extra, flagged in ((0.8, False), (1.5, True)):
        p = straight.copy()
        p[10, :, 2] += extra * lim
        out, _ = outlier_frames(res, cov, np.ones(len(t), bool), t, p)
        assert bool(out[10]) is flagged
    # frames far apart in time: any displacement is a possible motion
    p = pts.copy()
    p[10, :, 2] += 200.0
    out, _ = outlier_frames(res, cov, np.ones(len(t), bool), t * 60, p)
    assert not out.any()


def _rows(res, cov, times_ns):
    rows = []
    for r, c, t in zip(res, cov, times_ns, strict=True):
        row = {"residual_mm": r, "coverage": c, "frame_time_ns": int(t), "flags": 0, "ok": True}
        row["status"] = "ok"
        for k, n in enumerate(("w_t", "c_thumb_tip_", "c_index_tip_")):
            for ax in "xyz":
                row[f"{n}{ax}"] = 10.0 * k
        rows.append(row)
    return rows


def test_rows_get_the_flag_and_status():
    res, cov = _session(40)
    res[5] = 8.0
    rows = _rows(res, cov, np.arange(40) * 33_333_333)
    rows[9]["flags"] = FLAG_ALIGNED_EXCLUDED
    rows[9]["ok"] = False
    assert flag_outlier_rows(rows) == 1
    assert rows[5]["flags"] == FLAG_OUTLIER and not rows[5]["ok"]
    assert rows[5]["status"] == "outlier"
    assert rows[9]["flags"] == FLAG_ALIGNED_EXCLUDED
    assert all(r["ok"] for i, r in enumerate(rows) if i not in (5, 9))
    # frame indices as times (no capture clock): no jump check, and no crash
    rows = _rows(res, cov, np.arange(40))
    rows[20]["w_tx"] = 500.0
    assert flag_outlier_rows(rows) == 1 and rows[5]["flags"] == FLAG_OUTLIER


def test_self_occlusion_fist_behind_the_palm():
    model = HandModel()
    t = np.array([0.0, 0.0, 500.0])
    back = np.eye(3)  # the hand's +z (palmar) points away from the camera: the back is seen
    palm = Rotation.from_euler("y", 180, degrees=True).as_matrix()
    fist = HandSurface.from_angles(reference_angles("fist"), model)
    flat = HandSurface.from_angles(reference_angles("flat"), model)
    # a fist seen from the back: the curled fingers lie behind the palm
    pc, nc = surface_points(fist, back, t)
    facing = (nc * pc).sum(1) < 0
    digit = np.repeat(np.arange(15) // 3, len(pc) // 15)
    fingers = facing & (digit >= 1)
    assert self_occluded(pc[fingers], fist, back, t).mean() > 0.9
    # a flat hand seen from either side hides (almost) none of its camera-facing points
    for rm in (back, palm):
        pc, nc = surface_points(flat, rm, t)
        facing = (nc * pc).sum(1) < 0
        assert self_occluded(pc[facing], flat, rm, t).mean() < 0.05
        assert (
            hidden_points(flat, rm, t).sum()
            == (~facing).sum() + self_occluded(pc[facing], flat, rm, t).sum()
        )


def test_a_held_pose_of_lower_coverage_is_judged_by_its_own_fits():
    """A 2 s hold of a pose the model covers less well (right fits, 0.86 against the
    session's 0.99) is not flagged; a frame inside it lower still by a wrong fit's drop
    is; without capture times the session alone judges and flags the whole hold."""
    n = 300
    rng = np.random.default_rng(4)
    t = np.arange(n) / 30.0
    res = 2.7 + 0.2 * rng.standard_normal(n)
    cov = np.clip(0.99 + 0.005 * rng.standard_normal(n), 0, 1)
    hold = slice(100, 160)
    cov[hold] = 0.86 + 0.005 * rng.standard_normal(60)
    cov[130] = 0.70  # a finger's width off within the hold
    ok = np.ones(n, bool)
    out, why = outlier_frames(res, cov, ok, t, np.zeros((n, 6, 3)))
    assert np.flatnonzero(out).tolist() == [130], np.flatnonzero(out)
    assert "coverage" in why[130]
    out_s, _ = outlier_frames(res, cov, ok)
    assert out_s[hold].sum() >= 55
