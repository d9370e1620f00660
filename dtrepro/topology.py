"""Energy-efficient communication topology of the swarm, eq (8).

Eq (8) of the paper chooses the undirected communication graph G = (V, E) of the
N AUVs that minimises the total energy cost

    C_t = sum_{ij in E} mission_ij * dis_ij

subject to (i) every degree d_i <= d (the paper uses d = 3), (ii) G connected,
and (iii) *maximality*: if uv is not an edge then d_u = d or d_v = d.

This module owns the optimisation only: it receives a weight matrix
``w_ij = mission_ij * dis_ij`` (see :func:`weights_from_formation`) and knows
nothing about acoustic links or simulation.

Two problems are solved exactly by depth-first branch-and-bound:

* ``maximal=False`` - drop (iii): the degree-constrained minimum spanning tree
  (DCMST; with positive weights an optimal connected graph is a tree).  Bound:
  Lagrangian relaxation of the degree caps around a constrained Prim MST,
  subgradient ascent with Polyak steps, multipliers warm-started from the
  parent node, reduced-cost edge fixing, Volgenant branching at the most
  violated vertex; incumbent from a degree-capped Prim + edge-exchange (2-opt /
  Or-opt for d = 2) heuristic run on the Lagrangian reduced costs.
* ``maximal=True`` - eq (8) as written.  Vertices below the cap are pairwise
  adjacent (a non-edge needs an endpoint at degree d), so at most d of them
  exist and the graph is nearly d-regular (d = 2, N >= 4: a Hamiltonian cycle).
  Bound: Lagrangian relaxation of "degree = d" around the cheapest *connected
  spanning subgraph with m edges* (m in the range the degree count allows; a
  matroid, solved greedily: MST + cheapest extra edges), with a correction term
  for the <= d vertices that may stay below the cap; branching on degree
  excess, degree shortfall, or a non-adjacent pair of below-cap vertices.

The numerical kernels (numba, ``cache=True``) live in :mod:`dtrepro._topology_dcmst` and
:mod:`dtrepro._topology_maximal`, on the trail / frame stack / child selection they share in
:mod:`dtrepro._topology_frames` and the graph primitives of :mod:`dtrepro._topology_graphs`.
With a time or node limit the search returns the incumbent, ``optimal=False`` and the proven
lower bound, so ``gap`` is meaningful.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from numbers import Integral

import networkx as nx
import numpy as np

from dtrepro import _topology_dcmst as _dcmst
from dtrepro import _topology_maximal as _maximal
from dtrepro._topology_frames import STATUS_OPTIMAL

__all__ = [
    "InfeasibleTopologyError",
    "TopologyResult",
    "is_feasible",
    "maximal_degree_pattern",
    "parse_shrd",
    "plan_topology",
    "topology_cost",
    "weights_from_formation",
]

_TINY = 1e-300
# search tuning (not scenario settings): subgradient iterations at the root / below it, the
# Polyak scale and patience below the root, IN reduced-cost fixing below the root up to this N
_ROOT_ITERS = 3000
_NODE_ITERS = 40
_NODE_THETA = 2.0
_NODE_PATIENCE = 5
_FIX_IN_MAX_N = 40
# maximal variant: repair period of infeasible structures at the root, local search of repaired
# graphs within this ratio of the incumbent, branch on vertex status before degree excess
_ROOT_REPAIR_EVERY = 1
_LS_RATIO = 1.05
_STATUS_FIRST = True
_DCMST_TUNING = (_ROOT_ITERS, _NODE_ITERS, _NODE_THETA, _NODE_PATIENCE, _FIX_IN_MAX_N)
_MAXIMAL_TUNING = (_ROOT_ITERS, _NODE_ITERS, _NODE_THETA, _NODE_PATIENCE, _ROOT_REPAIR_EVERY,
                   _LS_RATIO, _STATUS_FIRST)


class InfeasibleTopologyError(ValueError):
    """No graph satisfies the constraints of eq (8) for the given N and cap."""


@dataclass(frozen=True)
class TopologyResult:
    """Outcome of :func:`plan_topology`.

    Attributes
    ----------
    edges : tuple of (int, int)
        Chosen communication links, 0-based, ``i < j``, sorted.
    cost : float
        Total weight ``C_t`` of ``edges`` (units of the weight matrix, e.g. bit*m).
    bound : float
        Best proven lower bound on the optimal cost (equals ``cost`` when
        ``optimal``).
    optimal : bool
        True when the search finished, i.e. ``cost`` is optimal (exactly for
        integer weights, to relative tolerance ``gap_rel_tol`` otherwise).
    nodes : int
        Branch-and-bound nodes explored (0 for closed-form cases).
    seconds : float
        Wall time of the call, s.
    cap : int
        Degree cap d.
    maximal : bool
        Whether eq (8)'s maximality constraint was imposed.
    """

    edges: tuple[tuple[int, int], ...]
    cost: float
    bound: float
    optimal: bool
    nodes: int
    seconds: float
    cap: int
    maximal: bool

    @property
    def gap(self) -> float:
        """Relative optimality gap ``(cost - bound) / max(cost, tiny)`` (0 when optimal)."""
        return max(0.0, (self.cost - self.bound) / max(abs(self.cost), _TINY))


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------


def _validate_weights(weights: np.ndarray) -> np.ndarray:
    w = np.asarray(weights, dtype=float)
    if w.ndim != 2 or w.shape[0] != w.shape[1]:
        raise ValueError(f"weights must be a square (N, N) matrix, got shape {w.shape}")
    n = w.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 vehicles to plan a topology, got N = {n}")
    off = ~np.eye(n, dtype=bool)
    if not np.all(np.isfinite(w[off])):
        raise ValueError("weights contain NaN or infinite off-diagonal entries")
    if np.any(w[off] < 0.0):
        raise ValueError("weights must be non-negative off the diagonal")
    scale = float(np.max(np.abs(w[off]))) if n > 1 else 0.0
    if np.any(np.abs(w - w.T)[off] > 1e-12 * max(scale, 1.0)):
        raise ValueError("weights must be symmetric (undirected links)")
    w = 0.5 * (w + w.T)
    np.fill_diagonal(w, 0.0)
    return np.ascontiguousarray(w)


def _validate_cap(cap: int) -> int:
    if isinstance(cap, bool) or not isinstance(cap, Integral):
        raise ValueError(f"cap must be an integer >= 1, got {cap!r}")
    if cap < 1:
        raise ValueError(f"cap must be >= 1, got {cap}")
    return int(cap)


def _normalise_edges(n: int, edges: Iterable[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
    out = set()
    for e in edges:
        i, j = (int(e[0]), int(e[1]))
        if i == j or not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"invalid edge {e!r} for N = {n}")
        out.add((min(i, j), max(i, j)))
    return tuple(sorted(out))


def topology_cost(weights: np.ndarray, edges: Iterable[tuple[int, int]]) -> float:
    """Total cost ``C_t = sum_{ij in E} w_ij`` of an edge set, eq (8) objective.

    Parameters
    ----------
    weights : (N, N) array
        Symmetric link weights ``w_ij = mission_ij * dis_ij``.
    edges : iterable of (int, int)
        Undirected 0-based edges; duplicates are counted once.

    Returns
    -------
    float
        The cost in the units of ``weights``.
    """
    w = np.asarray(weights, dtype=float)
    es = _normalise_edges(w.shape[0], edges)
    return float(sum(w[i, j] for i, j in es))


def is_feasible(n: int, edges: Iterable[tuple[int, int]], cap: int, maximal: bool) -> bool:
    """Does an edge set satisfy the constraints of eq (8)?

    Parameters
    ----------
    n : int
        Number of vehicles N.
    edges : iterable of (int, int)
        Undirected 0-based edges.
    cap : int
        Degree cap d (constraint d_i <= d).
    maximal : bool
        Also require eq (8)'s third constraint: every non-edge uv has
        ``d_u == d`` or ``d_v == d``.

    Returns
    -------
    bool
        True if the graph is connected, every degree is <= cap and (when
        ``maximal``) it is edge-maximal under the cap.
    """
    es = _normalise_edges(n, edges)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(es)
    if n == 0 or not nx.is_connected(g):
        return False
    deg = dict(g.degree())
    if max(deg.values()) > cap:
        return False
    if maximal:
        low = [v for v in range(n) if deg[v] < cap]
        for a in range(len(low)):
            for b in range(a + 1, len(low)):
                if not g.has_edge(low[a], low[b]):
                    return False
    return True


def weights_from_formation(offsets_m: np.ndarray, mission_bits: np.ndarray | float) -> np.ndarray:
    """Link weights ``w_ij = mission_ij * ||p_j - p_i||`` of eq (8).

    Parameters
    ----------
    offsets_m : (N, 3) array
        Positions of the AUVs in the desired formation (or at planning time), m.
    mission_bits : (N, N) array or float
        Data volume exchanged per synchronisation between i and j, bits; a
        scalar means the same volume on every pair.  Must be symmetric, >= 0.

    Returns
    -------
    (N, N) ndarray
        Symmetric weights in bit*m with a zero diagonal.
    """
    p = np.asarray(offsets_m, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"offsets_m must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("offsets_m contains NaN or infinite values")
    n = p.shape[0]
    dist = np.linalg.norm(p[None, :, :] - p[:, None, :], axis=2)
    mission = np.asarray(mission_bits, dtype=float)
    if mission.ndim == 0:
        mission = np.full((n, n), float(mission))
    if mission.shape != (n, n):
        raise ValueError(f"mission_bits must be a scalar or ({n}, {n}), got {mission.shape}")
    if not np.all(np.isfinite(mission)) or np.any(mission < 0):
        raise ValueError("mission_bits must be finite and non-negative")
    if not np.allclose(mission, mission.T, rtol=1e-12, atol=0.0):
        raise ValueError("mission_bits must be symmetric")
    w = mission * dist
    np.fill_diagonal(w, 0.0)
    return w


def parse_shrd(text: str) -> np.ndarray:
    """Parse an SHRD DCMST instance (strict lower triangle, row order).

    Parameters
    ----------
    text : str
        Whitespace-separated integers ``c[i][j]`` for i in 0..n-1, j < i.

    Returns
    -------
    (n, n) ndarray
        Symmetric cost matrix with a zero diagonal.
    """
    vals = np.array(text.split(), dtype=float)
    n = int(round((1.0 + math.sqrt(1.0 + 8.0 * vals.size)) / 2.0))
    if n * (n - 1) // 2 != vals.size:
        raise ValueError(f"{vals.size} numbers do not form a strict lower triangle")
    w = np.zeros((n, n))
    rows, cols = np.tril_indices(n, -1)
    w[rows, cols] = vals
    return w + w.T


def maximal_degree_pattern(n: int, cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which numbers k of below-cap vertices can a maximal graph have?

    In a connected, capped, maximal graph (eq 8) the vertices of degree < d form
    a clique S, |S| = k <= d.  Each has degree in [max(1, k-1), d-1]; when
    N > k the clique must touch the rest (degree sum over S >= k(k-1) + 1); and
    the total degree ``d (N - k) + sum_S deg`` is even.

    Returns
    -------
    allowed : (d+1,) bool
        Necessary conditions hold for k below-cap vertices.
    minsum, maxsum : (d+1,) int64
        Bounds on the degree sum over S for each allowed k.
    """
    d = cap
    allowed = np.zeros(d + 1, dtype=np.bool_)
    minsum = np.zeros(d + 1, dtype=np.int64)
    maxsum = np.zeros(d + 1, dtype=np.int64)
    for k in range(0, min(d, n) + 1):
        if k == 0:
            lo = hi = 0
        else:
            each = max(1, k - 1)
            if each > d - 1:
                continue
            lo = k * each
            hi = k * (d - 1)
            if n > k:
                lo = max(lo, k * (k - 1) + 1)
        if (d * (n - k) + lo) % 2:
            lo += 1
        if (d * (n - k) + hi) % 2:
            hi -= 1
        if lo <= hi:
            allowed[k] = True
            minsum[k] = lo
            maxsum[k] = hi
    return allowed, minsum, maxsum


