"""Low-dispersion sampling of a pose set Omega -> Lambda, as in the SIG paper, section 4.

Lambda starts with the farthest-apart pair of Omega, then repeatedly adds the
sample of Omega farthest from its nearest neighbour in Lambda; it stops at
``max_samples`` samples, or when that farthest distance falls below ``epsilon``,
or when Omega is exhausted.  The distance is the paper's eq. (1): the mean over
the parameters of interest of their Euclidean distance, i.e. the mean absolute
angle difference in degrees over the 21 joint angles (``metric="angles"``) or
the mean 3-D distance in mm over the 20 joint positions (``metric="positions"``).
Both are metrics (sums of norms), which the two accelerations below rely on.

Exact farthest pair (``farthest="exact"``, default)
    For any centre c, d(i, j) <= r_i + r_j with r = d(., c).  A lower bound L
    comes from a few farthest-point hops (a "double normal"); points are sorted
    by r and only pairs with r_i + r_j >= L are compared, L rising as better
    pairs appear.  The result is the exact maximum (ties: the lexicographically
    smallest index pair).  The centre is the one of (midpoint of the hop pair,
    coordinate median, bounding-box centre) that leaves the fewest candidate
    pairs.  On pose data this compares a few million pairs instead of N^2/2; a
    point set with no spread in r (all points on a thin shell around every
    centre) would fall back towards N^2/2 comparisons.  ``farthest="approx"``
    keeps the hop pair only, which is at least half the diameter (a
    2-approximation: the second hop is the farthest point from a data point).

Farthest-point iterations
    Each point keeps its distance to its nearest sample in Lambda.  Rows are
    grouped in blocks of 64 consecutive rows (a recording's neighbouring frames
    are close) with a centre and a radius; when s joins, a block whose rows
    are all nearer to Lambda than d(centre, s) - radius cannot change
    (triangle inequality) and is skipped without touching its rows.  The
    other blocks, a row i whose nearest member c has d(c, s) >= 2 d(i, c) cannot
    come closer either and is left out (a test each block drops while it does
    not pay, retrying it after ever longer waits).  If many rows remain, one vectorised pass over the block computes
    a lower bound of each row's distance from a 16-bit copy of the features
    (transposed, rows innermost): |x - y| >= |qx - qy| / scale - 1 / scale per
    coordinate.  Only rows whose bound is below their current distance get the
    exact float64 distance; the bound is compared in integers with a per-row limit
    kept in step with the row's distance, and a block where no row comes closer
    keeps its farthest row without a scan.  When nothing prunes (uniform random poses) the
    iterations are limited by memory bandwidth, and the 16-bit pass reads a
    quarter of the float64 bytes.  Few rows are measured row by row, abandoning
    a sum that exceeds the row's distance half-way.  The loop is exact (bounds
    get slack against floating rounding; the result equals a brute-force
    farthest-point pass), deterministic (fixed blocks and chunks, ties to the
    smallest index) and parallel (numba ``prange``) for large inputs.  Each
    iteration ends with the threads waiting for each other; on a shared machine
    set ``OMP_WAIT_POLICY=PASSIVE`` so that a waiting thread does not spin on the
    core the thread it waits for needs (halved wall and CPU time at load 19).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from dbtools.handmodel import N_ANGLES, N_POINTS, N_POSE, N_WRIST

_BLOCK = 64  # rows per block of the block-level pruning


@nb.njit(cache=True, inline="always", fastmath={"nsz", "arcp", "contract", "reassoc"})
def _dist(X, i, Y, j, g):
    """Eq. (1): mean over groups of g consecutive coordinates of their Euclidean norm."""
    d = X.shape[1]
    s = 0.0
    if g == 1:
        for k in range(d):
            s += abs(X[i, k] - Y[j, k])
    else:
        for k0 in range(0, d, g):
            q = 0.0
            for k in range(k0, k0 + g):
                t = X[i, k] - Y[j, k]
                q += t * t
            s += np.sqrt(q)
    return s / (d // g)


@nb.njit(cache=True, parallel=True)
def _dist_to_point(X, c, g):
    """(N,) distances from every row of X to the point c (1, D)."""
    n = X.shape[0]
    out = np.empty(n)
    for i in nb.prange(n):
        out[i] = _dist(X, i, c, 0, g)
    return out


@nb.njit(cache=True)
def _argmax_first(a):
    best = 0
    for i in range(1, a.shape[0]):
        if a[i] > a[best]:
            best = i
    return best


@nb.njit(cache=True)
def _better(d, i, j, bd, bi, bj):
    """Is pair (i<j, d) better than (bi<bj, bd): larger d, ties to the smaller pair."""
    if d > bd:
        return True
    if d == bd and (i < bi or (i == bi and j < bj)):
        return True
    return False


@nb.njit(cache=True, parallel=True)
def _pair_block(X, g, order, R, start, stop, L):
    """For sorted positions p in [start, stop): best partner among positions < p with R sum >= L."""
    m = stop - start
    bd = np.full(m, -1.0)
    bi = np.full(m, -1, np.int64)
    bj = np.full(m, -1, np.int64)
    cmp = np.zeros(m, np.int64)
    thr = L * (1.0 - 1e-9) - 1e-12
    for t in nb.prange(m):
        p = start + t
        a = order[p]
        for q in range(p):
            if R[q] + R[p] < thr:
                break
            b = order[q]
            d = _dist(X, a, X, b, g)
            cmp[t] += 1
            lo, hi = (a, b) if a < b else (b, a)
            if bi[t] < 0 or _better(d, lo, hi, bd[t], bi[t], bj[t]):
                bd[t] = d
                bi[t] = lo
                bj[t] = hi
    return bd, bi, bj, cmp


def _count_candidate_pairs(R_sorted_desc: np.ndarray, L: float) -> int:
    """Number of pairs p > q (sorted descending) with R[p] + R[q] >= L."""
    thr = L * (1.0 - 1e-9) - 1e-12
    # for each p, count q < p with R[q] >= thr - R[p]; R descending so those are a prefix
    k = np.searchsorted(-R_sorted_desc, -(thr - R_sorted_desc), side="right")
    return int(np.minimum(k, np.arange(len(R_sorted_desc))).sum())


def _hop_pair(X: np.ndarray, g: int, hops: int = 8) -> tuple[int, int, float]:
    """Farthest-point hops from the point farthest from the mean: a pair >= diameter / 2."""
    c = X.mean(axis=0, keepdims=True)
    a = _argmax_first(_dist_to_point(X, c, g))
    da = _dist_to_point(X, X[a : a + 1], g)
    b = _argmax_first(da)
    best = (min(a, b), max(a, b), float(da[b]))
    for _ in range(hops):
        db = _dist_to_point(X, X[b : b + 1], g)
        c2 = _argmax_first(db)
        if db[c2] <= best[2]:
            break
        a, b = b, c2
        best = (min(a, b), max(a, b), float(db[c2]))
    return best


def farthest_pair(
    X: np.ndarray, group: int = 1, exact: bool = True
) -> tuple[int, int, float, dict]:
    """The farthest-apart pair of rows of X under eq. (1) with coordinate groups of ``group``.

    Returns
    -------
    i, j : int
        Row indices, i < j (ties: the lexicographically smallest pair).
    d : float
        Their distance.
    stats : dict
        ``candidate_pairs`` compared, ``centre`` used, ``exact``.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    n = len(X)
    if n < 2:
        raise ValueError("need at least 2 points for a farthest pair")
    i, j, L = _hop_pair(X, group)
    stats = {"exact": exact, "hop_distance": L, "candidate_pairs": 0, "centre": None}
    if not exact:
        return i, j, L, stats
    centres = {
        "hop-midpoint": 0.5 * (X[i] + X[j]),
        "median": np.median(X, axis=0),
        "box-centre": 0.5 * (X.min(axis=0) + X.max(axis=0)),
    }
    best = None
    for name, c in centres.items():
        r = _dist_to_point(X, c[None, :], group)
        order = np.argsort(-r, kind="stable")
        R = r[order]
        cnt = _count_candidate_pairs(R, L)
        if best is None or cnt < best[0]:
            best = (cnt, name, order, R)
    assert best is not None
    _, name, order, R = best
    stats["centre"] = name
    bi, bj, bd = i, j, L
    total = 0
    start = 1
    block = 512
    while start < n:
        thr = bd * (1.0 - 1e-9) - 1e-12
        if R[start] + R[0] < thr:
            break
        stop = min(n, start + block)
        d, pi, pj, cmp = _pair_block(X, group, order, R, start, stop, bd)
        total += int(cmp.sum())
        for t in range(len(d)):
            if pi[t] >= 0 and _better(d[t], pi[t], pj[t], bd, bi, bj):
                bd, bi, bj = float(d[t]), int(pi[t]), int(pj[t])
        start = stop
        block = min(block * 2, 8192)
    stats["candidate_pairs"] = total
    return bi, bj, bd, stats


