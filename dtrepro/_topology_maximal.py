"""Eq (8) with its maximality constraint by branch-and-bound (numba, ``cache=True``).

Private module; :func:`dtrepro.topology.plan_topology` validates the inputs and calls
:func:`maximal_heuristic` then :func:`maximal_search`.

In every feasible graph the vertices below the cap (vertex status ``DEF``, degree <= d - 1)
are pairwise adjacent (a non-edge needs an endpoint at degree d), so there are at most d of
them; ``SAT`` vertices end at degree exactly d; ``UNK`` is undecided.  The degree pattern
``pattern = (kallowed, minsum, maxsum)`` of :func:`dtrepro.topology.maximal_degree_pattern`
says which numbers k of below-cap vertices are possible and bounds their degree sum.

Bound: Lagrangian relaxation of "degree = d" (``d - 1`` for DEF) around the cheapest
connected spanning subgraph with m edges, m in the range the degree pattern allows (a
matroid, solved greedily: MST + cheapest extra edges), with a correction for the undecided
vertices that may stay below the cap.  Branching, in order: the status of an undecided vertex
the bound leans on, a vertex above its cap (Volgenant), a SAT vertex below d (chain over its
free non-edges), two non-adjacent vertices below the cap, a free edge.  Incumbent: capped
Prim + greedy completion on reduced weights, repair of infeasible Lagrangian structures, and
a local search that keeps the graph connected, capped and maximal.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dtrepro._topology_frames import (
    DEF,
    FR_KIND,
    FR_R,
    FR_V,
    FREE,
    IN,
    INF,
    KIND_EDGE,
    KIND_LOWER,
    KIND_PAIR,
    KIND_STATUS,
    KIND_UPPER,
    OUT,
    SAT,
    STATUS_OPTIMAL,
    UNK,
    apply_edge_child,
    apply_upper_child,
    new_frames,
    new_trail,
    next_child,
    now,
    open_frame,
    polyak_step,
    prune_level,
    push,
    reserve_frame,
    search_lower_bound,
    set_frame,
    set_vertex,
    sort_by_reduced_weight,
    track_dual,
)
from dtrepro._topology_graphs import (
    adjacency_degrees,
    capped_prim,
    components,
    connected,
    edge_list,
    graph_cost,
    reduced_weights,
    uf_union,
)

# ---------------------------------------------------------------------------
# propagation of the degree / maximality implications
# ---------------------------------------------------------------------------


@njit(cache=True)
def _propagate(trail, tr_len, d, kmax):
    """Fixpoint of the degree / maximality implications.  Returns (trail, ok)."""
    st, incnt, vst, _tu, _tv, _ts = trail
    n = st.shape[0]
    changed = True
    while changed:
        changed = False
        ndef = 0
        for v in range(n):
            inv = incnt[v]
            fr = 0
            for u in range(n):
                if u != v and st[v, u] == FREE:
                    fr += 1
            hi = d - 1 if vst[v] == DEF else d
            if inv > hi or inv + fr == 0:
                return tr_len, False
            if vst[v] == UNK and inv + fr < d:
                tr_len = set_vertex(trail, tr_len, v, DEF)
                changed = True
                hi = d - 1
                if inv > hi:
                    return tr_len, False
            if vst[v] == UNK and inv == d:
                tr_len = set_vertex(trail, tr_len, v, SAT)
                changed = True
            if inv == hi and fr > 0:
                for u in range(n):
                    if u != v and st[v, u] == FREE:
                        tr_len = push(trail, tr_len, v, u, OUT)
                changed = True
                fr = 0
            if vst[v] == SAT:
                if inv + fr < d:
                    return tr_len, False
                if inv + fr == d and fr > 0:
                    for u in range(n):
                        if u != v and st[v, u] == FREE:
                            tr_len = push(trail, tr_len, v, u, IN)
                    changed = True
                    if incnt[v] > d:
                        return tr_len, False
            if vst[v] == DEF:
                ndef += 1
        if ndef > kmax:
            return tr_len, False
        if ndef == kmax:
            for v in range(n):
                if vst[v] == UNK:
                    tr_len = set_vertex(trail, tr_len, v, SAT)
                    changed = True
        tr_len, ok, changed_def = _propagate_deficient_clique(trail, tr_len)
        if not ok:
            return tr_len, False
        changed = changed or changed_def
    return tr_len, True


@njit(cache=True)
def _propagate_deficient_clique(trail, tr_len):
    """DEF vertices are pairwise adjacent; a non-neighbour of a DEF vertex ends at the cap.

    Returns (trail, ok, changed).
    """
    st, _incnt, vst, _tu, _tv, _ts = trail
    n = st.shape[0]
    changed = False
    for u in range(n):
        if vst[u] != DEF:
            continue
        for v in range(n):
            if v == u:
                continue
            s = st[u, v]
            if vst[v] == DEF:
                if s == OUT:
                    return tr_len, False, changed
                if s == FREE:
                    tr_len = push(trail, tr_len, u, v, IN)
                    changed = True
            elif s == OUT and vst[v] == UNK:
                tr_len = set_vertex(trail, tr_len, v, SAT)
                changed = True
    return tr_len, True, changed


# ---------------------------------------------------------------------------
# Lagrangian structure and bound
# ---------------------------------------------------------------------------


@njit(cache=True)
def _structure(W, lam, st, work, m_lo, m_hi):
    """Cheapest connected spanning subgraph with m_lo <= |E| <= m_hi under fixings.

    Weights ``W[u,v] + lam[u] + lam[v]``.  By the matroid greedy argument the
    optimum is: the IN edges, a cheapest forest completing them to a spanning
    connected graph, then the cheapest remaining free edges (enough to reach
    m_lo, plus every negative one up to m_hi).  The selection goes to ``work``'s
    xsel and deg.  Returns (weight, ok).
    """
    eu, ev, xsel, deg, uf, wbuf, _corr, _tvec, _g, _A = work
    n = W.shape[0]
    ne = eu.shape[0]
    for i in range(n):
        uf[i] = i
        deg[i] = 0
    comps = n
    total = 0.0
    m = 0
    for e in range(ne):
        u = eu[e]
        v = ev[e]
        s = st[u, v]
        xsel[e] = False
        wv = W[u, v] + lam[u] + lam[v]
        wbuf[e] = wv
        if s == IN:
            xsel[e] = True
            total += wv
            m += 1
            deg[u] += 1
            deg[v] += 1
            if uf_union(uf, u, v):
                comps -= 1
        elif s == OUT:
            wbuf[e] = INF
    if m > m_hi:
        return total, False
    order = np.argsort(wbuf)
    # pass 1: spanning forest on the contracted graph
    for k in range(ne):
        if comps == 1:
            break
        e = order[k]
        if st[eu[e], ev[e]] != FREE:
            continue
        u = eu[e]
        v = ev[e]
        if uf_union(uf, u, v):
            comps -= 1
            xsel[e] = True
            total += wbuf[e]
            m += 1
            deg[u] += 1
            deg[v] += 1
    if comps > 1 or m > m_hi:
        return total, False
    # pass 2: extra edges
    for k in range(ne):
        if m >= m_hi:
            break
        e = order[k]
        if xsel[e] or st[eu[e], ev[e]] != FREE:
            continue
        if m >= m_lo and wbuf[e] >= 0.0:
            break
        xsel[e] = True
        total += wbuf[e]
        m += 1
        deg[eu[e]] += 1
        deg[ev[e]] += 1
    if m < m_lo:
        return total, False
    return total, True


@njit(cache=True)
def _correction_values(lam, vst, incnt, d, lo_k, vals):
    """``vals[v] = -lam_v (d - max(lo_k, incnt_v))`` for undecided v with lam_v < 0, else 0."""
    for v in range(lam.shape[0]):
        vals[v] = 0.0
        if vst[v] == UNK and lam[v] < 0.0:
            dd = d - max(lo_k, incnt[v])
            if dd > 0:
                vals[v] = -lam[v] * dd


@njit(cache=True)
def _correction(lam, vst, incnt, d, n_def_fixed, n_unk, kallowed, corr_sel):
    """Worst-case value of sum(lam_v (d - deg_v)) over undecided vertices with
    lam_v < 0 that may end up below the cap.  Marks the chosen vertices in
    ``corr_sel`` (value = their deficiency bound) and returns the correction.
    """
    n = lam.shape[0]
    best = 0.0
    bestk = -1
    kmax = kallowed.shape[0] - 1
    vals = np.empty(n)
    for k in range(n_def_fixed + 1, min(kmax, n_def_fixed + n_unk) + 1):
        if not kallowed[k]:
            continue
        t = k - n_def_fixed
        _correction_values(lam, vst, incnt, d, max(1, k - 1), vals)
        # sum of the t largest values
        srt = np.sort(vals)
        s = 0.0
        for i in range(t):
            s += srt[n - 1 - i]
        if s > best:
            best = s
            bestk = k
    for v in range(n):
        corr_sel[v] = 0.0
    if bestk >= 0:
        k = bestk
        lo_k = max(1, k - 1)
        t = k - n_def_fixed
        _correction_values(lam, vst, incnt, d, lo_k, vals)
        idx = np.argsort(vals)
        for i in range(t):
            v = idx[n - 1 - i]
            if vals[v] > 0.0:
                corr_sel[v] = d - max(lo_k, incnt[v])
    return best


@njit(cache=True)
def _node_m_range(vst, d, kallowed, minsum, maxsum):
    """Edge-count range [lo, hi] the node's vertex statuses allow, with #DEF and #UNK."""
    n = vst.shape[0]
    ndef = 0
    nunk = 0
    for v in range(n):
        if vst[v] == DEF:
            ndef += 1
        elif vst[v] == UNK:
            nunk += 1
    kmax = kallowed.shape[0] - 1
    lo = 1 << 40
    hi = -1
    for k in range(ndef, min(kmax, ndef + nunk) + 1):
        if not kallowed[k]:
            continue
        a = d * (n - k) + minsum[k]
        b = d * (n - k) + maxsum[k]
        lo = min(lo, (a + 1) // 2)
        hi = max(hi, b // 2)
    return lo, hi, ndef, nunk


@njit(cache=True)
def _evaluate(W, d, lam, trail, pattern, work):
    """One Lagrangian evaluation (structure into ``work``). Returns (L, ok)."""
    _st, incnt, vst, _tu, _tv, _ts = trail
    kallowed, minsum, maxsum = pattern
    corr_sel = work[6]
    tvec = work[7]
    n = W.shape[0]
    m_lo, m_hi, ndef, nunk = _node_m_range(vst, d, kallowed, minsum, maxsum)
    if m_hi < 0 or m_lo > m_hi:
        return -INF, False
    tw, ok = _structure(W, lam, trail[0], work, m_lo, m_hi)
    if not ok:
        return -INF, False
    corr = _correction(lam, vst, incnt, d, ndef, nunk, kallowed, corr_sel)
    s = 0.0
    for v in range(n):
        tvec[v] = d - 1 if vst[v] == DEF else d
        s += lam[v] * tvec[v]
    return tw - s - corr, True


# ---------------------------------------------------------------------------
# feasibility and the incumbent
# ---------------------------------------------------------------------------


@njit(cache=True)
def _capped_and_maximal(A, deg, d):
    """Every degree <= d and every pair of below-cap vertices adjacent (eq 8, ii-iii)."""
    n = A.shape[0]
    for i in range(n):
        if deg[i] > d:
            return False
    for i in range(n):
        if deg[i] < d:
            for j in range(i + 1, n):
                if deg[j] < d and not A[i, j]:
                    return False
    return True


@njit(cache=True)
def maximal_check(A, d):
    """Is the graph with adjacency ``A`` connected, capped at d and maximal?"""
    deg = np.zeros(A.shape[0], dtype=np.int64)
    adjacency_degrees(A, deg)
    if not _capped_and_maximal(A, deg, d):
        return False
    return connected(A)


@njit(cache=True)
def _structure_feasible(work, d):
    """Adjacency of the selected structure into ``work``'s A; is it capped and maximal?"""
    eu, ev, xsel, deg, _uf, _wbuf, _corr, _tvec, _g, A = work
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            A[i, j] = False
    for e in range(eu.shape[0]):
        if xsel[e]:
            A[eu[e], ev[e]] = True
            A[ev[e], eu[e]] = True
    return _capped_and_maximal(A, deg, d)


@njit(cache=True)
def _edges_connected(eu, ev, m, n, uf):
    """Is the graph with edges (eu[k], ev[k]), k < m, on n vertices connected?"""
    for i in range(n):
        uf[i] = i
    comps = n
    for k in range(m):
        if uf_union(uf, eu[k], ev[k]):
            comps -= 1
    return comps == 1


@njit(cache=True)
def _best_replacement(W, d, A, deg, a, b, cand, nc, comp, tol):
    """With ab removed: cheapest pair of below-cap candidates whose edge keeps the graph
    connected and maximal and costs less than ``W[a, b] - tol``.  Returns (c, e), -1 if none.
    """
    best = W[a, b] - tol
    bc = -1
    be = -1
    ncomp = -1
    for i in range(nc):
        for j in range(i + 1, nc):
            c = cand[i]
            e = cand[j]
            if A[c, e] or (c == a and e == b) or W[c, e] >= best:
                continue
            A[c, e] = True
            A[e, c] = True
            deg[c] += 1
            deg[e] += 1
            # only the candidates can be below the cap afterwards
            ok = True
            for i2 in range(nc):
                x = cand[i2]
                if deg[x] >= d:
                    continue
                for j2 in range(i2 + 1, nc):
                    y = cand[j2]
                    if deg[y] < d and not A[x, y]:
                        ok = False
                        break
                if not ok:
                    break
            if ok:
                if ncomp < 0:  # components without ab, computed once
                    A[c, e] = False
                    A[e, c] = False
                    ncomp = components(A, comp)
                    A[c, e] = True
                    A[e, c] = True
                ok = ncomp == 1 or (ncomp == 2 and comp[c] != comp[e])
            if ok:
                best = W[c, e]
                bc = c
                be = e
            A[c, e] = False
            A[e, c] = False
            deg[c] -= 1
            deg[e] -= 1
    return bc, be


@njit(cache=True)
def _set_edge(A, deg, u, v, present):
    """Add (``present``) or remove edge uv of ``A``, keeping ``deg`` in step."""
    A[u, v] = present
    A[v, u] = present
    step = 1 if present else -1
    deg[u] += step
    deg[v] += step


@njit(cache=True)
def _exchange_pass(W, d, A, deg, cand, comp, tol):
    """1-1 exchange: drop one edge, add a cheaper one between below-cap vertices."""
    n = W.shape[0]
    improved = False
    for a in range(n):
        for b in range(a + 1, n):
            if not A[a, b]:
                continue
            _set_edge(A, deg, a, b, False)
            nc = 0
            for v in range(n):
                if deg[v] < d:
                    cand[nc] = v
                    nc += 1
            bc = -1
            be = -1
            if nc <= d + 2:
                bc, be = _best_replacement(W, d, A, deg, a, b, cand, nc, comp, tol)
            if bc >= 0:
                _set_edge(A, deg, bc, be, True)
                improved = True
            else:
                _set_edge(A, deg, a, b, True)
    return improved


@njit(cache=True)
def _set_four(A, a, b, x, y, present_ab):
    """Edges ab, xy present and ax, by absent when ``present_ab``, else the swapped pair."""
    A[a, b] = present_ab
    A[b, a] = present_ab
    A[x, y] = present_ab
    A[y, x] = present_ab
    A[a, x] = not present_ab
    A[x, a] = not present_ab
    A[b, y] = not present_ab
    A[y, b] = not present_ab


@njit(cache=True)
def _swap_pass(W, d, A, deg, eu_, ev_, uf, tol):
    """Degree-preserving 2-swaps ab, ce -> ac, be (or ae, bc) that keep the graph connected."""
    n = W.shape[0]
    improved = False
    m = 0
    for a in range(n):
        for b in range(a + 1, n):
            if A[a, b]:
                eu_[m] = a
                ev_[m] = b
                m += 1
    for p in range(m):
        a = eu_[p]
        b = ev_[p]
        for q in range(p + 1, m):
            if not A[a, b]:
                break
            c = eu_[q]
            e = ev_[q]
            if c == a or c == b or e == a or e == b or not A[c, e]:
                continue
            # a non-edge between two below-cap vertices would break maximality
            if (deg[a] < d and deg[b] < d) or (deg[c] < d and deg[e] < d):
                continue
            for flip in range(2):
                x = c if flip == 0 else e
                y = e if flip == 0 else c
                # ab, xy -> ax, by
                if A[a, x] or A[b, y]:
                    continue
                gain = W[a, b] + W[x, y] - W[a, x] - W[b, y]
                if gain <= tol:
                    continue
                _set_four(A, a, b, x, y, False)
                eu_[p] = a
                ev_[p] = x
                eu_[q] = b
                ev_[q] = y
                if _edges_connected(eu_, ev_, m, n, uf):
                    improved = True
                    eu_[p] = min(a, x)
                    ev_[p] = max(a, x)
                    eu_[q] = min(b, y)
                    ev_[q] = max(b, y)
                    break
                eu_[p] = a
                ev_[p] = b
                eu_[q] = c
                ev_[q] = e
                _set_four(A, a, b, x, y, True)
    return improved


@njit(cache=True)
def maximal_local_search(W, d, A, max_passes, deadline):
    """Local search keeping the graph connected, capped and maximal.

    Moves: (1) drop one edge and add one (only vertices below the cap after
    the drop can take the new edge), (2) degree-preserving 2-swaps
    ab, ce -> ac, be.  ``A`` is improved in place; returns its cost.
    """
    n = W.shape[0]
    deg = np.zeros(n, dtype=np.int64)
    adjacency_degrees(A, deg)
    tol = 1e-12 * max(1.0, np.abs(W).max())
    cand = np.empty(n, dtype=np.int64)
    eu_ = np.empty(n * d, dtype=np.int64)
    ev_ = np.empty(n * d, dtype=np.int64)
    comp = np.empty(n, dtype=np.int64)
    uf = np.empty(n, dtype=np.int64)
    for _ in range(max_passes):
        if now() > deadline:
            break
        improved = _exchange_pass(W, d, A, deg, cand, comp, tol)
        if _swap_pass(W, d, A, deg, eu_, ev_, uf, tol):
            improved = True
        if not improved:
            break
    return graph_cost(W, A)


@njit(cache=True)
def maximal_construct(Wm, d, start, A):
    """Capped Prim tree on ``Wm`` then greedy cheapest additions: always
    connected, capped and maximal (every rejected pair has an endpoint at d)."""
    n = Wm.shape[0]
    par = np.empty(n, dtype=np.int64)
    for i in range(n):
        for j in range(n):
            A[i, j] = False
    if not capped_prim(Wm, d, start, par):
        return False
    deg = np.zeros(n, dtype=np.int64)
    for v in range(n):
        p = par[v]
        if p >= 0:
            _set_edge(A, deg, v, p, True)
    eu, ev = edge_list(n)
    ne = eu.shape[0]
    wv = np.empty(ne)
    for k in range(ne):
        wv[k] = Wm[eu[k], ev[k]]
    order = np.argsort(wv)
    for t in range(ne):
        e = order[t]
        u = eu[e]
        v = ev[e]
        if not A[u, v] and deg[u] < d and deg[v] < d:
            _set_edge(A, deg, u, v, True)
    return True


@njit(cache=True)
def _drop_excess_edges(W, d, A, deg):
    """While a vertex exceeds d, drop its most expensive edge, preferring edges whose
    other end also exceeds d and that are not bridges."""
    n = W.shape[0]
    for _ in range(n * n):
        v = -1
        bex = 0
        for i in range(n):
            if deg[i] - d > bex:
                bex = deg[i] - d
                v = i
        if v < 0:
            break
        bu = -1
        bs = -INF
        for pas in range(2):
            for u in range(n):
                if not A[v, u]:
                    continue
                sc = W[v, u] + (1e300 if deg[u] > d else 0.0)
                if sc <= bs:
                    continue
                if pas == 0:
                    A[v, u] = False
                    A[u, v] = False
                    conn = connected(A)
                    A[v, u] = True
                    A[u, v] = True
                    if not conn:
                        continue
                bs = sc
                bu = u
            if bu >= 0:
                break
        _set_edge(A, deg, v, bu, False)


@njit(cache=True)
def _reconnect(W, d, A, deg):
    """Join components by the cheapest edges between below-cap vertices; False if stuck."""
    n = W.shape[0]
    comp = np.empty(n, dtype=np.int64)
    for _ in range(n):
        if components(A, comp) == 1:
            break
        bi = -1
        bj = -1
        bw = INF
        for i in range(n):
            if comp[i] != 0 or deg[i] >= d:
                continue
            for j in range(n):
                if comp[j] != 0 and deg[j] < d and W[i, j] < bw:
                    bw = W[i, j]
                    bi = i
                    bj = j
        if bi < 0:
            return False
        _set_edge(A, deg, bi, bj, True)
    return True


@njit(cache=True)
def _cheapest_open_pair(W, d, A, deg):
    """Cheapest non-adjacent pair (i < j) of vertices below the cap, (-1, -1) if none:
    each such pair violates maximality (eq 8, iii)."""
    n = W.shape[0]
    bi = -1
    bj = -1
    bw = INF
    for i in range(n):
        if deg[i] >= d:
            continue
        for j in range(i + 1, n):
            if deg[j] < d and not A[i, j] and W[i, j] < bw:
                bw = W[i, j]
                bi = i
                bj = j
    return bi, bj


@njit(cache=True)
def maximal_repair(W, d, A):
    """Turn a connected graph with degree violations into a feasible maximal one.

    (1) while a vertex exceeds d, drop its most expensive edge, preferring edges
    whose other end also exceeds d and that are not bridges; (2) reconnect
    components with the cheapest edges between vertices below the cap;
    (3) add the cheapest edges between vertices below the cap until maximal.
    ``A`` is modified in place.  Returns the cost, or inf on failure.
    """
    n = W.shape[0]
    deg = np.zeros(n, dtype=np.int64)
    adjacency_degrees(A, deg)
    _drop_excess_edges(W, d, A, deg)
    if not _reconnect(W, d, A, deg):
        return INF
    while True:  # (3) complete to maximal
        bi, bj = _cheapest_open_pair(W, d, A, deg)
        if bi < 0:
            break
        _set_edge(A, deg, bi, bj, True)
    if not maximal_check(A, d):
        return INF
    return graph_cost(W, A)


@njit(cache=True)
def maximal_heuristic(W, d, lam, A_out, n_starts, accept_ratio, ub, deadline):
    """Construction on reduced weights from several starts + local search on W."""
    n = W.shape[0]
    Wm = reduced_weights(W, lam)
    A = np.zeros((n, n), dtype=np.bool_)
    best = INF
    step = max(1, n // max(1, n_starts))
    for s in range(0, n, step):
        if s > 0 and now() > deadline:
            break
        if not maximal_construct(Wm, d, s, A):
            continue
        c = graph_cost(W, A)
        if c <= accept_ratio * min(ub, best):
            c = maximal_local_search(W, d, A, 50, deadline)
        if c < best:
            best = c
            A_out[:, :] = A
    return best


@njit(cache=True)
def _keep_if_better(A, cost, inc_A, inc_cost):
    """Copy graph ``A`` of ``cost`` into the incumbent if it is cheaper; the incumbent cost."""
    if cost < inc_cost:
        inc_A[:, :] = A
        return cost
    return inc_cost


@njit(cache=True)
def _repaired_incumbent(W, d, A, inc_A, inc_cost, ls_ratio, deadline, last_repair):
    """Repair an infeasible structure ``A`` (a copy), search it unless seen, keep if better.

    Returns (incumbent cost, cost of the repaired graph before local search or
    ``last_repair`` when it was not searched).
    """
    HA = A.copy()
    ch = maximal_repair(W, d, HA)
    searched = last_repair
    if ch < inc_cost * ls_ratio and ch != last_repair:
        searched = ch
        ch = maximal_local_search(W, d, HA, 50, deadline)
    return _keep_if_better(HA, ch, inc_A, inc_cost), searched


# ---------------------------------------------------------------------------
# bound: subgradient ascent
# ---------------------------------------------------------------------------


@njit(cache=True)
def _subgradient(W, d, trail, pattern, lam, best_lam, work, ascent, integral, rel_tol, inc_A,
                 inc_cost, deadline, ls_ratio):
    """Subgradient ascent for the maximal-variant bound.

    ``ascent = (iters, theta0, patience, heur_every, repair_every)``.  Returns (best bound,
    outcome, incumbent cost); outcome 0 open, 1 pruned or solved, 2 infeasible.
    """
    vst = trail[2]
    _eu, _ev, _xsel, deg, _uf, _wbuf, corr_sel, tvec, g, A = work
    iters, theta0, patience, heur_every, repair_every = ascent
    n = W.shape[0]
    best_L = -INF
    theta = theta0
    noimp = 0
    HA = np.zeros((n, n), dtype=np.bool_)
    last_repair = -INF
    for it in range(iters):
        if (it & 7) == 7 and now() > deadline:
            break
        L, ok = _evaluate(W, d, lam, trail, pattern, work)
        if not ok:
            return best_L, 2, inc_cost
        improved, best_L, theta, noimp = track_dual(L, best_L, theta, noimp, patience)
        if improved:
            best_lam[:] = lam
        feas = _structure_feasible(work, d)
        c = INF
        if feas:
            c = graph_cost(W, A)
            inc_cost = _keep_if_better(A, c, inc_A, inc_cost)
        elif repair_every > 0 and it % repair_every == 0 and (
                it < 200 or it % (5 * repair_every) == 0):
            # repeated structures repair to the same graph: search it only once
            inc_cost, last_repair = _repaired_incumbent(W, d, A, inc_A, inc_cost, ls_ratio,
                                                        deadline, last_repair)
        if heur_every > 0 and it % heur_every == 0 and not feas and (
                it < 200 or it % (5 * heur_every) == 0):
            ch = maximal_heuristic(W, d, lam, HA, 1, 1.05, inc_cost, deadline)
            inc_cost = _keep_if_better(HA, ch, inc_A, inc_cost)
        lvl = prune_level(inc_cost, integral, rel_tol)
        if best_L > lvl:
            return best_L, 1, inc_cost
        nrm = 0.0
        cs = feas
        for v in range(n):
            gv = deg[v] - tvec[v] + corr_sel[v]
            if vst[v] == DEF and lam[v] <= 0.0 and gv < 0:
                gv = 0.0
            if vst[v] == SAT and deg[v] != d:
                cs = False
            if vst[v] == DEF and deg[v] > d - 1:
                cs = False
            g[v] = gv
            nrm += gv * gv
        if cs and c - L <= 1e-9 * max(1.0, abs(c)):
            return best_L, 1, inc_cost
        if nrm == 0.0:
            break
        t = polyak_step(theta, inc_cost, L, nrm)
        for v in range(n):
            lv = lam[v] + t * g[v]
            if vst[v] == DEF and lv < 0.0:
                lv = 0.0
            lam[v] = lv
        if theta < 1e-4:
            break
    return best_L, 0, inc_cost


@njit(cache=True)
def _bound_node(W, d, trail, pattern, lam, best_lam, work, ascent, integral, rel_tol, inc_A,
                inc_cost, deadline, ls_ratio):
    """Lower-bound the current node; the structure for ``best_lam`` stays in ``work``.

    Returns (bound, outcome, incumbent cost); outcome 0 open, 1 pruned or solved,
    2 infeasible.
    """
    A = work[9]
    bound, outcome, inc_cost = _subgradient(W, d, trail, pattern, lam, best_lam, work, ascent,
                                            integral, rel_tol, inc_A, inc_cost, deadline,
                                            ls_ratio)
    if outcome != 0:
        return bound, outcome, inc_cost
    lam[:] = best_lam
    L2, ok = _evaluate(W, d, lam, trail, pattern, work)
    if not ok:
        return bound, 2, inc_cost
    if L2 > bound:
        bound = L2
    if _structure_feasible(work, d):
        inc_cost = _keep_if_better(A, graph_cost(W, A), inc_A, inc_cost)
    else:
        inc_cost, _searched = _repaired_incumbent(W, d, A, inc_A, inc_cost, ls_ratio, deadline,
                                                  -INF)
    if bound > prune_level(inc_cost, integral, rel_tol):
        outcome = 1
    return bound, outcome, inc_cost


# ---------------------------------------------------------------------------
# branching rules (first that applies) and children
# ---------------------------------------------------------------------------


@njit(cache=True)
def _branch_on_status(frames, top, vst, best_lam, corr_sel):
    """Rule 0: the bound leans on an undecided vertex staying below the cap."""
    bv = -1
    bc = 0.0
    for v in range(vst.shape[0]):
        if vst[v] == UNK and corr_sel[v] > 0.0 and -best_lam[v] * corr_sel[v] > bc:
            bc = -best_lam[v] * corr_sel[v]
            bv = v
    if bv < 0:
        return False
    set_frame(frames, top, KIND_STATUS, bv, 0, 0)
    return True


@njit(cache=True)
def _branch_on_excess(W, d, trail, frames, top, best_lam, deg, A):
    """Rule 1: a vertex above its cap (d, or d - 1 when DEF): Volgenant over its free edges."""
    st, incnt, vst, _tu, _tv, _ts = trail
    n = W.shape[0]
    bv = -1
    bex = 0
    for v in range(n):
        hi = d - 1 if vst[v] == DEF else d
        ex = deg[v] - hi
        if ex > bex:
            bex = ex
            bv = v
    if bv < 0:
        return False
    row = frames[2][top]
    kk = 0
    for u in range(n):
        if u != bv and A[bv, u] and st[bv, u] == FREE:
            row[kk] = u
            kk += 1
    sort_by_reduced_weight(W, best_lam, bv, row, kk)
    hi = d - 1 if vst[bv] == DEF else d
    set_frame(frames, top, KIND_UPPER, bv, kk, hi - incnt[bv])
    return True


@njit(cache=True)
def _branch_on_shortfall(W, d, trail, frames, top, best_lam, deg, A):
    """Rule 2: a SAT vertex below d: chain over its free non-edges, cheapest first."""
    st, incnt, vst, _tu, _tv, _ts = trail
    n = W.shape[0]
    bv = -1
    bsh = 0
    for v in range(n):
        if vst[v] == SAT and d - deg[v] > bsh:
            bsh = d - deg[v]
            bv = v
    if bv < 0:
        return False
    row = frames[2][top]
    kk = 0
    fr = 0
    for u in range(n):
        if u != bv and st[bv, u] == FREE:
            fr += 1
            if not A[bv, u]:
                row[kk] = u
                kk += 1
    sort_by_reduced_weight(W, best_lam, bv, row, kk)
    need = d - incnt[bv]
    set_frame(frames, top, KIND_LOWER, bv, min(kk, fr - need + 1), 0)
    return True


@njit(cache=True)
def _branch_on_pair(W, d, trail, frames, top, deg, A):
    """Rule 3: two vertices below the cap that are not adjacent (cheapest pair)."""
    st, _incnt, vst, _tu, _tv, _ts = trail
    bu, bw2 = _cheapest_open_pair(W, d, A, deg)
    if bu < 0:
        return False
    if vst[bu] != UNK:  # make u the vertex that is still UNK
        t = bu
        bu = bw2
        bw2 = t
    frames[2][top, 0] = bw2
    set_frame(frames, top, KIND_PAIR, bu, 1, 1 if st[bu, bw2] == FREE else 0)
    return True


@njit(cache=True)
def _branch_on_edge(W, trail, frames, top, best_lam, work):
    """Rule 4: feasible structure, bound not tight: the free edge with the largest reduced
    weight in the structure (else the cheapest outside it)."""
    st = trail[0]
    eu, ev, xsel = work[0], work[1], work[2]
    bu = -1
    bw2 = -1
    bwv = -INF
    for e in range(eu.shape[0]):
        u = eu[e]
        v = ev[e]
        if st[u, v] == FREE:
            wv = W[u, v] + best_lam[u] + best_lam[v]
            if not xsel[e]:
                wv = -wv - 1e300
            if wv > bwv:
                bwv = wv
                bu = u
                bw2 = v
    if bu < 0:
        return False
    frames[2][top, 0] = bw2
    set_frame(frames, top, KIND_EDGE, bu, 1, 0)
    return True


@njit(cache=True)
def _branch(W, d, trail, frames, top, best_lam, work, status_first):
    """Fill frame ``top`` by the first rule that applies; False if none does."""
    deg = work[3]
    corr_sel = work[6]
    A = work[9]
    if status_first and _branch_on_status(frames, top, trail[2], best_lam, corr_sel):
        return True
    if _branch_on_excess(W, d, trail, frames, top, best_lam, deg, A):
        return True
    if _branch_on_shortfall(W, d, trail, frames, top, best_lam, deg, A):
        return True
    if _branch_on_pair(W, d, trail, frames, top, deg, A):
        return True
    return _branch_on_edge(W, trail, frames, top, best_lam, work)


@njit(cache=True)
def _apply_child(trail, tr_len, frames, f, j, d):
    """Fix child j of frame f (before propagation).  Returns (trail length, ok)."""
    st, _incnt, vst, _tu, _tv, _ts = trail
    kind = frames[0][f, FR_KIND]
    v = frames[0][f, FR_V]
    row = frames[2][f]
    if kind == KIND_UPPER:
        return apply_upper_child(trail, tr_len, frames, f, j, d, False)
    if kind == KIND_LOWER:
        # child j: the j cheapest non-edges stay out, the next comes in
        for i in range(j):
            if st[v, row[i]] == FREE:
                tr_len = push(trail, tr_len, v, row[i], OUT)
        if st[v, row[j]] != FREE:
            return tr_len, False
        return push(trail, tr_len, v, row[j], IN), True
    if kind == KIND_STATUS:
        if vst[v] != UNK:
            return tr_len, False
        return set_vertex(trail, tr_len, v, SAT if j == 0 else DEF), True
    if kind == KIND_PAIR:
        # children: the edge in (only when it is free); it out and v at the cap; v below
        e = row[0]
        jj = j if frames[0][f, FR_R] == 1 else j + 1
        if jj == 0:
            return push(trail, tr_len, v, e, IN), True
        if st[v, e] == FREE:
            tr_len = push(trail, tr_len, v, e, OUT)
        if vst[v] != UNK:
            return tr_len, False
        return set_vertex(trail, tr_len, v, SAT if jj == 1 else DEF), True
    return apply_edge_child(trail, tr_len, frames, f, j, d, False)


@njit(cache=True)
def _descend(trail, tr_len, frames, top, lam, d, kmax, nodes, node_limit, deadline, inc_cost,
             integral, rel_tol):
    """Move to the next open child (depth first).  Returns (found, top, trail, status)."""
    vst = trail[2]
    while True:
        top, j, tr_len, status = next_child(trail, tr_len, frames, top, nodes, node_limit,
                                            deadline, inc_cost, integral, rel_tol)
        if j < 0:
            return False, top, tr_len, status
        f = top - 1
        tr_len, ok = _apply_child(trail, tr_len, frames, f, j, d)
        if ok:
            tr_len, ok = _propagate(trail, tr_len, d, kmax)
        if ok:
            lam[:] = frames[3][f]
            for i in range(lam.shape[0]):
                if vst[i] == DEF and lam[i] < 0.0:
                    lam[i] = 0.0
            return True, top, tr_len, status


# ---------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------


@njit(cache=True)
def _new_work(n):
    """Workspace (eu, ev, xsel, deg, uf, wbuf, corr_sel, tvec, g, A): the edge list
    (i < j, row order) and the buffers of the Lagrangian structure."""
    eu, ev = edge_list(n)
    ne = eu.shape[0]
    return (eu, ev, np.zeros(ne, dtype=np.bool_), np.zeros(n, dtype=np.int64),
            np.empty(n, dtype=np.int64), np.empty(ne), np.zeros(n), np.zeros(n), np.zeros(n),
            np.zeros((n, n), dtype=np.bool_))


@njit(cache=True)
def maximal_search(W, d, inc_A, inc_cost, pattern, limits, tuning):
    """Exact depth-first branch-and-bound for eq (8) with the maximality constraint.

    Parameters
    ----------
    W : (n, n) float64, symmetric weights.
    d : degree cap.
    inc_A : (n, n) bool, a feasible graph (adjacency), updated in place.
    inc_cost : its cost.
    pattern : (kallowed, minsum, maxsum) of :func:`dtrepro.topology.maximal_degree_pattern`:
        whether a feasible graph with exactly k vertices below the cap can exist, and the
        bounds on their degree sum.
    limits : (integral, rel_tol, deadline, node_limit): integer weights (``ub - 1``
        pruning), relative optimality tolerance otherwise, absolute ``perf_counter``
        deadline (s), maximum number of nodes.
    tuning : (root_iters, node_iters, node_theta, node_patience, root_repair_every,
        ls_ratio, status_first): subgradient iterations at the root / below it, Polyak
        scale and patience below the root (root: 2, 20), repair period at the root, local
        search of repaired graphs within ``ls_ratio`` of the incumbent, branch on vertex
        status first.

    Returns
    -------
    (incumbent cost, lower bound, nodes, status)
    """
    integral, rel_tol, deadline, node_limit = limits
    (root_iters, node_iters, node_theta, node_patience, root_repair_every, ls_ratio,
     status_first) = tuning
    kallowed = pattern[0]
    n = W.shape[0]
    kmax = kallowed.shape[0] - 1
    while kmax > 0 and not kallowed[kmax]:
        kmax -= 1
    trail = new_trail(n, n * n + 2 * n + 4)
    lam = np.zeros(n)
    best_lam = np.zeros(n)
    work = _new_work(n)
    frames = new_frames(n)
    top = 0
    nodes = 0
    status = STATUS_OPTIMAL
    tr_len, ok = _propagate(trail, 0, d, kmax)
    if not ok:
        return inc_cost, inc_cost, 0, STATUS_OPTIMAL
    ascent = (root_iters, 2.0, 20, 5, root_repair_every)
    first = True
    while True:
        nodes += 1
        bound, outcome, inc_cost = _bound_node(W, d, trail, pattern, lam, best_lam, work,
                                               ascent, integral, rel_tol, inc_A, inc_cost,
                                               deadline, ls_ratio)
        if first:
            first = False
            ascent = (node_iters, node_theta, node_patience, 0, 0)
            if outcome == 0:
                HA = np.zeros((n, n), dtype=np.bool_)
                c = maximal_heuristic(W, d, best_lam, HA, n, 1.05, inc_cost, deadline)
                inc_cost = _keep_if_better(HA, c, inc_A, inc_cost)
                if bound > prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
                # the structure arrays must describe best_lam again
                lam[:] = best_lam
                _evaluate(W, d, lam, trail, pattern, work)
                _structure_feasible(work, d)
        if outcome == 0:
            frames = reserve_frame(frames, top)
            open_frame(frames, top, tr_len, bound, best_lam)
            if _branch(W, d, trail, frames, top, best_lam, work, status_first):
                top += 1
        found, top, tr_len, status = _descend(trail, tr_len, frames, top, lam, d, kmax, nodes,
                                              node_limit, deadline, inc_cost, integral, rel_tol)
        if not found:
            break
    return inc_cost, search_lower_bound(frames, top, inc_cost, status), nodes, status
