"""Degree-constrained MST (eq 8 without maximality) by branch-and-bound (numba, ``cache=True``).

Private module; :func:`dtrepro.topology.plan_topology` validates the inputs and calls
:func:`dcmst_heuristic` then :func:`dcmst_search`.

Bound: Lagrangian relaxation of the degree caps ``deg(v) <= d`` around a Prim MST under the
fixings, ``L(lam) = MST(W + lam_u + lam_v) - d sum(lam)``, maximised by subgradient ascent with
Polyak steps; multipliers warm-start from the parent node; reduced-cost edge fixing after each
ascent.  Branching: Volgenant's rule at the most violated vertex (keep r of its tree edges,
cheapest reduced cost first), or a binary split on one free tree edge when the Lagrangian tree
is feasible but the bound is not tight.  Incumbent: degree-capped Prim on the reduced weights
plus edge-exchange local search (2-opt / Or-opt on a Hamiltonian path for d = 2).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dtrepro._topology_frames import (
    FR_KIND,
    FREE,
    IN,
    INF,
    KIND_EDGE,
    KIND_UPPER,
    OUT,
    STATUS_OPTIMAL,
    apply_edge_child,
    apply_upper_child,
    count_in_edges,
    fix_in_saturating,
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
    sort_by_reduced_weight,
    track_dual,
)
from dtrepro._topology_graphs import (
    capped_prim,
    reduced_weights,
    tree_cost,
    tree_degrees,
    tree_neighbours,
)

# ---------------------------------------------------------------------------
# Lagrangian tree
# ---------------------------------------------------------------------------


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
        kw[i] = INF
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
        bw = INF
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
def _lagrangian_tree(W, d, lam, st, work):
    """The Prim tree for ``lam`` into ``work``'s parent; returns (L(lam), IN edges used, ok)."""
    parent, _bp, _bl, _deg, _g, kcls, kw, intree = work
    tw, nin, ok = _prim(W, lam, st, parent, kcls, kw, intree)
    slam = 0.0
    for i in range(W.shape[0]):
        slam += lam[i]
    return tw - d * slam, nin, ok


# ---------------------------------------------------------------------------
# incumbent: capped Prim + local search
# ---------------------------------------------------------------------------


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
def _best_exchange(W, d, u, v, deg, par, depth, pw):
    """Tree edge (c, par[c]) on the u-v path whose swap for uv saves the most under the cap.

    Returns c, or -1 when no swap saves more than a relative 1e-12.
    """
    tol = 1e-12
    wuv = W[u, v]
    cu = deg[u] >= d
    cv = deg[v] >= d
    a = u
    b = v
    best_gain = tol * max(1.0, abs(wuv))
    best_c = -1
    first_a = True
    first_b = True
    while a != b:
        if depth[a] >= depth[b]:
            # edge (a, par[a]) on u's side; with v at the cap it must be incident to v
            ok = not (cu and not first_a)
            if cv:
                ok = ok and (par[a] == v and b == v)
            if ok and pw[a] - wuv > best_gain:
                best_gain = pw[a] - wuv
                best_c = a
            first_a = False
            a = par[a]
        else:
            ok = not (cv and not first_b)
            if cu:
                ok = ok and (par[b] == u and a == u)
            if ok and pw[b] - wuv > best_gain:
                best_gain = pw[b] - wuv
                best_c = b
            first_b = False
            b = par[b]
    return best_c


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
    tree_neighbours(parent, nbr, deg)
    for v in range(n):
        p = parent[v]
        if p >= 0:
            adj[v, p] = True
            adj[p, v] = True
    par = np.empty(n, dtype=np.int64)
    depth = np.empty(n, dtype=np.int64)
    pw = np.empty(n, dtype=np.float64)
    for _ in range(max_passes):
        improved = False
        _root_tree(adj, deg, nbr, par, depth, pw, W)
        for u in range(n):
            for v in range(u + 1, n):
                if adj[u, v] or (deg[u] >= d and deg[v] >= d):
                    continue
                c = _best_exchange(W, d, u, v, deg, par, depth, pw)
                if c >= 0:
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
def _two_opt_pass(W, order, tol):
    """2-opt on an open path: reverse ``order[i+1 .. j]`` when it shortens the path."""
    n = order.shape[0]
    improved = False
    for i in range(-1, n - 2):  # i = -1 reverses a prefix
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
    return improved


