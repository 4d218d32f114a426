"""The SIG EMD's Python entry points with every parameter set away from its default, checked
against the pairwise solver and the brute-force LP of test_sig_emd (mutation testing:
docs/mutation.md).  Few, small signatures: fast also with NUMBA_DISABLE_JIT=1."""

from __future__ import annotations

import numpy as np
import pytest
from _sig_synth import random_signature
from test_sig_emd import _lp

from recognizers.sig.emd import (
    EmdParams,
    angular_distance,
    batch_distances,
    lower_bounds,
    nearest,
    sig_distance,
    sig_terms,
    transport,
)

P = EmdParams(delta=0.08, alpha=0.3, alpha_abd=0.7, alpha_z=0.4, z_scale=25.0)


def _pack(sigs):
    offsets = np.r_[0, np.cumsum([len(s) for s in sigs])].astype(np.int64)
    data = np.ascontiguousarray(np.vstack([s for s in sigs if len(s)] or [np.zeros((0, 7))]))
    return data, offsets


def _db(seed=1, n=12):
    rng = np.random.default_rng(seed)
    sigs = [random_signature(rng, int(rng.integers(1, 5))) for _ in range(n)]
    sigs[3] = np.zeros((0, 7))  # an empty entry
    return sigs


def test_params_to_dict_and_defaults():
    assert EmdParams().to_dict() == {
        "delta": 0.06,
        "alpha": 0.5,
        "alpha_abd": 1.0,
        "alpha_z": 0.0,
        "z_scale": EmdParams().z_scale,
    }
    assert P.to_dict()["z_scale"] == 25.0 and P.to_dict()["alpha_z"] == 0.4


def test_sig_terms_every_parameter_counts():
    rng = np.random.default_rng(2)
    S, T = random_signature(rng, 3), random_signature(rng, 4)
    base = sig_terms(S, T, P)
    assert set(base) == {"emdx", "c", "d", "work", "flow"}
    assert base["d"] == pytest.approx((1 - 0.3) * base["emdx"] + 0.3 * base["c"])
    assert sig_distance(S, T, P) == pytest.approx(base["d"]) and isinstance(
        sig_distance(S, T, P), float
    )
    assert base["flow"].shape == (4, 5)
    # the work is the LP optimum with Δ = 0.08
    m, n = len(S), len(T)
    d = np.full((m + 1, n + 1), 0.08)
    d[1:, 1:] = np.minimum(angular_distance(S, T), 0.08)
    work, _ = _lp(d, np.r_[T[:, 5].sum(), S[:, 5]], np.r_[S[:, 5].sum(), T[:, 5]])
    assert base["work"] == pytest.approx(work, abs=1e-9)
    for field, value in (
        ("delta", 0.03),
        ("alpha", 0.6),
        ("alpha_abd", 0.2),
        ("alpha_z", 0.9),
        ("z_scale", 5.0),
    ):
        q = EmdParams(**{**P.to_dict(), field: value})
        assert sig_distance(S, T, q) != pytest.approx(base["d"], rel=1e-6), field
    # the default parameters are the paper's
    assert sig_distance(S, T) == pytest.approx(sig_terms(S, T, EmdParams())["d"])
    assert sig_distance(S, T) != pytest.approx(base["d"], rel=1e-6)


def test_batch_lower_bounds_and_nearest_match_pairwise():
    sigs = _db()
    data, offsets = _pack(sigs)
    rng = np.random.default_rng(5)
    q = random_signature(rng, 3)
    cand = np.array([0, 2, 3, 5, 7, 8, 11], np.int64)
    pair = np.array([sig_distance(q, sigs[e], P) for e in cand])
    bd = batch_distances(q, data, offsets, cand, P)
    assert np.allclose(bd, pair, atol=1e-12) and bd.shape == (7,)
    assert np.allclose(batch_distances(q, data, offsets, list(cand), P), pair)
    lb = lower_bounds(q, data, offsets, cand, P)
    assert lb.shape == (7,) and np.all(lb <= pair + 1e-12)
    assert np.any(np.isfinite(lb)) and np.any(lb > 0)
    lb_default = lower_bounds(q, data, offsets, cand)
    assert not np.allclose(lb_default, lb)
    for prune in (True, False):
        e, d, solved = nearest(q, data, offsets, cand, 3, P, prune=prune)
        order = np.lexsort((cand, pair))[:3]
        assert e.tolist() == cand[order].tolist() and np.allclose(d, pair[order])
        assert isinstance(solved, int) and 3 <= solved <= 7
        if not prune:
            assert solved == 7
    e1, d1, _ = nearest(q, data, offsets, cand, 1, P)
    assert e1.tolist() == [cand[np.argmin(pair)]]
    eall, dall, _ = nearest(q, data, offsets, cand, 20, P)
    assert len(eall) == 7 and np.all(np.diff(dall) >= 0)
    # default parameters differ from P
    ed, dd, _ = nearest(q, data, offsets, cand, 7)
    assert np.allclose(np.sort(dd), np.sort([sig_distance(q, sigs[x]) for x in cand]))
    bdd = batch_distances(q, data, offsets, cand)
    assert np.allclose(bdd, [sig_distance(q, sigs[x]) for x in cand])


