"""The ``flow`` section (eq 2-7): the truth, the estimator, its family and the survey."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from dtrepro.config._base import (
    Bounds,
    FieldRuleError,
    FiniteFloat,
    NonNegFloat,
    PositiveFloat,
    Strict,
    Vec3,
    _ordered_bounds,
)


# --------------------------------------------------------------------------- flow (eq 2-7)
class VortexTruth(Strict):
    """A truth outside the RBF model class: a sum of smooth 3-D vortex tubes plus a uniform part."""

    axes_points_m: list[Vec3] = Field(description="a point on each vortex axis (m)")
    axes_directions: list[Vec3] = Field(description="direction of each vortex axis")
    core_radii_m: list[PositiveFloat]
    circulations_m2_s: list[FiniteFloat] = Field(
        description="start values; solved so the field reproduces the ADCP reading exactly"
    )
    axial_lengths_m: list[PositiveFloat] | None = Field(
        None, description="axial fade length of each tube (null: infinite tubes)"
    )

    @model_validator(mode="after")
    def _same_length(self) -> VortexTruth:
        n = len(self.axes_points_m)
        if self.axial_lengths_m is not None and len(self.axial_lengths_m) != n:
            raise FieldRuleError("axial_lengths_m", f"needs one entry per vortex ({n})")
        for name in ("axes_directions", "core_radii_m", "circulations_m2_s"):
            if len(getattr(self, name)) != n:
                raise FieldRuleError(name, f"needs one entry per vortex axis point ({n})")
        return self




class RandomOceanConfig(Strict):
    """A seeded random truth inside the model class (``flow.truth: random``, :mod:`dtrepro.oceans`).

    Deterministic from ``seed`` alone (not from the scenario's root seed, which drives the noise):
    P* neurons, their centres uniform in the swarm's workspace (the box of the start positions,
    the target and the desired final positions) grown by ``workspace_margin_m``, widths uniform in
    ``width_m``, an ADCP reading at a point drawn uniformly in the workspace (below z = 0) with a
    direction uniform on the sphere and a log-uniform speed in ``adcp_speed_mps``; the weights
    solved (minimum norm) so the field reproduces the reading exactly. A draw whose mean speed over
    the workspace is not within ``max_speed_ratio`` of the reading speed (either way) is redrawn
    (the min-norm weights of neurons far from p_c make a field the reading does not describe);
    the number of redraws is part of the draw.
    """

    seed: int = Field(0, ge=0, description="the ocean's own seed (numpy default_rng)")
    n_neurons: Annotated[list[int], Field(min_length=2, max_length=2)] = Field(
        [3, 8], description="P* drawn uniformly from [lo, hi] inclusive (at least 3)"
    )
    width_m: Bounds = Field([1.0, 3.0], description="sigma_p uniform in [lo, hi] (m)")
    adcp_speed_mps: Bounds = Field(
        [0.02, 0.3], description="|v^c| log-uniform in [lo, hi] (m/s)"
    )
    workspace_margin_m: NonNegFloat = Field(
        1.0, description="centres are drawn in the workspace box grown by this (m)"
    )
    max_speed_ratio: Annotated[float, Field(ge=1.0, allow_inf_nan=False)] = Field(
        3.0,
        description="accept a draw when its mean speed over the workspace is within "
        "[1/ratio, ratio] x the reading speed (else redraw)",
    )
    max_draws: int = Field(200, ge=1, description="redraws before the seed is refused")

    @model_validator(mode="after")
    def _ranges(self) -> RandomOceanConfig:
        _ordered_bounds("n_neurons", [float(n) for n in self.n_neurons], 3.0, None)
        _ordered_bounds("width_m", self.width_m, 1e-9, None)
        _ordered_bounds("adcp_speed_mps", self.adcp_speed_mps, 1e-9, None)
        return self


class TidalTruth(Strict):
    """A sheared, veering tidal stream (``flow.truth: tidal``, :class:`dtrepro.flow.TidalField`):
    out of the model class, matched in closed form to the scenario's ADCP reading."""

    shear_depth_m: PositiveFloat = Field(
        2.0, description="the stream's speed decays by 1/e over this depth below p_c (m)"
    )
    veer_rad_per_m: FiniteFloat = Field(
        0.3, description="the heading turns by this per metre of height (rad/m)"
    )
    cross_shear_fraction: FiniteFloat = Field(
        0.5, description="cross-stream shear a: speed x (1 + a tanh(eta / L)) (dimensionless)"
    )
    cross_shear_width_m: PositiveFloat = Field(2.0, description="L of the cross-stream shear (m)")
    tidal_period_s: PositiveFloat = Field(
        44712.0, description="the stream turns once per period (s); M2 tide: 12.42 h"
    )


