"""Low-dispersion sampling against brute force on inputs small enough to run as plain Python
(NUMBA_DISABLE_JIT=1, as under mutation testing: docs/mutation.md), covering each pruning path
of the farthest-point loop and the exact farthest pair."""

from __future__ import annotations

import numpy as np
import pytest
from test_db_sampling import _brute_fps, _dmat

import dbtools.sampling as S
from dbtools.fk import forward_kinematics
from dbtools.handmodel import N_POSE
from dbtools.sampling import (
    _count_candidate_pairs,
    _quantise,
    farthest_pair,
    low_dispersion_sample,
    nearest_neighbour_distances,
    pose_features,
    sample_poses,
)


def _check(X, g=1, k=None, eps=0.0):
    D = _dmat(X, g)
    bo, bd = _brute_fps(D, eps, k)
    r = low_dispersion_sample(X, group=g, max_samples=k, epsilon=eps)
    assert list(r.order) == bo
    assert r.dispersion == pytest.approx(bd, rel=1e-12, abs=1e-12)
    # each member's insert distance is its distance to the members before it
    assert r.insert_distance[0] == np.inf
    for m in range(1, len(bo)):
        assert r.insert_distance[m] == pytest.approx(D[bo[m], bo[:m]].min(), rel=1e-12)
    assert r.insert_distance.dtype == np.float64 and r.order.dtype == np.int64
    return r


def test_random_walk_blocks_match_brute_force():
    """Neighbouring rows close (a recording): whole blocks are skipped by their radius."""
    rng = np.random.default_rng(3)
    X = np.cumsum(rng.normal(size=(300, 4)), axis=0)
    r = _check(X, 1, k=60)
    assert r.stop_reason == "max_samples" and r.distances_measured < 300 * 60
    assert r.n_omega == 300 and r.max_samples == 60


def test_positions_groups_match_brute_force():
    rng = np.random.default_rng(4)
    X = np.cumsum(rng.normal(size=(200, 9)), axis=0)
    _check(X, 3, k=40)


def test_uniform_rows_go_through_the_16_bit_bounds():
    rng = np.random.default_rng(5)
    X = rng.uniform(-90, 90, size=(200, 21))
    r = _check(X, 1, k=25)
    assert 0 < r.distances_measured <= 200 * 25


def test_mixed_scales_and_a_coarse_quantisation():
    rng = np.random.default_rng(6)
    X = rng.uniform(-1, 1, size=(150, 6))
    X[:, 0] *= 1e4
    X[:, 1:] *= 0.1
    _check(X, 1, k=30)


def test_stop_reasons_and_duplicates():
    rng = np.random.default_rng(7)
    X = np.repeat(rng.uniform(0, 10, size=(20, 3)), 3, axis=0)  # every row three times
    every = _check(X, 1)
    assert every.stop_reason == "exhausted" and len(every.order) == 60
    assert every.dispersion == 0.0
    eps = _check(X, 1, eps=1e-9)
    assert eps.stop_reason == "epsilon" and len(eps.order) == 20 and eps.epsilon == 1e-9
    big = _check(X, 1, k=500)
    assert big.stop_reason == "exhausted"
    exact_n = _check(X, 1, k=60)
    assert exact_n.stop_reason == "exhausted"
    some = _check(X, 1, k=59)
    assert some.stop_reason == "max_samples" and len(some.order) == 59
    two = _check(X, 1, k=2)
    assert two.stop_reason == "max_samples"
    one = low_dispersion_sample(X, max_samples=1)
    assert len(one.order) == 1 and one.stop_reason == "max_samples"
    # epsilon between two insert distances stops right there
    d = every.insert_distance
    mid = 0.5 * (d[5] + d[6])
    e2 = low_dispersion_sample(X, epsilon=mid)
    assert list(e2.order) == list(every.order[:6]) and e2.stop_reason == "epsilon"
    assert e2.dispersion == pytest.approx(d[6])


def test_summary_and_timings():
    rng = np.random.default_rng(8)
    X = rng.normal(size=(30, 3))
    r = low_dispersion_sample(X, max_samples=5, metric="positions")
    s = r.summary()
    assert s["metric"] == "positions" and s["unit"] == "mm"
    assert s["epsilon"] == 0.0 and s["max_samples"] == 5 and s["n_omega"] == 30
    assert s["n_lambda"] == 5 and s["stop_reason"] == "max_samples"
    assert s["dispersion"] == r.dispersion
    assert s["farthest_pair_distance"] == r.insert_distance[1] == _dmat(X, 1).max()
    assert set(s["timings_s"]) == {"farthest_pair", "iterations", "total"}
    t = s["timings_s"]
    assert t["total"] == pytest.approx(t["farthest_pair"] + t["iterations"])
    assert s["farthest_pair"] == r.pair_stats and r.pair_stats["exact"] is True
    assert low_dispersion_sample(X, max_samples=2).summary()["unit"] == "deg"
    one = low_dispersion_sample(X[:1])
    assert one.summary()["farthest_pair_distance"] is None and one.summary()["n_lambda"] == 1
    empty = low_dispersion_sample(np.zeros((0, 3)), epsilon=0.5, max_samples=3, metric="m")
    assert empty.stop_reason == "exhausted" and empty.dispersion == 0.0
    assert empty.n_omega == 0 and empty.metric == "m" and empty.epsilon == 0.5
    assert empty.max_samples == 3 and empty.order.dtype == np.int64


