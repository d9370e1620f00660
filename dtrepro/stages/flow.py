"""Stage ``flow``: survey data, the eq (4)-(7) estimate of the RBF flow field, its e_c map.

Outputs in ``<out>/<scenario>/flow/``: ``alpha.json`` (true, initial, estimated α per neuron and
the iterations), ``field.csv`` (grid points with true and predicted velocity, e_c, the
constant-current baseline's error and the predictive σ̂ with its parts), ``history.csv`` (per
iteration), ``metrics.json``
(:func:`dtrepro.metrics.flow_metrics`); the runner draws the Fig 2(c)-(e) / 5(c)-(e) / 7(c)-(e)
analogues from them. The estimator is given the survey log only: the guidance survey run here,
or (``flow.survey.source: swarm``) ``survey/log.json`` of the ``survey`` stage.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from dtrepro.config import Scenario
from dtrepro.context import StageContext
from dtrepro.estimation import (
    EstimatorSettings,
    FieldUncertainty,
    FlowEstimate,
    StartInputs,
    TwinParameterEstimate,
    estimate,
    estimate_flow_and_twin,
    field_uncertainty,
    fit_constant_current,
    surface_band_exclusion,
)
from dtrepro.flow import RBFField, UniformField, field_on_grid
from dtrepro.flow_judge import judge_against_truth
from dtrepro.formation import desired_positions
from dtrepro.metrics import field_error, flow_metrics, uncertainty_metrics
from dtrepro.stages import common
from dtrepro.survey import GuidanceGains, SensorNoise, SurveyLog, run_survey
from dtrepro.survey_plan import carrot_goals, coverage_path, operating_box


def initial_alpha(cfg: Scenario) -> np.ndarray:
    """α^(0) of ``flow.estimator.family.start: truth_layout`` (reads the truth: a labelled
    reading): the truth's own layout shifted and widened, with ω = scale·0."""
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
    return operating_box(pts, np.asarray(cfg.flow.grid_margin_m))


def survey_goals(cfg: Scenario) -> np.ndarray:
    """The survey's goals (``flow.survey.plan``, :mod:`dtrepro.survey_plan`): the desired
    positions in the formation (N, 3), depth kept at or below ``max_goal_depth_m``
    ("formation"), or each AUV's carrot along its coverage legs at every step (K, N, 3)."""
    survey = cfg.flow.survey
    if survey.plan == "coverage":
        lower, upper = operating_region(cfg)
        paths = coverage_path(np.asarray(cfg.swarm.start_positions_m), lower, upper,
                              survey.coverage_legs, survey.max_goal_depth_m)
        return carrot_goals(paths, survey.guidance_max_speed_mps, survey.dt_s, survey.n_steps)
    goals = desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m)
    goals[:, 2] = np.minimum(goals[:, 2], survey.max_goal_depth_m)
    return goals


def guidance_log(cfg: Scenario, ctx: StageContext, truth) -> SurveyLog:
    """Survey data from the stand-in guidance along the plan ``flow.survey.plan``
    (:func:`survey_goals`)."""
    return run_survey(
        common.plant_theta(cfg),
        truth,
        np.asarray(cfg.swarm.start_positions_m),
        survey_goals(cfg),
        cfg.flow.survey.duration_s,
        cfg.flow.survey.dt_s,
        SensorNoise.from_config(cfg.sensors),
        ctx.sub_rng("survey"),
        cfg.vehicle.thrust_limits,
        start_yaw=cfg.swarm.start_yaw_rad,
        gains=GuidanceGains.from_config(cfg.flow.survey),
    )


def model_order_known(cfg: Scenario) -> bool:
    """Whether P̂ is the truth's own neuron count (the reading "model order known"): with
    ``n_neurons: known`` and an RBF truth (``rbf`` or ``random``); an out-of-class truth has no
    neuron count, and "known" then means the scenario's declared one."""
    return cfg.flow.estimator.family.n_neurons == "known" and cfg.flow.truth in ("rbf", "random")


