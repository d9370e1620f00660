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
``max_backtracks`` times before the damping is raised.
``method="gn"`` runs the literal eq (7) and reports divergence / rank deficiency in ``status``.
Stop: an accepted step with ‖Δα‖ ≤ δ_α (Table 1: 0.3, loose) *and* a relative tolerance
(‖Δz‖ ≤ rel_tol (‖z‖ + rel_tol) or a relative cost decrease ≤ rel_tol); ``rel_tol = 0`` gives
the paper's rule alone. ``stat_tol > 0`` replaces the relative tolerance by a statistical rule
(the undamped GN step left predicts a cost decrease ≤ stat_tol · σ̂², see
:class:`EstimatorSettings`). ``field_tol_mps > 0`` adds a field-space small-step rule: an accepted
step that satisfies the paper's rule and changed the estimated current v(p; α) of eq (3) at the
surveyed positions by ≤ ``field_tol_mps`` (rms, m/s) also stops (the paper's ‖Δα‖ ≤ δ_α with
the physical unit of the estimate instead of α's mixed units).

Starts
------
:func:`estimate` is the one entry: ``estimate(log, twin_theta, settings, inputs, start)`` runs
the start registered as ``start`` in :data:`START_STRATEGIES` (one signature each): "data" (the
family's data-driven start, :func:`estimate_flow_data_start`: local currents, a centre
placement of :data:`CENTRE_PLACEMENTS`, static fits, a screen by a few eq (7) iterations) and,
from a given α^(0), "direct" (:func:`estimate_flow`), "weights_first"
(:func:`estimate_flow_weights_first`: ω first, then all 5P) and "local_currents"
(:func:`estimate_flow_local_currents`: constant currents on short segments of the log,
:func:`local_currents`, and an RBF fitted to them, :func:`fit_rbf_to_currents`; its own
iterations are reported apart from eq 7's).

Modules
-------
``results`` (FlowEstimate, EstimationError), ``settings``, ``sampling`` (schedule, stacking,
surface band), ``twin_model`` (the only CasADi module), ``problem`` (eq 7 residual and
Jacobian), ``lsq`` (numpy-only damped least squares), ``segment_currents`` (local currents),
``static_fit`` (eq 3 fitted to current samples), ``placements`` (centre placements, P̂
selection), ``diagnostics`` (standard errors, t-values), ``uncertainty`` (the predictive σ̂ of the
field), ``eq7`` (:func:`estimate_flow`,
:func:`fit_constant_current`), ``starts`` (the starts, their registry and :func:`estimate`).

The estimator never reads α* or the true field: its only inputs are the log, the twin's
parameters, the initial α and the settings. What reads the truth to judge an estimate (the
oracle, the data floor) is :mod:`dtrepro.flow_judge`, which no module here imports.
"""

from dtrepro.estimation.diagnostics import (
    estimate_weight_t_values,
    field_parameter_jacobian,
    field_standard_error,
)
from dtrepro.estimation.eq7 import (
    estimate_flow,
    fit_constant_current,
)
from dtrepro.estimation.lsq import (
    SolverSettings,
)
from dtrepro.estimation.placements import (
    CENTRE_PLACEMENTS,
    CentrePlacement,
    incremental_layouts,
    kmeans_centres,
    select_n_neurons,
    spacing_widths,
    static_start_candidates,
)
from dtrepro.estimation.problem import (
    MotionIntegralErrors,
    motion_integral_errors,
)
from dtrepro.estimation.results import (
    EstimationError,
    FlowEstimate,
)
from dtrepro.estimation.sampling import (
    SampleSchedule,
    error_rows_kept,
    excluded_by_rule,
    in_surface_band,
    ring_pairs,
    sample_schedule,
    surface_band_exclusion,
)
from dtrepro.estimation.segment_currents import (
    LocalCurrents,
    local_currents,
)
from dtrepro.estimation.settings import (
    EstimatorSettings,
    FamilySettings,
)
from dtrepro.estimation.starts import (
    START_STRATEGIES,
    StartInputs,
    estimate,
    estimate_flow_data_start,
    estimate_flow_local_currents,
    estimate_flow_weights_first,
)
from dtrepro.estimation.static_fit import (
    ProjectedLayoutResidual,
    fit_rbf_to_currents,
    neuron_speed_ridge,
    rbf_velocity_and_parameter_jacobian,
    static_fit_cost,
)
from dtrepro.estimation.twin_joint import (
    TwinParameterEstimate,
    estimate_flow_and_twin,
)
from dtrepro.estimation.uncertainty import (
    TWIN_PARAMETER_GROUPS,
    FieldUncertainty,
    coverage_gap,
    field_uncertainty,
    misfit_and_coverage,
    twin_parameter_spread,
)

__all__ = [
    "CENTRE_PLACEMENTS",
    "CentrePlacement",
    "START_STRATEGIES",
    "TWIN_PARAMETER_GROUPS",
    "StartInputs",
    "estimate",
    "EstimationError",
    "EstimatorSettings",
    "FieldUncertainty",
    "FamilySettings",
    "FlowEstimate",
    "LocalCurrents",
    "MotionIntegralErrors",
    "ProjectedLayoutResidual",
    "SampleSchedule",
    "SolverSettings",
    "TwinParameterEstimate",
    "coverage_gap",
    "error_rows_kept",
    "estimate_flow",
    "estimate_flow_and_twin",
    "estimate_flow_data_start",
    "estimate_flow_local_currents",
    "estimate_flow_weights_first",
    "estimate_weight_t_values",
    "excluded_by_rule",
    "field_parameter_jacobian",
    "field_standard_error",
    "field_uncertainty",
    "fit_constant_current",
    "fit_rbf_to_currents",
    "in_surface_band",
    "incremental_layouts",
    "kmeans_centres",
    "local_currents",
    "misfit_and_coverage",
    "motion_integral_errors",
    "neuron_speed_ridge",
    "rbf_velocity_and_parameter_jacobian",
    "ring_pairs",
    "sample_schedule",
    "select_n_neurons",
    "spacing_widths",
    "static_fit_cost",
    "static_start_candidates",
    "surface_band_exclusion",
    "twin_parameter_spread",
]