class EstimatorFamilyConfig(Strict):
    """The estimator's own RBF family (eq 2-3): its neuron count P̂ and where its neurons start.

    Independent of the truth: no field of this section is read from ``flow.neuron_*``. Whether
    eq (7) refines centres and widths as well as the weights is ``flow.estimator.free``.
    """

    n_neurons: Annotated[int, Field(ge=1)] | Literal["known", "select"] = Field(
        "known",
        description="P̂: an int; 'known' = the truth's neuron count (the reading 'model order "
        "known', flow.reading_model_order_known = 1 in metrics.json); 'select' = chosen from "
        "select_candidates by the information criterion of the start's static fit",
    )
    start: Literal["data", "truth_layout"] = Field(
        "data",
        description="'data': centres placed from the surveyed positions (centre_placement), "
        "widths from their spacing, weights and layout fitted to local currents of the log, the "
        "best screened by eq (7) (reads no truth); "
        "'truth_layout': the truth's own centres and widths shifted by initial_centre_shift_m and "
        "scaled by initial_width_scale (reads the truth: a labelled easier reading)",
    )
    segment_s: Annotated[list[PositiveFloat], Field(min_length=1)] = Field(
        [3.0, 4.5, 6.0],
        description="data start: lengths (s) of the log segments on which local constant "
        "currents are fitted, one set of static fits per length; longer segments give fewer "
        "samples that average more noise; the start of every length is screened "
        "(docs/benchmarks.md)",
    )
    n_starts: int = Field(
        32, ge=1, description="data start: k-means + static fits tried (the best few screened)"
    )
    n_screened: int = Field(
        3, ge=1,
        description="data start: best static fits per segment length screened by a few eq (7) "
        "iterations",
    )
    screen_iterations: int = Field(
        3, ge=1, description="eq (7) iterations of each screened start (counted in iterations)"
    )
    screen_score: Literal["gn_minimum", "residual"] = Field(
        "gn_minimum",
        description="data start: the screened start continued is the one of least residual at "
        "the minimum of eq (7)'s Gauss-Newton model at its screened iterate ('gn_minimum': where "
        "its basin ends by its own linearisation) or of least residual reached after "
        "screen_iterations ('residual': it can choose a shallower basin that is ahead "
        "after 3 iterations)",
    )
    centre_placement: Literal["incremental", "box", "kmeans", "incremental_and_box"] = Field(
        "incremental",
        description="data start: 'incremental' (deterministic): neurons added one at a time, "
        "each the dictionary atom (a lattice of centres every dictionary_spacing_m over the box "
        "of the surveyed positions grown by box_margin_m, times dictionary_widths_m) that best "
        "explains what the ones before leave of the local currents, then all refined with the "
        "weights solved linearly (variable projection), one start per segment length; "
        "'box': n_starts random layouts uniform in that box; 'kmeans': k-means "
        "centres of the positions jittered by centre_jitter_m (on the tracks); 'box' and "
        "'kmeans' screen the n_screened best static fits per segment length; "
        "'incremental_and_box': the incremental start and the n_screened best box fits per "
        "segment length, screened together",
    )
    dictionary_spacing_m: PositiveFloat = Field(
        0.75, description="data start 'incremental': spacing (m) of the lattice of candidate "
        "centres",
    )
    dictionary_widths_m: Annotated[list[PositiveFloat], Field(min_length=1)] = Field(
        [0.75, 1.0, 1.5, 2.0, 2.5, 3.0],
        description="data start 'incremental': candidate widths σ (m) of each lattice centre",
    )
    refine_width_range_m: Annotated[list[PositiveFloat], Field(min_length=2, max_length=2)] = Field(
        [0.3, 5.0],
        description="data start 'incremental': bounds (m) of the widths in the refinement "
        "(centres are bounded by the box grown by a further box_margin_m)",
    )
    neuron_speed_prior_factor: NonNegFloat = Field(
        10.0,
        description="data start 'incremental': a zero-mean prior on each neuron's peak speed "
        "|omega_p| / (e sigma_p^2) of scale this factor x the fastest local current of the "
        "samples, in the atom choice and the refinement (0: none, which lets an atom "
        "the samples barely see take a weight of 1e12 on 20 s surveys of random oceans); "
        "eq (7) itself is not regularised",
    )
    exchange_passes: int = Field(
        0, ge=0,
        description="data start 'incremental': passes over the P-hat layout in which each "
        "neuron in turn is replaced by the dictionary atom that best explains what the others "
        "leave, all refined, the swap kept if the refinement's objective falls (0: none)",
    )
    box_margin_m: NonNegFloat = Field(
        2.0, description="data start 'box': margin (m) around the surveyed positions' box"
    )
    width_spacing_factor: PositiveFloat = Field(
        1.0, description="data start: σ^(0) = factor × mean nearest-centre spacing (m)"
    )
    min_start_width_m: PositiveFloat = Field(
        0.5, description="data start: σ^(0) is at least this (m)"
    )
    centre_jitter_m: NonNegFloat = Field(
        0.5, description="data start 'kmeans': Gaussian jitter (m) of the centres per start"
    )
    freeze_below_t: NonNegFloat = Field(
        1.0,
        description="identifiability rule: a neuron whose weight the screened eq (7) estimate "
        "determines to less than this many standard errors (|ω_p| / se(ω_p), eq 7's own "
        "covariance) keeps its centre and width for the rest of eq (7) (0: off)",
    )
    select_candidates: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=1)] = Field(
        [2, 3, 4, 5, 6, 7, 8],
        description="n_neurons 'select': the P̂ tried (2-8 covers the random "
        "oceans' P* range flow.random.n_neurons)",
    )

    @model_validator(mode="after")
    def _screen_within_starts(self) -> EstimatorFamilyConfig:
        if self.start == "truth_layout" and self.n_neurons != "known":
            raise FieldRuleError(
                "n_neurons", "start 'truth_layout' has the truth's neurons: needs 'known'"
            )
        if self.refine_width_range_m[0] >= self.refine_width_range_m[1]:
            raise FieldRuleError("refine_width_range_m", "needs lower < upper")
        if self.n_screened > self.n_starts:
            raise FieldRuleError(
                "n_screened", f"{self.n_screened} exceeds n_starts = {self.n_starts}"
            )
        return self