def resolved_n_neurons(cfg: Scenario) -> int | str:
    """P̂ of ``flow.estimator.family.n_neurons``: an int, "select", or for "known" the truth's
    neuron count — the scenario's ``flow.neuron_widths_m`` for ``truth: rbf``, the random
    ocean's own draw P* for ``truth: random`` (the reading "model order known"), and the
    scenario's declared count for an out-of-class truth (which has none)."""
    n = cfg.flow.estimator.family.n_neurons
    if n != "known":
        return n
    if cfg.flow.truth == "random":
        return int(np.shape(common.random_ocean(cfg).field.alpha)[0])
    return len(cfg.flow.neuron_widths_m)


def _fit(cfg: Scenario, ctx: StageContext, log: SurveyLog, twin: np.ndarray,
         settings: EstimatorSettings) -> FlowEstimate:
    """Eq (4)-(7) from the start ``flow.estimator.start_name`` names
    (:data:`dtrepro.estimation.START_STRATEGIES`): the family's data-driven start (default,
    reads no truth) or a start from the truth's layout (:func:`initial_alpha`, read only by
    those starts)."""
    e = cfg.flow.estimator
    inputs = StartInputs.from_config(e, resolved_n_neurons(cfg), ctx.sub_rng("estimator_start"),
                                     lambda: initial_alpha(cfg))
    return estimate(log, twin, settings, inputs, e.start_name)


def _identifiability_and_oracle(cfg: Scenario, ctx: StageContext, truth, log: SurveyLog,
                                twin: np.ndarray, settings: EstimatorSettings, est: FlowEstimate,
                                points: np.ndarray, v_true: np.ndarray, e_c_mean: float,
                                uncertainty: FieldUncertainty) -> dict:
    """Metrics that say what the data determine: the estimate's standard error on the grid,
    the oracle's e_c and the data floor's and the calibration of the predictive σ̂
    (:func:`dtrepro.flow_judge.judge_against_truth`, the one place that reads the truth to
    judge the estimate) and the readings of the estimator's family."""
    family = cfg.flow.estimator.family
    se = uncertainty.fit_mps
    judged = judge_against_truth(truth, log, twin, settings, est, family, points, v_true,
                                 e_c_mean, float(se.mean()), ctx.sub_rng("oracle_start"),
                                 lambda: initial_alpha(cfg), uncertainty.sigma_mps)
    return {
        "flow.estimate_standard_error_mps": float(se.mean()),
        **judged,
        "flow.selected_n_neurons": int(est.selected_n_neurons),
        # the scale S (m/s) of eq (7)'s peak-speed prior (0: none, the paper's eq 7)
        "flow.eq7_speed_prior_mps": float(est.prior_peak_speed_mps),
        "flow.reading_model_order_known": int(model_order_known(cfg)),
        "flow.reading_start_reads_truth": int(family.start == "truth_layout"),
    }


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


class FlowFit(NamedTuple):
    """What :func:`estimate_on_grid` computes: the data, the estimate, the constant-current
    baseline v0 (m/s) and the three fields (m/s) on the e_c grid ``points`` (m)."""

    truth: Any
    log: SurveyLog
    twin: np.ndarray
    settings: EstimatorSettings
    estimate: FlowEstimate
    baseline_mps: np.ndarray
    points: np.ndarray
    v_true: np.ndarray
    v_pred: np.ndarray
    v_base: np.ndarray
    twin_estimate: TwinParameterEstimate | None = None


def estimate_on_grid(cfg: Scenario, ctx: StageContext) -> FlowFit:
    """The survey data, the eq (4)-(7) estimate, the constant-current baseline and their fields
    on the grid over the operating region (the stage without its oracle and artifacts; the CI
    acceptance test over seeds runs this)."""
    truth = common.true_field(cfg)
    log = survey_log(cfg, ctx, truth)
    twin = common.twin_theta(cfg)
    settings = EstimatorSettings.from_config(cfg.flow.estimator).fit_sampling_to_log(log.n_steps)
    est = _fit(cfg, ctx, log, twin, settings)
    twin_estimate = None
    if cfg.flow.estimator.twin_parameters == "estimated":
        est, twin_estimate = estimate_flow_and_twin(log, twin, settings, est,
                                                    twin_prior_fractions(cfg))
        twin = twin_estimate.theta  # the baseline, σ̂ and the judges see the twin estimated
    v0 = fit_constant_current(log, twin, settings)
    lower, upper = operating_region(cfg)
    shape = tuple(cfg.flow.grid_shape)
    points, v_true = field_on_grid(truth, lower, upper, shape)
    _, v_pred = field_on_grid(RBFField(est.alpha), lower, upper, shape)
    _, v_base = field_on_grid(UniformField(v0), lower, upper, shape)
    return FlowFit(truth, log, twin, settings, est, v0, points, v_true, v_pred, v_base,
                   twin_estimate)


