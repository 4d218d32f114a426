"""Low-dispersion sampling against brute force on inputs small enough to run as plain Python
(NUMBA_DISABLE_JIT=1, as under mutation testing: docs/mutation.md), covering each pruning path
of the farthest-point loop and the exact farthest pair.

The loop and the exact farthest pair are exact whatever their pruning does, so a broken shortcut
shows only in the work done.  On structured data the work an exact method cannot avoid is known
(brute force over the distance matrix), and so is the work the documented rules allow; the tests
after ``_d_to`` check the work counters (``distances_measured``, ``pair_stats``) against those
counts."""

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


def test_farthest_pair_counts_the_pairs_of_every_block():
    """Points on a circle (one group of 2): every radius from the centre is about 1 and every
    radius sum about 2, near the diameter, so the scan runs through more than one block of sorted
    positions (512, then 1024) and must compare pairs in each; the count adds up the blocks."""
    rng = np.random.default_rng(24)
    t = rng.uniform(0, 2 * np.pi, 600)
    X = np.c_[np.cos(t), np.sin(t)]
    D = _dmat(X, 2)
    i, j, d, st = farthest_pair(X, 2)
    assert D[i, j] == D.max() == d
    hi_, hj, hd, _ = _hop_pair_numpy(X, 2)
    centres = {
        "hop-midpoint": 0.5 * (X[hi_] + X[hj]),
        "median": np.median(X, axis=0),
        "box-centre": 0.5 * (X.min(axis=0) + X.max(axis=0)),
    }
    r = _d_to(X, centres[st["centre"]], 2)
    must = _pairs_with_radius_sum(r, d)
    # pairs that must be compared with a sorted position beyond the first block of 512
    order = np.argsort(-r, kind="stable")
    late = _pairs_with_radius_sum(r, d) - _pairs_with_radius_sum(r[order[:513]], d)
    assert late > 1000 and must - late > 1000
    assert must <= st["candidate_pairs"] <= _pairs_with_radius_sum(r, hd)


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


def _d_to(X: np.ndarray, c: np.ndarray, g: int) -> np.ndarray:
    """Eq. (1) from every row of X to the point c, in numpy."""
    return np.linalg.norm((X - c).reshape(len(X), -1, g), axis=-1).mean(-1)


def _hop_pair_numpy(X: np.ndarray, g: int, hops: int = 8) -> tuple[int, int, float, int]:
    """The module docstring's farthest-point hops, written out: (i, j, distance, hops made)."""
    a = int(np.argmax(_d_to(X, X.mean(axis=0), g)))
    da = _d_to(X, X[a], g)
    b = int(np.argmax(da))
    best = (min(a, b), max(a, b), float(da[b]))
    made = 0
    for _ in range(hops):
        db = _d_to(X, X[b], g)
        c = int(np.argmax(db))
        if db[c] <= best[2]:
            break
        a, b = b, c
        best = (min(a, b), max(a, b), float(db[c]))
        made += 1
    return best[0], best[1], best[2], made


def _pairs_with_radius_sum(r: np.ndarray, L: float) -> int:
    """Pairs i < j with r_i + r_j >= L (with the same relative slack as the scan's threshold)."""
    iu = np.triu_indices(len(r), 1)
    return int(np.sum(r[iu[0]] + r[iu[1]] >= L * (1.0 - 1e-9) - 1e-12))


def _centre_admitting_fewest(X, g, hi_, hj, hd):
    """The candidate centres of the pair scan, the name of the first one whose radius bound
    admits the fewest pairs at the hop distance ``hd``, and that number of pairs."""
    centres = {
        "hop-midpoint": 0.5 * (X[hi_] + X[hj]),
        "median": np.median(X, axis=0),
        "box-centre": 0.5 * (X.min(axis=0) + X.max(axis=0)),
    }
    admitted = {c: _pairs_with_radius_sum(_d_to(X, v, g), hd) for c, v in centres.items()}
    best = min(admitted.values())
    return centres, next(c for c in admitted if admitted[c] == best), best


def _changed_rows(D: np.ndarray, order) -> int:
    """Rows (not yet members) that come strictly closer to the sample set as each member joins:
    the exact distances any exact farthest-point pass must measure."""
    near = np.full(len(D), np.inf)
    count = 0
    for s in order:
        closer = D[s] < near
        closer[s] = False
        closer &= near >= 0
        count += int(closer.sum())
        near = np.minimum(near, D[s])
        near[s] = -1.0
    return count


