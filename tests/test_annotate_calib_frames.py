"""Calibration frames where the hand holds a posture, with the glove readings averaged over it."""

from __future__ import annotations

import numpy as np

from capture.sim_motion import session_motion
from dbtools.annotate.calib_frames import (
    HALF_WINDOW,
    calibration_frames,
    held_calibration_frames,
    held_glove,
)
from dbtools.handmodel import N_ANGLES, clip_to_limits
from dbtools.refposes import reference_angles

SIGMA = 4.0
W = 2 * HALF_WINDOW + 1


def _noisy(a, seed=0, sigma=SIGMA):
    rng = np.random.default_rng(seed)
    return a + np.deg2rad(sigma) * rng.standard_normal(a.shape)


def test_a_held_posture_is_found_and_its_mean_has_the_noise_of_the_window():
    truth = np.tile(reference_angles("fist"), (400, 1))
    mean, held = held_glove(_noisy(truth), SIGMA)
    k = HALF_WINDOW
    assert not held[:k].any() and not held[-k:].any()  # no full window at the ends
    assert held[k:-k].mean() > 0.97  # a 3-sigma bound: almost every window passes
    err = np.degrees(mean[held] - truth[held]).std()
    assert abs(err - SIGMA / np.sqrt(W)) < 0.15 * SIGMA / np.sqrt(W)
    # where not held, a frame keeps its own reading
    raw = _noisy(truth)
    m2, h2 = held_glove(raw, SIGMA)
    assert np.array_equal(m2[~h2], raw[~h2])


def test_fast_motion_is_not_held_and_slow_linear_motion_is_averaged_without_bias():
    t = np.arange(300) / 30.0
    a = np.zeros((300, N_ANGLES))
    # a fist closing at 300 deg/s (frames 100..109), every finger flexion
    ramp = np.clip((t - t[100]) * 300.0, 0.0, 90.0)
    a[:, 7:] = np.deg2rad(ramp)[:, None]
    mean, held = held_glove(a, SIGMA, t)
    assert not held[99:111].any()
    assert held[115:290].all() and held[10:95].all()
    # slow drift (6 deg/s) inside the glove's error: held, and a symmetric window's mean
    # of a straight line is the line itself
    slow = np.zeros((300, N_ANGLES))
    slow[:, 8] = np.deg2rad(6.0 * t)
    mean, held = held_glove(slow, SIGMA, t)
    assert held[HALF_WINDOW:-HALF_WINDOW].all()
    assert np.allclose(mean[held], slow[held], atol=1e-12)


def test_a_missing_reading_or_a_time_gap_breaks_the_windows_around_it():
    truth = np.tile(reference_angles("open"), (100, 1))
    a = _noisy(truth, 1, 0.5)
    a[50, 3] = np.nan
    _m, held = held_glove(a, SIGMA)
    assert not held[50 - HALF_WINDOW : 50 + HALF_WINDOW + 1].any()
    assert held[20:40].all() and held[60:90].all()
    t = np.arange(100) / 30.0
    t[30:] += 1.0  # a second without frames before frame 30
    _m, held = held_glove(_noisy(truth, 1, 0.5), SIGMA, t)
    assert not held[30 - HALF_WINDOW : 30 + HALF_WINDOW].any()
    assert held[30 + HALF_WINDOW]


def test_no_averaging_without_a_stated_error():
    a = _noisy(np.tile(reference_angles("flat"), (50, 1)))
    mean, held = held_glove(a, 0.0)
    assert not held.any() and np.array_equal(mean, a)


def test_chosen_frames_carry_less_glove_error_than_single_readings():
    """Choosing by single readings picks the frames the glove over-reads (the farthest-looking
    postures); choosing held frames by their averages does not, and averages their error."""
    motion = session_motion(30.0, seed=3)
    t = np.arange(0, motion.duration_ns, int(1e9 / 30))
    truth = np.array([motion.at(int(x))[0][6:] for x in t])
    errs_single, errs_held = [], []
    for seed in range(4):
        noisy = clip_to_limits(_noisy(truth, seed))
        one = calibration_frames(noisy)
        idx, ang = held_calibration_frames(noisy, SIGMA, times_s=t * 1e-9)
        assert len(idx) == len(one) == 16
        errs_single.append(np.degrees(np.abs(noisy[one] - truth[one])).mean())
        errs_held.append(np.degrees(np.abs(ang - truth[idx])).mean())
    assert np.mean(errs_held) < 0.5 * np.mean(errs_single)


def test_without_held_frames_the_choice_is_the_single_readings_one():
    motion = session_motion(30.0, seed=3)
    t = np.arange(0, motion.duration_ns, int(1e9 / 30))
    noisy = clip_to_limits(_noisy(np.array([motion.at(int(x))[0][6:] for x in t]), 2))
    # a stated error far below the readings' scatter: no stretch is held
    idx, ang = held_calibration_frames(noisy, 0.2, times_s=t * 1e-9)
    assert np.array_equal(idx, calibration_frames(noisy))
    assert np.array_equal(ang, noisy[idx])
    # open-hand frames only (the per-digit calibration)
    idx, _ = held_calibration_frames(noisy, 0.2, times_s=t * 1e-9, per_bone=False, n_open=6)
    assert len(idx) == 6
