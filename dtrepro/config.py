"""Typed, strict scenario configuration.

One pydantic schema for every scenario (pool, lake, sea, or a user's YAML). Every model forbids
unknown keys, every physical field carries its unit in its name, and a bad value raises
:class:`ConfigError` with a one-line message naming the field. This module imports no numerical
or domain code.

Sections
--------
``flow`` (eq 2-7), ``swarm`` (formation, target, starts), ``vehicle`` (eq 1 parameters of the
plant and of the twin), ``sensors``, ``obstacles``, ``safety`` (Table 1 ρ, R#), ``topology``
(eq 8), ``comm`` (eq 9), ``control`` (eq 10-17), ``matching`` (eq 18-20), ``change`` (the
changing-environment experiment), ``energy`` (E_total), ``sim`` and ``thresholds``.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
BUILTIN_SCENARIOS = ("pool", "lake", "sea")
SAME_POINT_M = 1e-6
"""Two positions closer than this (m) are the same point."""
MAX_OBSTACLE_RADIUS_M = 5.0
"""Largest obstacle radius (m) the schema accepts."""
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
"""A scenario ``name`` is a directory under ``--out``: no separators, not ``..``, not empty."""


class ConfigError(ValueError):
    """A scenario file or override that cannot be used; the message names the field."""


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
PositiveVec4 = Annotated[list[PositiveFloat], Field(min_length=4, max_length=4)]
NonNegVec4 = Annotated[list[NonNegFloat], Field(min_length=4, max_length=4)]


class Strict(BaseModel):
    """Base model: unknown keys are errors, the section is frozen, types are strict, floats finite.

    Frozen: a section is the settings the library receives, so nothing may assign to it (build a
    changed copy with ``model_copy(update=...)``). Strict: ``true`` is not the number 1.0 and
    ``6.0`` is not the integer 6 (an integer is still accepted for a float). Finite: ``.inf`` and
    ``.nan`` are refused everywhere.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class FieldRuleError(ValueError):
    """A cross-field rule broken at ``field`` (dotted, relative to the model that checks it)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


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


Bounds = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]


def _ordered_bounds(name: str, bounds: list[float], low: float, high: float | None) -> None:
    """``bounds = [lo, hi]`` with ``low <= lo <= hi (<= high)``; else :class:`FieldRuleError`."""
    lo, hi = bounds
    if not (low <= lo <= hi and (high is None or hi <= high)):
        upper = "" if high is None else f" <= {high:g}"
        raise FieldRuleError(name, f"[{lo:g}, {hi:g}] must satisfy {low:g} <= lo <= hi{upper}")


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
        "currents are fitted, one set of static fits per length (session 6: [3.0], as "
        "flow.estimator.init_segment_s; session 7: [3.0, 6.0]); longer segments give fewer "
        "samples that average more noise; the start of every length is screened "
        "(docs/benchmarks.md, sessions 7-8)",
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
        "screen_iterations ('residual', session 6: it chose a shallower basin that was ahead "
        "after 3 iterations)",
    )
    centre_placement: Literal["incremental", "box", "kmeans", "incremental_and_box"] = Field(
        "incremental",
        description="data start: 'incremental' (deterministic): neurons added one at a time, "
        "each the dictionary atom (a lattice of centres every dictionary_spacing_m over the box "
        "of the surveyed positions grown by box_margin_m, times dictionary_widths_m) that best "
        "explains what the ones before leave of the local currents, then all refined with the "
        "weights solved linearly (variable projection), one start per segment length; "
        "'box': n_starts random layouts uniform in that box (session 7); 'kmeans': k-means "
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
        "samples, in the atom choice and the refinement (0: none, session 8, which let an atom "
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
        description="n_neurons 'select': the P̂ tried (session 8: 2-6; 2-8 covers the random "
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
        "surface; the windows are cumulative from t^0); 'keep' = every sample (before session 8)",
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
        "(session 7; docs/benchmarks.md, session 8)",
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


class SurveyConfig(Strict):
    """Where the estimator's data come from (until the swarm run provides its own windows)."""

    source: Literal["guidance", "swarm"] = Field(
        "guidance",
        description="guidance: stand-in PD towards the formation; swarm: the first duration_s of "
        "the learned swarm's own run (no-dt exchange, controllers without any current knowledge)",
    )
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
        "1 of pool and lake; lake at 0.15 ends in a wrong basin, docs/benchmarks.md Session 8)"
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


