"""Metric definitions: pure functions of results (flow estimate, topology, closed loop, energy).

Names are stable dotted keys (they are what ``thresholds`` in the configs refer to). "Final" means
the mean over the last 10 % of the horizon of the instantaneous maximum over pairs or AUVs. The
array-level definitions (:func:`pair_errors`, :func:`position_errors`, :func:`pair_distances`,
:func:`final_mean`) are also what the closed-loop figures draw, so a figure and a metric never
disagree on what an error is. The stages compute their metrics here; :mod:`dtrepro.check` judges
them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from dtrepro.control import cylinder_offsets

if TYPE_CHECKING:  # the figures import this module: no CasADi import for them
    from dtrepro.simulate import SimResult

FINAL_FRACTION = 0.1


def final_mean(series: np.ndarray) -> np.ndarray:
    """Mean over the last ``FINAL_FRACTION`` of the samples (axis 0)."""
    k = series.shape[0]
    start = int(np.floor((1.0 - FINAL_FRACTION) * (k - 1)))
    return np.mean(series[start:], axis=0)


def _final(series: np.ndarray) -> float:
    return float(final_mean(series))


def pair_errors(p: np.ndarray, offsets: np.ndarray, links: np.ndarray) -> np.ndarray:
    """‖e_ij‖ (K, E) over ``links`` (E, 2), e_ij = (p_j − p_i) − (o_j − o_i) with o the desired
    offsets from the leader in force at each t (γ_ij = o_j − o_i, READING-NOTES sign), m."""
    i, j = links[:, 0], links[:, 1]
    e = (p[:, j] - p[:, i]) - (offsets[:, j] - offsets[:, i])
    return np.linalg.norm(e, axis=-1)


def position_errors(p_twin: np.ndarray, p: np.ndarray) -> np.ndarray:
    """‖p̂_i − p_i‖ (K, N), eq (18)'s matching error e_i, m."""
    return np.linalg.norm(p_twin - p, axis=-1)


def pair_distances(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """‖p_i − p_j‖ (K, P) of every AUV pair and the pairs (P, 2), 0-based, m."""
    iu = np.triu_indices(p.shape[1], 1)
    return np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=-1), np.stack(iu, axis=1)


