"""Benchmark of the eq (8) topology planner against HiGHS (scipy.optimize.milp).

Run:  .venv/bin/python bench/bench_topology.py            (prints markdown tables)
      .venv/bin/python bench/bench_topology.py --quick    (SHRD table only)
      .venv/bin/python bench/bench_topology.py --tables large maximal

Tables
1. SHRD DCMST instances (maximal off), d = 2, 3, 4: total solve time of the
   planner and of an edge-formulation MILP with iterated subtour cuts on HiGHS,
   in one process, side by side, with the ratio.  One-time start-up costs
   (imports, numba cache load or compile, first HiGHS call) are reported
   separately and excluded from the totals.
2. Random Euclidean DCMST (maximal off), N = 50..100, d = 2, 3.
3. The maximal variant (eq 8 as written), random Euclidean, N = 4..50, d = 2, 3, 4,
   against a flow MILP with "at cap" binaries for N <= --maximal-milp-max-n.
4. Large N (100..500) under a short time limit: incumbent, nodes and proven gap.

Every planner answer is checked against HiGHS where both finish.
"""

from __future__ import annotations

import argparse
import glob
import statistics
import sys
import time
from pathlib import Path

T_PROCESS = time.perf_counter()

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHRD_DIR_DEFAULT = REPO / "tests" / "data" / "dcmst"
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


# ---------------------------------------------------------------------------
# HiGHS baselines
# ---------------------------------------------------------------------------


def highs_dcmst(w: np.ndarray, cap: int, rel_gap: float | None = None,
                time_limit: float = 600.0) -> tuple[float, bool]:
    """DCMST by the edge formulation with iterated subtour cuts on HiGHS.

    min sum w_e x_e  s.t.  1 <= deg(v) <= cap,  sum x = N - 1,  x binary;
    re-solve adding x(E(S)) <= |S| - 1 for every component S of the solution
    until it is connected.  Returns (cost, proven optimal).
    """
    import networkx as nx
    from scipy.optimize import Bounds, LinearConstraint, milp

    n = w.shape[0]
    iu, ju = np.triu_indices(n, 1)
    m = iu.size
    c = w[iu, ju]
    rows = np.concatenate([iu, ju, np.full(m, n)])
    cols = np.concatenate([np.arange(m)] * 3)
    a = sp.csr_matrix((np.ones(3 * m), (rows, cols)), shape=(n + 1, m))
    lo = np.r_[np.ones(n), n - 1]
    hi = np.r_[np.full(n, cap), n - 1]
    cons = [LinearConstraint(a, lo, hi)]
    opts = {"time_limit": time_limit}
    if rel_gap is not None:
        opts["mip_rel_gap"] = rel_gap
    t0 = time.perf_counter()
    while True:
        left = time_limit - (time.perf_counter() - t0)
        if left <= 0:
            return float("nan"), False
        opts["time_limit"] = left
        res = milp(c, constraints=cons, integrality=np.ones(m), bounds=Bounds(0, 1),
                   options=opts)
        if res.x is None or res.status != 0:
            return float("nan"), False
        x = res.x > 0.5
        g = nx.Graph()
        g.add_nodes_from(range(n))
        g.add_edges_from(zip(iu[x], ju[x], strict=True))
        comps = list(nx.connected_components(g))
        if len(comps) == 1:
            return float(res.fun), bool(res.status == 0)
        for comp in comps:
            s = np.zeros(n, dtype=bool)
            s[list(comp)] = True
            row = (s[iu] & s[ju]).astype(float)[None, :]
            cons.append(LinearConstraint(row, -np.inf, len(comp) - 1))