# --------------------------------------------------------------------------- swarm
class SwarmConfig(Strict):
    target_m: Vec3 = Field(description="p_t, the leader's destination")
    ring_offsets_m: list[Vec3] = Field(
        min_length=2,
        description="γ_12, γ_23, …, γ_N1 with γ_ij = p_j − p_i (READING-NOTES); they must close",
    )
    start_positions_m: list[Vec3] = Field(min_length=2)
    start_yaw_rad: FiniteFloat = 0.0

    @field_validator("ring_offsets_m")
    @classmethod
    def _closes(cls, v: list[list[float]]) -> list[list[float]]:
        s = [sum(g[k] for g in v) for k in range(3)]
        if max(abs(c) for c in s) > 1e-9:
            raise ValueError(f"formation offsets do not close: their sum is {s}, must be 0")
        return v

    @model_validator(mode="after")
    def _geometry(self) -> SwarmConfig:
        """Sizes agree, starts distinct, formation non-degenerate and below the surface (z < 0)."""
        if len(self.start_positions_m) != len(self.ring_offsets_m):
            raise FieldRuleError(
                "start_positions_m",
                f"{len(self.start_positions_m)} start positions for "
                f"{len(self.ring_offsets_m)} AUVs (one ring offset per AUV)",
            )
        _distinct_points("start_positions_m", self.start_positions_m, "starts at the same point")
        if all(abs(c) < SAME_POINT_M for g in self.ring_offsets_m for c in g):
            raise FieldRuleError("ring_offsets_m", "all offsets are zero: no formation to keep")
        desired = self.desired_positions_m()
        _distinct_points("ring_offsets_m", desired, "gives the same desired point")
        if self.target_m[2] >= 0:
            raise FieldRuleError("target_m", f"z = {self.target_m[2]} m is not below the surface")
        for i, p in enumerate(desired):
            if p[2] >= 0:
                raise FieldRuleError(
                    f"ring_offsets_m.{i - 1}",
                    f"puts AUV {i + 1}'s desired point at z = {p[2]:.6g} m, above the surface",
                )
        return self

    @property
    def n_auv(self) -> int:
        return len(self.ring_offsets_m)

    def desired_positions_m(self) -> list[tuple[float, float, float]]:
        """Desired final positions when the leader sits at ``target_m`` (m), one per AUV.

        AUV 1 at p_t, AUV k+1 at p_t + γ_12 + … + γ_k,k+1 (γ_ij = p_j − p_i, READING-NOTES); the
        same sums as ``formation.desired_positions``, without numpy.
        """
        point = tuple(self.target_m)
        out = [point]
        for gamma in self.ring_offsets_m[:-1]:
            point = tuple(point[k] + gamma[k] for k in range(3))
            out.append(point)
        return out


def _distinct_points(field: str, points: list, what: str) -> None:
    """Raise :class:`FieldRuleError` on ``field.j`` if points i < j lie within SAME_POINT_M."""
    for j, q in enumerate(points):
        for i in range(j):
            if math.dist(points[i], q) < SAME_POINT_M:
                index = j - 1 if field == "ring_offsets_m" else j
                raise FieldRuleError(f"{field}.{index}", f"{what} as AUV {i + 1} ({list(q)})")


# --------------------------------------------------------------------------- vehicle (eq 1)
class VehicleParamsConfig(Strict):
    """Eq (1) parameters; default BlueROV2 Heavy (von Benzon et al. 2022), magnitudes."""

    mass_kg: PositiveFloat = 13.5
    inertia_z_kg_m2: PositiveFloat = 0.37
    added_mass: PositiveVec4 = Field([6.36, 7.12, 18.68, 0.222], description="kg, kg, kg, kg·m²")
    linear_damping: NonNegVec4 = Field([13.7, 0.0, 33.0, 0.0], description="N·s/m (yaw N·m·s/rad)")
    quadratic_damping: NonNegVec4 = Field([141.0, 217.0, 190.0, 1.5], description="N·s²/m²")
    volume_m3: PositiveFloat | None = Field(
        None, description="displaced volume; null = trimmed neutral (W = B) for the given mass"
    )
    water_density_kg_m3: PositiveFloat = 1000.0
    gravity_m_s2: PositiveFloat = 9.82
    hull_height_m: PositiveFloat = Field(
        0.15,
        description="band over which buoyancy and thrust fade at the surface (the paper's "
        "leader depth −0.1 m must be fully submerged)",
    )


class TwinErrorConfig(Strict):
    """How the twin's prior parameter set Ξ^DT differs from the plant's Ξ (relative factors)."""

    mass_factor: PositiveFloat = 1.0
    added_mass_factor: PositiveFloat = 1.02
    linear_damping_factor: PositiveFloat = 0.98
    quadratic_damping_factor: PositiveFloat = 1.02


class VehicleConfig(Strict):
    plant: VehicleParamsConfig = VehicleParamsConfig()
    twin: TwinErrorConfig = TwinErrorConfig()
    thrust_limits: PositiveVec4 = Field([80.0, 80.0, 80.0, 10.0], description="N, N, N, N·m")


class SensorConfig(Strict):
    """Defaults of the paper's sensor class: UWB/USBL position, depth sensor, IMU yaw."""

    position_sigma_m: NonNegFloat = 0.02
    depth_sigma_m: NonNegFloat = 0.01
    yaw_sigma_deg: NonNegFloat = 0.5
    velocity_sigma_mps: NonNegFloat = Field(0.005, description="DVL/IMU ground-velocity noise")
    yaw_rate_sigma_deg_s: NonNegFloat = 0.2


