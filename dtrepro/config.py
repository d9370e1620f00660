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
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "configs"
BUILTIN_SCENARIOS = ("pool", "lake", "sea")


class ConfigError(ValueError):
    """A scenario file or override that cannot be used; the message names the field."""


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]
PositiveVec4 = Annotated[list[PositiveFloat], Field(min_length=4, max_length=4)]
NonNegVec4 = Annotated[list[NonNegFloat], Field(min_length=4, max_length=4)]


class Strict(BaseModel):
    """Base model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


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
            raise ValueError("axial_lengths_m must have one entry per vortex")
        if not (
            len(self.axes_directions) == len(self.core_radii_m) == len(self.circulations_m2_s) == n
        ):
            raise ValueError("vortex lists must all have the same length")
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
        description="'direct': LM on all 5P parameters from α^(0); 'weights_first': a few "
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
    backtrack_damping_factor: float = Field(
        4.0, ge=1.0,
        description="LM safeguard: a step accepted after k halvings multiplies the damping by "
        "factor^k (from >= 1e-6); 1 = off",
    )
    start_weight_prior_m3ps: NonNegFloat = Field(
        0.0,
        description="local_currents start only: zero-mean prior scale on the weights omega "
        "(m^3/s) in the static RBF fit (0: none); eq (7) itself is not regularised",
    )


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


class FlowConfig(Strict):
    truth: Literal["rbf", "vortex"] = "rbf"
    adcp_position_m: Vec3 = Field(description="p_c, the paper's ADCP reading position")
    adcp_velocity_mps: Vec3 = Field(description="v^c at p_c (m/s)")
    neuron_centres_m: list[Vec3] = Field(min_length=1, description="RBF centres c_p of the truth")
    neuron_widths_m: list[PositiveFloat] = Field(min_length=1, description="RBF widths σ_p (m)")
    vortex: VortexTruth | None = None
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
            raise ValueError("neuron_centres_m and neuron_widths_m must have the same length")
        if self.truth == "vortex" and self.vortex is None:
            raise ValueError("truth 'vortex' needs a 'vortex' section")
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
    def _sizes(self) -> SwarmConfig:
        if len(self.start_positions_m) != len(self.ring_offsets_m):
            raise ValueError(
                f"{len(self.start_positions_m)} start positions for "
                f"{len(self.ring_offsets_m)} AUVs (one ring offset per AUV)"
            )
        return self

    @property
    def n_auv(self) -> int:
        return len(self.ring_offsets_m)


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
    radius_m: PositiveFloat = Field(description="not given by the paper: documented default")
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
        "measured",
        description="what AUV i uses for its own position outside the sync part: its own "
        "measurement (default) or its twin's (eq 9 literally writes p̂_i − p̂_j)",
    )

    @model_validator(mode="after")
    def _sync_in_window(self) -> CommConfig:
        if self.sync_s > self.window_T_w_s:
            raise ValueError("sync_s must not exceed window_T_w_s")
        return self


class EnergyConfig(Strict):
    """E_total(m, l) = 2 m E_elec + m T_b C H exp(P(f̄) l), Table 1 readings (READING-NOTES)."""

    model: Literal["paper", "thorp"] = "paper"
    E_elec_J_per_bit: PositiveFloat = Field(50e-9, description="printed '50^-9 kJ/bit' → 50 nJ/bit")
    T_b: PositiveFloat = Field(1e3, description="printed '10^3 bps', used as a factor")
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
    barrier_auv_range_m: PositiveFloat = Field(
        0.15, description="inter-AUV barrier active while ‖p_i − p_j‖ − R# < this (m)"
    )
    barrier_obstacle_range_m: PositiveFloat = Field(
        0.5, description="obstacle barrier active while (surface distance − ρ) < this (m)"
    )
    barrier_gain: PositiveFloat = Field(
        1e-3, description="gain on −∇(barrier cost) (m/s² per unit)"
    )
    barrier_gradient_cap: PositiveFloat = Field(5000.0, description="bound on |∇ barrier|")
    barrier_tie_break: NonNegFloat = Field(0.5, description="tangential share round cylinders")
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
    auvs: list[Annotated[int, Field(ge=1)]] = [3, 4]
    mass_drop_fraction: Annotated[float, Field(gt=0, le=0.5)] = 0.3
    new_depth_m: FiniteFloat = -0.2


class SimConfig(Strict):
    dt_s: PositiveFloat = 0.05
    horizon_s: PositiveFloat = 150.0


class Threshold(Strict):
    metric: str
    op: Literal["<=", "<", ">=", ">"]
    bound: FiniteFloat
    paper: str = ""


class Scenario(Strict):
    name: str
    description: str = ""
    seed: int = 0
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

    @model_validator(mode="after")
    def _geometry(self) -> Scenario:
        n = self.swarm.n_auv
        for a in self.change.auvs:
            if a > n:
                raise ValueError(f"change.auvs names AUV {a}, but the swarm has {n}")
        for k, obst in enumerate(self.obstacles):
            cx, cy, cz = obst.base_centre_m
            for i, p in enumerate(self.swarm.start_positions_m):
                inside_h = cz <= p[2] <= cz + obst.height_m
                if inside_h and math.hypot(p[0] - cx, p[1] - cy) <= obst.radius_m:
                    raise ValueError(f"obstacles[{k}] encloses swarm.start_positions_m[{i}] = {p}")
        return self


# --------------------------------------------------------------------------- loading
def _format_error(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "missing required key"
    more = len(err.errors()) - 1
    tail = f" (and {more} more)" if more else ""
    return f"{loc}: {msg}{tail}"


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key.path=value")
    key, raw = item.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"--set {item!r}: empty key")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {key}: cannot parse value {raw!r}") from exc
    return path, value


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Return a copy of ``data`` with ``key.path=value`` overrides applied (values parsed as YAML).

    List elements are addressed by index, e.g. ``swarm.target_m.2=-0.3``.
    """
    out = copy.deepcopy(data)
    for item in overrides:
        path, value = _parse_override(item)
        node: Any = out
        for depth, part in enumerate(path[:-1]):
            if isinstance(node, list):
                node = node[_index(part, path, depth)]
            else:
                node = node.setdefault(part, {})
        last = path[-1]
        if isinstance(node, list):
            node[_index(last, path, len(path) - 1)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ConfigError(f"--set {'.'.join(path)}: {'.'.join(path[:-1])} is not a section")
    return out


def _index(part: str, path: list[str], depth: int) -> int:
    try:
        return int(part)
    except ValueError as exc:
        raise ConfigError(
            f"--set {'.'.join(path)}: {'.'.join(path[: depth + 1])} needs an index"
        ) from exc


def scenario_path(name_or_path: str) -> Path:
    """Resolve ``pool|lake|sea`` or a YAML path; unknown names raise :class:`ConfigError`."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ConfigError(f"scenario file not found: {p}")
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    raise ConfigError(
        f"unknown scenario {name_or_path!r}: "
        f"use one of {', '.join(BUILTIN_SCENARIOS)} or a .yaml path"
    )


def load_scenario(
    name_or_path: str, overrides: list[str] | tuple[str, ...] = (), seed: int | None = None
) -> Scenario:
    """Load, override and validate a scenario; :class:`ConfigError` (one line) on failure."""
    path = scenario_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    data = apply_overrides(data, list(overrides))
    if seed is not None:
        data["seed"] = seed
    return validate_scenario(data)


def validate_scenario(data: dict[str, Any]) -> Scenario:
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
