"""Compiled kernels for the communication-topology planner of eq (8).

Private module: :mod:`dtrepro.topology` validates the inputs and wraps these
functions.  Everything here is array code compiled by numba with ``cache=True``
(first compile is written to ``__pycache__``; later processes only load it).

Conventions
-----------
* ``W`` is a dense symmetric ``float64`` (n, n) weight matrix, zero diagonal.
* Edge status matrix ``st`` (``int8``, symmetric): ``FREE`` (undecided),
  ``IN`` (forced into the graph) or ``OUT`` (forbidden).
* Every branch-and-bound fixing is pushed onto a *trail* so that a depth-first
  search can undo back to any ancestor; the open "list" is a stack of branching
  frames, one per tree level, so memory is O(depth * n).
* ``prune_level(ub)`` is the value a lower bound must *exceed* for a subtree to
  be discarded: ``ub - 1 + 1e-6`` for integer weights (no better integer cost
  exists), ``ub - rel_tol * |ub|`` otherwise.
"""

from __future__ import annotations

import time

import numba
import numpy as np
from numba import njit

FREE = np.int8(0)
IN = np.int8(1)
OUT = np.int8(2)

# search outcome codes
STATUS_OPTIMAL = 0
STATUS_NODE_LIMIT = 1
STATUS_TIME_LIMIT = 2

# frame (branching) kinds
_KIND_UPPER = 0  # Volgenant branching at a vertex above its degree cap
_KIND_EDGE = 1  # binary branching on one edge: OUT, then IN
_KIND_LOWER = 2  # chain branching at a vertex below its required degree
_KIND_PAIR = 3  # two deficient non-adjacent vertices (maximal variant)
_KIND_STATUS = 4  # decide whether an undecided vertex ends at the cap (maximal variant)

_INF = np.inf


@njit(cache=True)
def _now() -> float:
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


@njit(cache=True)
def _prune_level(ub: float, integral: bool, rel_tol: float) -> float:
    if ub == _INF:
        return _INF
    if integral:
        return ub - 1.0 + 1e-6
    return ub - rel_tol * max(abs(ub), 1e-300)


# ---------------------------------------------------------------------------
# trail of fixings
# ---------------------------------------------------------------------------


@njit(cache=True)
def _undo(st, incnt, tr_u, tr_v, tr_s, tr_len, pos):
    """Undo fixings on the trail down to length ``pos``; returns the new length."""
    while tr_len > pos:
        tr_len -= 1
        u = tr_u[tr_len]
        v = tr_v[tr_len]
        if tr_s[tr_len] == IN:
            incnt[u] -= 1
            incnt[v] -= 1
        st[u, v] = FREE
        st[v, u] = FREE
    return tr_len


@njit(cache=True)
def _push(st, incnt, tr_u, tr_v, tr_s, tr_len, u, v, s):
    st[u, v] = s
    st[v, u] = s
    tr_u[tr_len] = u
    tr_v[tr_len] = v
    tr_s[tr_len] = s
    if s == IN:
        incnt[u] += 1
        incnt[v] += 1
    return tr_len + 1


# ---------------------------------------------------------------------------
# DCMST (maximal = False): Lagrangian bound around a constrained Prim tree
# ---------------------------------------------------------------------------


@njit(cache=True)
def _dc_fix_in(st, incnt, tr_u, tr_v, tr_s, tr_len, u, v, d):
    """Force edge uv in; saturated endpoints get their other free edges forced out.

    Returns (new trail length, ok); ok is False when a degree cap is exceeded.
    """
    n = st.shape[0]
    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, u, v, IN)
    ok = True
    for x in (u, v):
        if incnt[x] > d:
            ok = False
        elif incnt[x] == d:
            for y in range(n):
                if y != x and st[x, y] == FREE:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, x, y, OUT)
    return tr_len, ok


@njit(cache=True)
def _prim(W, lam, st, parent, kcls, kw, intree):
    """Minimum spanning tree under fixings, weights ``W[u,v] + lam[u] + lam[v]``.

    Forced (IN) edges are preferred lexicographically, forbidden (OUT) edges are
    never used, so the tree is the cheapest one containing every IN edge whenever
    the IN edges are acyclic.  Returns (reduced tree weight, number of IN edges
    used, ok) where ok is False if the allowed graph is disconnected.
    """
    n = W.shape[0]
    for i in range(n):
        intree[i] = False
        kcls[i] = 2
        kw[i] = _INF
        parent[i] = -1
    intree[0] = True
    for u in range(1, n):
        s = st[0, u]
        if s != OUT:
            kcls[u] = 0 if s == IN else 1
            kw[u] = W[0, u] + lam[0] + lam[u]
            parent[u] = 0
    total = 0.0
    nin = 0
    for _ in range(n - 1):
        best = -1
        bc = 3
        bw = _INF
        for u in range(n):
            if not intree[u]:
                c = kcls[u]
                if c < bc or (c == bc and kw[u] < bw):
                    bc = c
                    bw = kw[u]
                    best = u
        if bc == 2:
            return total, nin, False
        v = best
        intree[v] = True
        total += bw
        if bc == 0:
            nin += 1
        lv = lam[v]
        for u in range(n):
            if not intree[u]:
                s = st[v, u]
                if s == OUT:
                    continue
                c = 0 if s == IN else 1
                wv = W[v, u] + lv + lam[u]
                if c < kcls[u] or (c == kcls[u] and wv < kw[u]):
                    kcls[u] = c
                    kw[u] = wv
                    parent[u] = v
    return total, nin, True


@njit(cache=True)
def capped_prim(Wm, d, start, parent):
    """Greedy degree-capped Prim tree on weights ``Wm`` grown from ``start``.

    Returns True on success (always for a complete graph with d >= 2).
    """
    n = Wm.shape[0]
    intree = np.zeros(n, dtype=np.bool_)
    deg = np.zeros(n, dtype=np.int64)
    key = np.full(n, _INF)
    link = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        parent[i] = -1
    intree[start] = True
    for u in range(n):
        if u != start:
            key[u] = Wm[start, u]
            link[u] = start
    for _ in range(n - 1):
        v = -1
        bw = _INF
        for u in range(n):
            if not intree[u] and link[u] >= 0 and key[u] < bw:
                bw = key[u]
                v = u
        if v < 0:
            return False
        p = link[v]
        parent[v] = p
        intree[v] = True
        deg[v] += 1
        deg[p] += 1
        if deg[p] >= d:
            for u in range(n):
                if not intree[u] and link[u] == p:
                    key[u] = _INF
                    link[u] = -1
                    for x in range(n):
                        if intree[x] and deg[x] < d and Wm[x, u] < key[u]:
                            key[u] = Wm[x, u]
                            link[u] = x
        if deg[v] < d:
            for u in range(n):
                if not intree[u] and Wm[v, u] < key[u]:
                    key[u] = Wm[v, u]
                    link[u] = v
    return True


@njit(cache=True)
def _root_tree(adj, deg, nbr, par, depth, pw, W):
    """BFS-root the tree given by neighbour lists at vertex 0."""
    n = adj.shape[0]
    for i in range(n):
        par[i] = -2
    order = np.empty(n, dtype=np.int64)
    order[0] = 0
    par[0] = -1
    depth[0] = 0
    pw[0] = 0.0
    head = 0
    tail = 1
    while head < tail:
        x = order[head]
        head += 1
        for k in range(deg[x]):
            y = nbr[x, k]
            if par[y] == -2:
                par[y] = x
                depth[y] = depth[x] + 1
                pw[y] = W[x, y]
                order[tail] = y
                tail += 1


@njit(cache=True)
def _remove_nbr(nbr, deg, x, y):
    for k in range(deg[x]):
        if nbr[x, k] == y:
            nbr[x, k] = nbr[x, deg[x] - 1]
            deg[x] -= 1
            return