@pytest.mark.parametrize("g", [1, 3])
def test_farthest_pair_compares_only_pairs_the_radius_bound_admits(g):
    """Compared pairs lie between the pairs whose radius sum reaches the diameter (all must be
    compared) and those whose sum reaches the hop pair's distance (the scan's first bound),
    around the centre that admits the fewest; the hop pair is the one of the written-out hops."""
    rng = np.random.default_rng(20 + g)
    n = 240
    X = rng.normal(size=(n, 3 * g)) * rng.uniform(0.5, 3, size=(n, 1))
    X[:, 0] *= 2.5
    D = _dmat(X, g)
    i, j, d, st = farthest_pair(X, g)
    hi_, hj, hd, _ = _hop_pair_numpy(X, g)
    assert st["hop_distance"] == pytest.approx(hd, rel=1e-12)
    assert d == pytest.approx(D.max(), rel=1e-12)
    centres, first_best, best = _centre_admitting_fewest(X, g, hi_, hj, hd)
    assert st["centre"] == first_best
    r = _d_to(X, centres[first_best], g)
    must = _pairs_with_radius_sum(r, d)
    assert must <= st["candidate_pairs"] <= best
    assert best < n * (n - 1) // 10  # the bound does prune on this data (a known property)


def test_farthest_pair_candidate_count_is_exact_when_the_hops_find_the_diameter():
    """Two far outliers: the hops find the diameter, so the scan compares exactly the pairs whose
    radius sum reaches it."""
    rng = np.random.default_rng(23)
    X = rng.normal(size=(300, 3))
    X[17] = [40.0, 1.0, 0.0]
    X[211] = [-38.0, 0.0, 2.0]
    i, j, d, st = farthest_pair(X)
    assert (i, j) == (17, 211) and st["hop_distance"] == d
    centres = {
        "hop-midpoint": 0.5 * (X[17] + X[211]),
        "median": np.median(X, axis=0),
        "box-centre": 0.5 * (X.min(axis=0) + X.max(axis=0)),
    }
    r = _d_to(X, centres[st["centre"]], 1)
    assert st["candidate_pairs"] == _pairs_with_radius_sum(r, d)
    assert st["candidate_pairs"] <= min(
        _pairs_with_radius_sum(_d_to(X, c, 1), d) for c in centres.values()
    )


def _clusters(rng, n_clusters, dim, spread, size=64):
    """Tight clusters of ``size`` consecutive rows (one per 64-row block) far apart."""
    centres = rng.uniform(-1000, 1000, size=(n_clusters, dim))
    return np.repeat(centres, size, axis=0) + rng.normal(
        scale=spread, size=(n_clusters * size, dim)
    )


def _bound_admits(X: np.ndarray, g: int, order) -> int:
    """Rows (not yet members) whose documented lower bound, the sum of the groups' L1 norms over
    sqrt(g), is below their distance to the sample set as each member joins: with g = 1 the bound
    is the distance itself, with g = 3 it admits more rows than change."""
    n = len(X)
    P = X.reshape(n, -1, g)
    D = np.linalg.norm(P[:, None] - P[None], axis=-1).mean(-1)
    low = np.abs(P[:, None] - P[None]).sum(-1).sum(-1) / np.sqrt(g) / P.shape[1]
    near = np.full(n, np.inf)
    count = 0
    for s in order:
        admit = (low[s] < near * (1 + 1e-6)) & (near >= 0)
        admit[s] = False
        count += int(admit.sum())
        near = np.minimum(near, D[s])
        near[s] = -1.0
    return count