def test_input_checks():
    with pytest.raises(ValueError, match=r"multiple of 3, got \(4, 4\)"):
        low_dispersion_sample(np.zeros((4, 4)), group=3)
    with pytest.raises(ValueError, match="multiple of 1"):
        low_dispersion_sample(np.zeros(4))
    with pytest.raises(ValueError, match="NaN or infinite"):
        low_dispersion_sample(np.array([[0.0], [np.inf]]))
    with pytest.raises(ValueError, match="farthest must be 'exact' or 'approx', got 'x'"):
        low_dispersion_sample(np.zeros((3, 1)), farthest="x")
    with pytest.raises(ValueError, match="max_samples must be >= 1, got 0"):
        low_dispersion_sample(np.zeros((3, 1)), max_samples=0)
    assert len(low_dispersion_sample(np.arange(3.0)[:, None], max_samples=1).order) == 1
    for bad in (-0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="epsilon must be >= 0"):
            low_dispersion_sample(np.zeros((3, 1)), epsilon=bad)


def test_farthest_pair_exact_and_ties():
    rng = np.random.default_rng(9)
    for g, n in ((1, 80), (3, 60)):
        X = rng.normal(size=(n, 3 * g)) * rng.uniform(0.5, 3, size=(n, 1))
        D = _dmat(X, g)
        i, j, d, st = farthest_pair(X, g)
        iu = np.triu_indices(n, 1)
        k = int(np.argmax(D[iu]))
        assert (i, j) == (int(iu[0][k]), int(iu[1][k])) and d == pytest.approx(D[i, j])
        assert st["exact"] is True and st["centre"] in ("hop-midpoint", "median", "box-centre")
        assert 0 < st["candidate_pairs"] <= n * (n - 1) // 2
        assert st["hop_distance"] <= d
        ai, aj, ad, ast = farthest_pair(X, g, exact=False)
        assert ai < aj and ad == pytest.approx(D[ai, aj]) and ad >= 0.5 * d
        assert ast == {"exact": False, "hop_distance": ad, "candidate_pairs": 0, "centre": None}
    # ties: four corners of a square, both diagonals equally long -> the smallest pair
    sq = np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert farthest_pair(sq)[:2] == (0, 1)
    with pytest.raises(ValueError, match="at least 2 points"):
        farthest_pair(np.zeros((1, 2)))


def test_farthest_pair_over_several_blocks():
    """More than 512 rows: the candidate scan runs in growing blocks."""
    rng = np.random.default_rng(12)
    X = rng.normal(size=(700, 2))
    X[100] = [9.0, 0.0]
    X[650] = [-9.0, 0.1]
    i, j, d, st = farthest_pair(X)
    assert (i, j) == (100, 650) and d == pytest.approx(_dmat(X[[100, 650]], 1)[0, 1])


def test_count_candidate_pairs_brute_force():
    rng = np.random.default_rng(13)
    R = np.sort(rng.uniform(0, 5, 40))[::-1]
    for L in (0.0, 2.0, 5.0, 7.5, 9.9, 11.0):
        brute = sum(1 for p in range(40) for q in range(p) if R[p] + R[q] >= L * (1 - 1e-9))
        assert _count_candidate_pairs(R, L) == brute
    assert _count_candidate_pairs(np.array([2.0, 1.0]), 3.0) == 1  # R[0] + R[1] == L counts


def test_quantise_steps_and_range():
    rng = np.random.default_rng(14)
    XT = rng.uniform(-50, 80, size=(4, 100))
    XT[2] *= 0.01
    Q, scale = _quantise(XT)
    assert Q.dtype == np.int16 and Q.flags.c_contiguous and Q.shape == XT.shape
    lo, hi = XT.min(axis=1, keepdims=True), XT.max(axis=1, keepdims=True)
    half = float(np.max(hi - lo)) / 2
    assert scale == pytest.approx(32000.0 / half)
    assert np.all(np.abs(Q / scale - (XT - (lo + hi) / 2)) <= 0.5 / scale + 1e-12)
    assert np.abs(Q).max() <= 32000
    Qc, sc = _quantise(np.full((2, 5), 3.0))  # no spread
    assert sc == 1e6 and not Qc.any()
    Qt, st = _quantise(np.array([[0.0, 1e-5]]))  # tiny spread: the step is capped at 1e-6
    assert st == 1e6 and Qt.tolist() == [[-5, 5]]


