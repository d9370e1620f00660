"""Known-answer tests for the eq (8) topology planner (dtrepro.topology).

Oracles, all independent of the planner's code:
* brute force over every edge subset (N <= 6, maximal on and off);
* every spanning tree via Pruefer sequences (N <= 8, maximal off);
* a single-commodity-flow MILP on HiGHS (``scipy.optimize.milp``), with binary
  "at cap" indicators for the maximal variant;
* the published SHRD optima (tests/data/dcmst/README.md).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from dtrepro.config import TopologyConfig
from dtrepro.topology import (
    InfeasibleTopologyError,
    TopologyResult,
    is_feasible,
    maximal_degree_pattern,
    parse_shrd,
    plan_topology,
    topology_cost,
    weights_from_formation,
)

SHRD_DIR = Path(__file__).resolve().parent / "data" / "dcmst"
# instance -> optimum for d = 2, 3, 4 (tests/data/dcmst/README.md)
SHRD_OPT = {
    "shrd150": (895, 582, 430),
    "shrd159": (904, 597, 430),
    "shrd200": (1679, 1088, 802),
    "shrd209": (1698, 1092, 799),
    "shrd258": (2703, 1745, 1276),
    "shrd259": (2714, 1756, 1292),
    "shrd300": (3992, 2592, 1905),
    "shrd309": (3990, 2585, 1898),
}


# the planner has no default budget: the scenario's topology section is its one source
TIME_LIMIT_S = 60.0


def plan(w: np.ndarray, cap: int, maximal: bool, **limits) -> TopologyResult:
    """:func:`plan_topology` with the tests' time budget unless ``limits`` give one."""
    limits.setdefault("time_limit_s", TIME_LIMIT_S)
    return plan_topology(w, cap=cap, maximal=maximal, **limits)


@pytest.fixture(scope="module", autouse=True)
def compiled_planner():
    """Compile the planner's numba code once before any timed test (``cache=True`` is empty on a
    fresh clone): a test's time budget then measures the search, not a first compilation on a
    loaded machine (a fresh-clone CI run once spent its 60 s compiling, nodes = 1)."""
    w = np.array([[0.0, 1.0, 2.0, 3.0], [1.0, 0.0, 1.5, 2.5], [2.0, 1.5, 0.0, 1.0],
                  [3.0, 2.5, 1.0, 0.0]])
    for cap in (2, 3):
        for maximal in (False, True):
            for weights in (w, w + 0.25):  # integral and fractional weights
                plan_topology(weights, cap=cap, maximal=maximal, time_limit_s=600.0)


def read_shrd(path: Path) -> np.ndarray:
    """SHRD instance file -> symmetric cost matrix (test-side file I/O)."""
    return parse_shrd(Path(path).read_text())


