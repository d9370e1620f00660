"""What the flow estimate does not know: its predictive uncertainty σ̂ (m/s) on a set of points.

Eq (7)'s own covariance (:func:`dtrepro.estimation.field_standard_error`, σ̂² (LᵀL)⁺ through
eq 3) is the spread the sensor noise alone would leave if the twin were exact, the family held
the truth and the residuals were independent. On the surveys here none of the three holds, and
that covariance is 5-70× smaller than the actual e_c (docs/benchmarks.md, "The predictive σ̂"). The
predictive uncertainty adds the two causes the data can measure, each from the log, the twin's
parameters and the estimate only (never the truth):

* **the twin's parameters** (:func:`twin_parameter_spread`): the twin's prior Ξ^DT is known only
  to a stated relative standard deviation per group (mass, added mass, linear and quadratic
  damping; ``flow.uncertainty.twin_prior``). Eq (7) absorbs a parameter error into the field;
  to first order the shift is Δz = −(JᵀJ)⁺ Jᵀ Δr, Δr the residual change when the group is
  moved by one standard deviation (central differences of the same twin replay), and the field
  moves by G Δz (G = ∂v/∂α of eq 3). The groups are taken as independent, each common to every
  vehicle (the twins share one prior).
* **the data's misfit and coverage** (:func:`misfit_and_coverage`): the local currents of the
  data start (constant currents on short segments of each track, :func:`local_currents`, with
  their own information matrices) are a field-space view of the same log that does not go
  through the RBF family. Their mean squared disagreement with the local currents of the
  estimate's own noise-free replay (:func:`estimate_replay`, fitted the same way so the segment
  fit's own bias cancels) beyond their noise, m² = mean ‖û_s − u_s‖² − mean tr Σ_s (≥ 0), is
  the estimate's error where the vehicles went. Away from the segments the data say nothing:
  there the error may be as large as the current itself, A² = mean ‖u_s‖² − mean tr Σ_s. A
  Gaussian-process posterior variance fraction f(x) ∈ [0, 1] (squared-exponential kernel of
  length ℓ = √2 × the estimate's median width σ_p, the correlation length of a field of
  Gaussian neurons; observed at the segment positions, a jitter nugget only: f says where
  the segments are, not how noisy their currents are) blends the
  two: σ²_misfit(x) = (1 − f) m² + f A². Of the family's segment lengths the one giving the
  largest σ²_misfit over the points is kept.

σ̂² = σ²_fit + σ²_twin + σ²_misfit. The parts are returned apart, so a figure or metric can say
which dominates. The calibration of σ̂ against the truth (the share of points with
|v̂ − v| ≤ 2σ̂) is judged outside the estimator, in :mod:`dtrepro.flow_judge`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dtrepro.dynamics import THETA_INDEX
from dtrepro.estimation.diagnostics import field_parameter_jacobian
from dtrepro.estimation.problem import _Problem
from dtrepro.estimation.results import FlowEstimate
from dtrepro.estimation.sampling import SampleSchedule, excluded_by_rule
from dtrepro.estimation.segment_currents import LocalCurrents, local_currents
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.estimation.twin_model import _TwinModel
from dtrepro.survey import SurveyLog


def _named(prefix: str) -> tuple[int, ...]:
    """The entries of θ whose names start with ``prefix`` (:data:`THETA_INDEX`)."""
    return tuple(k for name, k in THETA_INDEX.items() if name.startswith(prefix))


#: the twin's parameter groups -> the entries of θ each scales: "mass" scales the displaced volume
#: with the mass (the twin's trim kept: inertia only), "weight" the mass alone (W − B moves:
#: ``vehicle.twin.weight_factor``'s kind of error, which the data cannot tell from a uniform
#: vertical current)
TWIN_PARAMETER_GROUPS: dict[str, tuple[int, ...]] = {
    "mass": (THETA_INDEX["mass_kg"], THETA_INDEX["volume_m3"]),
    "weight": (THETA_INDEX["mass_kg"],),
    "added_mass": _named("added_mass_"),
    "linear_damping": _named("linear_damping_"),
    "quadratic_damping": _named("quadratic_damping_"),
}

#: the correlation length of a field of Gaussian neurons of width σ_p: the autocorrelation of
#: exp(−|x|²/2σ²) is exp(−|x|²/4σ²), a squared-exponential kernel of length √2 σ
CORRELATION_PER_WIDTH = float(np.sqrt(2.0))
#: the coverage gap's relative nugget: f measures where the segments are, not how noisy their
#: currents are (the noise is eq 7's covariance's part); a jitter that keeps K + nugget I
#: positive definite for segments much closer than ℓ
COVERAGE_NUGGET = 1e-6


@dataclass(frozen=True)
class FieldUncertainty:
    """The predictive uncertainty of an estimated current at n points and its parts (m/s).

    Parameters
    ----------
    sigma_mps : ndarray, shape (n,)
        σ̂ = √(σ²_fit + σ²_twin + σ²_misfit): the standard deviation of the speed error
        ‖v̂ − v‖ that the data and the twin's prior leave (per point, all three axes).
    fit_mps, twin_mps, misfit_mps : ndarray, shape (n,)
        Eq (7)'s own standard error, the twin's parameter uncertainty propagated, and the
        misfit/coverage part.
    coverage_gap : ndarray, shape (n,)
        f(x) ∈ [0, 1] of the segment length that gave the largest misfit part: 0 where the
        segments determine the current, 1 where they say nothing.
    misfit_scale_mps, far_scale_mps : float
        m and A of the segment length that gave the misfit part.
    twin_group_mps : dict
        Mean over the points of each twin group's field shift (m/s).
    """

    sigma_mps: np.ndarray
    fit_mps: np.ndarray
    twin_mps: np.ndarray
    misfit_mps: np.ndarray
    coverage_gap: np.ndarray
    misfit_scale_mps: float
    far_scale_mps: float
    twin_group_mps: dict


def _estimate_problem(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                      estimate: FlowEstimate) -> tuple[_Problem, np.ndarray]:
    """Eq (7)'s problem at the estimate (its free parameters, start offsets, prior rows) and z."""
    params = np.asarray(estimate.alpha, dtype=float).reshape(-1)
    problem = _Problem(log, twin_theta, settings, "rbf", params, estimate.free_mask)
    offsets = np.asarray(estimate.start_offsets).ravel() if settings.estimate_start else []
    return problem, np.concatenate([params[estimate.free_mask], offsets])