def test_pose_features():
    rng = np.random.default_rng(15)
    poses = rng.uniform(-1, 1, (5, N_POSE))
    X, g = pose_features(poses)
    assert g == 1 and np.allclose(X, np.rad2deg(poses[:, 6:])) and X.flags.c_contiguous
    X21, _ = pose_features(poses[:, 6:])
    assert np.allclose(X21, X)
    P, g3 = pose_features(poses, "positions")
    q = poses.copy()
    q[:, :6] = 0.0
    assert g3 == 3 and np.allclose(P, forward_kinematics(q).reshape(5, -1))
    given = rng.normal(size=(5, 20, 3))
    Pg, _ = pose_features(poses, "positions", positions=given)
    assert np.allclose(Pg, given.reshape(5, 60))
    with pytest.raises(ValueError, match=r"poses must be \(N, 21\) or \(N, 27\), got \(5, 20\)"):
        pose_features(poses[:, :20])
    with pytest.raises(ValueError, match=r"poses must be \(N, 21\) or \(N, 27\)"):
        pose_features(poses[0])
    with pytest.raises(ValueError, match=r"poses must be \(N, 27\) for positions, got \(5, 21\)"):
        pose_features(poses[:, 6:], "positions")
    with pytest.raises(ValueError, match=r"poses must be \(N, 27\) for positions"):
        pose_features(poses[0], "positions")
    with pytest.raises(ValueError, match=r"positions must be \(N, 20, 3\)"):
        pose_features(poses, "positions", positions=given[:, :19])
    with pytest.raises(ValueError, match="metric must be 'angles' or 'positions', got 'v'"):
        pose_features(poses, "v")


def test_sample_poses_is_sampling_of_the_features():
    rng = np.random.default_rng(16)
    poses = rng.uniform(-1, 1, (40, N_POSE))
    r = sample_poses(poses, metric="positions", max_samples=8, farthest="approx", epsilon=0.1)
    X, g = pose_features(poses, "positions")
    ref = low_dispersion_sample(X, group=g, max_samples=8, farthest="approx", epsilon=0.1)
    assert list(r.order) == list(ref.order) and r.metric == "positions" and r.epsilon == 0.1
    assert r.pair_stats["exact"] is False
    ra = sample_poses(poses, max_samples=4)
    assert list(ra.order) == _brute_fps(_dmat(np.rad2deg(poses[:, 6:]), 1), 0.0, 4)[0]


def test_nearest_neighbour_distances():
    rng = np.random.default_rng(17)
    for g in (1, 3):
        X = rng.normal(size=(25, 3 * g))
        D = _dmat(X, g)
        np.fill_diagonal(D, np.inf)
        assert np.allclose(nearest_neighbour_distances(X, g), D.min(axis=1))
    assert nearest_neighbour_distances(np.zeros((1, 3))).tolist() == [np.inf]
    assert nearest_neighbour_distances(np.zeros((0, 3))).shape == (0,)
    assert nearest_neighbour_distances(np.array([[0.0], [2.0]])).tolist() == [2.0, 2.0]


def test_parallel_switch_gives_the_same_result(monkeypatch):
    rng = np.random.default_rng(18)
    X = rng.normal(size=(90, 4))
    serial = low_dispersion_sample(X, max_samples=20)
    monkeypatch.setattr(S, "_PARALLEL_MIN_WORK", 0)
    par = low_dispersion_sample(X, max_samples=20)
    assert list(par.order) == list(serial.order) and par.dispersion == serial.dispersion


def test_sample_poses_defaults_and_given_positions():
    rng = np.random.default_rng(19)
    poses = np.zeros((12, N_POSE))
    poses[:, 6:] = rng.uniform(0, 0.005, (12, 21))  # all within 0.3 degrees of each other
    r = sample_poses(poses)
    assert len(r.order) == 12 and r.stop_reason == "exhausted" and r.epsilon == 0.0
    given = rng.normal(size=(12, 20, 3))
    rp = sample_poses(poses, metric="positions", positions=given, max_samples=5)
    ref = low_dispersion_sample(given.reshape(12, 60), group=3, max_samples=5)
    assert list(rp.order) == list(ref.order)
    two = low_dispersion_sample(given.reshape(12, 60), group=3, max_samples=2)
    assert two.summary()["farthest_pair_distance"] == pytest.approx(
        _dmat(given.reshape(12, 60), 3).max()
    )


def test_pose_features_are_float64():
    P, _ = pose_features(np.zeros((3, N_POSE)), "positions", positions=np.ones((3, 20, 3), int))
    assert P.dtype == np.float64