@njit(cache=True)
def tree_local_search(W, d, parent, max_passes):
    """Edge-exchange local search for a degree-capped spanning tree.

    Adds a non-tree edge uv and removes the heaviest edge of the u-v tree path
    that keeps every degree <= d; repeats while this strictly lowers the cost.
    ``parent`` (tree as parent pointers) is rewritten in place.  Returns cost.
    """
    n = W.shape[0]
    adj = np.zeros((n, n), dtype=np.bool_)
    deg = np.zeros(n, dtype=np.int64)
    nbr = np.empty((n, n), dtype=np.int64)
    for v in range(n):
        p = parent[v]
        if p >= 0:
            adj[v, p] = True
            adj[p, v] = True
            nbr[v, deg[v]] = p
            deg[v] += 1
            nbr[p, deg[p]] = v
            deg[p] += 1
    par = np.empty(n, dtype=np.int64)
    depth = np.empty(n, dtype=np.int64)
    pw = np.empty(n, dtype=np.float64)
    tol = 1e-12
    for _ in range(max_passes):
        improved = False
        _root_tree(adj, deg, nbr, par, depth, pw, W)
        for u in range(n):
            for v in range(u + 1, n):
                if adj[u, v]:
                    continue
                wuv = W[u, v]
                cu = deg[u] >= d
                cv = deg[v] >= d
                if cu and cv:
                    continue
                # walk the path, remembering the best removable edge (child, parent)
                a = u
                b = v
                best_gain = tol * max(1.0, abs(wuv))
                best_c = -1
                first_a = True
                first_b = True
                while a != b:
                    if depth[a] >= depth[b]:
                        # edge (a, par[a]) on u's side
                        ok = True
                        if cu and not first_a:
                            ok = False
                        if cv:
                            # must be incident to v: only if par[a] == v and a is last
                            ok = ok and (par[a] == v and b == v)
                        if ok and pw[a] - wuv > best_gain:
                            best_gain = pw[a] - wuv
                            best_c = a
                        first_a = False
                        a = par[a]
                    else:
                        ok = True
                        if cv and not first_b:
                            ok = False
                        if cu:
                            ok = ok and (par[b] == u and a == u)
                        if ok and pw[b] - wuv > best_gain:
                            best_gain = pw[b] - wuv
                            best_c = b
                        first_b = False
                        b = par[b]
                if best_c >= 0:
                    c = best_c
                    p = par[c]
                    adj[c, p] = False
                    adj[p, c] = False
                    _remove_nbr(nbr, deg, c, p)
                    _remove_nbr(nbr, deg, p, c)
                    adj[u, v] = True
                    adj[v, u] = True
                    nbr[u, deg[u]] = v
                    deg[u] += 1
                    nbr[v, deg[v]] = u
                    deg[v] += 1
                    _root_tree(adj, deg, nbr, par, depth, pw, W)
                    improved = True
        if not improved:
            break
    _root_tree(adj, deg, nbr, par, depth, pw, W)
    cost = 0.0
    for v in range(n):
        parent[v] = par[v]
        if par[v] >= 0:
            cost += W[v, par[v]]
    return cost


@njit(cache=True)
def _tree_cost(W, parent):
    c = 0.0
    for v in range(W.shape[0]):
        if parent[v] >= 0:
            c += W[v, parent[v]]
    return c


@njit(cache=True)
def _tree_is_capped(parent, d, deg):
    n = parent.shape[0]
    for i in range(n):
        deg[i] = 0
    for v in range(n):
        p = parent[v]
        if p >= 0:
            deg[v] += 1
            deg[p] += 1
    for i in range(n):
        if deg[i] > d:
            return False
    return True


@njit(cache=True)
def path_local_search(W, order, max_passes):
    """2-opt and Or-opt (segments of 1-3 vertices) on an open Hamiltonian path.

    ``order`` (a permutation) is improved in place; returns the path cost.
    """
    n = order.shape[0]
    tol = 1e-12 * max(1.0, np.abs(W).max())
    for _ in range(max_passes):
        improved = False
        # 2-opt: reverse order[i+1 .. j]  (i = -1 reverses a prefix)
        for i in range(-1, n - 2):
            for j in range(i + 2, n):
                delta = 0.0
                if i >= 0:
                    delta += W[order[i], order[j]] - W[order[i], order[i + 1]]
                if j < n - 1:
                    delta += W[order[i + 1], order[j + 1]] - W[order[j], order[j + 1]]
                if delta < -tol:
                    a = i + 1
                    b = j
                    while a < b:
                        t = order[a]
                        order[a] = order[b]
                        order[b] = t
                        a += 1
                        b -= 1
                    improved = True
        # Or-opt: move segment order[i .. i+L-1] between positions q and q+1
        for seg in range(1, 4):
            i = 0
            while i + seg <= n:
                a = order[i]
                b = order[i + seg - 1]
                prv = order[i - 1] if i > 0 else -1
                nxt = order[i + seg] if i + seg < n else -1
                remove_gain = 0.0
                if prv >= 0:
                    remove_gain += W[prv, a]
                if nxt >= 0:
                    remove_gain += W[b, nxt]
                if prv >= 0 and nxt >= 0:
                    remove_gain -= W[prv, nxt]
                best_delta = -tol
                best_q = -2
                best_rev = False
                # insertion between order[q] and order[q+1] of the path without the segment
                for q in range(-1, n):
                    if q >= i - 1 and q <= i + seg - 1:
                        continue
                    if q >= n - 1 and q != n - 1:
                        continue
                    x = order[q] if q >= 0 else -1
                    y = order[q + 1] if q + 1 < n else -1
                    if q + 1 == i:
                        y = order[i + seg] if i + seg < n else -1
                    if y == a:
                        continue
                    for rev in (False, True):
                        s0 = b if rev else a
                        s1 = a if rev else b
                        add = 0.0
                        if x >= 0:
                            add += W[x, s0]
                        if y >= 0:
                            add += W[s1, y]
                        if x >= 0 and y >= 0:
                            add -= W[x, y]
                        delta = add - remove_gain
                        if delta < best_delta:
                            best_delta = delta
                            best_q = q
                            best_rev = rev
                if best_q > -2:
                    segv = order[i:i + seg].copy()
                    if best_rev:
                        segv = segv[::-1].copy()
                    rest = np.empty(n - seg, dtype=order.dtype)
                    k = 0
                    for t in range(n):
                        if t < i or t >= i + seg:
                            rest[k] = order[t]
                            k += 1
                    # position of x (= old order[best_q]) in rest
                    if best_q < 0:
                        ins = 0
                    else:
                        xv = order[best_q]
                        ins = 0
                        for t in range(n - seg):
                            if rest[t] == xv:
                                ins = t + 1
                                break
                    k = 0
                    for t in range(ins):
                        order[k] = rest[t]
                        k += 1
                    for t in range(seg):
                        order[k] = segv[t]
                        k += 1
                    for t in range(ins, n - seg):
                        order[k] = rest[t]
                        k += 1
                    improved = True
                i += 1
        if not improved:
            break
    c = 0.0
    for t in range(n - 1):
        c += W[order[t], order[t + 1]]
    return c


@njit(cache=True)
def _path_from_parent(parent, order):
    """Vertex order of a tree that is a path (all degrees <= 2)."""
    n = parent.shape[0]
    nbr = np.full((n, 2), -1, dtype=np.int64)
    deg = np.zeros(n, dtype=np.int64)
    for v in range(n):
        p = parent[v]
        if p >= 0:
            nbr[v, deg[v]] = p
            deg[v] += 1
            nbr[p, deg[p]] = v
            deg[p] += 1
    start = 0
    for v in range(n):
        if deg[v] <= 1:
            start = v
            break
    prev = -1
    cur = start
    for k in range(n):
        order[k] = cur
        nxt = nbr[cur, 0] if nbr[cur, 0] != prev else nbr[cur, 1]
        prev = cur
        cur = nxt


@njit(cache=True)
def _parent_from_path(order, parent):
    n = order.shape[0]
    parent[order[0]] = -1
    for k in range(1, n):
        parent[order[k]] = order[k - 1]


@njit(cache=True)
def improve_tree(W, d, parent):
    """Local search on a capped tree (path moves for d = 2). Returns the cost."""
    n = W.shape[0]
    if d == 2 and n >= 3:
        order = np.empty(n, dtype=np.int64)
        _path_from_parent(parent, order)
        c = path_local_search(W, order, 100)
        _parent_from_path(order, parent)
        return c
    return tree_local_search(W, d, parent, 100)