class EstimatorConfig(Strict):
    """Gauss-Newton / Levenberg-Marquardt estimator of eq (7)."""

    windows_M: int = Field(6, ge=1, description="Table 1: M = 6 measurement windows")
    samples_per_window: int = Field(10, ge=1, description="relative-error instants S per window")
    step_lambda: PositiveFloat = Field(1.0, description="Table 1: λ = 1")
    delta_alpha: PositiveFloat = Field(0.3, description="Table 1: δ_α = 0.3 (absolute, loose)")
    rel_tol: PositiveFloat = 1e-8
    stat_tol: NonNegFloat = Field(
        0.0,
        description="statistical stop (0: off, rel_tol used): stop when the undamped GN step from "
        "the new iterate predicts a cost decrease <= stat_tol * residual variance (the remaining "
        "step is within sqrt(2 stat_tol) standard errors); replaces rel_tol when > 0",
    )
    field_tol_mps: NonNegFloat = Field(
        0.0,
        description="field-space stop (0: off), m/s: an accepted step meeting the paper's rule "
        "that changed the estimated current at the surveyed positions by <= this (rms) also stops "
        "(alternative to rel_tol / stat_tol)",
    )
    max_iterations: int = Field(50, ge=1)
    lm_initial_damping: NonNegFloat = 1e-3
    free: Literal["all", "weights"] = "all"
    initial_omega_scale: FiniteFloat = Field(
        0.0,
        description="initial ω (0 by default: the estimator starts from no current)",
    )
    initial_centre_shift_m: Vec3 = Field(
        [0.3, -0.3, 0.2], description="initial centres = layout + shift"
    )
    initial_width_scale: PositiveFloat = Field(
        1.15, description="initial widths = layout widths × scale"
    )
    estimate_start: bool = Field(
        True, description="treat each start position as unknown (nuisance)"
    )
    twin_parameters: Literal["prior", "estimated"] = Field(
        "prior",
        description="'prior': eq (7) estimates the flow with the twin's prior Xi^DT (the "
        "paper); 'estimated': the twin's mass, added-mass and damping factors are estimated "
        "with alpha from the same survey, each with the prior width of "
        "flow.uncertainty.twin_prior (dtrepro/estimation/twin_joint.py), and seed the twins "
        "of the sim stage",
    )
    start_strategy: Literal["direct", "weights_first", "local_currents"] = Field(
        "direct",
        description="with family.start 'truth_layout' only: 'direct': LM on all 5P parameters "
        "from α^(0); 'weights_first': a few "
        "iterations on ω with the initial layout fixed, then all parameters (documented two-phase "
        "start, iterations of both phases counted); 'local_currents': constant currents fitted on "
        "short segments of the log, an RBF fitted to them, then eq (7) (the start's own "
        "iterations and seconds reported as flow.init_iterations / flow.init_seconds)",
    )
    init_segment_s: PositiveFloat = Field(
        3.0, description="segment length of the local_currents start (s)"
    )
    weight_phase_iterations: int = Field(3, ge=1, description="iterations of the weights phase")
    absolute_samples_per_window: int = Field(
        1, ge=1, description="absolute-error instants per window (paper, eq 4: 1 at t^m)"
    )
    axis_weights: Vec3 = Field([1.0, 1.0, 2.0], description="1/σ weights of x, y, z errors")
    method: Literal["lm", "gn"] = Field(
        "lm", description="LM safeguard or the literal GN of eq (7)"
    )
    backend: Literal["vm", "jit"] = Field(
        "jit", description="CasADi VM, or C compiled once per machine and cached (~2x faster)"
    )
    current_at: Literal["measured", "model"] = Field(
        "measured",
        description="where eq (4)'s P(p_i(t), alpha) takes the current: 'measured' = along the "
        "measured track p_i(t), as eq (4) and the L of eq (7) write it (reading in "
        "docs/paper-mapping.md); 'model' = at the twin's own predicted position",
    )
    surface_band_samples: Literal["exclude", "keep"] = Field(
        "exclude",
        description="data-validity rule of eq (4)-(7): 'exclude' = a vehicle's eq (4)-(5) errors "
        "from its first measured depth inside the twin's hull band (z_meas > -h/2 - "
        "surface_band_margin_m, h the twin's hull_height_m: its hull breaches) on, and every "
        "local-current segment holding such a sample, are left out (the twin's eq 1 has no "
        "surface; the windows are cumulative from t^0); 'keep' = every sample",
    )
    surface_band_margin_m: NonNegFloat = Field(
        0.0,
        description="surface_band_samples 'exclude': the band starts this far below the twin's "
        "breach depth -h/2 (m); 0: none needed for depth noise, since a vehicle's errors stay "
        "out from its first measured sample in the band (h/2 = 0.075 m gives z_meas > -h)",
    )
    backtrack_damping_factor: float = Field(
        4.0, ge=1.0,
        description="LM safeguard: a step accepted after k halvings multiplies the damping by "
        "factor^k (from >= 1e-6); 1 = off",
    )
    lm_acceleration: Literal["none", "geodesic"] = Field(
        "geodesic",
        description="LM step: 'geodesic' adds the geodesic acceleration of Transtrum & Sethna "
        "(2012), one extra replay per iteration, so steps follow a curved valley of eq (7) "
        "instead of being halved at its wall; 'none': the damped Gauss-Newton step alone "
        "(docs/benchmarks.md)",
    )
    start_weight_prior_m3ps: NonNegFloat = Field(
        0.0,
        description="local_currents start only: zero-mean prior scale on the weights omega "
        "(m^3/s) in the static RBF fit (0: none); eq (7) itself is not regularised",
    )
    eq7_speed_prior_factor: NonNegFloat = Field(
        0.0,
        description="data start only: eq (7) also carries the zero-mean prior on each neuron's "
        "peak speed |omega|/(e sigma^2) of scale factor x the fastest local current of the "
        "samples, in chi^2 units of the chosen screened start's own residual scale (one row "
        "per neuron; 0: eq (7) as the paper's, unregularised)",
    )
    family: EstimatorFamilyConfig = EstimatorFamilyConfig()

    #: knobs read only under a gate: ``{knob: (what the gate is, is it open)}``; a knob whose
    #: gate is closed must keep its default (a value away from it would do nothing)
    _GATED: ClassVar[dict[str, tuple[str, Callable[[EstimatorConfig], bool]]]] = {
        "start_strategy": ("family.start is 'truth_layout'",
                           lambda e: e.family.start == "truth_layout"),
        "initial_omega_scale": ("family.start is 'truth_layout'",
                                lambda e: e.family.start == "truth_layout"),
        "initial_centre_shift_m": ("family.start is 'truth_layout'",
                                   lambda e: e.family.start == "truth_layout"),
        "initial_width_scale": ("family.start is 'truth_layout'",
                                lambda e: e.family.start == "truth_layout"),
        "init_segment_s": ("the start is 'local_currents'",
                           lambda e: e.start_name == "local_currents"),
        "weight_phase_iterations": ("the start is 'weights_first'",
                                    lambda e: e.start_name == "weights_first"),
    }

    @model_validator(mode="after")
    def _no_knob_behind_a_closed_gate(self) -> EstimatorConfig:
        for knob, (gate, is_open) in self._GATED.items():
            if not is_open(self) and getattr(self, knob) != type(self).model_fields[knob].default:
                raise FieldRuleError(knob, f"has an effect only when {gate}; leave it out")
        return self

    @property
    def start_name(self) -> str:
        """The start of eq (7) (a name of ``dtrepro.estimation.START_STRATEGIES``): "data" for
        ``family.start: data``, else ``start_strategy`` (from the truth's layout)."""
        return "data" if self.family.start == "data" else self.start_strategy