def highs_maximal(w: np.ndarray, cap: int, time_limit: float = 120.0) -> tuple[float, bool]:
    """Eq (8) with maximality as a MILP: x_e, a_v (vertex at cap), flow f.

    x_uv + a_u + a_v >= 1,  cap * a_v <= deg(v) <= cap,  single-commodity flow
    from vertex 0 (f <= (N-1) x) for connectivity.  Returns (cost, optimal).
    """
    from scipy.optimize import Bounds, LinearConstraint, milp

    n = w.shape[0]
    iu, ju = np.triu_indices(n, 1)
    ne = iu.size
    off = ne + n
    nv = off + 2 * ne
    c = np.zeros(nv)
    c[:ne] = w[iu, ju]
    e = np.arange(ne)
    deg = sp.csr_matrix((np.ones(2 * ne), (np.r_[iu, ju], np.r_[e, e])), shape=(n, nv))
    at_cap = (deg - cap * sp.csr_matrix((np.ones(n), (np.arange(n), ne + np.arange(n))),
                                        shape=(n, nv))).tocsr()
    pair = sp.csr_matrix((np.ones(3 * ne), (np.r_[e, e, e], np.r_[e, ne + iu, ne + ju])),
                         shape=(ne, nv))
    fwd = off + 2 * e
    bwd = fwd + 1
    flow = sp.csr_matrix(
        (np.r_[-np.ones(ne), np.ones(ne), -np.ones(ne), np.ones(ne)],
         (np.r_[iu, ju, ju, iu], np.r_[fwd, fwd, bwd, bwd])), shape=(n, nv))
    link = sp.csr_matrix(
        (np.r_[np.ones(2 * ne), -(n - 1) * np.ones(2 * ne)],
         (np.r_[2 * e, 2 * e + 1, 2 * e, 2 * e + 1], np.r_[fwd, bwd, e, e])),
        shape=(2 * ne, nv))
    demand = np.ones(n)
    demand[0] = -(n - 1)
    cons = [LinearConstraint(deg, 1, cap), LinearConstraint(at_cap, 0, np.inf),
            LinearConstraint(pair, 1, np.inf), LinearConstraint(flow, demand, demand),
            LinearConstraint(link, -np.inf, 0)]
    integ = np.zeros(nv)
    integ[:off] = 1
    upper = np.ones(nv)
    upper[off:] = n - 1
    res = milp(c, constraints=cons, integrality=integ, bounds=Bounds(0, upper),
               options={"mip_rel_gap": 1e-9, "time_limit": time_limit})
    if res.x is None:
        return float("nan"), False
    return float(res.fun), bool(res.status == 0)


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def euclid(rng: np.random.Generator, n: int, side_m: float = 100.0) -> np.ndarray:
    p = rng.random((n, 3)) * side_m
    return np.linalg.norm(p[:, None] - p[None], axis=2)


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def fmt_s(x: float) -> str:
    if x != x:
        return "—"
    return f"{x * 1e3:.1f} ms" if x < 1.0 else f"{x:.2f} s"


# ---------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------