@njit(cache=True)
def dcmst_heuristic(W, d, lam, parent_out, n_starts, accept_ratio, ub, deadline):
    """Capped Prim on reduced weights ``W + lam_i + lam_j`` + local search on W.

    Local search is run only on constructions costing at most
    ``accept_ratio * ub``.  Starts after the first stop at ``deadline``
    (perf_counter seconds).  Returns the best cost found (inf if none).
    """
    n = W.shape[0]
    Wm = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Wm[i, j] = W[i, j] + lam[i] + lam[j]
    par = np.empty(n, dtype=np.int64)
    best = _INF
    step = max(1, n // max(1, n_starts))
    for s in range(0, n, step):
        if s > 0 and _now() > deadline:
            break
        if not capped_prim(Wm, d, s, par):
            continue
        c = _tree_cost(W, par)
        if c <= accept_ratio * min(ub, best):
            c = improve_tree(W, d, par)
        if c < best:
            best = c
            parent_out[:] = par
    return best


@njit(cache=True)
def _dc_subgradient(W, d, st, lam, iters, theta0, patience, integral, rel_tol,
                    parent, best_parent, best_lam, deg, g, kcls, kw, intree,
                    inc_parent, inc_cost, heur_every, n_in, deadline):
    """Subgradient ascent on the Lagrangian dual of the degree caps.

    Returns (best bound, outcome, incumbent cost) where outcome is 0 = open,
    1 = pruned/solved, 2 = infeasible.  ``best_lam``/``best_parent`` hold the
    multipliers and tree of the best bound.  The incumbent (``inc_parent``) is
    updated whenever a Lagrangian tree or the Lagrangian heuristic is better.
    """
    n = W.shape[0]
    best_L = -_INF
    theta = theta0
    noimp = 0
    hpar = np.empty(n, dtype=np.int64)
    for it in range(iters):
        if (it & 7) == 7 and _now() > deadline:
            break
        tw, nin, ok = _prim(W, lam, st, parent, kcls, kw, intree)
        if not ok or nin < n_in:
            return best_L, 2, inc_cost
        slam = 0.0
        for i in range(n):
            slam += lam[i]
        L = tw - d * slam
        for i in range(n):
            deg[i] = 0
        for v in range(n):
            p = parent[v]
            if p >= 0:
                deg[v] += 1
                deg[p] += 1
        if L > best_L + 1e-12 * max(1.0, abs(L)):
            best_L = L
            best_lam[:] = lam
            best_parent[:] = parent
            noimp = 0
        else:
            noimp += 1
            if noimp >= patience:
                theta *= 0.5
                noimp = 0
        feasible = True
        for i in range(n):
            if deg[i] > d:
                feasible = False
                break
        if feasible:
            c = _tree_cost(W, parent)
            if c < inc_cost:
                inc_cost = c
                inc_parent[:] = parent
        elif heur_every > 0 and it % heur_every == 0 and (it < 200 or it % (5 * heur_every) == 0):
            c = dcmst_heuristic(W, d, lam, hpar, 1, 1.05, inc_cost, deadline)
            if c < inc_cost:
                inc_cost = c
                inc_parent[:] = hpar
        lvl = _prune_level(inc_cost, integral, rel_tol)
        if best_L > lvl:
            return best_L, 1, inc_cost
        if feasible:
            # complementary slackness: bound equals the tree cost -> node solved
            c = _tree_cost(W, parent)
            if c - L <= 1e-9 * max(1.0, abs(c)):
                return best_L, 1, inc_cost
        nrm = 0.0
        for i in range(n):
            gi = deg[i] - d
            if lam[i] <= 0.0 and gi < 0:
                gi = 0
            g[i] = gi
            nrm += gi * gi
        if nrm == 0.0:
            break
        target = inc_cost if inc_cost < _INF else L + abs(L) * 0.1 + 1.0
        t = theta * (target - L) / nrm
        for i in range(n):
            lam[i] = max(0.0, lam[i] + t * g[i])
        if theta < 1e-4:
            break
    return best_L, 0, inc_cost


@njit(cache=True)
def _dc_reduced_cost_fixing(W, d, st, incnt, tr_u, tr_v, tr_s, tr_len, lam, parent, L,
                            lvl, fix_in):
    """Fix edges OUT/IN when forcing the opposite would lift the bound above ``lvl``.

    Uses the tree ``parent`` optimal for multipliers ``lam`` (bound ``L``).
    Returns (trail length, ok, number of fixings).
    """
    n = W.shape[0]
    nbr = np.empty((n, n), dtype=np.int64)
    deg = np.zeros(n, dtype=np.int64)
    for v in range(n):
        p = parent[v]
        if p >= 0:
            nbr[v, deg[v]] = p
            deg[v] += 1
            nbr[p, deg[p]] = v
            deg[p] += 1
    nfix = 0
    # path maxima of removable (non-forced) tree edges, one DFS per source
    mx = np.empty(n)
    stack = np.empty(n, dtype=np.int64)
    seen = np.empty(n, dtype=np.bool_)
    outs_u = np.empty(n * n, dtype=np.int64)
    outs_v = np.empty(n * n, dtype=np.int64)
    nout = 0
    for s in range(n):
        for i in range(n):
            seen[i] = False
        mx[s] = -_INF
        seen[s] = True
        top = 0
        stack[0] = s
        top = 1
        while top > 0:
            top -= 1
            x = stack[top]
            for k in range(deg[x]):
                y = nbr[x, k]
                if not seen[y]:
                    seen[y] = True
                    m = mx[x]
                    if st[x, y] != IN:
                        wv = W[x, y] + lam[x] + lam[y]
                        if wv > m:
                            m = wv
                    mx[y] = m
                    stack[top] = y
                    top += 1
        for t in range(s + 1, n):
            if st[s, t] == FREE and parent[t] != s and parent[s] != t:
                if L + (W[s, t] + lam[s] + lam[t]) - mx[t] > lvl:
                    outs_u[nout] = s
                    outs_v[nout] = t
                    nout += 1
    for k in range(nout):
        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, outs_u[k], outs_v[k], OUT)
        nfix += 1
    ok = True
    if fix_in:
        # subtree membership through a rooted order
        order = np.empty(n, dtype=np.int64)
        tin = np.empty(n, dtype=np.int64)
        tout = np.empty(n, dtype=np.int64)
        pos = np.empty(n, dtype=np.int64)  # vertex at DFS position
        # iterative DFS from root 0 over children
        cnt = 0
        top = 0
        stack[0] = 0
        top = 1
        for i in range(n):
            seen[i] = False
        while top > 0:
            top -= 1
            x = stack[top]
            seen[x] = True
            tin[x] = cnt
            pos[cnt] = x
            order[cnt] = x
            cnt += 1
            for k in range(deg[x]):
                y = nbr[x, k]
                if not seen[y] and parent[y] == x:
                    stack[top] = y
                    top += 1
        # tout: last DFS position within subtree, computed in reverse order
        size = np.ones(n, dtype=np.int64)
        for idx in range(n - 1, -1, -1):
            x = order[idx]
            p = parent[x]
            if p >= 0:
                size[p] += size[x]
        for x in range(n):
            tout[x] = tin[x] + size[x] - 1
        ins = np.empty(n, dtype=np.int64)
        nins = 0
        for c in range(n):
            p = parent[c]
            if p < 0 or st[c, p] != FREE:
                continue
            best = _INF
            for a in range(tin[c], tout[c] + 1):
                x = pos[a]
                for y in range(n):
                    if tin[y] >= tin[c] and tin[y] <= tout[c]:
                        continue
                    if (x == c and y == p) or st[x, y] == OUT:
                        continue
                    wv = W[x, y] + lam[x] + lam[y]
                    if wv < best:
                        best = wv
            if L - (W[c, p] + lam[c] + lam[p]) + best > lvl:
                ins[nins] = c
                nins += 1
        for k in range(nins):
            c = ins[k]
            p = parent[c]
            if st[c, p] == FREE:
                tr_len, ok1 = _dc_fix_in(st, incnt, tr_u, tr_v, tr_s, tr_len, c, p, d)
                nfix += 1
                if not ok1:
                    ok = False
                    break
            elif st[c, p] == OUT:
                ok = False
                break
    return tr_len, ok, nfix