# --------------------------------------------------------------------------- obstacles / safety
class ObstacleConfig(Strict):
    base_centre_m: Vec3
    height_m: PositiveFloat
    radius_m: Annotated[PositiveFloat, Field(le=MAX_OBSTACLE_RADIUS_M)] = Field(
        description="not given by the paper: documented default; at most "
        f"{MAX_OBSTACLE_RADIUS_M:g} m (a wider 'tube' is a wall, not an obstacle eq 10 steers "
        "round)"
    )
    drifting: bool = Field(False, description="moves with the true current (lake, sea)")
    tether_time_s: PositiveFloat | None = Field(
        10.0,
        description="a drifting tube is moored: it moves with the current and relaxes back to its "
        "anchor with this time constant (null = free drift: it leaves the work space in seconds)",
    )


class SafetyConfig(Strict):
    safe_distance_rho_m: PositiveFloat = Field(0.25, description="Table 1: ρ = 0.25 m")
    min_separation_R_m: PositiveFloat = Field(0.2, description="Table 1: R# = 0.2 m")
    sensing_radius_m: PositiveFloat = 1.5


# ---------------------------------------------------------------- topology / comm / energy
class TopologyConfig(Strict):
    cap: int = Field(3, ge=1, description="eq (8) degree cap d (text d < 3, eq d ≤ 3)")
    maximal: bool = Field(True, description="eq (8)'s third constraint")
    mission_bits: PositiveFloat = Field(256.0, description="bits exchanged per link per sync")
    time_limit_s: PositiveFloat = 30.0


class CommConfig(Strict):
    window_T_w_s: PositiveFloat = Field(5.0, description="Table 1: T_w = 5 s")
    sync_s: PositiveFloat = Field(
        1.0, description="first part of T_w with real exchange (not given)"
    )
    message_bits: PositiveFloat = Field(256.0, description="bits of one position message")
    own_position: Literal["measured", "twin"] = Field(
        "twin",
        description="what AUV i uses for its own position outside the sync part: its twin's "
        "(default: eq 9 literally writes p̂_i − p̂_j − γ_ij) or its own measurement",
    )
    own_twin_input: Literal["measured_velocity", "applied_thrust", "twin_policy"] = Field(
        "measured_velocity",
        description="with own_position: twin, what AUV i's on-board copy of its own twin "
        "integrates between syncs: the kinematics of eq (1) with the AUV's measured yaw and body "
        "velocity (default); eq (1) with Ξ^DT, the estimated flow and the thrust the AUV "
        "applied; or nothing of its own: the virtual twin driven by the twins' policy τ̂* (the "
        "paper's twins)",
    )

    @model_validator(mode="after")
    def _sync_in_window(self) -> CommConfig:
        if self.sync_s > self.window_T_w_s:
            raise FieldRuleError(
                "sync_s", f"{self.sync_s} s exceeds window_T_w_s = {self.window_T_w_s} s"
            )
        return self


class EnergyConfig(Strict):
    """E_total(m, l) = 2 m E_elec + m T_b C H exp(P(f̄) l), Table 1 readings (READING-NOTES)."""

    model: Literal["paper", "thorp"] = "paper"
    E_elec_J_per_bit: PositiveFloat = Field(50e-9, description="printed '50^-9 kJ/bit' → 50 nJ/bit")
    bit_rate_bps: PositiveFloat = Field(
        1e3, description="Table 1 printed 'T_b 10^3 bps': the bit rate the bit duration T_b is of"
    )
    T_b_reading: Literal["bit_duration", "factor"] = Field(
        "bit_duration",
        description="T_b in E_total: the bit duration 1/bit_rate_bps (default: the paper calls "
        "T_b the bit duration, 1e-3 s at 10^3 bps) or the printed number used as a factor (1e3)",
    )
    C: PositiveFloat = Field(4.2 * 10 ** (-9.5), description="printed '4.2 * 10^-9.5'")
    H_m: PositiveFloat = Field(0.15, description="Table 1: H = 0.15 m")
    P_f_per_m: PositiveFloat = Field(0.035, description="P(f̄) = 0.035, read per metre")
    f_bar_kHz: PositiveFloat = Field(10.0, description="printed '10Hz'; Thorp variant reads kHz")
    spreading_k: PositiveFloat = Field(1.5, description="Thorp variant: practical spreading")


