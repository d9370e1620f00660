"""Stage ``flow``: survey data, the eq (4)-(7) estimate of the RBF flow field, its e_c map.

Outputs in ``<out>/<scenario>/flow/``: ``alpha.json`` (true, initial, estimated α per neuron and
the iterations), ``field.csv`` (grid points with true and predicted velocity, e_c and the
constant-current baseline's error), ``history.csv`` (per iteration), ``metrics.json``
(:func:`dtrepro.metrics.flow_metrics`); the runner draws the Fig 2(c)-(e) / 5(c)-(e) / 7(c)-(e)
analogues from them. The estimator is given the survey log only: the guidance survey run here,
or (``flow.survey.source: swarm``) ``survey/log.json`` of the ``survey`` stage.
"""

from __future__ import annotations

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
from dtrepro.metrics import field_error, flow_metrics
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


def run(cfg: Scenario, ctx: StageContext) -> None:
    """Survey (or the ``survey`` stage's log), estimate (eq 2-7), baseline, artifacts; the runner
    draws Fig 2(c)-(e) from them."""
    _estimate(cfg, ctx)


def survey_log(cfg: Scenario, ctx: StageContext, truth) -> SurveyLog:
    """The data the estimator is given: the stand-in guidance survey, or with
    ``flow.survey.source: swarm`` the swarm's own windows written by the ``survey`` stage."""
    if cfg.flow.survey.source == "swarm":
        from dtrepro.stages.survey import log_from_document

        return log_from_document(ctx.read_json("survey", "log.json"))
    return guidance_log(cfg, ctx, truth)


def _estimate(cfg: Scenario, ctx: StageContext) -> None:
    truth = common.true_field(cfg)
    log = survey_log(cfg, ctx, truth)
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
    e_c = field_error(v_true, v_pred)
    e_base = field_error(v_true, v_base)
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
    metrics = flow_metrics(v_true, v_pred, v_base, est)
    metrics["flow.samples_per_window"] = int(settings.samples_per_window)
    metrics["flow.absolute_samples_per_window"] = int(settings.absolute_samples_per_window)
    ctx.writer.json("metrics.json", metrics)
    # wall times only here (and in the manifest): metrics.json is byte-identical across reruns
    ctx.writer.json(
        "timing.json",
        {"estimator_s": float(est.seconds), "estimator_init_s": float(est.init_seconds)},
    )
