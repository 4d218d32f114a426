"""The exact lower bound of the SIG dissimilarity and the pruned k-nearest search built on it.

The bound must never exceed the solver's distance (else pruning could drop a true neighbour),
and the pruned search must return exactly what solving every candidate returns, ties included.
"""

from __future__ import annotations

import numpy as np
import pytest
from _sig_synth import random_signature

from recognizers.sig.emd import EmdParams, batch_distances, lower_bounds, nearest, sig_terms
from recognizers.sig.index import IndexParams, SignatureIndex


def _near(rng, S, jitter):
    """S with its supports shifted and masses/persistence perturbed a little (a close neighbour)."""
    T = S.copy()
    T[:, :3] = (T[:, :3] + rng.normal(0, jitter, (len(S), 1))) % 1.0
    T[:, 4:6] *= rng.uniform(0.8, 1.25, (len(S), 2))
    return T


def _packed(sigs):
    off = np.concatenate([[0], np.cumsum([len(s) for s in sigs])]).astype(np.int64)
    return np.concatenate(sigs), off


PARAMS = [
    EmdParams(),
    EmdParams(alpha_abd=0.0),
    EmdParams(alpha_z=1.0),
    EmdParams(alpha=0.2),
    EmdParams(alpha=0.9, delta=0.1),
]


@pytest.mark.parametrize("p", PARAMS, ids=lambda p: f"a{p.alpha}-abd{p.alpha_abd}-z{p.alpha_z}")
@pytest.mark.parametrize("lo, hi", [(0.2, 0.8), (0.4, 0.5)])  # spread / crowded segments
def test_bound_never_exceeds_the_distance_and_is_not_trivial(p, lo, hi):
    rng = np.random.default_rng(17)
    q = random_signature(rng, 4, lo, hi)
    sigs = [random_signature(rng, int(rng.integers(0, 7)), lo, hi) for _ in range(300)]
    sigs += [_near(rng, q, 0.01) for _ in range(100)]
    data, off = _packed(sigs)
    cand = np.arange(len(sigs))
    d = batch_distances(q, data, off, cand, p)
    lb = lower_bounds(q, data, off, cand, p)
    assert np.all(lb <= d + 1e-12 * (1 + np.abs(d)))
    # the bound carries information: far entries get a bound above the nearest distance
    assert np.mean(lb[np.isfinite(lb)] > np.sort(d)[4]) > 0.3
    for s, b, want in zip(sigs[:40], lb[:40], d[:40], strict=True):
        assert abs(sig_terms(q, s, p)["d"] - want) < 1e-12
        if len(s) == 0:
            assert b == -np.inf  # no bound for an empty side


def test_bound_of_a_single_pair_by_hand():
    # one segment each, supports 0.01 apart at both ends (dφ = 0.01 < Δ), same persistence and
    # mass: the bound is (1-α)Δ·2w - g·w + α·0 over w with g = Δ - (1-α)·0.01 = 0.055
    S = np.array([[0.40, 0.45, 0.42, 2.0, 1.0, 0.1, 0.0]])
    T = np.array([[0.41, 0.46, 0.43, 2.0, 1.0, 0.1, 0.0]])
    lb = lower_bounds(S, T, np.array([0, 1]), np.array([0]))[0]
    assert np.isclose(lb, (0.5 * 0.06 * 0.2 - 0.055 * 0.1) / 0.1)
    assert lb <= sig_terms(S, T)["d"] + 1e-15
    # no open arc (supports farther than Δ): every unit goes through the extras, U = 2w
    T2 = T.copy()
    T2[0, :3] += 0.2
    lb2 = lower_bounds(S, T2, np.array([0, 1]), np.array([0]))[0]
    assert np.isclose(lb2, (0.5 * 0.06 * 0.2 + 0.5 * 0.2) / 0.1)
    assert np.isclose(lb2, sig_terms(S, T2)["d"])  # tight: the plan is forced


@pytest.mark.parametrize("p", PARAMS[:3], ids=lambda p: f"abd{p.alpha_abd}-z{p.alpha_z}")
def test_pruned_nearest_equals_solving_all_with_ties(p):
    rng = np.random.default_rng(23)
    for trial in range(20):
        q = random_signature(rng, int(rng.integers(1, 6)))
        sigs = [random_signature(rng, int(rng.integers(0, 7))) for _ in range(150)]
        sigs += [_near(rng, q, 0.005) for _ in range(30)]
        sigs += [sigs[-1].copy() for _ in range(4)]  # exact ties at the top
        order = rng.permutation(len(sigs))
        sigs = [sigs[i] for i in order]
        data, off = _packed(sigs)
        cand = np.sort(rng.choice(len(sigs), size=120 + trial, replace=False))
        cand = np.union1d(cand, order.argsort()[-5:])  # keep the tied copies among the candidates
        d = batch_distances(q, data, off, cand, p)
        for k in (1, 3, 5, 8):
            want = np.lexsort((cand, d))[:k]
            e0, d0, n0 = nearest(q, data, off, cand, k, p, prune=False)
            e1, d1, n1 = nearest(q, data, off, cand, k, p, prune=True)
            assert np.array_equal(e0, cand[want]) and np.array_equal(d0, d[want])
            assert np.array_equal(e1, e0) and np.array_equal(d1, d0)
            assert n0 == cand.size and n1 < cand.size


def test_nearest_edge_cases():
    rng = np.random.default_rng(2)
    sigs = [random_signature(rng, 3) for _ in range(4)] + [np.zeros((0, 7))]
    data, off = _packed(sigs)
    cand = np.arange(5)
    e, d, n = nearest(sigs[0], data, off, cand, 10)
    assert e.size == 5 and e[0] == 0 and d[0] == 0.0  # k > candidates: all, itself first
    e, d, n = nearest(sigs[0], data, off, cand, 0)
    assert e.size == 0 and n == 0
    e, d, n = nearest(np.zeros((0, 7)), data, off, cand, 1)  # empty query: no bound, all solved
    assert e.tolist() == [4] and d[0] == 0.0 and n == 5


def test_index_query_prune_switch_keeps_the_answer():
    rng = np.random.default_rng(9)
    sigs = [random_signature(rng, int(rng.integers(1, 6))) for _ in range(400)]
    on = SignatureIndex(sigs, IndexParams(speedups=False))
    off = SignatureIndex(sigs, IndexParams(speedups=False, prune=False))
    solved = 0
    for q in sigs[:20]:
        qq = _near(rng, q, 0.003)
        e1, d1, n1 = on.query(qq, 5)
        e0, d0, n0 = off.query(qq, 5)
        assert np.array_equal(e1, e0) and np.array_equal(d1, d0)
        assert n0 == len(sigs)
        solved += n1
    assert solved < 20 * len(sigs) / 2