# --------------------------------------------------------------------------- control / matching
class ControlConfig(Strict):
    """Eq (10)-(17): cost weights (Table 1) and IRL settings."""

    alpha_bar: PositiveFloat = Field(0.5, description="Table 1: ᾱ")
    beta_leader: PositiveFloat = Field(1.0, description="Table 1: β = 1 for the leader")
    k_ij: NonNegFloat = Field(0.4, description="Table 1: inter-AUV barrier weight (formula)")
    k_o: NonNegFloat = Field(0.6, description="Table 1: obstacle barrier weight (formula)")
    input_weight_R: PositiveVec4 = Field(
        [0.5, 0.5, 0.5, 5.0], description="R on the learned input (inertial acceleration)"
    )
    yaw_weight: PositiveFloat = 1.0
    barriers: bool = Field(
        True,
        description="the barrier terms of eq (10) act (on, the paper) or not at all (off: no "
        "inter-AUV and no obstacle term; a test configuration, never a reading of the paper)",
    )
    barrier_form: Literal["eq10", "potential_field"] = Field(
        "eq10",
        description="eq10 (paper): a = −gain·∇b with b = k (1/g − 1/g_on)², the term k/g² of "
        "eq (10) switched off smoothly (C¹) at g_on, gain = T²/(4r) (dtrepro/barriers.py); "
        "potential_field: the earlier reading b = k (1/g² − 1/g_on²) cut hard at g_on, gradient "
        "capped, gain 1e-3 (the barrier_gain / _gradient_cap / _auv_range_m / _obstacle_range_m "
        "keys)",
    )
    barrier_eq10_gain_s2: PositiveFloat = Field(
        0.125,
        description="eq10 form: acceleration per unit of −∇b (s²); the policy improvement step "
        "τ = −½R⁻¹∂V/∂v with V's barrier part over one eq (11) interval T at a frozen gradient "
        "gives T²/(4r): T = 0.5 s (irl_interval_s), r = 0.5 (R on acceleration) → 0.125 s²",
    )
    barrier_eq10_auv_range_m: PositiveFloat = Field(
        0.15,
        description="eq10 form: g_on of the inter-AUV term, g = ‖p_i − p_j‖ − R# (m; not given, "
        "the term of eq 10 never vanishes and would bend the formation)",
    )
    barrier_eq10_obstacle_range_m: PositiveFloat = Field(
        0.5,
        description="eq10 form: g_on of the obstacle term, g = surface distance − ρ (m; not "
        "given); an obstacle also has to be sensed (safety.sensing_radius_m) to be in Θ_i",
    )
    barrier_eq10_floor_m: PositiveFloat = Field(
        0.01,
        description="eq10 form: g is floored here (the term is singular at g = 0 and undefined "
        "past it; the thrust limits bound the realised push) (m)",
    )
    barrier_auv_range_m: PositiveFloat = Field(
        0.15,
        description="potential_field form: inter-AUV barrier active while ‖p_i − p_j‖ − R# < this "
        "(m)",
    )
    barrier_obstacle_range_m: PositiveFloat = Field(
        0.5,
        description="potential_field form: obstacle barrier active while (surface distance − ρ) "
        "< this (m)",
    )
    barrier_gain: PositiveFloat = Field(
        1e-3, description="potential_field form: gain on −∇(barrier cost) (m/s² per unit)"
    )
    barrier_gradient_cap: PositiveFloat = Field(
        5000.0, description="potential_field form: bound on |∇ barrier|"
    )
    barrier_pair_input: Literal["filtered", "measured"] = Field(
        "filtered",
        description="what eq (10)'s pair term reads for ‖p_i − p_j‖: the filtered relative "
        "position of each sensed neighbour (default: a constant-velocity Kalman filter per pair "
        "on the sensed p̃_i − p̃_j, sensors' σ; what a vehicle can know of the paper's p_j) or the "
        "raw sensed positions (measured: the earlier reading, kicked by the sensor noise)",
    )
    barrier_filter_accel_sigma_mps2: PositiveFloat = Field(
        1.0,
        description="filtered pair input: σ of the relative acceleration of two AUVs per control "
        "step in the constant-velocity model (m/s²; not given: a quarter of a BlueROV2 Heavy's "
        "full-thrust acceleration, ~80 N over ~20 kg with added mass, so a track follows a "
        "barrier-driven swerve; 0.1 lags it: lake-crossing came within 0.246 m)",
    )
    barrier_filter_start_speed_sigma_mps: PositiveFloat = Field(
        0.5,
        description="filtered pair input: σ of the relative velocity when a neighbour comes into "
        "sensing range and its track starts at ḋ = 0 (m/s; not given)",
    )
    barrier_tie_break: NonNegFloat = Field(
        0.5,
        description="both forms: tangential share round cylinders, towards the goal's side (not "
        "in eq 10: a vehicle on a cylinder's axis otherwise stalls behind it; 0 = pure gradient)",
    )
    max_error_m: PositiveFloat = Field(
        0.35, description="formation error seen by the policy is saturated to this norm (m)"
    )
    delta_V: PositiveFloat = Field(0.3, description="Table 1: δ_V")
    delta_tau: PositiveFloat = Field(0.4, description="Table 1: δ_τ")
    irl_rel_tol: PositiveFloat = 1e-6
    irl_max_iterations: int = Field(30, ge=1)
    irl_interval_s: PositiveFloat = 0.5
    irl_rollouts: int = Field(6, ge=1)
    irl_rollout_s: PositiveFloat = 20.0
    irl_exploration_mps2: PositiveFloat = 0.02
    policy_input: Literal["thrust", "acceleration"] = Field(
        "thrust",
        description="what the learned policy outputs: the thrust τ_i itself, learned on the "
        "twin's 4-DOF model with a constant hold thrust τ_ff (paper, eq 11/17), or an inertial "
        "acceleration turned into thrust by the twin's inverse dynamics (easier reading)",
    )
    thrust_input_weight_R: PositiveVec4 = Field(
        [1.25e-3, 1.25e-3, 5e-4, 14.0],
        description="R on the learned thrust (1/N², 1/N², 1/N², 1/(N·m)²): the acceleration R "
        "divided by the squared inertia diag(M) of the BlueROV2 Heavy",
    )
    thrust_irl_rollouts: int = Field(30, ge=1, description="twin rollouts per vehicle (thrust)")
    thrust_irl_start_error_m: PositiveFloat = Field(
        0.5, description="rollout starts within this distance of the formation point (m)"
    )
    thrust_irl_exploration_N: PositiveVec4 = Field(
        [3.0, 3.0, 8.0, 0.3], description="RMS of the sinusoid exploration on τ (N, N, N, N·m)"
    )
    thrust_initial_kp: PositiveVec4 = Field(
        [10.0, 10.0, 10.0, 1.0], description="hand PD behaviour/initial policy (N/m, N·m/rad)"
    )
    thrust_initial_kd: PositiveVec4 = Field(
        [20.0, 20.0, 20.0, 0.5], description="hand PD damping (N·s/m, N·m·s/rad)"
    )
    thrust_max_error_m: PositiveFloat = Field(
        0.5, description="body-frame position error in the thrust features saturated to this (m)"
    )
    thrust_initial_policy: Literal["twin_lqr", "hand_pd"] = Field(
        "twin_lqr",
        description="initial admissible policy W_τ⁰ of the thrust policy iteration: twin_lqr = "
        "the LQR gain of the twin's model (Ξ^DT, estimated current) linearised at rest at the "
        "formation point under τ_ff (standard for IRL; reads no plant); hand_pd = the hand PD "
        "thrust_initial_kp/kd (session 6)",
    )
    thrust_irl_retries: int = Field(
        2, ge=0,
        description="a vehicle whose learned thrust policy fails the admissibility test is "
        "learned again from fresh twin data (new exploration and starts) at most this many times "
        "before PolicyNotAdmissibleError (0 = raise at once, session 6)",
    )
    thrust_irl_start_speed_mps: NonNegFloat = Field(
        0.1, description="IRL rollouts start with body velocities within ± this (yaw rate ±2×) "
        "(m/s)",
    )
    irl_check_transit_starts: int = Field(
        8, ge=0,
        description="thrust policy: extra admissibility rollouts per vehicle from transit-like "
        "starts (irl_check_transit_error_m, irl_check_transit_speed_mps); 0 = none (session 6)",
    )
    irl_check_transit_error_m: PositiveFloat = Field(
        1.0, description="transit check starts within this distance of the formation point (m)"
    )
    irl_check_transit_speed_mps: NonNegFloat = Field(
        0.3, description="transit check starts with body velocities within ± this, yaw rate ±2× "
        "(m/s; the transit speed at saturated errors)",
    )
    thrust_drag_feature_speed: Literal["data_range", "unbounded"] = Field(
        "data_range",
        description="the body velocities the learned thrust policy's drag features h'_k, h''_k "
        "are evaluated at: data_range = clipped per DOF to the range of the vehicle's twin IRL "
        "data (the policy is not extrapolated where it was not learned); unbounded = the raw "
        "velocities (session 6)",
    )
    thrust_stop_rule: Literal["table1", "table1_and_relative"] = Field(
        "table1",
        description="when the thrust policy iteration stops: table1 = at the first iteration "
        "meeting Table 1's δ_V, δ_τ (the paper); table1_and_relative = once irl_rel_tol also "
        "holds (session 6; in practice the irl_max_iterations cap)",
    )
    thrust_table1_norm: Literal["function_rms", "weights"] = Field(
        "function_rms",
        description="the norms of Table 1's rule ‖V^n − V^(n−1)‖ ≤ δ_V, ‖τ^n − τ^(n−1)‖ ≤ δ_τ "
        "for the thrust policy: function_rms = of the functions, RMS over the vehicle's twin "
        "data (cost units; N and N·m: the paper writes the norms of V and τ); weights = the "
        "Euclidean norms of the basis weights in SI units (session 6); with thrust_stop_rule "
        "table1 the norm decides where the iteration stops",
    )
    thrust_behaviour_policy: Literal["initial", "hand_pd"] = Field(
        "hand_pd",
        description="the policy the exploration rides on in the IRL rollouts: the initial policy "
        "W_τ⁰ or the hand PD thrust_initial_kp/kd",
    )
    irl_check_starts: int = Field(
        8, ge=1, description="closed-loop twin rollouts per vehicle checking a learned policy"
    )
    irl_check_rollout_s: PositiveFloat = Field(40.0, description="length of a check rollout (s)")
    irl_check_start_error_m: PositiveFloat = Field(
        0.3, description="check rollouts start within ± this of the formation point (m)"
    )

    @model_validator(mode="after")
    def _barrier_floor_inside_ranges(self) -> ControlConfig:
        for name in ("barrier_eq10_auv_range_m", "barrier_eq10_obstacle_range_m"):
            if self.barrier_eq10_floor_m >= getattr(self, name):
                raise FieldRuleError(
                    "barrier_eq10_floor_m",
                    f"{self.barrier_eq10_floor_m} m must be below {name} = {getattr(self, name)} m",
                )
        return self