def test_angular_distance_cases():
    def seg(a, b):
        s = np.zeros((1, 7))
        s[0, 0], s[0, 1] = a, b
        return s

    # T inside S, S inside T: 0; disjoint: the smaller end difference (circular)
    assert angular_distance(seg(0.1, 0.4), seg(0.2, 0.3))[0, 0] == 0.0
    assert angular_distance(seg(0.2, 0.3), seg(0.1, 0.4))[0, 0] == 0.0
    assert angular_distance(seg(0.1, 0.2), seg(0.25, 0.5))[0, 0] == pytest.approx(0.15)
    assert angular_distance(seg(0.95, 0.05), seg(0.1, 0.12))[0, 0] == pytest.approx(0.07)
    d = angular_distance(np.vstack([seg(0.1, 0.2), seg(0.5, 0.6)]), seg(0.55, 0.58))
    assert d.shape == (2, 1) and d[1, 0] == 0.0 and d[0, 0] == pytest.approx(0.38)
    assert angular_distance(np.zeros((0, 7)), seg(0, 1)).shape == (0, 1)


def test_transport_checks_and_allowed_arcs():
    a, b = np.array([1.0, 2.0]), np.array([2.0, 1.0])
    cost = np.array([[0.0, 1.0], [1.0, 0.0]])
    f = transport(a, b, cost)
    assert np.allclose(f, [[1.0, 0.0], [1.0, 1.0]])
    assert f.dtype == np.float64
    blocked = transport(
        [1.0, 2.0], [2.0, 1.0], cost, allowed=np.array([[False, True], [True, True]])
    )
    assert np.allclose(blocked, [[0.0, 1.0], [2.0, 0.0]])
    with pytest.raises(ValueError, match=r"unbalanced transport: 3.0 != 3.1"):
        transport(a, np.array([2.0, 1.1]), cost)
    # balance is judged relatively tightly, not to 1e-8 absolute
    transport(a * 1e-3, b * 1e-3 * (1 + 1e-13), cost)
    with pytest.raises(ValueError, match="unbalanced"):
        transport(a * 1e-3, b * 1e-3 * (1 + 1e-9), cost)
    ints = transport(np.array([1, 2]), np.array([2, 1]), cost.astype(int))
    assert np.allclose(ints, f)


def test_shape_errors_name_the_shape():
    rng = np.random.default_rng(4)
    S = random_signature(rng, 2)
    with pytest.raises(ValueError, match=r"a signature is a \(k, 7\) array, got shape \(2, 6\)"):
        sig_distance(S[:, :6], S)
    with pytest.raises(ValueError, match=r"got shape \(7,\)"):
        sig_terms(S, S[0])
    with pytest.raises(ValueError, match=r"\(k, 7\)"):
        batch_distances(S[:, :5], *_pack([S]), np.array([0]))
    with pytest.raises(ValueError, match=r"\(k, 7\)"):
        lower_bounds(S[None], *_pack([S]), np.array([0]))
    with pytest.raises(ValueError, match=r"\(k, 7\)"):
        nearest(S[:, :3], *_pack([S]), np.array([0]), 1)
    assert sig_distance(S.tolist(), S) == pytest.approx(0.0, abs=1e-12)


def test_nearest_prunes_by_default():
    """Entries far from the query are never solved: their lower bound exceeds the k-th best."""
    rng = np.random.default_rng(8)
    q = random_signature(rng, 3, 0.2, 0.4)
    near = [q + rng.normal(0, 0.002, q.shape) for _ in range(3)]
    far = [random_signature(rng, 3, 0.6, 0.9) for _ in range(9)]
    for s in near:
        s[:, 5] = np.abs(s[:, 5])
    sigs = near + far
    data, offsets = _pack(sigs)
    cand = np.arange(len(sigs), dtype=np.int64)
    e, d, solved = nearest(q, data, offsets, cand, 2)
    e_all, d_all, solved_all = nearest(q, data, offsets, cand, 2, prune=False)
    assert e.tolist() == e_all.tolist() and np.allclose(d, d_all)
    assert set(e.tolist()) <= {0, 1, 2} and solved_all == len(sigs)
    assert solved < len(sigs)