@njit(cache=True)
def dcmst_search(W, d, integral, rel_tol, deadline, node_limit, inc_parent, inc_cost,
                 root_iters, node_iters, fix_in_max_n, node_theta=2.0, node_patience=5):
    """Exact depth-first branch-and-bound for the degree-constrained MST.

    Parameters
    ----------
    W : (n, n) float64, symmetric weights.
    d : degree cap.
    integral : all weights are integers (enables the ``ub - 1`` pruning rule).
    rel_tol : relative optimality tolerance for non-integral weights.
    deadline : absolute ``time.perf_counter()`` value at which to stop, s.
    node_limit : maximum number of branch-and-bound nodes.
    inc_parent : (n,) int64, a feasible tree (parent pointers), updated in place.
    inc_cost : its cost.

    Returns
    -------
    (incumbent cost, lower bound, nodes, status)
    """
    n = W.shape[0]
    st = np.zeros((n, n), dtype=np.int8)
    incnt = np.zeros(n, dtype=np.int64)
    tr_u = np.empty(n * n + 1, dtype=np.int64)
    tr_v = np.empty(n * n + 1, dtype=np.int64)
    tr_s = np.empty(n * n + 1, dtype=np.int8)
    tr_len = 0
    lam = np.zeros(n)
    parent = np.empty(n, dtype=np.int64)
    best_parent = np.empty(n, dtype=np.int64)
    best_lam = np.zeros(n)
    deg = np.zeros(n, dtype=np.int64)
    g = np.zeros(n)
    kcls = np.empty(n, dtype=np.int64)
    kw = np.empty(n)
    intree = np.empty(n, dtype=np.bool_)

    cap = 16
    fr_kind = np.empty(cap, dtype=np.int64)
    fr_v = np.empty(cap, dtype=np.int64)
    fr_k = np.empty(cap, dtype=np.int64)
    fr_r = np.empty(cap, dtype=np.int64)
    fr_next = np.empty(cap, dtype=np.int64)
    fr_trail = np.empty(cap, dtype=np.int64)
    fr_bound = np.empty(cap)
    fr_edges = np.empty((cap, n), dtype=np.int64)
    fr_lam = np.empty((cap, n))
    top = 0
    nodes = 0
    status = STATUS_OPTIMAL

    iters = root_iters
    theta0 = 2.0
    patience = 20
    heur_every = 5
    first = True
    while True:
        # ---------------- process the current node (state in st / lam) -------------
        nodes += 1
        n_in = 0
        for i in range(n):
            n_in += incnt[i]
        n_in //= 2
        bound = -_INF
        outcome = 0
        for _round in range(3):
            L, outcome, inc_cost = _dc_subgradient(
                W, d, st, lam, iters, theta0, patience, integral, rel_tol,
                parent, best_parent, best_lam, deg, g, kcls, kw, intree,
                inc_parent, inc_cost, heur_every, n_in, deadline)
            if L > bound:
                bound = L
            if outcome != 0:
                break
            lam[:] = best_lam
            lvl = _prune_level(inc_cost, integral, rel_tol)
            tr_len, ok, nfix = _dc_reduced_cost_fixing(
                W, d, st, incnt, tr_u, tr_v, tr_s, tr_len, lam, best_parent, L, lvl,
                n <= fix_in_max_n or first)
            if not ok:
                outcome = 2
                break
            n_in = 0
            for i in range(n):
                n_in += incnt[i]
            n_in //= 2
            # is the best tree still valid under the new fixings?
            valid = True
            for v in range(n):
                p = best_parent[v]
                if p >= 0 and st[v, p] == OUT:
                    valid = False
                    break
            if valid:
                break
            iters = node_iters
        if outcome == 0:
            # tree for branching: optimal for best multipliers under current fixings
            lam[:] = best_lam
            tw, nin, ok = _prim(W, lam, st, parent, kcls, kw, intree)
            if not ok or nin < n_in:
                outcome = 2
            else:
                slam = 0.0
                for i in range(n):
                    slam += lam[i]
                L2 = tw - d * slam
                if L2 > bound:
                    bound = L2
                if bound > _prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
        if outcome == 0:
            feasible = _tree_is_capped(parent, d, deg)
            if feasible:
                c = _tree_cost(W, parent)
                if c < inc_cost:
                    inc_cost = c
                    inc_parent[:] = parent
                if bound > _prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
        if first:
            first = False
            iters = node_iters
            theta0 = node_theta
            patience = node_patience
            heur_every = 0
            # global incumbent refresh with the root multipliers
            if outcome == 0:
                hpar = np.empty(n, dtype=np.int64)
                c = dcmst_heuristic(W, d, best_lam, hpar, n, 1.05, inc_cost, deadline)
                if c < inc_cost:
                    inc_cost = c
                    inc_parent[:] = hpar
                if bound > _prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
        if outcome == 0:
            # ---------------- branch: push a frame -----------------------------------
            if top == cap:
                cap2 = cap * 2
                a1 = np.empty(cap2, dtype=np.int64)
                a1[:cap] = fr_kind
                fr_kind = a1
                a2 = np.empty(cap2, dtype=np.int64)
                a2[:cap] = fr_v
                fr_v = a2
                a3 = np.empty(cap2, dtype=np.int64)
                a3[:cap] = fr_k
                fr_k = a3
                a4 = np.empty(cap2, dtype=np.int64)
                a4[:cap] = fr_r
                fr_r = a4
                a5 = np.empty(cap2, dtype=np.int64)
                a5[:cap] = fr_next
                fr_next = a5
                a6 = np.empty(cap2, dtype=np.int64)
                a6[:cap] = fr_trail
                fr_trail = a6
                a7 = np.empty(cap2)
                a7[:cap] = fr_bound
                fr_bound = a7
                a8 = np.empty((cap2, n), dtype=np.int64)
                a8[:cap] = fr_edges
                fr_edges = a8
                a9 = np.empty((cap2, n))
                a9[:cap] = fr_lam
                fr_lam = a9
                cap = cap2
            # most violated vertex
            bv = -1
            bex = 0
            for v in range(n):
                ex = deg[v] - d
                if ex > bex:
                    bex = ex
                    bv = v
            fr_trail[top] = tr_len
            fr_bound[top] = bound
            fr_lam[top, :] = best_lam
            fr_next[top] = 0
            if bv >= 0:
                # Volgenant: free tree edges at bv, cheapest reduced cost first
                k = 0
                for u in range(n):
                    if u != bv and (parent[u] == bv or parent[bv] == u) and st[bv, u] == FREE:
                        fr_edges[top, k] = u
                        k += 1
                # insertion sort by reduced weight (ascending)
                for a in range(1, k):
                    x = fr_edges[top, a]
                    wx = W[bv, x] + best_lam[x]
                    b = a - 1
                    while b >= 0 and W[bv, fr_edges[top, b]] + best_lam[fr_edges[top, b]] > wx:
                        fr_edges[top, b + 1] = fr_edges[top, b]
                        b -= 1
                    fr_edges[top, b + 1] = x
                fr_kind[top] = _KIND_UPPER
                fr_v[top] = bv
                fr_k[top] = k
                fr_r[top] = d - incnt[bv]
            else:
                # feasible tree without complementary slackness: binary branching
                # on the free tree edge with the largest reduced weight
                bu = -1
                bw = -_INF
                for v in range(n):
                    p = parent[v]
                    if p >= 0 and st[v, p] == FREE:
                        wv = W[v, p] + best_lam[v] + best_lam[p]
                        if wv > bw:
                            bw = wv
                            bu = v
                if bu < 0:
                    outcome = 1  # nothing left free: the tree is the only solution
                else:
                    fr_kind[top] = _KIND_EDGE
                    fr_v[top] = bu
                    fr_edges[top, 0] = parent[bu]
                    fr_k[top] = 1
                    fr_r[top] = 0
            if outcome == 0:
                top += 1
        # ---------------- select the next node ------------------------------------------
        found = False
        while top > 0:
            if node_limit > 0 and nodes >= node_limit:
                status = STATUS_NODE_LIMIT
                break
            if _now() > deadline:
                status = STATUS_TIME_LIMIT
                break
            f = top - 1
            kind = fr_kind[f]
            nch = fr_r[f] + 1 if kind == _KIND_UPPER else 2
            j = fr_next[f]
            if j >= nch:
                top -= 1
                continue
            fr_next[f] = j + 1
            if fr_bound[f] > _prune_level(inc_cost, integral, rel_tol):
                top -= 1
                continue
            tr_len = _undo(st, incnt, tr_u, tr_v, tr_s, tr_len, fr_trail[f])
            v = fr_v[f]
            ok = True
            if kind == _KIND_UPPER:
                r = fr_r[f]
                # explore the "keep the r cheapest, drop the rest" child first
                jj = r - j  # j = 0 -> child r (all r in, rest out)
                for i in range(min(jj, r)):
                    if st[v, fr_edges[f, i]] != FREE:
                        ok = False
                        break
                    tr_len, ok1 = _dc_fix_in(st, incnt, tr_u, tr_v, tr_s, tr_len, v,
                                             fr_edges[f, i], d)
                    if not ok1:
                        ok = False
                        break
                if ok and jj < r:
                    e = fr_edges[f, jj]
                    if st[v, e] == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                    else:
                        ok = False
                if ok and jj == r:
                    for u in range(n):
                        if u != v and st[v, u] == FREE:
                            tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, u, OUT)
            else:
                e = fr_edges[f, 0]
                if j == 0:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                else:
                    tr_len, ok = _dc_fix_in(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, d)
            if not ok:
                continue
            lam[:] = fr_lam[f]
            found = True
            break
        if not found:
            break
    if status == STATUS_OPTIMAL:
        lb = inc_cost
    else:
        lb = inc_cost
        for f in range(top):
            kind = fr_kind[f]
            nch = fr_r[f] + 1 if kind == _KIND_UPPER else 2
            if fr_next[f] < nch and fr_bound[f] < lb:
                lb = fr_bound[f]
    return inc_cost, lb, nodes, status


