"""Model error is not flow: the twin's uncertain parameters estimated with α from the same survey.

``flow.estimator.twin_parameters: estimated`` (a reading; the paper's eq 7 estimates the flow
with the twin it has, ``prior``). The thrust is known, so a twin whose mass, added mass or
damping is a few per cent off explains the data with a bent current (eq 7 absorbs the model error
into the field). Here the groups ``vehicle.twin`` perturbs get one relative factor each, common
to every vehicle (the twins share one prior): θ_g = θ^DT_g (1 + g), estimated jointly with the
free flow parameters and the start offsets, each with a zero-mean Gaussian prior of the stated
relative standard deviation (``flow.uncertainty.twin_prior``): one residual row s g / s_g, s the
residual scale of eq (7)'s rows at the start, so the prior's χ² is in the data's units. The
residual's derivative in g is a central difference of the same twin replay (four groups: eight
position replays per linearisation); the rest of the Jacobian is eq (7)'s own.

The groups are :data:`dtrepro.estimation.uncertainty.TWIN_PARAMETER_GROUPS`: "mass" keeps the
twin's trim (inertia only), "weight" scales the mass alone (the kind of error
``vehicle.twin.weight_factor`` makes: W − B moves); a group is estimated when its prior width is
above 0. A weight error and a uniform vertical current move the data alike, so from eq (7)'s
estimate in the basin such a twin bent it into, the joint fit rarely finds its way back
(docs/benchmarks.md, "The twin's parameters estimated with the flow").

The estimator never reads the plant's parameters: its inputs are the log, the twin's prior,
the estimate it continues and the prior's widths.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from dtrepro.estimation.lsq import _gauss_newton
from dtrepro.estimation.problem import _Problem
from dtrepro.estimation.results import FlowEstimate
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.estimation.uncertainty import TWIN_PARAMETER_GROUPS, _estimate_problem
from dtrepro.flow import alpha_from_vector
from dtrepro.survey import SurveyLog

_FD_STEP = 1e-4  # relative step of the factors' central differences


@dataclass(frozen=True)
class TwinParameterEstimate:
    """The twin's parameter factors estimated with α.

    Parameters
    ----------
    factors : dict
        Group -> estimated 1 + g (the twin's prior × factor is the estimate).
    standard_errors : dict
        Group -> standard error of g (the joint fit's covariance).
    prior_fractions : dict
        Group -> the prior's relative standard deviation s_g.
    theta : ndarray, shape (N, N_THETA)
        The twin's parameters with the estimated factors.
    """

    factors: dict
    standard_errors: dict
    prior_fractions: dict
    theta: np.ndarray

    def as_document(self) -> dict:
        """The artifact's JSON form."""
        return {"groups": {g: {"factor": float(self.factors[g]),
                               "standard_error": float(self.standard_errors[g]),
                               "prior_fraction": float(self.prior_fractions[g])}
                           for g in self.factors},
                "theta": np.asarray(self.theta).tolist()}


def scaled_theta(theta: np.ndarray, groups: tuple[str, ...], g: np.ndarray) -> np.ndarray:
    """θ with each group's entries scaled by 1 + g (N, N_THETA)."""
    out = np.array(theta, dtype=float, copy=True)
    for name, value in zip(groups, g, strict=True):
        out[:, list(TWIN_PARAMETER_GROUPS[name])] *= 1.0 + value
    return out


class _JointProblem:
    """Eq (7)'s residual with the twin's factors appended to z and their prior rows."""

    def __init__(self, base: _Problem, log: SurveyLog, theta: np.ndarray,
                 settings: EstimatorSettings, groups: tuple[str, ...], widths: np.ndarray,
                 scale: float) -> None:
        self.base, self.log, self.theta, self.settings = base, log, theta, settings
        self.groups, self.n_z = groups, base.z0.size
        self.prior = scale / widths  # prior rows: scale g / s_g
        self._cache: tuple[bytes, _Problem] | None = None

    def at(self, g: np.ndarray) -> _Problem:
        """The base problem with its twin replay at factors g (rows and data unchanged)."""
        key = np.asarray(g, dtype=float).tobytes()
        if self._cache is None or self._cache[0] != key:
            theta = scaled_theta(self.theta, self.groups, g)
            self._cache = (key, self.base.with_twin(self.log, theta, self.settings))
        return self._cache[1]

    def residual(self, z: np.ndarray) -> np.ndarray:
        g = z[self.n_z:]
        return np.concatenate([self.at(g).residual(z[:self.n_z]), self.prior * g])

    def residual_and_jacobian(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        head, g = z[:self.n_z], z[self.n_z:]
        r, jac = self.at(g).residual_and_jacobian(head)
        columns = []
        for k in range(g.size):
            up, down = g.copy(), g.copy()
            up[k] += _FD_STEP
            down[k] -= _FD_STEP
            columns.append((self.at(up).residual(head) - self.at(down).residual(head))
                           / (2 * _FD_STEP))
        self.at(g)  # back to the iterate's replay
        rows = np.hstack([jac, np.column_stack(columns)])
        prior_rows = np.hstack([np.zeros((g.size, self.n_z)), np.diag(self.prior)])
        return (np.concatenate([r, self.prior * g]), np.vstack([rows, prior_rows]))


def estimate_flow_and_twin(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                           estimate: FlowEstimate, prior_fractions: Mapping[str, float]
                           ) -> tuple[FlowEstimate, TwinParameterEstimate]:
    """Continue ``estimate`` with the twin's factors of the groups of ``prior_fractions`` (those
    with a width > 0) estimated jointly (module docstring): eq (7)'s solver and stop rules on
    z = [free flow parameters, start offsets, g], the prior's rows appended. The returned
    estimate's covariance marginalises the start offsets and g; its iterations add the joint
    iterations to ``estimate``'s."""
    groups = tuple(name for name, width in prior_fractions.items() if width > 0)
    widths = np.array([prior_fractions[name] for name in groups], dtype=float)
    theta = np.array(np.broadcast_to(twin_theta, (log.n_vehicles, np.shape(twin_theta)[-1])),
                     dtype=float)
    base, z_estimate = _estimate_problem(log, theta, settings, estimate)
    z0 = np.concatenate([z_estimate, np.zeros(len(groups))])
    scale = float(np.sqrt(estimate.residual_variance))
    joint = _JointProblem(base, log, theta, settings, groups, widths, scale)

    def valid(z: np.ndarray) -> bool:
        full, _ = base.split(z[:base.z0.size])
        return bool(np.all(np.isfinite(z)) and np.all(full[4::5] >= settings.min_width_m)
                    and np.all(z[base.z0.size:] > -0.5))

    res = _gauss_newton(joint.residual, joint.residual_and_jacobian, z0, base.n_free, valid,
                        settings)
    head, g = res.z[:base.z0.size], res.z[base.z0.size:]
    full, start = base.split(head)
    r, jac = joint.residual_and_jacobian(res.z)
    variance = float(r @ r) / max(r.size - jac.shape[1], 1)
    cov = np.linalg.pinv(jac.T @ jac, hermitian=True) * variance
    g_se = np.sqrt(np.maximum(np.diag(cov)[base.z0.size:], 0.0))
    fit = replace(
        estimate,
        alpha=alpha_from_vector(full),
        iterations=estimate.iterations + res.iterations,
        converged=res.converged,
        status=res.status,
        history=list(estimate.history) + list(res.history),
        residual_norm=float(np.linalg.norm(r[:r.size - len(groups)])),
        singular_values=res.singular_values,
        start_offsets=estimate.start_offsets if start is None else start,
        covariance=res.covariance,
        normal_condition=res.normal_condition,
        predicted_min_residual_norm=res.predicted_min_residual_norm,
        n_residuals=estimate.n_residuals + len(groups),
    )
    twin = TwinParameterEstimate(
        factors={name: 1.0 + float(v) for name, v in zip(groups, g, strict=True)},
        standard_errors={name: float(s) for name, s in zip(groups, g_se, strict=True)},
        prior_fractions={name: float(w) for name, w in zip(groups, widths, strict=True)},
        theta=scaled_theta(theta, groups, g),
    )
    return fit, twin
