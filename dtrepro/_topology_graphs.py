"""Graph primitives shared by the two eq (8) searches (numba, ``cache=True``).

Private module.  ``W`` is a dense symmetric ``float64`` (n, n) weight matrix with a zero
diagonal; a tree is given by parent pointers (``parent[root] = -1``), a graph by a boolean
adjacency matrix ``A``.  "Reduced" weights are ``W[u, v] + lam[u] + lam[v]`` for Lagrange
multipliers ``lam`` of the degree constraints.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dtrepro._topology_frames import INF


@njit(cache=True)
def reduced_weights(W, lam):
    """Dense matrix of the reduced weights ``W[i, j] + lam[i] + lam[j]``."""
    n = W.shape[0]
    Wm = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Wm[i, j] = W[i, j] + lam[i] + lam[j]
    return Wm


@njit(cache=True)
def tree_degrees(parent, deg):
    """Degrees of the tree ``parent`` into ``deg``."""
    n = parent.shape[0]
    for i in range(n):
        deg[i] = 0
    for v in range(n):
        p = parent[v]
        if p >= 0:
            deg[v] += 1
            deg[p] += 1


@njit(cache=True)
def tree_neighbours(parent, nbr, deg):
    """Neighbour lists ``nbr[v, :deg[v]]`` of the tree ``parent`` (``deg`` starts at 0)."""
    for v in range(parent.shape[0]):
        p = parent[v]
        if p >= 0:
            nbr[v, deg[v]] = p
            deg[v] += 1
            nbr[p, deg[p]] = v
            deg[p] += 1


@njit(cache=True)
def tree_cost(W, parent):
    """Weight of the tree ``parent``."""
    c = 0.0
    for v in range(W.shape[0]):
        if parent[v] >= 0:
            c += W[v, parent[v]]
    return c


@njit(cache=True)
def adjacency_degrees(A, deg):
    """Degrees of the graph ``A`` into ``deg``."""
    n = A.shape[0]
    for i in range(n):
        deg[i] = 0
        for j in range(n):
            if A[i, j]:
                deg[i] += 1


@njit(cache=True)
def graph_cost(W, A):
    """Weight of the graph ``A``."""
    n = W.shape[0]
    c = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            if A[i, j]:
                c += W[i, j]
    return c


@njit(cache=True)
def uf_find(uf, x):
    """Union-find root of x with path halving."""
    while uf[x] != x:
        uf[x] = uf[uf[x]]
        x = uf[x]
    return x


@njit(cache=True)
def uf_union(uf, u, v):
    """Merge the union-find sets of u and v; True if they were different."""
    ru = uf_find(uf, u)
    rv = uf_find(uf, v)
    if ru == rv:
        return False
    uf[ru] = rv
    return True


@njit(cache=True)
def edge_list(n):
    """Endpoints (eu, ev) of the n(n-1)/2 pairs i < j, in row order."""
    ne = n * (n - 1) // 2
    eu = np.empty(ne, dtype=np.int64)
    ev = np.empty(ne, dtype=np.int64)
    k = 0
    for i in range(n):
        for j in range(i + 1, n):
            eu[k] = i
            ev[k] = j
            k += 1
    return eu, ev


@njit(cache=True)
def components(A, comp):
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
def connected(A):
    """Is the graph ``A`` connected?"""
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
def capped_prim(Wm, d, start, parent):
    """Greedy degree-capped Prim tree on weights ``Wm`` grown from ``start``.

    Returns True on success (always for a complete graph with d >= 2).
    """
    n = Wm.shape[0]
    intree = np.zeros(n, dtype=np.bool_)
    deg = np.zeros(n, dtype=np.int64)
    key = np.full(n, INF)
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
        bw = INF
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
                    key[u] = INF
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
