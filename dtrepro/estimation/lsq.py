"""Damped least squares for eq (7): the literal Gauss–Newton step and the safeguarded
Levenberg–Marquardt step (Marquardt scaling, Nielsen's update, backtracking line search,
optional geodesic acceleration), the stop rules, and the covariance of the solution.

Generic: it sees a residual function, its Jacobian and a validity test of the unknowns z;
numpy only (no vehicle model, no configuration, no CasADi).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dtrepro.estimation.results import EstimationError


class SolverSettings(Protocol):
    """What the solver reads of its settings (:class:`dtrepro.estimation.EstimatorSettings` has
    them all): the step λ, the stop rules (δ_α, ``rel_tol``, ``stat_tol``, ``field_tol_mps``,
    ``max_iterations``), the step strategy (``method``) and the LM safeguards."""

    step_lambda: float
    delta_alpha: float
    rel_tol: float
    stat_tol: float
    field_tol_mps: float
    max_iterations: int
    lm_initial_damping: float
    method: str
    backtrack_damping_factor: float
    lm_acceleration: str
    max_backtracks: int
    min_width_m: float


@dataclass
class _SolveResult:
    z: np.ndarray
    iterations: int
    converged: bool
    status: str
    history: list[dict]
    residual_norm: float
    initial_residual_norm: float
    singular_values: np.ndarray
    covariance: np.ndarray
    normal_condition: float
    predicted_min_residual_norm: float


def _flow_covariance(r: np.ndarray, jac: np.ndarray, n_alpha: int) -> tuple[np.ndarray, float]:
    """σ̂² [(LᵀL)⁺]_αα (the start offsets marginalised) and the condition number of the
    column-scaled Schur complement of LᵀL on the flow parameters (unit-free)."""
    if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(r))):
        return np.full((n_alpha, n_alpha), np.nan), float("nan")
    normal = jac.T @ jac
    variance = float(r @ r) / max(r.size - jac.shape[1], 1)
    cov_alpha = np.linalg.pinv(normal, hermitian=True)[:n_alpha, :n_alpha]
    # information on α with the nuisance offsets marginalised, scaled to unit diagonal
    info = np.linalg.pinv(cov_alpha, hermitian=True)
    scale = 1.0 / np.sqrt(np.maximum(np.diag(info), 1e-300))
    eig = np.linalg.eigvalsh(scale[:, None] * info * scale[None, :])
    condition = float(eig[-1] / eig[0]) if eig[0] > 0 else float("inf")
    return variance * cov_alpha, condition


_DIVERGENCE_FACTOR = 1e2  # GN: ‖r‖ grown 100-fold over the start counts as diverged
_MU_FLOOR = 1e-12
_BACKTRACK_DAMPING_FLOOR = 1e-6  # μ raised after halved steps starts from at least this
_DAMPING_EXHAUSTED = 1e16  # LM: μ above this without a decrease ends the solve ("stalled")
# geodesic acceleration (Transtrum & Sethna 2012): finite-difference step along the velocity and
# the largest 2‖a‖/‖v‖ used (their α; above it the damped step is taken without the correction)
_GEODESIC_PROBE = 0.1
_GEODESIC_MAX_RATIO = 0.75


def _predicted_gn_decrease(normal: np.ndarray, grad: np.ndarray) -> float:
    """Cost decrease ½‖L δ‖² = −½ gᵀδ predicted for the undamped GN step, (LᵀL) δ = −g, g = Lᵀr.

    Solved on the small normal matrix (unknowns²), not by a least-squares solve on L itself
    (rows × unknowns, ~10 ms a call in the pool); a singular LᵀL falls back to its pseudo-inverse.
    """
    try:
        delta = -np.linalg.solve(normal, grad)
    except np.linalg.LinAlgError:
        delta = -np.linalg.lstsq(normal, grad, rcond=None)[0]
    return max(-0.5 * float(grad @ delta), 0.0)


@dataclass
class _Iterate:
    """The current iterate z of eq (7): residual r, Jacobian L, cost ½‖r‖², and LᵀL, Lᵀr once
    formed (kept from the statistical stop test, and across rejected steps)."""

    z: np.ndarray
    r: np.ndarray
    jac: np.ndarray
    normal: np.ndarray | None = None
    grad: np.ndarray | None = None

    @property
    def cost(self) -> float:
        return 0.5 * float(self.r @ self.r)

    def normal_equations(self) -> tuple[np.ndarray, np.ndarray]:
        """LᵀL and Lᵀr, formed on first use."""
        if self.normal is None:
            self.normal, self.grad = self.jac.T @ self.jac, self.jac.T @ self.r
        return self.normal, self.grad


@dataclass
class _Trial:
    """The step tried in one iteration (after any halvings) and the verdict on it."""

    step: np.ndarray
    step_norm: float  # ‖Δα‖ of the flow part (the paper's rule)
    small_step: bool  # ‖Δz‖ ≤ rel_tol (‖z‖ + rel_tol)
    z: np.ndarray
    valid: bool
    r: np.ndarray | None
    jac: np.ndarray | None  # linearised at once on the first trial of an iteration
    finite: bool
    cost: float
    gain_ratio: float
    accepted: bool
    backtracks: int

    def record(self) -> dict:
        return {"step_norm": self.step_norm, "trial_residual_norm": float(np.sqrt(2 * self.cost)),
                "accepted": bool(self.accepted), "gain_ratio": float(self.gain_ratio),
                "backtracks": self.backtracks}


class _LevenbergMarquardt:
    """The safeguarded step (``method="lm"``): Marquardt-scaled damping μ with Nielsen's update,
    a backtracking line search, μ raised after halved steps (``backtrack_damping_factor``)."""

    def __init__(self, settings: SolverSettings, n_unknowns: int) -> None:
        self.settings = settings
        self.max_backtracks = settings.max_backtracks
        self.mu = settings.lm_initial_damping
        self.nu = 2.0
        self.scale = np.zeros(n_unknowns)

    @property
    def damping(self) -> float:
        return float(self.mu)

    def direction(self, it: _Iterate) -> tuple[np.ndarray | None, str | None]:
        """The damped step (LᵀL + μ D) δ = −Lᵀr, D = diag(LᵀL) at its largest so far."""
        normal, grad = it.normal_equations()
        # Marquardt scaling by the largest diag(LᵀL) seen so far (columns that start at zero,
        # e.g. centres while ω = 0, get a tiny floor)
        self.scale = np.maximum(self.scale, np.diag(normal))
        return self.damped_solve(it, grad), None

    def damped_solve(self, it: _Iterate, rhs: np.ndarray) -> np.ndarray:
        """−(LᵀL + μ D)⁻¹ rhs with the damping and scaling of the current iteration."""
        normal, _ = it.normal_equations()
        floor = 1e-12 * max(float(self.scale.max()), 1e-300)
        damped = normal + self.mu * np.diag(np.maximum(self.scale, floor))
        try:
            return -np.linalg.solve(damped, rhs)
        except np.linalg.LinAlgError:
            return -np.linalg.lstsq(damped, rhs, rcond=None)[0]

    def bend(self, it: _Iterate, velocity: np.ndarray,
             residual: Callable[[np.ndarray], np.ndarray],
             valid: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, float]:
        """The second-order part of the step of ``settings.lm_acceleration``
        (:data:`LM_ACCELERATIONS`) and its ratio (NaN: none computed)."""
        return _registered_acceleration(self.settings.lm_acceleration)(
            it, velocity, self, residual, valid)

    def scaled_norm(self, vector: np.ndarray) -> float:
        """‖D^½ x‖: a step's length in the metric of the damping (unit-free)."""
        return float(np.linalg.norm(np.sqrt(self.scale) * vector))

    def judge(self, it: _Iterate, step: np.ndarray, finite: bool,
              cost_trial: float) -> tuple[bool, float]:
        """Accept a step that decreases the cost and agrees in sign with the quadratic model
        (gain ratio ρ > 0)."""
        normal, grad = it.normal_equations()
        predicted = -(grad @ step + 0.5 * step @ (normal @ step))
        rho = (it.cost - cost_trial) / predicted if predicted > 0 else -1.0
        return finite and cost_trial < it.cost and rho > 0, rho

    def trial_failure(self, trial: _Trial, iteration: int) -> str | None:
        return None

    def accepted(self, trial: _Trial) -> None:
        self.mu *= max(1.0 / 3.0, 1.0 - (2.0 * trial.gain_ratio - 1.0) ** 3)
        if trial.backtracks > 0 and self.settings.backtrack_damping_factor > 1.0:
            # the quadratic model held only over 2^-k of the step: start the next one with more
            # damping instead of the near-GN step that had to be halved
            self.mu = (max(self.mu, _BACKTRACK_DAMPING_FLOOR)
                       * self.settings.backtrack_damping_factor ** trial.backtracks)
        self.nu = 2.0

    def rejected(self) -> None:
        self.mu = max(self.mu, _MU_FLOOR) * self.nu
        self.nu *= 2.0

    def iterate_failure(self, it: _Iterate, initial_norm: float, iteration: int) -> str | None:
        return None

    def stalled(self) -> bool:
        return self.mu > _DAMPING_EXHAUSTED

    def final_status(self, status: str, converged: bool, best_cost: float, cost: float) -> str:
        return status


