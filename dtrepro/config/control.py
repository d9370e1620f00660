"""The ``control`` (eq 10-17) and ``matching`` (eq 18-20) sections.

``control`` keeps Table 1's weights flat (ᾱ, β, k_ij, k_o, δ_V, δ_τ) and holds the knobs of each
alternative in a section of its own, told apart by ``kind`` (see
:func:`dtrepro.config._base.untag_kind`): ``policy`` (what the learned policy outputs: the thrust
τ_i, the paper's eq 11/17, or an acceleration), ``barrier`` (eq 10's form, or none) and, inside a
barrier form, ``pair`` (what the pair term reads). A knob of the other alternative is an unknown
key; a section given without ``kind`` is its default alternative (the first of its union).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from dtrepro.config._base import (
    FieldRuleError,
    NonNegFloat,
    PositiveFloat,
    PositiveVec4,
    Strict,
    kind_union,
)


# --------------------------------------------------------------------------- policy input
class ThrustCheck(Strict):
    """The admissibility check of a learned thrust policy: closed-loop rollouts on the twin."""

    rollouts: int = Field(
        8, ge=1, description="closed-loop twin rollouts per vehicle checking a learned policy"
    )
    rollout_s: PositiveFloat = Field(40.0, description="length of a check rollout (s)")
    start_error_m: PositiveFloat = Field(
        0.3, description="check rollouts start within ± this of the formation point (m)"
    )
    transit_rollouts: int = Field(
        8, ge=0,
        description="extra admissibility rollouts per vehicle from transit-like starts "
        "(transit_error_m, transit_speed_mps); 0 = none",
    )
    transit_error_m: PositiveFloat = Field(
        1.0, description="transit check starts within this distance of the formation point (m)"
    )
    transit_speed_mps: NonNegFloat = Field(
        0.3, description="transit check starts with body velocities within ± this, yaw rate ±2× "
        "(m/s; the transit speed at saturated errors)",
    )


class ThrustPolicyConfig(Strict):
    """``policy.kind: thrust`` (the paper, eq 11/17): the policy outputs the thrust τ_i, learned
    on the twin's 4-DOF model with a constant hold thrust τ_ff."""

    kind: Literal["thrust"] = "thrust"
    input_weight_R: PositiveVec4 = Field(
        [1.25e-3, 1.25e-3, 5e-4, 14.0],
        description="R on the learned thrust (1/N², 1/N², 1/N², 1/(N·m)²): the acceleration R "
        "divided by the squared inertia diag(M) of the BlueROV2 Heavy",
    )
    rollouts: int = Field(30, ge=1, description="twin rollouts per vehicle")
    start_error_m: PositiveFloat = Field(
        0.5, description="rollout starts within this distance of the formation point (m)"
    )
    start_speed_mps: NonNegFloat = Field(
        0.1, description="IRL rollouts start with body velocities within ± this (yaw rate ±2×) "
        "(m/s)",
    )
    exploration_N: PositiveVec4 = Field(
        [3.0, 3.0, 8.0, 0.3], description="RMS of the sinusoid exploration on τ (N, N, N, N·m)"
    )
    initial_kp: PositiveVec4 = Field(
        [10.0, 10.0, 10.0, 1.0],
        description="hand PD gains (N/m, N·m/rad): the behaviour policy the exploration of the "
        "IRL rollouts rides on, and the initial policy under initial_policy: hand_pd",
    )
    initial_kd: PositiveVec4 = Field(
        [20.0, 20.0, 20.0, 0.5], description="hand PD damping (N·s/m, N·m·s/rad)"
    )
    max_error_m: PositiveFloat = Field(
        0.5, description="body-frame position error in the thrust features saturated to this (m)"
    )
    initial_policy: Literal["twin_lqr", "hand_pd"] = Field(
        "twin_lqr",
        description="initial admissible policy W_τ⁰ of the thrust policy iteration: twin_lqr = "
        "the LQR gain of the twin's model (Ξ^DT, estimated current) linearised at rest at the "
        "formation point under τ_ff (standard for IRL; reads no plant); hand_pd = the hand PD "
        "initial_kp/kd",
    )
    retries: int = Field(
        2, ge=0,
        description="a vehicle whose learned thrust policy fails the admissibility test is "
        "learned again from fresh twin data (new exploration and starts) at most this many times "
        "before PolicyNotAdmissibleError (0 = raise at once)",
    )
    drag_feature_speed: Literal["data_range", "unbounded"] = Field(
        "data_range",
        description="the body velocities the learned thrust policy's drag features h'_k, h''_k "
        "are evaluated at: data_range = clipped per DOF to the range of the vehicle's twin IRL "
        "data (the policy is not extrapolated where it was not learned); unbounded = the raw "
        "velocities",
    )
    stop_rule: Literal["table1", "table1_and_relative"] = Field(
        "table1",
        description="when the thrust policy iteration stops: table1 = at the first iteration "
        "meeting Table 1's δ_V, δ_τ (the paper); table1_and_relative = once control.irl.rel_tol "
        "also holds (in practice the control.irl.max_iterations cap)",
    )
    table1_norm: Literal["function_rms", "weights"] = Field(
        "function_rms",
        description="the norms of Table 1's rule ‖V^n − V^(n−1)‖ ≤ δ_V, ‖τ^n − τ^(n−1)‖ ≤ δ_τ: "
        "function_rms = of the functions, RMS over the vehicle's twin data (cost units; N and "
        "N·m: the paper writes the norms of V and τ); weights = the Euclidean norms of the basis "
        "weights in SI units; with stop_rule table1 the norm decides where the iteration stops",
    )
    check: ThrustCheck = Field(default_factory=ThrustCheck)


