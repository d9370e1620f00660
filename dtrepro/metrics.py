"""Metric definitions: pure functions of a :class:`~dtrepro.simulate.SimResult`.

Names are stable dotted keys (they are what ``thresholds`` in the configs refer to). "Final" means
the mean over the last 10 % of the horizon of the instantaneous maximum over pairs or AUVs.
"""

from __future__ import annotations

import numpy as np

from dtrepro.control import cylinder_offsets
from dtrepro.simulate import SimResult

FINAL_FRACTION = 0.1


def _final(series: np.ndarray) -> float:
    k = series.shape[0]
    start = int(np.floor((1.0 - FINAL_FRACTION) * (k - 1)))
    return float(np.mean(series[start:]))


def swarm_error_norms(res: SimResult) -> np.ndarray:
    """‖e_ij‖ (K+1, E) over the planned links, e_ij = (p_j − p_i) − γ_ij (γ in force at each t)."""
    p = res.x[:, :, :3]
    i, j = res.links[:, 0], res.links[:, 1]
    e = (p[:, j] - p[:, i]) - (res.offsets_m[:, j] - res.offsets_m[:, i])
    return np.linalg.norm(e, axis=-1)


def twin_swarm_error_norms(res: SimResult) -> np.ndarray | None:
    if res.x_twin is None:
        return None
    p = res.x_twin[:, :, :3]
    i, j = res.links[:, 0], res.links[:, 1]
    e = (p[:, j] - p[:, i]) - (res.offsets_m[:, j] - res.offsets_m[:, i])
    return np.linalg.norm(e, axis=-1)


def matching_error_norms(res: SimResult) -> np.ndarray | None:
    """‖e_i‖ = ‖p̂_i − p_i‖ (K+1, N), or None without twins."""
    if res.x_twin is None:
        return None
    return np.linalg.norm(res.x_twin[:, :, :3] - res.x[:, :, :3], axis=-1)


def inter_auv_distances(res: SimResult) -> tuple[np.ndarray, np.ndarray]:
    """Distances (K+1, P) of every AUV pair and the pairs (P, 2), 0-based."""
    n = res.x.shape[1]
    iu = np.triu_indices(n, 1)
    p = res.x[:, :, :3]
    d = np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=-1)
    return d, np.stack(iu, axis=1)


def obstacle_clearances(res: SimResult, safe_distance_m: float) -> np.ndarray:
    """Distance to each cylinder's surface minus ρ, (K+1, N, M) (M = 0 without obstacles)."""
    k1, n = res.x.shape[:2]
    m = res.obstacles_base_m.shape[1]
    if m == 0:
        return np.empty((k1, n, 0))
    _, dist = cylinder_offsets(
        res.x[:, :, :3], res.obstacles_base_m, res.obstacles_height_m, res.obstacles_radius_m
    )
    return dist - safe_distance_m


def leader_target_error(res: SimResult) -> np.ndarray:
    return np.linalg.norm(res.x[:, 0, :3] - res.target_m[None, :], axis=-1)


def simulation_metrics(res: SimResult, safe_distance_m: float, policy_info: dict) -> dict:
    """The closed-loop metrics of one run (SI units)."""
    swarm = swarm_error_norms(res)
    dist, _ = inter_auv_distances(res)
    clear = obstacle_clearances(res, safe_distance_m)
    out: dict[str, float | int | str] = {
        "swarm.final_error_max_m": _final(swarm.max(axis=1)),
        "swarm.final_error_mean_m": _final(swarm.mean(axis=1)),
        "leader.final_target_error_m": _final(leader_target_error(res)),
        "swarm.min_inter_auv_distance_m": float(dist.min()),
        "swarm.min_obstacle_clearance_m": float(clear.min()) if clear.size else float("inf"),
        "barrier.active_fraction": float(res.barrier_active.mean()),
        "energy.total_J": float(res.ledger_energy_J.sum()),
        "energy.messages": int(res.ledger_t.size),
        "irl.barrier_mode": res.info.get("barrier_mode", "gradient"),
    }
    out.update(policy_info)
    match = matching_error_norms(res)
    if match is not None:
        out["twin.final_matching_error_max_m"] = _final(match.max(axis=1))
        out["twin.max_matching_error_m"] = float(match.max())
        twin_swarm = twin_swarm_error_norms(res)
        out["twin.final_swarm_error_max_m"] = _final(twin_swarm.max(axis=1))
    if res.matching_t.size:
        rel = np.abs(res.matching_mass_kg[-1] - res.matching_true_mass_kg[-1])
        rel = rel / res.matching_true_mass_kg[-1]
        out["matching.param_error_final"] = float(rel.max())
        out["matching.windows"] = int(res.matching_t.size)
        changed = res.matching_true_mass_kg[-1] != res.matching_true_mass_kg[0]
        if changed.any():
            out["matching.changed_mass_error_final"] = float(rel[changed].max())
        out["matching.drag_factor_final_max_dev"] = float(
            np.abs(res.matching_drag_factor[-1] - 1).max()
        )
    return out