class _GaussNewton:
    """The literal eq (7) step (``method="gn"``): (LᵀL) δ = −Lᵀr, every step taken; rank
    deficiency and divergence end the solve with a status."""

    max_backtracks = 0
    damping = 0.0

    def __init__(self, settings: SolverSettings, n_unknowns: int) -> None:
        self.settings = settings

    def direction(self, it: _Iterate) -> tuple[np.ndarray | None, str | None]:
        sv = np.linalg.svd(it.jac, compute_uv=False)
        if not np.all(np.isfinite(sv)) or sv[-1] <= 1e-12 * sv[0]:
            ratio = sv[-1] / sv[0] if sv[0] > 0 else 0.0
            return None, f"rank_deficient: LᵀL is singular (σ_min/σ_max of L = {ratio:.3g})"
        normal, grad = it.normal_equations()
        return -np.linalg.solve(normal, grad), None

    def judge(self, it: _Iterate, step: np.ndarray, finite: bool,
              cost_trial: float) -> tuple[bool, float]:
        return True, 1.0

    def bend(self, it: _Iterate, velocity: np.ndarray,
             residual: Callable[[np.ndarray], np.ndarray],
             valid: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, float]:
        """The literal step has no second-order part."""
        return _no_acceleration(it, velocity, self, residual, valid)

    def trial_failure(self, trial: _Trial, iteration: int) -> str | None:
        if trial.finite:
            return None
        reason = ("the predicted trajectory became non-finite" if trial.valid
                  else f"a width σ_p fell below {self.settings.min_width_m} m")
        return f"diverged: {reason} at iteration {iteration}"

    def accepted(self, trial: _Trial) -> None:
        pass

    def rejected(self) -> None:
        pass

    def iterate_failure(self, it: _Iterate, initial_norm: float, iteration: int) -> str | None:
        norm = np.sqrt(2 * it.cost)
        if norm > _DIVERGENCE_FACTOR * max(initial_norm, 1e-300):
            return (f"diverged: ‖V^E − δ^E‖ grew from {initial_norm:.3g} to {norm:.3g} at "
                    f"iteration {iteration}")
        return None

    def stalled(self) -> bool:
        return False

    def final_status(self, status: str, converged: bool, best_cost: float, cost: float) -> str:
        if not converged and status == "max_iterations" and best_cost < cost:
            return "max_iterations: not converging (the last iterate is worse than the best)"
        return status


