"""Stage ``flow``: survey data, the eq (4)-(7) estimate of the RBF flow field, its e_c map.

Outputs in ``<out>/<scenario>/flow/``: ``alpha.json`` (true, initial, estimated α per neuron and
the iterations), ``field.csv`` (grid points with true and predicted velocity, e_c and the
constant-current baseline's error), ``history.csv`` (per iteration), ``metrics.json`` and the
Fig 2(c)-(e) / 5(c)-(e) / 7(c)-(e) analogues. The estimator is given the survey log only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtrepro.config import Scenario
from dtrepro.estimation import (
    EstimatorSettings,
    estimate_flow,
    estimate_flow_local_currents,
    estimate_flow_weights_first,
    fit_constant_current,
)
from dtrepro.flow import RBFField, UniformField, field_on_grid
from dtrepro.formation import desired_positions
from dtrepro.runner import StageContext
from dtrepro.stages import common
from dtrepro.survey import GuidanceGains, SensorNoise, SurveyLog, run_survey


def initial_alpha(cfg: Scenario) -> np.ndarray:
    """α^(0): the configured layout shifted and widened, with ω = scale·0 (documented start)."""
    e = cfg.flow.estimator
    alpha = common.layout_alpha(cfg).copy()
    alpha[:, 0] = e.initial_omega_scale
    alpha[:, 1:4] += np.asarray(e.initial_centre_shift_m)
    alpha[:, 4] *= e.initial_width_scale
    return alpha


def operating_region(cfg: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Box of the start and desired final positions grown by ``flow.grid_margin_m`` (z ≤ 0)."""
    pts = np.vstack(
        [
            np.asarray(cfg.swarm.start_positions_m),
            desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m),
        ]
    )
    margin = np.asarray(cfg.flow.grid_margin_m)
    lower, upper = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    upper[2] = min(upper[2], 0.0)
    return lower, upper


def guidance_log(cfg: Scenario, ctx: StageContext, truth) -> SurveyLog:
    """Survey data from the stand-in guidance towards the formation at the target."""
    goals = desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m)
    goals[:, 2] = np.minimum(goals[:, 2], cfg.flow.survey.max_goal_depth_m)
    return run_survey(
        common.plant_theta(cfg),
        truth,
        np.asarray(cfg.swarm.start_positions_m),
        goals,
        cfg.flow.survey.duration_s,
        cfg.flow.survey.dt_s,
        SensorNoise.from_config(cfg.sensors),
        ctx.sub_rng("survey"),
        cfg.vehicle.thrust_limits,
        start_yaw=cfg.swarm.start_yaw_rad,
        gains=GuidanceGains.from_config(cfg.flow.survey),
    )


def swarm_log(cfg: Scenario, ctx: StageContext) -> SurveyLog:
    """Survey data from the swarm's own first windows (``flow.survey.source: swarm``).

    The learned swarm (eq 10-17, planned topology, exchange at every step) runs for
    ``flow.survey.duration_s`` with no knowledge of the current (the controllers' flow is the
    configured layout with ω = 0); the log is what its sensors measured and the thrust applied.
    """
    from dtrepro.simulate import VARIANTS, simulate
    from dtrepro.stages import simulate as sim_stage
    from dtrepro.stages.topology import plan_for

    result, _ = plan_for(cfg)
    links = np.asarray(result.edges, dtype=int).reshape(-1, 2)
    no_current = RBFField(common.layout_alpha(cfg))
    _, policies = sim_stage.learn(cfg, ctx, no_current, links)
    setup = sim_stage.build_setup(cfg, links, no_current, policies["auv"], policies["twin"])
    setup = replace(setup, horizon_s=cfg.flow.survey.duration_s, dt_s=cfg.flow.survey.dt_s)
    res = simulate(setup, VARIANTS["no-dt"], ctx.sub_rng("survey"))
    return SurveyLog(
        t=res.t,
        position_meas=res.position_meas,
        yaw_meas=res.yaw_meas,
        tau_applied=res.tau,
        initial_velocity=np.zeros((cfg.swarm.n_auv, 4)),
        dt=cfg.flow.survey.dt_s,
    )


