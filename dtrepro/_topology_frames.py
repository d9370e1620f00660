"""Search skeleton shared by the two eq (8) branch-and-bound searches (numba, ``cache=True``).

Private module.  Both :func:`dtrepro._topology_dcmst.dcmst_search` (maximal off) and
:func:`dtrepro._topology_maximal.maximal_search` (eq 8 as written) are depth-first
branch-and-bound searches built from the same three pieces, which live here:

* the **trail** of fixings: a tuple ``trail = (st, incnt, vst, tr_u, tr_v, tr_s)`` with the
  symmetric edge status matrix ``st`` (``int8``: ``FREE`` undecided, ``IN`` forced into the
  graph, ``OUT`` forbidden), the number of IN edges at every vertex ``incnt``, the vertex
  status ``vst`` (maximal variant only: ``UNK``, ``SAT`` degree exactly d, ``DEF`` degree
  <= d - 1; all ``UNK`` in the DCMST search) and three arrays recording every fixing in order
  (a vertex-status entry has ``tr_v = -1``), so that the search can undo back to any
  ancestor.  Its length ``tr_len`` travels separately (a scalar);
* the **frame stack**: one branching frame per tree level, a tuple
  ``frames = (fr_int, fr_bound, fr_edges, fr_lam)`` with the integer fields of frame f in
  ``fr_int[f, FR_*]``, its node bound, its candidate edges and its multipliers; memory is
  O(depth * n) and grows by doubling;
* the **child selection**: pop exhausted or pruned frames, stop at the node or time limit,
  undo to the frame's trail position; each search then applies its own child.

``prune_level(ub)`` is the value a lower bound must *exceed* for a subtree to be discarded:
``ub - 1 + 1e-6`` for integer weights (no better integer cost exists), ``ub - rel_tol * |ub|``
otherwise.

Numba caches each function by the stamp of its own source file only; the topology kernel
modules therefore share one cache stamp (:mod:`dtrepro._topology_cache`), so editing this
file also recompiles the searches that inline it.
"""

from __future__ import annotations

import time

import numba
import numpy as np
from numba import njit

from dtrepro import _topology_cache  # noqa: F401  (registers the shared cache stamp first)

# edge status
FREE = np.int8(0)
IN = np.int8(1)
OUT = np.int8(2)

# vertex status (maximal variant)
UNK = np.int8(0)
SAT = np.int8(1)
DEF = np.int8(2)

# search outcome codes
STATUS_OPTIMAL = 0
STATUS_NODE_LIMIT = 1
STATUS_TIME_LIMIT = 2

# frame (branching) kinds
KIND_UPPER = 0  # Volgenant branching at a vertex above its degree cap
KIND_EDGE = 1  # binary branching on one edge: OUT, then IN
KIND_LOWER = 2  # chain branching at a vertex below its required degree
KIND_PAIR = 3  # two deficient non-adjacent vertices (maximal variant)
KIND_STATUS = 4  # decide whether an undecided vertex ends at the cap (maximal variant)

# columns of the integer frame fields fr_int[f, :]
FR_KIND = 0  # one of KIND_*
FR_V = 1  # branching vertex
FR_K = 2  # number of candidate edges (or children, KIND_LOWER)
FR_R = 3  # edges still to choose (KIND_UPPER); 1 if the pair edge is free (KIND_PAIR)
FR_NEXT = 4  # next child to explore
FR_TRAIL = 5  # trail length at the frame's node
_FR_FIELDS = 6

INITIAL_FRAMES = 16

INF = np.inf


@njit(cache=True)
def now() -> float:
    """``time.perf_counter()`` from compiled code, s."""
    with numba.objmode(t="float64"):
        t = time.perf_counter()
    return t


@njit(cache=True)
def prune_level(ub: float, integral: bool, rel_tol: float) -> float:
    """The value a lower bound must exceed to prune against incumbent cost ``ub``."""
    if ub == INF:
        return INF
    if integral:
        return ub - 1.0 + 1e-6
    return ub - rel_tol * max(abs(ub), 1e-300)


# ---------------------------------------------------------------------------
# trail of fixings
# ---------------------------------------------------------------------------


@njit(cache=True)
def new_trail(n, capacity):
    """Empty trail for n vertices with room for ``capacity`` fixings."""
    return (np.zeros((n, n), dtype=np.int8), np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int8), np.empty(capacity, dtype=np.int64),
            np.empty(capacity, dtype=np.int64), np.empty(capacity, dtype=np.int8))


@njit(cache=True)
def push(trail, tr_len, u, v, s):
    """Fix edge uv to status ``s`` (IN or OUT); returns the new trail length."""
    st, incnt, _vst, tr_u, tr_v, tr_s = trail
    st[u, v] = s
    st[v, u] = s
    tr_u[tr_len] = u
    tr_v[tr_len] = v
    tr_s[tr_len] = s
    if s == IN:
        incnt[u] += 1
        incnt[v] += 1
    return tr_len + 1


