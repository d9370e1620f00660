"""The estimator's settings: :class:`EstimatorSettings` (eq 4-7, ``flow.estimator``) and
:class:`FamilySettings` (its RBF family and data-driven start, ``flow.estimator.family``),
each copied from its config section by ``from_config``.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, fields, replace
from typing import Any

import numpy as np

from dtrepro.config import EstimatorConfig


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
        linearisation), or by the residual reached after ``screen_iterations``.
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