def run(cfg: Scenario, ctx: StageContext) -> None:
    """Survey, estimate (eq 2-7), baseline, artifacts; Fig 2(c)-(e) is drawn by a worker that
    loads the plotting stack while the estimator runs."""
    from dtrepro.figures import BackgroundFigure

    with BackgroundFigure(module="flow_fields") as figure:
        _estimate(cfg, ctx)
        figure.render("flow_fields", ctx.writer, cfg.name)


def _estimate(cfg: Scenario, ctx: StageContext) -> None:
    truth = common.true_field(cfg)
    log = (
        swarm_log(cfg, ctx) if cfg.flow.survey.source == "swarm" else guidance_log(cfg, ctx, truth)
    )
    twin = common.twin_theta(cfg)
    settings = EstimatorSettings.from_config(cfg.flow.estimator).fit_sampling_to_log(log.n_steps)
    alpha0 = initial_alpha(cfg)
    if cfg.flow.estimator.start_strategy == "weights_first":
        est = estimate_flow_weights_first(
            log, twin, alpha0, settings, cfg.flow.estimator.weight_phase_iterations
        )
    elif cfg.flow.estimator.start_strategy == "local_currents":
        est = estimate_flow_local_currents(
            log, twin, alpha0, settings, cfg.flow.estimator.init_segment_s
        )
    else:
        est = estimate_flow(log, twin, alpha0, settings)
    v0 = fit_constant_current(log, twin, settings)

    lower, upper = operating_region(cfg)
    shape = tuple(cfg.flow.grid_shape)
    points, v_true = field_on_grid(truth, lower, upper, shape)
    _, v_pred = field_on_grid(RBFField(est.alpha), lower, upper, shape)
    _, v_base = field_on_grid(UniformField(v0), lower, upper, shape)
    e_c = np.linalg.norm(v_true - v_pred, axis=1)
    e_base = np.linalg.norm(v_true - v_base, axis=1)
    field = {
        "x": points[:, 0],
        "y": points[:, 1],
        "z": points[:, 2],
        "vx_true": v_true[:, 0],
        "vy_true": v_true[:, 1],
        "vz_true": v_true[:, 2],
        "vx_pred": v_pred[:, 0],
        "vy_pred": v_pred[:, 1],
        "vz_pred": v_pred[:, 2],
        "e_c": e_c,
        "e_c_baseline": e_base,
    }
    ctx.writer.csv("field.csv", field)
    true_alpha = getattr(truth, "alpha", None)
    ctx.writer.json(
        "alpha.json",
        {
            "columns": ["omega_m2_s", "cx_m", "cy_m", "cz_m", "sigma_m"],
            "true": None if true_alpha is None else np.asarray(true_alpha).tolist(),
            "truth_kind": cfg.flow.truth,
            "initial": alpha0.tolist(),
            "estimated": np.asarray(est.alpha).tolist(),
            "iterations": est.iterations,
            "converged": est.converged,
            "status": est.status,
            "baseline_constant_current_mps": np.asarray(v0).tolist(),
        },
    )
    ctx.writer.csv("history.csv", list(est.history))
    rmse = float(np.sqrt(np.mean(np.sum((v_true - v_pred) ** 2, axis=1))))
    metrics = {
        "flow.e_c_mean_mps": float(e_c.mean()),
        "flow.e_c_max_mps": float(e_c.max()),
        "flow.rmse_mps": rmse,
        "flow.baseline_e_c_mean_mps": float(e_base.mean()),
        "flow.baseline_over_estimate": float(e_base.mean() / max(e_c.mean(), 1e-15)),
        "flow.true_speed_mean_mps": float(np.linalg.norm(v_true, axis=1).mean()),
        "flow.iterations": int(est.iterations),
        "flow.converged": int(bool(est.converged)),
        "flow.n_residuals": int(est.n_residuals),
        "flow.init_iterations": int(est.init_iterations),
        "flow.samples_per_window": int(settings.samples_per_window),
        "flow.absolute_samples_per_window": int(settings.absolute_samples_per_window),
    }
    ctx.writer.json("metrics.json", metrics)
    # wall times only here (and in the manifest): metrics.json is byte-identical across reruns
    ctx.writer.json(
        "timing.json",
        {"estimator_s": float(est.seconds), "estimator_init_s": float(est.init_seconds)},
    )