# ``method``: the step strategy of eq (7), built as ``(settings, n_unknowns)``
STEP_STRATEGIES: dict[str, type[_LevenbergMarquardt] | type[_GaussNewton]] = {
    "lm": _LevenbergMarquardt,
    "gn": _GaussNewton,
}


def step_strategy(name: str) -> type[_LevenbergMarquardt] | type[_GaussNewton]:
    """The step strategy registered as ``name`` in :data:`STEP_STRATEGIES`."""
    try:
        return STEP_STRATEGIES[name]
    except KeyError:
        raise ValueError(f"{name!r} is not a step method; known: "
                         f"{', '.join(STEP_STRATEGIES)}") from None


def _line_search(
    it: _Iterate,
    step: np.ndarray,
    n_alpha: int,
    strategy: _LevenbergMarquardt | _GaussNewton,
    residual: Callable[[np.ndarray], np.ndarray],
    residual_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    valid: Callable[[np.ndarray], bool],
    rel_tol: float,
    bend: np.ndarray | None = None,
) -> _Trial:
    """Try ``it.z + step``; a step the strategy rejects is halved (a backtracking line search,
    at the cost of residual evaluations only) up to ``strategy.max_backtracks`` times.

    With ``bend`` (½ a of the geodesic acceleration, :func:`_geodesic_step`) the trial is
    ``t v + t² bend`` at t = 1, ½, ¼ …: halving stays on the second-order path (a scales with
    v²), instead of shortening its chord.
    """
    velocity = step
    bend = np.zeros_like(step) if bend is None else bend
    step = velocity + bend
    backtracks = 0
    while True:
        step_norm = float(np.linalg.norm(step[:n_alpha]))
        small_step = bool(np.linalg.norm(step) <= rel_tol * (np.linalg.norm(it.z) + rel_tol))
        z_trial = it.z + step
        trial_ok = valid(z_trial)
        jac_trial = None
        if not trial_ok:
            r_trial = None
        elif backtracks == 0:
            # the first trial of an iteration is usually accepted: linearise there at once
            r_trial, jac_trial = residual_and_jacobian(z_trial)
        else:
            r_trial = residual(z_trial)
        finite = r_trial is not None and bool(np.all(np.isfinite(r_trial)))
        cost_trial = 0.5 * float(r_trial @ r_trial) if finite else float("inf")
        accepted, rho = strategy.judge(it, step, finite, cost_trial)
        if accepted or backtracks >= strategy.max_backtracks or small_step:
            return _Trial(step, step_norm, small_step, z_trial, trial_ok, r_trial, jac_trial,
                          finite, cost_trial, rho, accepted, backtracks)
        backtracks += 1
        fraction = 0.5**backtracks
        step = fraction * velocity + fraction**2 * bend