class MatchingConfig(Strict):
    """Eq (18)-(20)."""

    mu: PositiveFloat = Field(1.0, description="Table 1: μ")
    prior_weight_Q_mass: PositiveFloat = Field(
        1e-5, description="base Q on the change of mass (kg⁻²)"
    )
    prior_weight_Q_drag: PositiveFloat = Field(1e-2, description="base Q on the drag factor change")
    terminal_time_s: NonNegFloat = Field(
        0.0,
        description="extra weight (s) on the interval's end error; 0: V_ei(e(t+T)) is carried "
        "by the recursive information (a terminal weight amplified the last sample's noise)",
    )
    forgetting: Annotated[float, Field(ge=0, le=1)] = Field(
        0.95, description="Q of the next window = forgetting × (Q + this window's information)"
    )
    change_sigma: PositiveFloat = Field(4.0, description="|Δφ| in σ that signals a changed vehicle")
    delta_Ve: PositiveFloat = Field(0.5, description="Table 1: δ_Ve")
    delta_phi: PositiveFloat = Field(0.6, description="Table 1: δ_φ")
    max_iterations: int = Field(20, ge=1)
    twin_sync_gain: Annotated[float, Field(ge=0, le=1)] = 0.3


class ChangeConfig(Strict):
    """The changing-environment experiment (issue: matching)."""

    time_s: PositiveFloat = Field(42.0, description="mid-window, so one sync straddles it")
    auvs: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=1)] = Field(
        [3, 4], description="the changed AUVs, 1-based, each once"
    )
    mass_drop_fraction: Annotated[float, Field(gt=0, le=0.5)] = 0.3
    new_depth_m: Annotated[float, Field(lt=0)] = Field(
        -0.2, description="the changed AUVs' new desired depth (m, below the surface)"
    )

    @field_validator("auvs")
    @classmethod
    def _each_once(cls, v: list[int]) -> list[int]:
        repeated = sorted({a for a in v if v.count(a) > 1})
        if repeated:
            raise ValueError(f"AUV {repeated[0]} is named more than once")
        return v