def shrd_table(shrd_dir: Path, reps: int) -> None:
    cache_present = bool(glob.glob(str(REPO / "dtrepro" / "__pycache__" /
                                       "_topology_*.nbi")))
    t = time.perf_counter()
    from dtrepro.topology import parse_shrd, plan_topology
    t_import = time.perf_counter() - t
    tiny = euclid(np.random.default_rng(0), 6)
    t = time.perf_counter()
    # loads (or compiles) the DCMST kernels, then the maximal-variant kernels
    plan_topology(tiny, cap=2, maximal=False, time_limit_s=60.0)
    plan_topology(tiny, cap=3, maximal=True, time_limit_s=60.0)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    highs_dcmst(tiny, 2)
    t_highs_first = time.perf_counter() - t

    names = sorted(SHRD_OPT)
    ws = {nm: parse_shrd((shrd_dir / f"{nm}.txt").read_text()) for nm in names}
    print("### SHRD DCMST instances (maximal off), planner vs HiGHS\n")
    if not cache_present:
        numba_note = "numba COMPILE, no cache on disk"
    elif t_first > 5.0:
        numba_note = "numba cache stale, recompiled"
    else:
        numba_note = "numba cache load"
    print(f"Start-up (once per process, excluded below): `import dtrepro.topology` "
          f"{fmt_s(t_import)}; first planner calls ({numba_note}) {fmt_s(t_first)}; "
          f"first HiGHS call {fmt_s(t_highs_first)}.  Totals are the median of {reps} "
          f"repetitions over all 8 instances; process start to here "
          f"{fmt_s(time.perf_counter() - T_PROCESS)}.\n")
    print("| d | planner total | HiGHS total | ratio | B&B nodes (sum) | instances solved "
          "at root | all optimal = published |")
    print("|---|---|---|---|---|---|---|")
    detail = []
    for cap in (2, 3, 4):
        p_tot, h_tot = [], []
        nodes = roots = 0
        ok = True
        for rep in range(reps):
            pt = ht = 0.0
            for nm in names:
                res, dt = timed(plan_topology, ws[nm], cap=cap, maximal=False,
                                time_limit_s=60.0)
                pt += dt
                (hc, hopt), dh = timed(highs_dcmst, ws[nm], cap)
                ht += dh
                want = SHRD_OPT[nm][cap - 2]
                ok &= res.optimal and res.cost == want and abs(hc - want) < 1e-6
                if rep == 0:
                    nodes += res.nodes
                    roots += res.nodes == 1
                    detail.append((nm, cap, want, res.cost, res.nodes, dt, hc, dh))
            p_tot.append(pt)
            h_tot.append(ht)
        p = statistics.median(p_tot)
        h = statistics.median(h_tot)
        print(f"| {cap} | {fmt_s(p)} | {fmt_s(h)} | {p / h:.3f}x | {nodes} | {roots}/8 | "
              f"{'yes' if ok else 'NO'} |")
    print("\nPer instance (first repetition):\n")
    print("| instance | d | optimum | planner cost | nodes | planner | HiGHS cost | HiGHS |")
    print("|---|---|---|---|---|---|---|---|")
    for nm, cap, want, c, nd, dt, hc, dh in detail:
        print(f"| {nm} | {cap} | {want} | {c:.0f} | {nd} | {fmt_s(dt)} | {hc:.0f} | "
              f"{fmt_s(dh)} |")
    print()


def euclid_dcmst_table(sizes: list[int], seeds: int, highs_limit: float) -> None:
    from dtrepro.topology import plan_topology

    print("### Random Euclidean DCMST (maximal off), points uniform in a 100 m cube\n")
    print(f"{seeds} instances per row; planner rel_tol = 1e-9, HiGHS mip_rel_gap = 1e-9 "
          f"(time limit {highs_limit:.0f} s per instance).  Times: median / max.\n")
    print("| N | d | planner median | planner max | nodes median / max | HiGHS median | "
          "HiGHS max | costs agree |")
    print("|---|---|---|---|---|---|---|---|")
    for n in sizes:
        for cap in (2, 3):
            rng = np.random.default_rng(1000 * n + cap)
            pts, hts, nds, agree, h_unsolved = [], [], [], True, 0
            for _ in range(seeds):
                w = euclid(rng, n)
                res, dt = timed(plan_topology, w, cap=cap, maximal=False, time_limit_s=600.0)
                (hc, hopt), dh = timed(highs_dcmst, w, cap, 1e-9, highs_limit)
                pts.append(dt)
                hts.append(dh)
                nds.append(res.nodes)
                h_unsolved += not hopt
                if hopt and res.optimal:
                    agree &= abs(hc - res.cost) <= 1e-6 * res.cost
                elif not res.optimal:
                    agree = False
            note = f" ({h_unsolved} hit the limit)" if h_unsolved else ""
            print(f"| {n} | {cap} | {fmt_s(statistics.median(pts))} | {fmt_s(max(pts))} | "
                  f"{int(statistics.median(nds))} / {max(nds)} | "
                  f"{fmt_s(statistics.median(hts))} | {fmt_s(max(hts))}{note} | "
                  f"{'yes' if agree else 'NO'} |")
    print()


