"""File front end of the planner: ``dtrepro plan-topology --weights W.csv``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dtrepro.context import ArtifactWriter
from dtrepro.topology import plan_topology


def read_weight_csv(path: Path) -> np.ndarray:
    """An N×N matrix of numbers without header; raises ValueError with a readable message."""
    if Path(path).is_file() and not Path(path).read_text(errors="replace").strip():
        raise ValueError(f"{path}: empty file (expected an N×N CSV of numbers)")
    try:
        w = np.loadtxt(Path(path), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: not a CSV of numbers ({exc})") from None
    if w.shape[0] != w.shape[1]:
        raise ValueError(f"{path}: weight matrix must be square, got {w.shape[0]}×{w.shape[1]}")
    return w


def plan_from_csv(path: Path, cap: int, maximal: bool, time_limit_s: float, out_dir: Path) -> dict:
    """Plan eq (8) for the weight matrix in ``path``; write ``edges.csv`` and ``summary.json``.

    Parameters
    ----------
    path : Path
        CSV of an N×N symmetric weight matrix without header (see :func:`read_weight_csv`).
    cap : int
        Degree cap d of eq (8).
    maximal : bool
        Impose eq (8)'s maximality constraint.
    time_limit_s : float
        Search budget, s (the incumbent and its gap are returned on expiry).
    out_dir : Path
        Directory that receives ``edges.csv`` (i, j, weight; 0-based) and ``summary.json``.

    Returns
    -------
    dict
        The summary written to ``summary.json`` (cost, bound, gap, optimal, nodes, seconds,
        cap, maximal).
    """
    w = read_weight_csv(path)
    result = plan_topology(w, cap=cap, maximal=maximal, time_limit_s=time_limit_s)
    edges = np.asarray(result.edges, dtype=int).reshape(-1, 2)
    writer = ArtifactWriter(Path(out_dir))
    writer.csv(
        "edges.csv",
        pd.DataFrame({"i": edges[:, 0], "j": edges[:, 1], "weight": w[edges[:, 0], edges[:, 1]]}),
    )
    summary = {
        "cost": result.cost,
        "bound": result.bound,
        "gap": result.gap,
        "optimal": bool(result.optimal),
        "nodes": int(result.nodes),
        "seconds": float(result.seconds),
        "cap": int(cap),
        "maximal": bool(maximal),
    }
    writer.json("summary.json", summary)
    return summary