class SurveyConfig(Strict):
    """Where the estimator's data come from (until the swarm run provides its own windows)."""

    source: Literal["guidance", "swarm"] = Field(
        "guidance",
        description="guidance: stand-in PD towards the formation; swarm: the first duration_s of "
        "the learned swarm's own run (no-dt exchange, controllers without any current knowledge)",
    )
    plan: Literal["formation", "coverage"] = Field(
        "formation",
        description="source 'guidance': where the AUVs go. 'formation' = each heads for its "
        "desired position at the target; 'coverage' = the operating region (where e_c is "
        "evaluated) shared out in strips across x, coverage_legs legs along y per AUV, each a "
        "diagonal in depth, flown by a carrot at guidance_max_speed_mps (dtrepro/survey_plan.py)",
    )
    coverage_legs: int = Field(
        1, ge=1, description="plan 'coverage': legs per AUV across its strip; refused when the "
        "longest path does not fit duration_s at guidance_max_speed_mps")
    duration_s: PositiveFloat = 60.0
    dt_s: PositiveFloat = 0.05
    guidance_kp_n_per_m: PositiveFloat = Field(100.0, description="stand-in survey guidance P gain")
    guidance_kd_n_s_per_m: PositiveFloat = Field(
        200.0, description="its D gain: strong enough to hold station in the lake and sea currents"
    )
    guidance_max_speed_mps: PositiveFloat = 0.15
    max_goal_depth_m: FiniteFloat = Field(
        -0.3,
        description="survey goals are kept at or below this depth: near the surface the hull "
        "breaches and the (submerged) twin model no longer explains the motion",
    )
    swarm_depth: Literal["mission", "below_surface_band"] = Field(
        "mission",
        description="source 'swarm': 'mission' = the swarm flies its own mission (the paper's "
        "data source); 'below_surface_band' = the same swarm, controllers and policies, with the "
        "formation's target lowered during the survey so its shallowest desired position is at "
        "max_goal_depth_m (near the surface the plant's hull breaches and the submerged twin of "
        "eq 4-7 explains the lost buoyancy with a spurious vertical current)",
    )

    swarm_pace: Literal["mission", "paced"] = Field(
        "mission",
        description="source 'swarm': 'mission' = the leader heads for p_t from the start (the "
        "paper's mission; the learned controllers cross the pool at up to ~0.5 m/s, where the "
        "twin's damping and added-mass errors grow); 'paced' = the same swarm, controllers, "
        "policies and links, flown in legs of swarm_leg_s whose leader target advances from the "
        "leader's start towards p_t by swarm_pace_mps x swarm_leg_s per leg",
    )
    swarm_pace_mps: PositiveFloat = Field(
        0.2, description="swarm_pace 'paced': speed at which the leader's leg target advances "
        "(0.2: with below_surface_band the pool, lake and sea bars on the config seeds and seed "
        "1 of pool and lake; lake at 0.15 ends in a wrong basin, docs/benchmarks.md)"
    )
    swarm_leg_s: PositiveFloat = Field(
        10.0, description="swarm_pace 'paced': length of one leg (s), the last one the remainder"
    )

    @model_validator(mode="after")
    def _one_step(self) -> SurveyConfig:
        if self.dt_s > self.duration_s:
            raise FieldRuleError(
                "dt_s", f"{self.dt_s} s exceeds duration_s = {self.duration_s} s"
            )
        if self.swarm_pace == "paced" and self.swarm_leg_s < self.dt_s:
            raise FieldRuleError(
                "swarm_leg_s", f"{self.swarm_leg_s} s is shorter than dt_s = {self.dt_s} s"
            )
        return self

    @property
    def n_steps(self) -> int:
        """Logged steps of the survey, ``round(duration_s / dt_s)`` as ``survey.run_survey``."""
        return int(round(self.duration_s / self.dt_s))


