"""Mutation tests for the sync code changed in 7ca1a1e / 1701e7d: the glove's hull twin
(``sync.openness._hull_area`` / ``glove_hull_openness``) and the glove's band limit
(``sync.pipeline._lowpass`` / ``_band_limit``), against known answers derived independently
(scipy's convex hull, a brute-force weighted least-squares line per sample)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from dbtools.fk import forward_kinematics
from dbtools.handmodel import DEFAULT_MODEL, FOREARM_RADII, N_ANGLES, N_POSE, N_WRIST
from dbtools.refposes import reference_angles
from sync.openness import _hull_area, glove_hull_openness
from sync.pipeline import _band_limit, _lowpass

FIST, OPEN = reference_angles("fist"), reference_angles("open")


def _hull_brute(a: np.ndarray) -> float:
    """The docstring's hull, built point by point: a 16-gon of each joint's capsule radius
    (base radius of the segment starting there, tip radius at the tip), the palm outline and
    the wrist as wide as the forearm; area by scipy's Qhull."""
    m = DEFAULT_MODEL
    pose = np.zeros(N_POSE)
    pose[N_WRIST:] = a
    p = forward_kinematics(pose[None], m)[0, :, :2].reshape(5, 4, 2)
    pts = []
    for d in range(5):
        for j in range(4):
            r = m.radii[d, j, 0] if j < 3 else m.radii[d, 2, 1]
            for k in range(16):
                th = 2 * np.pi * k / 16
                pts.append(p[d, j] + r * np.array([np.cos(th), np.sin(th)]))
    pts += list(m.palm_points[:, :2])
    pts += [[FOREARM_RADII[0], 0.0], [-FOREARM_RADII[0], 0.0]]
    return float(ConvexHull(np.array(pts)).volume)


def test_hull_area_is_the_convex_hull_of_discs_palm_and_wrist():
    rng = np.random.default_rng(0)
    mid = 0.5 * (FIST + OPEN)
    poses = np.stack([FIST, OPEN, mid, OPEN + rng.normal(0, 0.15, N_ANGLES)])
    got = _hull_area(poses)
    want = [_hull_brute(a) for a in poses]
    assert got.shape == (4,)
    # float32 contour points: a relative 1e-5
    assert np.allclose(got, want, rtol=2e-5), (got, want)
    assert len(set(np.round(want, 0))) == 4  # four different hulls


def test_glove_hull_openness_is_the_hull_on_the_fist_open_line():
    rng = np.random.default_rng(1)
    poses = np.stack([FIST, OPEN, 0.3 * FIST + 0.7 * OPEN, OPEN + rng.normal(0, 0.1, N_ANGLES)])
    fist, open_ = _hull_brute(FIST), _hull_brute(OPEN)
    want = [(_hull_brute(a) - fist) / (open_ - fist) for a in poses]
    got = glove_hull_openness(poses)
    assert np.allclose(got, want, atol=1e-4)
    assert np.allclose(got[:2], [0.0, 1.0], atol=1e-9)
    # a list of lists and integer angles are accepted (converted to float64)
    assert np.allclose(glove_hull_openness(poses.tolist()), got)
    zero = (_hull_brute(np.zeros(N_ANGLES)) - fist) / (open_ - fist)
    assert np.allclose(glove_hull_openness(np.zeros((2, N_ANGLES), int)), zero, atol=1e-4)
    for bad in (np.zeros((3, N_ANGLES + 1)), np.zeros(N_ANGLES), np.zeros((1, 2, N_ANGLES))):
        with pytest.raises(ValueError, match=f"\\(N, {N_ANGLES}\\)"):
            glove_hull_openness(bad)


def _lowpass_brute(t, x, sigma, max_gap):
    """Per sample: the line fitted by weighted least squares to the samples at most k_max
    positions away in the same gap-free segment (weights exp(-u^2 / 2), u = dt / sigma),
    evaluated at the sample; the weighted mean where the line is degenerate."""
    t = np.asarray(t, float)
    x = np.asarray(x, float).reshape(len(t), -1)
    seg = np.r_[0, np.cumsum(np.diff(t) > max_gap)]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    k_max = int(np.ceil(3 * sigma / dt)) + 1
    out = np.empty_like(x)
    for i in range(len(t)):
        j = np.arange(max(0, i - k_max), min(len(t), i + k_max + 1))
        j = j[seg[j] == seg[i]]
        u = (t[j] - t[i]) / sigma
        w = np.exp(-0.5 * u * u)
        a = np.stack([np.ones_like(u), u], 1)
        n = a.T @ (w[:, None] * a)
        if np.linalg.det(n) > 1e-9 * n[0, 0] ** 2:
            out[i] = np.linalg.solve(n, a.T @ (w[:, None] * x[j]))[0]
        else:
            out[i] = (w @ x[j]) / w.sum()
    return out


def _uneven(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e9 / 90 + rng.normal(0, 1e6, n)
    return np.sort(np.delete(t, [20, 21, 40]))


@pytest.mark.parametrize("sigma_ms", [3.0, 8.8, 20.0])
def test_lowpass_is_the_local_weighted_line(sigma_ms):
    rng = np.random.default_rng(2)
    t = _uneven(90, 3)
    t[60:] += 70e6  # a gap longer than max_gap: the two sides are fitted apart
    x = rng.normal(0, 1, (len(t), 3))
    got = _lowpass(t, x, sigma_ms * 1e6, 40e6)
    assert got.shape == x.shape
    assert np.allclose(got, _lowpass_brute(t, x, sigma_ms * 1e6, 40e6), atol=1e-9)
    # one channel (1-D) is the same as a column
    assert np.allclose(_lowpass(t, x[:, 0], sigma_ms * 1e6, 40e6), got[:, 0], atol=1e-12)


def test_lowpass_lone_samples_and_integer_input():
    # a lone sample between two gaps keeps its value; integer times and values are converted
    t = np.array([0, 11, 22, 33, 200, 400, 411, 422], np.int64) * 1_000_000
    x = np.array([1, 2, 4, 8, 5, 3, 9, 6])
    got = _lowpass(t, x, 8e6, 40e6)
    assert np.allclose(got, _lowpass_brute(t, x, 8e6, 40e6).ravel(), atol=1e-9)
    assert got[4] == 5.0


def test_lowpass_of_one_sample_or_repeated_stamps_returns_at_once():
    """One sample has no neighbour: its value, without 3 sigma / 1 ns (millions) of empty
    passes; repeated stamps (median step 0) are averaged, not divided by zero."""
    t0 = time.process_time()
    got = _lowpass(np.array([5e9]), np.array([[1.0, 2.0]]), 8.8e6, 40e6)
    assert time.process_time() - t0 < 0.5
    assert np.array_equal(got, [[1.0, 2.0]])
    t = np.array([0.0, 0.0, 0.0, 11e6])
    with np.errstate(all="raise"):
        got = _lowpass(t, np.array([1.0, 2.0, 3.0, 4.0]), 8.8e6, 40e6)
    assert np.all(np.isfinite(got))
    assert np.allclose(got[:3], got[0]) and 1.0 < got[0] < 4.0


def test_band_limit_sigma_is_0265_period():
    rng = np.random.default_rng(5)
    t = _uneven(120, 6)
    x = rng.normal(0, 1, (len(t), 2))
    period = 1e9 / 30
    got = _band_limit(t, x, period, 40e6)
    assert np.allclose(got, _lowpass_brute(t, x, 0.265 * period, 40e6), atol=1e-9)
    assert not np.allclose(got, _lowpass_brute(t, x, 0.3 * period, 40e6), atol=1e-3)
