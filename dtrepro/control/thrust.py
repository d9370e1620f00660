"""The thrust policy input (``control.policy.kind: thrust``, the paper's eq 11 / eq 17): the
learned policy outputs τ_i itself.

Design (docs/paper-mapping.md, "Controller", and PITFALLS "Thrust-level IRL"):

* X = [R_z(ψ)ᵀ(p − p_ref) (saturated), wrap(ψ − ψ_des), u, v, w, r] (8, body frame);
* τ = τ_ff + W_τ ϖ_τ(X), ϖ_τ = [X, h'_k, e_k h''_k] (16 features);
* V = W_v ϖ_v(X), ϖ_v = [X_i X_j (i ≤ j), h_k, e_k h'_k] (44 features),

with h_k(ν_k) the part of |ν_k − c_k|³ beyond second order about the equilibrium (ν = 0, relative
velocity −c_k), c = R_z(ψ_des)ᵀ v̂^c(anchor) the body-frame *estimated* current at the formation
point (c_r = 0). The only model-based term is the constant hold thrust τ_ff: the thrust that keeps
the twin (Ξ^DT, estimated current) at rest at its formation point (inverse dynamics at that one
state with zero acceleration); the state-dependent inversion is not in this path. The barrier
accelerations of eq (10) become thrust with the twin's inertia (:func:`barrier_thrust`).

The IRL rollouts run the twin's full 4-DOF model under saturated thrust; every learned policy is
checked on the twin (admissibility, V(X₀) against the closed-loop cost) and learned again from
fresh data when it fails (:class:`ThrustInput`, the :class:`~dtrepro.control.base.PolicyInput`
of this reading).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, ClassVar

import casadi as ca
import numpy as np

from dtrepro import irl
from dtrepro.backend import CASADI, NUMPY
from dtrepro.compiled import BufferedFunction, compiled_build
from dtrepro.control.acceleration import casadi_vehicle_accel
from dtrepro.control.base import (
    Policy,
    PolicyNotAdmissibleError,
    closed_loop_step,
    flow_alpha_or_still,
    mapped_step,
)
from dtrepro.control.geometry import (
    inertia_columns,
    inertia_diagonal,
    inverse_dynamics,
    saturated_error,
    wrap_angle,
)
from dtrepro.dynamics import N_THETA, casadi_rk4_step, rhs
from dtrepro.flow import RBFField, rbf_velocity_casadi

if TYPE_CHECKING:
    from dtrepro.config import ControlConfig
    from dtrepro.control.geometry import SwarmGeometry
    from dtrepro.flow import FlowField


THRUST_VALUE_SIZE = 44
#: the speed bound of a DOF whose drag features are not clipped (m/s, rad/s)
UNBOUNDED_SPEED = 1e6
THRUST_POLICY_SIZE = 16


def _body_current(ops, yaw_error, desired_yaw, current: list) -> list:
    """c(ψ) = [R_z(ψ)ᵀ v̂^c; 0] at ψ = ψ_des + e_ψ for the inertial current ``current`` (3)."""
    cs, sn = ops.cos(desired_yaw + yaw_error), ops.sin(desired_yaw + yaw_error)
    return [cs * current[0] + sn * current[1], -sn * current[0] + cs * current[1], current[2],
            0.0 * yaw_error]


def _drag_terms(ops, nu, c_now, c_rest):
    """h, h' = ∂h/∂ν, h'' = ∂²h/∂ν² of one DOF (elementwise; numpy or CasADi).

    With the relative velocity ν_r = ν − c(ψ) and its equilibrium value ν_r0 = −c(ψ_des) (at rest
    in the estimated current), δ = ν_r − ν_r0 and h = |ν_r|³ − |ν_r0|³ − 3|ν_r0|ν_r0 δ − 3|ν_r0|δ²:
    |ν_r|³ beyond its second-order Taylor polynomial about the equilibrium, the nonlinear part of
    the quadratic drag's work (m³/s³; h' m²/s², h'' m/s)."""
    rel = nu - c_now
    r0 = -c_rest
    delta = rel - r0
    a0 = ops.fabs(r0)
    value = ops.fabs(rel) ** 3 - a0**3 - 3.0 * a0 * r0 * delta - 3.0 * a0 * delta**2
    grad = 3.0 * ops.fabs(rel) * rel - 3.0 * a0 * r0 - 6.0 * a0 * delta
    curvature = 6.0 * ops.fabs(rel) - 6.0 * a0
    return value, grad, curvature


def _drag_excess(x: np.ndarray, current: np.ndarray, desired_yaw: float):
    """h, h', h'' (K, 4) of :func:`_drag_terms` for learned states X (K, 8), the estimated
    inertial current at the formation point ``current`` (K or 1, 3) and ψ_des."""
    cur = np.broadcast_to(current, (x.shape[0], 3))
    c_now = np.stack(_body_current(NUMPY, x[:, 3], desired_yaw, list(cur.T)), axis=1)
    c_rest = np.stack(_body_current(NUMPY, 0.0 * x[:, 3], desired_yaw, list(cur.T)), axis=1)
    return _drag_terms(NUMPY, x[:, 4:8], c_now, c_rest)


def _thrust_value_features(x: np.ndarray, current: np.ndarray, desired_yaw: float) -> np.ndarray:
    """ϖ_v(X) (K, 44): X_i X_j (i ≤ j), h_k, e_k h'_k (e = [e_b, e_ψ], ν = [u, v, w, r])."""
    h, g, _ = _drag_excess(x, current, desired_yaw)
    return np.concatenate([irl.quadratic_basis(8)(x), h, x[:, 0:4] * g], axis=1)


def _thrust_policy_features(
    x: np.ndarray, current: np.ndarray, desired_yaw: float, speed_bounds: np.ndarray | None = None
) -> np.ndarray:
    """ϖ_τ(X) (K, 16) = X, h'_k, e_k h''_k: the ν-gradients of the value features (the policy
    of eq 14 is −½R⁻¹gᵀ∇V with g = M⁻¹ acting on ν only). With ``speed_bounds`` ((K or 1, 2, 4):
    per DOF the lowest and highest ν of the twin data) the drag terms h'_k, h''_k are evaluated
    at ν clipped to that range (the learned policy is not extrapolated beyond its data; X keeps
    the raw ν)."""
    nu_x = x
    if speed_bounds is not None:
        nu_x = x.copy()
        nu_x[:, 4:8] = np.clip(x[:, 4:8], speed_bounds[:, 0], speed_bounds[:, 1])
    _, g, g2 = _drag_excess(nu_x, current, desired_yaw)
    return np.concatenate([x, g, x[:, 0:4] * g2], axis=1)


