"""The eq (7) problem on one log: the measured errors δ^E of eq (4)-(6), the residual
r(z) = V^E(α) − δ^E with the start offsets and the peak-speed prior, and its Jacobian.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dtrepro.estimation.results import EstimationError
from dtrepro.estimation.sampling import (
    SampleSchedule,
    _stack_errors,
    _stack_sensitivities,
    error_rows_kept,
    excluded_by_rule,
    sample_schedule,
)
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.estimation.twin_model import _rbf_field_function, _slot_schedule, _TwinModel
from dtrepro.survey import SurveyLog


@dataclass(frozen=True)
class MotionIntegralErrors:
    """The measured motion-integral errors δ^E of eq (4)-(6) and where they were sampled.

    Parameters
    ----------
    schedule : SampleSchedule
        Windows, instants and pairs.
    absolute : ndarray, shape (N, M, A, 3)
        e^A_i(t) = p_i,meas(t) − p̄_i(t) (m) at the absolute instants (A = 1: t = t^m).
    relative : ndarray, shape (n_pairs, M, S, 3)
        e^R_ij(t^m_s) = (p_j − p_i)_meas − (p̄_j − p̄_i) (m).
    dead_reckoned : ndarray, shape (N, n_s, 3)
        p̄ at the sampled steps ``schedule.steps`` (m), from the measured start.
    """

    schedule: SampleSchedule
    absolute: np.ndarray
    relative: np.ndarray
    dead_reckoned: np.ndarray

    @property
    def vector(self) -> np.ndarray:
        """δ^E of eq (6): [E^R (pairs, windows, instants); E^A (vehicles, windows)] flattened."""
        return np.concatenate([self.relative.reshape(-1), self.absolute.reshape(-1)])


def _zero_current_params(flow_kind: str, params: np.ndarray) -> np.ndarray:
    zero = np.array(params, dtype=float, copy=True)
    if flow_kind == "rbf":
        zero[0::5] = 0.0  # ω = 0: v ≡ 0 whatever the layout
    else:
        zero[:] = 0.0
    return zero


class _Problem:
    """Residual r(z) = V^E − δ^E and its Jacobian for one log.

    z = [free flow parameters; start offsets δ_i (3N, if ``estimate_start``)]. With the start
    offsets the model starts from p_i,meas(t^0) + δ_i and the t^0 measurement enters as one more
    absolute error, e^A_i(t^0) = p_i,meas(t^0) − (p_i,meas(t^0) + δ_i). Only the rows of
    δ^E that the data-validity rule keeps (``kept_rows``, :func:`error_rows_kept`) enter r.
    """

    def __init__(self, log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                 flow_kind: str, params0: np.ndarray, free: np.ndarray) -> None:
        self.schedule = sample_schedule(log.n_steps, log.n_vehicles, settings)
        self.params0 = np.array(params0, dtype=float)
        self.free = np.asarray(free, dtype=bool)
        self.estimate_start = settings.estimate_start
        self.model_kind = flow_kind
        self.model = self._twin_model(log, twin_theta, settings)
        self.slots = _slot_schedule(self.schedule, self.model.step_slot)
        self.n_vehicles = log.n_vehicles
        self.n_free = int(self.free.sum())
        measured = log.position_meas[self.model.steps].transpose(1, 0, 2)  # (N, n_s, 3)
        self.p_bar = self.model.positions(_zero_current_params(flow_kind, params0))
        self.delta_e = _stack_errors(measured - self.p_bar, self.slots)
        excluded = excluded_by_rule(log, twin_theta, settings)
        self.kept_rows = (np.ones(self.delta_e.size, dtype=bool) if excluded is None
                          else error_rows_kept(self.schedule, excluded))
        if not np.any(self.kept_rows):
            raise EstimationError("every eq (4)-(5) error is excluded by surface_band_samples: the "
                             "vehicles were in the twin's hull band from the start")
        n_errors = int(self.kept_rows.sum()) + (3 * log.n_vehicles if self.estimate_start else 0)
        # the prior on each neuron's peak speed (settings.prior_peak_speed_mps > 0): one row each
        self.prior_coefficient = (settings.prior_residual_scale
                                  / (np.e * settings.prior_peak_speed_mps)
                                  if flow_kind == "rbf" and settings.prior_peak_speed_mps > 0
                                  else 0.0)
        self.n_prior = self.params0.size // 5 if self.prior_coefficient else 0
        self.n_residuals = n_errors + self.n_prior
        # every error row is one axis of a position error: weight it per axis
        self.row_weights = np.tile(np.asarray(settings.axis_weights, dtype=float), n_errors // 3)
        self.z0 = np.concatenate([self.params0[self.free],
                                  np.zeros(3 * log.n_vehicles if self.estimate_start else 0)])

    def with_twin(self, log: SurveyLog, twin_theta: np.ndarray,
                  settings: EstimatorSettings) -> _Problem:
        """The same problem (rows, weights, δ^E, p̄) with the twin replay of other parameters
        ``twin_theta`` (N, nθ): r(z) = its positions − the measured ones on the same rows (p̄
        cancels), so the residual of another twin without its own p̄ or data-validity rule."""
        other = copy.copy(self)
        other.model = self._twin_model(log, twin_theta, settings)
        return other

    def _twin_model(self, log: SurveyLog, twin_theta: np.ndarray,
                    settings: EstimatorSettings) -> _TwinModel:
        """The twin replay of ``twin_theta`` on this problem's schedule, sensitivities in the
        free flow parameters."""
        sens_index = tuple(int(k) for k in np.flatnonzero(self.free))
        return _TwinModel(log, twin_theta, self.schedule, self.model_kind, self.params0.size,
                          sens_index, self.estimate_start, settings.backend, settings.current_at)

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Full flow parameters and start offsets (N, 3) from z."""
        params = self.params0.copy()
        params[self.free] = z[: self.n_free]
        offsets = z[self.n_free:].reshape(-1, 3) if self.estimate_start else None
        return params, offsets

    def prior_rows(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The peak-speed prior's rows k ω_p / σ_p² (k = s / (e S)) and their Jacobian in z
        (P rows; none without the prior)."""
        alpha = params.reshape(-1, 5)
        rows = self.prior_coefficient * alpha[:, 0] / alpha[:, 4] ** 2
        full = np.zeros((self.n_prior, params.size))
        index = np.arange(self.n_prior)
        full[index, 5 * index] = self.prior_coefficient / alpha[:, 4] ** 2
        full[index, 5 * index + 4] = -2.0 * rows / alpha[:, 4]
        jac = np.zeros((self.n_prior, self.z0.size))
        jac[:, :self.n_free] = full[:, self.free]
        return rows, jac

    def residual(self, z: np.ndarray) -> np.ndarray:
        params, offsets = self.split(z)
        v_e = _stack_errors(self.model.positions(params, offsets) - self.p_bar, self.slots)
        r = (v_e - self.delta_e)[self.kept_rows]
        r = np.concatenate([r, offsets.ravel()]) if offsets is not None else r
        if not self.n_prior:
            return self.row_weights * r
        return np.concatenate([self.row_weights * r, self.prior_rows(params)[0]])

    def residual_and_jacobian(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, jac = self._errors_and_jacobian(z)
        if not self.n_prior:
            return r, jac
        rows, prior_jac = self.prior_rows(self.split(z)[0])
        return np.concatenate([r, rows]), np.vstack([jac, prior_jac])

    def _errors_and_jacobian(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        params, offsets = self.split(z)
        pos, sens = self.model.positions_and_sensitivities(params, offsets)
        r = (_stack_errors(pos - self.p_bar, self.slots) - self.delta_e)[self.kept_rows]
        w = self.row_weights
        if offsets is None:
            return w * r, w[:, None] * _stack_sensitivities(sens, self.slots)[self.kept_rows]
        n, n_f = self.n_vehicles, self.n_free
        # expand each vehicle's own-start columns into the 3N start block
        full = np.zeros(sens.shape[:3] + (n_f + 3 * n,))
        full[..., :n_f] = sens[..., :n_f]
        for i in range(n):
            full[i, ..., n_f + 3 * i:n_f + 3 * i + 3] = sens[i, ..., n_f:]
        jac = _stack_sensitivities(full, self.slots)[self.kept_rows]
        start_rows = np.zeros((3 * n, n_f + 3 * n))
        start_rows[:, n_f:] = np.eye(3 * n)
        return (w * np.concatenate([r, offsets.ravel()]),
                w[:, None] * np.concatenate([jac, start_rows]))

    def errors(self) -> MotionIntegralErrors:
        m, s = self.schedule.relative_steps.shape
        n_rel = len(self.schedule.pairs) * m * s * 3
        rel = self.delta_e[:n_rel].reshape(len(self.schedule.pairs), m, s, 3)
        absolute = self.delta_e[n_rel:].reshape(self.n_vehicles, m, -1, 3)
        return MotionIntegralErrors(self.schedule, absolute, rel, self.p_bar)


def motion_integral_errors(log: SurveyLog, twin_theta: np.ndarray,
                           settings: EstimatorSettings) -> MotionIntegralErrors:
    """The measured errors δ^E of eq (4)-(6) from a survey log and the twin's parameters."""
    return _Problem(log, twin_theta, settings, "constant", np.zeros(3),
                    np.ones(3, dtype=bool)).errors()


def _field_change_function(problem: _Problem, points: np.ndarray
                           ) -> Callable[[np.ndarray, np.ndarray], float]:
    """rms over ``points`` (n, 3) of ‖v(p; α_new) − v(p; α_old)‖ (m/s) for iterates z of
    ``problem`` (the estimate's own eq (3) field, CasADi; never the truth)."""
    fun = _rbf_field_function(problem.params0.size, points.shape[0])
    pts = np.ascontiguousarray(points.T)

    def change(z_old: np.ndarray, z_new: np.ndarray) -> float:
        v_old = np.asarray(fun(problem.split(z_old)[0], pts))
        v_new = np.asarray(fun(problem.split(z_new)[0], pts))
        return float(np.sqrt(np.mean(np.sum((v_new - v_old) ** 2, axis=0))))

    return change