def _geodesic_step(it: _Iterate, velocity: np.ndarray, strategy: _LevenbergMarquardt,
                   residual: Callable[[np.ndarray], np.ndarray],
                   valid: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, float]:
    """The bend ½a of the LM step with geodesic acceleration, δ = v + a/2 (Transtrum & Sethna
    2012).

    v is the damped step; a = −(LᵀL + μD)⁻¹ Lᵀ r_vv, r_vv ≈ (2/h)[(r(z + h v) − r(z))/h − L v]
    the residual's second directional derivative along v (one residual evaluation, h =
    ``_GEODESIC_PROBE``): the step follows the curve of the valley eq (7)'s linearisation cannot
    see, instead of overshooting its wall and being halved. Returns ½a and 2‖a‖/‖v‖ (in the
    damping's metric); a ratio above ``_GEODESIC_MAX_RATIO`` (Transtrum's α) returns no bend
    (the damped step alone), as does a probe outside the valid set (ratio 0).
    """
    probe = it.z + _GEODESIC_PROBE * velocity
    if not valid(probe):
        return np.zeros_like(velocity), 0.0
    r_probe = residual(probe)
    if not np.all(np.isfinite(r_probe)):
        return np.zeros_like(velocity), 0.0
    second = (2.0 / _GEODESIC_PROBE) * ((r_probe - it.r) / _GEODESIC_PROBE - it.jac @ velocity)
    acceleration = strategy.damped_solve(it, it.jac.T @ second)
    ratio = 2.0 * strategy.scaled_norm(acceleration) / max(strategy.scaled_norm(velocity),
                                                           1e-300)
    if ratio > _GEODESIC_MAX_RATIO:
        # the second-order term is not small against the step: its estimate is not to be
        # trusted, take the damped step alone (the line search then guards it)
        return np.zeros_like(velocity), ratio
    return 0.5 * acceleration, ratio


def _no_acceleration(it: _Iterate, velocity: np.ndarray, strategy: object,
                     residual: Callable[[np.ndarray], np.ndarray],
                     valid: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, float]:
    """"none": the damped step alone (no bend, no ratio)."""
    return np.zeros_like(velocity), float("nan")


# ``lm_acceleration``: (iterate, damped step, LM strategy, residual, valid) -> (½a, ratio)
LM_ACCELERATIONS: dict[str, Callable[..., tuple[np.ndarray, float]]] = {
    "none": _no_acceleration,
    "geodesic": _geodesic_step,
}


def _registered_acceleration(name: str) -> Callable[..., tuple[np.ndarray, float]]:
    try:
        return LM_ACCELERATIONS[name]
    except KeyError:
        raise ValueError(f"{name!r} is not an LM acceleration; known: "
                         f"{', '.join(LM_ACCELERATIONS)}") from None


def _stop_rule_met(it: _Iterate, trial: _Trial, cost_old: float, record: dict,
                   settings: SolverSettings, use_field: bool) -> bool:
    """The stop rule after an accepted step: the paper's ‖Δα‖ ≤ δ_α and one of the relative
    (or statistical) tolerance and, with ``field_tol_mps``, the field-space small step."""
    paper_rule = trial.step_norm <= settings.delta_alpha
    if settings.stat_tol > 0.0:
        normal, grad = it.normal_equations()  # kept for the next iteration's step
        relative_rule = trial.small_step or (
            _predicted_gn_decrease(normal, grad)
            <= settings.stat_tol * 2.0 * it.cost / max(it.r.size - it.z.size, 1))
    else:
        relative_rule = (settings.rel_tol == 0.0 or trial.small_step
                         or (cost_old - it.cost) <= settings.rel_tol * cost_old)
    if use_field:
        relative_rule = relative_rule or record["field_change_mps"] <= settings.field_tol_mps
    return bool(paper_rule and relative_rule)