# ---------------------------------------------------------------------------
# the planner
# ---------------------------------------------------------------------------


def _edges_from_parent(parent: np.ndarray) -> tuple[tuple[int, int], ...]:
    es = [(min(v, int(p)), max(v, int(p))) for v, p in enumerate(parent) if p >= 0]
    return tuple(sorted(es))


def _edges_from_adjacency(adj: np.ndarray) -> tuple[tuple[int, int], ...]:
    i, j = np.nonzero(np.triu(adj, 1))
    return tuple(sorted(zip(i.tolist(), j.tolist(), strict=True)))


def _is_integral(w: np.ndarray) -> bool:
    return bool(np.all(w == np.round(w)) and np.max(np.abs(w)) < 2.0**50)


def plan_topology(
    weights: np.ndarray,
    *,
    cap: int,
    maximal: bool,
    time_limit_s: float,
    node_limit: int = 10_000_000,
    gap_rel_tol: float = 1e-9,
) -> TopologyResult:
    """Minimum-energy communication topology of eq (8) by branch-and-bound.

    ``cap``, ``maximal`` and ``time_limit_s`` have no default here: the
    scenario's ``topology`` section (:class:`dtrepro.config.TopologyConfig`)
    is their one source (the stage passes them; so do the CLI and the tests).

    Parameters
    ----------
    weights : (N, N) array
        Symmetric, finite, non-negative link weights ``w_ij = mission_ij *
        dis_ij`` (bit*m); the diagonal is ignored.
    cap : int
        Degree cap d of eq (8) (``d_i <= d``).
    maximal : bool
        Impose eq (8)'s third constraint (every non-edge has an endpoint at
        degree d).  False gives the degree-constrained MST.
    time_limit_s : float
        Wall-clock budget of the search, s.  On expiry the incumbent is
        returned with ``optimal=False`` and its gap.
    node_limit : int, default 10_000_000
        Maximum number of branch-and-bound nodes.
    gap_rel_tol : float, default 1e-9
        Relative optimality gap at which a subtree is pruned, for non-integer
        weights (integer weights are solved exactly).

    Returns
    -------
    TopologyResult
        Edges, cost, proven bound, optimality flag, nodes, wall time.

    Raises
    ------
    ValueError
        Malformed input: non-square, N < 2, NaN/inf, negative or asymmetric
        weights, cap < 1, non-positive limits.
    InfeasibleTopologyError
        No feasible graph exists (cap 1 with N > 2).
    """
    t_start = time.perf_counter()
    w = _validate_weights(weights)
    d = _validate_cap(cap)
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
    if isinstance(node_limit, bool) or not isinstance(node_limit, Integral) or node_limit < 1:
        raise ValueError(f"node_limit must be a positive integer, got {node_limit!r}")
    if not 0 <= gap_rel_tol < 1:
        raise ValueError(f"gap_rel_tol must be in [0, 1), got {gap_rel_tol}")
    n = w.shape[0]
    maximal = bool(maximal)
    if d == 1 and n > 2:
        raise InfeasibleTopologyError(
            f"cap 1 admits no connected graph on N = {n} > 2 vehicles")

    def finish(edges, cost, bound, optimal, nodes):
        edges = tuple(edges)
        if not is_feasible(n, edges, d, maximal):  # pragma: no cover - internal guard
            raise RuntimeError("planner produced an infeasible topology (bug)")
        return TopologyResult(edges=edges, cost=float(cost),
                              bound=float(cost if optimal else min(bound, cost)),
                              optimal=bool(optimal), nodes=int(nodes),
                              seconds=time.perf_counter() - t_start, cap=d, maximal=maximal)

    if n == 2:
        return finish(((0, 1),), w[0, 1], w[0, 1], True, 0)
    if maximal and n <= d + 1:
        # every missing edge would have two endpoints below the cap: only K_N
        es = tuple((i, j) for i in range(n) for j in range(i + 1, n))
        c = topology_cost(w, es)
        return finish(es, c, c, True, 0)

    integral = _is_integral(w)
    deadline = t_start + float(time_limit_s)
    limits = (integral, float(gap_rel_tol), deadline, int(node_limit))
    if maximal:
        adj = np.zeros((n, n), dtype=np.bool_)
        c0 = _maximal.maximal_heuristic(w, d, np.zeros(n), adj, min(n, 8), 1.05, np.inf,
                                        deadline)
        cost, lb, nodes, status = _maximal.maximal_search(
            w, d, adj, c0, maximal_degree_pattern(n, d), limits, _MAXIMAL_TUNING)
        edges = _edges_from_adjacency(adj)
    else:
        parent = np.empty(n, dtype=np.int64)
        c0 = _dcmst.dcmst_heuristic(w, d, np.zeros(n), parent, 1, 1.05, np.inf, deadline)
        cost, lb, nodes, status = _dcmst.dcmst_search(w, d, parent, c0, limits, _DCMST_TUNING)
        edges = _edges_from_parent(parent)
    cost = topology_cost(w, edges)
    optimal = status == STATUS_OPTIMAL
    if integral and not optimal:
        lb = math.ceil(lb - 1e-6)
    return finish(edges, cost, lb, optimal, nodes)
