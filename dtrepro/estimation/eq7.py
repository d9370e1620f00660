"""Eq (7) from a given start α^(0) (:func:`estimate_flow`) and the constant-current baseline
fitted to the same residuals (:func:`fit_constant_current`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from dtrepro.estimation.lsq import _gauss_newton
from dtrepro.estimation.problem import _field_change_function, _Problem
from dtrepro.estimation.results import FlowEstimate
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.flow import alpha_from_vector
from dtrepro.survey import SurveyLog


def _all_parameters(n_params: int) -> np.ndarray:
    """"all": every entry of α (ω, centres, widths)."""
    return np.ones(n_params, dtype=bool)


def _weights_only(n_params: int) -> np.ndarray:
    """"weights": the weights ω only (the layout fixed)."""
    return np.arange(n_params) % 5 == 0


# ``free``: the entries of α (row-major, 5P) eq (7) estimates
FREE_PARAMETERS: dict[str, Callable[[int], np.ndarray]] = {
    "all": _all_parameters,
    "weights": _weights_only,
}


def estimate_flow(
    log: SurveyLog,
    twin_theta: np.ndarray,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    initial_start_offsets: np.ndarray | None = None,
    frozen_layout: np.ndarray | None = None,
) -> FlowEstimate:
    """Estimate the RBF flow parameters α from a survey log (eq 4-7).

    Parameters
    ----------
    log : SurveyLog
        Sensor record (the only data; the truth is never read).
    twin_theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        The twin's vehicle parameters (may differ from the plant's).
    initial_alpha : ndarray, shape (P, 5)
        Start α^(0) (rows [ω_p, c_p^x, c_p^y, c_p^z, σ_p]); with ``free="weights"`` its layout
        (centres, widths) is kept.
    settings : EstimatorSettings
        Solver settings (:meth:`EstimatorSettings.from_config`).
    initial_start_offsets : ndarray, shape (N, 3), optional
        Start values of the nuisance start offsets δ_i (default zeros; used only with
        ``estimate_start``), e.g. those of a previous phase.
    frozen_layout : ndarray of bool, shape (P,), optional
        Neurons whose centre and width stay at α^(0) (their weight stays free): the
        identifiability rule of :func:`estimate_flow_data_start`.

    Returns
    -------
    FlowEstimate
        Never NaN: failures are in ``status`` and ``history``.
    """
    start = time.perf_counter()
    alpha0 = np.asarray(initial_alpha, dtype=float).reshape(-1, 5)
    if np.any(alpha0[:, 4] <= 0) or not np.all(np.isfinite(alpha0)):
        raise ValueError("initial α must be finite with widths σ_p > 0")
    params0 = alpha0.reshape(-1).copy()
    free = FREE_PARAMETERS[settings.free](params0.size)
    if frozen_layout is not None:
        frozen = np.asarray(frozen_layout, dtype=bool)
        if frozen.shape != (alpha0.shape[0],):
            raise ValueError(f"frozen_layout needs one flag per neuron ({alpha0.shape[0]})")
        free &= ~np.repeat(frozen, 5) | (np.arange(params0.size) % 5 == 0)
    problem = _Problem(log, twin_theta, settings, "rbf", params0, free)
    z0 = problem.z0.copy()
    if initial_start_offsets is not None and settings.estimate_start:
        offsets0 = np.asarray(initial_start_offsets, dtype=float)
        if offsets0.shape != (log.n_vehicles, 3) or not np.all(np.isfinite(offsets0)):
            raise ValueError(f"initial_start_offsets must be finite with shape "
                             f"({log.n_vehicles}, 3)")
        z0[problem.n_free:] = offsets0.ravel()

    def valid(z: np.ndarray) -> bool:
        params, _ = problem.split(z)
        return bool(np.all(np.isfinite(z)) and np.all(params[4::5] >= settings.min_width_m))

    # field-space stop: the estimate's current at the measured positions of the sampled instants
    change = (_field_change_function(problem, log.position_meas[problem.model.steps]
                                     .reshape(-1, 3))
              if settings.field_tol_mps > 0.0 else None)
    res = _gauss_newton(problem.residual, problem.residual_and_jacobian, z0,
                        problem.n_free, valid, settings, change)
    params, offsets = problem.split(res.z)
    return FlowEstimate(
        alpha=alpha_from_vector(params),
        initial_alpha=alpha0.copy(),
        iterations=res.iterations,
        converged=res.converged,
        status=res.status,
        history=res.history,
        seconds=time.perf_counter() - start,
        n_residuals=problem.n_residuals,
        free=settings.free,
        residual_norm=res.residual_norm,
        initial_residual_norm=res.initial_residual_norm,
        singular_values=res.singular_values,
        start_offsets=np.zeros((log.n_vehicles, 3)) if offsets is None else offsets,
        covariance=res.covariance,
        free_mask=free.copy(),
        normal_condition=res.normal_condition,
        predicted_min_residual_norm=res.predicted_min_residual_norm,
        prior_peak_speed_mps=settings.prior_peak_speed_mps if problem.n_prior else 0.0,
        prior_residual_scale=settings.prior_residual_scale if problem.n_prior else 1.0,
    )


def fit_constant_current(
    log: SurveyLog,
    twin_theta: np.ndarray,
    settings: EstimatorSettings,
) -> np.ndarray:
    """The baseline: the constant current v0 (m/s) that best fits the same residuals.

    The model side is the same twin model with v^c(p) ≡ v0 (3 parameters, linear to first order),
    on the same windows, pairs and start handling, solved by the same machinery (LM from v0 = 0).

    Returns
    -------
    ndarray, shape (3,)
        v0 (m/s).
    """
    # three parameters; compiled like the estimate (cached on disk)
    base = replace(settings, step_lambda=1.0, free="all", method="lm")
    problem = _Problem(log, twin_theta, base, "constant", np.zeros(3), np.ones(3, dtype=bool))
    res = _gauss_newton(problem.residual, problem.residual_and_jacobian, problem.z0, 3,
                        lambda z: bool(np.all(np.isfinite(z))), base)
    return problem.split(res.z)[0]