class AccelerationPolicyConfig(Strict):
    """``policy.kind: acceleration``: the policy outputs an inertial acceleration, turned into
    thrust by the twin's inverse dynamics (an easier reading of eq 11/17)."""

    kind: Literal["acceleration"]
    input_weight_R: PositiveVec4 = Field(
        [0.5, 0.5, 0.5, 5.0], description="R on the learned input (inertial acceleration)"
    )
    rollouts: int = Field(6, ge=1, description="twin rollouts per vehicle")
    exploration_mps2: PositiveFloat = Field(
        0.02, description="RMS of the sinusoid exploration on the acceleration (m/s²)"
    )
    max_error_m: PositiveFloat = Field(
        0.35, description="formation error seen by the policy is saturated to this norm (m)"
    )


PolicyConfig = kind_union(ThrustPolicyConfig, AccelerationPolicyConfig, default="thrust")
"""``control.policy``: the thrust input (default, the paper) or the acceleration input."""


class IrlConfig(Strict):
    """The policy iteration and its data, read by both policy inputs (eq 11-17)."""

    rel_tol: PositiveFloat = Field(1e-6, description="relative change of the weights that stops")
    max_iterations: int = Field(30, ge=1, description="cap on the policy iterations")
    interval_s: PositiveFloat = Field(0.5, description="the eq (11) interval T (s)")
    rollout_s: PositiveFloat = Field(20.0, description="length of one twin rollout (s)")


# --------------------------------------------------------------------------- barriers (eq 10)
class FilteredPairInput(Strict):
    """``pair.kind: filtered`` (default): a constant-velocity Kalman filter per sensed pair on the
    sensed p̃_i − p̃_j with the sensors' σ (what a vehicle can know of the paper's p_j)."""

    kind: Literal["filtered"] = "filtered"
    accel_sigma_mps2: PositiveFloat = Field(
        1.0,
        description="σ of the relative acceleration of two AUVs per control step in the "
        "constant-velocity model (m/s²; not given: a quarter of a BlueROV2 Heavy's full-thrust "
        "acceleration, ~80 N over ~20 kg with added mass, so a track follows a barrier-driven "
        "swerve; 0.1 lags it: lake-crossing came within 0.246 m)",
    )
    start_speed_sigma_mps: PositiveFloat = Field(
        0.5,
        description="σ of the relative velocity when a neighbour comes into sensing range and its "
        "track starts at ḋ = 0 (m/s; not given)",
    )


class MeasuredPairInput(Strict):
    """``pair.kind: measured``: the raw sensed positions (kicked by the sensor noise)."""

    kind: Literal["measured"]


PairInputConfig = kind_union(FilteredPairInput, MeasuredPairInput, default="filtered")
"""What eq (10)'s pair term reads for ‖p_i − p_j‖."""


class _GradientBarrier(Strict):
    """What both barrier forms share: the tie-break round cylinders and the pair term's input."""

    tie_break: NonNegFloat = Field(
        0.5,
        description="tangential share round cylinders, towards the goal's side (not in eq 10: a "
        "vehicle on a cylinder's axis otherwise stalls behind it; 0 = pure gradient)",
    )
    pair: PairInputConfig = Field(default_factory=FilteredPairInput)


