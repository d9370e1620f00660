"""Stage ``topology``: the degree-capped communication topology of eq (8) for the formation.

w_ij = mission_ij · dis_ij with dis_ij the distance between AUVs i and j in the desired formation
(READING-NOTES) and equal mission sizes. Outputs ``topology/edges.csv`` (``i, j, weight,
distance_m, bits``, 0-based), ``topology/summary.json``, ``topology/metrics.json``
(:func:`dtrepro.metrics.topology_metrics`) and ``topology/formation.csv``, from which the runner
draws the formation figure with the planned links and the paper's ring.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from dtrepro.config import Scenario
from dtrepro.context import StageContext
from dtrepro.formation import distance_matrix, formation_offsets, ring_edges
from dtrepro.metrics import topology_metrics
from dtrepro.topology import TopologyResult, plan_topology, topology_cost, weights_from_formation


def summary(result: TopologyResult) -> dict:
    return {
        "cost": result.cost,
        "bound": result.bound,
        "gap": result.gap,
        "optimal": bool(result.optimal),
        "nodes": int(result.nodes),
        "cap": int(result.cap),
        "maximal": bool(result.maximal),
    }


def plan_for(cfg: Scenario) -> tuple[TopologyResult, np.ndarray]:
    """Eq (8) for the scenario's formation: the result and the weight matrix."""
    offsets = formation_offsets(cfg.swarm.ring_offsets_m)
    weights = weights_from_formation(offsets, cfg.topology.mission_bits)
    result = plan_topology(
        weights,
        cap=cfg.topology.cap,
        maximal=cfg.topology.maximal,
        time_limit_s=cfg.topology.time_limit_s,
    )
    return result, weights


def run(cfg: Scenario, ctx: StageContext) -> None:
    offsets = formation_offsets(cfg.swarm.ring_offsets_m)
    bits = cfg.topology.mission_bits
    result, weights = plan_for(cfg)
    dist = distance_matrix(offsets)
    edges = np.asarray(result.edges, dtype=int).reshape(-1, 2)
    frame = pd.DataFrame(
        {
            "i": edges[:, 0],
            "j": edges[:, 1],
            "weight": weights[edges[:, 0], edges[:, 1]],
            "distance_m": dist[edges[:, 0], edges[:, 1]],
            "bits": np.full(len(edges), bits),
        }
    )
    ctx.writer.csv("edges.csv", frame)
    ring = ring_edges(len(offsets))
    doc = summary(result)
    doc["paper_ring_cost"] = topology_cost(weights, ring)
    doc["paper_ring_edges"] = [list(e) for e in ring]
    ctx.writer.json("summary.json", doc)
    ctx.writer.json("timing.json", {"search_s": float(result.seconds)})
    ctx.writer.json("metrics.json", topology_metrics(result, doc["paper_ring_cost"]))
    ctx.writer.csv(
        "formation.csv",
        pd.DataFrame(
            {
                "auv": np.arange(1, len(offsets) + 1),
                "x": offsets[:, 0],
                "y": offsets[:, 1],
                "z": offsets[:, 2],
            }
        ),
    )