def test_one_sample_per_cluster_measures_only_the_rows_that_change():
    """Clusters far apart relative to their spread: the bounds decide every other row, so the loop
    measures exactly the rows whose nearest member changes, the least any exact pass can."""
    for seed in (31, 32, 33):
        rng = np.random.default_rng(seed)
        X = _clusters(rng, 6, 3, 0.5)
        D = _dmat(X, 1)
        r = low_dispersion_sample(X, max_samples=6)
        assert list(r.order) == _brute_fps(D, 0.0, 6)[0]
        assert sorted(r.order // 64) == list(range(6))  # one per cluster
        assert r.distances_measured == _changed_rows(D, r.order) == _bound_admits(X, 1, r.order)


def test_positions_clusters_measure_no_more_than_the_bound_admits():
    """With groups of 3 the bound admits some rows that do not change; the loop measures all
    rows that change and none the bound rules out."""
    for seed in (33, 34):
        rng = np.random.default_rng(seed)
        X = _clusters(rng, 6, 9, 0.5)
        D = _dmat(X, 3)
        r = low_dispersion_sample(X, group=3, max_samples=6)
        assert list(r.order) == _brute_fps(D, 0.0, 6)[0]
        assert _changed_rows(D, r.order) <= r.distances_measured <= _bound_admits(X, 3, r.order)


def _small_set(seed: int) -> tuple[np.ndarray, int]:
    """Small point sets of three shapes (normal, exponential, cubed uniform), groups 1 or 3."""
    rng = np.random.default_rng(seed)
    g = 1 if seed % 2 else 3
    n = int(rng.integers(8, 40))
    kind = seed % 3
    if kind == 0:
        X = rng.normal(size=(n, 3 * g))
    elif kind == 1:
        X = rng.exponential(size=(n, 3 * g))
    else:
        X = rng.uniform(-1, 1, size=(n, 3 * g)) ** 3
    return X, g


# seeds of _small_set found by a search with the brute-force helpers above: the centre admitting
# the fewest pairs is the median (0), the hop midpoint (3), the box centre (8); the farthest pair
# contains row 0 and the hops miss it (117); two hops improve the pair (273)
@pytest.mark.parametrize("seed", [0, 3, 8, 117, 273])
def test_farthest_pair_centres_hops_and_row_zero(seed):
    X, g = _small_set(seed)
    n = len(X)
    D = _dmat(X, g)
    iu = np.triu_indices(n, 1)
    k = int(np.argmax(D[iu]))
    ti, tj = int(iu[0][k]), int(iu[1][k])
    hi_, hj, hd, made = _hop_pair_numpy(X, g)
    ai, aj, ad, ast = farthest_pair(X, g, exact=False)
    assert (ai, aj) == (hi_, hj) and ad == pytest.approx(hd, rel=1e-12)
    assert ast["hop_distance"] == ad
    i, j, d, st = farthest_pair(X, g)
    assert (i, j) == (ti, tj) and d == pytest.approx(D[ti, tj], rel=1e-12)
    centres, first_best, best = _centre_admitting_fewest(X, g, hi_, hj, hd)
    assert st["centre"] == first_best
    must = _pairs_with_radius_sum(_d_to(X, centres[st["centre"]], g), d)
    assert must <= st["candidate_pairs"] <= best
    if seed == 117:
        assert ti == 0 and (hi_, hj) != (ti, tj)
    if seed == 273:
        assert made == 2


def test_a_block_beyond_the_new_sample_is_skipped_by_its_radius():
    """A block the triangle bound rules out is not touched even where the member test would let
    some of its rows through.

    Block 0: 64 rows near the origin, 54 a little nearer A = (-1, 0), 10 a little nearer
    B = (1, 0).  Row 64 is A, then F = (1, 3), B, and s = (1, 1.4) (L1 distances / 2).  The
    farthest pair is (A, F); B joins third (the 10 rows come closer to it), then s.  When s
    joins, the block's centre is 1.2 from s and its radius 0.001, beyond every row's distance
    (0.4995) to A or B: the block is skipped.  Its 10 rows nearest B would pass the member test
    (d(B, s) = 0.7 < 2 x 0.4995) and be measured row by row without the block bound.  So the loop
    measures exactly the rows that change, the least any exact pass can."""
    P = np.zeros((64, 2))
    P[:54, 0] = -0.001
    P[54:, 0] = 0.001
    P[:, 1] = np.linspace(0, 1e-4, 64)
    X = np.vstack([P, [[-1.0, 0.0], [1.0, 3.0], [1.0, 0.0], [1.0, 1.4]]])
    D = _dmat(X, 1)
    for k in (2, 3, 4):
        r = low_dispersion_sample(X, max_samples=k)
        assert list(r.order) == [64, 65, 66, 67][:k] == _brute_fps(D, 0.0, k)[0]
        assert r.distances_measured == _changed_rows(D, r.order)
    assert r.distances_measured == 67 + 1 + 11 + 0  # first pass; s joins F; 10 rows and s to B


def _cap(cone: float = 0.8, n: int = 63) -> np.ndarray:
    """n unit vectors (3-D) within arccos(cone) of +x."""
    rng = np.random.default_rng(60)
    v = rng.normal(size=(2000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 0] > cone][:n]


def test_the_member_test_is_kept_after_a_visit_where_it_paid():
    """Row 0 is m = 0, rows 1-63 unit vectors within 37 degrees of +x (one block), row 64 is
    s1 = (2.05, 0, 0), row 65 is s2 at 2.04 from m, 35 degrees from +x (one group of 3).  The
    farthest pair is (m, s1); s2 joins third.  When s1 joins, the member test rules the whole
    block out at the cost of one distance (it paid, so the block keeps it), and when s2 joins it
    rules the block out again (d(m, s2) = 2.04 >= 2 x 1), though the block's radius does not
    and the 16-bit bound (L1 / sqrt(3)) would admit some rows: only the rows that change are
    measured."""
    a = np.deg2rad(35)
    X = np.vstack(
        [[[0.0, 0.0, 0.0]], _cap(), [[2.05, 0.0, 0.0]], [[2.04 * np.cos(a), 2.04 * np.sin(a), 0.0]]]
    )
    D = _dmat(X, 3)
    l1 = np.abs(X - X[65]).sum(axis=1) / np.sqrt(3)
    assert np.sum(l1[1:64] < 1.0) > 5 and not np.any(D[65, 1:64] < 1.0)
    c = X[:64].mean(axis=0)
    assert np.linalg.norm(c - X[65]) - np.linalg.norm(X[:64] - c, axis=1).max() < 1.0
    r = low_dispersion_sample(X, group=3, max_samples=3)
    assert list(r.order) == [0, 64, 65] == _brute_fps(D, 0.0, 3)[0]
    # the first pass (65 rows), then s2 coming closer to s1; nothing when s2 joins
    assert r.distances_measured == 65 + 1 == _changed_rows(D, r.order)


@pytest.mark.parametrize("offset", [0.0, -5.0, 5.0])
def test_a_later_block_beyond_the_new_sample_is_skipped_by_its_radius(offset):
    """test_a_block_beyond_the_new_sample_is_skipped_by_its_radius with the cluster in the second
    block (rows 64-127), whose centre and radius are those of rows 64-127 only, and the whole set
    moved by an offset (distances do not change; a centre averaged over the wrong rows would):
    row 0 is A = (-1, 0), rows 1-61 are F = (1, 3) (distance 0 once the first of them joins:
    never measured again), then B = (1, 0) and s = (1, 1.4)."""
    P = np.zeros((64, 2))
    P[:54, 0] = -0.001
    P[54:, 0] = 0.001
    P[:, 1] = np.linspace(0, 1e-4, 64)
    X = np.vstack([[[-1.0, 0.0]], np.repeat([[1.0, 3.0]], 61, axis=0), [[1.0, 0.0], [1.0, 1.4]], P])
    X += offset
    D = _dmat(X, 1)
    for k in (2, 3, 4):
        r = low_dispersion_sample(X, max_samples=k)
        assert list(r.order) == [0, 1, 62, 63][:k] == _brute_fps(D, 0.0, k)[0]
        assert r.distances_measured == _changed_rows(D, r.order)
    # first pass: the 127 other rows; F: its 60 copies and s; B: 10 rows and s; s: none
    assert r.distances_measured == 127 + 61 + 11


def test_messages_and_empty_result_exactly():
    with pytest.raises(ValueError) as e:
        low_dispersion_sample(np.array([[0.0], [np.nan]]))
    assert str(e.value) == "X has NaN or infinite values (drop samples without a pose first)"
    empty = low_dispersion_sample(np.zeros((0, 2)))
    assert empty.order.shape == (0,) and empty.insert_distance.shape == (0,)
    assert empty.insert_distance.dtype == np.float64


def test_float32_input_is_sampled_in_float64():
    """float32 features are converted first: insert distances are eq. (1) in float64 of the
    float32 values."""
    rng = np.random.default_rng(70)
    X = rng.uniform(-90, 90, size=(40, 5)).astype(np.float32)
    D = _dmat(X.astype(np.float64), 1)
    r = low_dispersion_sample(X, max_samples=10)
    bo, bd = _brute_fps(D, 0.0, 10)
    assert list(r.order) == bo and r.insert_distance.dtype == np.float64
    for m in range(1, 10):
        assert r.insert_distance[m] == pytest.approx(D[bo[m], bo[:m]].min(), rel=1e-13)
    assert r.dispersion == pytest.approx(bd, rel=1e-13)


def test_cpu_times_have_the_stages_of_the_wall_times():
    r = low_dispersion_sample(np.arange(12.0).reshape(6, 2), max_samples=3)
    assert set(r.cpu_s) == set(r.timings_s) == {"farthest_pair", "iterations", "total"}
    assert r.cpu_s["total"] == pytest.approx(r.cpu_s["farthest_pair"] + r.cpu_s["iterations"])
    assert all(v >= 0 for v in r.cpu_s.values())


def test_ties_on_an_integer_lattice_go_to_the_smallest_row():
    """Integer coordinates, group 1: distances are multiples of 1/3 and tie everywhere, within
    and across the 64-row blocks; the farthest row on a tie is the smallest (brute force's
    argmax)."""
    rng = np.random.default_rng(80)
    X = rng.integers(0, 4, size=(200, 3)).astype(float)
    D = _dmat(X, 1)
    for k in (30, 60):
        r = low_dispersion_sample(X, max_samples=k)
        assert list(r.order) == _brute_fps(D, 0.0, k)[0]


def test_farthest_pair_of_two_rows_and_of_float32_rows():
    i, j, d, st = farthest_pair(np.array([[0.0, 1.0], [3.0, -1.0]]))
    assert (i, j, d) == (0, 1, 2.5) and st["centre"] is not None
    rng = np.random.default_rng(81)
    X = rng.uniform(-90, 90, size=(30, 4)).astype(np.float32)
    D = _dmat(X.astype(np.float64), 1)
    i, j, d, _ = farthest_pair(X)
    assert d == pytest.approx(D.max(), rel=1e-13) and D[i, j] == D.max()


def test_quantise_scale_for_a_range_below_one():
    """Half-range 0.4: steps of 0.4 / 32000 (the 1e6 cap applies only below 0.032)."""
    XT = np.array([[-0.4, 0.0, 0.4], [0.1, 0.2, 0.3]])
    Q, scale = _quantise(XT)
    assert scale == pytest.approx(32000.0 / 0.4) and Q[0].tolist() == [-32000, 0, 32000]
    assert Q[1].tolist() == [-8000, 0, 8000]


def test_count_candidate_pairs_equal_radii_and_tiny_sets():
    """Equal radii r: every pair has sum 2 r, so all n (n - 1) / 2 pairs count up to L = 2 r."""
    R = np.full(7, 1.5)
    assert _count_candidate_pairs(R, 3.0) == 21
    assert _count_candidate_pairs(R, 3.0 + 1e-6) == 0
    assert _count_candidate_pairs(np.array([4.0]), 0.0) == 0
    assert _count_candidate_pairs(np.array([3.0, 2.0, 1.0]), 4.0) == 2  # 3 + 2, 3 + 1


@pytest.mark.parametrize("seed", [40, 41])
def test_uniform_poses_measure_exactly_the_rows_that_change(seed):
    """Uniform random angles (21 of them, group 1): neither the block radius nor the member test
    rules rows out, so the 16-bit lower bound decides; with group 1 it is the distance itself
    up to the quantisation step, so only rows that come closer are measured."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-90, 90, size=(130, 21))
    D = _dmat(X, 1)
    r = low_dispersion_sample(X, max_samples=20)
    assert list(r.order) == _brute_fps(D, 0.0, 20)[0]
    assert r.distances_measured == _changed_rows(D, r.order)


def test_features_and_distances_are_float64_whatever_the_input():
    rng = np.random.default_rng(50)
    poses = rng.uniform(-1, 1, (6, N_POSE)).astype(np.float32)
    X, g = pose_features(poses)
    assert X.dtype == np.float64 and g == 1
    assert np.array_equal(X, np.rad2deg(poses[:, 6:].astype(np.float64)))
    Y = rng.normal(size=(20, 6)).astype(np.float32)
    D = _dmat(Y.astype(np.float64), 3)
    np.fill_diagonal(D, np.inf)
    nn = nearest_neighbour_distances(Y, 3)
    assert nn.dtype == np.float64
    np.testing.assert_allclose(nn, D.min(axis=1), rtol=1e-13)


def test_positions_shape_error_names_the_shape():
    with pytest.raises(ValueError, match=r"positions must be \(N, 20, 3\), got \(5, 19, 3\)"):
        pose_features(np.zeros((5, N_POSE)), "positions", positions=np.zeros((5, 19, 3)))


def test_the_member_test_rules_out_a_block_the_other_bounds_admit():
    """Row 0 is m = 0, rows 1-63 unit vectors within 60 degrees of +x (one block), row 64 is
    s = (2.05, 0, 0); one group of 3 (Euclidean distance).  (m, s) is the farthest pair.  When s
    joins, every row of the block is nearest m at distance 1 and d(m, s) = 2.05 >= 2 x 1, so by
    the triangle inequality none comes closer: the member test rules the block out.  The block's
    radius does not (its centre is too near s), and neither does the 16-bit bound, the groups'
    L1 norm over sqrt(3), which is below 1 for the rows near the x axis.  When the third sample
    joins (a row of the block, d(m, it) = 1 < 2), the member test rules nothing out and the rows
    measured are those the L1 bound admits."""
    rng = np.random.default_rng(60)
    v = rng.normal(size=(400, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 0] > 0.5][:63]
    X = np.vstack([[[0.0, 0.0, 0.0]], v, [[2.05, 0.0, 0.0]]])
    D = _dmat(X, 3)
    l1 = np.abs(X[:, None] - X[None]).sum(-1) / np.sqrt(3)
    assert np.sum(l1[64, 1:64] < 1.0) > 5 and not np.any(D[64, 1:64] < 1.0)
    c = X[:64].mean(axis=0)
    assert np.linalg.norm(c - X[64]) - np.linalg.norm(X[:64] - c, axis=1).max() < 1.0
    two = low_dispersion_sample(X, group=3, max_samples=2)
    assert list(two.order) == [0, 64]
    assert two.distances_measured == 64  # the first pass only
    three = low_dispersion_sample(X, group=3, max_samples=3)
    assert list(three.order) == _brute_fps(D, 0.0, 3)[0]
    t = three.order[2]
    near = np.minimum(D[0], D[64])
    admit = l1[t] < near
    admit[[0, 64, t]] = False
    assert three.distances_measured - 64 == int(admit.sum()) > _changed_rows(D, three.order) - 64


def _greedy(D: np.ndarray, first: int, second: int, k: int) -> list[int]:
    """Farthest-point order from a given first pair (brute force)."""
    o = [first, second][:k]
    near = np.minimum(D[first], D[second])
    while len(o) < k:
        m = near.copy()
        m[o] = -1
        o.append(int(np.argmax(m)))
        near = np.minimum(near, D[o[-1]])
    return o


def test_a_block_whose_member_test_did_not_pay_uses_the_16_bit_bound_next():
    """The documented back-off: a block where the member test rules too little out drops it for
    its next visits.  The block of the test above, with F = (-10, 0, 0) joining first and m
    second (the loop called with that pair): when m joins, all 63 rows of the block come closer
    (the member test rules none out, so it did not pay), and when s joins next, the block's rows
    go through the 16-bit bound, which measures the rows its L1 bound admits (none comes
    closer), not the member test, which would measure none."""
    rng = np.random.default_rng(60)
    v = rng.normal(size=(400, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 0] > 0.5][:63]
    X = np.vstack([[[0.0, 0.0, 0.0]], v, [[2.05, 0.0, 0.0]], [[-10.0, 0.0, 0.0]]])
    D = _dmat(X, 3)
    XT = np.ascontiguousarray(X.T)
    QT, q_scale = _quantise(XT)

    def run(k):
        order, _, _, _, measured = S._fps_loop_serial(X, XT, QT, q_scale, 3, 65, 0, k, 0.0, 64)
        assert list(order) == _greedy(D, 65, 0, k)
        return measured

    assert run(2) == 65 + 64 == _changed_rows(D, [65, 0])  # first pass; all rows come closer to m
    l1 = np.abs(X - X[64]).sum(axis=1) / np.sqrt(3)
    near = np.minimum(D[65], D[0])
    admit = l1 < near
    admit[[0, 64, 65]] = False
    # no row within the 16-bit steps' slack (3 coordinates, 1 / q_scale each) of the bound
    slack = 3 * (1 + 1e-6) / q_scale / np.sqrt(3)
    assert not np.any(admit[1:64] != (l1 - slack < near)[1:64])
    assert not np.any(D[64, 1:64] < 1.0) and admit.sum() > 5
    assert run(3) == 65 + 64 + int(admit.sum())


def test_farthest_pair_message_exactly():
    with pytest.raises(ValueError) as e:
        farthest_pair(np.zeros((1, 3)))
    assert str(e.value) == "need at least 2 points for a farthest pair"