def twin_prior_fractions(cfg: Scenario) -> dict[str, float]:
    """``flow.uncertainty.twin_prior`` as group -> relative 1σ (each field ``<group>_fraction``
    names a group of :data:`dtrepro.estimation.TWIN_PARAMETER_GROUPS`)."""
    prior = cfg.flow.uncertainty.twin_prior
    return {name.removesuffix("_fraction"): float(value) for name, value in prior}


def uncertainty_on_grid(cfg: Scenario, fit: FlowFit) -> FieldUncertainty:
    """The estimate's predictive σ̂ on the grid (:func:`dtrepro.estimation.field_uncertainty`):
    the twin's prior uncertainty ``flow.uncertainty.twin_prior`` of the groups not estimated
    with α (the fit's covariance holds those that were), the family's segment lengths."""
    estimated = {} if fit.twin_estimate is None else fit.twin_estimate.factors
    fractions = {group: width for group, width in twin_prior_fractions(cfg).items()
                 if group not in estimated}
    return field_uncertainty(fit.log, fit.twin, fit.settings, fit.estimate, fit.points,
                             fractions, tuple(cfg.flow.estimator.family.segment_s))


def _estimate(cfg: Scenario, ctx: StageContext) -> None:
    fit = estimate_on_grid(cfg, ctx)
    truth, log, twin, settings, est, v0, points, v_true, v_pred, v_base, twin_estimate = fit
    started = time.perf_counter()
    uncertainty = uncertainty_on_grid(cfg, fit)
    uncertainty_s = time.perf_counter() - started
    alpha0 = est.initial_alpha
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
        "sigma_mps": uncertainty.sigma_mps,
        "sigma_fit_mps": uncertainty.fit_mps,
        "sigma_twin_mps": uncertainty.twin_mps,
        "sigma_misfit_mps": uncertainty.misfit_mps,
        "coverage_gap": uncertainty.coverage_gap,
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
            "start": cfg.flow.estimator.family.start,
            "frozen_neurons": np.asarray(est.frozen_neurons).tolist(),
            "selection_bic": {str(k): float(v) for k, v in est.selection_criterion.items()},
            **({} if twin_estimate is None else {"twin": twin_estimate.as_document()}),
        },
    )
    ctx.writer.csv("history.csv", list(est.history))
    metrics = flow_metrics(v_true, v_pred, v_base, est)
    metrics.update(uncertainty_metrics(uncertainty, v_pred, e_c,
                                       cfg.flow.uncertainty.identifiable_sigma_fraction))
    metrics.update(_identifiability_and_oracle(cfg, ctx, truth, log, twin, settings, est, points,
                                               v_true, float(e_c.mean()), uncertainty))
    if twin_estimate is not None:
        for group, factor in twin_estimate.factors.items():
            metrics[f"flow.twin_factor_{group}"] = factor
            metrics[f"flow.twin_factor_{group}_standard_error"] = (
                twin_estimate.standard_errors[group])
    metrics["flow.samples_per_window"] = int(settings.samples_per_window)
    metrics["flow.absolute_samples_per_window"] = int(settings.absolute_samples_per_window)
    band = surface_band_exclusion(log, twin, settings)
    metrics["flow.surface_band_rows_excluded"] = int(band["rows_excluded"])
    metrics["flow.surface_band_rows_excluded_fraction"] = band["rows_excluded"] / band["rows"]
    metrics["flow.surface_band_samples_fraction"] = band["samples_in_band_fraction"]
    ctx.writer.json("metrics.json", metrics)
    # wall times only here (and in the manifest): metrics.json is byte-identical across reruns
    ctx.writer.json(
        "timing.json",
        {"estimator_s": float(est.seconds), "estimator_init_s": float(est.init_seconds),
         "uncertainty_s": float(uncertainty_s)},
    )