@dataclass(frozen=True)
class ThrustBases:
    """Value and policy bases of the thrust-level IRL for one vehicle (see the section comment).

    current_mps : (3,) the estimated inertial current v̂^c at the formation point (m/s);
    desired_yaw_rad : ψ_des (the body-frame current c(ψ) follows the heading).
    """

    current_mps: np.ndarray
    desired_yaw_rad: float

    def value(self, x: np.ndarray) -> np.ndarray:
        """ϖ_v(X) (K, 44), :func:`_thrust_value_features`."""
        return _thrust_value_features(x, self.current_mps, self.desired_yaw_rad)

    def policy(self, x: np.ndarray) -> np.ndarray:
        """ϖ_τ(X) (K, 16), :func:`_thrust_policy_features`."""
        return _thrust_policy_features(x, self.current_mps, self.desired_yaw_rad)


def body_error_state(
    x: np.ndarray, reference_m: np.ndarray, desired_yaw_rad: float, max_error_m: float
) -> np.ndarray:
    """X = [R_z(ψ)ᵀ(p − p_ref) (norm saturated to ``max_error_m``), wrap(ψ − ψ_des), ν] (N, 8)."""
    c, s = np.cos(x[:, 3]), np.sin(x[:, 3])
    d = x[:, :3] - reference_m
    body = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    err = saturated_error(NUMPY, *body.T, max_error_m)
    dpsi = wrap_angle(NUMPY, x[:, 3] - desired_yaw_rad)
    return np.concatenate([np.stack(err, axis=1), dpsi[:, None], x[:, 4:8]], axis=1)


def _rest_states(anchor_m: np.ndarray, desired_yaw_rad: float) -> np.ndarray:
    n = anchor_m.shape[0]
    return np.concatenate([anchor_m, np.full((n, 1), desired_yaw_rad), np.zeros((n, 4))], axis=1)


def hold_thrust(
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
    theta: np.ndarray,
    current_mps: np.ndarray | None,
    current_jacobian: np.ndarray | None,
) -> np.ndarray:
    """τ_ff (N, 4): the constant thrust that holds the twin (θ = Ξ^DT, the estimated current at
    the formation point) at rest at ``anchor_m`` with yaw ψ_des — eq (1) with ν = 0, ν̇ = 0 (the
    one model-based term of the thrust policy; it balances the current's drag and W − B)."""
    rest = _rest_states(anchor_m, desired_yaw_rad)
    return inverse_dynamics(rest, np.zeros((rest.shape[0], 4)), theta, current_mps,
                            current_jacobian)