@njit(cache=True)
def set_vertex(trail, tr_len, v, s):
    """Fix the status of vertex v to ``s`` (SAT or DEF); returns the new trail length."""
    _st, _incnt, vst, tr_u, tr_v, tr_s = trail
    vst[v] = s
    tr_u[tr_len] = v
    tr_v[tr_len] = -1
    tr_s[tr_len] = s
    return tr_len + 1


@njit(cache=True)
def undo(trail, tr_len, pos):
    """Undo fixings down to trail length ``pos``; returns the new length."""
    st, incnt, vst, tr_u, tr_v, tr_s = trail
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
def fix_in_saturating(trail, tr_len, u, v, d):
    """Force edge uv in; saturated endpoints get their other free edges forced out.

    Returns (new trail length, ok); ok is False when a degree cap is exceeded.
    """
    st = trail[0]
    incnt = trail[1]
    n = st.shape[0]
    tr_len = push(trail, tr_len, u, v, IN)
    ok = True
    for x in (u, v):
        if incnt[x] > d:
            ok = False
        elif incnt[x] == d:
            for y in range(n):
                if y != x and st[x, y] == FREE:
                    tr_len = push(trail, tr_len, x, y, OUT)
    return tr_len, ok


@njit(cache=True)
def fix_in(trail, tr_len, u, v, d, saturate):
    """Force edge uv in: :func:`fix_in_saturating` when ``saturate``, else a plain push."""
    if saturate:
        return fix_in_saturating(trail, tr_len, u, v, d)
    return push(trail, tr_len, u, v, IN), True


@njit(cache=True)
def forbid_free_edges(trail, tr_len, v):
    """Force every free edge at v out; returns the new trail length."""
    st = trail[0]
    for u in range(st.shape[0]):
        if u != v and st[v, u] == FREE:
            tr_len = push(trail, tr_len, v, u, OUT)
    return tr_len


@njit(cache=True)
def count_in_edges(incnt):
    """Number of IN edges (half the sum of the IN degrees)."""
    n_in = 0
    for i in range(incnt.shape[0]):
        n_in += incnt[i]
    return n_in // 2


# ---------------------------------------------------------------------------
# frame stack
# ---------------------------------------------------------------------------


@njit(cache=True)
def new_frames(n):
    """Empty frame stack for n vertices."""
    return (np.empty((INITIAL_FRAMES, _FR_FIELDS), dtype=np.int64), np.empty(INITIAL_FRAMES),
            np.empty((INITIAL_FRAMES, n), dtype=np.int64), np.empty((INITIAL_FRAMES, n)))


@njit(cache=True)
def reserve_frame(frames, top):
    """The frame stack with room for frame ``top`` (doubled when full)."""
    fr_int, fr_bound, fr_edges, fr_lam = frames
    cap = fr_bound.shape[0]
    if top < cap:
        return frames
    cap2 = cap * 2
    a_int = np.empty((cap2, _FR_FIELDS), dtype=np.int64)
    a_int[:cap] = fr_int
    a_bound = np.empty(cap2)
    a_bound[:cap] = fr_bound
    a_edges = np.empty((cap2, fr_edges.shape[1]), dtype=np.int64)
    a_edges[:cap] = fr_edges
    a_lam = np.empty((cap2, fr_lam.shape[1]))
    a_lam[:cap] = fr_lam
    return a_int, a_bound, a_edges, a_lam


@njit(cache=True)
def open_frame(frames, top, tr_len, bound, lam):
    """Start frame ``top`` at the current node: its trail position, bound and multipliers."""
    fr_int, fr_bound, _fr_edges, fr_lam = frames
    fr_int[top, FR_TRAIL] = tr_len
    fr_bound[top] = bound
    fr_lam[top, :] = lam
    fr_int[top, FR_NEXT] = 0


@njit(cache=True)
def set_frame(frames, top, kind, v, k, r):
    """Set the branching kind and integer fields of frame ``top``."""
    fr_int = frames[0]
    fr_int[top, FR_KIND] = kind
    fr_int[top, FR_V] = v
    fr_int[top, FR_K] = k
    fr_int[top, FR_R] = r


@njit(cache=True)
def sort_by_reduced_weight(W, lam, v, row, k):
    """Insertion sort of ``row[:k]`` by ``W[v, x] + lam[x]``, ascending (stable)."""
    for a in range(1, k):
        x = row[a]
        wx = W[v, x] + lam[x]
        b = a - 1
        while b >= 0 and W[v, row[b]] + lam[row[b]] > wx:
            row[b + 1] = row[b]
            b -= 1
        row[b + 1] = x