# ---------------------------------------------------------------------------
# maximal variant (eq 8 with its third constraint)
# ---------------------------------------------------------------------------
#
# Vertex status: UNK (undecided), SAT (degree exactly d), DEF (degree <= d - 1).
# In every feasible graph the DEF vertices are pairwise adjacent (a non-edge
# needs an endpoint at degree d), so there are at most d of them.

UNK = np.int8(0)
SAT = np.int8(1)
DEF = np.int8(2)


@njit(cache=True)
def _mx_undo(st, incnt, vst, tr_u, tr_v, tr_s, tr_len, pos):
    while tr_len > pos:
        tr_len -= 1
        u = tr_u[tr_len]
        v = tr_v[tr_len]
        if v < 0:
            vst[u] = UNK
            continue
        if tr_s[tr_len] == IN:
            incnt[u] -= 1
            incnt[v] -= 1
        st[u, v] = FREE
        st[v, u] = FREE
    return tr_len


@njit(cache=True)
def _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, s):
    vst[v] = s
    tr_u[tr_len] = v
    tr_v[tr_len] = -1
    tr_s[tr_len] = s
    return tr_len + 1


@njit(cache=True)
def _mx_propagate(st, incnt, vst, tr_u, tr_v, tr_s, tr_len, d, kmax):
    """Fixpoint of the degree / maximality implications.  Returns (trail, ok)."""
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
                tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, DEF)
                changed = True
                hi = d - 1
                if inv > hi:
                    return tr_len, False
            if vst[v] == UNK and inv == d:
                tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, SAT)
                changed = True
            if inv == hi and fr > 0:
                for u in range(n):
                    if u != v and st[v, u] == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, u, OUT)
                changed = True
                fr = 0
            if vst[v] == SAT:
                if inv + fr < d:
                    return tr_len, False
                if inv + fr == d and fr > 0:
                    for u in range(n):
                        if u != v and st[v, u] == FREE:
                            tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, u, IN)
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
                    tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, SAT)
                    changed = True
        for u in range(n):
            if vst[u] != DEF:
                continue
            for v in range(n):
                if v == u:
                    continue
                s = st[u, v]
                if vst[v] == DEF:
                    if s == OUT:
                        return tr_len, False
                    if s == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, u, v, IN)
                        changed = True
                elif s == OUT and vst[v] == UNK:
                    tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, SAT)
                    changed = True
    return tr_len, True


@njit(cache=True)
def _uf_find(uf, x):
    while uf[x] != x:
        uf[x] = uf[uf[x]]
        x = uf[x]
    return x


@njit(cache=True)
def _mx_structure(W, lam, st, eu, ev, m_lo, m_hi, xsel, deg, uf, wbuf):
    """Cheapest connected spanning subgraph with m_lo <= |E| <= m_hi under fixings.

    Weights ``W[u,v] + lam[u] + lam[v]``.  By the matroid greedy argument the
    optimum is: the IN edges, a cheapest forest completing them to a spanning
    connected graph, then the cheapest remaining free edges (enough to reach
    m_lo, plus every negative one up to m_hi).  Returns (weight, ok).
    """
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
            ru = _uf_find(uf, u)
            rv = _uf_find(uf, v)
            if ru != rv:
                uf[ru] = rv
                comps -= 1
        elif s == OUT:
            wbuf[e] = _INF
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
        ru = _uf_find(uf, u)
        rv = _uf_find(uf, v)
        if ru != rv:
            uf[ru] = rv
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
def _mx_correction(lam, vst, incnt, d, n_def_fixed, n_unk, kallowed, corr_sel):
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
        lo_k = max(1, k - 1)
        t = k - n_def_fixed
        for v in range(n):
            vals[v] = 0.0
            if vst[v] == UNK and lam[v] < 0.0:
                dd = d - max(lo_k, incnt[v])
                if dd > 0:
                    vals[v] = -lam[v] * dd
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
        for v in range(n):
            vals[v] = 0.0
            if vst[v] == UNK and lam[v] < 0.0:
                dd = d - max(lo_k, incnt[v])
                if dd > 0:
                    vals[v] = -lam[v] * dd
        idx = np.argsort(vals)
        for i in range(t):
            v = idx[n - 1 - i]
            if vals[v] > 0.0:
                corr_sel[v] = d - max(lo_k, incnt[v])
    return best


@njit(cache=True)
def _mx_node_m_range(vst, d, kallowed, minsum, maxsum):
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
def maximal_check(A, d):
    """Is the graph with adjacency ``A`` connected, capped at d and maximal?"""
    n = A.shape[0]
    deg = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(n):
            if A[i, j]:
                deg[i] += 1
    for i in range(n):
        if deg[i] > d:
            return False
    for i in range(n):
        if deg[i] < d:
            for j in range(i + 1, n):
                if deg[j] < d and not A[i, j]:
                    return False
    return _connected(A)


@njit(cache=True)
def _connected(A):
    n = A.shape[0]
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    seen[0] = True
    stack[0] = 0
    top = 1
    cnt = 1
    while top > 0:
        top -= 1
        x = stack[top]
        for y in range(n):
            if A[x, y] and not seen[y]:
                seen[y] = True
                cnt += 1
                stack[top] = y
                top += 1
    return cnt == n


@njit(cache=True)
def _edges_connected(eu, ev, m, n, uf):
    """Is the graph with edges (eu[k], ev[k]), k < m, on n vertices connected?"""
    for i in range(n):
        uf[i] = i
    comps = n
    for k in range(m):
        ru = _uf_find(uf, eu[k])
        rv = _uf_find(uf, ev[k])
        if ru != rv:
            uf[ru] = rv
            comps -= 1
    return comps == 1


