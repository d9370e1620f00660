"""The swarm, vehicle, sensor, obstacle, safety, topology, comm and energy sections."""

from __future__ import annotations

import math
import sys
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from dtrepro.config._base import (
    MAX_OBSTACLE_RADIUS_M,
    SAME_POINT_M,
    FieldRuleError,
    FiniteFloat,
    NonNegFloat,
    NonNegVec4,
    PositiveFloat,
    PositiveVec4,
    Strict,
    Vec3,
    _distinct_points,
    kind_union,
)
from dtrepro.config.channel import ChannelConfig, IdealChannel, PeriodicSync, SyncConfig
from dtrepro.config.formation import FormationConfig, generate


# --------------------------------------------------------------------------- swarm
class SwarmConfig(Strict):
    """The swarm: the leader's target, the formation (ring offsets) and the start positions.

    Write ``ring_offsets_m`` and ``start_positions_m`` by hand (the paper's four AUVs), or give a
    generated ``formation`` (:mod:`dtrepro.config.formation`) and leave them out (or null): the
    schema fills them in, so every stage reads the same two lists either way. Given beside a
    formation, they must be the ones it generates (a resolved config re-validates).
    """

    target_m: Vec3 = Field(description="p_t, the leader's destination")
    formation: FormationConfig | None = Field(
        None, description="a generated formation and start (ring | lattice | wedge | ellipse)"
    )
    ring_offsets_m: Annotated[list[Vec3], Field(min_length=2)] | None = Field(
        None,
        description="γ_12, γ_23, …, γ_N1 with γ_ij = p_j − p_i (READING-NOTES); they must close",
    )
    start_positions_m: Annotated[list[Vec3], Field(min_length=2)] | None = None
    start_yaw_rad: FiniteFloat = 0.0

    @field_validator("ring_offsets_m")
    @classmethod
    def _closes(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is None:
            return v
        s = [sum(g[k] for g in v) for k in range(3)]
        if max(abs(c) for c in s) > 1e-9:
            raise ValueError(f"formation offsets do not close: their sum is {s}, must be 0")
        return v

    @model_validator(mode="after")
    def _geometry(self) -> SwarmConfig:
        """Sizes agree, starts distinct, formation non-degenerate and below the surface (z < 0)."""
        self._fill_from_formation()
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

    def _fill_from_formation(self) -> None:
        """Generate the two lists from ``formation``; without one, both must be given."""
        if self.formation is None:
            for name in ("ring_offsets_m", "start_positions_m"):
                if getattr(self, name) is None:
                    raise FieldRuleError(name, "is required unless swarm.formation generates it")
            return
        offsets, starts = generate(self.formation, self.target_m)
        generated = {"ring_offsets_m": offsets, "start_positions_m": starts}
        for name, value in generated.items():
            given = getattr(self, name)
            if given is None:
                object.__setattr__(self, name, value)  # frozen: filled once, while validating
            elif given != value:
                raise FieldRuleError(
                    name,
                    f"is given beside swarm.formation and differs from what it generates: "
                    f"give one or the other (--set swarm.{name}=null)",
                )
        if max(p[2] for p in self.start_positions_m) >= 0:
            raise FieldRuleError(
                "formation.start.centre_offset_m",
                "puts a start position at or above the surface (z >= 0)",
            )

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

    def net_heave_force_n(self) -> float:
        """W − B of eq (1)'s restoring term g(z) when submerged (N, positive: the vehicle sinks):
        W = m g, B = ρ g ∇; 0 for ``volume_m3: null`` (trimmed neutral)."""
        if self.volume_m3 is None:
            return 0.0
        return self.gravity_m_s2 * (self.mass_kg - self.water_density_kg_m3 * self.volume_m3)


class TwinErrorConfig(Strict):
    """How the twin's prior parameter set Ξ^DT differs from the plant's Ξ (relative factors).

    ``mass_factor`` is an error of the twin's inertia: mass and displaced volume move together,
    so the twin's trim W − B is the plant's scaled by the same factor (a ballasted vehicle's
    trim is measured: the heave thrust that holds it in still water). ``weight_factor`` is an
    error of the trim itself: the mass alone, the volume kept, so W − B moves by (f − 1) W
    (5 % of the BlueROV2's weight is 6.6 N), which a survey cannot tell from a uniform vertical
    current (docs/benchmarks.md, "The twin's parameters estimated with the flow").
    """

    mass_factor: PositiveFloat = Field(
        1.0, description="the twin's mass and displaced volume together (its inertia; the trim "
        "W - B scales with them)")
    weight_factor: PositiveFloat = Field(
        1.0, description="the twin's mass alone, its volume kept (a trim error: W - B moves by "
        "(factor - 1) W)")
    added_mass_factor: PositiveFloat = 1.02
    linear_damping_factor: PositiveFloat = 0.98
    quadratic_damping_factor: PositiveFloat = 1.02


class VehicleConfig(Strict):
    plant: VehicleParamsConfig = VehicleParamsConfig()
    twin: TwinErrorConfig = TwinErrorConfig()
    thrust_limits: PositiveVec4 = Field([80.0, 80.0, 80.0, 10.0], description="N, N, N, N·m")

    @model_validator(mode="after")
    def _holds_its_depth(self) -> VehicleConfig:
        """The heave thrusters can balance W − B (eq 1): a submerged vehicle whose weight and
        buoyancy differ by more than the heave thrust limit cannot hold any depth, whatever its
        controller does."""
        net = self.plant.net_heave_force_n()
        heave = self.thrust_limits[2]
        if abs(net) > heave:
            p = self.plant
            buoyancy = p.water_density_kg_m3 * p.gravity_m_s2 * p.volume_m3
            raise FieldRuleError(
                "plant.volume_m3",
                f"{p.volume_m3:g} m³ gives buoyancy B = {buoyancy:.4g} N against weight W = "
                f"{p.mass_kg * p.gravity_m_s2:.4g} N; |W − B| = {abs(net):.4g} N exceeds the heave "
                f"thrust limit vehicle.thrust_limits.2 = {heave:g} N, so no thrust holds a depth "
                "(eq 1)",
            )
        return self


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


class TwinOwnPosition(Strict):
    """``own_position.kind: twin``: AUV i's own p̂_i of eq (9) outside the sync part is its
    on-board copy of its own twin (:class:`dtrepro.twin.OwnPosition`)."""

    kind: Literal["twin"] = "twin"
    twin_input: Literal["measured_velocity", "applied_thrust", "twin_policy"] = Field(
        "measured_velocity",
        description="what AUV i's on-board copy of its own twin integrates between syncs: the "
        "kinematics of eq (1) with the AUV's measured yaw and body velocity (default); eq (1) "
        "with Ξ^DT, the estimated flow and the thrust the AUV applied; or nothing of its own: "
        "the virtual twin driven by the twins' policy τ̂* (the paper's twins)",
    )


class MeasuredOwnPosition(Strict):
    """``own_position.kind: measured``: AUV i uses its own measured position."""

    kind: Literal["measured"]


OwnPositionConfig = kind_union(TwinOwnPosition, MeasuredOwnPosition, default="twin")
"""``comm.own_position``: the twin's (default, eq 9 literally) or the AUV's measured position."""


class CommConfig(Strict):
    window_T_w_s: PositiveFloat = Field(5.0, description="Table 1: T_w = 5 s")
    sync_s: PositiveFloat = Field(
        1.0, description="first part of T_w with real exchange (not given)"
    )
    message_bits: PositiveFloat = Field(256.0, description="bits of one position message")
    own_position: OwnPositionConfig = Field(
        default_factory=TwinOwnPosition,
        description="what AUV i uses for its own position outside the sync part: its twin's "
        "(kind: twin, default: eq 9 literally writes p̂_i − p̂_j − γ_ij) or its own measurement "
        "(kind: measured)",
    )
    channel: ChannelConfig = Field(
        default_factory=IdealChannel,
        description="the medium eq (9)'s messages cross: ideal (the paper: every message at once, "
        "none lost) or one shared acoustic medium with TDMA, delay, loss and outages",
    )
    sync: SyncConfig = Field(
        default_factory=PeriodicSync,
        description="when the twins' AUVs transmit: periodic (the paper: the first sync_s of "
        "every window T_w) or event-triggered (sender-side prediction error, heartbeat)",
    )

    @model_validator(mode="after")
    def _sync_in_window(self) -> CommConfig:
        if self.sync_s > self.window_T_w_s:
            raise FieldRuleError(
                "sync_s", f"{self.sync_s} s exceeds window_T_w_s = {self.window_T_w_s} s"
            )
        return self


MAX_EXPONENT = math.log(sys.float_info.max)
"""ln of the largest float64 (≈ 709.78): exp of anything larger is inf."""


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

    def check_path_exponent(self, largest_distance_m: float) -> None:
        """Refuse a P(f̄) whose path term exp(P(f̄) l) of E_total overflows float64 over the
        largest distance ``largest_distance_m`` (m) a message can travel in the workspace
        (``model: paper`` only; the Thorp variant does not read P(f̄)).

        Raises
        ------
        FieldRuleError
            On ``energy.P_f_per_m`` when P(f̄) · l > ln(float64 max) ≈ 709.8.
        """
        exponent = self.P_f_per_m * largest_distance_m
        if self.model == "paper" and exponent > MAX_EXPONENT:
            raise FieldRuleError(
                "energy.P_f_per_m",
                f"{self.P_f_per_m:g} 1/m over the workspace's largest distance "
                f"{largest_distance_m:.4g} m puts exp({exponent:.4g}) in E_total, beyond float64 "
                f"(exp overflows above {MAX_EXPONENT:.1f}): at most "
                f"{MAX_EXPONENT / largest_distance_m:.4g} 1/m here",
            )