class SimConfig(Strict):
    dt_s: PositiveFloat = 0.05
    horizon_s: PositiveFloat = 150.0

    @model_validator(mode="after")
    def _one_step(self) -> SimConfig:
        if self.dt_s > self.horizon_s:
            raise FieldRuleError("dt_s", f"{self.dt_s} s exceeds horizon_s = {self.horizon_s} s")
        return self


class Threshold(Strict):
    """One acceptance bar: ``metric op bound``.

    ``expected: fail`` marks a claim that did not reproduce after real attempts: it is still
    judged and shown, apart, but does not gate ``check`` (and passing it is reported as an
    unexpected pass). ``reason`` is then required: one line, with a pointer to the measurement in
    ``docs/benchmarks.md``.
    """

    metric: str
    op: Literal["<=", "<", ">=", ">"]
    bound: FiniteFloat
    paper: str = ""
    expected: Literal["pass", "fail"] = "pass"
    reason: str = ""

    @model_validator(mode="after")
    def _reason_for_expected_fail(self) -> Threshold:
        if self.expected == "fail" and not self.reason.strip():
            raise FieldRuleError(
                "reason", "a threshold marked expected: fail needs a one-line reason"
            )
        return self


class Scenario(Strict):
    name: str = Field(
        description="the results directory OUT/<name>/: letters, digits, '.', '_', '-', starting "
        "with a letter or digit"
    )
    description: str = ""
    seed: int = Field(0, ge=0, description="root seed (numpy SeedSequence: non-negative)")
    flow: FlowConfig
    swarm: SwarmConfig
    vehicle: VehicleConfig = VehicleConfig()
    sensors: SensorConfig = SensorConfig()
    obstacles: list[ObstacleConfig] = []
    safety: SafetyConfig = SafetyConfig()
    topology: TopologyConfig = TopologyConfig()
    comm: CommConfig = CommConfig()
    energy: EnergyConfig = EnergyConfig()
    control: ControlConfig = ControlConfig()
    matching: MatchingConfig = MatchingConfig()
    change: ChangeConfig = ChangeConfig()
    sim: SimConfig = SimConfig()
    thresholds: list[Threshold] = []

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not SAFE_NAME.fullmatch(v):
            raise ValueError(
                f"{v!r} is not a safe directory name (1-100 of letters, digits, '.', '_', '-', "
                "starting with a letter or digit)"
            )
        return v

    @model_validator(mode="after")
    def _cross_section_rules(self) -> Scenario:
        """Rules that join sections: change, obstacles, sampling, eq (8) cap."""
        _check_change(self)
        _check_obstacles_clear(self)
        _check_sampling(self)
        _check_degree_cap(self)
        return self


def _check_change(cfg: Scenario) -> None:
    """The changed AUVs exist (1..N) and the change happens inside the horizon."""
    n = cfg.swarm.n_auv
    for k, a in enumerate(cfg.change.auvs):
        if a > n:
            raise FieldRuleError(f"change.auvs.{k}", f"names AUV {a}, but the swarm has {n}")
    if cfg.change.time_s >= cfg.sim.horizon_s:
        raise FieldRuleError(
            "change.time_s",
            f"{cfg.change.time_s} s is not inside sim.horizon_s = {cfg.sim.horizon_s} s "
            "(the change would never happen)",
        )