def _gauss_newton(
    residual: Callable[[np.ndarray], np.ndarray],
    residual_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    z0: np.ndarray,
    n_alpha: int,
    valid: Callable[[np.ndarray], bool],
    settings: SolverSettings,
    field_change: Callable[[np.ndarray, np.ndarray], float] | None = None,
) -> _SolveResult:
    """Eq (7) with step λ; the step strategy of ``settings.method`` (:class:`_GaussNewton`, or
    :class:`_LevenbergMarquardt` damping) is chosen once.

    ``z`` = [free flow parameters (n_alpha); nuisance start offsets]; the paper's rule
    ‖Δα‖ ≤ δ_α is applied to the flow part, the relative tolerance to the whole step.
    ``field_change(z_old, z_new)`` (m/s; used when ``settings.field_tol_mps > 0``) measures an
    accepted step in field space for the field-space stop (no linearisation of its own).
    """
    use_field = settings.field_tol_mps > 0.0 and field_change is not None
    strategy = step_strategy(settings.method)(settings, np.size(z0))
    z = np.array(z0, dtype=float)
    it = _Iterate(z, *residual_and_jacobian(z))
    if not (np.all(np.isfinite(it.r)) and np.all(np.isfinite(it.jac))):
        raise EstimationError("the model is not finite at the initial parameters")
    initial_norm = float(np.linalg.norm(it.r))
    best_cost, best_z = it.cost, it.z.copy()
    history: list[dict] = []
    status, converged = "max_iterations", False
    iterations = 0
    while iterations < settings.max_iterations:
        iterations += 1
        delta, failure = strategy.direction(it)
        if failure is not None:
            status = failure
            norm = float(np.sqrt(2 * it.cost))
            history.append({"step_norm": 0.0, "residual_norm": norm, "trial_residual_norm": norm,
                            "damping": 0.0, "accepted": False})
            break
        step = settings.step_lambda * delta
        bend, ratio = strategy.bend(it, step, residual, valid)
        trial = _line_search(it, step, n_alpha, strategy, residual,
                             residual_and_jacobian, valid, settings.rel_tol, bend)
        record = trial.record()
        if np.isfinite(ratio):
            record["acceleration_ratio"] = ratio
        failure = strategy.trial_failure(trial, iterations)
        if failure is not None:
            status = failure
            history.append({**record, "residual_norm": float(np.sqrt(2 * it.cost)),
                            "damping": 0.0})
            break
        previous = it
        if trial.accepted:
            r, jac = (residual_and_jacobian(trial.z) if trial.jac is None
                      else (trial.r, trial.jac))
            it = _Iterate(trial.z, r, jac)
            if it.cost < best_cost:
                best_cost, best_z = it.cost, it.z.copy()
            strategy.accepted(trial)
        else:
            strategy.rejected()
        if use_field:
            record["field_change_mps"] = (float(field_change(previous.z, it.z)) if trial.accepted
                                          else float("nan"))
        history.append({**record, "residual_norm": float(np.sqrt(2 * it.cost)),
                        "damping": strategy.damping})
        if trial.accepted:
            if _stop_rule_met(it, trial, previous.cost, record, settings, use_field):
                status, converged = "converged", True
                break
            failure = strategy.iterate_failure(it, initial_norm, iterations)
            if failure is not None:
                status = failure
                break
        elif trial.small_step:
            status, converged = "converged", True  # no decrease along a negligible step
            break
        elif strategy.stalled():
            status = "stalled: LM damping exhausted without a decrease"
            break
    status = strategy.final_status(status, converged, best_cost, it.cost)
    z, r, jac = it.z, it.r, it.jac
    if best_cost < it.cost:
        z = best_z
        r, jac = residual_and_jacobian(z)
    finite = bool(np.all(np.isfinite(jac)) and np.all(np.isfinite(r)))
    sv = np.linalg.svd(jac[:, :n_alpha], compute_uv=False) if finite else np.zeros(0)
    cost = 0.5 * float(r @ r)
    predicted_min = (max(cost - _predicted_gn_decrease(jac.T @ jac, jac.T @ r), 0.0) if finite
                     else float("inf"))
    return _SolveResult(z, iterations, converged, status, history,
                        float(np.linalg.norm(r)), initial_norm, sv,
                        *_flow_covariance(r, jac, n_alpha),
                        float(np.sqrt(2.0 * predicted_min)))