def random_weights(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    if kind == "int":
        w = rng.integers(1, 60, size=(n, n)).astype(float)
    elif kind == "euclid":
        p = rng.random((n, 3)) * 10.0
        return np.linalg.norm(p[:, None] - p[None], axis=2)
    else:
        w = rng.random((n, n)) + 0.01
    w = np.triu(w, 1)
    return w + w.T


# ---------------------------------------------------------------------------
# oracles
# ---------------------------------------------------------------------------


def brute_force(w: np.ndarray, cap: int, maximal: bool) -> float:
    """Cheapest feasible edge subset by enumerating all 2^(N(N-1)/2) subsets."""
    n = w.shape[0]
    pairs = list(itertools.combinations(range(n), 2))
    m = len(pairs)
    masks = np.arange(1 << m, dtype=np.int64)
    bits = ((masks[:, None] >> np.arange(m)) & 1).astype(np.int64)
    inc = np.zeros((m, n), dtype=np.int64)
    for k, (i, j) in enumerate(pairs):
        inc[k, i] = inc[k, j] = 1
    deg = bits @ inc
    ok = (deg <= cap).all(axis=1) & (bits.sum(axis=1) >= n - 1)
    if maximal:
        for k, (i, j) in enumerate(pairs):
            ok &= (bits[:, k] == 1) | (deg[:, i] == cap) | (deg[:, j] == cap)
    cost = bits @ np.array([w[i, j] for i, j in pairs])
    cand = np.nonzero(ok)[0]
    for idx in cand[np.argsort(cost[cand], kind="stable")]:
        g = nx.Graph()
        g.add_nodes_from(range(n))
        g.add_edges_from(p for k, p in enumerate(pairs) if bits[idx, k])
        if nx.is_connected(g):
            return float(cost[idx])
    return float("inf")


def prufer_dcmst(w: np.ndarray, cap: int) -> float:
    """Cheapest spanning tree with degrees <= cap over all Pruefer sequences."""
    n = w.shape[0]
    codes = np.arange(n ** (n - 2), dtype=np.int64)
    seq = (codes[:, None] // n ** np.arange(n - 2)) % n
    deg = np.ones((codes.size, n), dtype=np.int64)
    for i in range(n - 2):
        np.add.at(deg, (np.arange(codes.size), seq[:, i]), 1)
    keep = (deg <= cap).all(axis=1)
    seq, deg = seq[keep], deg[keep]
    rows = np.arange(seq.shape[0])
    cost = np.zeros(seq.shape[0])
    for i in range(n - 2):
        leaf = np.argmax(deg == 1, axis=1)  # smallest current leaf
        cost += w[leaf, seq[:, i]]
        deg[rows, leaf] -= 1
        deg[rows, seq[:, i]] -= 1
    last = np.nonzero(deg == 1)[1].reshape(-1, 2)
    cost += w[last[:, 0], last[:, 1]]
    return float(cost.min())


def milp_oracle(w: np.ndarray, cap: int, maximal: bool) -> float:
    """Single-commodity-flow MILP on HiGHS; maximality via 'at cap' binaries.

    Variables: x_e (edge used), a_v (vertex at cap, maximal only), f_uv, f_vu
    (flow from vertex 0 shipping one unit to every other vertex, f <= (N-1) x).
    Maximality: x_uv + a_u + a_v >= 1 and deg(v) >= cap * a_v (deg <= cap).
    """
    n = w.shape[0]
    iu, ju = np.triu_indices(n, 1)
    ne = iu.size
    na = n if maximal else 0
    off = ne + na
    nv = off + 2 * ne
    c = np.zeros(nv)
    c[:ne] = w[iu, ju]
    deg = sp.lil_matrix((n, nv))
    for e, (i, j) in enumerate(zip(iu, ju, strict=True)):
        deg[i, e] = deg[j, e] = 1
    cons = [LinearConstraint(deg.tocsr(), 1, cap)]
    if maximal:
        at_cap = deg.copy()
        for v in range(n):
            at_cap[v, ne + v] = -cap
        cons.append(LinearConstraint(at_cap.tocsr(), 0, np.inf))
        pair = sp.lil_matrix((ne, nv))
        for e, (i, j) in enumerate(zip(iu, ju, strict=True)):
            pair[e, e] = pair[e, ne + i] = pair[e, ne + j] = 1
        cons.append(LinearConstraint(pair.tocsr(), 1, np.inf))
    else:
        row = np.zeros((1, nv))
        row[0, :ne] = 1
        cons.append(LinearConstraint(row, n - 1, n - 1))
    flow = sp.lil_matrix((n, nv))
    link = sp.lil_matrix((2 * ne, nv))
    for e, (i, j) in enumerate(zip(iu, ju, strict=True)):
        flow[i, off + 2 * e] -= 1
        flow[j, off + 2 * e] += 1
        flow[j, off + 2 * e + 1] -= 1
        flow[i, off + 2 * e + 1] += 1
        link[2 * e, off + 2 * e] = 1
        link[2 * e, e] = -(n - 1)
        link[2 * e + 1, off + 2 * e + 1] = 1
        link[2 * e + 1, e] = -(n - 1)
    demand = np.ones(n)
    demand[0] = -(n - 1)
    cons.append(LinearConstraint(flow.tocsr(), demand, demand))
    cons.append(LinearConstraint(link.tocsr(), -np.inf, 0))
    integrality = np.zeros(nv)
    integrality[:off] = 1
    upper = np.ones(nv)
    upper[off:] = n - 1
    res = milp(c, constraints=cons, integrality=integrality, bounds=Bounds(0, upper),
               options={"mip_rel_gap": 1e-9})
    assert res.success, res.message
    return float(res.fun)


def assert_valid(res: TopologyResult, w: np.ndarray, cap: int, maximal: bool) -> None:
    n = w.shape[0]
    assert is_feasible(n, res.edges, cap, maximal)
    assert all(i < j for i, j in res.edges)
    assert list(res.edges) == sorted(res.edges)
    assert res.cost == pytest.approx(topology_cost(w, res.edges), rel=1e-12, abs=1e-12)
    assert res.bound <= res.cost + 1e-9 * max(1.0, res.cost)
    assert np.isfinite(res.gap) and res.gap >= 0.0
    assert res.cap == cap and res.maximal == maximal
    if res.optimal:
        assert res.gap == 0.0
    # independent check with networkx
    g = nx.Graph(list(res.edges))
    assert g.number_of_nodes() == n and nx.is_connected(g)
    assert max(dict(g.degree()).values()) <= cap


# ---------------------------------------------------------------------------
# exactness against the oracles
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("maximal", [False, True])
@pytest.mark.parametrize("n", [3, 4, 5, 6])
def test_brute_force_all_edge_subsets(n: int, maximal: bool) -> None:
    rng = np.random.default_rng(100 + 10 * n + maximal)
    for cap in (2, 3, 4):
        for kind in ("int", "float", "euclid"):
            w = random_weights(rng, n, kind)
            res = plan(w, cap, maximal)
            assert res.optimal
            assert_valid(res, w, cap, maximal)
            assert res.cost == pytest.approx(brute_force(w, cap, maximal), rel=1e-9)


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
def test_pruefer_all_spanning_trees(n: int) -> None:
    rng = np.random.default_rng(200 + n)
    for cap in (2, 3, 4):
        for kind in ("int", "float"):
            w = random_weights(rng, n, kind)
            res = plan(w, cap, False)
            assert res.optimal
            assert_valid(res, w, cap, False)
            assert res.cost == pytest.approx(prufer_dcmst(w, cap), rel=1e-9)


@pytest.mark.parametrize(
    "n,cap,maximal",
    [(n, d, False) for n in (9, 12, 14) for d in (2, 3, 4)]
    + [(8, 2, True), (10, 3, True), (10, 4, True), (12, 3, True), (12, 4, True)],
)
def test_matches_milp(n: int, cap: int, maximal: bool) -> None:
    rng = np.random.default_rng(300 + 7 * n + cap + 100 * maximal)
    w = random_weights(rng, n, "euclid")
    res = plan(w, cap, maximal)
    assert res.optimal
    assert_valid(res, w, cap, maximal)
    assert res.cost == pytest.approx(milp_oracle(w, cap, maximal), rel=1e-7)


# ---------------------------------------------------------------------------
# SHRD benchmark optima
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("cap", [2, 3, 4])
@pytest.mark.parametrize("name", sorted(SHRD_OPT))
def test_shrd_published_optima(name: str, cap: int) -> None:
    w = read_shrd(SHRD_DIR / f"{name}.txt")
    assert w.shape[0] == int(name[4:6])
    res = plan(w, cap, False)
    assert res.optimal
    assert_valid(res, w, cap, False)
    assert res.cost == SHRD_OPT[name][cap - 2]
    assert res.bound == res.cost


def test_parse_shrd_layout() -> None:
    w = parse_shrd("4\n 3 31\n11 38 44")
    assert w.shape == (4, 4)
    assert w[1, 0] == 4 and w[2, 0] == 3 and w[2, 1] == 31
    assert w[3, 0] == 11 and w[3, 1] == 38 and w[3, 2] == 44
    assert np.array_equal(w, w.T) and np.all(np.diag(w) == 0)
    with pytest.raises(ValueError):
        parse_shrd("1 2")


# ---------------------------------------------------------------------------
# small known answers and the pool formation
# ---------------------------------------------------------------------------


def test_n4_cap3_maximal_is_k4() -> None:
    w = random_weights(np.random.default_rng(1), 4, "float")
    res = plan(w, 3, True)
    assert res.edges == ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    assert res.optimal


def test_n4_cap2_maximal_is_cheapest_hamiltonian_cycle() -> None:
    rng = np.random.default_rng(2)
    for _ in range(5):
        w = random_weights(rng, 4, "float")
        cycles = [(0, a, b, c) for a, b, c in itertools.permutations((1, 2, 3)) if a < c]
        costs = [sum(w[cyc[k], cyc[(k + 1) % 4]] for k in range(4)) for cyc in cycles]
        best = cycles[int(np.argmin(costs))]
        expect = tuple(sorted(tuple(sorted((best[k], best[(k + 1) % 4]))) for k in range(4)))
        res = plan(w, 2, True)
        assert res.edges == expect
        assert res.cost == pytest.approx(min(costs), rel=1e-12)


def pool_offsets() -> np.ndarray:
    """Desired positions from the paper's gamma_ij = p_j - p_i, p1 = 0."""
    g12 = np.array([1.8, 0.0, 0.0])
    g23 = np.array([-2.4, -0.5, -0.7])
    g34 = np.array([3.0, 0.0, 0.0])
    g41 = np.array([-2.4, 0.5, 0.7])
    p1 = np.zeros(3)
    p2 = p1 + g12
    p3 = p2 + g23
    p4 = p3 + g34
    assert np.allclose(p4 + g41, p1)
    return np.stack([p1, p2, p3, p4])


def test_pool_formation_cycle_beats_paper_ring() -> None:
    w = weights_from_formation(pool_offsets(), 1.0)
    res = plan(w, 2, True)
    assert res.optimal
    assert res.edges == ((0, 1), (0, 2), (1, 3), (2, 3))  # cycle 1-2-4-3-1
    assert round(res.cost, 3) == 6.898
    ring = ((0, 1), (1, 2), (2, 3), (0, 3))  # the paper's 1-2-3-4-1
    assert is_feasible(4, ring, 2, True)
    assert round(topology_cost(w, ring), 3) == 9.899
    # the config's default cap 3: only K4 is maximal on four vehicles
    defaults = TopologyConfig()
    assert len(plan(w, defaults.cap, defaults.maximal).edges) == 6


def test_weights_from_formation() -> None:
    p = np.array([[0.0, 0, 0], [3.0, 4, 0], [0, 0, 2]])
    mission = np.array([[0.0, 2, 1], [2, 0, 5], [1, 5, 0]])
    w = weights_from_formation(p, mission)
    assert w[0, 1] == pytest.approx(10.0)
    assert w[0, 2] == pytest.approx(2.0)
    assert w[1, 2] == pytest.approx(5.0 * np.sqrt(29.0))
    assert np.array_equal(w, w.T) and np.all(np.diag(w) == 0)
    assert np.allclose(weights_from_formation(p, 2.0), 2.0 * weights_from_formation(p, 1.0))
    with pytest.raises(ValueError):
        weights_from_formation(p[:, :2], 1.0)
    with pytest.raises(ValueError):
        weights_from_formation(p, np.triu(mission))
    with pytest.raises(ValueError):
        weights_from_formation(p, -1.0)


def test_is_feasible_and_cost() -> None:
    path = ((0, 1), (1, 2), (2, 3))
    assert is_feasible(4, path, 2, False)
    assert not is_feasible(4, path, 2, True)  # endpoints 0, 3 both below the cap
    assert not is_feasible(4, path, 1, False)
    assert not is_feasible(4, ((0, 1), (2, 3)), 3, False)  # disconnected
    assert is_feasible(4, path + ((0, 3),), 2, True)
    w = np.arange(16, dtype=float).reshape(4, 4)
    w = w + w.T
    assert topology_cost(w, path) == w[0, 1] + w[1, 2] + w[2, 3]
    assert topology_cost(w, [(1, 0), (0, 1)]) == w[0, 1]


def test_maximal_degree_pattern() -> None:
    allowed, _, _ = maximal_degree_pattern(10, 2)
    assert allowed.tolist() == [True, False, False]  # d = 2: Hamiltonian cycles only
    allowed, lo, hi = maximal_degree_pattern(7, 3)
    # 3 * 7 is odd, so at least one vertex is below the cap; a single one must
    # have even degree 2 (3 * 6 + deg even)
    assert not allowed[0] and allowed[1] and lo[1] == 2 and hi[1] == 2


def test_trivial_sizes() -> None:
    w2 = np.array([[0.0, 5.0], [5.0, 0.0]])
    for cap in (1, 2, 3):
        for maximal in (False, True):
            res = plan(w2, cap, maximal)
            assert res.edges == ((0, 1),) and res.cost == 5.0 and res.optimal
    w3 = random_weights(np.random.default_rng(3), 3, "float")
    assert len(plan(w3, 2, True).edges) == 3  # triangle
    assert len(plan(w3, 2, False).edges) == 2
    w5 = random_weights(np.random.default_rng(4), 5, "float")
    mst = nx.minimum_spanning_tree(nx.from_numpy_array(w5))
    assert plan(w5, 4, False).cost == pytest.approx(mst.size(weight="weight"))


# ---------------------------------------------------------------------------
# input validation
# ---------------------------------------------------------------------------


def test_invalid_inputs_raise() -> None:
    w = random_weights(np.random.default_rng(5), 5, "float")
    with pytest.raises(InfeasibleTopologyError):
        plan(w, 1, False)
    with pytest.raises(InfeasibleTopologyError):
        plan(w, 1, True)
    bad_nan = w.copy()
    bad_nan[0, 1] = bad_nan[1, 0] = np.nan
    bad_neg = w.copy()
    bad_neg[0, 1] = bad_neg[1, 0] = -1.0
    bad_asym = w.copy()
    bad_asym[0, 1] += 0.5
    for bad in (bad_nan, bad_neg, bad_asym, w[:, :4], np.zeros((1, 1)), np.zeros(3)):
        with pytest.raises(ValueError):
            plan(bad, 3, True)
    for cap in (0, -1, 2.5, True):
        with pytest.raises(ValueError):
            plan(w, cap, False)
    with pytest.raises(ValueError):
        plan(w, 3, False, time_limit_s=0.0)
    with pytest.raises(ValueError):
        plan(w, 3, False, node_limit=0)
    with pytest.raises(ValueError, match="gap_rel_tol"):
        plan(w, 3, False, gap_rel_tol=1.0)
    # cap, maximal and the budget come from the config's topology section: no library default
    with pytest.raises(TypeError):
        plan_topology(w)
    with pytest.raises(TypeError):
        plan_topology(w, 3, False, time_limit_s=1.0)
    assert issubclass(InfeasibleTopologyError, ValueError)


# ---------------------------------------------------------------------------
# limits: incumbent, gap, constraints still satisfied
# ---------------------------------------------------------------------------


def test_node_limit_returns_incumbent_with_gap() -> None:
    rng = np.random.default_rng(7)
    w = random_weights(rng, 20, "euclid")
    full = plan(w, 4, True)
    assert full.optimal and full.nodes > 5
    limited = plan(w, 4, True, node_limit=2)
    assert not limited.optimal
    assert limited.nodes <= 2
    assert_valid(limited, w, 4, True)
    assert 0.0 < limited.gap < 1.0
    assert limited.bound <= full.cost + 1e-9 <= limited.cost + 2e-9


def test_time_limit_large_instances_stay_feasible() -> None:
    rng = np.random.default_rng(8)
    for n, cap, maximal in ((60, 3, True), (60, 4, True), (120, 2, False)):
        w = random_weights(rng, n, "euclid")
        res = plan(w, cap, maximal, time_limit_s=0.5)
        assert_valid(res, w, cap, maximal)
        assert res.seconds < 10.0
        assert np.isfinite(res.bound) and res.bound > 0.0
        if not res.optimal:
            assert 0.0 < res.gap < 0.5


def test_dcmst_nodes_explored_when_gap_at_root() -> None:
    # Euclidean Hamiltonian-path instance that needs branching; exact vs MILP
    rng = np.random.default_rng(11)
    w = random_weights(rng, 30, "euclid")
    res = plan(w, 2, False)
    assert res.optimal
    assert_valid(res, w, 2, False)
    assert res.cost == pytest.approx(milp_oracle(w, 2, False), rel=1e-7)


def test_kernel_modules_share_one_numba_cache_stamp() -> None:
    """numba stamps a cached function with its own file only; the searches inline the shared
    skeleton, so every kernel file must carry the stamp of all of them (edit one, recompile
    all) — otherwise an edit of _topology_frames.py would leave stale machine code."""
    from dtrepro import _topology_cache, _topology_dcmst, _topology_frames, _topology_maximal

    kernels = (_topology_dcmst.dcmst_search, _topology_maximal.maximal_search,
               _topology_frames.next_child, _topology_dcmst.dcmst_heuristic)
    for kernel in kernels:
        locator = kernel._cache._impl.locator
        assert locator.get_source_stamp() == _topology_cache.kernel_set_stamp()
    assert len(set(_topology_cache.KERNEL_FILES)) == 5