def _check_obstacles_clear(cfg: Scenario) -> None:
    """Every start and desired position keeps ρ from every obstacle (cylinder, base + height)."""
    rho = cfg.safety.safe_distance_rho_m
    starts = cfg.swarm.start_positions_m
    points = [(f"swarm.start_positions_m.{i}", p) for i, p in enumerate(starts)]
    desired = cfg.swarm.desired_positions_m()
    points += [(f"the desired position of AUV {i + 1}", p) for i, p in enumerate(desired)]
    for k, obst in enumerate(cfg.obstacles):
        cx, cy, cz = obst.base_centre_m
        for what, p in points:
            in_band = cz - rho <= p[2] <= cz + obst.height_m + rho
            gap = math.hypot(p[0] - cx, p[1] - cy) - obst.radius_m
            if in_band and gap <= rho:
                raise FieldRuleError(
                    f"obstacles.{k}",
                    f"lies within safety.safe_distance_rho_m = {rho} m of {what} "
                    f"({[round(c, 6) for c in p]})",
                )


def _check_sampling(cfg: Scenario) -> None:
    """The survey holds the estimator's M windows and its local-currents segments (5 steps at
    least, as ``estimation.local_currents``; the truth-layout start's and the data start's); an
    IRL rollout holds one interval."""
    steps = cfg.flow.survey.n_steps
    if cfg.flow.estimator.windows_M > steps:
        raise FieldRuleError(
            "flow.estimator.windows_M",
            f"{cfg.flow.estimator.windows_M} windows do not fit the survey's {steps} steps "
            "(flow.survey.duration_s / dt_s): at most one window per step",
        )
    e = cfg.flow.estimator
    segment_steps = int(round(e.init_segment_s / cfg.flow.survey.dt_s))
    if e.start_strategy == "local_currents" and not 5 <= segment_steps <= steps:
        raise FieldRuleError(
            "flow.estimator.init_segment_s",
            f"{e.init_segment_s} s gives {segment_steps} survey steps; the local_currents start "
            f"needs 5..{steps} (flow.survey.duration_s / dt_s)",
        )
    for length in e.family.segment_s if e.family.start == "data" else []:
        family_steps = int(round(length / cfg.flow.survey.dt_s))
        if not 5 <= family_steps <= steps:
            raise FieldRuleError(
                "flow.estimator.family.segment_s",
                f"{length} s gives {family_steps} survey steps; the data start needs "
                f"5..{steps} (flow.survey.duration_s / dt_s)",
            )
    dt = cfg.sim.dt_s
    c = cfg.control
    rollout_steps = int(round(c.irl_rollout_s / dt))
    interval_steps = max(1, int(round(c.irl_interval_s / dt)))
    if rollout_steps < interval_steps:
        raise FieldRuleError(
            "control.irl_rollout_s",
            f"{c.irl_rollout_s} s is shorter than one IRL interval "
            f"(control.irl_interval_s = {c.irl_interval_s} s at sim.dt_s = {dt} s)",
        )


def _check_degree_cap(cfg: Scenario) -> None:
    """Eq (8): a connected graph on N > 2 vehicles needs a degree cap of at least 2."""
    n = cfg.swarm.n_auv
    if n > 2 and cfg.topology.cap < 2:
        raise FieldRuleError(
            "topology.cap",
            f"cap {cfg.topology.cap} admits no connected graph on N = {n} AUVs (eq 8 needs >= 2)",
        )


