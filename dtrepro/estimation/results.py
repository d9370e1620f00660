"""The estimator's result (:class:`FlowEstimate`) and its failure (:class:`EstimationError`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class EstimationError(ValueError):
    """The estimator cannot fit these data under this config (every error excluded, no finite
    segment, eq (7)'s model not finite at any start): a result of the method on this log, not
    a bug. The CLI prints it as one line and exits 1."""


@dataclass(frozen=True)
class FlowEstimate:
    """Result of :func:`estimate_flow`.

    Parameters
    ----------
    alpha : ndarray, shape (P, 5)
        Estimated α̂ (rows [ω_p, c_p, σ_p]); the best (lowest-residual) iterate if not converged.
    initial_alpha : ndarray, shape (P, 5)
        The start α^(0).
    iterations : int
        Iterations of eq (7): one linearisation (L evaluated) and one LM step each, accepted
        or rejected (backtracking halvings inside an iteration are not counted).
    converged : bool
        The stop rule was met.
    status : str
        "converged", "max_iterations", "stalled" (damping exhausted), "diverged" or
        "rank_deficient" (GN: LᵀL singular), with detail after a colon.
    history : list of dict
        Per iteration: ``step_norm``, ``residual_norm`` (of the current iterate after the
        iteration), ``trial_residual_norm``, ``damping``, ``accepted`` (and, with
        ``field_tol_mps > 0``, ``field_change_mps`` of accepted steps, NaN otherwise).
    seconds : float
        Wall time of the estimate (s), building the CasADi functions included.
    n_residuals : int
        Rows of δ^E.
    free : str
        "all" or "weights".
    residual_norm, initial_residual_norm : float
        ‖V^E(α̂) − δ^E‖ and ‖V^E(α^(0)) − δ^E‖ (m).
    singular_values : ndarray
        Singular values of L at α̂ restricted to the free flow parameters (identifiability).
    start_offsets : ndarray, shape (N, 3)
        Estimated start corrections δ_i (m) (zeros unless ``estimate_start``).
    init_iterations : int
        Iterations of a data-driven start before eq (7) (``local_currents``: batched segment
        Gauss–Newton iterations plus static RBF-fit LM iterations); not in ``iterations``.
    init_seconds : float
        Wall time of that start (s); included in ``seconds``.
    covariance : ndarray, shape (n_free, n_free)
        Covariance of the free flow parameters at α̂, σ̂² [(LᵀL)⁺] restricted to them (the start
        offsets marginalised), σ̂² = ‖r‖² / (rows − unknowns): the fit's own error scale.
    free_mask : ndarray of bool, shape (5P,)
        Which entries of α (row-major) eq (7) estimated.
    normal_condition : float
        Condition number of the column-scaled (unit-free) LᵀL of the free flow parameters at α̂
        (start offsets marginalised): how well the data determine α.
    predicted_min_residual_norm : float
        √(2 (½‖r‖² − ½‖L δ_GN‖²)) (m) at α̂: the residual norm at the minimum of eq (7)'s
        Gauss–Newton model there (δ_GN the undamped step, :func:`_predicted_gn_decrease`): where
        the basin of α̂ ends by its own linearisation (the data start's screen compares by it).
    discarded_screen_iterations : int
        Data start: eq (7) iterations spent on the screened starts not chosen.
    selected_n_neurons : int
        P̂ of the estimate (0 if the caller fixed the layout).
    selection_criterion : dict
        ``n_neurons: select``: BIC per candidate P̂.
    frozen_neurons : ndarray of int
        Neurons whose centre and width the identifiability rule kept fixed.
    dropped_segments : int
        Data start: local-current segments left out because their replay went non-finite
        (:attr:`LocalCurrents.dropped_segments`, summed over the segment lengths).
    prior_peak_speed_mps, prior_residual_scale : float
        The peak-speed prior eq (7) carried (:attr:`EstimatorSettings.prior_peak_speed_mps`;
        0: none), so a reference run (the data floor) can minimise the same objective.
    local_currents : dict
        Data start: its local currents per segment length (s -> :class:`LocalCurrents`), kept
        for the predictive uncertainty (:func:`dtrepro.estimation.field_uncertainty`).
    """

    alpha: np.ndarray
    initial_alpha: np.ndarray
    iterations: int
    converged: bool
    status: str
    history: list[dict]
    seconds: float
    n_residuals: int
    free: str
    residual_norm: float = float("nan")
    initial_residual_norm: float = float("nan")
    singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    start_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    init_iterations: int = 0
    init_seconds: float = 0.0
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    free_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    normal_condition: float = float("nan")
    predicted_min_residual_norm: float = float("nan")
    discarded_screen_iterations: int = 0
    selected_n_neurons: int = 0
    selection_criterion: dict = field(default_factory=dict)
    frozen_neurons: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    dropped_segments: int = 0
    prior_peak_speed_mps: float = 0.0
    prior_residual_scale: float = 1.0
    local_currents: dict = field(default_factory=dict)

    @property
    def residual_variance(self) -> float:
        """σ̂² = ‖r‖² / (rows − unknowns), the unknowns being the free flow parameters and the
        start offsets: the fit's own error scale (the screen's tie rule, the data floor's search
        loss)."""
        unknowns = int(np.sum(self.free_mask)) + int(np.size(self.start_offsets))
        return self.residual_norm**2 / max(self.n_residuals - unknowns, 1)