def nearest_neighbour_distances(p: np.ndarray, chunk_bytes: float = 32e6) -> np.ndarray:
    """Each AUV's distance to its nearest other AUV (K, N), m, from positions ``p`` (K, N, 3).

    The minimum over AUVs is the minimum over every pair (``pair_distances``) without the
    (K, N(N−1)/2) array: the pairwise distances are formed ``chunk_bytes`` at a time.
    """
    k, n = p.shape[:2]
    out = np.empty((k, n))
    step = max(1, int(chunk_bytes // (8 * 3 * n * n)))
    eye = np.eye(n, dtype=bool)
    for start in range(0, k, step):
        block = p[start : start + step]
        d = np.linalg.norm(block[:, :, None, :] - block[:, None, :, :], axis=-1)
        d[:, eye] = np.inf
        out[start : start + step] = d.min(axis=2)
    return out


def swarm_error_norms(res: SimResult) -> np.ndarray:
    """‖e_ij‖ (K+1, E) over the planned links, e_ij = (p_j − p_i) − γ_ij (γ in force at each t)."""
    return pair_errors(res.x[:, :, :3], res.offsets_m, res.links)


def twin_swarm_error_norms(res: SimResult) -> np.ndarray | None:
    if res.x_twin is None:
        return None
    return pair_errors(res.x_twin[:, :, :3], res.offsets_m, res.links)


def matching_error_norms(res: SimResult) -> np.ndarray | None:
    """‖e_i‖ = ‖p̂_i − p_i‖ (K+1, N), or None without twins."""
    if res.x_twin is None:
        return None
    return position_errors(res.x_twin[:, :, :3], res.x[:, :, :3])


def inter_auv_distances(res: SimResult) -> tuple[np.ndarray, np.ndarray]:
    """Distances (K+1, P) of every AUV pair and the pairs (P, 2), 0-based."""
    return pair_distances(res.x[:, :, :3])


def obstacle_clearances(res: SimResult, safe_distance_m: float) -> np.ndarray:
    """Distance to each cylinder's surface minus ρ, (K+1, N, M) (M = 0 without obstacles)."""
    k1, n = res.x.shape[:2]
    m = res.obstacles_base_m.shape[1]
    if m == 0:
        return np.empty((k1, n, 0))
    dist = cylinder_surface_distances(
        res.x[:, :, :3], res.obstacles_base_m, res.obstacles_height_m, res.obstacles_radius_m
    )
    return dist - safe_distance_m


def cylinder_surface_distances(
    p: np.ndarray, base_m: np.ndarray, height_m: np.ndarray, radius_m: np.ndarray
) -> np.ndarray:
    """Signed distance (K, N, M) of each position p (K, N, 3) to the surface of each vertical
    cylinder (base centres (K, M, 3) at the same instants, heights and radii (M,)), m; negative
    inside."""
    _, dist = cylinder_offsets(p, base_m, height_m, radius_m)
    return dist


def window_ends(sync: np.ndarray) -> np.ndarray:
    """Sample indices (into the K+1 states) where a non-sync part ends: the state at the first
    step of every sync part after the first window (the twin's prediction has run open-loop over
    the whole non-sync part and no measurement has corrected it yet)."""
    sync = np.asarray(sync, dtype=bool)
    return np.flatnonzero(~sync[:-1] & sync[1:]) + 1


def prediction_drift(res: SimResult) -> tuple[np.ndarray, np.ndarray] | None:
    """The twins' prediction drift per window (W, N), m: ‖p̂_i − p_i^meas‖ (twin against the AUV's
    own measurement, what the AUV can see) and ‖p̂_i − p_i‖ (against the truth) at the end of every
    non-sync part (:func:`window_ends`); None without twins or windows."""
    if res.x_twin is None:
        return None
    ends = window_ends(res.sync)
    if ends.size == 0:
        return None
    twin = res.x_twin[ends, :, :3]
    return (
        np.linalg.norm(twin - res.position_meas[ends], axis=-1),
        np.linalg.norm(twin - res.x[ends, :, :3], axis=-1),
    )


def own_estimate_errors(res: SimResult) -> np.ndarray:
    """‖p_i^used − p_i‖ (K, N), m: the estimate error of the own position AUV i's controller used
    (its measurement in the sync part; its twin's, or its measurement, outside: eq 9)."""
    return np.linalg.norm(res.own_position_m - res.x[:-1, :, :3], axis=-1)


def believed_swarm_error_norms(res: SimResult) -> np.ndarray:
    """‖e_ij‖ (K, E) on the own positions the controllers used: the control error, what the
    controllers achieved on what they believed (the true error is at most this plus the two
    estimate errors)."""
    return pair_errors(res.own_position_m, res.offsets_m[:-1], res.links)


def error_decomposition(res: SimResult) -> dict[str, float]:
    """Prediction drift per window, estimate error and control error (m), see
    :func:`prediction_drift`, :func:`own_estimate_errors`, :func:`believed_swarm_error_norms`.
    "final" is the mean over the last :data:`FINAL_FRACTION` of the windows / samples of the
    maximum over AUVs or links."""
    out = {
        "control.estimate_error_final_max_m": _final(own_estimate_errors(res).max(axis=1)),
        "control.estimate_error_max_m": float(own_estimate_errors(res).max()),
        "control.believed_swarm_error_final_max_m": _final(
            believed_swarm_error_norms(res).max(axis=1)
        ),
    }
    drift = prediction_drift(res)
    if drift is not None:
        meas, true = drift
        out["twin.prediction_drift_max_m"] = float(meas.max())
        out["twin.prediction_drift_final_max_m"] = _final(meas.max(axis=1))
        out["twin.prediction_drift_true_max_m"] = float(true.max())
        out["twin.prediction_drift_true_final_max_m"] = _final(true.max(axis=1))
    return out


def leader_target_error(res: SimResult) -> np.ndarray:
    return np.linalg.norm(res.x[:, 0, :3] - res.target_m[None, :], axis=-1)


def thrust_saturation_fraction(res: SimResult, thrust_limits: np.ndarray) -> float:
    """Share of (step, AUV) pairs at which any thrust channel is at its limit (the plants)."""
    lim = np.asarray(thrust_limits, dtype=float)
    at_limit = np.abs(res.tau) >= lim * (1.0 - 1e-9)
    return float(at_limit.any(axis=-1).mean()) if res.tau.size else 0.0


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
        "barrier.form": res.info.get("barrier_form", "eq10"),
    }
    out.update(policy_info)
    out.update(error_decomposition(res))
    if res.ledger_delivered is not None:
        out.update(communication_metrics(res))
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


def communication_metrics(res: SimResult) -> dict:
    """What the acoustic channel carried (``comm.*``): transmissions (broadcasts), receptions
    attempted, delivered and lost, the delivery ratio, the age of each AUV's newest information on
    each planned neighbour at every step (mean, p95, max; from t = 0, when the starting positions
    are known) and the share of (step, pair) ages above ``stale_age_s``, the receptions that
    found stale information, and the channel's labels."""
    from dtrepro.channel import Receptions, age_summary, information_age

    delivered = res.ledger_delivered.astype(bool)
    rows = Receptions(
        t_send_s=res.ledger_t,
        t_arrival_s=np.where(delivered, res.ledger_t + np.nan_to_num(res.ledger_delay_s), np.inf),
        src=res.ledger_src,
        dst=res.ledger_dst,
        distance_m=res.ledger_distance_m,
        bits=res.ledger_bits,
        delivered=delivered,
        energy_J=res.ledger_energy_J,
    )
    links = np.asarray(res.links, dtype=int).reshape(-1, 2)
    pairs = np.concatenate([links, links[:, ::-1]])
    stale_age = float(res.info["stale_age_s"])
    age = age_summary(information_age(res.t, rows, pairs, known_at_s=0.0), stale_age)
    sends = np.unique(np.stack([res.ledger_src, res.ledger_t]), axis=1).shape[1] if rows else 0
    return {
        "comm.channel": res.info["channel"],
        "comm.sync": res.info["sync"],
        "comm.tdma_round_s": float(res.info["tdma_round_s"]),
        "comm.transmissions": int(sends),
        "comm.receptions": int(delivered.size),
        "comm.delivered": int(delivered.sum()),
        "comm.lost": int((~delivered).sum()),
        "comm.delivery_ratio": float(delivered.mean()) if delivered.size else float("nan"),
        "comm.age_mean_s": age["mean_s"],
        "comm.age_p95_s": age["p95_s"],
        "comm.age_max_s": age["max_s"],
        "comm.stale_fraction": age["stale_fraction"],
        "comm.stale_receptions": int(np.asarray(res.ledger_stale).sum()),
    }


# --------------------------------------------------------------------------- flow (eq 2-7)


def field_error(v_true: np.ndarray, v_pred: np.ndarray) -> np.ndarray:
    """e_c = ‖v(p) − v̂(p)‖ at each grid point (G,), m/s."""
    return np.linalg.norm(v_true - v_pred, axis=1)


def flow_metrics(v_true: np.ndarray, v_pred: np.ndarray, v_base: np.ndarray, estimate: Any) -> dict:
    """The flow estimate's metrics on the grid: e_c (mean, max), RMSE, the constant-current
    baseline's e_c and its ratio to ours, the true mean speed (m/s), and the estimator's
    iterations (eq 7 along the chosen start; the other screened starts' apart), convergence,
    residual count, P̂, the neurons frozen by the identifiability rule and the condition number
    of the column-scaled normal matrix LᵀL (``estimate``: a
    :class:`~dtrepro.estimation.FlowEstimate`)."""
    e_c = field_error(v_true, v_pred)
    e_base = field_error(v_true, v_base)
    rmse = float(np.sqrt(np.mean(np.sum((v_true - v_pred) ** 2, axis=1))))
    return {
        "flow.e_c_mean_mps": float(e_c.mean()),
        "flow.e_c_max_mps": float(e_c.max()),
        "flow.rmse_mps": rmse,
        "flow.baseline_e_c_mean_mps": float(e_base.mean()),
        "flow.baseline_over_estimate": float(e_base.mean() / max(e_c.mean(), 1e-15)),
        "flow.true_speed_mean_mps": float(np.linalg.norm(v_true, axis=1).mean()),
        "flow.iterations": int(estimate.iterations),
        "flow.converged": int(bool(estimate.converged)),
        "flow.n_residuals": int(estimate.n_residuals),
        "flow.init_iterations": int(estimate.init_iterations),
        "flow.discarded_screen_iterations": int(estimate.discarded_screen_iterations),
        "flow.normal_matrix_condition": float(estimate.normal_condition),
        "flow.frozen_neurons": int(np.size(estimate.frozen_neurons)),
        "flow.n_neurons": int(np.shape(estimate.alpha)[0]),
        "flow.dropped_segments": int(getattr(estimate, "dropped_segments", 0)),
    }


def uncertainty_metrics(uncertainty: Any, v_pred: np.ndarray, e_c: np.ndarray,
                        identifiable_fraction: float) -> dict:
    """The predictive uncertainty σ̂ of the flow estimate on the grid
    (:class:`~dtrepro.estimation.FieldUncertainty`): its mean and the means of its parts (m/s),
    the identifiable share (points where σ̂ ≤ ``identifiable_fraction`` × the estimated speed
    ‖v̂‖) and e_c (m/s, ``e_c`` per point) over that region (NaN where it is empty)."""
    sigma = np.asarray(uncertainty.sigma_mps, dtype=float)
    identifiable = sigma <= identifiable_fraction * np.linalg.norm(v_pred, axis=1)
    e_c = np.asarray(e_c, dtype=float)
    out = {
        "flow.sigma_mean_mps": float(sigma.mean()),
        "flow.sigma_fit_mean_mps": float(np.mean(uncertainty.fit_mps)),
        "flow.sigma_twin_mean_mps": float(np.mean(uncertainty.twin_mps)),
        "flow.sigma_misfit_mean_mps": float(np.mean(uncertainty.misfit_mps)),
        "flow.coverage_gap_mean": float(np.mean(uncertainty.coverage_gap)),
        "flow.misfit_scale_mps": float(uncertainty.misfit_scale_mps),
        "flow.identifiable_share": float(identifiable.mean()),
        "flow.e_c_identifiable_mean_mps": (float(e_c[identifiable].mean()) if identifiable.any()
                                           else float("nan")),
    }
    for group, value in uncertainty.twin_group_mps.items():
        out[f"flow.sigma_twin_{group}_mean_mps"] = float(value)
    return out


def calibration_metrics(v_true: np.ndarray, v_pred: np.ndarray, sigma_mps: np.ndarray) -> dict:
    """How σ̂ (m/s, per point) measures up to the actual error ‖v̂ − v‖: the share of points
    with ‖v̂ − v‖ ≤ 2σ̂ and mean σ̂ / mean e_c (< 1: overconfident on average)."""
    error = field_error(v_true, v_pred)
    sigma = np.asarray(sigma_mps, dtype=float)
    return {
        "flow.calibration_within_2sigma_share": float(np.mean(error <= 2.0 * sigma)),
        "flow.sigma_over_e_c": float(sigma.mean() / max(float(error.mean()), 1e-15)),
    }


def oracle_metrics(v_true: np.ndarray, v_oracle: np.ndarray, e_c_mean_mps: float,
                   standard_error_mps: float) -> dict:
    """The oracle's e_c on the grid (the estimator's family fitted to the true current along
    the surveyed tracks, no noise, no dynamics), the estimate's e_c over it (≥ 1 unless the
    estimate beat the family's own noise-free fit), and over the floor max(oracle e_c, the
    estimate's own mean standard error on the grid): what the family can do along these tracks
    or what the data's noise leaves, whichever is larger (the oracle is noise-free, so in class
    it is often near exact and no noisy estimate comes within 1.5× of it)."""
    e_oracle = float(field_error(v_true, v_oracle).mean())
    floor = max(e_oracle, float(standard_error_mps), 1e-15)
    return {
        "flow.oracle_e_c_mean_mps": e_oracle,
        "flow.estimate_over_oracle": float(e_c_mean_mps / max(e_oracle, 1e-15)),
        "flow.estimate_over_floor": float(e_c_mean_mps / floor),
    }


def data_floor_metrics(v_true: np.ndarray, v_floor: np.ndarray | None, e_c_mean_mps: float,
                       oracle_e_c_mps: float, estimate: Any, floor: Any) -> dict:
    """The data floor: eq (7) on the estimator's own data (the same noisy log, the same twin)
    continued from the oracle's α — the minimum the data define in the basin of the family's
    best noise-free fit (a benchmark: it reads the truth through the oracle). Its e_c is what
    the data's noise and the twin's model error leave where the oracle is near exact; the
    estimate's e_c over max(oracle e_c, data floor e_c) is the search's own loss, and
    ``flow.search_loss`` = 1 when eq (7)'s residual at the floor is below the estimate's by a
    χ² difference of more than 1 (½Δ‖r‖² > σ̂²/2, σ̂² = ‖r‖² / (rows − unknowns) of the
    estimate): a basin the estimator's own objective prefers and its start did not reach.
    ``v_floor`` / ``floor`` None (eq 7's model not finite at the oracle's α): NaN."""
    if floor is None or v_floor is None:
        nan = float("nan")
        return {"flow.data_floor_e_c_mean_mps": nan, "flow.data_floor_residual_norm": nan,
                "flow.residual_norm": float(estimate.residual_norm),
                "flow.estimate_over_data_floor": nan, "flow.search_loss": -1}
    e_floor = float(field_error(v_true, v_floor).mean())
    reference = max(oracle_e_c_mps, e_floor, 1e-15)
    gain = 0.5 * (estimate.residual_norm**2 - floor.residual_norm**2)
    return {
        "flow.data_floor_e_c_mean_mps": e_floor,
        "flow.data_floor_residual_norm": float(floor.residual_norm),
        "flow.residual_norm": float(estimate.residual_norm),
        "flow.estimate_over_data_floor": float(e_c_mean_mps / reference),
        "flow.search_loss": int(gain > 0.5 * estimate.residual_variance),
    }


# --------------------------------------------------------------------------- topology (eq 8)


def topology_metrics(result: Any, ring_cost: float) -> dict:
    """Eq (8)'s cost of the planned topology (a :class:`~dtrepro.topology.TopologyResult`),
    whether it is proven optimal, the paper's ring's cost and the number of links."""
    return {
        "topology.cost": result.cost,
        "topology.optimal": int(bool(result.optimal)),
        "topology.ring_cost": ring_cost,
        "topology.edges": int(len(result.edges)),
    }


# --------------------------------------------------------------------------- energy (E_total)


def energy_metrics(ledgers: Mapping[str, Any]) -> dict:
    """Total communication energy (J) and message counts of the twin (``"dt"``) and no-twin
    ledgers (tables with an ``energy_J`` column): ``"nodt"`` the paper's baseline without DT
    models, and, when given, ``"nodt_model"`` (the method's model, real-time exchange) and
    ``"nodt_rejection"`` (the baseline with disturbance rejection); the ratio of each no-twin
    ledger to the twin's."""
    e_dt = float(ledgers["dt"]["energy_J"].sum())
    out: dict[str, float | int] = {
        "energy.dt_J": e_dt,
        "energy.messages_dt": int(len(ledgers["dt"])),
    }
    for name in ("nodt", "nodt_model", "nodt_rejection"):
        if name not in ledgers:
            continue
        e_no = float(ledgers[name]["energy_J"].sum())
        out[f"energy.{name}_J"] = e_no
        out[f"energy.ratio_{name}_over_dt"] = e_no / e_dt if e_dt > 0 else float("inf")
        out[f"energy.messages_{name}"] = int(len(ledgers[name]))
    return out