# --------------------------------------------------------------------------- loading
def _format_error(err: ValidationError) -> str:
    """One line ``dotted.field: message`` for the first error (never ``<root>``)."""
    first = err.errors()[0]
    loc = [str(p) for p in first["loc"]]
    msg = first["msg"]
    rule = first.get("ctx", {}).get("error")
    if isinstance(rule, FieldRuleError):
        loc.append(rule.field)
        msg = rule.message
    elif first["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
    elif first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "missing required key"
    more = len(err.errors()) - 1
    tail = f" (and {more} more)" if more else ""
    return f"{'.'.join(loc) or 'config'}: {msg}{tail}"


class _ScenarioLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """The safe loader (libyaml's parser where PyYAML has it, ~10x faster) reading ``1e-6`` as a
    number (below); duplicate keys are checked on the composed node tree by
    :func:`_refuse_duplicate_keys`."""


def _refuse_duplicate_keys(node: yaml.Node | None, path: str = "") -> None:
    """Raise :class:`ConfigError` naming the dotted key that a mapping gives twice (YAML: an
    error; PyYAML silently keeps the last)."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            key = str(key_node.value)
            dotted = f"{path}.{key}" if path else key
            if key in seen:
                line = key_node.start_mark.line + 1
                raise ConfigError(f"{dotted}: key given twice (line {line})")
            seen.add(key)
            _refuse_duplicate_keys(value_node, dotted)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            _refuse_duplicate_keys(item, f"{path}.{index}" if path else str(index))


_ScenarioLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)
"""YAML 1.2 reads ``1e-6`` as a number (YAML 1.1, PyYAML's default, as the string "1e-6")."""


def _yaml_load(text: str, where: str = "") -> Any:
    """Parse YAML ``text``; a key given twice raises :class:`ConfigError` (dotted under
    ``where``)."""
    loader = _ScenarioLoader(text)
    try:
        node = loader.get_single_node()
        _refuse_duplicate_keys(node, where)
        return None if node is None else loader.construct_document(node)
    finally:
        loader.dispose()


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key.path=value")
    key, raw = item.split("=", 1)
    path = key.strip().split(".")
    if not key.strip() or any(not p for p in path):
        raise ConfigError(f"--set {item!r}: empty key or empty part in {key!r}")
    try:
        value = _yaml_load(raw, key.strip())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{key}: cannot parse value {raw!r} (--set)") from exc
    return path, value


def _schema_type(annotation: Any) -> Any:
    """The type under ``Annotated[...]`` and ``X | None`` (the non-None member)."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(annotation) if a is not type(None)]
            annotation = members[0]
        else:
            return annotation


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _child_type(tp: Any, part: str, dotted: str, where: str) -> Any:
    """The schema type of ``part`` under ``tp`` (a model or a list); one-line error otherwise."""
    if _is_model(tp):
        if part not in tp.model_fields:
            raise ConfigError(f"{dotted}: unknown key ({where})")
        return _schema_type(tp.model_fields[part].annotation)
    if typing.get_origin(tp) is list:
        return _schema_type(typing.get_args(tp)[0])
    parent = dotted.rsplit(".", 1)[0]
    raise ConfigError(f"{dotted}: {parent} is a single value, not a section or list ({where})")


def _list_index(node: list, part: str, dotted: str, where: str) -> int:
    if re.fullmatch(r"-\d+", part):
        raise ConfigError(f"{dotted}: negative index ({where}); indices count from 0")
    if not part.isdigit():
        raise ConfigError(f"{dotted}: a list needs an index 0..{len(node) - 1} ({where})")
    index = int(part)
    if index >= len(node):
        raise ConfigError(
            f"{dotted}: index {index} out of range: the list has {len(node)} entries ({where})"
        )
    return index


def _apply_one(out: dict[str, Any], path: list[str], value: Any, where: str) -> None:
    """Set ``path`` to ``value`` in ``out``, walking the schema alongside the data."""
    node: Any = out
    tp: Any = Scenario
    for depth, part in enumerate(path):
        dotted = ".".join(path[: depth + 1])
        child_tp = _child_type(tp, part, dotted, where)
        last = depth == len(path) - 1
        if isinstance(node, list):
            index = _list_index(node, part, dotted, where)
            if last:
                node[index] = value
                return
            node = node[index]
        elif isinstance(node, dict):
            if last:
                node[part] = value
                return
            if node.get(part) is None and _is_model(child_tp):
                node[part] = {}
            node = node.get(part, [])
        else:
            raise ConfigError(f"{dotted}: {'.'.join(path[:depth])} is not a section ({where})")
        tp = child_tp


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Return a copy of ``data`` with ``key.path=value`` overrides applied (values parsed as YAML).

    List elements are addressed by a non-negative index, e.g. ``swarm.target_m.2=-0.3``. Every
    path is checked against the :class:`Scenario` schema as it is walked: an unknown key, an index
    out of range, a negative index or indexing into a single value raise :class:`ConfigError`
    naming the dotted path.
    """
    out = copy.deepcopy(data)
    for item in overrides:
        path, value = _parse_override(item)
        _apply_one(out, path, value, f"--set {item}")
    return out


def scenario_path(name_or_path: str) -> Path:
    """Resolve ``pool|lake|sea`` (shipped in ``dtrepro/scenarios/``) or a YAML path.

    Unknown names and missing files raise :class:`ConfigError`.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ConfigError(f"scenario file not found: {p}")
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.yaml"
    if SAFE_NAME.fullmatch(name_or_path) and candidate.is_file():
        return candidate
    raise ConfigError(
        f"unknown scenario {name_or_path!r}: "
        f"use one of {', '.join(BUILTIN_SCENARIOS)} or a .yaml path"
    )


def read_scenario_file(path: Path) -> dict[str, Any]:
    """The mapping in a scenario YAML file: UTF-8, valid YAML, no key given twice."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: not UTF-8 (byte 0x{raw[exc.start]:02x} on line {line}); save it as UTF-8"
        ) from None
    try:
        data = _yaml_load(text)
    except ConfigError as exc:
        raise ConfigError(f"{exc} in {path}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__}{at})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data


def load_scenario(
    name_or_path: str, overrides: list[str] | tuple[str, ...] = (), seed: int | None = None
) -> Scenario:
    """Load, override and validate a scenario; :class:`ConfigError` (one line) on failure."""
    data = read_scenario_file(scenario_path(name_or_path))
    data = apply_overrides(data, list(overrides))
    if seed is not None:
        data["seed"] = seed
    return validate_scenario(data)


def validate_scenario(data: dict[str, Any]) -> Scenario:
    """Validate a scenario mapping; :class:`ConfigError` naming the dotted field on failure."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc)) from None


def canonical_json(cfg: Scenario) -> str:
    """Canonical JSON of the resolved config (sorted keys, no whitespace)."""
    return json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def config_hash(cfg: Scenario) -> str:
    """SHA-256 of :func:`canonical_json`."""
    return hashlib.sha256(canonical_json(cfg).encode()).hexdigest()