def maximal_table(sizes: list[int], seeds: int, milp_max_n: int, time_limit: float) -> None:
    from dtrepro.topology import plan_topology

    print("### Maximal variant (eq 8 as written), random Euclidean, 100 m cube\n")
    print(f"{seeds} instances per row; planner time limit {time_limit:.0f} s; HiGHS flow MILP "
          f"with 'at cap' binaries for N <= {milp_max_n}.  Times: median / max.\n")
    print("| N | d | planner median | planner max | nodes median / max | all proven optimal "
          "| worst gap | HiGHS median | HiGHS max | costs agree |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in sizes:
        for cap in (2, 3, 4):
            rng = np.random.default_rng(7000 + 100 * n + cap)
            pts, hts, nds, gaps, allopt, agree = [], [], [], [], True, True
            for _ in range(seeds):
                w = euclid(rng, n)
                res, dt = timed(plan_topology, w, cap=cap, maximal=True, time_limit_s=time_limit)
                pts.append(dt)
                nds.append(res.nodes)
                gaps.append(res.gap)
                allopt &= res.optimal
                if n <= milp_max_n:
                    (hc, hopt), dh = timed(highs_maximal, w, cap)
                    hts.append(dh)
                    if hopt and res.optimal:
                        agree &= abs(hc - res.cost) <= 1e-6 * res.cost
            hm = fmt_s(statistics.median(hts)) if hts else "—"
            hx = fmt_s(max(hts)) if hts else "—"
            ag = ("yes" if agree else "NO") if hts else "—"
            print(f"| {n} | {cap} | {fmt_s(statistics.median(pts))} | {fmt_s(max(pts))} | "
                  f"{int(statistics.median(nds))} / {max(nds)} | {'yes' if allopt else 'no'} | "
                  f"{max(gaps):.2%} | {hm} | {hx} | {ag} |")
    print()


def large_table(cases: list[tuple[int, int, bool]], time_limit: float) -> None:
    from dtrepro.topology import plan_topology

    print(f"### Beyond exact: large N with time_limit_s = {time_limit:g} (random Euclidean)\n")
    print("The search stops at the limit and returns its incumbent (always feasible) with "
          "the proven Lagrangian bound.\n")
    print("| N | d | maximal | wall time | nodes | proven optimal | gap |")
    print("|---|---|---|---|---|---|---|")
    for n, cap, maximal in cases:
        w = euclid(np.random.default_rng(90_000 + n + cap), n)
        res = plan_topology(w, cap=cap, maximal=maximal, time_limit_s=time_limit)
        print(f"| {n} | {cap} | {'on' if maximal else 'off'} | {fmt_s(res.seconds)} | "
              f"{res.nodes} | {'yes' if res.optimal else 'no'} | {res.gap:.2%} |")
    print()


LARGE_CASES = [(100, 3, True), (100, 4, True), (200, 2, True), (200, 3, True), (200, 4, True),
               (500, 3, True), (200, 2, False), (300, 2, False), (300, 3, False)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--shrd-dir", type=Path, default=SHRD_DIR_DEFAULT)
    ap.add_argument("--reps", type=int, default=3, help="repetitions of the SHRD totals")
    ap.add_argument("--quick", action="store_true", help="SHRD table only")
    ap.add_argument("--seeds", type=int, default=3, help="instances per random row")
    ap.add_argument("--euclid-sizes", type=int, nargs="+", default=[50, 75, 100])
    ap.add_argument("--highs-limit", type=float, default=60.0)
    ap.add_argument("--maximal-sizes", type=int, nargs="+",
                    default=[4, 6, 8, 10, 12, 14, 16, 20, 24, 30, 40, 50])
    ap.add_argument("--maximal-milp-max-n", type=int, default=12)
    ap.add_argument("--maximal-time-limit", type=float, default=60.0)
    ap.add_argument("--large-time-limit", type=float, default=2.0)
    ap.add_argument("--tables", nargs="+", default=["shrd", "euclid", "maximal", "large"],
                    choices=["shrd", "euclid", "maximal", "large"])
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    print(f"Command: `.venv/bin/python bench/bench_topology.py {' '.join(argv or sys.argv[1:])}`\n")
    tables = ["shrd"] if args.quick else args.tables
    if "shrd" in tables:
        shrd_table(args.shrd_dir, args.reps)
    if "euclid" in tables:
        euclid_dcmst_table(args.euclid_sizes, args.seeds, args.highs_limit)
    if "maximal" in tables:
        maximal_table(args.maximal_sizes, args.seeds, args.maximal_milp_max_n,
                      args.maximal_time_limit)
    if "large" in tables:
        large_table(LARGE_CASES, args.large_time_limit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