@dataclass(frozen=True)
class ThrustPolicy:
    """Learned thrust policies of a group: τ_i = τ_ff,i(Ξ^DT) + Ŵ_τ,i ϖ_τ(X_i) (eq 14, 17).

    policy_weights : (N, 4, 16) Ŵ_τ (N, N·m per feature unit); value_weights : (N, 44) Ŵ_v;
    body_current_mps : (N, 4) c(ψ_des), the body-frame estimated current at rest (reported);
    hold_current_mps, hold_current_jacobian : (N, 3), (N, 3, 3) the estimated current (and its
    Jacobian) at the anchors, from which τ_ff is recomputed with the controller's current Ξ^DT
    (so a matched mass changes the hold thrust); max_error_m : feature saturation;
    speed_bounds_mps : (N, 2, 4) lowest / highest body velocity of each DOF in the vehicle's twin
    data, the range the drag features are evaluated in (±1e6 when unbounded);
    diagnostics : the learning checks (:func:`ThrustInput.learn`).
    """

    policy_weights: np.ndarray
    value_weights: np.ndarray
    body_current_mps: np.ndarray
    anchor_m: np.ndarray
    desired_yaw_rad: float
    hold_current_mps: np.ndarray
    hold_current_jacobian: np.ndarray
    max_error_m: float
    speed_bounds_mps: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    table1_iteration: np.ndarray
    history: tuple
    diagnostics: dict

    def features(self, learned_x: np.ndarray) -> np.ndarray:
        """ϖ_τ (N, 16) for X (N, 8), row i with vehicle i's current c_i and speed bounds."""
        return _thrust_policy_features(learned_x, self.hold_current_mps, self.desired_yaw_rad,
                                       self.speed_bounds_mps)

    def hold(
        self,
        theta: np.ndarray,
        anchor_m: np.ndarray | None = None,
        current: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """τ_ff (N, 4) for the controllers' parameters ``theta`` (N, nθ), at the learning's
        formation points or at ``anchor_m`` (N, 3) with the estimated ``current`` there
        ((N, 3) m/s, (N, 3, 3) 1/s) — the formation points move when the mission's offsets do."""
        if anchor_m is None:
            anchor_m, current = self.anchor_m, (self.hold_current_mps, self.hold_current_jacobian)
        return hold_thrust(anchor_m, self.desired_yaw_rad, theta, *current)

    def thrust(
        self, own_x: np.ndarray, reference_m: np.ndarray, hold: np.ndarray
    ) -> np.ndarray:
        """τ (N, 4) = τ_ff + Ŵ_τ ϖ_τ(X) before barriers and saturation (``hold`` = τ_ff)."""
        xl = body_error_state(own_x, reference_m, self.desired_yaw_rad, self.max_error_m)
        return hold + np.einsum("nij,nj->ni", self.policy_weights, self.features(xl))




def barrier_thrust(own_x: np.ndarray, barrier_accel: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The barrier command (inertial acceleration, m/s², (N, 3)) as thrust (N, 4): rotated into
    the body frame and scaled by the twin's inertia diag(M) (``inertia_diagonal``); no yaw part."""
    c, s = np.cos(own_x[:, 3]), np.sin(own_x[:, 3])
    a = barrier_accel
    body = np.stack([c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1], a[:, 2],
                     np.zeros(a.shape[0])], axis=1)
    return inertia_diagonal(theta) * body


def learn_thrust_policies(
    settings: ThrustInput,
    q: np.ndarray,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray | None,
    rng: np.random.Generator,
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
) -> ThrustPolicy:
    """Learn τ_i by off-policy IRL (eq 11-17) on the twins' full 4-DOF model, then check it.

    Data: ``settings.rollouts`` twin rollouts per vehicle (θ̂ = ``twin_theta``, the estimated RBF
    flow ``flow_alpha`` (P, 5) or no current when None/empty — the no-twin baseline passes its
    nominal parameters and no estimate), starting within ±``start_error_m`` of the vehicle's
    formation point, under the behaviour policy (the hand PD ``initial_kp``, ``initial_kd``)
    plus sum-of-sinusoids exploration; thrust saturates as on the plant; the model is never
    inverted along a rollout.
    The learner sees (X, u = τ − τ_ff) samples and the cost Q(X) = q_i‖e_b‖² + q_ψ e_ψ², R
    (:func:`dtrepro.irl.solve_off_policy_irl`), starting from W_τ⁰ (``initial_policy``: the LQR
    gain of the twin's linearisation at the hold point, :func:`linearised_lqr_weights`, or the
    hand PD).

    Checks (``diagnostics``): every learned policy is rolled out on the twin from
    ``check_starts`` starts; a vehicle whose policy does not settle is learned again from fresh
    twin data (a new exploration stream and new starts; at most ``retries`` times, counted in
    ``diagnostics["retries"]``); one that still fails raises :class:`PolicyNotAdmissibleError`
    (never "converged"). The learned V(X₀) is compared with the measured closed-loop cost
    (relative errors); the largest data-matrix condition number.
    """
    n = q.shape[0]
    alpha = flow_alpha_or_still(flow_alpha)
    field = RBFField(alpha)
    vc, jac = field.velocity_and_jacobian(anchor_m, 0.0)
    c_yaw, s_yaw = np.cos(desired_yaw_rad), np.sin(desired_yaw_rad)
    body_c = np.stack([c_yaw * vc[:, 0] + s_yaw * vc[:, 1], -s_yaw * vc[:, 0] + c_yaw * vc[:, 1],
                       vc[:, 2], np.zeros(n)], axis=1)
    hold = hold_thrust(anchor_m, desired_yaw_rad, twin_theta, vc, jac)
    hand_pd = hand_pd_weights(settings.initial_kp, settings.initial_kd)
    if settings.initial_policy == "twin_lqr":
        lin_a, lin_b = twin_linearisation(field, anchor_m, desired_yaw_rad, twin_theta, hold)
        w0 = np.stack([
            linearised_lqr_weights(lin_a[i], lin_b[i], float(q[i]), settings.yaw_weight,
                                   settings.input_weight)
            for i in range(n)
        ])
    else:
        w0 = np.repeat(hand_pd[None], n, axis=0)
    w_behaviour = np.repeat(hand_pd[None], n, axis=0)
    group = _ThrustGroup(q, twin_theta, alpha, hold, anchor_m, desired_yaw_rad, vc, settings,
                         w0, w_behaviour)
    rows = np.arange(n)
    results: list = [None] * n
    checks: list = [None] * n
    retries = np.zeros(n, dtype=int)
    for attempt in range(settings.retries + 1):
        res, chk, bad, message = group.learn(rows, rng)
        for k, i in enumerate(rows):
            results[i], checks[i] = res[k], chk[k]
        rows = rows[bad]
        if rows.size == 0:
            break
        if attempt == settings.retries:
            raise PolicyNotAdmissibleError(
                message + (f" after {settings.retries} retries" if settings.retries else "")
            )
        retries[rows] += 1
    diagnostics = {
        "value_vs_rollout_rel": np.stack([c["value_vs_rollout_rel"] for c in checks]),
        "rollout_cost": np.stack([c["rollout_cost"] for c in checks]),
        "condition_number_max": np.asarray([c["condition_number_max"] for c in checks]),
        "hold_thrust_N": hold,
        "retries": retries,
    }
    return ThrustPolicy(
        policy_weights=np.stack([r.policy_weights for r in results]),
        value_weights=np.stack([r.value_weights for r in results]),
        body_current_mps=body_c,
        anchor_m=np.asarray(anchor_m, dtype=float),
        desired_yaw_rad=float(desired_yaw_rad),
        hold_current_mps=vc,
        hold_current_jacobian=jac,
        max_error_m=settings.max_error_m,
        speed_bounds_mps=np.stack([c["speed_bounds_mps"] for c in checks]),
        iterations=np.asarray([r.iterations for r in results]),
        converged=np.asarray([r.converged for r in results]),
        table1_iteration=np.asarray(
            [-1 if r.table1_iteration is None else r.table1_iteration for r in results]
        ),
        history=tuple(r.history for r in results),
        diagnostics=diagnostics,
    )


@dataclass(frozen=True)
class ThrustInput:
    """The thrust policy input: the data, exploration, stopping and checking settings of the
    thrust-level IRL (SI units) and the :class:`~dtrepro.control.base.PolicyInput` methods."""

    input_weight: np.ndarray  # R on τ (4,), 1/N² and 1/(N·m)²
    yaw_weight: float
    delta_V: float
    delta_tau: float
    rel_tol: float
    max_iterations: int
    interval_s: float
    rollouts: int
    rollout_s: float
    start_error_m: float
    exploration_N: np.ndarray  # (4,) RMS of the sinusoid exploration (N, N, N, N·m)
    initial_kp: np.ndarray  # (4,) hand PD of the behaviour / initial policy (N/m, N·m/rad)
    initial_kd: np.ndarray  # (4,) (N·s/m, N·m·s/rad)
    max_error_m: float
    thrust_limits: np.ndarray
    check_starts: int
    check_rollout_s: float
    check_start_error_m: float
    initial_policy: str
    retries: int
    table1_norm: str
    start_speed_mps: float
    check_transit_starts: int
    check_transit_error_m: float
    check_transit_speed_mps: float
    drag_feature_speed: str
    stop_rule: str
    dt_s: float

    kind: ClassVar[str] = "thrust"
    basis_doc: ClassVar[dict[str, str]] = {
        "state": "X = [R_z(psi)^T (p - p_ref) (saturated), psi - psi_des, u, v, w, r]",
        "value": "X_i X_j (i <= j, 36), h_k(nu_k) (4), e_k h'_k(nu_k) (4); h_k = |nu_k - c_k|^3 "
        "minus its 2nd-order Taylor polynomial about nu = 0, c = body-frame estimated current",
        "policy": "X (8), h'_k (4), e_k h''_k (4) per input; input = tau - tau_ff (N, N, N, N m)",
    }

    @classmethod
    def from_config(
        cls, control: ControlConfig, dt_s: float, thrust_limits: np.ndarray
    ) -> ThrustInput:
        """The thrust-IRL fields of the ``control`` section; ``dt_s`` (s) the rollouts' step,
        ``thrust_limits`` the vehicle's (the twin rollouts saturate like the plant)."""
        return cls(
            input_weight=np.asarray(control.policy.input_weight_R, dtype=float),
            yaw_weight=control.yaw_weight,
            delta_V=control.delta_V,
            delta_tau=control.delta_tau,
            rel_tol=control.irl.rel_tol,
            max_iterations=control.irl.max_iterations,
            interval_s=control.irl.interval_s,
            rollouts=control.policy.rollouts,
            rollout_s=control.irl.rollout_s,
            start_error_m=control.policy.start_error_m,
            exploration_N=np.asarray(control.policy.exploration_N, dtype=float),
            initial_kp=np.asarray(control.policy.initial_kp, dtype=float),
            initial_kd=np.asarray(control.policy.initial_kd, dtype=float),
            max_error_m=control.policy.max_error_m,
            thrust_limits=np.asarray(thrust_limits, dtype=float),
            check_starts=control.policy.check.rollouts,
            check_rollout_s=control.policy.check.rollout_s,
            check_start_error_m=control.policy.check.start_error_m,
            initial_policy=control.policy.initial_policy,
            retries=control.policy.retries,
            table1_norm=control.policy.table1_norm,
            start_speed_mps=control.policy.start_speed_mps,
            check_transit_starts=control.policy.check.transit_rollouts,
            check_transit_error_m=control.policy.check.transit_error_m,
            check_transit_speed_mps=control.policy.check.transit_speed_mps,
            drag_feature_speed=control.policy.drag_feature_speed,
            stop_rule=control.policy.stop_rule,
            dt_s=dt_s,
        )

    #: see :meth:`dtrepro.control.base.PolicyInput.learn`
    learn = learn_thrust_policies

    def thrust(
        self,
        policy: ThrustPolicy,
        own_x: np.ndarray,
        reference_m: np.ndarray,
        barrier_accel: np.ndarray,
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> np.ndarray:
        """τ = τ_ff(Ξ^DT) + Ŵ_τ ϖ_τ(X) plus the barrier accelerations turned into thrust with
        the twin's inertia and the body rotation (:func:`barrier_thrust`); τ_ff at the formation
        points in force (:func:`formation_hold`)."""
        hold = formation_hold(policy, theta, geometry, estimated_flow)
        tau = policy.thrust(own_x, reference_m, hold)
        return tau + barrier_thrust(own_x, barrier_accel, theta)

    def compiled_step(
        self, n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int
    ) -> ca.Function:
        """:func:`_closed_loop_step` compiled once per machine, mapped over ``n_vehicles``."""
        return _compiled_step(n_neurons, n_vehicles, n_auv, n_obstacles)

    def step_constants(self, policies: list[Policy], alpha_ctrl: np.ndarray) -> dict:
        """Ŵ_τ (4, 16·M), the estimated current at the anchors (3, M), the feature saturation
        and the drag features' speed bounds (4, M each) of every stacked vehicle (the thrust
        path reads no flow field: ``alpha_ctrl`` is not used)."""
        weights = np.concatenate([pol.policy_weights for pol in policies])  # (M, 4, 16)
        bounds = np.concatenate([pol.speed_bounds_mps for pol in policies])
        return {
            "thrust_weights": weights.transpose(1, 0, 2).reshape(4, -1),
            "hold_current": np.concatenate([pol.hold_current_mps for pol in policies]).T,
            "thrust_max_error": policies[0].max_error_m,
            "speed_lo": bounds[:, 0].T,
            "speed_hi": bounds[:, 1].T,
        }

    def step_inputs(
        self,
        policies: list[Policy],
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> dict:
        """τ_ff (4, M) of every stacked group for the controllers' ``theta`` at the formation
        points in force (:func:`formation_hold`)."""
        n = theta.shape[0] // len(policies)
        hold = [formation_hold(pol, theta[g * n : (g + 1) * n], geometry, estimated_flow)
                for g, pol in enumerate(policies)]
        return {"hold": np.concatenate(hold).T}

    def summary(self, policies: dict[str, Policy], q: np.ndarray) -> dict:
        """The learning checks (:func:`learn_thrust_policies`): the data matrix's largest
        condition number, V(X₀) against the closed-loop rollout cost (median and largest relative
        error over the check starts) and the admissibility retries."""
        diag = [p.diagnostics for p in policies.values()]
        rel = np.concatenate([d["value_vs_rollout_rel"].ravel() for d in diag])
        return {
            "irl.data_condition_number": float(max(d["condition_number_max"].max() for d in diag)),
            "irl.value_vs_rollout_median_rel": float(np.median(rel)),
            "irl.value_vs_rollout_max_rel": float(rel.max()),
            "irl.value_check_starts": int(rel.size),
            "irl.admissibility_retries": int(sum(d["retries"].sum() for d in diag)),
        }


def formation_hold(
    policy: ThrustPolicy, theta: np.ndarray, geometry: SwarmGeometry,
    estimated_flow: FlowField | None,
) -> np.ndarray:
    """τ_ff (N, 4) of a group: the twin (``theta`` = Ξ^DT) held at rest at its formation point
    in force (p_t + offsets; the change moves it) in the estimated current there (none without
    an estimate)."""
    anchor = geometry.target_m[None, :] + geometry.offsets_m
    if estimated_flow is None:
        current = (np.zeros_like(anchor), np.zeros((anchor.shape[0], 3, 3)))
    else:
        current = estimated_flow.velocity_and_jacobian(anchor, 0.0)
    return policy.hold(theta, anchor, current)


def _rollout_step(n_neurons: int) -> ca.Function:
    """One RK4 step of the twin (no surface) under a saturated thrust, no model inversion:
    ``(x, tau, theta, alpha, limits, dt) -> (x_next, tau_applied)``."""
    x = ca.SX.sym("x", 8)
    tau = ca.SX.sym("tau", 4)
    th = ca.SX.sym("theta", N_THETA)
    alpha = ca.SX.sym("alpha", 5 * n_neurons)
    limits = ca.SX.sym("limits", 4)
    dt = ca.SX.sym("dt")
    applied = ca.fmin(ca.fmax(tau, -limits), limits)
    x_next = casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=False)(
        x, applied, dt, th, alpha
    )
    return ca.Function(
        "irl_thrust_rollout_step",
        [x, tau, th, alpha, limits, dt],
        [x_next, applied],
        ["x", "tau", "theta", "alpha", "limits", "dt"],
        ["x_next", "tau_applied"],
    )


@lru_cache(maxsize=8)
def _compiled_rollout_step(n_neurons: int, n_vehicles: int) -> BufferedFunction:
    fn = compiled_build(_rollout_step, n_neurons)
    shared = [fn.index_in("alpha"), fn.index_in("limits"), fn.index_in("dt")]
    return BufferedFunction(fn.map("irl_thrust_rollout_map", "serial", n_vehicles, shared, []))



class _TwinRollouts:
    """``copies`` twins per vehicle in the virtual replica under thrust (vehicle states): the
    input is the learned part u = τ − τ_ff; the step saturates τ and integrates eq (1) (Ξ^DT, the
    estimated flow, no surface) and returns the applied u."""

    def __init__(self, twin_theta, flow_alpha, hold, anchor_m, copies, settings) -> None:
        n = twin_theta.shape[0]
        self.hold = np.repeat(hold, copies, axis=0)
        self.anchor = np.repeat(anchor_m, copies, axis=0)
        self.step_fn = _compiled_rollout_step(flow_alpha.shape[0], n * copies)
        self.step_fn.bind("theta", np.repeat(twin_theta, copies, axis=0).T)
        self.step_fn.bind("alpha", flow_alpha.reshape(-1))
        self.step_fn.bind("limits", settings.thrust_limits)

    def __call__(self, xv: np.ndarray, u: np.ndarray, step: float):
        x_next, applied = self.step_fn(x=xv.T, tau=(u + self.hold).T, dt=step)
        return x_next.T, applied.T - self.hold



def _rollout_starts(rng, anchor_m, desired_yaw_rad, copies, error_m, speed_mps, yaw_rad):
    """Vehicle states (N·copies, 8) around each anchor: position error of random direction and a
    norm uniform in [0, ``error_m``], yaw ±``yaw_rad``, body velocities ±``speed_mps`` (yaw
    rate ±2×)."""
    count = anchor_m.shape[0] * copies
    rest = _rest_states(np.repeat(anchor_m, copies, axis=0), desired_yaw_rad)
    direction = rng.standard_normal((count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    rest[:, :3] += direction * rng.uniform(0.0, error_m, (count, 1))
    rest[:, 3] += rng.uniform(-yaw_rad, yaw_rad, count)
    rest[:, 4:7] += rng.uniform(-speed_mps, speed_mps, (count, 3))
    rest[:, 7] += rng.uniform(-2 * speed_mps, 2 * speed_mps, count)
    return rest


def _learned_trajectories(data, anchor_rows, desired_yaw_rad, max_error_m):
    """Vehicle-state trajectories → learned-state trajectories X (same times and inputs)."""
    out = []
    for trajectory, anchor in zip(data, anchor_rows, strict=True):
        ref = np.broadcast_to(anchor, (trajectory.x.shape[0], 3))
        xl = body_error_state(trajectory.x, ref, desired_yaw_rad, max_error_m)
        out.append(irl.TrajectoryData(t=trajectory.t, x=xl, u=trajectory.u))
    return out


def _thrust_problem(
    q_i: float, settings: ThrustInput, current: np.ndarray, desired_yaw: float
) -> irl.IRLProblem:
    qpsi = float(settings.yaw_weight)

    def state_cost(x: np.ndarray) -> np.ndarray:
        return q_i * np.sum(x[:, :3] ** 2, axis=1) + qpsi * x[:, 3] ** 2

    bases = ThrustBases(np.asarray(current, dtype=float), float(desired_yaw))
    return irl.IRLProblem(
        state_dim=8,
        input_dim=4,
        state_cost=state_cost,
        input_weight=settings.input_weight,
        value_basis=bases.value,
        policy_basis=bases.policy,
    )


def hand_pd_weights(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """W_τ⁰ (4, 16): the hand PD u = −k_p X_pos − k_d ν (zero on the drag features)."""
    w0 = np.zeros((4, THRUST_POLICY_SIZE))
    for axis in range(4):
        w0[axis, axis] = -kp[axis]
        w0[axis, axis + 4] = -kd[axis]
    return w0


def twin_linearisation(
    field: RBFField, anchor_m: np.ndarray, desired_yaw_rad: float, theta: np.ndarray,
    hold: np.ndarray, step: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """A (N, 8, 8), B (N, 8, 4): eq (1) of the twin (θ = Ξ^DT, the *estimated* flow ``field``)
    linearised at rest at its formation point under the hold thrust τ_ff, in the learned
    coordinates X (:func:`body_error_state`; at rest X = T (x − x_rest), T = diag(R_z(ψ_des)ᵀ,
    1, I₄)). Central differences of :func:`dtrepro.dynamics.rhs` (``step`` in SI units); the
    current follows the displaced position. Reads only the twin's model, never the plant."""
    rest = _rest_states(anchor_m, desired_yaw_rad)
    n = rest.shape[0]

    def f(x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        vc, jac = field.velocity_and_jacobian(x[:, :3], 0.0)
        return rhs(x, tau, vc, jac, theta)

    a = np.empty((n, 8, 8))
    b = np.empty((n, 8, 4))
    for k in range(8):
        dx = np.zeros(8)
        dx[k] = step
        a[:, :, k] = (f(rest + dx, hold) - f(rest - dx, hold)) / (2 * step)
    for k in range(4):
        du = np.zeros(4)
        du[k] = step
        b[:, :, k] = (f(rest, hold + du) - f(rest, hold - du)) / (2 * step)
    c, s = np.cos(desired_yaw_rad), np.sin(desired_yaw_rad)
    t = np.eye(8)
    t[:2, :2] = [[c, s], [-s, c]]
    return t @ a @ t.T, t @ b


def linearised_lqr_weights(
    a: np.ndarray, b: np.ndarray, q_i: float, yaw_weight: float, input_weight: np.ndarray
) -> np.ndarray:
    """W_τ⁰ (4, 16): the LQR gain u = −K X of the twin's linearisation (A, B) (8×8, 8×4) with
    the cost of eq (10) Q = diag(q_i I₃, q_ψ, 0₄), R = diag(``input_weight``); zero on the drag
    features (their linear part at rest is zero). A stabilising start of the policy iteration
    (Kleinman): the standard initial admissible policy of IRL, from the twin only."""
    from scipy.linalg import solve_continuous_are

    q = np.diag([q_i, q_i, q_i, yaw_weight, 0.0, 0.0, 0.0, 0.0])
    r = np.diag(np.asarray(input_weight, dtype=float))
    p = solve_continuous_are(a, b, q, r)
    w0 = np.zeros((4, THRUST_POLICY_SIZE))
    w0[:, :8] = -np.linalg.solve(r, b.T @ p)
    return w0


def _closed_loop_costs(policy_fn, rollouts, x0, settings, to_learned, problems, copies):
    """Closed-loop rollouts of ``policy_fn`` on the twin from ``x0``: per start the cost
    ∫ (Q(X) + uᵀ R u) dt (trapezoid on Q, held u), X at the start and at the end."""
    dt = settings.dt_s
    n_steps = int(round(settings.check_rollout_s / dt))
    # no exploration: the generator is never drawn from
    data = irl.collect_rollouts(
        rollouts, policy_fn, x0, dt, n_steps, exploration=None, rng=np.random.default_rng(0),
        batched=True,
    )
    learned = to_learned(data)
    r = np.asarray(settings.input_weight, dtype=float)
    costs = np.empty(len(learned))
    for b, traj in enumerate(learned):
        q = problems[b // copies].evaluate_state_cost(traj.x)
        running = 0.5 * (q[:-1] + q[1:]) + np.einsum("kj,j,kj->k", traj.u, r, traj.u)
        costs[b] = float(np.sum(running) * dt)
    start = np.stack([t.x[0] for t in learned])
    end = np.stack([t.x[-1] for t in learned])
    return costs, start, end


def _inadmissible(costs, start, end) -> np.ndarray:
    """Mask of check rollouts that did not settle with a finite cost: final position error above
    5 % of the largest start error (+1 mm), yaw likewise, or a non-finite cost."""
    pos0 = np.linalg.norm(start[:, :3], axis=1).max()
    pos_end = np.linalg.norm(end[:, :3], axis=1)
    yaw0 = np.abs(start[:, 3]).max()
    return (
        ~np.isfinite(costs)
        | (pos_end > 0.05 * pos0 + 1e-3)
        | (np.abs(end[:, 3]) > 0.05 * yaw0 + 1e-3)
    )


def _inadmissible_message(vehicle: int, start_index: int, cost: float, end: np.ndarray) -> str:
    return (
        f"learned thrust policy of vehicle {vehicle + 1} is not admissible on the twin: from "
        f"start {start_index} the closed loop ends at position error "
        f"{np.linalg.norm(end[:3]):.3g} m, yaw error {end[3]:.3g} rad, cost {cost:.3g} (policy "
        "iteration failed)"
    )


def _check_admissible(costs, start, end, group_index) -> None:
    """Raise :class:`PolicyNotAdmissibleError` unless every check rollout has a finite cost and
    has settled (:func:`_inadmissible`); ``group_index`` the vehicle of each rollout."""
    bad = _inadmissible(costs, start, end)
    if bad.any():
        b = int(np.flatnonzero(bad)[0])
        raise PolicyNotAdmissibleError(
            _inadmissible_message(int(group_index[b]), b, costs[b], end[b])
        )


def _function_metrics(problem: irl.IRLProblem, data, settings: ThrustInput):
    """The norms of Table 1's rule (``settings.table1_norm``): None for the Euclidean norms of
    the weights (``weights``), or the Gram matrices ΦᵀΦ/K of the value and policy bases over
    the vehicle's twin data (``function_rms``: ‖V^n − V^(n−1)‖ is the RMS of the change of V
    over the data, cost units; ‖τ^n − τ^(n−1)‖ that of the thrust, N and N·m)."""
    if settings.table1_norm == "weights":
        return None
    x = np.concatenate([traj.x for traj in data])
    value = problem.evaluate_value_basis(x)
    policy = problem.evaluate_policy_basis(x)
    return value.T @ value / x.shape[0], policy.T @ policy / x.shape[0]


@dataclass(frozen=True)
class _ThrustGroup:
    """What the thrust IRL of a group needs to learn and check any subset of its vehicles
    (arrays indexed by vehicle; ``w0`` (N, 4, 16) the initial, ``w_behaviour`` the behaviour
    policy weights)."""

    q: np.ndarray
    twin_theta: np.ndarray
    alpha: np.ndarray
    hold: np.ndarray
    anchor_m: np.ndarray
    desired_yaw_rad: float
    current: np.ndarray
    settings: ThrustInput
    w0: np.ndarray
    w_behaviour: np.ndarray

    def to_learned(self, data, rows, copies):
        anchors = np.repeat(self.anchor_m[rows], copies, axis=0)
        return _learned_trajectories(data, anchors, self.desired_yaw_rad,
                                     self.settings.max_error_m)

    def learn(self, rows: np.ndarray, rng: np.random.Generator):
        """Collect twin data for vehicles ``rows``, run the policy iteration per vehicle and check
        the policies: (results, checks, bad mask, message of the first bad) over ``rows``."""
        st, b, dt = self.settings, self.settings.rollouts, self.settings.dt_s
        anchor = self.anchor_m[rows]
        gains_b = np.repeat(self.w_behaviour[rows][:, :, :8], b, axis=0)
        anchors_b = np.repeat(anchor, b, axis=0)

        def behaviour(xv):
            xl = body_error_state(xv, anchors_b, self.desired_yaw_rad, st.max_error_m)
            return np.einsum("nij,nj->ni", gains_b, xl[:, :8])

        x0 = _rollout_starts(rng, anchor, self.desired_yaw_rad, b, st.start_error_m,
                             st.start_speed_mps, 0.5)
        explore = irl.SumOfSinusoids(amplitude=st.exploration_N, n_components=6,
                                     frequency_range=(0.2, 3.0))
        rollouts = _TwinRollouts(self.twin_theta[rows], self.alpha, self.hold[rows],
                                       anchor, b, st)
        data = self.to_learned(irl.collect_rollouts(
            rollouts, behaviour, x0, dt, int(round(st.rollout_s / dt)), explore, rng), rows, b)
        bounds = np.full((len(rows), 2, 4), UNBOUNDED_SPEED)
        bounds[:, 0] *= -1.0
        if st.drag_feature_speed == "data_range":
            for k in range(len(rows)):
                nu = np.concatenate([traj.x[:, 4:8] for traj in data[k * b : (k + 1) * b]])
                bounds[k] = [nu.min(axis=0), nu.max(axis=0)]
        interval_steps = max(1, int(round(st.interval_s / dt)))
        problems = [_thrust_problem(float(self.q[i]), st, self.current[i], self.desired_yaw_rad)
                    for i in rows]
        results = [
            irl.solve_off_policy_irl(
                problems[k], data[k * b : (k + 1) * b], self.w0[i], interval_steps,
                delta_V=st.delta_V, delta_tau=st.delta_tau,
                rel_tol=None if st.stop_rule == "table1" else st.rel_tol,
                max_iterations=st.max_iterations,
                weight_metrics=_function_metrics(problems[k], data[k * b : (k + 1) * b], st),
            )
            for k, i in enumerate(rows)
        ]
        checks, bad, message = self.check(rows, results, problems, bounds, rng)
        for k in range(len(rows)):
            checks[k]["speed_bounds_mps"] = bounds[k]
        return results, checks, bad, message

    def policy_fn(self, rows, weights, bounds, copies):
        """The learned policies of vehicles ``rows`` (weights (len(rows), 4, 16), drag-feature
        speed bounds (len(rows), 2, 4)) on ``copies`` twins each: vehicle states → u."""
        st = self.settings
        anchors = np.repeat(self.anchor_m[rows], copies, axis=0)
        w_rows = np.repeat(weights, copies, axis=0)
        current_rows = np.repeat(self.current[rows], copies, axis=0)
        bounds_rows = np.repeat(bounds, copies, axis=0)

        def learned_policy(xv):
            xl = body_error_state(xv, anchors, self.desired_yaw_rad, st.max_error_m)
            features = _thrust_policy_features(xl, current_rows, self.desired_yaw_rad,
                                               bounds_rows)
            return np.einsum("nij,nj->ni", w_rows, features)

        return learned_policy

    def closed_loop(self, rows, weights, bounds, problems, rng, copies, error_m, speed_mps):
        """Check rollouts of the learned policies from ``copies`` starts per vehicle (position
        error ≤ ``error_m``, body velocities ±``speed_mps``, yaw ±0.3 rad): cost, start, end."""
        st = self.settings
        rollouts = _TwinRollouts(self.twin_theta[rows], self.alpha, self.hold[rows],
                                       self.anchor_m[rows], copies, st)
        x0 = _rollout_starts(rng, self.anchor_m[rows], self.desired_yaw_rad, copies, error_m,
                             speed_mps, 0.3)
        return _closed_loop_costs(
            self.policy_fn(rows, weights, bounds, copies), rollouts, x0, st,
            lambda d: self.to_learned(d, rows, copies), problems, copies,
        )

    def check(self, rows, results, problems, bounds, rng):
        """Admissibility, V(X₀) against the closed-loop rollout cost and condition numbers of
        the learned policies of vehicles ``rows``: (per-vehicle dicts, bad mask, message).

        The check starts (``check_starts`` per vehicle, at rest within ``check_start_error_m``)
        give the V comparison and the admissibility test; with ``check_transit_starts`` the test
        also runs from transit-like starts (``check_transit_error_m`` away, body velocities
        ±``check_transit_speed_mps``: the mission's transit runs at saturated errors and such
        speeds)."""
        st, k = self.settings, self.settings.check_starts
        weights = np.stack([r.policy_weights for r in results])
        costs, start, end = self.closed_loop(rows, weights, bounds, problems, rng, k,
                                             st.check_start_error_m, 0.0)
        bad = _inadmissible(costs, start, end).reshape(len(rows), k)
        message = ""
        if bad.any():
            v, j = np.argwhere(bad)[0]
            message = _inadmissible_message(int(rows[v]), int(j), costs[v * k + j],
                                            end[v * k + j])
        if st.check_transit_starts:
            kt = st.check_transit_starts
            t_costs, t_start, t_end = self.closed_loop(
                rows, weights, bounds, problems, rng, kt, st.check_transit_error_m,
                st.check_transit_speed_mps,
            )
            t_bad = _inadmissible(t_costs, t_start, t_end).reshape(len(rows), kt)
            if t_bad.any() and not message:
                v, j = np.argwhere(t_bad)[0]
                message = "transit " + _inadmissible_message(
                    int(rows[v]), int(j), t_costs[v * kt + j], t_end[v * kt + j])
            bad = np.concatenate([bad, t_bad], axis=1)
        checks = []
        for m, res in enumerate(results):
            part = slice(m * k, (m + 1) * k)
            values = res.value(start[part])
            checks.append({
                "value_vs_rollout_rel": np.abs(values - costs[part])
                / np.maximum(costs[part], 1e-12),
                "rollout_cost": costs[part],
                "condition_number_max": max(rec.condition_number for rec in res.history),
            })
        return checks, bad.any(axis=1), message



def _casadi_thrust_features(
    ops, x: list, reference: list, desired_yaw, max_error, current, speed_lo=None, speed_hi=None
):
    """ϖ_τ(X) (16 scalars) of :func:`_thrust_policy_features` on CasADi scalars (the drag terms
    at ν clipped to [``speed_lo``, ``speed_hi``] (4 each) when given)."""
    cs, sn = ops.cos(x[3]), ops.sin(x[3])
    dx, dy, dz = (x[k] - reference[k] for k in range(3))
    err = saturated_error(ops, cs * dx + sn * dy, -sn * dx + cs * dy, dz, max_error)
    state = [*err, wrap_angle(ops, x[3] - desired_yaw), x[4], x[5], x[6], x[7]]
    c_now = _body_current(ops, state[3], desired_yaw, current)
    c_rest = _body_current(ops, 0.0 * state[3], desired_yaw, current)
    grads, curvatures = [], []
    for k in range(4):
        nu = state[4 + k]
        if speed_lo is not None:
            nu = ops.fmin(ops.fmax(nu, speed_lo[k]), speed_hi[k])
        _, grad, curvature = _drag_terms(ops, nu, c_now[k], c_rest[k])
        grads.append(grad)
        curvatures.append(state[k] * curvature)
    return state + grads + curvatures


@lru_cache(maxsize=16)
def casadi_vehicle_thrust(n_auv: int, n_obstacles: int) -> ca.Function:
    """One vehicle's thrust command under the thrust policy, before saturation, as CasADi:
    τ = τ_ff + Ŵ_τ ϖ_τ(X) + diag(M) J(ψ)ᵀ a_barrier (the numpy :meth:`ThrustPolicy.thrust` and
    :func:`barrier_thrust`). Inputs: those of :func:`casadi_vehicle_accel` except
    ``policy_weights`` (the barrier accelerations come from it with zero policy weights), plus
    ``thrust_weights`` (4×16), ``hold_current`` (3) v̂^c at the anchor, ``hold`` (4) τ_ff,
    ``theta_ctrl`` (nθ), ``thrust_max_error`` (m) and ``speed_lo``, ``speed_hi`` (4 each, the
    drag features' speed bounds). Outputs ``tau`` (4) and ``active``."""
    accel_fn = casadi_vehicle_accel(n_auv, n_obstacles)
    syms = {
        name: ca.SX.sym(name, *accel_fn.size_in(i))
        for i, name in enumerate(accel_fn.name_in())
        if name != "policy_weights"
    }
    barrier = accel_fn.call({**syms, "policy_weights": ca.SX.zeros(4, 8)})
    extra = {
        "thrust_weights": ca.SX.sym("thrust_weights", 4, THRUST_POLICY_SIZE),
        "hold_current": ca.SX.sym("hold_current", 3),
        "hold": ca.SX.sym("hold", 4),
        "theta_ctrl": ca.SX.sym("theta_ctrl", N_THETA),
        "thrust_max_error": ca.SX.sym("thrust_max_error"),
        "speed_lo": ca.SX.sym("speed_lo", 4),
        "speed_hi": ca.SX.sym("speed_hi", 4),
    }
    own, params = syms["own"], syms["params"]
    alpha_bar, beta = params[0], syms["beta"]
    q = alpha_bar * ca.sum2(syms["adjacency"]) + beta
    view, offsets, own_offset = syms["view"], syms["offsets"], syms["own_offset"]
    reference = [
        (
            alpha_bar * ca.sum2(syms["adjacency"] * (view[c, :] - offsets[c, :] + own_offset[c]))
            + beta * syms["target"][c]
        )
        / q
        for c in range(3)
    ]
    own_cols = [own[k] for k in range(8)]
    features = _casadi_thrust_features(
        CASADI, own_cols, reference, params[2], extra["thrust_max_error"],
        [extra["hold_current"][k] for k in range(3)],
        [extra["speed_lo"][k] for k in range(4)], [extra["speed_hi"][k] for k in range(4)],
    )
    learned = ca.mtimes(extra["thrust_weights"], ca.vertcat(*features))
    a = barrier["accel"]
    cs, sn = ca.cos(own[3]), ca.sin(own[3])
    inertia = inertia_columns([extra["theta_ctrl"][k] for k in range(N_THETA)])
    push = ca.vertcat(
        inertia[0] * (cs * a[0] + sn * a[1]), inertia[1] * (-sn * a[0] + cs * a[1]),
        inertia[2] * a[2], 0.0,
    )
    tau = extra["hold"] + learned + push
    inputs = {**syms, **extra}
    return ca.Function(
        "vehicle_thrust", list(inputs.values()), [tau, barrier["active"]], list(inputs),
        ["tau", "active"],
    )


#: inputs of the compiled closed-loop step common to every stacked vehicle
SHARED_STEP_INPUTS = (
    "offsets",
    "target",
    "obstacle_base",
    "obstacle_height",
    "obstacle_radius",
    "params",
    "limits",
    "dt",
    "thrust_max_error",
)


def _closed_loop_step(n_neurons: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """A control step of one vehicle under the thrust policy: the thrust command
    (:func:`casadi_vehicle_thrust`, τ_ff given), saturation, RK4 of eq (1) with the surface model
    (:func:`~dtrepro.control.base.closed_loop_step`; no model inversion anywhere)."""
    ctrl = casadi_vehicle_thrust(n_auv, n_obstacles)
    command = {name: ca.SX.sym(name, *ctrl.size_in(i)) for i, name in enumerate(ctrl.name_in())}
    tau, active = ctrl(*command.values())
    return closed_loop_step("swarm_thrust_step", command, tau, active, n_neurons)


@lru_cache(maxsize=16)
def _compiled_step(n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """:func:`_closed_loop_step` compiled to C once per machine (:mod:`dtrepro.compiled`) and
    mapped over ``n_vehicles`` stacked vehicles, the inputs of :data:`SHARED_STEP_INPUTS`
    shared."""
    fn = compiled_build(_closed_loop_step, n_neurons, n_auv, n_obstacles)
    return mapped_step(fn, "swarm_thrust_step_map", SHARED_STEP_INPUTS, n_vehicles)