@njit(cache=True)
def _best_insertion(W, order, i, seg, tol):
    """Cheapest place (q, reversed) to move the segment ``order[i .. i+seg-1]`` to.

    The segment goes between ``order[q]`` and ``order[q+1]`` of the path without it;
    returns (q, reversed), q = -2 when no move gains more than ``tol``.
    """
    n = order.shape[0]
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
    return best_q, best_rev


@njit(cache=True)
def _move_segment(order, i, seg, q, rev):
    """Move ``order[i .. i+seg-1]`` (reversed if ``rev``) after the old ``order[q]``."""
    n = order.shape[0]
    segv = order[i:i + seg].copy()
    if rev:
        segv = segv[::-1].copy()
    rest = np.empty(n - seg, dtype=order.dtype)
    k = 0
    for t in range(n):
        if t < i or t >= i + seg:
            rest[k] = order[t]
            k += 1
    ins = 0  # position of x (= old order[q]) in rest
    if q >= 0:
        xv = order[q]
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


@njit(cache=True)
def path_local_search(W, order, max_passes):
    """2-opt and Or-opt (segments of 1-3 vertices) on an open Hamiltonian path.

    ``order`` (a permutation) is improved in place; returns the path cost.
    """
    n = order.shape[0]
    tol = 1e-12 * max(1.0, np.abs(W).max())
    for _ in range(max_passes):
        improved = _two_opt_pass(W, order, tol)
        for seg in range(1, 4):
            i = 0
            while i + seg <= n:
                q, rev = _best_insertion(W, order, i, seg, tol)
                if q > -2:
                    _move_segment(order, i, seg, q, rev)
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
    tree_neighbours(parent, nbr, deg)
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
    Wm = reduced_weights(W, lam)
    par = np.empty(n, dtype=np.int64)
    best = INF
    step = max(1, n // max(1, n_starts))
    for s in range(0, n, step):
        if s > 0 and now() > deadline:
            break
        if not capped_prim(Wm, d, s, par):
            continue
        c = tree_cost(W, par)
        if c <= accept_ratio * min(ub, best):
            c = improve_tree(W, d, par)
        if c < best:
            best = c
            parent_out[:] = par
    return best


# ---------------------------------------------------------------------------
# bound: subgradient ascent and reduced-cost fixing
# ---------------------------------------------------------------------------


@njit(cache=True)
def _keep_if_better(parent, cost, inc_parent, inc_cost):
    """Copy tree ``parent`` of ``cost`` into the incumbent if it is cheaper; the incumbent
    cost."""
    if cost < inc_cost:
        inc_parent[:] = parent
        return cost
    return inc_cost


@njit(cache=True)
def _dc_subgradient(W, d, st, lam, work, iters, theta0, patience, integral, rel_tol,
                    inc_parent, inc_cost, heur_every, n_in, deadline):
    """Subgradient ascent on the Lagrangian dual of the degree caps.

    Returns (best bound, outcome, incumbent cost) where outcome is 0 = open,
    1 = pruned/solved, 2 = infeasible.  ``work``'s best_lam / best_parent hold the
    multipliers and tree of the best bound.  The incumbent (``inc_parent``) is
    updated whenever a Lagrangian tree or the Lagrangian heuristic is better.
    """
    parent, best_parent, best_lam, deg, g, _kcls, _kw, _intree = work
    n = W.shape[0]
    best_L = -INF
    theta = theta0
    noimp = 0
    hpar = np.empty(n, dtype=np.int64)
    for it in range(iters):
        if (it & 7) == 7 and now() > deadline:
            break
        L, nin, ok = _lagrangian_tree(W, d, lam, st, work)
        if not ok or nin < n_in:
            return best_L, 2, inc_cost
        tree_degrees(parent, deg)
        improved, best_L, theta, noimp = track_dual(L, best_L, theta, noimp, patience)
        if improved:
            best_lam[:] = lam
            best_parent[:] = parent
        feasible = True
        for i in range(n):
            if deg[i] > d:
                feasible = False
                break
        if feasible:
            inc_cost = _keep_if_better(parent, tree_cost(W, parent), inc_parent, inc_cost)
        elif heur_every > 0 and it % heur_every == 0 and (it < 200 or it % (5 * heur_every) == 0):
            c = dcmst_heuristic(W, d, lam, hpar, 1, 1.05, inc_cost, deadline)
            inc_cost = _keep_if_better(hpar, c, inc_parent, inc_cost)
        lvl = prune_level(inc_cost, integral, rel_tol)
        if best_L > lvl:
            return best_L, 1, inc_cost
        if feasible:
            # complementary slackness: bound equals the tree cost -> node solved
            c = tree_cost(W, parent)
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
        t = polyak_step(theta, inc_cost, L, nrm)
        for i in range(n):
            lam[i] = max(0.0, lam[i] + t * g[i])
        if theta < 1e-4:
            break
    return best_L, 0, inc_cost


@njit(cache=True)
def _fix_out_by_reduced_cost(W, trail, tr_len, lam, parent, nbr, deg, L, lvl):
    """Forbid free non-tree edges uv whose entry into the tree would lift L above ``lvl``.

    Entering uv removes the heaviest non-forced edge of the tree path u-v (its reduced
    weight: the path maximum, one DFS per source).  Returns (trail length, fixings).
    """
    st = trail[0]
    n = W.shape[0]
    mx = np.empty(n)
    stack = np.empty(n, dtype=np.int64)
    seen = np.empty(n, dtype=np.bool_)
    outs_u = np.empty(n * n, dtype=np.int64)
    outs_v = np.empty(n * n, dtype=np.int64)
    nout = 0
    for s in range(n):
        for i in range(n):
            seen[i] = False
        mx[s] = -INF
        seen[s] = True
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
        tr_len = push(trail, tr_len, outs_u[k], outs_v[k], OUT)
    return tr_len, nout


@njit(cache=True)
def _subtree_intervals(parent, nbr, deg, pos, tin, tout):
    """DFS from root 0: vertex ``pos[a]`` at position a; the subtree of x is
    ``pos[tin[x] .. tout[x]]``."""
    n = parent.shape[0]
    order = np.empty(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    seen = np.zeros(n, dtype=np.bool_)
    cnt = 0
    stack[0] = 0
    top = 1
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
    size = np.ones(n, dtype=np.int64)
    for idx in range(n - 1, -1, -1):
        x = order[idx]
        p = parent[x]
        if p >= 0:
            size[p] += size[x]
    for x in range(n):
        tout[x] = tin[x] + size[x] - 1


@njit(cache=True)
def _fix_in_by_reduced_cost(W, d, trail, tr_len, lam, parent, nbr, deg, L, lvl):
    """Force free tree edges in whose removal would lift L above ``lvl``.

    Removing (c, parent[c]) lets the cheapest edge across the cut of c's subtree in.
    Returns (trail length, ok, fixings); ok is False when a forced edge breaks a cap.
    """
    st = trail[0]
    n = W.shape[0]
    pos = np.empty(n, dtype=np.int64)
    tin = np.empty(n, dtype=np.int64)
    tout = np.empty(n, dtype=np.int64)
    _subtree_intervals(parent, nbr, deg, pos, tin, tout)
    ins = np.empty(n, dtype=np.int64)
    nins = 0
    for c in range(n):
        p = parent[c]
        if p < 0 or st[c, p] != FREE:
            continue
        best = INF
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
    nfix = 0
    for k in range(nins):
        c = ins[k]
        p = parent[c]
        if st[c, p] == FREE:
            tr_len, ok1 = fix_in_saturating(trail, tr_len, c, p, d)
            nfix += 1
            if not ok1:
                return tr_len, False, nfix
        elif st[c, p] == OUT:
            return tr_len, False, nfix
    return tr_len, True, nfix


@njit(cache=True)
def _reduced_cost_fixing(W, d, trail, tr_len, lam, parent, L, lvl, fix_in):
    """Fix edges OUT/IN when forcing the opposite would lift the bound above ``lvl``.

    Uses the tree ``parent`` optimal for multipliers ``lam`` (bound ``L``); IN fixing
    (the costlier half) only when ``fix_in``.  Returns (trail length, ok, number of fixings).
    """
    n = W.shape[0]
    nbr = np.empty((n, n), dtype=np.int64)
    deg = np.zeros(n, dtype=np.int64)
    tree_neighbours(parent, nbr, deg)
    tr_len, nfix = _fix_out_by_reduced_cost(W, trail, tr_len, lam, parent, nbr, deg, L, lvl)
    ok = True
    if fix_in:
        tr_len, ok, nfix_in = _fix_in_by_reduced_cost(W, d, trail, tr_len, lam, parent, nbr,
                                                      deg, L, lvl)
        nfix += nfix_in
    return tr_len, ok, nfix


# ---------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------


@njit(cache=True)
def _bound_node(W, d, trail, tr_len, lam, work, ascent, integral, rel_tol, inc_parent,
                inc_cost, deadline, node_iters, fix_in):
    """Lower-bound the current node: up to three ascents, each followed by edge fixing.

    ``ascent = (iters, theta0, patience, heur_every)``.  On return ``work`` holds the
    Lagrangian tree for the best multipliers (used to branch).  Returns (bound, outcome,
    incumbent cost, trail length); outcome 0 open, 1 pruned or solved, 2 infeasible.
    """
    st = trail[0]
    incnt = trail[1]
    parent, best_parent, best_lam, deg, _g, _kcls, _kw, _intree = work
    n = W.shape[0]
    iters, theta0, patience, heur_every = ascent
    n_in = count_in_edges(incnt)
    bound = -INF
    outcome = 0
    for _round in range(3):
        L, outcome, inc_cost = _dc_subgradient(
            W, d, st, lam, work, iters, theta0, patience, integral, rel_tol,
            inc_parent, inc_cost, heur_every, n_in, deadline)
        if L > bound:
            bound = L
        if outcome != 0:
            break
        lam[:] = best_lam
        lvl = prune_level(inc_cost, integral, rel_tol)
        tr_len, ok, _nfix = _reduced_cost_fixing(W, d, trail, tr_len, lam, best_parent, L, lvl,
                                                 fix_in)
        if not ok:
            return bound, 2, inc_cost, tr_len
        n_in = count_in_edges(incnt)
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
    if outcome != 0:
        return bound, outcome, inc_cost, tr_len
    # tree for branching: optimal for best multipliers under current fixings
    lam[:] = best_lam
    L2, nin, ok = _lagrangian_tree(W, d, lam, st, work)
    if not ok or nin < n_in:
        return bound, 2, inc_cost, tr_len
    if L2 > bound:
        bound = L2
    if bound > prune_level(inc_cost, integral, rel_tol):
        return bound, 1, inc_cost, tr_len
    tree_degrees(parent, deg)
    feasible = True
    for i in range(n):
        if deg[i] > d:
            feasible = False
    if feasible:
        inc_cost = _keep_if_better(parent, tree_cost(W, parent), inc_parent, inc_cost)
        if bound > prune_level(inc_cost, integral, rel_tol):
            outcome = 1
    return bound, outcome, inc_cost, tr_len


@njit(cache=True)
def _branch(W, d, trail, frames, top, work):
    """Fill frame ``top`` from the node's Lagrangian tree; False if nothing is left free.

    Volgenant at the most violated vertex, else a binary split on the free tree edge with
    the largest reduced weight.
    """
    st, incnt, _vst, _tu, _tv, _ts = trail
    parent, _bp, best_lam, deg, _g, _kcls, _kw, _intree = work
    row = frames[2][top]
    n = W.shape[0]
    bv = -1
    bex = 0
    for v in range(n):
        ex = deg[v] - d
        if ex > bex:
            bex = ex
            bv = v
    if bv >= 0:
        # Volgenant: free tree edges at bv, cheapest reduced cost first
        k = 0
        for u in range(n):
            if u != bv and (parent[u] == bv or parent[bv] == u) and st[bv, u] == FREE:
                row[k] = u
                k += 1
        sort_by_reduced_weight(W, best_lam, bv, row, k)
        set_frame(frames, top, KIND_UPPER, bv, k, d - incnt[bv])
        return True
    # feasible tree without complementary slackness: binary branching
    bu = -1
    bw = -INF
    for v in range(n):
        p = parent[v]
        if p >= 0 and st[v, p] == FREE:
            wv = W[v, p] + best_lam[v] + best_lam[p]
            if wv > bw:
                bw = wv
                bu = v
    if bu < 0:
        return False  # nothing left free: the tree is the only solution
    row[0] = parent[bu]
    set_frame(frames, top, KIND_EDGE, bu, 1, 0)
    return True


@njit(cache=True)
def _descend(trail, tr_len, frames, top, lam, d, nodes, node_limit, deadline, inc_cost,
             integral, rel_tol):
    """Move to the next open child (depth first).  Returns (found, top, trail, status)."""
    while True:
        top, j, tr_len, status = next_child(trail, tr_len, frames, top, nodes, node_limit,
                                            deadline, inc_cost, integral, rel_tol)
        if j < 0:
            return False, top, tr_len, status
        f = top - 1
        if frames[0][f, FR_KIND] == KIND_UPPER:
            tr_len, ok = apply_upper_child(trail, tr_len, frames, f, j, d, True)
        else:
            tr_len, ok = apply_edge_child(trail, tr_len, frames, f, j, d, True)
        if ok:
            lam[:] = frames[3][f]
            return True, top, tr_len, status


@njit(cache=True)
def dcmst_search(W, d, inc_parent, inc_cost, limits, tuning):
    """Exact depth-first branch-and-bound for the degree-constrained MST.

    Parameters
    ----------
    W : (n, n) float64, symmetric weights.
    d : degree cap.
    inc_parent : (n,) int64, a feasible tree (parent pointers), updated in place.
    inc_cost : its cost.
    limits : (integral, rel_tol, deadline, node_limit): all weights are integers (enables
        the ``ub - 1`` pruning rule), relative optimality tolerance otherwise, absolute
        ``time.perf_counter()`` value at which to stop (s), maximum number of nodes.
    tuning : (root_iters, node_iters, node_theta, node_patience, fix_in_max_n):
        subgradient iterations at the root / at every other node, Polyak scale and patience
        below the root (root: 2, 20), IN reduced-cost fixing below the root only for
        n <= fix_in_max_n.

    Returns
    -------
    (incumbent cost, lower bound, nodes, status)
    """
    integral, rel_tol, deadline, node_limit = limits
    root_iters, node_iters, node_theta, node_patience, fix_in_max_n = tuning
    n = W.shape[0]
    trail = new_trail(n, n * n + 1)
    tr_len = 0
    lam = np.zeros(n)
    work = (np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.zeros(n),
            np.zeros(n, dtype=np.int64), np.zeros(n), np.empty(n, dtype=np.int64),
            np.empty(n), np.empty(n, dtype=np.bool_))
    best_lam = work[2]
    frames = new_frames(n)
    top = 0
    nodes = 0
    status = STATUS_OPTIMAL
    ascent = (root_iters, 2.0, 20, 5)
    first = True
    while True:
        nodes += 1
        bound, outcome, inc_cost, tr_len = _bound_node(
            W, d, trail, tr_len, lam, work, ascent, integral, rel_tol, inc_parent, inc_cost,
            deadline, node_iters, n <= fix_in_max_n or first)
        if first:
            first = False
            ascent = (node_iters, node_theta, node_patience, 0)
            # global incumbent refresh with the root multipliers
            if outcome == 0:
                hpar = np.empty(n, dtype=np.int64)
                c = dcmst_heuristic(W, d, best_lam, hpar, n, 1.05, inc_cost, deadline)
                inc_cost = _keep_if_better(hpar, c, inc_parent, inc_cost)
                if bound > prune_level(inc_cost, integral, rel_tol):
                    outcome = 1
        if outcome == 0:
            frames = reserve_frame(frames, top)
            open_frame(frames, top, tr_len, bound, best_lam)
            if _branch(W, d, trail, frames, top, work):
                top += 1
        found, top, tr_len, status = _descend(trail, tr_len, frames, top, lam, d, nodes,
                                              node_limit, deadline, inc_cost, integral, rel_tol)
        if not found:
            break
    return inc_cost, search_lower_bound(frames, top, inc_cost, status), nodes, status
