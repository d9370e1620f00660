"""Eq (4)-(7): the flow-field estimator from measured motion-integral errors.

Data side (what sensors gave, :class:`dtrepro.survey.SurveyLog`)
----------------------------------------------------------------
The survey time line [t^0, t^K] is cut into M cumulative windows T^m = [t^0, t^m] (Table 1:
M = 6) with t^m = t^0 + m (t^K − t^0) / M. For each vehicle i the *dead-reckoned* position
p̄_i(t) is the twin's model (eq 1 with the twin's parameters θ_i, which may differ from the
plant's) with **zero current** (eq 4 with v^c = 0), driven by the applied thrust and the measured
heading, from the measured start at rest. The measured motion-integral errors are

* e^A_i(t^m) = p_i,meas(t^m) − p̄_i(t^m),                                  (eq 4)
* e^R_ij(t^m_s) = p_ij,meas(t^m_s) − p̄_ij(t^m_s),  p_ij = p_j − p_i,            (eq 5)

at S instants t^m_s = t^{m−1} + s (t^m − t^{m−1}) / S, s = 1..S, inside every window, for the
neighbour pairs (i, j) (default: the ring 1-2, 2-3, …, N-1). Stacked they are δ^E (eq 6), with
3 (N M + |pairs| M S) rows (792 for 4 AUVs, M = 6, S = 10, ring pairs). Going beyond the paper,
``absolute_samples_per_window`` > 1 adds absolute errors inside the windows too.

Model side
----------
V^E(α) is the same stack with p_meas replaced by the positions the same twin model predicts
WITH the RBF current v(p; α) of eq (2)-(3). The residual is V^E(α) − δ^E; p̄ cancels in this
difference, so the fit is "the twin model with current α reproduces the measured positions"
(p̄ is still computed: it defines δ^E, which :func:`motion_integral_errors` returns).

Start (a deviation from the literal eq 4, ``estimate_start=True`` by default): the measured
start p_i,meas(t^0) carries the sensor noise into every residual of vehicle i (with 2 cm noise it
was the largest error source: e_c 2-3e-3 m/s instead of ~7e-4). The start is therefore treated
as unknown: the model starts at p_i,meas(t^0) + δ_i, δ_i are 3N nuisance parameters estimated
with α, and the t^0 measurement is one more absolute error, p_i,meas(t^0) − (p_i,meas(t^0) + δ_i).
``estimate_start=False`` is the paper's reading (measured start exact).

Heading: at the start of every step the model's yaw is set to the measured yaw (the heading is
an input, as in dead reckoning; the model's own yaw rate acts only inside a step). The model is
integrated with the same RK4 step and zero-order hold as the log, so with θ_twin = θ_plant, noise
off and the truth in the model class, the residual vanishes exactly at α*.

V^E(α) and L = ∂V^E/∂α are built with CasADi (SX): the RK4 step of eq (1) augmented with its
forward sensitivity S = ∂x/∂α (the RK4 scheme applied to the variational equation, which for an
explicit Runge–Kutta method *is* the derivative of the discrete map), folded over the K steps
with ``mapaccum`` and mapped over the vehicles: one Function evaluation per iteration, no Python
loop over time.

Solver (eq 7)
-------------
Gauss–Newton α ← α + λ (LᵀL)⁻¹ Lᵀ (δ^E − V^E(α)) with step λ (Table 1: λ = 1). Plain GN from a
poor start diverges on the 5P parameters (PITFALLS), so by default the step is safeguarded by
Levenberg–Marquardt damping (Marquardt scaling, Nielsen's update) and a backtracking line search:
a step that does not decrease the cost, or makes a width σ_p < ``min_width_m``, is halved up to
``max_backtracks`` times before the damping is raised (this halved the iteration count).
``method="gn"`` runs the literal eq (7) and reports divergence / rank deficiency in ``status``.
Stop: an accepted step with ‖Δα‖ ≤ δ_α (Table 1: 0.3, loose) *and* a relative tolerance
(‖Δz‖ ≤ rel_tol (‖z‖ + rel_tol) or a relative cost decrease ≤ rel_tol); ``rel_tol = 0`` gives
the paper's rule alone. ``stat_tol > 0`` replaces the relative tolerance by a statistical rule
(the undamped GN step left predicts a cost decrease ≤ stat_tol · σ̂², see
:class:`EstimatorSettings`). ``field_tol_mps > 0`` adds a field-space small-step rule: an accepted
step that satisfies the paper's rule and changed the estimated current v(p; α) of eq (3) at the
surveyed positions by ≤ ``field_tol_mps`` (rms, m/s) also stops (the paper's ‖Δα‖ ≤ δ_α with
the physical unit of the estimate instead of α's mixed units).

Starts: :func:`estimate_flow` from a given α^(0); :func:`estimate_flow_weights_first` (ω first,
then all 5P); :func:`estimate_flow_local_currents` (a data-driven α^(0): constant currents on
short segments of the log, :func:`local_currents`, and an RBF fitted to them,
:func:`fit_rbf_to_currents`; its own iterations are reported apart from eq 7's).

The estimator never reads α* or the true field: its only inputs are the log, the twin's
parameters, the initial α and the settings.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, replace
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np
from scipy import optimize

from dtrepro import dynamics as dyn
from dtrepro.compiled import compiled_build
from dtrepro.config import EstimatorConfig
from dtrepro.flow import (
    alpha_from_vector,
    rbf_neuron_velocities,
    rbf_velocity,
    rbf_velocity_casadi,
)
from dtrepro.survey import SurveyLog


class EstimationError(ValueError):
    """The estimator cannot fit these data under this config (every error excluded, no finite
    segment, eq (7)'s model not finite at any start): a result of the method on this log, not
    a bug. The CLI prints it as one line and exits 1."""


# --------------------------------------------------------------------------- settings / results


@dataclass(frozen=True)
class EstimatorSettings:
    """Settings of the eq (7) estimator.

    Every setting the configuration also defines (``flow.estimator``,
    :class:`dtrepro.config.EstimatorConfig`) has no default here: build the settings with
    :meth:`from_config` (the one place they are copied) and vary them with
    :func:`dataclasses.replace`. Only the last three (``max_backtracks``, ``pairs``,
    ``min_width_m``) are the library's own, with defaults.

    Parameters
    ----------
    windows : int
        Number of cumulative windows M (Table 1: 6; config ``windows_M``).
    samples_per_window : int
        Relative-error instants S per window (eq 5).
    absolute_samples_per_window : int
        Absolute-error instants per window (paper, eq 4: 1, at the window end t^m).
    step_lambda : float
        Step λ of eq (7) (Table 1: 1).
    delta_alpha : float
        Paper's stop rule ‖α^(s+1) − α^(s)‖ ≤ δ_α (Table 1: 0.3).
    rel_tol : float
        Relative tolerance added to the stop rule (0: paper's rule alone).
    stat_tol : float
        Statistical stop (0: off): after an accepted step, stop (with the paper's rule) when the
        undamped Gauss–Newton step from the new iterate predicts a cost decrease
        ≤ ``stat_tol`` · σ̂², σ̂² = ‖r‖² / (rows − unknowns) the residual variance: the remaining
        improvement is then within √(2 stat_tol) standard errors of the estimate (Mahalanobis
        norm of the step in the fit's own covariance). Used instead of ``rel_tol``.
    field_tol_mps : float
        Field-space small-step stop (0: off), m/s: after an accepted step that meets the paper's
        rule, stop also when the step changed the estimated current of eq (3) at the measured
        positions of the sampled instants by ≤ ``field_tol_mps`` (root mean square over those
        points of ‖v(p; α^(s+1)) − v(p; α^(s))‖). Alternative to ``rel_tol`` / ``stat_tol``
        (either may stop); for "rbf" flow only. Along a long, shallow valley whose remaining
        descent hardly changes the current where the vehicles went (a weak neuron far from the
        survey drifting to fit model error, the sea) it stops where the others do not.
    max_iterations : int
        Maximum number of iterations (linearisations of eq 7).
    lm_initial_damping : float
        Initial Levenberg–Marquardt damping μ (relative to diag(LᵀL)).
    free : {"all", "weights"}
        Estimate the full 5P vector (ω, centres, widths) or the weights ω only (layout fixed at
        the initial α).
    method : {"lm", "gn"}
        Safeguarded Levenberg–Marquardt or the literal Gauss–Newton of eq (7).
    estimate_start : bool
        Treat each vehicle's start position as unknown (3N nuisance parameters, the measured
        start becoming one more absolute error at t^0) instead of exact (paper: exact). The
        measured start's noise otherwise biases every residual of that vehicle.
    axis_weights : (float, float, float)
        Weights of the x, y, z components of every position error (paper: unweighted). With
        1/σ weights (e.g. (1, 1, 2) for 2 cm horizontal and 1 cm depth noise) the fit is the
        maximum-likelihood one for white sensor noise.
    backend : {"vm", "jit"}
        CasADi virtual machine (pure) or generated C for the whole trajectory and sensitivity
        function, compiled by the system C compiler once per machine and problem shape and
        cached on disk (:mod:`dtrepro.compiled`; ~1-2 s the first time, then loaded in ~0.1 s;
        ~2x faster iterations than the VM).
    current_at : {"measured", "model"}
        Where eq (4)'s 𝒫(p_i(t), α) takes the current: at the measured track ("measured", the
        paper's p_i(t); the lookup re-anchored to the measured position every step, see
        :func:`_anchored_rk4_step`) or at the twin's own predicted position ("model": the current
        then feeds back through the predicted path, which over long windows in a strong,
        sheared current makes eq (7) far more nonlinear).
    backtrack_damping_factor : float
        LM: after a step accepted only after k halvings, μ ← max(μ, 1e-6) · factor^k (1: off),
        so the next step does not restart near Gauss–Newton where the quadratic model failed.
    start_weight_prior_m3ps : float
        Zero-mean prior scale on the weights ω (m³/s) in the static RBF fit of the
        local-currents start only (0: none).
    eq7_speed_prior_factor : float
        :func:`estimate_flow_data_start` only: eq (7)'s continuation carries the prior on each
        neuron's peak speed of scale factor × the fastest local current (0: none; the
        derived scale and residual scale are ``prior_peak_speed_mps`` and
        ``prior_residual_scale``).
    lm_acceleration : {"none", "geodesic"}
        LM only: add the geodesic acceleration to the damped step (:func:`_geodesic_step`).
    surface_band_samples : {"exclude", "keep"}
        Data-validity rule (:func:`excluded_by_rule`): "exclude" leaves out of eq (4)-(7) (and
        of the local-current segments of the data starts) what a vehicle measured once its
        measured depth entered the twin's own hull band; "keep" uses every sample.
    surface_band_margin_m : float
        The band starts this far below the twin's breach depth −h/2 (m).
    max_backtracks : int
        LM safeguard: a step that does not decrease the cost is halved up to this many times
        (residual evaluations only) before the damping μ is raised.
    pairs : tuple of (int, int) or None
        Neighbour pairs (0-based) for the relative errors; None = ring (0,1), (1,2), …, (N−1,0).
    min_width_m : float
        Smallest admissible RBF width σ_p (m); LM rejects steps below it, GN reports them.
    prior_peak_speed_mps : float
        Scale S (m/s) of a zero-mean prior on each neuron's peak speed |ω_p|/(e σ_p²) in eq (7)
        ("rbf" flow; 0: none, the paper's eq 7): one residual row s |ω_p| / (e σ_p² S) per
        neuron, ``prior_residual_scale`` = s the residual scale of eq (7)'s rows, so the row
        squared is the prior's χ² in the units of the data's. Derived from the data by
        :func:`estimate_flow_data_start`, not configured.
    prior_residual_scale : float
        s (m, in eq 7's weighted residual units) of that prior.
    """

    windows: int
    samples_per_window: int
    absolute_samples_per_window: int
    step_lambda: float
    delta_alpha: float
    rel_tol: float
    stat_tol: float
    field_tol_mps: float
    max_iterations: int
    lm_initial_damping: float
    free: str
    method: str
    estimate_start: bool
    axis_weights: tuple[float, float, float]
    backend: str
    current_at: str
    backtrack_damping_factor: float
    start_weight_prior_m3ps: float
    eq7_speed_prior_factor: float
    lm_acceleration: str
    surface_band_samples: str
    surface_band_margin_m: float
    # the library's own settings (not in the configuration)
    max_backtracks: int = 3
    pairs: tuple[tuple[int, int], ...] | None = None
    min_width_m: float = 0.05
    prior_peak_speed_mps: float = 0.0
    prior_residual_scale: float = 1.0

    @classmethod
    def from_config(cls, section: EstimatorConfig) -> EstimatorSettings:
        """The settings of ``flow.estimator``: every field without a default, copied from the
        config field of the same name (``windows`` from ``windows_M``).

        The config's start options (``start_strategy``, ``initial_*``, ``init_segment_s``,
        ``weight_phase_iterations``) are arguments of the start functions, not settings.
        """
        return cls(**{
            f.name: getattr(section, _CONFIG_FIELD.get(f.name, f.name))
            for f in fields(cls) if f.default is MISSING
        })

    def fit_sampling_to_log(self, n_steps: int) -> EstimatorSettings:
        """Cap the instants per window at the logged steps per window (a shorter survey than the
        configured sampling assumes, e.g. ``--set flow.survey.duration_s=20``); the values used
        are reported in the stage's metrics."""
        per_window = max(n_steps // self.windows, 1)
        return replace(
            self,
            samples_per_window=min(self.samples_per_window, per_window),
            absolute_samples_per_window=min(self.absolute_samples_per_window, per_window),
        )

    def __post_init__(self) -> None:
        if min(self.windows, self.samples_per_window, self.absolute_samples_per_window) < 1:
            raise ValueError("windows and samples per window must be >= 1")
        if (not self.step_lambda > 0 or self.delta_alpha < 0 or self.rel_tol < 0
                or self.stat_tol < 0 or self.field_tol_mps < 0):
            raise ValueError("need step_lambda > 0, delta_alpha >= 0, rel_tol >= 0, "
                             "stat_tol >= 0, field_tol_mps >= 0")
        if self.max_iterations < 1 or self.lm_initial_damping < 0 or self.max_backtracks < 0:
            raise ValueError("need max_iterations >= 1, lm_initial_damping >= 0 and "
                             "max_backtracks >= 0")
        if self.free not in ("all", "weights"):
            raise ValueError(f"free must be 'all' or 'weights', got {self.free!r}")
        if self.method not in ("lm", "gn"):
            raise ValueError(f"method must be 'lm' or 'gn', got {self.method!r}")
        if not self.min_width_m > 0:
            raise ValueError("min_width_m must be > 0")
        object.__setattr__(self, "axis_weights",
                           tuple(float(w) for w in np.asarray(self.axis_weights).ravel()))
        if len(self.axis_weights) != 3 or min(self.axis_weights) <= 0:
            raise ValueError("axis_weights needs 3 positive entries")
        if self.backend not in ("vm", "jit"):
            raise ValueError(f"backend must be 'vm' or 'jit', got {self.backend!r}")
        if not self.backtrack_damping_factor >= 1.0 or self.start_weight_prior_m3ps < 0:
            raise ValueError("need backtrack_damping_factor >= 1 and start_weight_prior_m3ps >= 0")
        if (self.eq7_speed_prior_factor < 0 or self.prior_peak_speed_mps < 0
                or not self.prior_residual_scale > 0):
            raise ValueError("need eq7_speed_prior_factor >= 0, prior_peak_speed_mps >= 0 and "
                             "prior_residual_scale > 0")
        if self.surface_band_margin_m < 0:
            raise ValueError("surface_band_margin_m must be >= 0")
        if self.surface_band_samples not in ("exclude", "keep"):
            raise ValueError(f"surface_band_samples must be 'exclude' or 'keep', got "
                             f"{self.surface_band_samples!r}")
        if self.current_at not in ("model", "measured"):
            raise ValueError(f"current_at must be 'model' or 'measured', got {self.current_at!r}")
        if self.pairs is not None:
            object.__setattr__(self, "pairs", tuple((int(i), int(j)) for i, j in self.pairs))


# settings named differently in the config section
_CONFIG_FIELD = {"windows": "windows_M"}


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

    @property
    def residual_variance(self) -> float:
        """σ̂² = ‖r‖² / (rows − unknowns), the unknowns being the free flow parameters and the
        start offsets: the fit's own error scale (the screen's tie rule, the data floor's search
        loss)."""
        unknowns = int(np.sum(self.free_mask)) + int(np.size(self.start_offsets))
        return self.residual_norm**2 / max(self.n_residuals - unknowns, 1)


# --------------------------------------------------------------------------- sampling (eq 4-6)


@dataclass(frozen=True)
class SampleSchedule:
    """Where eq (4)-(5) sample the motion-integral errors (step indices into the log).

    Parameters
    ----------
    window_end_steps : ndarray, shape (M,)
        Step index of t^m, m = 1..M (cumulative windows [t^0, t^m]).
    absolute_steps : ndarray, shape (M, A)
        Step indices of the absolute errors e^A, A per window in (t^{m−1}, t^m], the last at
        t^m (paper: A = 1, at t^m only).
    relative_steps : ndarray, shape (M, S)
        Step indices of t^m_s, s = 1..S, in (t^{m−1}, t^m] (the last is t^m).
    pairs : tuple of (int, int)
        Neighbour pairs (i, j); e^R_ij is about p_ij = p_j − p_i.
    """

    window_end_steps: np.ndarray
    absolute_steps: np.ndarray
    relative_steps: np.ndarray
    pairs: tuple[tuple[int, int], ...]

    @property
    def steps(self) -> np.ndarray:
        """Sorted union of all sampled step indices."""
        return np.unique(np.concatenate([self.absolute_steps.ravel(),
                                         self.relative_steps.ravel()]))


def ring_pairs(n_vehicles: int) -> tuple[tuple[int, int], ...]:
    """The ring (0,1), (1,2), …, (N−1,0) (one pair for N = 2, none for N = 1)."""
    if n_vehicles < 2:
        return ()
    if n_vehicles == 2:
        return ((0, 1),)
    return tuple((i, (i + 1) % n_vehicles) for i in range(n_vehicles))


def sample_schedule(n_steps: int, n_vehicles: int, settings: EstimatorSettings) -> SampleSchedule:
    """The M windows and S relative instants per window over a log of ``n_steps`` steps."""
    m, s = settings.windows, settings.samples_per_window
    n_abs = settings.absolute_samples_per_window
    if n_steps < m * max(s, n_abs):
        raise ValueError(f"a log of {n_steps} steps cannot hold {m} windows x {s} samples")
    ends = np.rint(np.arange(1, m + 1) * n_steps / m).astype(int)
    starts = np.concatenate([[0], ends[:-1]])

    def instants(count: int) -> np.ndarray:
        frac = np.arange(1, count + 1)[None, :] / count
        return np.rint(starts[:, None] + frac * (ends - starts)[:, None]).astype(int)

    rel = instants(s)
    pairs = ring_pairs(n_vehicles) if settings.pairs is None else settings.pairs
    for i, j in pairs:
        if not (0 <= i < n_vehicles and 0 <= j < n_vehicles and i != j):
            raise ValueError(f"invalid pair ({i}, {j}) for {n_vehicles} vehicles")
    return SampleSchedule(ends, instants(n_abs), rel, tuple(pairs))


def _stack_errors(positions: np.ndarray, schedule: SampleSchedule) -> np.ndarray:
    """Stack eq (6) from positions (N, K+1 or sampled, 3) indexed by step: [E^R; E^A] (flat)."""
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    rel_steps = schedule.relative_steps.ravel()
    relative = positions[j_idx][:, rel_steps] - positions[i_idx][:, rel_steps]  # (pairs, MS, 3)
    absolute = positions[:, schedule.absolute_steps.ravel()]  # (N, M A, 3)
    return np.concatenate([relative.reshape(-1), absolute.reshape(-1)])


def _stack_sensitivities(sens: np.ndarray, schedule: SampleSchedule) -> np.ndarray:
    """Rows of L = ∂V^E/∂α in the order of :func:`_stack_errors`; sens is (N, steps, 3, n)."""
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    n = sens.shape[-1]
    rel_steps = schedule.relative_steps.ravel()
    relative = sens[j_idx][:, rel_steps] - sens[i_idx][:, rel_steps]
    absolute = sens[:, schedule.absolute_steps.ravel()]
    return np.concatenate([relative.reshape(-1, n), absolute.reshape(-1, n)], axis=0)


# --------------------------------------------------------------------------- the model (CasADi)

_FlowExpr = Callable[[Any, Any], Any]


# ----------------------------------------------------------------------- data validity (surface)


def in_surface_band(log: SurveyLog, twin_theta: np.ndarray, margin_m: float) -> np.ndarray:
    """Samples (K+1, N) whose *measured* depth lies in the twin's own hull band,
    z_meas > −h/2 − ``margin_m``.

    h is the twin's ``hull_height_m`` (θ of the twin, never the plant's): a hull of height h
    centred on z breaches the surface at z > −h/2. There the plant's buoyancy and thrust fade
    with the submerged fraction s(z) = clip(1/2 − z/h, 0, 1)
    (:func:`dtrepro.dynamics.submerged_fraction`), while the twin's eq (1) of eq (4)-(7) is
    submerged (s ≡ 1) and explains the lost buoyancy and thrust by a vertical current (lake,
    swarm survey: −0.11 m/s at z ≈ −0.07 m, s = 0.97).
    """
    theta = np.asarray(twin_theta, dtype=float)
    theta = np.broadcast_to(theta, (log.n_vehicles, dyn.N_THETA)) if theta.ndim == 1 else theta
    breach = -0.5 * theta[:, dyn.THETA_INDEX["hull_height_m"]] - margin_m
    return log.position_meas[:, :, 2] > breach[None, :]


def excluded_by_rule(log: SurveyLog, twin_theta: np.ndarray,
                     settings: EstimatorSettings) -> np.ndarray | None:
    """The samples (K+1, N) the data-validity rule ``settings.surface_band_samples`` leaves
    out (:func:`in_surface_band` for "exclude"), or None for "keep" (every sample used)."""
    if settings.surface_band_samples == "keep":
        return None
    return in_surface_band(log, twin_theta, settings.surface_band_margin_m)


def error_rows_kept(schedule: SampleSchedule, excluded: np.ndarray) -> np.ndarray:
    """Rows of δ^E (eq 6, the order of :func:`_stack_errors`) that the rule keeps (bool).

    The windows of eq (4)-(5) are cumulative, [t^0, t]: an error sampled at t integrates the
    twin's model over everything before it, so a vehicle's errors are left out from its first
    excluded sample on (even after it left the band); a relative error e^R_ij when either vehicle
    is. ``excluded`` is (K+1, N), indexed by step.
    """
    tainted = np.logical_or.accumulate(np.asarray(excluded, dtype=bool), axis=0)
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    rel = tainted[schedule.relative_steps.ravel()]  # (M S, N)
    rel_out = (rel[:, i_idx] | rel[:, j_idx]).T  # (pairs, M S)
    abs_out = tainted[schedule.absolute_steps.ravel()].T  # (N, M A)
    return np.repeat(np.concatenate([~rel_out.ravel(), ~abs_out.ravel()]), 3)


def surface_band_exclusion(log: SurveyLog, twin_theta: np.ndarray,
                           settings: EstimatorSettings) -> dict[str, float]:
    """What the data-validity rule does to a log: ``rows_excluded`` (eq 4-5 rows of δ^E left
    out, :func:`error_rows_kept`), ``rows`` (all of them), ``samples_in_band_fraction`` (logged
    samples of every vehicle in the band, :func:`in_surface_band`, whatever the rule)."""
    schedule = sample_schedule(log.n_steps, log.n_vehicles, settings)
    band = in_surface_band(log, twin_theta, settings.surface_band_margin_m)
    excluded = excluded_by_rule(log, twin_theta, settings)
    rows = 3 * (len(schedule.pairs) * schedule.relative_steps.size
                + log.n_vehicles * schedule.absolute_steps.size)
    kept = rows if excluded is None else int(error_rows_kept(schedule, excluded).sum())
    return {"rows_excluded": rows - kept, "rows": rows,
            "samples_in_band_fraction": float(band.mean())}


def _segments_excluded(excluded: np.ndarray | None, vehicles: np.ndarray, starts: np.ndarray,
                       length: int) -> np.ndarray:
    """Local-current segments (vehicle, [start, start + length]) holding an excluded sample."""
    if excluded is None:
        return np.zeros(vehicles.size, dtype=bool)
    cols = starts[:, None] + np.arange(length + 1)[None, :]
    return np.asarray(excluded, dtype=bool)[cols, vehicles[:, None]].any(axis=1)


def _constant_flow(p: Any, v0: Any) -> Any:
    return v0


_FLOWS: dict[str, _FlowExpr] = {"rbf": rbf_velocity_casadi, "constant": _constant_flow}


@lru_cache(maxsize=16)
def _augmented_rhs(
    flow_kind: str,
    n_params: int,
    sens_index: tuple[int, ...] | None,
    start_sensitivity: bool,
) -> ca.Function:
    """Eq (1) ẋ with a symbolic current, and (with ``sens_index``) its variational equation
    Ṡ = (∂ẋ/∂x) S + ∂ẋ/∂(params[sens_index]) [+ 3 zero columns for the start position]."""
    flow = _FLOWS[flow_kind]
    x = ca.SX.sym("x", dyn.N_STATE)
    tau = ca.SX.sym("tau", dyn.N_INPUT)
    theta = ca.SX.sym("theta", dyn.N_THETA)
    a = ca.SX.sym("a", n_params)
    xdot = dyn.casadi_rhs_with_flow(x, tau, theta, flow, a, surface=False)
    if sens_index is None:
        return ca.Function("f", [x, tau, theta, a], [xdot])
    n_sens = len(sens_index) + (3 if start_sensitivity else 0)
    sens = ca.SX.sym("S", dyn.N_STATE, n_sens)
    d_params = ca.jacobian(xdot, ca.vertcat(*[a[k] for k in sens_index]))
    if start_sensitivity:
        d_params = ca.horzcat(d_params, ca.SX.zeros(dyn.N_STATE, 3))
    sdot = ca.mtimes(ca.jacobian(xdot, x), sens) + d_params
    return ca.Function("f_aug", [x, sens, tau, theta, a], [xdot, sdot])


def _heading_rk4_step(f: ca.Function, dt: float, n_params: int,
                      n_sens: int | None) -> ca.Function:
    """One RK4 step of ``f`` with the heading re-anchored to the measured yaw.

    ψ is an input, so its sensitivity restarts at zero. Without ``n_sens``:
    ``step(x, tau, psi, theta, a) -> x⁺``; with it (``f`` the augmented right-hand side):
    ``step(x, S, tau, psi, theta, a) -> (x⁺, S⁺)``.
    """
    xs = ca.MX.sym("x", dyn.N_STATE)
    psi = ca.MX.sym("psi")
    tau_m = ca.MX.sym("tau", dyn.N_INPUT)
    theta_m = ca.MX.sym("theta", dyn.N_THETA)
    a_m = ca.MX.sym("a", n_params)
    x0 = ca.vertcat(xs[0:3], psi, xs[4:8])
    if n_sens is not None:
        ss = ca.MX.sym("S", dyn.N_STATE, n_sens)
        s0 = ca.vertcat(ss[0:3, :], ca.MX.zeros(1, n_sens), ss[4:8, :])
        k1, l1 = f(x0, s0, tau_m, theta_m, a_m)
        k2, l2 = f(x0 + 0.5 * dt * k1, s0 + 0.5 * dt * l1, tau_m, theta_m, a_m)
        k3, l3 = f(x0 + 0.5 * dt * k2, s0 + 0.5 * dt * l2, tau_m, theta_m, a_m)
        k4, l4 = f(x0 + dt * k3, s0 + dt * l3, tau_m, theta_m, a_m)
        return ca.Function(
            "step", [xs, ss, tau_m, psi, theta_m, a_m],
            [x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4),
             s0 + (dt / 6.0) * (l1 + 2 * l2 + 2 * l3 + l4)])
    k1 = f(x0, tau_m, theta_m, a_m)
    k2 = f(x0 + 0.5 * dt * k1, tau_m, theta_m, a_m)
    k3 = f(x0 + 0.5 * dt * k2, tau_m, theta_m, a_m)
    k4 = f(x0 + dt * k3, tau_m, theta_m, a_m)
    return ca.Function("step", [xs, tau_m, psi, theta_m, a_m],
                       [x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])


def _anchored_rk4_step(flow_kind: str, n_params: int, dt: float,
                       sens_index: tuple[int, ...] | None,
                       start_sensitivity: bool) -> ca.Function:
    """One RK4 step of eq (1) with the current taken along the measured track.

    Like :func:`_heading_rk4_step` (heading re-anchored to the measured yaw ψ_k), and the
    current's lookup position re-anchored to the measured position p_k: within the step the
    current is v^c(p_k + (p − p(t_k)); α), i.e. at the measured position moved by the model's own
    displacement during the step (eq 4's 𝒫(p_i(t), α) at the actual p_i(t); with noise-free data
    and the plant's model this is the plant's RK4 step exactly). The model's position still
    integrates its own velocity; only the current's argument is anchored, so α no longer feeds
    back through the predicted path into the current it sees.

    Without ``sens_index``: ``step(x, tau, psi, p_meas, theta, a) -> x⁺``; with it:
    ``step(x, S, tau, psi, p_meas, theta, a) -> (x⁺, S⁺)``, S⁺ = (∂x⁺/∂x) S + ∂x⁺/∂a_sel
    [+ 3 zero columns for the start position], the exact derivative of the step map.
    """
    flow = _FLOWS[flow_kind]
    x = ca.SX.sym("x", dyn.N_STATE)
    tau = ca.SX.sym("tau", dyn.N_INPUT)
    psi = ca.SX.sym("psi")
    p_meas = ca.SX.sym("p_meas", 3)
    theta = ca.SX.sym("theta", dyn.N_THETA)
    a = ca.SX.sym("a", n_params)
    x0 = ca.vertcat(x[0:3], psi, x[4:8])
    offset = p_meas - x[0:3]

    def f(state: ca.SX) -> ca.SX:
        return dyn.casadi_rhs_with_flow(state, tau, theta, flow, a, surface=False,
                                        lookup_offset=offset)

    k1 = f(x0)
    k2 = f(x0 + 0.5 * dt * k1)
    k3 = f(x0 + 0.5 * dt * k2)
    k4 = f(x0 + dt * k3)
    x_next = x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    if sens_index is None:
        return ca.Function("step", [x, tau, psi, p_meas, theta, a], [x_next])
    n_a = len(sens_index)
    n_sens = n_a + (3 if start_sensitivity else 0)
    sens = ca.SX.sym("S", dyn.N_STATE, n_sens)
    a_sel = ca.vertcat(*[a[k] for k in sens_index])
    d_params = ca.jacobian(x_next, a_sel) if n_a else ca.SX.zeros(dyn.N_STATE, 0)
    if start_sensitivity:
        d_params = ca.horzcat(d_params, ca.SX.zeros(dyn.N_STATE, 3))
    s_next = ca.mtimes(ca.jacobian(x_next, x), sens) + d_params
    return ca.Function("step", [x, sens, tau, psi, p_meas, theta, a], [x_next, s_next])


@lru_cache(maxsize=16)
def _trajectory_function(
    flow_kind: str,
    n_params: int,
    sens_index: tuple[int, ...] | None,
    start_sensitivity: bool,
    n_vehicles: int,
    n_steps: int,
    dt: float,
    steps: tuple[int, ...],
    current_at: str,
    backend: str,
) -> ca.Function:
    """:func:`_trajectory_graph` of the other arguments, in CasADi's VM (``backend="vm"``) or
    as cached C ("jit")."""
    graph_args = (flow_kind, n_params, sens_index, start_sensitivity, n_vehicles, n_steps, dt,
                  steps, current_at)
    if backend == "jit":
        return compiled_build(_trajectory_graph, *graph_args)
    return _trajectory_graph(*graph_args)


def _trajectory_graph(
    flow_kind: str,
    n_params: int,
    sens_index: tuple[int, ...] | None,
    start_sensitivity: bool,
    n_vehicles: int,
    n_steps: int,
    dt: float,
    steps: tuple[int, ...],
    current_at: str,
) -> ca.Function:
    """CasADi Function ``(params, x0 (8,N), tau (4,KN), psi (1,KN), theta (nθ,KN))`` ->
    positions (3, N·n_s) at the sampled steps [and sensitivities (3, N·n_s·n_S)].

    ``current_at="measured"`` (:func:`_anchored_rk4_step`) adds the input ``p_meas (3,KN)``
    after ``psi``: the measured positions at the start of every step.

    Per-step inputs are vehicle-major (vehicle i, step k at column i K + k). With ``sens_index``
    the forward sensitivity S = ∂x/∂(params[sens_index], p_i(t^0)) of every vehicle (n_S =
    len(sens_index) [+ 3 for its own start position]) is folded along with the state.
    """
    n_th = dyn.N_THETA
    with_sensitivity = sens_index is not None
    f = _augmented_rhs(flow_kind, n_params, sens_index, start_sensitivity)
    n_a = len(sens_index) if with_sensitivity else 0
    n_sens = n_a + (3 if start_sensitivity else 0) if with_sensitivity else None

    # two levels of nested unrolled loops build fastest (CasADi's default base 10 nests more)
    fold_options = {"base": max(10, int(np.ceil(np.sqrt(n_steps))))}
    measured = current_at == "measured"
    if measured:
        step = _anchored_rk4_step(flow_kind, n_params, dt, sens_index, start_sensitivity)
    else:
        step = _heading_rk4_step(f, dt, n_params, n_sens)
    fold = step.mapaccum("fold", n_steps, 2 if with_sensitivity else 1, fold_options)
    swarm = fold.map(n_vehicles)

    params = ca.MX.sym("params", n_params)
    x_init = ca.MX.sym("x0", dyn.N_STATE, n_vehicles)
    taus = ca.MX.sym("tau", dyn.N_INPUT, n_steps * n_vehicles)
    psis = ca.MX.sym("psi", 1, n_steps * n_vehicles)
    pms = [ca.MX.sym("p_meas", 3, n_steps * n_vehicles)] if measured else []
    thetas = ca.MX.sym("theta", n_th, n_steps * n_vehicles)
    a_rep = ca.repmat(params, 1, n_steps * n_vehicles)
    # the state after step k (time t_{k+1}) of vehicle i is column i K + k
    steps_arr = np.asarray(steps, dtype=int)
    cols = (np.arange(n_vehicles)[:, None] * n_steps + (steps_arr - 1)[None, :]).ravel()
    if with_sensitivity:
        s_single = np.zeros((dyn.N_STATE, n_sens))
        if start_sensitivity:
            s_single[0:3, n_a:] = np.eye(3)
        s_init = ca.DM(np.tile(s_single, (1, n_vehicles)))
        x_all, s_all = swarm(x_init, s_init, taus, psis, *pms, thetas, a_rep)
        s_cols = (cols[:, None] * n_sens + np.arange(n_sens)[None, :]).ravel()
        outputs = [x_all[0:3, cols.tolist()], s_all[0:3, s_cols.tolist()]]
    else:
        x_all = swarm(x_init, taus, psis, *pms, thetas, a_rep)
        outputs = [x_all[0:3, cols.tolist()]]
    return ca.Function("trajectory", [params, x_init, taus, psis, *pms, thetas], outputs)


class _TwinModel:
    """The twin's eq (1) model on a survey log: positions at the sampled steps (and their
    sensitivities to the free flow parameters and to each vehicle's start position)."""

    def __init__(self, log: SurveyLog, twin_theta: np.ndarray, schedule: SampleSchedule,
                 flow_kind: str, n_params: int, sens_index: tuple[int, ...],
                 start_sensitivity: bool, backend: str, current_at: str) -> None:
        n, k = log.n_vehicles, log.n_steps
        theta = np.asarray(twin_theta, dtype=float)
        theta = np.broadcast_to(theta, (n, dyn.N_THETA)) if theta.ndim == 1 else theta
        if theta.shape != (n, dyn.N_THETA):
            raise ValueError(f"twin_theta must have shape ({n}, {dyn.N_THETA})")
        x0 = np.zeros((dyn.N_STATE, n))
        x0[0:3] = log.position_meas[0].T
        x0[3] = log.yaw_meas[0]
        x0[4:8] = log.initial_velocity.T
        self._x0 = x0
        self._data = [
            np.transpose(log.tau_applied, (2, 1, 0)).reshape(dyn.N_INPUT, n * k),
            log.yaw_meas[:-1].T.reshape(1, n * k),
            np.repeat(theta.T, k, axis=1),
        ]
        if current_at == "measured" and flow_kind != "constant":
            # measured positions at the start of every step, vehicle-major like the others
            p_meas = np.transpose(log.position_meas[:-1], (2, 1, 0)).reshape(3, n * k)
            self._data.insert(2, np.ascontiguousarray(p_meas))
        else:
            current_at = "model"  # a constant current does not depend on the position
        self.steps = schedule.steps
        self.step_slot = np.full(k + 1, -1, dtype=int)
        self.step_slot[self.steps] = np.arange(self.steps.size)
        problem = {"flow_kind": flow_kind, "n_params": n_params, "n_vehicles": n, "n_steps": k,
                   "dt": float(log.dt), "steps": tuple(int(s) for s in self.steps),
                   "current_at": current_at, "backend": backend}
        # positions only (p̄, backtracking trials)
        self._f = _trajectory_function(sens_index=None, start_sensitivity=False, **problem)
        # positions and sensitivities, built on first use
        self._fs_args = {"sens_index": sens_index, "start_sensitivity": start_sensitivity,
                         **problem}
        self.n_vehicles = n
        self.n_sens = len(sens_index) + (3 if start_sensitivity else 0)

    def _start(self, start_offset: np.ndarray | None) -> np.ndarray:
        if start_offset is None:
            return self._x0
        x0 = self._x0.copy()
        x0[0:3] += start_offset.T
        return x0

    def positions(self, params: np.ndarray, start_offset: np.ndarray | None = None
                  ) -> np.ndarray:
        """Model positions (N, n_s, 3) at the sampled steps."""
        out = np.asarray(self._f(params, self._start(start_offset), *self._data))
        return out.T.reshape(self.n_vehicles, self.steps.size, 3)

    def positions_and_sensitivities(self, params: np.ndarray,
                                    start_offset: np.ndarray | None = None
                                    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, n_s, 3) and their sensitivities (N, n_s, 3, n_S)."""
        fs = _trajectory_function(**self._fs_args)
        pos, sens = fs(params, self._start(start_offset), *self._data)
        pos = np.asarray(pos).T.reshape(self.n_vehicles, self.steps.size, 3)
        sens = np.asarray(sens).reshape(3, self.n_vehicles, self.steps.size, self.n_sens)
        return pos, np.transpose(sens, (1, 2, 0, 3))


def _slot_schedule(schedule: SampleSchedule, step_slot: np.ndarray) -> SampleSchedule:
    """The same schedule with step indices replaced by slots in the model output."""
    return SampleSchedule(step_slot[schedule.window_end_steps],
                          step_slot[schedule.absolute_steps],
                          step_slot[schedule.relative_steps], schedule.pairs)


# --------------------------------------------------------------------------- eq (4)-(6) data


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
        sens_index = tuple(int(k) for k in np.flatnonzero(self.free))
        self.model = _TwinModel(log, twin_theta, self.schedule, flow_kind, params0.size,
                                sens_index, self.estimate_start, settings.backend,
                                settings.current_at)
        self.slots = _slot_schedule(self.schedule, self.model.step_slot)
        self.n_vehicles = log.n_vehicles
        self.n_free = len(sens_index)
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


# --------------------------------------------------------------------------- eq (7) solver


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

    def __init__(self, settings: EstimatorSettings, n_unknowns: int) -> None:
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

    def __init__(self, settings: EstimatorSettings, n_unknowns: int) -> None:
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


_STEP_STRATEGIES = {"lm": _LevenbergMarquardt, "gn": _GaussNewton}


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


def _stop_rule_met(it: _Iterate, trial: _Trial, cost_old: float, record: dict,
                   settings: EstimatorSettings, use_field: bool) -> bool:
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
    settings: EstimatorSettings,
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
    strategy = _STEP_STRATEGIES[settings.method](settings, np.size(z0))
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
        step, ratio = settings.step_lambda * delta, float("nan")
        bend = np.zeros_like(step)
        if settings.lm_acceleration == "geodesic" and isinstance(strategy, _LevenbergMarquardt):
            bend, ratio = _geodesic_step(it, step, strategy, residual, valid)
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


# --------------------------------------------------------------------------- data-driven start


@dataclass(frozen=True)
class LocalCurrents:
    """Current samples along the path from short open-loop replays (the ``local_currents`` start).

    Parameters
    ----------
    positions : ndarray, shape (n_seg, 3)
        Mean measured position of each segment (m): where its current sample is placed.
    currents : ndarray, shape (n_seg, 3)
        Constant current v̂_s (m/s) that best explains the segment.
    information : ndarray, shape (n_seg, 3, 3)
        Inverse covariance of v̂_s (s²/m²), from the segment's Gauss–Newton normal matrix and the
        pooled residual variance.
    start_offsets : ndarray, shape (N, 3)
        Fitted start of each vehicle's first segment minus its measured start (m).
    iterations : int
        Batched Gauss–Newton iterations (all segments linearised together count as one).
    dropped_segments : int
        Segments whose replay went non-finite (:func:`_segment_gauss_newton`), left out of the
        arrays above.
    excluded_segments : int
        Segments holding a sample the data-validity rule excludes (``excluded`` of
        :func:`local_currents`), not fitted.
    """

    positions: np.ndarray
    currents: np.ndarray
    information: np.ndarray
    start_offsets: np.ndarray
    iterations: int
    dropped_segments: int = 0
    excluded_segments: int = 0


@lru_cache(maxsize=8)
def _segment_function(n_steps: int, dt: float, n_segments: int) -> ca.Function:
    """:func:`_segment_graph` as cached C, mapped over ``n_segments`` segments."""
    return compiled_build(_segment_graph, n_steps, dt).map(n_segments)


def _segment_graph(n_steps: int, dt: float) -> ca.Function:
    """``(z (9, n), tau (4, n L), psi (1, n L), theta (nθ, n L))`` -> positions (3 (L+1), n) and
    their Jacobian (3 (L+1), 9 n) for n segments of L steps of the twin model (eq 1) under a
    constant current; z = [v^c (3); p(t_0) (3); body velocity u, v, w at t_0 (3)]."""
    f = _augmented_rhs("constant", 3, sens_index=None, start_sensitivity=False)
    step = _heading_rk4_step(f, dt, 3, n_sens=None)
    fold = step.mapaccum("fold", n_steps, 1, {"base": max(10, int(np.ceil(np.sqrt(n_steps))))})
    z = ca.MX.sym("z", 9)
    taus = ca.MX.sym("tau", dyn.N_INPUT, n_steps)
    psis = ca.MX.sym("psi", 1, n_steps)
    thetas = ca.MX.sym("theta", dyn.N_THETA, n_steps)
    x0 = ca.vertcat(z[3:6], psis[0], z[6:9], 0.0)
    x_all = fold(x0, taus, psis, thetas, ca.repmat(z[0:3], 1, n_steps))
    pos = ca.vec(ca.horzcat(z[3:6], x_all[0:3, :]))
    return ca.Function("segment", [z, taus, psis, thetas], [pos, ca.jacobian(pos, z)])


def local_currents(
    log: SurveyLog,
    twin_theta: np.ndarray,
    segment_s: float,
    axis_weights: tuple[float, float, float],
    max_segment_iterations: int = 10,
    excluded: np.ndarray | None = None,
) -> LocalCurrents:
    """Piecewise-constant currents along each vehicle's path from the log alone.

    Each vehicle's log is cut into segments of ``segment_s``; on every segment the twin model
    (eq 1, heading re-anchored to the measured yaw, as in eq 4-7) is replayed open loop under an
    unknown constant current v̂_s from an unknown start (position and body velocity: 6 nuisance
    parameters), fitted to the segment's measured positions by batched Gauss–Newton (9 unknowns
    per segment; the segments are independent, so the normal matrices are block diagonal). Short
    replays keep each fit nearly linear, unlike the 60 s replay of eq (7).

    Parameters
    ----------
    log : SurveyLog
        Sensor record (the only data).
    twin_theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        The twin's parameters.
    segment_s : float
        Segment length (s; config ``flow.estimator.init_segment_s``).
    axis_weights : (float, float, float)
        Weights of the x, y, z position errors (1/σ up to a common factor;
        :attr:`EstimatorSettings.axis_weights`).
    max_segment_iterations : int
        Maximum batched Gauss–Newton iterations.
    excluded : ndarray of bool, shape (K+1, N), optional
        Samples the data-validity rule leaves out (:func:`excluded_by_rule`): a segment holding
        one is not fitted (its replay starts afresh, so the next segments stay usable); a
        vehicle whose first segment is excluded gets a zero start offset.

    Returns
    -------
    LocalCurrents
    """
    n, k = log.n_vehicles, log.n_steps
    length = int(round(segment_s / log.dt))
    if length < 5 or length > k:
        raise ValueError(f"segment_s = {segment_s} s gives {length} steps; need 5..{k}")
    per_vehicle = k // length
    theta = np.asarray(twin_theta, dtype=float)
    theta = np.broadcast_to(theta, (n, dyn.N_THETA)) if theta.ndim == 1 else theta
    vehicles = np.repeat(np.arange(n), per_vehicle)
    starts = np.tile(np.arange(per_vehicle) * length, n)
    out = _segments_excluded(excluded, vehicles, starts, length)
    if np.all(out):
        raise EstimationError("local_currents: every segment holds a sample the rule excludes")
    vehicles, starts = vehicles[~out], starts[~out]
    n_seg = vehicles.size
    cols = (starts[:, None] + np.arange(length)[None, :])  # (n_seg, L) steps held
    taus = log.tau_applied[cols, vehicles[:, None]]  # (n_seg, L, 4)
    data = [taus.transpose(2, 0, 1).reshape(dyn.N_INPUT, n_seg * length),
            log.yaw_meas[cols, vehicles[:, None]].reshape(1, n_seg * length),
            np.repeat(theta[vehicles].T, length, axis=1)]
    meas_cols = starts[:, None] + np.arange(length + 1)[None, :]
    measured = log.position_meas[meas_cols, vehicles[:, None]]  # (n_seg, L+1, 3)
    fun = _segment_function(length, float(log.dt), n_seg)
    w = np.tile(np.asarray(axis_weights, dtype=float), length + 1)  # (3 (L+1),)

    def evaluate(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, jac = fun(z.T, *data)
        pos = np.asarray(pos).T  # (n_seg, 3 (L+1))
        jac = np.asarray(jac).reshape(3 * (length + 1), n_seg, 9).transpose(1, 0, 2)
        r = w * (pos - measured.reshape(n_seg, -1))
        return r, w[None, :, None] * jac

    z = np.zeros((n_seg, 9))
    z[:, 3:6] = measured[:, 0]
    r, jac = evaluate(z)
    z, r, jac, kept, iterations = _segment_gauss_newton(evaluate, z, r, jac,
                                                        max_segment_iterations)
    if not np.any(kept):
        raise EstimationError("local_currents: no segment of the log has a finite "
                              "constant-current fit")
    first = np.flatnonzero(starts == 0)
    start_offsets = np.zeros((n, 3))
    start_offsets[vehicles[first]] = z[first, 3:6] - log.position_meas[0, vehicles[first]]
    r, jac, z = r[kept], jac[kept], z[kept]
    normal = np.einsum("sri,srj->sij", jac, jac)
    dof = r.size - z.size
    variance = float(np.sum(r * r)) / max(dof, 1)
    # only finite blocks reach pinv: its SVD ("Eigenvalues did not converge") failed on the
    # non-finite normal matrices of diverged segments, not on finite ill-conditioned ones
    cov = np.linalg.pinv(normal, hermitian=True)[:, 0:3, 0:3] * variance
    return LocalCurrents(
        positions=measured.mean(axis=1)[kept],
        currents=z[:, 0:3].copy(),
        information=np.linalg.inv(cov),
        start_offsets=start_offsets,
        iterations=iterations,
        dropped_segments=int(n_seg - np.count_nonzero(kept)),
        excluded_segments=int(np.count_nonzero(out)),
    )


def _segment_gauss_newton(
    evaluate, z: np.ndarray, r: np.ndarray, jac: np.ndarray, max_iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Batched Gauss–Newton of :func:`local_currents` with a stated failure rule.

    A segment whose residual or Jacobian is not finite after a step (the submerged twin model of
    eq 1 cannot explain it, e.g. the hull breached the surface during the segment and the replay
    diverged) is put back at its last finite iterate, no longer updated, and reported as not
    kept: its current is dropped instead of poisoning the pooled variance and the normal matrices.

    Parameters
    ----------
    evaluate : callable
        ``z (n_seg, 9) -> (r (n_seg, 3 (L+1)), jac (n_seg, 3 (L+1), 9))``, weighted residuals.
    z, r, jac : ndarray
        Start iterate and its residuals and Jacobian (modified in place).
    max_iterations : int
        Maximum batched iterations.

    Returns
    -------
    z, r, jac : ndarray
        Final iterate, weighted residuals and their Jacobian per segment (finite where kept).
    kept : ndarray of bool, shape (n_seg,)
        Segments with a finite fit at every step (and at the start).
    iterations : int
        Batched iterations (all segments linearised together count as one).
    """

    def finite(res: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
        return np.isfinite(res).all(axis=1) & np.isfinite(jacobian).all(axis=(1, 2))

    kept = finite(r, jac)
    iterations = 0
    while iterations < max_iterations and np.any(kept):
        iterations += 1
        normal = np.einsum("sri,srj->sij", jac[kept], jac[kept])
        grad = np.einsum("sri,sr->si", jac[kept], r[kept])
        # a relative ridge of 1e-10 guards against a (near) singular segment (e.g. at rest)
        ridge = 1e-10 * np.einsum("sii->si", normal)[..., None] * np.eye(9)
        delta = np.zeros_like(z)
        delta[kept] = -np.linalg.solve(normal + ridge, grad[..., None])[..., 0]
        trial = z + delta
        r_new, jac_new = evaluate(trial)
        ok = kept & finite(r_new, jac_new)
        z[ok], r[ok], jac[ok] = trial[ok], r_new[ok], jac_new[ok]
        kept = ok
        # 0.1 mm/s and 0.1 mm: ~1 % of a sample's standard error (~1 cm/s) with cm-class noise
        if not np.any(kept) or np.max(np.abs(delta[kept, 0:6])) < 1e-4:
            break
    return z, r, jac, kept, iterations


@lru_cache(maxsize=8)
def _static_rbf_function(n_params: int, n_points: int) -> ca.Function:
    """``(alpha (5P), points (3, n)) -> (v (3, n), ∂vec(v)/∂alpha (3 n, 5P))`` (eq 3)."""
    a = ca.SX.sym("a", n_params)
    p = ca.SX.sym("p", 3)
    v = rbf_velocity_casadi(p, a)
    single = ca.Function("v", [a, p], [v, ca.jacobian(v, a)])
    mapped = single.map(n_points)
    a_m = ca.MX.sym("a", n_params)
    pts = ca.MX.sym("p", 3, n_points)
    v_all, j_all = mapped(a_m, pts)
    # columns of j_all: point-major blocks of 5P columns -> stack as rows
    jac = ca.vertcat(*[j_all[:, i * n_params:(i + 1) * n_params] for i in range(n_points)])
    return ca.Function("static_rbf", [a_m, pts], [v_all, jac])


def rbf_velocity_and_parameter_jacobian(points: np.ndarray, params: np.ndarray
                                        ) -> tuple[np.ndarray, np.ndarray]:
    """Eq (3) at ``points`` (n, 3) and its analytic Jacobian with respect to α (numpy).

    Per neuron v_p = g_p q_p with g_p = ω_p σ_p⁻⁴ exp(−|d|² / 2σ_p²), d = p − c_p and
    q_p = (d_y d_z / 2, −d_x d_z, d_x d_y / 2): ∂v_p/∂ω_p = v_p / ω_p (computed without the
    division), ∂v_p/∂c_p = −∂v_p/∂p, ∂v_p/∂σ_p = v_p (|d|²/σ_p³ − 4/σ_p).

    Returns
    -------
    v : ndarray, shape (n, 3)
        Velocity (m/s).
    jac : ndarray, shape (n, 3, 5P)
        ∂v/∂α, columns in the row-major order of α ([ω, c_x, c_y, c_z, σ] per neuron).
    """
    alpha = np.asarray(params, dtype=float).reshape(-1, 5)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = pts[:, None, :] - alpha[None, :, 1:4]  # (n, P, 3)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    inv_s2 = 1.0 / alpha[:, 4] ** 2
    r2 = dx * dx + dy * dy + dz * dz
    g0 = inv_s2 * inv_s2 * np.exp(-0.5 * r2 * inv_s2)  # (n, P): g / ω
    q = np.stack([0.5 * dy * dz, -dx * dz, 0.5 * dx * dy], axis=-1)  # (n, P, 3)
    dv_domega = g0[..., None] * q
    v_p = alpha[:, 0][None, :, None] * dv_domega
    # ∂q/∂d (3 x 3 per point and neuron) and ∂g/∂d = −g d / σ²
    zero = np.zeros_like(dx)
    dq = np.stack([np.stack([zero, 0.5 * dz, 0.5 * dy], -1),
                   np.stack([-dz, zero, -dx], -1),
                   np.stack([0.5 * dy, 0.5 * dx, zero], -1)], axis=-2)  # (n, P, 3, 3)
    g = alpha[:, 0][None, :] * g0
    dv_dd = g[..., None, None] * dq - v_p[..., :, None] * (d * inv_s2[None, :, None])[..., None, :]
    sigma = alpha[:, 4]
    dv_dsigma = v_p * (r2 / sigma**3 - 4.0 / sigma)[..., None]
    n, p_count = g.shape
    jac = np.empty((n, 3, p_count, 5))
    jac[..., 0] = dv_domega.transpose(0, 2, 1)
    jac[..., 1:4] = -dv_dd.transpose(0, 2, 1, 3)
    jac[..., 4] = dv_dsigma.transpose(0, 2, 1)
    return v_p.sum(axis=1), jac.reshape(n, 3, 5 * p_count)


@lru_cache(maxsize=8)
def _rbf_field_function(n_params: int, n_points: int) -> ca.Function:
    """``(alpha (5P), points (3, n)) -> v (3, n)`` (m/s, eq 3), mapped over the points."""
    a = ca.SX.sym("a", n_params)
    p = ca.SX.sym("p", 3)
    return ca.Function("v", [a, p], [rbf_velocity_casadi(p, a)]).map(n_points)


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


def fit_rbf_to_currents(
    samples: LocalCurrents,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    max_fit_iterations: int = 200,
    layout_prior_m: float = 0.5,
    jacobian: str = "casadi",
) -> tuple[np.ndarray, int]:
    """The RBF α of eq (3) that best fits current samples (a cheap static nonlinear fit).

    Minimises Σ_s (v(p_s; α) − v̂_s)ᵀ W_s (v(p_s; α) − v̂_s) (W_s: the samples' information)
    by the same safeguarded LM as eq (7): first the weights ω with the layout of
    ``initial_alpha`` fixed (linear, one step), then all 5P parameters, run to convergence
    (the paper's δ_α is not applied: the fit costs milliseconds).

    Parameters
    ----------
    samples : LocalCurrents
        Current samples (from :func:`local_currents`).
    initial_alpha : ndarray, shape (P, 5)
        Start (its layout is kept in the weights phase).
    settings : EstimatorSettings
        LM settings (``min_width_m``, damping, backtracks, ``rel_tol``); its
        ``max_iterations`` (eq 7's) is not used.
    max_fit_iterations : int
        Maximum LM iterations of the full phase.
    layout_prior_m : float
        Weak prior on the layout: rows (c_p − c_p^(0)) / s and (σ_p − σ_p^(0)) / s with this s
        (m). Without it a neuron that the samples hardly see (a weak one far from the path) can
        drift away and shrink to a vanishing width, from which eq (7) cannot revive it.
    jacobian : {"casadi", "numpy"}
        Where eq (3) and ∂v/∂α come from: the CasADi map (the ``local_currents`` start of
        ``family.start: truth_layout``) or :func:`rbf_velocity_and_parameter_jacobian` (~10x
        faster; the data start and the oracle, which run many fits).

    ``settings.start_weight_prior_m3ps`` (> 0) adds rows ω_p / s_ω (a zero-mean prior on the
    weights, m³/s): the samples then cannot give a neuron they hardly see (far from the path) a
    huge ω that only cancels at the path, which eq (7) would then spend its iterations undoing.

    Returns
    -------
    alpha : ndarray, shape (P, 5)
    iterations : int
        LM iterations of both phases.
    """
    alpha0 = np.asarray(initial_alpha, dtype=float).reshape(-1, 5)
    params0 = alpha0.reshape(-1)
    n_pts = samples.positions.shape[0]
    if jacobian == "numpy":
        def fun(params: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v, jac = rbf_velocity_and_parameter_jacobian(points.T, params)
            return v.T, jac.reshape(3 * n_pts, -1)
    else:
        fun = _static_rbf_function(params0.size, n_pts)
    chol = np.linalg.cholesky(samples.information)  # W_s = C Cᵀ: residual Cᵀ (v − v̂)
    pts = samples.positions.T
    target = samples.currents
    if not layout_prior_m > 0:
        raise ValueError("layout_prior_m must be > 0 (inf: no prior)")
    layout = np.arange(params0.size) % 5 != 0
    prior_weight = 1.0 / layout_prior_m
    weight_prior = settings.start_weight_prior_m3ps

    def make(free: np.ndarray) -> tuple[Callable, Callable, Callable]:
        def full(z: np.ndarray) -> np.ndarray:
            params = params_base.copy()
            params[free] = z
            return params

        def res_jac(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v, jac = fun(full(z), pts)
            diff = np.asarray(v).T - target  # (n, 3)
            r = np.einsum("sji,sj->si", chol, diff).ravel()
            j = np.asarray(jac).reshape(n_pts, 3, -1)[:, :, free]
            j = np.einsum("sji,sjk->sik", chol, j).reshape(3 * n_pts, -1)
            prior_rows = np.eye(params0.size)[layout][:, free] * prior_weight
            r_prior = prior_weight * (full(z) - params0)[layout]
            if weight_prior > 0:
                weight_rows = np.eye(params0.size)[~layout][:, free] / weight_prior
                prior_rows = np.concatenate([prior_rows, weight_rows])
                r_prior = np.concatenate([r_prior, full(z)[~layout] / weight_prior])
            return np.concatenate([r, r_prior]), np.concatenate([j, prior_rows])

        def valid(z: np.ndarray) -> bool:
            return bool(np.all(np.isfinite(z))
                        and np.all(full(z)[4::5] >= settings.min_width_m))

        return res_jac, (lambda z: res_jac(z)[0]), valid

    static = replace(settings, delta_alpha=0.0, method="lm", stat_tol=0.0)
    iterations = 0
    params_base = params0.copy()
    for free in (np.arange(params0.size) % 5 == 0, np.ones(params0.size, dtype=bool)):
        res_jac, res, valid = make(free)
        out = _gauss_newton(res, res_jac, params_base[free], int(free.sum()), valid,
                            replace(static, max_iterations=1 if free.sum() < free.size
                                    else max_fit_iterations))
        params_base = params_base.copy()
        params_base[free] = out.z
        iterations += out.iterations
    return alpha_from_vector(params_base), iterations


# --------------------------------------------------------------------------- public API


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
    free = np.ones(params0.size, dtype=bool)
    if settings.free == "weights":
        free[:] = False
        free[0::5] = True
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


def estimate_flow_weights_first(
    log: SurveyLog,
    twin_theta: np.ndarray,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    weight_iterations: int,
) -> FlowEstimate:
    """Two-phase start of eq (7): the weights ω first (layout fixed), then the full 5P vector.

    From α^(0) with ω = 0 the centre and width columns of L vanish (the derivative of eq (3)
    with respect to c_p and σ_p is proportional to ω_p), so the first full steps are steered by
    the weights alone and, with currents of 0.1-0.3 m/s, LM then crawls along a long valley. The
    weights enter eq (3) linearly and the trajectories only weakly (the guidance holds the path),
    so a few LM iterations on ω alone (``free="weights"``) give a start whose ω is close to the
    best fit for the initial layout; the full estimate starts from there.

    Parameters
    ----------
    log, twin_theta, initial_alpha, settings
        As for :func:`estimate_flow` (``settings.free`` must be "all").
    weight_iterations : int
        Maximum iterations of the weights-only phase (it stops earlier on the stop rule; config
        ``flow.estimator.weight_phase_iterations``).

    Returns
    -------
    FlowEstimate
        The full phase's estimate with ``initial_alpha`` = the given α^(0), ``iterations``,
        ``seconds`` and ``history`` summed / concatenated over both phases (history rows carry
        ``phase`` = "weights" or "all"), ``initial_residual_norm`` at α^(0).
    """
    if settings.free != "all":
        raise ValueError("the two-phase start estimates all parameters in its second phase")
    if weight_iterations < 1:
        raise ValueError("weight_iterations must be >= 1")
    first = estimate_flow(log, twin_theta, initial_alpha,
                          replace(settings, free="weights", max_iterations=weight_iterations))
    # the second phase starts where the first stopped: its α and its start offsets
    second = estimate_flow(log, twin_theta, first.alpha, settings, first.start_offsets)
    history = ([{**h, "phase": "weights"} for h in first.history]
               + [{**h, "phase": "all"} for h in second.history])
    return replace(
        second,
        initial_alpha=first.initial_alpha,
        iterations=first.iterations + second.iterations,
        history=history,
        seconds=first.seconds + second.seconds,
        initial_residual_norm=first.initial_residual_norm,
    )


def estimate_flow_local_currents(
    log: SurveyLog,
    twin_theta: np.ndarray,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    segment_s: float,
) -> FlowEstimate:
    """Eq (7) from a data-driven start: local currents along the path, an RBF fitted to them.

    1. :func:`local_currents`: piecewise-constant currents on ``segment_s`` segments of every
       vehicle's log (short open-loop replays of the twin model, each segment's start state a
       nuisance parameter);
    2. :func:`fit_rbf_to_currents`: the RBF α (layout of ``initial_alpha`` as its start) that
       best fits those samples (static, cheap);
    3. :func:`estimate_flow` (all 5P parameters, the cumulative-window errors of eq 4-7) from
       that α, the start offsets initialised from the first segments' fitted starts.

    Uses the log only (never the truth).

    Returns
    -------
    FlowEstimate
        ``iterations`` = linearisations of eq (7) (step 3 only); ``init_iterations`` = batched
        segment GN iterations + static LM iterations (steps 1-2); ``init_seconds`` their wall
        time; ``seconds`` the total; ``initial_alpha`` the given α^(0).
    """
    if settings.free != "all":
        raise ValueError("the local-currents start estimates all parameters")
    start = time.perf_counter()
    samples = local_currents(log, twin_theta, segment_s, settings.axis_weights,
                             excluded=excluded_by_rule(log, twin_theta, settings))
    alpha1, static_iterations = fit_rbf_to_currents(samples, initial_alpha, settings)
    init_seconds = time.perf_counter() - start
    offsets = samples.start_offsets if settings.estimate_start else None
    fit = estimate_flow(log, twin_theta, alpha1, settings, offsets)
    return replace(
        fit,
        initial_alpha=np.asarray(initial_alpha, dtype=float).reshape(-1, 5).copy(),
        seconds=fit.seconds + init_seconds,
        init_iterations=samples.iterations + static_iterations,
        init_seconds=init_seconds,
    )


# --------------------------------------------------------------------------- the estimator's family


@dataclass(frozen=True)
class FamilySettings:
    """The estimator's own RBF family and its data-driven start (config
    ``flow.estimator.family``, :class:`dtrepro.config.EstimatorFamilyConfig`; no defaults here).

    Parameters
    ----------
    n_starts : int
        k-means placements (each jittered) fitted statically to the local currents.
    n_screened : int
        The best static fits screened by ``screen_iterations`` iterations of eq (7) each.
    screen_iterations : int
        Eq (7) iterations per screened start (counted in the estimate's ``iterations``).
    screen_score : {"gn_minimum", "residual"}
        How the screen compares its starts: by the residual at the minimum of eq (7)'s
        Gauss–Newton model at each screened iterate (where its basin ends by its own
        linearisation), or by the residual reached after ``screen_iterations`` (session 6).
    centre_placement : {"incremental", "box", "kmeans", "incremental_and_box"}
        :func:`incremental_layouts` (deterministic, one start per segment length), centres
        uniform in the box of the sample positions grown by ``box_margin_m``, k-means
        centres of the positions jittered by ``centre_jitter_m``, or the incremental start and
        the ``n_screened`` best box fits, screened together.
    box_margin_m : float
        Margin of that box (m).
    width_spacing_factor : float
        σ^(0) = factor × mean nearest-centre spacing (m).
    min_start_width_m : float
        Lower bound of σ^(0) (m).
    centre_jitter_m : float
        Standard deviation of the Gaussian jitter of the k-means centres (m).
    freeze_below_t : float
        Identifiability rule: a neuron whose weight the screened eq (7) estimate determines to
        fewer than this many standard errors keeps its centre and width for the rest of eq (7)
        (0: off).
    select_candidates : tuple of int
        The P̂ tried by :func:`select_n_neurons`.
    dictionary_spacing_m : float
        "incremental": spacing of the lattice of candidate centres (m).
    dictionary_widths_m : tuple of float
        "incremental": candidate widths of every lattice centre (m).
    refine_width_range_m : tuple of float
        "incremental": bounds of the widths in the refinement (m).
    neuron_speed_prior_factor : float
        "incremental": scale of the zero-mean prior on each neuron's peak speed, as a multiple
        of the fastest local current of the samples (0: none; :func:`neuron_speed_ridge`).
    exchange_passes : int
        "incremental": passes over P̂'s layout in which each neuron in turn is replaced by the
        atom that best explains what the others leave, all refined, kept if the refinement's
        objective falls (0: none; stops early at a pass that changes nothing).
    """

    n_starts: int
    n_screened: int
    screen_iterations: int
    screen_score: str
    centre_placement: str
    box_margin_m: float
    width_spacing_factor: float
    min_start_width_m: float
    centre_jitter_m: float
    freeze_below_t: float
    select_candidates: tuple[int, ...]
    dictionary_spacing_m: float
    dictionary_widths_m: tuple[float, ...]
    refine_width_range_m: tuple[float, float]
    neuron_speed_prior_factor: float
    exchange_passes: int

    @classmethod
    def from_config(cls, section: Any) -> FamilySettings:
        """Copy every field of ``flow.estimator.family`` of the same name."""
        values = {f.name: getattr(section, f.name) for f in fields(cls)}
        values["select_candidates"] = tuple(int(p) for p in values["select_candidates"])
        values["dictionary_widths_m"] = tuple(float(w) for w in values["dictionary_widths_m"])
        values["refine_width_range_m"] = tuple(float(w) for w in values["refine_width_range_m"])
        return cls(**values)


def kmeans_centres(points: np.ndarray, k: int, rng: np.random.Generator,
                   iterations: int = 50) -> np.ndarray:
    """k centres (m) of ``points`` (n, 3) by Lloyd's k-means from k distinct random points."""
    points = np.asarray(points, dtype=float)
    if not 1 <= k <= len(points):
        raise ValueError(f"need 1 <= k <= {len(points)} points, got k = {k}")
    centres = points[rng.choice(len(points), k, replace=False)]
    for _ in range(iterations):
        label = np.argmin(((points[:, None] - centres[None]) ** 2).sum(-1), axis=1)
        moved = np.array([points[label == j].mean(0) if np.any(label == j) else centres[j]
                          for j in range(k)])
        if np.allclose(moved, centres):
            break
        centres = moved
    return centres


def spacing_widths(centres: np.ndarray, factor: float, floor_m: float) -> np.ndarray:
    """σ^(0) (m): ``factor`` × the mean nearest-neighbour distance of the centres (≥ floor)."""
    c = np.asarray(centres, dtype=float)
    if len(c) < 2:
        return np.full(len(c), floor_m)
    d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return np.full(len(c), max(factor * float(d.min(axis=1).mean()), floor_m))


def static_fit_cost(samples: LocalCurrents, alpha: np.ndarray) -> float:
    """Σ_s (v(p_s; α) − v̂_s)ᵀ W_s (v(p_s; α) − v̂_s): the information-weighted misfit of eq (3)
    to the current samples (a χ² when W_s are the samples' inverse covariances)."""
    v, _ = rbf_velocity_and_parameter_jacobian(samples.positions, alpha)
    diff = v - samples.currents
    return float(np.einsum("si,sij,sj->", diff, samples.information, diff))


def _whitened_atoms(positions: np.ndarray, chol: np.ndarray, centres: np.ndarray,
                    widths: np.ndarray) -> np.ndarray:
    """Columns C_sᵀ v(p_s; ω = 1, c_j, σ_j) stacked over the samples (3 n_s, n_atoms): each
    neuron's current at the sample ``positions`` with unit weight, in the samples' information
    metric (``chol``: C_s with W_s = C_s C_sᵀ, (n_s, 3, 3))."""
    if len(centres) == 0:
        return np.zeros((3 * len(positions), 0))
    alpha = np.column_stack([np.ones(len(centres)), centres, widths])
    velocity = np.stack(rbf_neuron_velocities(positions, alpha), axis=1)  # (s, 3, n)
    return np.einsum("sji,sjn->sin", chol, velocity).reshape(-1, len(centres))


def _projected_weights(atoms: np.ndarray, target: np.ndarray,
                       ridge: float | np.ndarray) -> np.ndarray:
    """ω minimising ‖A ω − y‖² + Σ_j ridge_j ω_j² (least squares on the stacked system;
    ``ridge`` a scalar or one per column)."""
    k = atoms.shape[1]
    root = np.sqrt(np.broadcast_to(np.asarray(ridge, dtype=float), (k,)))
    stacked = np.vstack([atoms, np.diag(root)])
    return np.linalg.lstsq(stacked, np.r_[target, np.zeros(k)], rcond=None)[0]


def neuron_speed_ridge(widths_m: np.ndarray, speed_scale_mps: float,
                       weight_ridge: float = 0.0) -> np.ndarray:
    """Ridge per neuron of the prior on its peak speed (1/(m²/s)², one per width).

    A neuron of eq (3) with weight ω_p and width σ_p is at most |ω_p| / (e σ_p²) fast (m/s; at
    √2 σ_p from its centre, off its axis; the tests measure it on a grid). A zero-mean Gaussian
    prior of scale
    ``speed_scale_mps`` on that peak speed is the ridge 1 / (e σ_p² S)² on ω_p, added to the
    uniform ``weight_ridge`` (0 scale: no speed prior).
    """
    widths = np.asarray(widths_m, dtype=float)
    if speed_scale_mps <= 0:
        return np.full(widths.shape, float(weight_ridge))
    return weight_ridge + 1.0 / (np.e * widths**2 * speed_scale_mps) ** 2


class ProjectedLayoutResidual:
    """The residual of eq (3) fitted to current samples with the weights projected out
    (variable projection), as a function of the layout x = [c_p, σ_p] per neuron, and its
    closed-form Jacobian.

    r(x) = Ã(x) ω(x) − ỹ with Ã = [A; diag(√ρ)], ỹ = [y; 0]: A's columns are each neuron's
    unit-weight current at the samples in their information metric (``chol``: C_s with
    W_s = C_s C_sᵀ), y the samples' currents in the same metric, ρ_p the ridge of
    :func:`neuron_speed_ridge` (it depends on σ_p) and ω(x) = Ã⁺ỹ. The Jacobian is Golub and
    Pereyra's: ∂r/∂x_k = P⊥ (∂Ã/∂x_k) ω − (Ã⁺)ᵀ (∂Ã/∂x_k)ᵀ r, P⊥ = I − ÃÃ⁺; each x_k moves one
    column of Ã (its neuron's), whose derivative is :func:`rbf_velocity_and_parameter_jacobian`
    at unit weight (and ∂√ρ_p/∂σ_p in the ridge row).

    Parameters
    ----------
    positions : ndarray, shape (n, 3)
        Sample positions (m).
    chol : ndarray, shape (n, 3, 3)
        C_s of the samples' information W_s = C_s C_sᵀ ((m/s)⁻¹).
    target : ndarray, shape (3 n,)
        C_sᵀ v̂_s stacked (the whitened currents).
    speed_scale_mps, weight_ridge : float
        The ridge's parameters (:func:`neuron_speed_ridge`).
    """

    def __init__(self, positions: np.ndarray, chol: np.ndarray, target: np.ndarray,
                 speed_scale_mps: float, weight_ridge: float) -> None:
        self.positions, self.chol, self.target = positions, chol, target
        self.speed_scale, self.weight_ridge = speed_scale_mps, weight_ridge

    def _ridge_root(self, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """√ρ_p and ∂√ρ_p/∂σ_p per neuron."""
        ridge = neuron_speed_ridge(widths, self.speed_scale, self.weight_ridge)
        root = np.sqrt(ridge)
        if self.speed_scale <= 0:
            return root, np.zeros_like(root)
        d_ridge = -4.0 / (np.e**2 * widths**5 * self.speed_scale**2)
        return root, np.divide(d_ridge, 2.0 * root, out=np.zeros_like(root), where=root > 0)

    def _solved(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A (3 n, P), ρ (P,) and ω(x) at the layout x."""
        layout = np.asarray(x, dtype=float).reshape(-1, 4)
        atoms = _whitened_atoms(self.positions, self.chol, layout[:, :3], layout[:, 3])
        ridge = neuron_speed_ridge(layout[:, 3], self.speed_scale, self.weight_ridge)
        return atoms, ridge, _projected_weights(atoms, self.target, ridge)

    def weights(self, x: np.ndarray) -> np.ndarray:
        """ω(x) (m²/s per neuron)."""
        return self._solved(x)[2]

    def residual(self, x: np.ndarray) -> np.ndarray:
        """r(x), shape (3 n + P,)."""
        atoms, ridge, omega = self._solved(x)
        return np.r_[atoms @ omega - self.target, np.sqrt(ridge) * omega]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂r/∂x, shape (3 n + P, 4 P), columns in the order of x ([c_x, c_y, c_z, σ] per
        neuron)."""
        layout = np.asarray(x, dtype=float).reshape(-1, 4)
        k = len(layout)
        unit = np.column_stack([np.ones(k), layout])
        _, jac = rbf_velocity_and_parameter_jacobian(self.positions, unit)  # (n, 3, 5k)
        whitened = np.einsum("sji,sjm->sim", self.chol, jac).reshape(-1, k, 5)
        root, d_root = self._ridge_root(layout[:, 3])
        system = np.vstack([whitened[:, :, 0], np.diag(root)])  # Ã
        rhs = np.r_[self.target, np.zeros(k)]  # ỹ
        u, s, vt = np.linalg.svd(system, full_matrices=False)
        keep = s > np.finfo(float).eps * max(system.shape) * s.max(initial=0.0)
        u, s, vt = u[:, keep], s[keep], vt[keep]
        omega = vt.T @ ((u.T @ rhs) / s)
        r = system @ omega - rhs
        ridge_rows = np.zeros((k, k, 4))
        ridge_rows[np.arange(k), np.arange(k), 3] = d_root
        d_columns = np.vstack([whitened[:, :, 1:].reshape(-1, 4 * k),
                               ridge_rows.reshape(k, 4 * k)])  # ∂(column j)/∂x_(j, m)
        owner = np.repeat(np.arange(k), 4)
        projected = (d_columns - u @ (u.T @ d_columns)) * omega[owner]
        pinv_t = (u / s) @ vt  # (Ã⁺)ᵀ
        return projected - pinv_t[:, owner] * (d_columns.T @ r)


def incremental_layouts(samples: LocalCurrents, max_neurons: int, family: FamilySettings,
                        weight_prior_m3ps: float) -> list[tuple[float, np.ndarray]]:
    """Deterministic static starts for P̂ = 1 … ``max_neurons``: neurons added one at a time.

    The dictionary is every centre of a lattice (spacing ``dictionary_spacing_m``) over the box
    of the sample positions grown by ``box_margin_m``, times every width of
    ``dictionary_widths_m``. Neuron k is the atom whose current, orthogonalised against the
    k − 1 neurons before, best explains what they leave of the local currents (in the samples'
    information metric: orthogonal matching pursuit); then the k centres and widths are refined
    together by :func:`scipy.optimize.least_squares` with the weights ω solved linearly at every
    layout (variable projection, :class:`ProjectedLayoutResidual` with its closed-form
    Jacobian: eq (3) is linear in ω, so only the layout is searched, and the ω–σ valley of
    the joint fit is gone), centres bounded by the box grown by a further
    ``box_margin_m``, widths by ``refine_width_range_m``. A zero-mean prior of scale
    ``weight_prior_m3ps`` (m³/s; 0: none) on ω is kept, as in :func:`fit_rbf_to_currents`, and
    (``neuron_speed_prior_factor`` > 0) a zero-mean prior on each neuron's peak speed of scale
    factor × the fastest local current of the samples (:func:`neuron_speed_ridge`), in the
    atom choice and the refinement: an atom the samples barely see (its peak far from the
    tracks) cannot take the weight that would make it faster than anything measured. With
    ``exchange_passes`` > 0 the P̂ layout then goes through exchange passes: each neuron in
    turn is replaced by the atom that best explains what the others leave, all are refined,
    and the swap is kept if the refinement's objective falls (a greedy order can leave a
    neuron in another basin; the earlier P̂ layouts are not exchanged).
    Reads the samples only, and no random draw.

    Returns
    -------
    list of (float, ndarray)
        Per P̂ = 1 … max_neurons: :func:`static_fit_cost` and α (P̂, 5).
    """
    chol = np.linalg.cholesky(samples.information)  # W_s = C_s C_sᵀ
    target = np.einsum("sji,sj->si", chol, samples.currents).reshape(-1)
    weight_ridge = 1.0 / weight_prior_m3ps**2 if weight_prior_m3ps > 0 else 0.0
    speed_scale = family.neuron_speed_prior_factor * float(
        np.linalg.norm(samples.currents, axis=1).max(initial=0.0))
    lower = samples.positions.min(axis=0) - family.box_margin_m
    upper = samples.positions.max(axis=0) + family.box_margin_m
    axes = [np.linspace(lo, hi, max(2, int(round((hi - lo) / family.dictionary_spacing_m)) + 1))
            for lo, hi in zip(lower, upper, strict=True)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    widths = np.asarray(family.dictionary_widths_m)
    atom_centres = np.repeat(lattice, len(widths), axis=0)
    atom_widths = np.tile(widths, len(lattice))
    atoms = _whitened_atoms(samples.positions, chol, atom_centres, atom_widths)
    atom_ridge = neuron_speed_ridge(atom_widths, speed_scale, weight_ridge)

    projected = ProjectedLayoutResidual(samples.positions, chol, target, speed_scale,
                                        weight_ridge)

    def next_atom(layout: np.ndarray) -> np.ndarray:
        """The atom that best explains what ``layout``'s neurons leave (its row [c, σ])."""
        left, orthogonal = target, atoms
        if len(layout):  # what the neurons leave, and the atoms orthogonal to them
            chosen = _whitened_atoms(samples.positions, chol, layout[:, :3], layout[:, 3])
            both = np.c_[target, atoms]
            both = both - chosen @ np.linalg.lstsq(chosen, both, rcond=None)[0]
            left, orthogonal = both[:, 0], both[:, 1:]
        gain = (orthogonal.T @ left) ** 2 / ((orthogonal**2).sum(axis=0) + atom_ridge + 1e-300)
        best = int(np.argmax(gain))
        return np.r_[atom_centres[best], atom_widths[best]]

    def refine(layout: np.ndarray) -> tuple[np.ndarray, float]:
        """All centres and widths refined (weights projected); the layout and its misfit with
        the priors (the refinement's own objective)."""
        k = len(layout)
        low = np.tile(np.r_[lower - family.box_margin_m, family.refine_width_range_m[0]], k)
        high = np.tile(np.r_[upper + family.box_margin_m, family.refine_width_range_m[1]], k)
        x0 = np.clip(layout.reshape(-1), low + 1e-9 * (high - low), high - 1e-9 * (high - low))
        fit = optimize.least_squares(projected.residual, x0, jac=projected.jacobian,
                                     bounds=(low, high), max_nfev=300)
        return fit.x.reshape(-1, 4), 2.0 * float(fit.cost)

    def with_weights(layout: np.ndarray) -> np.ndarray:
        return np.column_stack([projected.weights(layout), layout])

    layout = np.zeros((0, 4))
    out = []
    for _ in range(max_neurons):
        layout, objective = refine(np.vstack([layout, next_atom(layout)]))
        out.append(layout)
    for _ in range(family.exchange_passes):  # P̂'s layout: each neuron swapped for the best atom
        improved = False
        for j in range(len(layout)):
            others = np.delete(layout, j, axis=0)
            swapped, swapped_objective = refine(np.vstack([others, next_atom(others)]))
            if swapped_objective < objective * (1.0 - 1e-6):
                layout, objective, improved = swapped, swapped_objective, True
        out[-1] = layout
        if not improved:
            break
    return [(static_fit_cost(samples, alpha), alpha) for alpha in map(with_weights, out)]


def static_start_candidates(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                            settings: EstimatorSettings, rng: np.random.Generator,
                            max_fit_iterations: int = 200) -> list[tuple[float, np.ndarray]]:
    """Static RBF fits to the local currents, best (lowest :func:`static_fit_cost`) first.

    "incremental": the one start of :func:`incremental_layouts` (no random draw);
    "incremental_and_box": that start first, then the "box" fits best first. Otherwise
    :func:`fit_rbf_to_currents` from ``n_starts`` layouts: centres uniform in the box of the
    sample positions grown by ``box_margin_m`` ("box"; neurons beside the tracks, where a
    field's sources usually are) or k-means centres of the positions jittered by
    ``centre_jitter_m`` ("kmeans"), equal widths from their spacing, ω = 0. Reads the samples
    only.
    """
    incremental = []
    if family.centre_placement in ("incremental", "incremental_and_box"):
        incremental = [incremental_layouts(samples, n_neurons, family,
                                           settings.start_weight_prior_m3ps)[-1]]
        if family.centre_placement == "incremental":
            return incremental
    out = []
    lower = samples.positions.min(axis=0) - family.box_margin_m
    upper = samples.positions.max(axis=0) + family.box_margin_m
    for _ in range(family.n_starts):
        if family.centre_placement in ("box", "incremental_and_box"):
            centres = rng.uniform(lower, upper, (n_neurons, 3))
            widths = spacing_widths(centres, family.width_spacing_factor,
                                    family.min_start_width_m)
        else:
            centres = kmeans_centres(samples.positions, n_neurons, rng)
            widths = spacing_widths(centres, family.width_spacing_factor,
                                    family.min_start_width_m)
            centres = centres + rng.normal(0.0, family.centre_jitter_m, centres.shape)
        alpha0 = np.column_stack([np.zeros(n_neurons), centres, widths])
        alpha, _ = fit_rbf_to_currents(samples, alpha0, settings, max_fit_iterations,
                                       jacobian="numpy")
        out.append((static_fit_cost(samples, alpha), alpha))
    out.sort(key=lambda pair: pair[0])
    return incremental + out


def select_n_neurons(samples: LocalCurrents, family: FamilySettings,
                     settings: EstimatorSettings, rng: np.random.Generator
                     ) -> tuple[int, dict[int, float]]:
    """P̂ by the Bayesian information criterion of the static fit to the local currents.

    BIC(P) = χ²(P) + 5P ln(3 n_s) (χ² = :func:`static_fit_cost` of the start's static fit: the
    incremental pass, or the best of ``n_starts`` random fits; n_s samples of 3 components): the
    stated rule that a neuron must lower the information-weighted misfit by more than
    5 ln(3 n_s) to be kept. Candidates above n_s are skipped.

    Returns
    -------
    n_neurons : int
        The P̂ of least BIC.
    criterion : dict
        BIC per candidate P̂.
    """
    n_s = samples.positions.shape[0]
    candidates = [p for p in family.select_candidates if p <= n_s]
    nested = []
    if family.centre_placement == "incremental" and candidates:
        # one incremental pass gives the fit of every P̂ up to the largest (the same fits as
        # a pass stopped at each P̂: each neuron depends only on those before it)
        nested = incremental_layouts(samples, max(candidates), family,
                                     settings.start_weight_prior_m3ps)
    criterion = {}
    for p in candidates:
        best = (nested[p - 1][0] if nested
                else min(cost for cost, _ in static_start_candidates(samples, p, family,
                                                                     settings, rng)))
        criterion[p] = best + 5 * p * np.log(3 * n_s)
    if not criterion:
        raise ValueError(f"no select_candidates <= {n_s} samples")
    return min(criterion, key=criterion.get), criterion


ORACLE_FIT_ITERATIONS = 1000


def fit_rbf_direct(positions: np.ndarray, velocities: np.ndarray, n_neurons: int,
                   family: FamilySettings, settings: EstimatorSettings,
                   rng: np.random.Generator, sigma_mps: float = 1e-4,
                   extra_starts: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """The family fitted straight to current samples (no dynamics, no eq 7): the best of the
    same data-driven starts as the estimate (:func:`static_start_candidates`).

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


def field_standard_error(alpha: np.ndarray, covariance: np.ndarray, free: np.ndarray,
                         points: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Standard error (m/s) of the estimated current at ``points`` (n, 3): √tr(G C Gᵀ) per point,
    G = ∂v/∂α_free of eq (3) (central differences), C the estimate's covariance of the free
    flow parameters (:attr:`FlowEstimate.covariance`)."""
    params = np.asarray(alpha, dtype=float).reshape(-1)
    idx = np.flatnonzero(np.asarray(free, dtype=bool))
    if covariance.shape != (idx.size, idx.size):
        raise ValueError("covariance must match the free parameters")
    grads = np.empty((len(points), 3, idx.size))
    for col, k in enumerate(idx):
        h = step * max(1.0, abs(params[k]))
        up, down = params.copy(), params.copy()
        up[k] += h
        down[k] -= h
        grads[:, :, col] = (rbf_velocity(points, alpha_from_vector(up))
                            - rbf_velocity(points, alpha_from_vector(down))) / (2 * h)
    var = np.einsum("nij,jk,nik->n", grads, covariance, grads)
    return np.sqrt(np.maximum(var, 0.0))


def estimate_weight_t_values(estimate: FlowEstimate) -> np.ndarray:
    """|ω_p| / se(ω_p) of an eq (7) estimate (P,), se from its own covariance
    (:attr:`FlowEstimate.covariance`); 0 for a weight that was not free."""
    alpha = np.asarray(estimate.alpha, dtype=float).reshape(-1)
    free_index = np.flatnonzero(estimate.free_mask)
    t = np.zeros(alpha.size // 5)
    variances = np.diag(estimate.covariance)
    for col, k in enumerate(free_index):
        if k % 5 == 0 and np.isfinite(variances[col]):
            t[k // 5] = abs(alpha[k]) / np.sqrt(max(variances[col], 1e-300))
    return t


def _screen_start(log: SurveyLog, twin_theta: np.ndarray, alpha: np.ndarray,
                  screen: EstimatorSettings, offsets: np.ndarray | None) -> FlowEstimate | None:
    """The screen of one start, or None when eq (7)'s model is not finite at it (a static fit
    whose weights extrapolate to a current the twin replay cannot integrate): that start is
    discarded by the screen, the others compete (stated rule, not a crash)."""
    try:
        return estimate_flow(log, twin_theta, alpha, screen, offsets)
    except ValueError as error:
        if "not finite at the initial parameters" not in str(error):
            raise
        return None


def _screen_choice(screened: list[FlowEstimate], score: str) -> int:
    """The screened start to continue (index).

    "residual": least residual reached. "gn_minimum": of the starts whose Gauss–Newton model
    predicts a minimum cost ½‖r‖² within one residual variance σ̂²/2 of the least predicted
    one (a χ² difference under 1: basins the data cannot tell apart), the one of least
    residual reached (the nearest to its minimum, so the fewest eq 7 iterations left);
    σ̂² = ‖r‖² / (rows − unknowns) of the best predicted start, its own error scale.
    """
    residuals = np.array([e.residual_norm for e in screened])
    if score == "residual":
        return int(np.argmin(residuals))
    predicted = np.array([e.predicted_min_residual_norm for e in screened])
    best = int(np.argmin(predicted))
    variance = screened[best].residual_variance
    tied = 0.5 * predicted**2 <= 0.5 * predicted[best] ** 2 + 0.5 * variance
    return int(np.flatnonzero(tied)[np.argmin(residuals[tied])])


def _screen_and_continue(log: SurveyLog, twin_theta: np.ndarray, starts: list[np.ndarray],
                         offsets: list[np.ndarray | None], settings: EstimatorSettings,
                         family: FamilySettings, prior_peak_speed_mps: float = 0.0
                         ) -> tuple[FlowEstimate, int, int, np.ndarray]:
    """Screen the starts by ``screen_iterations`` of eq (7) each; continue the one of least
    ``screen_score`` (the residual reached, or the residual at the minimum of the Gauss–Newton
    model at the screened iterate, :attr:`FlowEstimate.predicted_min_residual_norm`) to the
    stop rule, the layout of a neuron whose weight the screened estimate
    determines to fewer than ``freeze_below_t`` standard errors (eq 7's own covariance) fixed.
    With ``prior_peak_speed_mps`` = S > 0 the continuation (run even when the screen stopped)
    carries the prior on each neuron's peak speed of scale S, its rows in the units of the
    chosen screen's residual scale σ̂ = √(‖r‖² / (rows − unknowns)).

    Returns its estimate (iterations of its screen and continuation, histories concatenated),
    the chosen start's index, the other starts' screen iterations and the frozen neurons (bool).
    """
    screen = replace(settings, max_iterations=min(family.screen_iterations,
                                                  settings.max_iterations))
    screened = [_screen_start(log, twin_theta, alpha, screen, offset)
                for alpha, offset in zip(starts, offsets, strict=True)]
    kept = [k for k, e in enumerate(screened) if e is not None]
    if not kept:
        raise EstimationError("the model is not finite at any screened start")
    chosen = kept[_screen_choice([screened[k] for k in kept], family.screen_score)]
    best = screened[chosen]
    others = sum(e.iterations for e in screened if e is not None) - best.iterations
    left = settings.max_iterations - best.iterations
    frozen = np.zeros(len(best.alpha), dtype=bool)
    prior = prior_peak_speed_mps > 0
    if left < 1 or (not prior and (best.converged
                                   or best.status.startswith(("stalled", "diverged")))):
        return best, chosen, others, frozen
    if prior:  # the continuation minimises eq (7) with the prior, in the screen's own units
        settings = replace(settings, prior_peak_speed_mps=prior_peak_speed_mps,
                           prior_residual_scale=float(np.sqrt(best.residual_variance)))
    if settings.free == "all" and family.freeze_below_t > 0:
        frozen = estimate_weight_t_values(best) < family.freeze_below_t
    # the continuation goes on with the damping the screen ended with (not from the start's)
    damping = best.history[-1].get("damping", settings.lm_initial_damping) if best.history else (
        settings.lm_initial_damping)
    rest = estimate_flow(log, twin_theta, best.alpha,
                         replace(settings, max_iterations=left,
                                 lm_initial_damping=max(float(damping), 0.0)),
                         best.start_offsets, frozen_layout=frozen)
    fit = replace(rest, initial_alpha=best.initial_alpha,
                  iterations=best.iterations + rest.iterations,
                  history=list(best.history) + list(rest.history),
                  seconds=best.seconds + rest.seconds,
                  initial_residual_norm=best.initial_residual_norm)
    return fit, chosen, others, frozen


def estimate_flow_data_start(
    log: SurveyLog,
    twin_theta: np.ndarray,
    n_neurons: int | str,
    settings: EstimatorSettings,
    family: FamilySettings,
    segment_s: float | tuple[float, ...],
    rng: np.random.Generator,
) -> FlowEstimate:
    """Eq (7) from the family's own data-driven start (reads the log only, never the truth).

    1. :func:`local_currents` on segments of each length in ``segment_s`` (s) of the log;
    2. P̂ = ``n_neurons`` or, for "select", :func:`select_n_neurons` (BIC of the static fit to
       the samples of the first length);
    3. :func:`static_start_candidates`: per segment length, ``n_starts`` layouts placed from the
       surveyed positions, each fitted statically to that length's local currents; its
       ``n_screened`` best (static misfit) are screened, ``n_screened`` × lengths in all.
       Short segments give many noisy samples, long ones few samples that average the noise
       but blur the field; which serves a log best is not known in advance (lake config seed:
       3 s, lake seeds 1 and 2: 6 s), and neither the static misfit on one length's samples
       nor eq (7)'s residual at the start says it (ranking by it failed lake seeds 1, 2);
    4. :func:`_screen_and_continue`: ``screen_iterations`` of eq (7) from each, the best
       continued to the stop rule under the identifiability rule: a neuron whose weight the
       screened estimate determines to fewer than ``freeze_below_t`` standard errors
       (:func:`estimate_weight_t_values`, eq 7's own covariance) keeps its centre and width
       (its weight stays free), so eq (7) does not crawl along the valley of a neuron the data
       cannot place; with ``eq7_speed_prior_factor`` > 0 the continuation carries the prior on
       each neuron's peak speed of scale factor × the fastest local current of any length.

    Returns
    -------
    FlowEstimate
        ``iterations``: eq (7) iterations along the chosen start (its screen included);
        ``discarded_screen_iterations``: the other screened starts' eq (7) iterations;
        ``init_iterations``: segment GN iterations; ``selected_n_neurons`` the P̂
        used; ``frozen_neurons`` the neurons the rule froze.
    """
    start = time.perf_counter()
    lengths = (segment_s,) if np.isscalar(segment_s) else tuple(segment_s)
    if not lengths:
        raise ValueError("segment_s needs at least one segment length")
    criterion: dict[int, float] = {}
    starts: list[np.ndarray] = []
    offsets: list[np.ndarray | None] = []
    init_iterations = dropped = 0
    fastest_mps = 0.0
    for length in lengths:
        samples = local_currents(log, twin_theta, float(length), settings.axis_weights,
                                 excluded=excluded_by_rule(log, twin_theta, settings))
        init_iterations += samples.iterations
        dropped += samples.dropped_segments
        fastest_mps = max(fastest_mps, float(np.linalg.norm(samples.currents, axis=1).max()))
        if n_neurons == "select":
            n_neurons, criterion = select_n_neurons(samples, family, settings, rng)
        candidates = static_start_candidates(samples, int(n_neurons), family, settings, rng)
        kept = family.n_screened + (family.centre_placement == "incremental_and_box")
        starts += [alpha for _, alpha in candidates[:kept]]
        offsets += [samples.start_offsets if settings.estimate_start else None] * min(
            kept, len(candidates))
    init_seconds = time.perf_counter() - start
    fit, chosen, others, frozen = _screen_and_continue(
        log, twin_theta, starts, offsets, settings, family,
        settings.eq7_speed_prior_factor * fastest_mps)
    return replace(
        fit,
        initial_alpha=starts[chosen].copy(),
        seconds=time.perf_counter() - start,
        init_iterations=init_iterations,
        init_seconds=init_seconds,
        discarded_screen_iterations=others,
        selected_n_neurons=int(n_neurons),
        selection_criterion=criterion,
        frozen_neurons=np.flatnonzero(frozen),
        dropped_segments=dropped,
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
