"""The ``control`` (eq 10-17) and ``matching`` (eq 18-20) sections."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from dtrepro.config._base import (
    FieldRuleError,
    NonNegFloat,
    PositiveFloat,
    PositiveVec4,
    Strict,
)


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
        "thrust_initial_kp/kd",
    )
    thrust_irl_retries: int = Field(
        2, ge=0,
        description="a vehicle whose learned thrust policy fails the admissibility test is "
        "learned again from fresh twin data (new exploration and starts) at most this many times "
        "before PolicyNotAdmissibleError (0 = raise at once)",
    )
    thrust_irl_start_speed_mps: NonNegFloat = Field(
        0.1, description="IRL rollouts start with body velocities within ± this (yaw rate ±2×) "
        "(m/s)",
    )
    irl_check_transit_starts: int = Field(
        8, ge=0,
        description="thrust policy: extra admissibility rollouts per vehicle from transit-like "
        "starts (irl_check_transit_error_m, irl_check_transit_speed_mps); 0 = none",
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
        "velocities",
    )
    thrust_stop_rule: Literal["table1", "table1_and_relative"] = Field(
        "table1",
        description="when the thrust policy iteration stops: table1 = at the first iteration "
        "meeting Table 1's δ_V, δ_τ (the paper); table1_and_relative = once irl_rel_tol also "
        "holds (in practice the irl_max_iterations cap)",
    )
    thrust_table1_norm: Literal["function_rms", "weights"] = Field(
        "function_rms",
        description="the norms of Table 1's rule ‖V^n − V^(n−1)‖ ≤ δ_V, ‖τ^n − τ^(n−1)‖ ≤ δ_τ "
        "for the thrust policy: function_rms = of the functions, RMS over the vehicle's twin "
        "data (cost units; N and N·m: the paper writes the norms of V and τ); weights = the "
        "Euclidean norms of the basis weights in SI units; with thrust_stop_rule "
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


