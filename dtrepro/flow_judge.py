"""Yardsticks of the flow estimator: everything that reads a truth to judge an estimate.

The estimator (:mod:`dtrepro.estimation`) reads its log, the twin's parameters and its settings
only; this module is where the truth enters, to say how good an estimate is against what the
family and the data could give:

* the *oracle* (:func:`oracle_alpha`): the estimator's family fitted straight to the true current
  at the measured positions of every ``ORACLE_STRIDE``-th logged instant (no noise, no dynamics;
  :func:`fit_rbf_direct`), the estimate's α̂ competing as one more start;
* the *data floor* (:func:`data_floor`): eq (7) on the estimator's own log, twin and settings,
  continued from the oracle's α — the minimum the data define in the basin of the family's best
  noise-free fit;
* :func:`judge_against_truth`: both, as the metrics of :func:`dtrepro.metrics.oracle_metrics`
  and :func:`dtrepro.metrics.data_floor_metrics` on the e_c grid, and the calibration of the
  estimate's predictive σ̂ (:func:`dtrepro.metrics.calibration_metrics`).

No module of :mod:`dtrepro.estimation` imports this one (``tests/test_structure.py`` checks it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from dtrepro.estimation import (
    EstimatorSettings,
    FamilySettings,
    FlowEstimate,
    LocalCurrents,
    estimate_flow,
    fit_rbf_to_currents,
    static_fit_cost,
    static_start_candidates,
)
from dtrepro.flow import RBFField
from dtrepro.metrics import calibration_metrics, data_floor_metrics, oracle_metrics
from dtrepro.survey import SurveyLog

# the oracle samples the true current at every ORACLE_STRIDE-th logged instant (2 s) of each track
ORACLE_STRIDE = 40


ORACLE_FIT_ITERATIONS = 1000


def fit_rbf_direct(positions: np.ndarray, velocities: np.ndarray, n_neurons: int,
                   family: FamilySettings, settings: EstimatorSettings,
                   rng: np.random.Generator, sigma_mps: float = 1e-4,
                   extra_starts: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """The family fitted straight to current samples (no dynamics, no eq 7): the best of the
    same data-driven starts as the estimate (:func:`dtrepro.estimation.static_start_candidates`).

    Used as the oracle (the caller passes the true current along the surveyed tracks: what the
    family could do with perfect data); ``sigma_mps`` is the samples' nominal standard error
    (it only weighs the data against the start's weak layout prior). Each static fit may take
    ``ORACLE_FIT_ITERATIONS`` LM iterations (noise-free fits converge slowly along shallow
    directions; the estimate's starts stop at 200 and leave the rest to eq 7).
    ``extra_starts`` (e.g. the estimate α̂) are refined on the same samples and compete with
    the family's starts, so the oracle is at least as good as the estimate's own layout.
    """
    pts = np.asarray(positions, dtype=float).reshape(-1, 3)
    info = np.broadcast_to(np.eye(3) / sigma_mps**2, (len(pts), 3, 3)).copy()
    samples = LocalCurrents(pts, np.asarray(velocities, dtype=float).reshape(-1, 3), info,
                            np.zeros((0, 3)), 0)
    candidates = static_start_candidates(samples, n_neurons, family, settings, rng,
                                         ORACLE_FIT_ITERATIONS)
    for start in extra_starts:
        alpha, _ = fit_rbf_to_currents(samples, start, settings, ORACLE_FIT_ITERATIONS,
                                       jacobian="numpy")
        candidates.append((static_fit_cost(samples, alpha), alpha))
    return min(candidates, key=lambda pair: pair[0])[1]


def oracle_alpha(truth: Any, log: SurveyLog, settings: EstimatorSettings, family: Any,
                 estimate_alpha: np.ndarray, rng: np.random.Generator,
                 given_alpha: Callable[[], np.ndarray]) -> np.ndarray:
    """The benchmark, not the estimator (it reads the truth): the estimator's family (P̂ and
    start rule) fitted straight to the true current at the measured positions of every
    ``ORACLE_STRIDE``-th logged instant (no noise, no dynamics); the estimate's α̂ competes as
    one more start, so the oracle is never worse than the estimate's own layout refitted.

    ``family`` is the config section ``flow.estimator.family``; with ``start: truth_layout`` the
    oracle is one static fit from the truth's layout ``given_alpha()`` instead.
    """
    n_neurons = np.shape(estimate_alpha)[0]
    points = log.position_meas[::ORACLE_STRIDE].reshape(-1, 3)
    velocities = truth.velocity(points)
    if family.start == "truth_layout":
        info = np.broadcast_to(np.eye(3) * 1e8, (len(points), 3, 3)).copy()
        samples = LocalCurrents(points, velocities, info, np.zeros((0, 3)), 0)
        return fit_rbf_to_currents(samples, given_alpha(), settings)[0]
    return fit_rbf_direct(points, velocities, n_neurons, FamilySettings.from_config(family),
                          settings, rng, extra_starts=(np.asarray(estimate_alpha),))


def data_floor(log: SurveyLog, twin: np.ndarray, settings: EstimatorSettings,
               alpha_oracle: np.ndarray, offsets: np.ndarray) -> FlowEstimate | None:
    """The benchmark's second reference, not the estimator (it reads the truth through the
    oracle's α): eq (7) on the estimator's own log, twin and settings, started from the oracle's
    α and the estimate's start offsets — the minimum the data define in the basin of the
    family's best noise-free fit (:func:`dtrepro.metrics.data_floor_metrics`). None when eq (7)'s
    model is not finite there."""
    try:
        return estimate_flow(log, twin, np.asarray(alpha_oracle, dtype=float), settings,
                             offsets if settings.estimate_start else None)
    except ValueError as error:
        if "not finite at the initial parameters" not in str(error):
            raise
        return None


def judge_against_truth(truth: Any, log: SurveyLog, twin: np.ndarray,
                        settings: EstimatorSettings, est: FlowEstimate, family: Any,
                        points: np.ndarray, v_true: np.ndarray, e_c_mean: float,
                        standard_error_mps: float, rng: np.random.Generator,
                        given_alpha: Callable[[], np.ndarray],
                        sigma_mps: np.ndarray | None = None) -> dict:
    """The oracle's and the data floor's metrics of an estimate on the e_c grid ``points``
    (``v_true`` the true current there, ``e_c_mean`` the estimate's mean e_c, m/s): the data
    floor minimises the objective the estimate's eq (7) carried (its peak-speed prior). With
    ``sigma_mps`` (the estimate's predictive σ̂ at ``points``,
    :func:`dtrepro.estimation.field_uncertainty`) also its calibration against the truth
    (:func:`dtrepro.metrics.calibration_metrics`)."""
    alpha_oracle = oracle_alpha(truth, log, settings, family, est.alpha, rng, given_alpha)
    v_oracle = RBFField(alpha_oracle).velocity(points)
    floor = data_floor(log, twin, replace(settings,
                                          prior_peak_speed_mps=est.prior_peak_speed_mps,
                                          prior_residual_scale=est.prior_residual_scale),
                       alpha_oracle, est.start_offsets)
    v_floor = None if floor is None else RBFField(floor.alpha).velocity(points)
    oracle = oracle_metrics(v_true, v_oracle, e_c_mean, standard_error_mps)
    calibration = ({} if sigma_mps is None else
                   calibration_metrics(v_true, RBFField(est.alpha).velocity(points), sigma_mps))
    return {**oracle, **calibration,
            **data_floor_metrics(v_true, v_floor, e_c_mean, oracle["flow.oracle_e_c_mean_mps"],
                                 est, floor)}