class TwinPriorSigma(Strict):
    """How well the twin's parameters are known, as relative standard deviations (1σ) of the
    groups ``vehicle.twin`` perturbs. Read by the flow estimate's uncertainty only (the twin's
    parameters are not estimated): the estimator never sees the plant's values."""

    mass_fraction: NonNegFloat = Field(
        0.05, description="rigid-body mass, the displaced volume scaled with it (the twin's trim "
        "kept: inertia only)")
    weight_fraction: NonNegFloat = Field(
        0.0, description="the mass alone, the volume kept (W - B moves: "
        "vehicle.twin.weight_factor's kind of error). 0: the twin's trim is known. The data "
        "cannot tell a weight error from a uniform vertical current: 1 % of the BlueROV2's "
        "weight (1.3 N) reads as ~2.4 cm/s")
    added_mass_fraction: NonNegFloat = 0.05
    linear_damping_fraction: NonNegFloat = 0.05
    quadratic_damping_fraction: NonNegFloat = 0.05


class UncertaintyConfig(Strict):
    """The flow estimate's predictive uncertainty σ̂ on the e_c grid (``field.csv`` column
    ``sigma_mps``): eq (7)'s own covariance, the twin's parameter uncertainty propagated through
    the fit, and the data's misfit and coverage (docs/paper-mapping.md, 'Flow uncertainty')."""

    twin_prior: TwinPriorSigma = TwinPriorSigma()
    identifiable_sigma_fraction: PositiveFloat = Field(
        0.1, description="a grid point is identifiable when σ̂ <= this fraction of the estimated "
        "speed there (flow.identifiable_share, flow.e_c_identifiable_mean_mps)")


