"""SIG's index speed-ups and the depth-aware term: tests that fail when either is switched off.

Signatures are built by hand (columns of ``recognizers.sig.signature``), so the
expected cluster keys, candidate sets and distance terms are known exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from recognizers.base import make_method
from recognizers.sig.emd import EmdParams, sig_terms
from recognizers.sig.index import IndexParams, SignatureIndex
from recognizers.sig.signature import PERS, PHI_A, PHI_B, PHI_M, RHO_M, W, Z


def _sig(centres, pers, w=None, z=None, half=0.02) -> np.ndarray:
    """Signature (k, 7): segments centred at ``centres`` (turns), persistence ``pers`` (radii)."""
    k = len(centres)
    s = np.zeros((k, 7))
    s[:, PHI_M] = centres
    s[:, PHI_A] = np.asarray(centres) - half
    s[:, PHI_B] = np.asarray(centres) + half
    s[:, RHO_M] = 2.0
    s[:, PERS] = pers
    s[:, W] = 1.0 if w is None else w
    s[:, Z] = 0.0 if z is None else z
    return s


def _database():
    """Entries 0-3: two persistent segments; 4-7: three; 8-9: two, far-away centroid."""
    sigs = []
    for i in range(4):
        sigs.append(_sig([0.40 + 0.003 * i, 0.60], [0.8, 0.9]))
    for i in range(4):
        sigs.append(_sig([0.40 + 0.003 * i, 0.50, 0.60], [0.8, 0.9, 0.7]))
    for i in range(2):
        sigs.append(_sig([0.15 + 0.01 * i, 0.25], [0.8, 0.9]))
    return sigs


def test_cluster_keys_count_persistent_segments():
    idx = SignatureIndex(_database())
    assert idx.keys.tolist() == [2] * 4 + [3] * 4 + [2] * 2
    # a segment below cluster_pers does not count
    assert idx.key(_sig([0.4, 0.5, 0.6], [0.8, 0.1, 0.9])) == 2


def test_clustering_restricts_candidates_and_switching_it_off_does_not():
    sigs = _database()
    q = _sig([0.405, 0.50, 0.60], [0.85, 0.8, 0.75])  # three persistent segments
    on = SignatureIndex(sigs, IndexParams(centroid=False))
    assert sorted(on.candidates(q).tolist()) == [4, 5, 6, 7]
    off = SignatureIndex(sigs, IndexParams(cluster=False, centroid=False))
    assert sorted(off.candidates(q).tolist()) == list(range(10))
    # the default index clusters (and thresholds the centroid): the far-away entries 8, 9 and
    # the two-segment ones are not compared
    default = SignatureIndex(sigs)
    assert set(default.candidates(q).tolist()) <= {4, 5, 6, 7}
    solve_all = SignatureIndex(sigs, IndexParams(prune=False))  # every candidate solved
    _, _, n_emd = solve_all.query(q, k=2)
    assert n_emd == len(default.candidates(q, 2)) < len(sigs)
    # the lower-bound pruning solves no more than that, and answers the same
    assert default.query(q, k=2)[2] <= n_emd
    assert np.array_equal(default.query(q, k=2)[0], solve_all.query(q, k=2)[0])
    # tolerance 1 admits the neighbouring count
    tol = SignatureIndex(sigs, IndexParams(cluster_tol=1, centroid=False))
    assert sorted(tol.candidates(q).tolist()) == list(range(10))


def test_centroid_threshold_and_fallback():
    sigs = _database()
    q = _sig([0.40, 0.60], [0.8, 0.9])
    idx = SignatureIndex(sigs, IndexParams(cluster=False))
    assert 8 not in idx.candidates(q).tolist() and 9 not in idx.candidates(q).tolist()
    # fewer candidates than k: the whole database
    assert idx.candidates(q, k=9).tolist() == list(range(10))
    assert SignatureIndex(sigs, IndexParams(speedups=False)).candidates(q).tolist() == list(
        range(10)
    )


def test_depth_term_adds_its_known_cost():
    """Two signatures equal but for one segment 40 mm nearer: C grows by w_k |dz| / z_scale / w."""
    s = _sig([0.2, 0.5, 0.8], [0.8, 0.8, 0.8], w=[1.0, 2.0, 1.0])
    t = s.copy()
    t[1, Z] = 40.0
    p0 = EmdParams(alpha_z=0.0)
    p1 = EmdParams(alpha_z=1.0, z_scale=20.0)
    a, b = sig_terms(s, t, p0), sig_terms(s, t, p1)
    # the transport does not see depth: same flow, same EMDx; identical shapes are at D = 0
    assert np.array_equal(a["flow"], b["flow"]) and a["emdx"] == pytest.approx(b["emdx"])
    assert a["d"] == pytest.approx(0.0, abs=1e-12)
    assert b["c"] - a["c"] == pytest.approx(2.0 * 40.0 / 20.0 / 4.0)
    assert b["d"] - a["d"] == pytest.approx(p1.alpha * (b["c"] - a["c"]))
    # equal depths: the term is zero whatever its weight
    assert sig_terms(s, s, p1)["d"] == pytest.approx(0.0, abs=1e-12)


def test_sig_depth_method_uses_the_depth_term():
    plain, depth = make_method("sig"), make_method("sig-depth")
    assert plain.emd.alpha_z == 0.0 and not plain.sig_params.depth_features
    assert depth.emd.alpha_z > 0.0 and depth.sig_params.depth_features
    assert depth.index_params.speedups and depth.index_params.cluster
    # the task switch keeps the depth weight
    depth.set_task("regress")
    assert depth.emd.alpha_z > 0.0 and depth.emd.alpha_abd == 0.0


def test_sig_methods_use_generous_index_thresholds():
    # neighbouring clusters and the centroid threshold at Δ (the paper: generous thresholds)
    for name in ("sig", "sig-depth"):
        rec = make_method(name)
        assert rec.index_params.cluster_tol == 1
        assert rec.index_params.centroid_max == rec.emd.delta
    # the depth term is in palm radii, so it takes no mm scale
    assert make_method("sig-depth").emd.z_scale == 1.0
    assert make_method("sig-depth").sig_params.z_units == "radii"