_FAST = {"nsz", "arcp", "contract", "reassoc"}


@nb.njit(cache=True, inline="always", fastmath=_FAST)
def _dist_below(X, i, s, g, lim):
    """Sum of group norms between rows i and s of X (N, D), abandoned after half if it reaches ``lim``.

    Returns the full sum when it is below ``lim``, else a value >= ``lim``.
    """
    d = X.shape[1]
    half = (d // g // 2) * g
    t = 0.0
    if g == 1:
        for k in range(half):
            t += abs(X[i, k] - X[s, k])
        if t >= lim:
            return t
        for k in range(half, d):
            t += abs(X[i, k] - X[s, k])
        return t
    for a in range(0, half, g):
        q = 0.0
        for k in range(a, a + g):
            u = X[i, k] - X[s, k]
            q += u * u
        t += np.sqrt(q)
    if t >= lim:
        return t
    for a in range(half, d, g):
        q = 0.0
        for k in range(a, a + g):
            u = X[i, k] - X[s, k]
            q += u * u
        t += np.sqrt(q)
    return t


@nb.njit(cache=True, inline="always", fastmath=_FAST)
def _vec_dist(u, C, b, g):
    """Eq. (1) between the vector u (D,) and row b of C."""
    d = u.shape[0]
    t = 0.0
    if g == 1:
        for k in range(d):
            t += abs(u[k] - C[b, k])
    else:
        for a in range(0, d, g):
            q = 0.0
            for k in range(a, a + g):
                w = u[k] - C[b, k]
                q += w * w
            t += np.sqrt(q)
    return t / (d // g)


@nb.njit(cache=True, inline="always", fastmath=_FAST)
def _block_lower_bounds(QT, lo, m, qrow, acc):
    """acc[:m] = sum over coordinates of |QT[k, lo + t] - qrow[k]| (int32) for the rows of a block.

    QT (D, N) int16 holds the features quantised to steps of 1/scale; the loops run over the
    rows innermost and on 16-bit data, so they vectorise and read a quarter of the float64
    bytes (the iterations are limited by memory bandwidth when no pruning helps).
    """
    dim = QT.shape[0]
    for t in range(m):
        acc[t] = 0
    for k in range(dim):
        qk = np.int32(qrow[k])
        # a row view indexed from 0: with QT[k, lo + t] the index could be negative to the
        # compiler, whose wrap-around check keeps the loop scalar (about 6x slower)
        row = QT[k, lo : lo + m]
        for t in range(m):
            acc[t] += abs(np.int32(row[t]) - qk)


_MEMBER_GAP_MAX = 256  # rounds: the longest a block waits before retrying the member test
_QLIM_NEVER = -1  # quantised sums are >= 0: a row with this limit is never measured
_QLIM_ALWAYS = 2**31 - 1


@nb.njit(cache=True, inline="always")
def _quantised_limit(near, n_groups, sqrt_g, q_margin, q_scale):
    """The int32 limit of a row's quantised sum below which the row must be measured exactly.

    The float test of the quantised bound is (qsum / q_scale - q_margin) / sqrt(g) < near *
    n_groups; this limit admits every integer qsum that passes it (relative and absolute slack
    for the rounding of either side), so comparing integers measures a superset of those rows,
    and the exact distance decides as before.
    """
    if near <= 0.0:  # members (-1) and duplicates (0) cannot come closer
        return _QLIM_NEVER
    t = (near * n_groups * sqrt_g + q_margin) * q_scale * (1.0 + 1e-9) + 2.0
    if t >= _QLIM_ALWAYS:
        return _QLIM_ALWAYS
    return np.int32(t)


@nb.njit(cache=True, inline="always")
def _block_farthest(nearest, lo, m, b, block_best_dist, block_best_row):
    """Store block b's farthest row (rows lo .. lo + m - 1, the first on ties) and its
    distance to the sample set."""
    row_best = -1
    row_best_dist = -np.inf
    for t in range(m):
        if nearest[lo + t] > row_best_dist:
            row_best_dist = nearest[lo + t]
            row_best = lo + t
    block_best_dist[b] = row_best_dist
    block_best_row[b] = row_best


def _fps_loop_py(X, XT, QT, q_scale, g, first, second, max_k, eps, block):
    """Farthest-point iterations; see the module docstring ("Farthest-point iterations").

    X (N, D) float64 features, XT its transpose, QT (D, N) int16 the features quantised to
    steps of ``1 / q_scale`` (each |quantised - exact| <= 0.5 / q_scale).  Returns (order,
    insert distances, dispersion, stop code, number of exact distances measured).
    """
    dim, n = XT.shape
    n_groups = dim // g  # eq. (1) divides the sum of group norms by this
    # quantised lower bound of a row's sum of group norms: each |difference| is at least
    # the quantised one minus 1 / q_scale, and a group's Euclidean norm is at least its
    # L1 norm / sqrt(g); so sum >= (sum |dq| / q_scale - dim / q_scale) / sqrt(g)
    # (q_margin has slack for the float rounding)
    q_margin = dim * (1.0 + 1e-6) / q_scale + 1e-12
    inv_sqrt_g = 1.0 / np.sqrt(g)
    inv_q_scale = 1.0 / q_scale
    order = np.empty(max_k, np.int64)  # members of Lambda in joining order
    insert_dist = np.empty(max_k)  # distance of each member to Lambda when it joined
    # nearest[i]: distance of row i to its nearest member of Lambda (-1 once i is a member);
    # member[i]: that member's position in ``order``
    nearest = np.full(n, np.inf)
    member = np.zeros(n, np.int32)
    # qlimit[i]: nearest[i] as the int32 limit of its quantised sum (_quantised_limit)
    qlimit = np.full(n, _QLIM_ALWAYS, np.int32)
    sqrt_g = np.sqrt(g)

    # blocks of consecutive rows: centre (mean), radius, and the row of the block farthest
    # from Lambda (block_best_row / block_best_dist: nearest[] maximum, smallest index on ties)
    n_blocks = (n + block - 1) // block
    centre = np.zeros((n_blocks, dim))
    radius = np.zeros(n_blocks)
    block_best_dist = np.full(n_blocks, np.inf)
    block_best_row = np.empty(n_blocks, np.int64)
    use_member_test = np.ones(n_blocks, np.bool_)
    # a block that dropped the member test tries it again after member_wait rounds; each retry
    # that fails doubles the wait (member_gap, 16 .. _MEMBER_GAP_MAX), one that pays resets it
    member_gap = np.full(n_blocks, 16, np.int32)
    member_wait = np.zeros(n_blocks, np.int32)
    for b in nb.prange(n_blocks):
        lo = b * block
        hi = min(n, lo + block)
        for k in range(dim):
            total = 0.0
            for i in range(lo, hi):
                total += XT[k, i]
            centre[b, k] = total / (hi - lo)
        r = 0.0
        row = np.empty(dim)
        for i in range(lo, hi):
            for k in range(dim):
                row[k] = XT[k, i]
            r = max(r, _vec_dist(row, centre, b, g))
        radius[b] = r
        block_best_row[b] = lo

    # blocks are visited in a fixed number of chunks (parallel), each reporting its best row
    n_chunks = min(256, n_blocks)
    blocks_per_chunk = (n_blocks + n_chunks - 1) // n_chunks
    chunk_best_row = np.empty(n_chunks, np.int64)
    chunk_best_dist = np.empty(n_chunks)
    measured = np.zeros(n_chunks, np.int64)
    s_row = np.empty(dim)  # the joining sample's features
    s_qrow = np.empty(dim, np.int16)
    k = 0  # members so far
    s = first  # the sample joining Lambda now
    s_dist = np.inf
    stop = 2  # 0 = max_k reached, 1 = below epsilon, 2 = Omega exhausted
    while True:
        # invariant: nearest[i] is the distance of row i to members order[:k] (or -1 for a
        # member), block_best_* the maximum of nearest[] over each block's rows
        order[k] = s
        insert_dist[k] = s_dist
        for d in range(dim):
            s_row[d] = XT[d, s]
            s_qrow[d] = QT[d, s]
        nearest[s] = -1.0
        qlimit[s] = _QLIM_NEVER
        s_block = s // block
        for c in nb.prange(n_chunks):
            best_row = -1
            best_dist = -np.inf
            n_measured = 0
            qsum = np.empty(block, np.int32)
            todo = np.empty(block, np.int64)
            # d(s, member) for the members the rows of a block are nearest to, computed on
            # demand and cached (direct-mapped by member position)
            memo_member = np.empty(block, np.int64)
            memo_dist = np.empty(block)
            for b in range(c * blocks_per_chunk, min(n_blocks, (c + 1) * blocks_per_chunk)):
                # triangle inequality: no row of block b comes closer to s than
                # d(centre, s) - radius; if that exceeds every nearest[] of the block, skip it
                lower = (_vec_dist(s_row, centre, b, g) - radius[b]) * (1.0 - 1e-12) - 1e-12
                if lower > block_best_dist[b] and b != s_block:
                    if block_best_dist[b] > best_dist:
                        best_dist = block_best_dist[b]
                        best_row = block_best_row[b]
                    continue
                lo = b * block
                m = min(n, lo + block) - lo
                # rows that may come closer: not members, and not ruled out by
                # d(i, s) >= d(member_i, s) - d(i, member_i) >= nearest[i] (i.e. when
                # d(member_i, s) >= 2 nearest[i]); the test is dropped for blocks where it
                # rarely helps and re-tried after 16 rounds, then twice as long after each
                # retry that does not pay (uniform data: it never does)
                if use_member_test[b]:
                    member_test = k > 0
                else:
                    member_wait[b] -= 1
                    member_test = member_wait[b] <= 0
                if not member_test:
                    # every row: quantised lower bounds in one vectorised pass and an integer
                    # comparison with each row's limit (vectorised too); exact distances only
                    # for the rows the bound does not rule out.  If no row changes, the block's
                    # farthest row stays (the joining sample's block always changes)
                    _block_lower_bounds(QT, lo, m, s_qrow, qsum)
                    n_open = 0
                    block_limit = qlimit[lo : lo + m]
                    for t in range(m):
                        n_open += qsum[t] < block_limit[t]
                    changed = b == s_block
                    if n_open > 0:
                        for t in range(m):
                            i = lo + t
                            if qsum[t] >= qlimit[i]:
                                continue
                            limit = nearest[i] * n_groups
                            if (qsum[t] * inv_q_scale - q_margin) * inv_sqrt_g >= limit:
                                continue  # the float test of the same bound
                            n_measured += 1
                            total = _dist_below(X, i, s, g, limit)
                            if total < limit:
                                near = total / n_groups
                                nearest[i] = near
                                member[i] = k
                                qlimit[i] = _quantised_limit(
                                    near, n_groups, sqrt_g, q_margin, q_scale
                                )
                                changed = True
                    if changed:
                        _block_farthest(nearest, lo, m, b, block_best_dist, block_best_row)
                    if block_best_dist[b] > best_dist:
                        best_dist = block_best_dist[b]
                        best_row = block_best_row[b]
                    continue
                n_todo = 0
                n_memo_misses = 0
                for j in range(block):
                    memo_member[j] = -1
                for t in range(m):
                    i = lo + t
                    if i == s:
                        nearest[i] = -1.0
                        continue
                    near = nearest[i]
                    if near < 0.0:
                        continue
                    a = member[i]
                    j = a % block
                    if memo_member[j] != a:
                        memo_member[j] = a
                        memo_dist[j] = _dist(X, order[a], X, s, g)
                        n_memo_misses += 1
                    if memo_dist[j] >= 2.0 * near:
                        continue
                    todo[n_todo] = t
                    n_todo += 1
                # rough cost in vectorised row distances: a scalar distance counts 3
                cost = 3 * n_memo_misses + (m if 4 * n_todo >= m else 2 * n_todo)
                if cost < m:
                    member_gap[b] = 16
                elif not use_member_test[b]:  # a retry that did not pay
                    member_gap[b] = min(2 * member_gap[b], _MEMBER_GAP_MAX)
                if cost >= m:
                    member_wait[b] = member_gap[b]
                use_member_test[b] = cost < m
                if 4 * n_todo >= m:
                    # many rows: quantised lower bounds for the whole block in one vectorised
                    # pass, exact distances only for the rows the bound does not rule out
                    _block_lower_bounds(QT, lo, m, s_qrow, qsum)
                    for u in range(n_todo):
                        i = lo + todo[u]
                        limit = nearest[i] * n_groups
                        if (qsum[todo[u]] * inv_q_scale - q_margin) * inv_sqrt_g >= limit:
                            continue
                        n_measured += 1
                        total = _dist_below(X, i, s, g, limit)
                        if total < limit:
                            nearest[i] = total / n_groups
                            member[i] = k
                            qlimit[i] = _quantised_limit(
                                nearest[i], n_groups, sqrt_g, q_margin, q_scale
                            )
                else:
                    # few rows: exact distances row by row, abandoned half-way when too large
                    n_measured += n_todo
                    for u in range(n_todo):
                        i = lo + todo[u]
                        limit = nearest[i] * n_groups
                        total = _dist_below(X, i, s, g, limit)
                        if total < limit:
                            nearest[i] = total / n_groups
                            member[i] = k
                            qlimit[i] = _quantised_limit(
                                nearest[i], n_groups, sqrt_g, q_margin, q_scale
                            )
                _block_farthest(nearest, lo, m, b, block_best_dist, block_best_row)
                if block_best_dist[b] > best_dist:
                    best_dist = block_best_dist[b]
                    best_row = block_best_row[b]
            chunk_best_row[c] = best_row
            chunk_best_dist[c] = best_dist
            measured[c] += n_measured
        k += 1
        # the next sample: the row farthest from Lambda, smallest index on ties (chunks
        # hold increasing row ranges and report their first maximum)
        next_row = -1
        next_dist = -np.inf
        for c in range(n_chunks):
            if chunk_best_row[c] >= 0 and chunk_best_dist[c] > next_dist:
                next_dist = chunk_best_dist[c]
                next_row = chunk_best_row[c]
        if next_row < 0 or next_dist < 0.0:
            stop = 2
            break
        if k >= max_k:
            stop = 0
            break
        if k == 1:  # the farthest pair's second row joins second, whatever is farthest
            s = second
            s_dist = nearest[second]
            continue
        if next_dist < eps:
            stop = 1
            break
        s = next_row
        s_dist = next_dist
    dispersion = 0.0
    for i in range(n):
        dispersion = max(dispersion, nearest[i])
    return order[:k], insert_dist[:k], dispersion, stop, measured.sum()


def _quantise(XT: np.ndarray) -> tuple[np.ndarray, float]:
    """(D, N) int16 features in steps of 1 / scale around each coordinate's mid-range."""
    lo, hi = XT.min(axis=1, keepdims=True), XT.max(axis=1, keepdims=True)
    half = float(np.max(hi - lo)) / 2 if XT.size else 0.0
    scale = min(32000.0 / half, 1e6) if half > 0 else 1e6
    Q = np.rint((XT - (lo + hi) / 2) * scale)
    return np.ascontiguousarray(np.clip(Q, -32767, 32767).astype(np.int16)), scale


# one body, two compilations: threads pay off only on large inputs
_fps_loop_par = nb.njit(cache=True, parallel=True)(_fps_loop_py)
_fps_loop_serial = nb.njit(cache=True)(_fps_loop_py)
_PARALLEL_MIN_WORK = 400_000  # N * D below which the serial kernel is faster


@dataclass
class SamplingResult:
    """Result of ``low_dispersion_sample``.

    Attributes
    ----------
    order : ndarray (k,) int64
        Indices into Omega in the order they joined Lambda (the first two are the farthest pair).
    insert_distance : ndarray (k,) float
        Distance of each sample to its nearest earlier sample when it joined (inf for the first).
    dispersion : float
        Achieved dispersion max_{w in Omega} min_{l in Lambda} d(w, l) (0 when Lambda = Omega).
    stop_reason : str
        "max_samples", "epsilon" or "exhausted".
    """

    order: np.ndarray
    insert_distance: np.ndarray
    dispersion: float
    stop_reason: str
    n_omega: int
    metric: str
    epsilon: float
    max_samples: int | None
    timings_s: dict = field(default_factory=dict)
    pair_stats: dict = field(default_factory=dict)
    distances_measured: int = 0
    #: CPU seconds of this process (all threads) per stage, the keys of ``timings_s``
    cpu_s: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready summary (for manifests and reports)."""
        return {
            "metric": self.metric,
            "unit": "deg" if self.metric == "angles" else "mm",
            "epsilon": self.epsilon,
            "max_samples": self.max_samples,
            "n_omega": self.n_omega,
            "n_lambda": int(len(self.order)),
            "dispersion": float(self.dispersion),
            "stop_reason": self.stop_reason,
            "farthest_pair_distance": float(self.insert_distance[1])
            if len(self.order) > 1
            else None,
            "timings_s": self.timings_s,
            "farthest_pair": self.pair_stats,
        }


def pose_features(
    poses: np.ndarray, metric: str = "angles", positions: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Features and group size for eq. (1).

    ``metric="angles"``: the 21 joint angles of poses (N, 27) or (N, 21), radians
    -> degrees, group 1.  ``metric="positions"``: positions (N, 20, 3) mm (given,
    or forward kinematics of the poses in the hand frame) -> (N, 60), group 3.
    """
    if metric == "angles":
        a = np.asarray(poses, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] not in (N_ANGLES, N_POSE):
            raise ValueError(f"poses must be (N, 21) or (N, 27), got {a.shape}")
        if a.shape[1] == N_POSE:
            a = a[:, N_WRIST:]
        return np.ascontiguousarray(np.rad2deg(a)), 1
    if metric == "positions":
        if positions is None:
            from dbtools.fk import forward_kinematics

            p = np.asarray(poses, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != N_POSE:
                raise ValueError(f"poses must be (N, 27) for positions, got {p.shape}")
            q = p.copy()
            q[:, :N_WRIST] = 0.0  # hand frame: the 21 angles decide the pose distance
            positions = forward_kinematics(q)
        x = np.asarray(positions, dtype=np.float64).reshape(len(positions), -1)
        if x.shape[1] != N_POINTS * 3:
            raise ValueError(f"positions must be (N, 20, 3), got {np.shape(positions)}")
        return np.ascontiguousarray(x), 3
    raise ValueError(f"metric must be 'angles' or 'positions', got {metric!r}")


def low_dispersion_sample(
    X: np.ndarray,
    *,
    group: int = 1,
    epsilon: float = 0.0,
    max_samples: int | None = None,
    farthest: str = "exact",
    metric: str = "angles",
) -> SamplingResult:
    """Greedy low-dispersion (farthest-point) sampling of the rows of X.

    Parameters
    ----------
    X : ndarray (N, D)
        Features: degrees (group 1) or mm coordinates (group 3), see ``pose_features``.
    group : int
        Coordinates per parameter of eq. (1) (1 for angles, 3 for 3-D points).
    epsilon : float
        Stop when the farthest sample from Lambda is closer than this (units of X).
    max_samples : int, optional
        Stop at this many samples.
    farthest : {"exact", "approx"}
        How to find the initial pair (see the module docstring).
    metric : str
        Only recorded in the result.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] % group:
        raise ValueError(f"X must be (N, D) with D a multiple of {group}, got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X has NaN or infinite values (drop samples without a pose first)")
    if farthest not in ("exact", "approx"):
        raise ValueError(f"farthest must be 'exact' or 'approx', got {farthest!r}")
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be >= 1, got {max_samples}")
    if epsilon < 0 or not np.isfinite(epsilon):
        raise ValueError(f"epsilon must be >= 0, got {epsilon}")
    n = len(X)
    if n == 0:
        return SamplingResult(
            np.zeros(0, np.int64),
            np.zeros(0),
            0.0,
            "exhausted",
            0,
            metric,
            float(epsilon),
            max_samples,
        )
    t0, c0 = time.perf_counter(), time.process_time()
    if n == 1:
        i, j, stats = 0, 0, {}
    else:
        i, j, _, stats = farthest_pair(X, group, exact=(farthest == "exact"))
    t1, c1 = time.perf_counter(), time.process_time()
    # distances do not depend on the order of the parameters; putting the most
    # variable first lets the half-way check of _dist_below stop early
    Xg = X.reshape(n, -1, group)
    perm = np.argsort(-Xg.var(axis=0).sum(axis=1), kind="stable")
    X = np.ascontiguousarray(Xg[:, perm, :].reshape(n, -1))
    # the block kernel works on the transposed features (D, N): its loops run over rows innermost
    XT = np.ascontiguousarray(X.T)
    QT, q_scale = _quantise(XT)
    k = n if max_samples is None else min(n, int(max_samples))
    loop = _fps_loop_par if X.size >= _PARALLEL_MIN_WORK else _fps_loop_serial
    order, ins, disp, stop, meas = loop(X, XT, QT, q_scale, group, i, j, k, float(epsilon), _BLOCK)
    t2, c2 = time.perf_counter(), time.process_time()
    reason = {0: "max_samples", 1: "epsilon", 2: "exhausted"}[int(stop)]
    if reason == "max_samples" and k == n:
        reason = "exhausted"
    return SamplingResult(
        order.copy(),
        ins.copy(),
        float(disp),
        reason,
        n,
        metric,
        float(epsilon),
        max_samples,
        {"farthest_pair": t1 - t0, "iterations": t2 - t1, "total": t2 - t0},
        stats,
        int(meas),
        {"farthest_pair": c1 - c0, "iterations": c2 - c1, "total": c2 - c0},
    )


def sample_poses(
    poses: np.ndarray,
    *,
    metric: str = "angles",
    epsilon: float = 0.0,
    max_samples: int | None = None,
    positions: np.ndarray | None = None,
    farthest: str = "exact",
) -> SamplingResult:
    """``low_dispersion_sample`` on poses (N, 27) with eq. (1) in degrees or mm."""
    X, g = pose_features(poses, metric, positions)
    return low_dispersion_sample(
        X, group=g, epsilon=epsilon, max_samples=max_samples, farthest=farthest, metric=metric
    )


@nb.njit(cache=True, parallel=True)
def _nn(X, g):
    n = X.shape[0]
    out = np.full(n, np.inf)
    for i in nb.prange(n):
        best = np.inf
        for j in range(n):
            if j != i:
                d = _dist(X, i, X, j, g)
                if d < best:
                    best = d
        out[i] = best
    return out


def nearest_neighbour_distances(X: np.ndarray, group: int = 1) -> np.ndarray:
    """(N,) distance of each row to its nearest other row (eq. (1)); O(N^2), exact."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    if len(X) < 2:
        return np.full(len(X), np.inf)
    return _nn(X, group)
