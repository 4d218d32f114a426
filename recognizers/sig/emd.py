"""The SIG signature dissimilarity (SIG paper, section 6, eqs. 5-12) with an exact solver.

With the extra segments S0 (mass w_T) and T0 (mass w_S) the transport problem
is balanced, (m+1) x (n+1); it is solved exactly by successive shortest paths
(Dijkstra with potentials on the dense bipartite graph) in numba. Index 0 is
the extra segment, 1..m / 1..n the real ones (the paper's notation).

Ground distance: d_ij = dφ_ij (FEMD angular distance: 0 when one support
contains the other, else min(|φa ⊖ φa'|, |φb ⊖ φb'|)) for real pairs, Δ for any
pair involving an extra. Real pairs with dφ >= Δ are not offered to the solver:
such a pair can never do better than the route through the extras (strictly
worse above Δ, a tie at Δ), so the optimal work is unchanged.

EMDx = work / min(w_S, w_T);  C = Σ k_ij f_ij / min(w_S, w_T) with
k_ij = α_abd |π_i - π_j| (+ α_z |z_i - z_j| / z_scale, the depth-aware variant),
k_i0 = (f_i0 / w_i)^2, k_0j = (f_0j / w_j)^2, k_00 = -Δ;  D = (1 - α) EMDx + α C.
If one signature is empty the denominator is the other's mass; two empty
signatures are at distance 0.

``nearest`` finds the k nearest entries of a packed database exactly, but
solves the transport problem only for entries whose lower bound (``lower_bounds``,
derived in docs/sig-emd.md) does not already exceed the k-th best distance.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import numba
import numpy as np

from .signature import PERS, PHI_A, PHI_B, W, Z

__all__ = [
    "EmdParams",
    "angular_distance",
    "transport",
    "sig_terms",
    "sig_distance",
    "batch_distances",
    "lower_bounds",
    "nearest",
]


@dataclass(frozen=True)
class EmdParams:
    delta: float = 0.06  #: Δ, turns
    alpha: float = 0.5
    alpha_abd: float = 1.0  #: 1 for classification, 0 for regression
    alpha_z: float = 0.0  #: weight of the per-segment depth term (depth-aware variant)
    z_scale: float = 20.0  #: mm per unit of the depth term

    def to_dict(self) -> dict:
        return asdict(self)


@numba.njit(cache=True)
def _cd(a, b):
    d = (a - b) % 1.0
    return min(d, 1.0 - d)


@numba.njit(cache=True)
def _dphi(sa, sb, ta, tb):
    es = (sb - sa) % 1.0
    et = (tb - ta) % 1.0
    if ((ta - sa) % 1.0) + et <= es + 1e-15:  # T inside S
        return 0.0
    if ((sa - ta) % 1.0) + es <= et + 1e-15:  # S inside T
        return 0.0
    return min(_cd(sa, ta), _cd(sb, tb))


class Workspace(NamedTuple):
    """Scratch arrays of the pair kernels for signatures of up to K - 1 segments (K >= 1).

    One workspace serves every pair of a batch, so the inner loops allocate nothing.
    """

    flow: np.ndarray  #: (K, K) the transport plan f
    supply: np.ndarray  #: (K,) mass each source still has to ship (successive shortest paths)
    demand: np.ndarray  #: (K,) mass each sink still has to receive
    pot_src: np.ndarray  #: (K,) Dijkstra potentials of the sources
    pot_dst: np.ndarray  #: (K,) ... and of the sinks
    dist_src: np.ndarray  #: (K,) tentative path lengths to each source
    dist_dst: np.ndarray  #: (K,) ... and to each sink
    pred_src: np.ndarray  #: (K,) int: sink a source was reached from (-1: a path start)
    pred_dst: np.ndarray  #: (K,) int: source a sink was reached from
    done_src: np.ndarray  #: (K,) bool: source settled in this Dijkstra round
    done_dst: np.ndarray  #: (K,) bool: sink settled
    # components of the open real arcs (union-find) and the knapsack arcs
    parent: np.ndarray  #: (2K,) int union-find parent of rows 0..m-1 and columns m..m+n-1
    root: np.ndarray  #: (2K,) int component root of each row / column
    arc_id: np.ndarray  #: (K*K,) int arcs of a component as i * n + j, sorted by cost
    arc_cost: np.ndarray  #: (K*K,) their costs
    row_left: np.ndarray  #: (K,) real row mass not yet sent over real arcs
    col_left: np.ndarray  #: (K,) real column mass not yet received over real arcs
    # the pair's problem: masses (with the extras at index 0), costs, arcs offered to the solver
    mass_s: np.ndarray  #: (K,)
    mass_t: np.ndarray  #: (K,)
    cost: np.ndarray  #: (K, K)
    allowed: np.ndarray  #: (K, K) bool
    # a component's own extras problem (rows/cols: its segments), solved by _transport_ws
    sub_rows: np.ndarray  #: (K,) int
    sub_cols: np.ndarray  #: (K,) int
    sub_mass_s: np.ndarray  #: (K,)
    sub_mass_t: np.ndarray  #: (K,)
    sub_cost: np.ndarray  #: (K, K)
    sub_allowed: np.ndarray  #: (K, K) bool
    sub_flow: np.ndarray  #: (K, K)


@numba.njit(cache=True)
def _workspace(K):
    return Workspace(
        np.zeros((K, K)),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty(K, np.int64),
        np.empty(K, np.int64),
        np.empty(K, np.bool_),
        np.empty(K, np.bool_),
        np.empty(2 * K, np.int64),
        np.empty(2 * K, np.int64),
        np.empty(K * K, np.int64),
        np.empty(K * K),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty(K),
        np.empty((K, K)),
        np.empty((K, K), np.bool_),
        np.empty(K, np.int64),
        np.empty(K, np.int64),
        np.empty(K),
        np.empty(K),
        np.empty((K, K)),
        np.empty((K, K), np.bool_),
        np.zeros((K, K)),
    )


@numba.njit(cache=True)
def _transport(a, b, c, allowed):
    """Exact balanced transport: min Σ c_ij f_ij, rows sum to a, columns to b (Σa == Σb)."""
    M = a.shape[0]
    N = b.shape[0]
    ws = _workspace(max(M, N))
    return _transport_ws(a, b, c, allowed, M, N, ws, ws.flow)[:M, :N].copy()


@numba.njit(cache=True)
def _transport_ws(a, b, c, allowed, M, N, ws, flow):
    """Successive shortest paths with Dijkstra on reduced costs (dense, O(K^2) per path).

    The problem is the (M, N) corner of the arrays; the plan is written into that corner of
    ``flow`` (K, K), which is returned; the other scratch arrays come from ``ws``.  (The kernels
    index whole workspace arrays instead of slicing views: a view per pair costs reference
    counting that is dearer than the arithmetic.)

    The residual graph has the arcs source i -> sink j (if allowed, cost c_ij) and, where flow
    f_ij > 0, sink j -> source i (cost -c_ij).  Each round finds the shortest path from a
    source with supply left to a sink with demand left and pushes its bottleneck.
    """
    f = flow
    supply, demand = ws.supply, ws.demand
    pot_src, pot_dst = ws.pot_src, ws.pot_dst
    dist_src, dist_dst = ws.dist_src, ws.dist_dst
    pred_src, pred_dst = ws.pred_src, ws.pred_dst
    done_src, done_dst = ws.done_src, ws.done_dst
    for i in range(M):
        for j in range(N):
            f[i, j] = 0.0
    for i in range(M):
        supply[i] = a[i]
        pot_src[i] = 0.0
    for j in range(N):
        demand[j] = b[j]
        pot_dst[j] = 0.0
    total = 0.0
    for i in range(M):
        total += a[i]
    eps = 1e-13 * max(total, 1e-300)  # mass below this counts as zero
    inf = np.inf
    for _round in range(4 * (M + N) * (M + N) + 16):
        # invariant: f is a feasible partial plan of minimum cost for the mass shipped so far,
        # and the reduced costs c_ij + pot_src[i] - pot_dst[j] of residual arcs are >= 0
        left = 0.0
        for i in range(M):
            if supply[i] <= eps:
                supply[i] = 0.0
            left += supply[i]
        if left <= eps:
            break
        for i in range(M):
            dist_src[i] = 0.0 if supply[i] > 0.0 else inf
            pred_src[i] = -1
            done_src[i] = False
        for j in range(N):
            dist_dst[j] = inf
            pred_dst[j] = -1
            done_dst[j] = False
        target = -1  # the sink the shortest path ends at
        target_dist = inf
        while True:
            # invariant: settled nodes carry their final reduced path length
            best = inf
            node = -1
            node_is_src = True
            for i in range(M):
                if not done_src[i] and dist_src[i] < best:
                    best = dist_src[i]
                    node = i
                    node_is_src = True
            for j in range(N):
                if not done_dst[j] and dist_dst[j] < best:
                    best = dist_dst[j]
                    node = j
                    node_is_src = False
            if node < 0:
                break
            if node_is_src:
                done_src[node] = True
                for j in range(N):
                    if allowed[node, j] and not done_dst[j]:
                        nd = best + c[node, j] + pot_src[node] - pot_dst[j]
                        if nd < dist_dst[j]:
                            dist_dst[j] = nd
                            pred_dst[j] = node
            else:
                done_dst[node] = True
                if demand[node] > eps:
                    target = node
                    target_dist = best
                    break
                for i in range(M):
                    if f[i, node] > eps and not done_src[i]:
                        nd = best - c[i, node] - pot_src[i] + pot_dst[node]
                        if nd < dist_src[i]:
                            dist_src[i] = nd
                            pred_src[i] = node
        if target < 0:
            break  # infeasible (cannot happen with the extra segments)
        for i in range(M):
            pot_src[i] += min(dist_src[i], target_dist)
        for j in range(N):
            pot_dst[j] += min(dist_dst[j], target_dist)
        # bottleneck along the path (sink <- source <- sink ... <- source with supply)
        push = demand[target]
        j = target
        while True:
            i = pred_dst[j]
            jp = pred_src[i]
            if jp < 0:
                push = min(push, supply[i])
                break
            push = min(push, f[i, jp])
            j = jp
        j = target
        while True:
            i = pred_dst[j]
            f[i, j] += push
            jp = pred_src[i]
            if jp < 0:
                supply[i] -= push
                break
            f[i, jp] -= push
            if f[i, jp] < eps:
                f[i, jp] = 0.0
            j = jp
        demand[target] -= push
    return f


@numba.njit(cache=True)
def _uf_find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, inline="always")
def _solve_components(a, b, c, allowed, M, N, delta, ws):
    """The optimal plan of the extras problem, one connected component of open real arcs at a time.

    With the extras, the work is Δ(w_S + w_T) - Σ_real (Δ - d_ij) f_ij subject only to the real
    row/column sums staying <= w_i / w_j (the extras take the rest, and f_00 = the real flow).
    So components of the graph of open real arcs are independent; a component with one segment
    on either side is a fractional knapsack (fill the cheapest arcs first, exact); larger ones go
    to the general solver on their own (smaller) extras problem.
    """
    m = M - 1  # real segments of S (rows 1..m)
    n = N - 1  # real segments of T (columns 1..n)
    f = ws.flow
    for i in range(M):
        for j in range(N):
            f[i, j] = 0.0
    # union-find over rows 0..m-1 and columns m..m+n-1 (real segments, 0-based)
    parent = ws.parent
    root = ws.root
    arc_id = ws.arc_id
    arc_cost = ws.arc_cost
    row_left = ws.row_left
    col_left = ws.col_left
    for k in range(m + n):
        parent[k] = k
    for i in range(m):
        row_left[i] = a[i + 1]
        for j in range(n):
            if allowed[i + 1, j + 1]:
                ri = _uf_find(parent, i)
                rj = _uf_find(parent, m + j)
                if ri != rj:
                    parent[rj] = ri
    for j in range(n):
        col_left[j] = b[j + 1]
    for k in range(m + n):
        root[k] = _uf_find(parent, k)
    for k in range(m + n):
        r = root[k]
        if r != k:
            continue  # each component once, at its root
        n_rows = 0
        n_cols = 0
        for i in range(m):
            if root[i] == r:
                n_rows += 1
        for j in range(n):
            if root[m + j] == r:
                n_cols += 1
        if n_rows == 0 or n_cols == 0:
            continue
        if n_rows == 1 or n_cols == 1:
            # a star: fill its arcs by increasing cost (ties by index), insertion-sorted
            n_arcs = 0
            for i in range(m):
                if root[i] != r:
                    continue
                for j in range(n):
                    if root[m + j] == r and allowed[i + 1, j + 1]:
                        x = c[i + 1, j + 1]
                        q = n_arcs
                        # invariant: arc_cost[:n_arcs] is sorted
                        while q > 0 and arc_cost[q - 1] > x:
                            arc_cost[q] = arc_cost[q - 1]
                            arc_id[q] = arc_id[q - 1]
                            q -= 1
                        arc_cost[q] = x
                        arc_id[q] = i * n + j
                        n_arcs += 1
            for q in range(n_arcs):
                i = arc_id[q] // n
                j = arc_id[q] % n
                x = min(row_left[i], col_left[j])
                if x > 0.0:
                    f[i + 1, j + 1] += x
                    row_left[i] -= x
                    col_left[j] -= x
        else:
            rows = ws.sub_rows
            cols = ws.sub_cols
            p = 0
            for i in range(m):
                if root[i] == r:
                    rows[p] = i
                    p += 1
            p = 0
            for j in range(n):
                if root[m + j] == r:
                    cols[p] = j
                    p += 1
            # the component's own extras problem (index 0 = extras, as in the full problem)
            sub_a = ws.sub_mass_s
            sub_b = ws.sub_mass_t
            sub_c = ws.sub_cost
            sub_allowed = ws.sub_allowed
            for u in range(n_rows + 1):
                for v in range(n_cols + 1):
                    sub_c[u, v] = delta
                    sub_allowed[u, v] = True
            row_mass = 0.0
            col_mass = 0.0
            for u in range(n_rows):
                sub_a[u + 1] = a[rows[u] + 1]
                row_mass += sub_a[u + 1]
            for v in range(n_cols):
                sub_b[v + 1] = b[cols[v] + 1]
                col_mass += sub_b[v + 1]
            sub_a[0] = col_mass
            sub_b[0] = row_mass
            for u in range(n_rows):
                for v in range(n_cols):
                    sub_c[u + 1, v + 1] = c[rows[u] + 1, cols[v] + 1]
                    sub_allowed[u + 1, v + 1] = allowed[rows[u] + 1, cols[v] + 1]
            # the scratch of _transport_ws is free here (only flow, rows and cols are in use)
            sub_f = _transport_ws(
                sub_a, sub_b, sub_c, sub_allowed, n_rows + 1, n_cols + 1, ws, ws.sub_flow
            )
            for u in range(n_rows):
                for v in range(n_cols):
                    x = sub_f[u + 1, v + 1]
                    if x > 0.0:
                        f[rows[u] + 1, cols[v] + 1] = x
                        row_left[rows[u]] -= x
                        col_left[cols[v]] -= x
    real = 0.0
    for i in range(m):
        f[i + 1, 0] = max(row_left[i], 0.0)
    for j in range(n):
        f[0, j + 1] = max(col_left[j], 0.0)
    for i in range(m):
        for j in range(n):
            real += f[i + 1, j + 1]
    f[0, 0] = real
    return f


# out[...] of the pair kernels
OUT_EMDX, OUT_C, OUT_D, OUT_WORK = 0, 1, 2, 3


@numba.njit(cache=True)
def _pair(S, T, delta, alpha, alpha_abd, alpha_z, z_scale, out):
    """out[:] = (EMDx, C, D, work); returns the flow matrix (m+1, n+1)."""
    m = S.shape[0]
    n = T.shape[0]
    ws = _workspace(max(m, n) + 1)
    f = _pair_ws(S, 0, m, T, 0, n, delta, alpha, alpha_abd, alpha_z, z_scale, out, ws)
    return f[: m + 1, : n + 1].copy()


@numba.njit(cache=True, inline="always")
def _pair_ws(S, s0, m, T, t0, n, delta, alpha, alpha_abd, alpha_z, z_scale, out, ws):
    """Terms of D_SIG between rows s0..s0+m of S and t0..t0+n of T into ``out``; returns the
    flow (its (m+1, n+1) corner).  Rows are addressed by offset, not sliced (see _transport_ws)."""
    w_s = 0.0
    w_t = 0.0
    for i in range(m):
        w_s += S[s0 + i, W]
    for j in range(n):
        w_t += T[t0 + j, W]
    # the balanced problem: S0 (row 0) holds w_T, T0 (column 0) holds w_S
    a = ws.mass_s
    b = ws.mass_t
    a[0] = w_t
    b[0] = w_s
    for i in range(m):
        a[i + 1] = S[s0 + i, W]
    for j in range(n):
        b[j + 1] = T[t0 + j, W]
    c = ws.cost
    allowed = ws.allowed
    for j in range(n + 1):
        c[0, j] = delta
        allowed[0, j] = True
    for i in range(m):
        c[i + 1, 0] = delta
        allowed[i + 1, 0] = True
        for j in range(n):
            d = _dphi(S[s0 + i, PHI_A], S[s0 + i, PHI_B], T[t0 + j, PHI_A], T[t0 + j, PHI_B])
            c[i + 1, j + 1] = d
            allowed[i + 1, j + 1] = d < delta  # a real arc at >= Δ never beats the extras
    denom = min(w_s, w_t)
    if denom <= 0.0:
        denom = max(w_s, w_t)
    if denom <= 0.0:
        out[OUT_EMDX] = 0.0
        out[OUT_C] = 0.0
        out[OUT_D] = 0.0
        out[OUT_WORK] = 0.0
        f = ws.flow
        for i in range(m + 1):
            for j in range(n + 1):
                f[i, j] = 0.0
        return f
    f = _solve_components(a, b, c, allowed, m + 1, n + 1, delta, ws)
    work = 0.0
    cc = 0.0
    for i in range(m + 1):
        for j in range(n + 1):
            fij = f[i, j]
            if fij == 0.0:
                continue
            work += c[i, j] * fij
            if i == 0 and j == 0:
                k = -delta
            elif j == 0:
                r = fij / a[i]
                k = r * r
            elif i == 0:
                r = fij / b[j]
                k = r * r
            else:
                k = alpha_abd * abs(S[s0 + i - 1, PERS] - T[t0 + j - 1, PERS])
                if alpha_z != 0.0:
                    k += alpha_z * abs(S[s0 + i - 1, Z] - T[t0 + j - 1, Z]) / z_scale
            cc += k * fij
    emdx = work / denom
    cterm = cc / denom
    out[OUT_EMDX] = emdx
    out[OUT_C] = cterm
    out[OUT_D] = (1.0 - alpha) * emdx + alpha * cterm
    out[OUT_WORK] = work
    return f


def angular_distance(S: np.ndarray, T: np.ndarray) -> np.ndarray:
    """dφ (m, n) between the segments of two signatures (k, 7)."""
    out = np.empty((len(S), len(T)))
    for i in range(len(S)):
        for j in range(len(T)):
            out[i, j] = _dphi(S[i, PHI_A], S[i, PHI_B], T[j, PHI_A], T[j, PHI_B])
    return out


def transport(a: np.ndarray, b: np.ndarray, cost: np.ndarray, allowed=None) -> np.ndarray:
    """Exact solution of a balanced transportation problem (flows (M, N))."""
    a = np.ascontiguousarray(a, np.float64)
    b = np.ascontiguousarray(b, np.float64)
    cost = np.ascontiguousarray(cost, np.float64)
    if allowed is None:
        allowed = np.ones(cost.shape, np.bool_)
    if not np.isclose(a.sum(), b.sum(), rtol=1e-12, atol=0):
        raise ValueError(f"unbalanced transport: {a.sum()} != {b.sum()}")
    return _transport(a, b, cost, np.ascontiguousarray(allowed, np.bool_))


def _as_sig(S) -> np.ndarray:
    S = np.ascontiguousarray(S, np.float64)
    if S.ndim != 2 or S.shape[1] != 7:
        raise ValueError(f"a signature is a (k, 7) array, got shape {S.shape}")
    return S


def sig_terms(S, T, p: EmdParams = EmdParams()) -> dict:
    """All terms of D_SIG(S, T): ``emdx``, ``c``, ``d``, ``work`` and the ``flow`` (m+1, n+1)."""
    out = np.zeros(4)
    f = _pair(_as_sig(S), _as_sig(T), p.delta, p.alpha, p.alpha_abd, p.alpha_z, p.z_scale, out)
    return {
        "emdx": out[OUT_EMDX],
        "c": out[OUT_C],
        "d": out[OUT_D],
        "work": out[OUT_WORK],
        "flow": f,
    }


def sig_distance(S, T, p: EmdParams = EmdParams()) -> float:
    """D_SIG(S, T) = (1 - α) EMDx + α C (eq. 10)."""
    return float(sig_terms(S, T, p)["d"])


@numba.njit(cache=True)
def _batch(q, data, offsets, cand, delta, alpha, alpha_abd, alpha_z, z_scale):
    out = np.empty(cand.shape[0])
    terms = np.zeros(4)
    m = q.shape[0]
    K = m + 1
    for k in range(cand.shape[0]):
        e = cand[k]
        K = max(K, offsets[e + 1] - offsets[e] + 1)
    ws = _workspace(K)
    for k in range(cand.shape[0]):
        e = cand[k]
        t0 = offsets[e]
        n = offsets[e + 1] - t0
        _pair_ws(q, 0, m, data, t0, n, delta, alpha, alpha_abd, alpha_z, z_scale, terms, ws)
        out[k] = terms[OUT_D]
    return out


def _cost_args(p: EmdParams) -> tuple[float, float, float, float, float]:
    """The cost parameters in the order the packed-database kernels take them."""
    return p.delta, p.alpha, p.alpha_abd, p.alpha_z, p.z_scale


def batch_distances(
    q: np.ndarray,
    data: np.ndarray,
    offsets: np.ndarray,
    cand: np.ndarray,
    p: EmdParams = EmdParams(),
) -> np.ndarray:
    """D_SIG between a query signature and database entries ``cand`` of a packed database.

    Parameters
    ----------
    q : (m, 7) query signature
    data : (total, 7) all database signatures stacked; entry e is ``data[offsets[e]:offsets[e+1]]``
    offsets : (N + 1,) int64
    cand : (K,) int64 entry indices

    Returns
    -------
    (K,) float64 dissimilarities.
    """
    return _batch(
        _as_sig(q),
        data,
        offsets,
        np.ascontiguousarray(cand, np.int64),
        *_cost_args(p),
    )


# a computed bound is lowered by this much (relative) before it may skip an entry, far more than
# the rounding of either side (the bound and the solver each sum a few dozen terms)
_LB_SLACK = 1e-9


@numba.njit(cache=True, inline="always")
def _lower_bound(S, m, w_s, T, t0, n, delta, alpha, alpha_abd, alpha_z, z_scale, col_best, col_hit):
    """A lower bound of D_SIG(S, T[t0:t0+n]) that needs only the cost matrix, not the plan.

    D·min(w_S, w_T) = (1-α)Δ(w_S+w_T) - Σ_real g_ij f_ij + α U with g_ij = Δ - (1-α)d_ij - α k_ij
    and U = Σ_i f_i0³/w_i² + Σ_j f_0j³/w_j² (docs/sig-emd.md).  Any plan has
    Σ g f <= min(Σ_i w_i max_j g_ij⁺, Σ_j w_j max_i g_ij⁺) over the open arcs (d < Δ), and U is at
    least the mass of the segments with no open arc plus, by Hölder, (R - x)³/R² on each side
    (R: mass of the segments with an open arc, x <= min(R_S, R_T) the real flow).  -inf where
    the bound does not apply (an empty side, α outside [0, 1]).
    """
    w_t = 0.0
    for j in range(n):
        w_t += T[t0 + j, W]
        col_best[j] = 0.0
        col_hit[j] = False
    if m == 0 or n == 0 or w_s <= 0.0 or w_t <= 0.0 or alpha < 0.0 or alpha > 1.0:
        return -np.inf
    gain_rows = 0.0
    reach_s = 0.0  # mass of the rows with an open arc
    lone_s = 0.0  # ... and of those without (all of it goes to the extra column)
    for i in range(m):
        best = 0.0
        hit = False
        for j in range(n):
            d = _dphi(S[i, PHI_A], S[i, PHI_B], T[t0 + j, PHI_A], T[t0 + j, PHI_B])
            if d < delta:
                hit = True
                col_hit[j] = True
                k = alpha_abd * abs(S[i, PERS] - T[t0 + j, PERS])
                if alpha_z != 0.0:
                    k += alpha_z * abs(S[i, Z] - T[t0 + j, Z]) / z_scale
                g = delta - (1.0 - alpha) * d - alpha * k
                if g > best:
                    best = g
                if g > col_best[j]:
                    col_best[j] = g
        gain_rows += best * S[i, W]
        if hit:
            reach_s += S[i, W]
        else:
            lone_s += S[i, W]
    gain_cols = 0.0
    reach_t = 0.0
    lone_t = 0.0
    for j in range(n):
        gain_cols += col_best[j] * T[t0 + j, W]
        if col_hit[j]:
            reach_t += T[t0 + j, W]
        else:
            lone_t += T[t0 + j, W]
    x = min(reach_s, reach_t)
    unmatched = lone_s + lone_t
    if reach_s > 0.0:
        unmatched += (reach_s - x) ** 3 / (reach_s * reach_s)
    if reach_t > 0.0:
        unmatched += (reach_t - x) ** 3 / (reach_t * reach_t)
    gain = min(gain_rows, gain_cols)
    return ((1.0 - alpha) * delta * (w_s + w_t) - gain + alpha * unmatched) / min(w_s, w_t)


@numba.njit(cache=True)
def _lower_bounds(q, data, offsets, cand, delta, alpha, alpha_abd, alpha_z, z_scale):
    m = q.shape[0]
    w_s = 0.0
    for i in range(m):
        w_s += q[i, W]
    n_max = 1
    for k in range(cand.shape[0]):
        n_max = max(n_max, offsets[cand[k] + 1] - offsets[cand[k]])
    col_best = np.empty(n_max)
    col_hit = np.empty(n_max, np.bool_)
    out = np.empty(cand.shape[0])
    for k in range(cand.shape[0]):
        e = cand[k]
        t0 = offsets[e]
        out[k] = _lower_bound(
            q,
            m,
            w_s,
            data,
            t0,
            offsets[e + 1] - t0,
            delta,
            alpha,
            alpha_abd,
            alpha_z,
            z_scale,
            col_best,
            col_hit,
        )
    return out


@numba.njit(cache=True)
def _nearest(q, data, offsets, cand, k, prune, delta, alpha, alpha_abd, alpha_z, z_scale):
    """The k smallest (D, entry) of ``cand`` in that order, and how many pairs were solved.

    With ``prune`` the entries are visited by increasing lower bound, and the visit stops at the
    first whose bound exceeds the k-th best distance found so far: every entry left has
    D >= bound > k-th best, so the answer is the one of solving them all.
    """
    n_cand = cand.shape[0]
    kk = min(k, n_cand)
    top_d = np.empty(max(kk, 1))
    top_e = np.empty(max(kk, 1), np.int64)
    if kk <= 0:
        return top_e[:0], top_d[:0], 0
    m = q.shape[0]
    K = m + 1
    n_max = 1
    for t in range(n_cand):
        e = cand[t]
        n_max = max(n_max, offsets[e + 1] - offsets[e])
    K = max(K, n_max + 1)
    ws = _workspace(K)
    terms = np.zeros(4)
    if prune:
        bound = _lower_bounds(q, data, offsets, cand, delta, alpha, alpha_abd, alpha_z, z_scale)
        for t in range(n_cand):
            bound[t] -= _LB_SLACK * (1.0 + abs(bound[t]))
        order = np.argsort(bound)
    else:
        bound = np.full(n_cand, -np.inf)
        order = np.arange(n_cand)
    filled = 0
    solved = 0
    for t in range(n_cand):
        u = order[t]
        if filled == kk and bound[u] > top_d[kk - 1]:
            break  # sorted by bound: no entry left can enter the k best
        e = cand[u]
        t0 = offsets[e]
        n = offsets[e + 1] - t0
        _pair_ws(q, 0, m, data, t0, n, delta, alpha, alpha_abd, alpha_z, z_scale, terms, ws)
        solved += 1
        d = terms[OUT_D]
        if filled == kk and (d > top_d[kk - 1] or (d == top_d[kk - 1] and e > top_e[kk - 1])):
            continue
        # insert (d, e) into the sorted top list (ties by entry index)
        p = filled if filled < kk else kk - 1
        while p > 0 and (top_d[p - 1] > d or (top_d[p - 1] == d and top_e[p - 1] > e)):
            top_d[p] = top_d[p - 1]
            top_e[p] = top_e[p - 1]
            p -= 1
        top_d[p] = d
        top_e[p] = e
        if filled < kk:
            filled += 1
    return top_e[:kk].copy(), top_d[:kk].copy(), solved


def lower_bounds(
    q: np.ndarray,
    data: np.ndarray,
    offsets: np.ndarray,
    cand: np.ndarray,
    p: EmdParams = EmdParams(),
) -> np.ndarray:
    """Lower bounds of D_SIG between a query and entries ``cand`` of a packed database (see
    ``batch_distances`` for the layout); -inf where no bound applies."""
    return _lower_bounds(
        _as_sig(q),
        data,
        offsets,
        np.ascontiguousarray(cand, np.int64),
        *_cost_args(p),
    )


def nearest(
    q: np.ndarray,
    data: np.ndarray,
    offsets: np.ndarray,
    cand: np.ndarray,
    k: int,
    p: EmdParams = EmdParams(),
    prune: bool = True,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The k entries of ``cand`` nearest to ``q`` by D_SIG, ordered by (distance, entry index).

    With ``prune`` only the entries whose lower bound does not exceed the running k-th best
    distance are solved; the answer is the same as without.

    Returns
    -------
    (entries (min(k, K),) int64, distances float64, number of pairs solved)
    """
    e, d, solved = _nearest(
        _as_sig(q),
        data,
        offsets,
        np.ascontiguousarray(cand, np.int64),
        int(k),
        bool(prune),
        *_cost_args(p),
    )
    return e, d, int(solved)
