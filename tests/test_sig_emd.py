"""The SIG EMD variant against a brute-force LP (scipy linprog), and its basic properties."""

from __future__ import annotations

import numpy as np
import pytest
from _sig_synth import random_signature
from scipy.optimize import linprog

from recognizers.sig.emd import EmdParams, angular_distance, batch_distances, sig_terms, transport


def _lp(cost, a, b):
    M, N = cost.shape
    A = np.zeros((M + N, M * N))
    for i in range(M):
        A[i, i * N : (i + 1) * N] = 1
    for j in range(N):
        A[M + j, j::N] = 1
    res = linprog(cost.ravel(), A_eq=A, b_eq=np.r_[a, b], bounds=(0, None), method="highs")
    assert res.status == 0
    return res.fun, res.x.reshape(M, N)


@pytest.mark.parametrize("lo, hi", [(0.2, 0.8), (0.4, 0.5)])  # spread / crowded segments
def test_emd_variant_equals_linprog(lo, hi):
    rng = np.random.default_rng(7)
    p = EmdParams()
    n_checked = 0
    for _ in range(150):
        S = random_signature(rng, int(rng.integers(1, 6)), lo, hi)
        T = random_signature(rng, int(rng.integers(1, 6)), lo, hi)
        m, n = len(S), len(T)
        ws, wt = S[:, 5].sum(), T[:, 5].sum()
        # the balanced problem of eqs. 5-6 built independently: extras at index 0, all arcs open
        d = np.full((m + 1, n + 1), p.delta)
        d[1:, 1:] = angular_distance(S, T)
        a, b = np.r_[wt, S[:, 5]], np.r_[ws, T[:, 5]]
        work, f_lp = _lp(d, a, b)
        r = sig_terms(S, T, p)
        assert abs(r["work"] - work) < 1e-9
        assert abs(r["emdx"] - work / min(ws, wt)) < 1e-9
        f = r["flow"]
        assert np.all(f >= 0)
        assert np.allclose(f.sum(1), a, atol=1e-12) and np.allclose(f.sum(0), b, atol=1e-12)
        # eqs. 8-12 evaluated on the LP's plan agree whenever the optimal plan is the same
        if np.allclose(f, f_lp, atol=1e-9):
            k = np.zeros_like(d)
            k[1:, 1:] = np.abs(S[:, 4][:, None] - T[:, 4][None, :])
            k[1:, 0] = (f_lp[1:, 0] / S[:, 5]) ** 2
            k[0, 1:] = (f_lp[0, 1:] / T[:, 5]) ** 2
            k[0, 0] = -p.delta
            c = (k * f_lp).sum() / min(ws, wt)
            assert abs(r["c"] - c) < 1e-9
            assert abs(r["d"] - (0.5 * work / min(ws, wt) + 0.5 * c)) < 1e-9
            n_checked += 1
    assert n_checked > 30


def test_generic_transport_equals_linprog():
    rng = np.random.default_rng(3)
    for _ in range(40):
        M, N = rng.integers(1, 8, 2)
        a = rng.uniform(0.1, 1, M)
        b = rng.uniform(0.1, 1, N)
        b *= a.sum() / b.sum()
        cost = rng.uniform(0, 1, (M, N))
        f = transport(a, b, cost)
        assert abs((f * cost).sum() - _lp(cost, a, b)[0]) < 1e-9


def test_self_distance_zero_and_symmetry():
    rng = np.random.default_rng(11)
    for _ in range(30):
        S, T = (
            random_signature(rng, int(rng.integers(1, 7))),
            random_signature(rng, int(rng.integers(1, 7))),
        )
        for p in (EmdParams(), EmdParams(alpha_abd=0.0), EmdParams(alpha_z=1.0)):
            assert abs(sig_terms(S, S, p)["d"]) < 1e-12
            assert abs(sig_terms(S, T, p)["d"] - sig_terms(T, S, p)["d"]) < 1e-9


def test_far_apart_segments_go_through_the_extras():
    S = np.array([[0.30, 0.35, 0.32, 2.0, 1.0, 0.1, 0.0]])
    T = np.array([[0.60, 0.65, 0.62, 2.0, 1.0, 0.1, 0.0]])
    r = sig_terms(S, T)
    # nothing matched: S1 -> T0, S0 -> T1; work = 0.06 * 0.2; k = 1 on both; f00 = 0
    assert np.isclose(r["flow"][1, 1], 0) and np.isclose(r["flow"][0, 0], 0)
    assert np.isclose(r["emdx"], 0.06 * 0.2 / 0.1)
    assert np.isclose(r["c"], 2.0)
    assert np.isclose(r["d"], 0.5 * 0.12 + 0.5 * 2.0)


def test_empty_signatures():
    e = np.zeros((0, 7))
    S = np.array([[0.30, 0.35, 0.32, 2.0, 1.0, 0.1, 0.0]])
    assert sig_terms(e, e)["d"] == 0.0
    r = sig_terms(e, S)
    assert np.isclose(r["emdx"], 0.06) and np.isclose(r["c"], 1.0)


def test_abduction_term_separates_persistence():
    S = np.array([[0.40, 0.48, 0.44, 2.5, 1.4, 0.12, 0.0]])
    T = S.copy()
    T[0, 4] = 0.4  # same support, lower persistence (fingers touching)
    assert sig_terms(S, T, EmdParams(alpha_abd=1.0))["d"] > 0.4
    assert abs(sig_terms(S, T, EmdParams(alpha_abd=0.0))["d"]) < 1e-12


def test_batch_equals_pairwise():
    rng = np.random.default_rng(5)
    sigs = [random_signature(rng, int(rng.integers(0, 6))) for _ in range(25)]
    off = np.concatenate([[0], np.cumsum([len(s) for s in sigs])]).astype(np.int64)
    data = np.concatenate(sigs)
    q = random_signature(rng, 3)
    got = batch_distances(q, data, off, np.arange(25))
    want = [sig_terms(q, s)["d"] for s in sigs]
    assert np.allclose(got, want, atol=1e-12)


def test_rejects_bad_shape():
    with pytest.raises(ValueError, match="signature"):
        sig_terms(np.zeros((2, 3)), np.zeros((1, 7)))