def twin_parameter_spread(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                          estimate: FlowEstimate, points: np.ndarray,
                          fractions: Mapping[str, float],
                          field_jacobian: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Standard deviation (m/s) of the estimated current at ``points`` (n, 3) from the twin's
    parameter uncertainty (``fractions``: group of :data:`TWIN_PARAMETER_GROUPS` -> relative
    1σ), to first order: each group moved by ±1σ, the residual change Δr by central
    differences, the fit's shift Δz = −(JᵀJ)⁺ Jᵀ Δr, the field's G Δz; groups independent.

    Returns the per-point standard deviation and each group's mean field shift (m/s).
    """
    theta = np.array(np.broadcast_to(twin_theta, (log.n_vehicles, np.shape(twin_theta)[-1])),
                     dtype=float)
    problem, z = _estimate_problem(log, theta, settings, estimate)
    _, jac = problem.residual_and_jacobian(z)
    normal_inverse = np.linalg.pinv(jac.T @ jac, hermitian=True)
    grads = (field_parameter_jacobian(estimate.alpha, estimate.free_mask, points)
             if field_jacobian is None else field_jacobian)
    variance = np.zeros(len(points))
    groups: dict[str, float] = {}
    for name, fraction in fractions.items():
        if fraction <= 0:  # not uncertain: no part, no metric
            continue
        index = list(TWIN_PARAMETER_GROUPS[name])
        moved = []
        for sign in (1.0, -1.0):
            other = theta.copy()
            other[:, index] *= 1.0 + sign * fraction
            moved.append(problem.with_twin(log, other, settings).residual(z))
        delta_r = 0.5 * (moved[0] - moved[1])
        delta_z = -normal_inverse @ (jac.T @ delta_r)
        shift = np.einsum("nij,j->ni", grads, delta_z[: problem.n_free])
        variance += np.sum(shift**2, axis=1)
        groups[name] = float(np.linalg.norm(shift, axis=1).mean())
    return np.sqrt(variance), groups


def coverage_gap(samples: np.ndarray, points: np.ndarray, length_m: float,
                 nugget: float) -> np.ndarray:
    """f(x) = 1 − k(x)ᵀ (K + nugget I)⁻¹ k(x) ∈ [0, 1] of a unit-variance squared-exponential
    Gaussian process of length ``length_m`` observed at ``samples`` (m, (s, 3)) with relative
    noise variance ``nugget``: the share of the prior variance left at ``points`` (n, 3)."""
    def kernel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=2)
        return np.exp(-0.5 * d2 / length_m**2)

    gram = kernel(samples, samples) + max(nugget, 1e-9) * np.eye(len(samples))
    cross = kernel(points, samples)
    solved = np.linalg.solve(gram, cross.T)
    return np.clip(1.0 - np.einsum("ns,sn->n", cross, solved), 0.0, 1.0)


def estimate_replay(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                    estimate: FlowEstimate) -> SurveyLog:
    """The log the twin would have recorded under the estimated current: eq (7)'s own model
    (the same thrust, heading and current lookup, the estimated start offsets) replayed at every
    step, noise free — what the estimate predicts the data to be."""
    k = log.n_steps
    steps = np.arange(1, k + 1)
    schedule = SampleSchedule(np.array([k]), steps[None, :], steps[None, :], ())
    params = np.asarray(estimate.alpha, dtype=float).reshape(-1)
    model = _TwinModel(log, twin_theta, schedule, "rbf", params.size, (), False,
                       settings.backend, settings.current_at)
    offsets = np.asarray(estimate.start_offsets, dtype=float) if settings.estimate_start else None
    start = log.position_meas[0] + (0.0 if offsets is None else offsets)
    positions = np.concatenate([start[None], model.positions(params, offsets).transpose(1, 0, 2)])
    return SurveyLog(log.t, positions, log.yaw_meas, log.tau_applied, log.initial_velocity, log.dt)


def _common_segments(a: LocalCurrents, b: LocalCurrents) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``a`` and ``b`` of the segments both kept (same vehicle, same first step)."""
    keys_a = [tuple(row) for row in np.asarray(a.segments)]
    where_b = {tuple(row): j for j, row in enumerate(np.asarray(b.segments))}
    pairs = [(i, where_b[key]) for i, key in enumerate(keys_a) if key in where_b]
    index = np.array(pairs, dtype=int).reshape(-1, 2)
    return index[:, 0], index[:, 1]


def misfit_and_coverage(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                        estimate: FlowEstimate, points: np.ndarray,
                        segment_s: tuple[float, ...]
                        ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """σ_misfit (m/s) at ``points``: (1 − f) m² + f A² per segment length, the largest kept
    (module docstring). The local currents of the data are compared with those of the
    estimate's own replay (:func:`estimate_replay`) fitted the same way, so the segment fit's
    own bias (a constant current over a segment of a varying current, the heading's coupling)
    cancels. Returns σ_misfit, and f, m and A (m/s) of the length that gave it."""
    length_m = CORRELATION_PER_WIDTH * float(np.median(np.asarray(estimate.alpha)[:, 4]))
    excluded = excluded_by_rule(log, twin_theta, settings)
    replay = estimate_replay(log, twin_theta, settings, estimate)
    best = (np.zeros(len(points)), np.zeros(len(points)), 0.0, 0.0)
    for seconds in segment_s:
        data = estimate.local_currents.get(float(seconds))  # the data start's own
        if data is None:
            data = local_currents(log, twin_theta, float(seconds), settings.axis_weights,
                                  excluded=excluded)
        predicted = local_currents(replay, twin_theta, float(seconds), settings.axis_weights,
                                   excluded=excluded)
        mine, theirs = _common_segments(data, predicted)
        if mine.size == 0:
            continue
        noise = float(np.mean(np.trace(np.linalg.inv(data.information[mine]), axis1=1,
                                       axis2=2)))
        misfit = data.currents[mine] - predicted.currents[theirs]
        m2 = max(float(np.mean(np.sum(misfit**2, axis=1))) - noise, 0.0)
        a2 = max(float(np.mean(np.sum(data.currents[mine] ** 2, axis=1))) - noise, 0.0)
        gap = coverage_gap(data.positions[mine], points, length_m, COVERAGE_NUGGET)
        variance = (1.0 - gap) * m2 + gap * a2
        if variance.sum() >= best[0].sum():
            best = (variance, gap, float(np.sqrt(m2)), float(np.sqrt(a2)))
    return np.sqrt(best[0]), best[1], best[2], best[3]


def field_uncertainty(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                      estimate: FlowEstimate, points: np.ndarray,
                      twin_fractions: Mapping[str, float],
                      segment_s: tuple[float, ...]) -> FieldUncertainty:
    """The predictive uncertainty of ``estimate``'s current at ``points`` (n, 3) (module
    docstring): eq (7)'s covariance, the twin's parameter spread (``twin_fractions``, relative
    1σ per group) and the local currents' misfit and coverage (segment lengths ``segment_s``,
    s)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    grads = field_parameter_jacobian(estimate.alpha, estimate.free_mask, points)
    cov = np.asarray(estimate.covariance, dtype=float)
    fit = np.sqrt(np.maximum(np.einsum("nij,jk,nik->n", grads, cov, grads), 0.0))
    twin, groups = twin_parameter_spread(log, twin_theta, settings, estimate, points,
                                         twin_fractions, grads)
    misfit, gap, scale, far = misfit_and_coverage(log, twin_theta, settings, estimate, points,
                                                  tuple(segment_s))
    sigma = np.sqrt(fit**2 + twin**2 + misfit**2)
    return FieldUncertainty(sigma, fit, twin, misfit, gap, scale, far, groups)
