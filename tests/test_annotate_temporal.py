"""The temporal pass of annotate: noise on a held pose falls, fast real motion is followed."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dbtools.annotate.temporal import measurement_sigma, smooth_poses, smooth_rows
from dbtools.handmodel import DOF_INDEX, N_POSE

FPS = 30.0
#: per-parameter noise: wrist rotation 0.01 rad, wrist position 2 mm, joint angles 4 deg
SIGMA = np.r_[np.full(3, 0.01), np.full(3, 2.0), np.full(21, np.deg2rad(4.0))]
FIST = [DOF_INDEX[f"{d}_{j}"] for d in ("index", "middle") for j in ("mcp_flex", "pip_flex")]


def _track(n=300, step_at=None, step_rad=1.5, step_s=0.3, seed=0):
    t = np.arange(n) / FPS
    truth = np.zeros((n, N_POSE))
    truth[:, :3] = [np.pi * 0.9, 0.1, 0.0]
    truth[:, 3:6] = [0.0, 40.0, 550.0]
    if step_at is not None:  # a fist closing: smoothstep of step_rad in step_s
        x = np.clip((t - step_at) / step_s, 0, 1)
        truth[:, FIST] = (step_rad * x * x * (3 - 2 * x))[:, None]
    rng = np.random.default_rng(seed)
    z = truth + rng.standard_normal(truth.shape) * SIGMA
    return t, truth, z


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def test_noise_estimate_from_second_differences_matches_the_injected_noise():
    t, _truth, z = _track(n=600)
    est = measurement_sigma(t, z, np.ones(len(t), bool))
    assert np.all(np.abs(est / SIGMA - 1) < 0.25)


def test_held_pose_noise_falls_like_one_over_sqrt_n():
    t, truth, z = _track()
    r = smooth_poses(t, z, np.ones(len(t), bool))
    mid = slice(30, -30)  # away from the track's ends (one-sided there)
    ratio_pos = _rms(r.poses[mid, 3:6] - truth[mid, 3:6]) / 2.0
    ratio_ang = _rms(r.poses[mid, 6:] - truth[mid, 6:]) / np.deg2rad(4.0)
    # the posterior s.d. says how many frames the smoother averages; the errors must agree
    # with it, and a held pose must be averaged over many frames (>= 6, i.e. <= 1/sqrt 6)
    pred_ang = float(np.sqrt(np.mean(r.sigma[mid, 6:] ** 2))) / np.deg2rad(4.0)
    assert ratio_ang < 1 / np.sqrt(6) and ratio_pos < 1 / np.sqrt(6)
    assert abs(ratio_ang / pred_ang - 1) < 0.3
    # the rotation too (through the rotation-vector chart around the track's mean)
    d = Rotation.from_rotvec(r.poses[mid, :3]).inv() * Rotation.from_rotvec(truth[mid, :3])
    assert _rms(d.magnitude()) < 0.01 / np.sqrt(6) * np.sqrt(3)


def test_fast_fist_closing_is_followed_not_smeared():
    t, truth, z = _track(step_at=5.0)
    r = smooth_poses(t, z, np.ones(len(t), bool))
    moving = (t > 4.9) & (t < 5.45)
    err = r.poses[moving][:, FIST] - truth[moving][:, FIST]
    raw = z[moving][:, FIST] - truth[moving][:, FIST]
    # during the 0.3 s, 1.5 rad closing: no worse than the raw per-frame fits
    assert _rms(err) < _rms(raw)
    assert np.max(np.abs(err)) < 3 * np.deg2rad(4.0)
    # noise-free: the smoother's own lag on the step stays within one noise s.d.
    r0 = smooth_poses(t, truth, np.ones(len(t), bool), sigma=SIGMA)
    assert np.max(np.abs(r0.poses[:, FIST] - truth[:, FIST])) < np.deg2rad(4.0)
    # the fingers' group took the maneuver; the wrist position's did not
    assert r.process_scale[moving, 3].max() > 10 and r.process_scale[:, 1].max() < 3
    # and a held pose around it is still smoothed
    hold = (t > 1) & (t < 4)
    assert _rms(r.poses[hold][:, 6:] - truth[hold][:, 6:]) < 0.5 * np.deg2rad(4.0)


def test_a_fixed_process_noise_would_smear_it():
    """The adaptation is what follows the step: without it (no EM rounds beyond the first
    pass) the same smoother lags the closing by several noise s.d."""
    t, truth, _z = _track(step_at=5.0)
    r = smooth_poses(t, truth, np.ones(len(t), bool), sigma=SIGMA, rounds=1)
    assert np.max(np.abs(r.poses[:, FIST] - truth[:, FIST])) > 2 * np.deg2rad(4.0)


def test_invalid_frames_are_not_measurements_and_gaps_split_the_track():
    t, truth, z = _track()
    valid = np.ones(len(t), bool)
    z[100, 3:6] += 300.0  # a wrong fit, flagged
    valid[100] = False
    valid[150:180] = False  # a 1 s gap
    r = smooth_poses(t, z, valid)
    assert abs(r.poses[100, 3] - truth[100, 3]) < 3.0  # interpolated, not pulled to the outlier
    assert not r.smoothed[160] and r.smoothed[149] and r.smoothed[180]
    assert np.isnan(r.sigma[160]).all()


def test_bad_input_is_named():
    t, _truth, z = _track(n=10)
    with pytest.raises(ValueError, match="poses must be"):
        smooth_poses(t, z[:, :20], np.ones(10, bool))
    with pytest.raises(ValueError, match="increase"):
        smooth_poses(t[::-1], z, np.ones(10, bool))


def test_smooth_rows_updates_joints_and_keeps_flagged_rows():
    from dbtools.annotate.table import ANGLE_COLUMNS, CAMERA_COLUMNS, WRIST_COLUMNS
    from dbtools.camera import Intrinsics
    from dbtools.fk import forward_kinematics
    from dbtools.handmodel import HandModel

    t, truth, z = _track(n=90)
    model = HandModel()
    intr = Intrinsics(width=320, height=240, fx=300.0, fy=300.0, cx=160.0, cy=120.0)
    rows = []
    for i in range(len(t)):
        r = {"frame_time_ns": int(t[i] * 1e9), "ok": i != 40, "flags": 0 if i != 40 else 256}
        r.update(zip(WRIST_COLUMNS + ANGLE_COLUMNS, z[i], strict=True))
        rows.append(r)
    raw40 = dict(rows[40])
    res = smooth_rows(rows, model, intr)
    assert res is not None
    mid = [i for i in range(15, 75) if i != 40]
    j = np.array([[rows[i][c] for c in CAMERA_COLUMNS] for i in mid]).reshape(-1, 20, 3)
    true_j = forward_kinematics(truth[mid], model)
    raw_j = forward_kinematics(z[mid], model)
    assert _rms(j - true_j) < 0.6 * _rms(raw_j - true_j)
    assert rows[40]["w_tx"] == raw40["w_tx"] and "c_thumb_mcp_x" not in rows[40]
    assert rows[10]["mask_png"]  # the model mask is re-rendered at the smoothed pose
    # frame indices instead of capture times: nothing to smooth by
    idx_rows = [dict(r, frame_time_ns=i) for i, r in enumerate(rows)]
    assert smooth_rows(idx_rows, model, intr) is None


def _tips(poses):
    from dbtools.fk import forward_kinematics
    from dbtools.handmodel import TIP_POINTS

    j = forward_kinematics(poses)
    return np.concatenate([poses[:, None, 3:6], j[:, list(TIP_POINTS)]], axis=1)


def test_a_short_run_of_wrong_fits_is_off_track_where_the_neighbour_check_misses_it():
    from dbtools.annotate.outliers import outlier_frames
    from dbtools.annotate.temporal import off_track

    t, truth, z = _track(n=120)
    z[60:63, 3] += 150.0  # three consecutive wrong fits: the wrist a hand's length off
    ok = np.ones(len(t), bool)
    res = np.full(len(t), 2.0)
    cov = np.full(len(t), 0.95)
    old, _ = outlier_frames(res, cov, ok, t, _tips(z))
    assert not old[60:63].all()  # the wrong frames are each other's neighbours
    r = smooth_poses(t, z, ok)
    bad, dev = off_track(z, r, ok)
    assert bad[60:63].all() and bad.sum() == 3, np.flatnonzero(bad)
    assert dev[60] > 100
    # the track kept to the physically possible motion: the good frames stay on the truth
    good = np.r_[55:60, 63:68]
    assert np.max(np.abs(r.poses[good, 3] - truth[good, 3])) < 10.0


def test_fast_real_motion_is_not_off_track():
    from dbtools.annotate.temporal import off_track

    t, truth, z = _track(n=150, step_at=2.0)
    # the wrist sweeps 300 mm in 0.3 s as the fist closes (peak 20 m/s^2)
    x = np.clip((t - 2.0) / 0.3, 0, 1)
    sweep = 300.0 * x * x * (3 - 2 * x)
    truth[:, 3] += sweep
    z[:, 3] += sweep
    r = smooth_poses(t, z, np.ones(len(t), bool))
    bad, dev = off_track(z, r, np.ones(len(t), bool))
    assert not bad.any(), (np.flatnonzero(bad), np.nanmax(dev))
    assert np.max(np.abs(r.poses[:, 3] - truth[:, 3])) < 3 * 2.0
