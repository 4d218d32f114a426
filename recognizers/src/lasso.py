"""The LARS-lasso homotopy on a Gram matrix, compiled (one test vector at a time).

The same path as scikit-learn's ``lars_path_gram(Xy, Gram, n_samples, alpha_min,
method="lasso", max_iter)`` (Efron et al. 2004, with the lasso modification: a
coefficient that would change sign leaves the active set), step for step: the next atom
is the inactive one of largest absolute correlation; the step along the equiangular
direction is the shortest of (a) the step at which an inactive atom's correlation
catches up, (b) the step at which an active coefficient reaches 0 (it is dropped), (c)
the step to zero correlation; the path stops when ``alpha = C / n_samples`` reaches
``alpha_min`` (the coefficients are interpolated to it exactly), or after ``max_iter``
steps.  scikit-learn runs every step in Python; for SRC's dictionaries of a few
hundred atoms and 60 rows that interpreter time is most of the cost, so the path is
compiled here (``tests/test_src_core.py`` compares the two).
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["lasso_path_end"]

_TINY32 = float(np.finfo(np.float32).tiny)
_EQ_TOL = float(np.finfo(np.float32).eps)
_EPS = float(np.finfo(np.float64).eps)


@nb.njit(cache=True)
def _min_pos(x):
    best = np.inf
    for v in x:
        if v > 0.0 and v < best:
            best = v
    return best


@nb.njit(cache=True)
def _cholesky(G, act, k, L):
    """Cholesky factor (lower) of G[act[:k]][:, act[:k]] into L[:k, :k]; False if degenerate."""
    for i in range(k):
        for j in range(i + 1):
            s = G[act[i], act[j]]
            for t in range(j):
                s -= L[i, t] * L[j, t]
            if i == j:
                L[i, i] = max(np.sqrt(abs(s)), _EPS)
            else:
                L[i, j] = s / L[j, j]


@nb.njit(cache=True)
def _chol_solve(L, k, b, out):
    for i in range(k):  # L y = b
        s = b[i]
        for t in range(i):
            s -= L[i, t] * out[t]
        out[i] = s / L[i, i]
    for i in range(k - 1, -1, -1):  # L^T x = y
        s = out[i]
        for t in range(i + 1, k):
            s -= L[t, i] * out[t]
        out[i] = s / L[i, i]


@nb.njit(cache=True)
def _lars_lasso(Xy, G, n_samples, alpha_min, max_iter):
    n = Xy.shape[0]
    max_features = min(max_iter, n)
    cov = Xy.copy()  # correlations of the inactive atoms (active entries unused)
    active = np.zeros(n, np.bool_)
    act = np.empty(n, np.int64)  # active atoms in the order they joined
    sign = np.zeros(n, np.float64)
    L = np.zeros((max_features + 1, max_features + 1))
    coef = np.zeros(n)
    prev_coef = np.zeros(n)
    prev_alpha = 0.0
    w = np.zeros(n)
    s = np.zeros(n)
    corr_dir = np.zeros(n)  # correlation of each inactive atom with the equiangular direction
    n_act = 0
    n_iter = 0
    drop = False
    while True:
        C = 0.0
        c_idx = -1
        for j in range(n):
            if not active[j] and abs(cov[j]) > C:
                C = abs(cov[j])
                c_idx = j
        if c_idx < 0:
            for j in range(n):  # all correlations 0: the first inactive atom
                if not active[j]:
                    c_idx = j
                    break
        alpha = C / n_samples
        if alpha <= alpha_min + _EQ_TOL:
            if abs(alpha - alpha_min) > _EQ_TOL and n_iter > 0:
                ss = (prev_alpha - alpha_min) / (prev_alpha - alpha)
                for j in range(n):
                    coef[j] = prev_coef[j] + ss * (coef[j] - prev_coef[j])
            break
        if n_iter >= max_iter or n_act >= n:
            break
        if not drop:
            # add c_idx: one more row of the Cholesky factor of the active Gram block
            j = c_idx
            for i in range(n_act):
                v = G[act[i], j]
                for t in range(i):
                    v -= L[n_act, t] * L[i, t]
                L[n_act, i] = v / L[i, i]
            v = 0.0
            for t in range(n_act):
                v += L[n_act, t] * L[n_act, t]
            diag = max(np.sqrt(abs(G[j, j] - v)), _EPS)
            if diag < 1e-7:  # degenerate: this atom is not taken now
                cov[j] = 0.0
                continue
            L[n_act, n_act] = diag
            act[n_act] = j
            active[j] = True
            sign[n_act] = 1.0 if cov[j] > 0 else (-1.0 if cov[j] < 0 else 0.0)
            n_act += 1
        if n_iter > 0 and prev_alpha < alpha:
            break  # alpha no longer decreasing (residual at the noise level)
        for i in range(n_act):
            s[i] = sign[i]
        _chol_solve(L, n_act, s, w)
        tot = 0.0
        for i in range(n_act):
            tot += w[i] * sign[i]
        if n_act == 1 and w[0] == 0.0:
            w[0] = 1.0
            AA = 1.0
        else:
            AA = 1.0 / np.sqrt(max(tot, _EPS))
            for i in range(n_act):
                w[i] *= AA
        # step lengths at which an inactive correlation catches up
        g = C / AA
        corr_dir[:] = 0.0
        for i in range(n_act):
            gi = G[act[i]]
            wi = w[i]
            for j in range(n):
                corr_dir[j] += gi[j] * wi
        for j in range(n):
            if active[j]:
                continue
            a = np.round(corr_dir[j], 15)
            corr_dir[j] = a
            v1 = (C - cov[j]) / (AA - a + _TINY32)
            v2 = (C + cov[j]) / (AA + a + _TINY32)
            if v1 > 0.0 and v1 < g:
                g = v1
            if v2 > 0.0 and v2 < g:
                g = v2
        # ... or at which an active coefficient reaches 0 (the lasso drop)
        drop = False
        z_pos = np.inf
        for i in range(n_act):
            z = -coef[act[i]] / (w[i] + _TINY32)
            if z > 0.0 and z < z_pos:
                z_pos = z
        if z_pos < g:
            g = z_pos
            drop = True
        n_iter += 1
        for j in range(n):
            prev_coef[j] = coef[j]
        prev_alpha = alpha
        for j in range(n):
            coef[j] = 0.0
        for i in range(n_act):
            coef[act[i]] = prev_coef[act[i]] + g * w[i]
        for j in range(n):
            if not active[j]:
                cov[j] -= g * corr_dir[j]
        if drop:
            k = 0
            for i in range(n_act):
                z = -prev_coef[act[i]] / (w[i] + _TINY32)
                if z == z_pos:
                    j = act[i]
                    active[j] = False
                    v = Xy[j]
                    for t in range(n):
                        v -= G[j, t] * coef[t]
                    cov[j] = v
                else:
                    act[k] = act[i]
                    sign[k] = sign[i]
                    k += 1
            n_act = k
            _cholesky(G, act, n_act, L)
    return coef


def lasso_path_end(
    Xy: np.ndarray, gram: np.ndarray, n_samples: int, alpha_min: float, max_iter: int
) -> np.ndarray:
    """Coefficients (n,) at the end of the LARS-lasso path (``alpha_min`` or ``max_iter``
    steps): ``lars_path_gram(..., method="lasso")[2][:, -1]``."""
    Xy = np.ascontiguousarray(Xy, dtype=np.float64)
    G = np.ascontiguousarray(gram, dtype=np.float64)
    return _lars_lasso(Xy, G, float(n_samples), float(alpha_min), int(max_iter))