@njit(cache=True)
def _components(A, comp):
    """Label connected components of adjacency ``A`` into ``comp``; returns the count."""
    n = A.shape[0]
    for i in range(n):
        comp[i] = -1
    stack = np.empty(n, dtype=np.int64)
    nc = 0
    for r in range(n):
        if comp[r] >= 0:
            continue
        comp[r] = nc
        stack[0] = r
        top = 1
        while top > 0:
            top -= 1
            x = stack[top]
            for y in range(n):
                if A[x, y] and comp[y] < 0:
                    comp[y] = nc
                    stack[top] = y
                    top += 1
        nc += 1
    return nc


@njit(cache=True)
def _graph_cost(W, A):
    n = W.shape[0]
    c = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            if A[i, j]:
                c += W[i, j]
    return c


@njit(cache=True)
def maximal_local_search(W, d, A, max_passes, deadline):
    """Local search keeping the graph connected, capped and maximal.

    Moves: (1) drop one edge and add one (only vertices below the cap after
    the drop can take the new edge), (2) degree-preserving 2-swaps
    ab, ce -> ac, be.  ``A`` is improved in place; returns its cost.
    """
    n = W.shape[0]
    deg = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(n):
            if A[i, j]:
                deg[i] += 1
    tol = 1e-12 * max(1.0, np.abs(W).max())
    cand = np.empty(n, dtype=np.int64)
    eu_ = np.empty(n * d, dtype=np.int64)
    ev_ = np.empty(n * d, dtype=np.int64)
    comp = np.empty(n, dtype=np.int64)
    uf = np.empty(n, dtype=np.int64)
    for _ in range(max_passes):
        if _now() > deadline:
            break
        improved = False
        # (1) 1-1 exchange
        for a in range(n):
            for b in range(a + 1, n):
                if not A[a, b]:
                    continue
                A[a, b] = False
                A[b, a] = False
                deg[a] -= 1
                deg[b] -= 1
                nc = 0
                for v in range(n):
                    if deg[v] < d:
                        cand[nc] = v
                        nc += 1
                best = W[a, b] - tol
                bc = -1
                be = -1
                ncomp = -1
                if nc <= d + 2:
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
                                    ncomp = _components(A, comp)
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
                if bc >= 0:
                    A[bc, be] = True
                    A[be, bc] = True
                    deg[bc] += 1
                    deg[be] += 1
                    improved = True
                else:
                    A[a, b] = True
                    A[b, a] = True
                    deg[a] += 1
                    deg[b] += 1
        # (2) degree-preserving 2-swaps ab, ce -> ac, be (or ae, bc) over edge pairs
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
                    A[a, b] = False
                    A[b, a] = False
                    A[x, y] = False
                    A[y, x] = False
                    A[a, x] = True
                    A[x, a] = True
                    A[b, y] = True
                    A[y, b] = True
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
                    A[a, x] = False
                    A[x, a] = False
                    A[b, y] = False
                    A[y, b] = False
                    A[a, b] = True
                    A[b, a] = True
                    A[x, y] = True
                    A[y, x] = True
        if not improved:
            break
    return _graph_cost(W, A)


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
            A[v, p] = True
            A[p, v] = True
            deg[v] += 1
            deg[p] += 1
    ne = n * (n - 1) // 2
    wv = np.empty(ne)
    eu = np.empty(ne, dtype=np.int64)
    ev = np.empty(ne, dtype=np.int64)
    k = 0
    for i in range(n):
        for j in range(i + 1, n):
            eu[k] = i
            ev[k] = j
            wv[k] = Wm[i, j]
            k += 1
    order = np.argsort(wv)
    for t in range(ne):
        e = order[t]
        u = eu[e]
        v = ev[e]
        if not A[u, v] and deg[u] < d and deg[v] < d:
            A[u, v] = True
            A[v, u] = True
            deg[u] += 1
            deg[v] += 1
    return True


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
    for i in range(n):
        for j in range(n):
            if A[i, j]:
                deg[i] += 1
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
        bs = -_INF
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
                    conn = _connected(A)
                    A[v, u] = True
                    A[u, v] = True
                    if not conn:
                        continue
                bs = sc
                bu = u
            if bu >= 0:
                break
        A[v, bu] = False
        A[bu, v] = False
        deg[v] -= 1
        deg[bu] -= 1
    # (2) reconnect
    comp = np.empty(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    for _ in range(n):
        for i in range(n):
            comp[i] = -1
        nc = 0
        for r in range(n):
            if comp[r] >= 0:
                continue
            comp[r] = nc
            stack[0] = r
            top = 1
            while top > 0:
                top -= 1
                x = stack[top]
                for y in range(n):
                    if A[x, y] and comp[y] < 0:
                        comp[y] = nc
                        stack[top] = y
                        top += 1
            nc += 1
        if nc == 1:
            break
        bi = -1
        bj = -1
        bw = _INF
        for i in range(n):
            if comp[i] != 0 or deg[i] >= d:
                continue
            for j in range(n):
                if comp[j] != 0 and deg[j] < d and W[i, j] < bw:
                    bw = W[i, j]
                    bi = i
                    bj = j
        if bi < 0:
            return _INF
        A[bi, bj] = True
        A[bj, bi] = True
        deg[bi] += 1
        deg[bj] += 1
    # (3) complete to maximal
    while True:
        bi = -1
        bj = -1
        bw = _INF
        for i in range(n):
            if deg[i] >= d:
                continue
            for j in range(i + 1, n):
                if deg[j] < d and not A[i, j] and W[i, j] < bw:
                    bw = W[i, j]
                    bi = i
                    bj = j
        if bi < 0:
            break
        A[bi, bj] = True
        A[bj, bi] = True
        deg[bi] += 1
        deg[bj] += 1
    if not maximal_check(A, d):
        return _INF
    return _graph_cost(W, A)


@njit(cache=True)
def maximal_heuristic(W, d, lam, A_out, n_starts, accept_ratio, ub, deadline):
    """Construction on reduced weights from several starts + local search on W."""
    n = W.shape[0]
    Wm = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Wm[i, j] = W[i, j] + lam[i] + lam[j]
    A = np.zeros((n, n), dtype=np.bool_)
    best = _INF
    step = max(1, n // max(1, n_starts))
    for s in range(0, n, step):
        if s > 0 and _now() > deadline:
            break
        if not maximal_construct(Wm, d, s, A):
            continue
        c = _graph_cost(W, A)
        if c <= accept_ratio * min(ub, best):
            c = maximal_local_search(W, d, A, 50, deadline)
        if c < best:
            best = c
            A_out[:, :] = A
    return best


@njit(cache=True)
def _mx_eval(W, lam, st, vst, incnt, eu, ev, d, kallowed, minsum, maxsum, xsel, deg, uf,
             wbuf, corr_sel, tvec):
    """One Lagrangian evaluation. Returns (L, ok)."""
    n = W.shape[0]
    m_lo, m_hi, ndef, nunk = _mx_node_m_range(vst, d, kallowed, minsum, maxsum)
    if m_hi < 0 or m_lo > m_hi:
        return -_INF, False
    tw, ok = _mx_structure(W, lam, st, eu, ev, m_lo, m_hi, xsel, deg, uf, wbuf)
    if not ok:
        return -_INF, False
    corr = _mx_correction(lam, vst, incnt, d, ndef, nunk, kallowed, corr_sel)
    s = 0.0
    for v in range(n):
        tvec[v] = d - 1 if vst[v] == DEF else d
        s += lam[v] * tvec[v]
    return tw - s - corr, True


@njit(cache=True)
def _mx_x_feasible(xsel, eu, ev, deg, d, n, A):
    """Build adjacency of the structure and test global feasibility (maximal)."""
    for i in range(n):
        for j in range(n):
            A[i, j] = False
    for e in range(eu.shape[0]):
        if xsel[e]:
            A[eu[e], ev[e]] = True
            A[ev[e], eu[e]] = True
    for v in range(n):
        if deg[v] > d:
            return False
    for i in range(n):
        if deg[i] < d:
            for j in range(i + 1, n):
                if deg[j] < d and not A[i, j]:
                    return False
    return True


@njit(cache=True)
def _mx_subgradient(W, d, st, vst, incnt, lam, eu, ev, kallowed, minsum, maxsum, iters,
                    theta0, patience, integral, rel_tol, best_lam, xsel, deg, uf, wbuf,
                    corr_sel, tvec, g, A, inc_A, inc_cost, heur_every, repair_every, deadline,
                    ls_ratio):
    """Subgradient ascent for the maximal-variant bound.

    Returns (best bound, outcome, incumbent cost); outcome 0 open, 1 pruned or
    solved, 2 infeasible.
    """
    n = W.shape[0]
    best_L = -_INF
    theta = theta0
    noimp = 0
    HA = np.zeros((n, n), dtype=np.bool_)
    last_repair = -_INF
    for it in range(iters):
        if (it & 7) == 7 and _now() > deadline:
            break
        L, ok = _mx_eval(W, lam, st, vst, incnt, eu, ev, d, kallowed, minsum, maxsum, xsel,
                         deg, uf, wbuf, corr_sel, tvec)
        if not ok:
            return best_L, 2, inc_cost
        if L > best_L + 1e-12 * max(1.0, abs(L)):
            best_L = L
            best_lam[:] = lam
            noimp = 0
        else:
            noimp += 1
            if noimp >= patience:
                theta *= 0.5
                noimp = 0
        feas = _mx_x_feasible(xsel, eu, ev, deg, d, n, A)
        c = _INF
        if feas:
            c = _graph_cost(W, A)
            if c < inc_cost:
                inc_cost = c
                inc_A[:, :] = A
        elif repair_every > 0 and it % repair_every == 0 and (
                it < 200 or it % (5 * repair_every) == 0):
            HA[:, :] = A
            ch = maximal_repair(W, d, HA)
            # repeated structures repair to the same graph: search it only once
            if ch < inc_cost * ls_ratio and ch != last_repair:
                last_repair = ch
                ch = maximal_local_search(W, d, HA, 50, deadline)
            if ch < inc_cost:
                inc_cost = ch
                inc_A[:, :] = HA
        if heur_every > 0 and it % heur_every == 0 and not feas and (
                it < 200 or it % (5 * heur_every) == 0):
            ch = maximal_heuristic(W, d, lam, HA, 1, 1.05, inc_cost, deadline)
            if ch < inc_cost:
                inc_cost = ch
                inc_A[:, :] = HA
        lvl = _prune_level(inc_cost, integral, rel_tol)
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
        target = inc_cost if inc_cost < _INF else L + abs(L) * 0.1 + 1.0
        t = theta * (target - L) / nrm
        for v in range(n):
            lv = lam[v] + t * g[v]
            if vst[v] == DEF and lv < 0.0:
                lv = 0.0
            lam[v] = lv
        if theta < 1e-4:
            break
    return best_L, 0, inc_cost


@njit(cache=True)
def maximal_search(W, d, integral, rel_tol, deadline, node_limit, inc_A, inc_cost,
                   kallowed, minsum, maxsum, root_iters, node_iters, status_first=True,
                   node_theta=2.0, node_patience=5, root_repair_every=1, ls_ratio=1.05):
    """Exact depth-first branch-and-bound for eq (8) with the maximality constraint.

    ``kallowed[k]`` says whether a feasible graph with exactly k vertices below
    the cap can exist; ``minsum[k]``/``maxsum[k]`` bound the degree sum of those
    k vertices.  ``inc_A`` (bool adjacency) holds a feasible graph of cost
    ``inc_cost`` and is updated in place.  Returns (cost, bound, nodes, status).
    """
    n = W.shape[0]
    ne = n * (n - 1) // 2
    eu = np.empty(ne, dtype=np.int64)
    ev = np.empty(ne, dtype=np.int64)
    k = 0
    for i in range(n):
        for j in range(i + 1, n):
            eu[k] = i
            ev[k] = j
            k += 1
    kmax = kallowed.shape[0] - 1
    while kmax > 0 and not kallowed[kmax]:
        kmax -= 1
    st = np.zeros((n, n), dtype=np.int8)
    vst = np.zeros(n, dtype=np.int8)
    incnt = np.zeros(n, dtype=np.int64)
    trcap = n * n + 2 * n + 4
    tr_u = np.empty(trcap, dtype=np.int64)
    tr_v = np.empty(trcap, dtype=np.int64)
    tr_s = np.empty(trcap, dtype=np.int8)
    tr_len = 0
    lam = np.zeros(n)
    best_lam = np.zeros(n)
    xsel = np.zeros(ne, dtype=np.bool_)
    deg = np.zeros(n, dtype=np.int64)
    uf = np.empty(n, dtype=np.int64)
    wbuf = np.empty(ne)
    corr_sel = np.zeros(n)
    tvec = np.zeros(n)
    g = np.zeros(n)
    A = np.zeros((n, n), dtype=np.bool_)

    cap = 16
    fr_kind = np.empty(cap, dtype=np.int64)
    fr_v = np.empty(cap, dtype=np.int64)
    fr_k = np.empty(cap, dtype=np.int64)
    fr_r = np.empty(cap, dtype=np.int64)
    fr_next = np.empty(cap, dtype=np.int64)
    fr_trail = np.empty(cap, dtype=np.int64)
    fr_bound = np.empty(cap)
    fr_edges = np.empty((cap, n), dtype=np.int64)
    fr_lam = np.empty((cap, n))
    top = 0
    nodes = 0
    status = STATUS_OPTIMAL

    tr_len, ok = _mx_propagate(st, incnt, vst, tr_u, tr_v, tr_s, tr_len, d, kmax)
    if not ok:
        return inc_cost, inc_cost, 0, STATUS_OPTIMAL

    iters = root_iters
    theta0 = 2.0
    patience = 20
    heur_every = 5
    repair_every = root_repair_every
    first = True
    while True:
        nodes += 1
        bound, outcome, inc_cost = _mx_subgradient(
            W, d, st, vst, incnt, lam, eu, ev, kallowed, minsum, maxsum, iters, theta0,
            patience, integral, rel_tol, best_lam, xsel, deg, uf, wbuf, corr_sel, tvec, g, A,
            inc_A, inc_cost, heur_every, repair_every, deadline, ls_ratio)
        if outcome == 0:
            lam[:] = best_lam
            L2, ok = _mx_eval(W, lam, st, vst, incnt, eu, ev, d, kallowed, minsum, maxsum,
                              xsel, deg, uf, wbuf, corr_sel, tvec)
            if not ok:
                outcome = 2
            else:
                if L2 > bound:
                    bound = L2
                feas = _mx_x_feasible(xsel, eu, ev, deg, d, n, A)
                if feas:
                    c = _graph_cost(W, A)
                    if c < inc_cost:
                        inc_cost = c
                        inc_A[:, :] = A
                else:
                    HA = A.copy()
                    c = maximal_repair(W, d, HA)
                    if c < inc_cost * ls_ratio:
                        c = maximal_local_search(W, d, HA, 50, deadline)
                    if c < inc_cost:
                        inc_cost = c
                        inc_A[:, :] = HA
                if bound > _prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
        if first:
            first = False
            iters = node_iters
            theta0 = node_theta
            patience = node_patience
            heur_every = 0
            repair_every = 0
            if outcome == 0:
                HA = np.zeros((n, n), dtype=np.bool_)
                c = maximal_heuristic(W, d, best_lam, HA, n, 1.05, inc_cost, deadline)
                if c < inc_cost:
                    inc_cost = c
                    inc_A[:, :] = HA
                if bound > _prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
                # the structure arrays must describe best_lam again
                lam[:] = best_lam
                _mx_eval(W, lam, st, vst, incnt, eu, ev, d, kallowed, minsum, maxsum,
                         xsel, deg, uf, wbuf, corr_sel, tvec)
                _mx_x_feasible(xsel, eu, ev, deg, d, n, A)
        if outcome == 0:
            if top == cap:
                cap2 = cap * 2
                a1 = np.empty(cap2, dtype=np.int64)
                a1[:cap] = fr_kind
                fr_kind = a1
                a2 = np.empty(cap2, dtype=np.int64)
                a2[:cap] = fr_v
                fr_v = a2
                a3 = np.empty(cap2, dtype=np.int64)
                a3[:cap] = fr_k
                fr_k = a3
                a4 = np.empty(cap2, dtype=np.int64)
                a4[:cap] = fr_r
                fr_r = a4
                a5 = np.empty(cap2, dtype=np.int64)
                a5[:cap] = fr_next
                fr_next = a5
                a6 = np.empty(cap2, dtype=np.int64)
                a6[:cap] = fr_trail
                fr_trail = a6
                a7 = np.empty(cap2)
                a7[:cap] = fr_bound
                fr_bound = a7
                a8 = np.empty((cap2, n), dtype=np.int64)
                a8[:cap] = fr_edges
                fr_edges = a8
                a9 = np.empty((cap2, n))
                a9[:cap] = fr_lam
                fr_lam = a9
                cap = cap2
            fr_trail[top] = tr_len
            fr_bound[top] = bound
            fr_lam[top, :] = best_lam
            fr_next[top] = 0
            kind = -1
            # rule 0: the bound leans on an undecided vertex staying below the cap
            bv = -1
            bc = 0.0
            for v in range(n):
                if vst[v] == UNK and corr_sel[v] > 0.0 and -best_lam[v] * corr_sel[v] > bc:
                    bc = -best_lam[v] * corr_sel[v]
                    bv = v
            if bv >= 0 and status_first:
                kind = _KIND_STATUS
                fr_v[top] = bv
                fr_k[top] = 0
                fr_r[top] = 0
            # rule 1: a vertex above its cap (d, or d - 1 when DEF)
            bv = -1
            bex = 0
            for v in range(n):
                hi = d - 1 if vst[v] == DEF else d
                ex = deg[v] - hi
                if ex > bex:
                    bex = ex
                    bv = v
            if bv >= 0 and kind < 0:
                kk = 0
                for u in range(n):
                    if u != bv and A[bv, u] and st[bv, u] == FREE:
                        fr_edges[top, kk] = u
                        kk += 1
                for a in range(1, kk):
                    x = fr_edges[top, a]
                    wx = W[bv, x] + best_lam[x]
                    b = a - 1
                    while b >= 0 and W[bv, fr_edges[top, b]] + best_lam[fr_edges[top, b]] > wx:
                        fr_edges[top, b + 1] = fr_edges[top, b]
                        b -= 1
                    fr_edges[top, b + 1] = x
                hi = d - 1 if vst[bv] == DEF else d
                kind = _KIND_UPPER
                fr_v[top] = bv
                fr_k[top] = kk
                fr_r[top] = hi - incnt[bv]
            if kind < 0:
                # rule 2: a SAT vertex below d -> chain over its free non-edges
                bv = -1
                bsh = 0
                for v in range(n):
                    if vst[v] == SAT and d - deg[v] > bsh:
                        bsh = d - deg[v]
                        bv = v
                if bv >= 0:
                    kk = 0
                    fr = 0
                    for u in range(n):
                        if u != bv and st[bv, u] == FREE:
                            fr += 1
                            if not A[bv, u]:
                                fr_edges[top, kk] = u
                                kk += 1
                    for a in range(1, kk):
                        x = fr_edges[top, a]
                        wx = W[bv, x] + best_lam[x]
                        b = a - 1
                        while b >= 0 and W[bv, fr_edges[top, b]] + best_lam[fr_edges[top, b]] > wx:
                            fr_edges[top, b + 1] = fr_edges[top, b]
                            b -= 1
                        fr_edges[top, b + 1] = x
                    need = d - incnt[bv]
                    kind = _KIND_LOWER
                    fr_v[top] = bv
                    fr_k[top] = min(kk, fr - need + 1)
                    fr_r[top] = 0
            if kind < 0:
                # rule 3: two vertices below the cap that are not adjacent
                bu = -1
                bw2 = -1
                bwv = _INF
                for u in range(n):
                    if deg[u] >= d:
                        continue
                    for v in range(u + 1, n):
                        if deg[v] < d and not A[u, v] and W[u, v] < bwv:
                            bwv = W[u, v]
                            bu = u
                            bw2 = v
                if bu >= 0:
                    # make u the vertex that is still UNK
                    if vst[bu] != UNK:
                        t = bu
                        bu = bw2
                        bw2 = t
                    kind = _KIND_PAIR
                    fr_v[top] = bu
                    fr_edges[top, 0] = bw2
                    fr_k[top] = 1
                    fr_r[top] = 1 if st[bu, bw2] == FREE else 0
            if kind < 0:
                # rule 4: feasible structure, bound not tight: branch on a free edge
                bu = -1
                bw2 = -1
                bwv = -_INF
                for e in range(ne):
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
                if bu >= 0:
                    kind = _KIND_EDGE
                    fr_v[top] = bu
                    fr_edges[top, 0] = bw2
                    fr_k[top] = 1
                    fr_r[top] = 0
            if kind >= 0:
                fr_kind[top] = kind
                top += 1
        # ---------------- select the next node ------------------------------------------
        found = False
        while top > 0:
            if node_limit > 0 and nodes >= node_limit:
                status = STATUS_NODE_LIMIT
                break
            if _now() > deadline:
                status = STATUS_TIME_LIMIT
                break
            f = top - 1
            kind = fr_kind[f]
            if kind == _KIND_UPPER:
                nch = fr_r[f] + 1
            elif kind == _KIND_LOWER:
                nch = fr_k[f]
            elif kind == _KIND_PAIR:
                nch = 3 if fr_r[f] == 1 else 2
            else:
                nch = 2
            j = fr_next[f]
            if j >= nch:
                top -= 1
                continue
            fr_next[f] = j + 1
            if fr_bound[f] > _prune_level(inc_cost, integral, rel_tol):
                top -= 1
                continue
            tr_len = _mx_undo(st, incnt, vst, tr_u, tr_v, tr_s, tr_len, fr_trail[f])
            v = fr_v[f]
            ok = True
            if kind == _KIND_UPPER:
                r = fr_r[f]
                jj = r - j
                for i in range(min(jj, r)):
                    if st[v, fr_edges[f, i]] != FREE:
                        ok = False
                        break
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, fr_edges[f, i], IN)
                if ok and jj < r:
                    e = fr_edges[f, jj]
                    if st[v, e] == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                    else:
                        ok = False
                if ok and jj == r:
                    for u in range(n):
                        if u != v and st[v, u] == FREE:
                            tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, u, OUT)
            elif kind == _KIND_LOWER:
                for i in range(j):
                    e = fr_edges[f, i]
                    if st[v, e] == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                e = fr_edges[f, j]
                if st[v, e] == FREE:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, IN)
                else:
                    ok = False
            elif kind == _KIND_STATUS:
                if vst[v] != UNK:
                    ok = False
                else:
                    tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, SAT if j == 0 else DEF)
            elif kind == _KIND_PAIR:
                e = fr_edges[f, 0]
                jj = j if fr_r[f] == 1 else j + 1
                if jj == 0:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, IN)
                else:
                    if st[v, e] == FREE:
                        tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                    if vst[v] != UNK:
                        ok = False
                    elif jj == 1:
                        tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, SAT)
                    else:
                        tr_len = _mx_setv(vst, tr_u, tr_v, tr_s, tr_len, v, DEF)
            else:
                e = fr_edges[f, 0]
                if j == 0:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, OUT)
                else:
                    tr_len = _push(st, incnt, tr_u, tr_v, tr_s, tr_len, v, e, IN)
            if ok:
                tr_len, ok = _mx_propagate(st, incnt, vst, tr_u, tr_v, tr_s, tr_len, d, kmax)
            if not ok:
                continue
            lam[:] = fr_lam[f]
            for i in range(n):
                if vst[i] == DEF and lam[i] < 0.0:
                    lam[i] = 0.0
            found = True
            break
        if not found:
            break
    lb = inc_cost
    if status != STATUS_OPTIMAL:
        for f in range(top):
            kind = fr_kind[f]
            if kind == _KIND_UPPER:
                nch = fr_r[f] + 1
            elif kind == _KIND_LOWER:
                nch = fr_k[f]
            elif kind == _KIND_PAIR:
                nch = 3 if fr_r[f] == 1 else 2
            else:
                nch = 2
            if fr_next[f] < nch and fr_bound[f] < lb:
                lb = fr_bound[f]
    return inc_cost, lb, nodes, status