@njit(cache=True)
def child_count(fr_int, f):
    """Number of children of frame f."""
    kind = fr_int[f, FR_KIND]
    if kind == KIND_UPPER:
        return fr_int[f, FR_R] + 1
    if kind == KIND_LOWER:
        return fr_int[f, FR_K]
    if kind == KIND_PAIR:
        return 3 if fr_int[f, FR_R] == 1 else 2
    return 2


@njit(cache=True)
def next_child(trail, tr_len, frames, top, nodes, node_limit, deadline, inc_cost, integral,
               rel_tol):
    """Advance to the next child worth exploring, depth first, and undo to its frame's node.

    Pops exhausted frames and frames whose bound no longer beats the incumbent.  Returns
    (top, j, trail length, status): the child j (>= 0) of frame ``top - 1`` to fix next, or
    j = -1 with ``top = 0`` when the search is complete, or with a limit status (``top``
    then holds the open frames).
    """
    fr_int, fr_bound, _fr_edges, _fr_lam = frames
    while top > 0:
        if node_limit > 0 and nodes >= node_limit:
            return top, -1, tr_len, STATUS_NODE_LIMIT
        if now() > deadline:
            return top, -1, tr_len, STATUS_TIME_LIMIT
        f = top - 1
        j = fr_int[f, FR_NEXT]
        if j >= child_count(fr_int, f):
            top -= 1
            continue
        fr_int[f, FR_NEXT] = j + 1
        if fr_bound[f] > prune_level(inc_cost, integral, rel_tol):
            top -= 1
            continue
        return top, j, undo(trail, tr_len, fr_int[f, FR_TRAIL]), STATUS_OPTIMAL
    return top, -1, tr_len, STATUS_OPTIMAL


@njit(cache=True)
def search_lower_bound(frames, top, inc_cost, status):
    """Proven lower bound: the incumbent cost when the search completed, else the least
    bound of a frame with children left (and at most the incumbent cost)."""
    fr_int, fr_bound, _fr_edges, _fr_lam = frames
    lb = inc_cost
    if status == STATUS_OPTIMAL:
        return lb
    for f in range(top):
        if fr_int[f, FR_NEXT] < child_count(fr_int, f) and fr_bound[f] < lb:
            lb = fr_bound[f]
    return lb


@njit(cache=True)
def apply_upper_child(trail, tr_len, frames, f, j, d, saturate):
    """Child j of a Volgenant frame at v: keep ``r - j`` of the sorted edges, drop the next.

    Child 0 keeps the r cheapest candidates and forbids every other free edge at v.  IN
    fixings saturate their endpoints when ``saturate`` (DCMST).  Returns (trail, ok).
    """
    st = trail[0]
    fr_int = frames[0]
    row = frames[2][f]
    v = fr_int[f, FR_V]
    r = fr_int[f, FR_R]
    jj = r - j  # j = 0 -> child r (all r in, rest out)
    ok = True
    for i in range(min(jj, r)):
        if st[v, row[i]] != FREE:
            ok = False
            break
        tr_len, ok1 = fix_in(trail, tr_len, v, row[i], d, saturate)
        if not ok1:
            ok = False
            break
    if ok and jj < r:
        e = row[jj]
        if st[v, e] == FREE:
            tr_len = push(trail, tr_len, v, e, OUT)
        else:
            ok = False
    if ok and jj == r:
        tr_len = forbid_free_edges(trail, tr_len, v)
    return tr_len, ok


@njit(cache=True)
def apply_edge_child(trail, tr_len, frames, f, j, d, saturate):
    """Child j of a binary edge frame: 0 forbids the edge, 1 forces it in."""
    v = frames[0][f, FR_V]
    e = frames[2][f, 0]
    if j == 0:
        return push(trail, tr_len, v, e, OUT), True
    return fix_in(trail, tr_len, v, e, d, saturate)


# ---------------------------------------------------------------------------
# subgradient ascent on a Lagrangian dual (both searches)
# ---------------------------------------------------------------------------


@njit(cache=True)
def track_dual(L, best_L, theta, noimp, patience):
    """Record the dual value L; halve the step scale ``theta`` after ``patience`` misses.

    Returns (improved, best_L, theta, noimp); improved means L beats best_L by a relative
    1e-12.
    """
    if L > best_L + 1e-12 * max(1.0, abs(L)):
        return True, L, theta, 0
    noimp += 1
    if noimp >= patience:
        return False, best_L, theta * 0.5, 0
    return False, best_L, theta, noimp


@njit(cache=True)
def polyak_step(theta, inc_cost, L, nrm):
    """Polyak step length ``theta (target - L) / ||g||^2``; the target is the incumbent cost
    (or ``L + 0.1 |L| + 1`` before there is one)."""
    target = inc_cost if inc_cost < INF else L + abs(L) * 0.1 + 1.0
    return theta * (target - L) / nrm