class FlowConfig(Strict):
    truth: Literal["rbf", "vortex", "tidal", "random"] = Field(
        "rbf",
        description="the ground truth: 'rbf' = alpha* from neuron_centres_m / neuron_widths_m "
        "(the paper's class); 'vortex' = Lamb-Oseen tubes (section 'vortex') and 'tidal' = a "
        "sheared tidal stream (section 'tidal'), both out of class and matched to the ADCP "
        "reading; 'random' = a seeded random ocean inside the class (section 'random', which "
        "draws its own reading: adcp_* are not used)",
    )
    adcp_position_m: Vec3 = Field(description="p_c, the paper's ADCP reading position")
    adcp_velocity_mps: Vec3 = Field(description="v^c at p_c (m/s)")
    neuron_centres_m: list[Vec3] = Field(min_length=1, description="RBF centres c_p of the truth")
    neuron_widths_m: list[PositiveFloat] = Field(min_length=1, description="RBF widths σ_p (m)")
    vortex: VortexTruth | None = None
    tidal: TidalTruth = TidalTruth()
    random: RandomOceanConfig = RandomOceanConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    survey: SurveyConfig = SurveyConfig()
    uncertainty: UncertaintyConfig = UncertaintyConfig()
    grid_shape: Annotated[list[Annotated[int, Field(ge=2)]], Field(min_length=3, max_length=3)] = [
        17,
        19,
        5,
    ]
    grid_margin_m: Vec3 = Field(
        [0.5, 0.5, 0.3],
        description="e_c is evaluated on a grid over the swarm's operating region (the box of the "
        "start and desired final positions) grown by this margin (the surface caps it at z = 0)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> FlowConfig:
        if len(self.neuron_centres_m) != len(self.neuron_widths_m):
            raise FieldRuleError(
                "neuron_widths_m",
                f"{len(self.neuron_widths_m)} widths for {len(self.neuron_centres_m)} "
                "neuron_centres_m (one per neuron)",
            )
        if self.truth == "vortex" and self.vortex is None:
            raise FieldRuleError("vortex", "truth 'vortex' needs a 'vortex' section")
        return self