class Eq10Barrier(_GradientBarrier):
    """``barrier.kind: eq10`` (the paper): a = −gain·∇b with b = k (1/g − 1/g_on)², the term k/g²
    of eq (10) switched off smoothly (C¹) at g_on, gain = T²/(4r) (dtrepro/barriers.py)."""

    kind: Literal["eq10"] = "eq10"
    gain_s2: PositiveFloat = Field(
        0.125,
        description="acceleration per unit of −∇b (s²); the policy improvement step "
        "τ = −½R⁻¹∂V/∂v with V's barrier part over one eq (11) interval T at a frozen gradient "
        "gives T²/(4r): T = 0.5 s (control.irl.interval_s), r = 0.5 (R on acceleration) → "
        "0.125 s²",
    )
    auv_range_m: PositiveFloat = Field(
        0.15,
        description="g_on of the inter-AUV term, g = ‖p_i − p_j‖ − R# (m; not given, the term of "
        "eq 10 never vanishes and would bend the formation)",
    )
    obstacle_range_m: PositiveFloat = Field(
        0.5,
        description="g_on of the obstacle term, g = surface distance − ρ (m; not given); an "
        "obstacle also has to be sensed (safety.sensing_radius_m) to be in Θ_i",
    )
    floor_m: PositiveFloat = Field(
        0.01,
        description="g is floored here (the term is singular at g = 0 and undefined past it; the "
        "thrust limits bound the realised push) (m)",
    )

    @model_validator(mode="after")
    def _floor_inside_ranges(self) -> Eq10Barrier:
        for name in ("auv_range_m", "obstacle_range_m"):
            if self.floor_m >= getattr(self, name):
                raise FieldRuleError(
                    "floor_m", f"{self.floor_m} m must be below {name} = {getattr(self, name)} m"
                )
        return self


class PotentialFieldBarrier(_GradientBarrier):
    """``barrier.kind: potential_field``: b = k (1/g² − 1/g_on²) cut hard at g_on, gradient
    capped, a fixed gain."""

    kind: Literal["potential_field"]
    auv_range_m: PositiveFloat = Field(
        0.15, description="inter-AUV barrier active while ‖p_i − p_j‖ − R# < this (m)"
    )
    obstacle_range_m: PositiveFloat = Field(
        0.5, description="obstacle barrier active while (surface distance − ρ) < this (m)"
    )
    gain: PositiveFloat = Field(1e-3, description="gain on −∇(barrier cost) (m/s² per unit)")
    gradient_cap: PositiveFloat = Field(5000.0, description="bound on |∇ barrier|")


class NoBarrier(Strict):
    """``barrier.kind: none``: no inter-AUV and no obstacle term (a test of what the barriers
    carry; never a reading of the paper)."""

    kind: Literal["none"]


BarrierConfig = kind_union(Eq10Barrier, PotentialFieldBarrier, NoBarrier, default="eq10")
"""``control.barrier``: eq (10)'s barrier form (default eq10, the paper), the potential field, or
none."""


# --------------------------------------------------------------------------- control / matching
class ObserverRejection(Strict):
    """A disturbance observer on the measured body velocities (:mod:`dtrepro.control.
    rejection`): the force the nominal model does not explain, low-pass filtered, is cancelled."""

    kind: Literal["observer"] = "observer"
    time_constant_s: PositiveFloat = Field(2.0, description="the estimate's low-pass filter (s)")
    limit_N: PositiveFloat = Field(
        60.0, description="the largest estimated force per channel (N; N·m in yaw)"
    )


class IntegralRejection(Strict):
    """Integral action on the measured formation and target error (:mod:`dtrepro.control.
    rejection`)."""

    kind: Literal["integral"]
    gain_N_per_m_s: PositiveFloat = Field(
        5.0, description="k_I of the integral force F_i = k_I ∫ (p_i^ref − p_i) dt"
    )
    limit_N: PositiveFloat = Field(60.0, description="anti-windup: the largest |F_i| (N)")


RejectionConfig = kind_union(ObserverRejection, IntegralRejection, default="observer")
"""``control.rejection``: the no-dt-rejection baseline's disturbance observer or integral action."""


class ControlConfig(Strict):
    """Eq (10)-(17): cost weights (Table 1), the policy input, the IRL and the barriers."""

    alpha_bar: PositiveFloat = Field(0.5, description="Table 1: ᾱ")
    beta_leader: PositiveFloat = Field(1.0, description="Table 1: β = 1 for the leader")
    k_ij: NonNegFloat = Field(0.4, description="Table 1: inter-AUV barrier weight (formula)")
    k_o: NonNegFloat = Field(0.6, description="Table 1: obstacle barrier weight (formula)")
    yaw_weight: PositiveFloat = 1.0
    delta_V: PositiveFloat = Field(0.3, description="Table 1: δ_V")
    delta_tau: PositiveFloat = Field(0.4, description="Table 1: δ_τ")
    policy: PolicyConfig = Field(default_factory=ThrustPolicyConfig)
    irl: IrlConfig = Field(default_factory=IrlConfig)
    barrier: BarrierConfig = Field(default_factory=Eq10Barrier)
    rejection: RejectionConfig = Field(
        default_factory=ObserverRejection,
        description="the no-dt-rejection baseline's disturbance rejection (the paper's no-dt has "
        "none and is kept as it is)",
    )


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


