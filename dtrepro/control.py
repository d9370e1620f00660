"""The swarm controller of eq (10)-(17), built on the generic IRL solver (:mod:`dtrepro.irl`).

Structure (docs/paper-mapping.md, "Controller"):

* **Cost of eq (10), local form.** For AUV i with neighbours N_i held at their current positions,
  Σ_j ᾱ‖e_ij‖² + β‖e_1tar‖² = q_i ‖p_i − p_i^ref‖² + const, with q_i = ᾱ|N_i| + β_i and
  p_i^ref = (ᾱ Σ_j (p_j − γ_ij) + β_i p_t) / q_i (γ_ij = p_j − p_i). The learned part of the policy
  acts on X_i = [p_i − p_i^ref, ψ_i − ψ_des, ṗ_i, r_i] (8 states).
* **Policy input** (``control.policy_input``). ``thrust`` (the paper's eq 11/17, the default):
  the IRL learns τ_i itself on the twin's 4-DOF model with one constant model-based term, the
  hold thrust τ_ff (section "thrust-level policy" below, :func:`learn_thrust_policies`).
  ``acceleration`` (the easier reading, kept as the switch): the two items below.
* **Model-based layer** (``acceleration``). The learned input is the inertial acceleration
  a = [p̈; ψ̈] (per unit of the learned weights R). The thrust that realises it is computed from
  the vehicle model of eq (1) with the *twin's* parameter set Ξ^DT and the *estimated* flow
  (inverse dynamics,
  :func:`inverse_dynamics`). This is where the twin parameters enter the controller: a wrong mass
  or buoyancy in Ξ^DT means the realised acceleration differs from the learned one, which is what
  the matching of eq (18)-(20) corrects.
* **IRL (eq 11-17)** (``acceleration``). The policy a = W_τ X is learnt off-policy in the twin
  (noise-free virtual data, as PITFALLS recommends): rollouts of the twin vehicle under the model
  layer, behaviour policy = initial policy + small exploration, regression on the *realised*
  acceleration. The learner never reads the model (:func:`dtrepro.irl.solve_off_policy_irl` gets
  data only).
* **Barriers of eq (10)** (:mod:`dtrepro.barriers`, re-exported here). The inter-AUV term
  k_ij/(‖p_i − p_j‖ − R#)² and the obstacle term k_o/(d_io − ρ)² enter as −gain·∇(barrier cost)
  added to the learned command (``control.barrier_form``: eq10 or potential_field;
  ``control.barriers`` off removes them).

Everything here is vectorised over vehicles; no function integrates the plant or reads true
parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from dtrepro import irl
from dtrepro.backend import CASADI, NUMPY
from dtrepro.barriers import (  # re-exported: the barrier terms of eq (10) live in barriers.py
    BarrierSettings,
    casadi_barrier_accel,
)
from dtrepro.barriers import auv_barrier_accel as auv_barrier_accel
from dtrepro.barriers import cylinder_offsets as cylinder_offsets
from dtrepro.barriers import obstacle_barrier_accel as obstacle_barrier_accel
from dtrepro.compiled import BufferedFunction, compiled_build
from dtrepro.dynamics import N_THETA, THETA_INDEX, casadi_rhs, casadi_rk4_step, rhs
from dtrepro.flow import RBFField, rbf_velocity_casadi, rbf_velocity_casadi_function

if TYPE_CHECKING:
    from dtrepro.config import ControlConfig


# --------------------------------------------------------------------------- model-based layer
def inertia_diagonal(theta: np.ndarray) -> np.ndarray:
    """Diagonal of M = M_RB + M_A for parameter vectors θ (N, nθ) → (N, 4)."""
    th = np.atleast_2d(theta)
    m = th[:, THETA_INDEX["mass_kg"]]
    iz = th[:, THETA_INDEX["inertia_z_kg_m2"]]
    added = th[:, [THETA_INDEX[f"added_mass_{d}"] for d in "uvwr"]]
    return np.stack([m, m, m, iz], axis=1) + added


def _ground_velocity_terms(ops, x: list) -> list:
    """[ẋ, ẏ, ż, ψ̇] = J(ψ) ν from the state components (numpy columns or CasADi scalars)."""
    c, s = ops.cos(x[3]), ops.sin(x[3])
    return [c * x[4] - s * x[5], s * x[4] + c * x[5], x[6], x[7]]


def ground_velocity(x: np.ndarray) -> np.ndarray:
    """Inertial velocity [ẋ, ẏ, ż, ψ̇] = J(ψ) ν for states (N, 8) → (N, 4)."""
    return np.stack(_ground_velocity_terms(NUMPY, list(x.T)), axis=1)


def _desired_body_rates(ops, x: list, accel: list) -> list:
    """ν̇_des = −S(r)ν + J(ψ)ᵀ a (one expression for numpy columns and CasADi scalars)."""
    psi, u, v, r = x[3], x[4], x[5], x[7]
    c, s = ops.cos(psi), ops.sin(psi)
    return [
        r * v + c * accel[0] + s * accel[1],
        -r * u - s * accel[0] + c * accel[1],
        accel[2],
        accel[3],
    ]


def _inertia_columns(th: list) -> list:
    return [th[0] + th[2], th[0] + th[3], th[0] + th[4], th[1] + th[5]]


def inverse_dynamics(
    x: np.ndarray,
    accel: np.ndarray,
    theta: np.ndarray,
    current: np.ndarray | None,
    current_jacobian: np.ndarray | None,
) -> np.ndarray:
    """Thrust τ (N, 4) that gives the inertial acceleration ``accel`` = [p̈; ψ̈] under eq (1).

    Uses the model's own right-hand side (surface off: the controller assumes a submerged
    vehicle): ν̇_des = −S(r)ν + J(ψ)ᵀ a and τ = M (ν̇_des − ν̇|_{τ=0}).

    Parameters
    ----------
    x : (N, 8) model state (measured for an AUV, the twin's own for a twin).
    accel : (N, 4) desired inertial accelerations (m/s², m/s², m/s², rad/s²).
    theta : (N, nθ) parameters the controller believes (the twin set Ξ^DT).
    current, current_jacobian : the *estimated* flow at the vehicles (m/s, 1/s), or None.
    """
    nu_dot = np.stack(_desired_body_rates(NUMPY, list(x.T), list(accel.T)), axis=1)
    free = rhs(x, np.zeros((x.shape[0], 4)), current, current_jacobian, theta, surface=False)[:, 4:]
    return inertia_diagonal(theta) * (nu_dot - free)


@lru_cache(maxsize=16)
def casadi_inverse_dynamics(n_neurons: int, n_vehicles: int) -> ca.Function:
    """:func:`inverse_dynamics` with the RBF flow of eq (2) inside, compiled by CasADi and mapped
    over ``n_vehicles``: ``(x[8×n], a[4×n], theta[nθ×n], alpha[5P×n]) -> tau[4×n]``."""
    x = ca.SX.sym("x", 8)
    a = ca.SX.sym("a", 4)
    th = ca.SX.sym("theta", N_THETA)
    alpha = ca.SX.sym("alpha", 5 * n_neurons)
    v, g = rbf_velocity_casadi_function(n_neurons)(x[0:3], alpha)
    free = casadi_rhs(surface=False)(x, ca.SX.zeros(4), v, g, th)[4:8]
    desired = _desired_body_rates(CASADI, [x[k] for k in range(8)], [a[k] for k in range(4)])
    inertia = _inertia_columns([th[k] for k in range(N_THETA)])
    tau = ca.vertcat(*[inertia[k] * (desired[k] - free[k]) for k in range(4)])
    fn = ca.Function("inverse_dynamics", [x, a, th, alpha], [tau])
    return fn.map(n_vehicles)


# --------------------------------------------------------------------------- local cost (eq 10)
@dataclass(frozen=True)
class SwarmGeometry:
    """Formation data every controller needs.

    Parameters
    ----------
    offsets_m : (N, 3) desired position of each AUV relative to the leader (γ_ij = o_j − o_i).
    adjacency : (N, N) bool, the planned communication topology N_i (eq 8).
    target_m : (3,) the leader's destination p_t (known to the leader only: β_i = 0 otherwise).
    beta : (N,) β_i of eq (10) (1 for the leader, 0 for the followers).
    alpha_bar : ᾱ of eq (10).
    desired_yaw_rad : heading every AUV holds (not given by the paper).
    """

    offsets_m: np.ndarray
    adjacency: np.ndarray
    target_m: np.ndarray
    beta: np.ndarray
    alpha_bar: float
    desired_yaw_rad: float

    @property
    def n(self) -> int:
        return self.offsets_m.shape[0]

    @property
    def q(self) -> np.ndarray:
        """Weight q_i = ᾱ|N_i| + β_i of the local quadratic cost (N,)."""
        return self.alpha_bar * self.adjacency.sum(axis=1) + self.beta


def reference_positions(geometry: SwarmGeometry, neighbour_view_m: np.ndarray) -> np.ndarray:
    """p_i^ref (N, 3) minimising AUV i's quadratic cost of eq (10) for fixed neighbours.

    Parameters
    ----------
    neighbour_view_m : (N, N, 3) position of AUV j as seen by AUV i (measured in the sync part
        of T_w, the twin's otherwise: eq 9).
    """
    a = geometry.adjacency.astype(float)
    off = geometry.offsets_m
    # p_j − γ_ij = p_j − o_j + o_i
    desired_from_j = neighbour_view_m - off[None, :, :] + off[:, None, :]
    num = geometry.alpha_bar * np.einsum("ij,ijk->ik", a, desired_from_j)
    num += geometry.beta[:, None] * geometry.target_m[None, :]
    return num / geometry.q[:, None]


def _wrap_angle(ops, a):
    """Angle wrapped to (−π, π] (the same as ``np.angle(np.exp(1j a))``)."""
    return ops.atan2(ops.sin(a), ops.cos(a))


def _saturated_error(ops, ex, ey, ez, max_error_m: float):
    """Position error scaled down to norm ``max_error_m`` if it is longer."""
    norm = ops.sqrt(ex * ex + ey * ey + ez * ez)
    scale = ops.fmin(1.0, max_error_m / ops.fmax(norm, 1e-12))
    return ex * scale, ey * scale, ez * scale


def learned_state(
    x: np.ndarray, reference_m: np.ndarray, desired_yaw_rad: float, max_error_m: float
) -> np.ndarray:
    """X_i = [p − p_ref (saturated to ``max_error_m``), wrap(ψ − ψ_des), ṗ, r] (N, 8)."""
    err = _saturated_error(NUMPY, *(x[:, :3] - reference_m).T, max_error_m)
    dpsi = _wrap_angle(NUMPY, x[:, 3] - desired_yaw_rad)
    return np.concatenate([np.stack(err, axis=1), dpsi[:, None], ground_velocity(x)], axis=1)


CONTROLLER_PARAMETERS = (
    "alpha_bar",
    "max_error_m",
    "desired_yaw_rad",
    "sensing_radius_m",
    *BarrierSettings.__dataclass_fields__,
)
"""Order of the ``params`` input of :func:`casadi_vehicle_accel`."""


def controller_parameters(
    alpha_bar: float,
    max_error_m: float,
    desired_yaw_rad: float,
    sensing_radius_m: float,
    barrier: BarrierSettings,
) -> np.ndarray:
    """The ``params`` vector of :func:`casadi_vehicle_accel` (order: CONTROLLER_PARAMETERS)."""
    fields = [getattr(barrier, name) for name in BarrierSettings.__dataclass_fields__]
    return np.array([alpha_bar, max_error_m, desired_yaw_rad, sensing_radius_m, *fields], float)


@lru_cache(maxsize=16)
def casadi_vehicle_accel(n_auv: int, n_obstacles: int) -> ca.Function:
    """One vehicle's acceleration command (learned policy + barrier gradients) as CasADi.

    The same kernels as the numpy path (:func:`reference_positions`, :func:`learned_state`,
    :func:`auv_barrier_accel`, :func:`obstacle_barrier_accel`) on symbolic rows: the AUVs and
    the obstacles are columns. Inputs: ``own`` (8) the controller's state; ``view`` (3×N)
    neighbours' positions as seen (eq 9); ``adjacency`` (1×N) this vehicle's row of N_i;
    ``offsets`` (3×N) formation offsets and ``own_offset`` (3); ``beta``; ``target`` (3);
    ``policy_weights`` (4×8) Ŵ_τ; ``sensed`` (3×N) other AUVs as sensed and ``others`` (1×N) 1 for
    j ≠ i; ``obstacle_base`` (3×K), ``obstacle_height``, ``obstacle_radius`` (1×K); ``params``
    (:data:`CONTROLLER_PARAMETERS`). Outputs: ``accel`` (4) and ``active`` (1 if a barrier acted).
    """
    ops = CASADI
    own = ca.SX.sym("own", 8)
    view = ca.SX.sym("view", 3, n_auv)
    adjacency = ca.SX.sym("adjacency", 1, n_auv)
    offsets = ca.SX.sym("offsets", 3, n_auv)
    own_offset = ca.SX.sym("own_offset", 3)
    beta = ca.SX.sym("beta")
    target = ca.SX.sym("target", 3)
    weights = ca.SX.sym("policy_weights", 4, 8)
    sensed = ca.SX.sym("sensed", 3, n_auv)
    others = ca.SX.sym("others", 1, n_auv)
    base = ca.SX.sym("obstacle_base", 3, n_obstacles)
    height = ca.SX.sym("obstacle_height", 1, n_obstacles)
    radius = ca.SX.sym("obstacle_radius", 1, n_obstacles)
    params = ca.SX.sym("params", len(CONTROLLER_PARAMETERS))
    alpha_bar, max_error, desired_yaw, sensing = (params[k] for k in range(4))
    barrier = BarrierSettings(
        *(params[4 + k] for k in range(len(BarrierSettings.__dataclass_fields__)))
    )

    q = alpha_bar * ca.sum2(adjacency) + beta
    ref = [
        (
            alpha_bar * ca.sum2(adjacency * (view[c, :] - offsets[c, :] + own_offset[c]))
            + beta * target[c]
        )
        / q
        for c in range(3)
    ]
    err = _saturated_error(ops, own[0] - ref[0], own[1] - ref[1], own[2] - ref[2], max_error)
    dpsi = _wrap_angle(ops, own[3] - desired_yaw)
    state = ca.vertcat(*err, dpsi, *_ground_velocity_terms(ops, [own[k] for k in range(8)]))
    accel = ca.mtimes(weights, state)

    repulsion, active = casadi_barrier_accel(
        ops,
        own,
        (ref[0] - own[0], ref[1] - own[1]),
        sensed,
        others,
        base,
        height,
        radius,
        sensing,
        barrier,
        n_obstacles,
    )
    accel = accel + ca.vertcat(*repulsion, 0.0)
    inputs = [
        own,
        view,
        adjacency,
        offsets,
        own_offset,
        beta,
        target,
        weights,
        sensed,
        others,
        base,
        height,
        radius,
        params,
    ]
    names = [
        "own",
        "view",
        "adjacency",
        "offsets",
        "own_offset",
        "beta",
        "target",
        "policy_weights",
        "sensed",
        "others",
        "obstacle_base",
        "obstacle_height",
        "obstacle_radius",
        "params",
    ]
    return ca.Function("vehicle_accel", inputs, [accel, active > 0], names, ["accel", "active"])


# --------------------------------------------------------------------------- the learned policy
@dataclass(frozen=True)
class LearnedPolicy:
    """Learned weights of eq (14) for a group of vehicles.

    policy_weights : (N, 4, 8) actor weights Ŵ_τ (a = Ŵ_τ X, linear basis ϖ_τ(X) = X);
    value_weights : (N, 36) critic weights Ŵ_v on the quadratic basis of X;
    iterations, converged, table1_iteration : per vehicle.
    """

    policy_weights: np.ndarray
    value_weights: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    table1_iteration: np.ndarray
    history: tuple

    def accel(self, learned_x: np.ndarray) -> np.ndarray:
        """a (N, 4) = Ŵ_τ X for X (N, 8)."""
        return np.einsum("nij,nj->ni", self.policy_weights, learned_x)


@dataclass(frozen=True)
class IRLSettings:
    """Data and stopping settings for learning a group's policies in the twin."""

    input_weight: np.ndarray  # R (4,)
    yaw_weight: float
    delta_V: float
    delta_tau: float
    rel_tol: float
    max_iterations: int
    interval_s: float
    rollouts: int
    rollout_s: float
    exploration_mps2: float
    dt_s: float
    initial_gain: tuple[float, float] = (0.02, 0.3)  # (k_p, k_d) of the initial policy

    @classmethod
    def from_config(cls, control: ControlConfig, dt_s: float) -> IRLSettings:
        """The IRL settings of the ``control`` section; ``dt_s`` (s) the rollouts' step."""
        return cls(
            input_weight=np.asarray(control.input_weight_R, dtype=float),
            yaw_weight=control.yaw_weight,
            delta_V=control.delta_V,
            delta_tau=control.delta_tau,
            rel_tol=control.irl_rel_tol,
            max_iterations=control.irl_max_iterations,
            interval_s=control.irl_interval_s,
            rollouts=control.irl_rollouts,
            rollout_s=control.irl_rollout_s,
            exploration_mps2=control.irl_exploration_mps2,
            dt_s=dt_s,
        )


def riccati_double_integrator(q: float, r: float) -> tuple[np.ndarray, np.ndarray]:
    """P and K of ẍ = u with cost q x² + r u² (closed form), for validating the learned weights."""
    kp = np.sqrt(q / r)
    kd = np.sqrt(2.0 * kp)
    p = np.array(
        [[np.sqrt(q) * np.sqrt(2.0 * np.sqrt(q * r)), np.sqrt(q * r)], [np.sqrt(q * r), r * kd]]
    )
    return p, np.array([kp, kd])


@lru_cache(maxsize=8)
def _compiled_rollout_step(n_neurons: int, n_vehicles: int) -> BufferedFunction:
    """:func:`_rollout_step` compiled once per machine and mapped over ``n_vehicles``
    (α and dt shared)."""
    fn = compiled_build(_rollout_step, n_neurons)
    shared = [fn.index_in("alpha"), fn.index_in("dt")]
    return BufferedFunction(fn.map("irl_rollout_map", "serial", n_vehicles, shared, []))


def _rollout_step(n_neurons: int) -> ca.Function:
    """Model layer + one RK4 step of the twin (no surface) for the IRL rollouts:
    ``(x, a, theta, alpha, dt) -> x_next``."""
    x = ca.SX.sym("x", 8)
    a = ca.SX.sym("a", 4)
    th = ca.SX.sym("theta", N_THETA)
    alpha = ca.SX.sym("alpha", 5 * n_neurons)
    dt = ca.SX.sym("dt")
    tau = casadi_inverse_dynamics(n_neurons, 1)(x, a, th, alpha)
    x_next = casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=False)(
        x, tau, dt, th, alpha
    )
    return ca.Function(
        "irl_rollout_step",
        [x, a, th, alpha, dt],
        [x_next],
        ["x", "a", "theta", "alpha", "dt"],
        ["x_next"],
    )


def initial_policy_weights(initial_gain: tuple[float, float]) -> np.ndarray:
    """W_τ⁰ (4, 8) of the initial (stabilising) policy: a = −k_p δp − k_d ṗ on x, y, z and
    −4 k_p δψ − 2 k_d r on yaw."""
    k0p, k0d = initial_gain
    w0 = np.zeros((4, 8))
    for axis in range(4):
        w0[axis, axis] = -k0p if axis < 3 else -4 * k0p
        w0[axis, axis + 4] = -k0d if axis < 3 else -2 * k0d
    return w0


class _TwinRollouts:
    """The twins of a group in the virtual replica, in learned coordinates X = [p − anchor,
    ψ − ψ_des, ṗ, r]: each step turns the command a into thrust with the model layer (Ξ^DT, the
    estimated RBF flow α) and integrates eq (1) (no surface), on one compiled call for all
    ``rollouts`` copies of every vehicle."""

    def __init__(
        self,
        twin_theta: np.ndarray,
        flow_alpha: np.ndarray,
        anchor_m: np.ndarray,
        desired_yaw_rad: float,
        rollouts: int,
    ) -> None:
        n = twin_theta.shape[0]
        self.anchor = np.repeat(anchor_m, rollouts, axis=0)
        self.desired_yaw_rad = desired_yaw_rad
        self.step_fn = _compiled_rollout_step(flow_alpha.shape[0], n * rollouts)
        self.step_fn.bind("theta", np.repeat(twin_theta, rollouts, axis=0).T)
        self.step_fn.bind("alpha", np.asarray(flow_alpha, dtype=float).reshape(-1))

    def to_vehicle(self, xl: np.ndarray) -> np.ndarray:
        psi = xl[:, 3] + self.desired_yaw_rad
        c, s = np.cos(psi), np.sin(psi)
        vx, vy = xl[:, 4], xl[:, 5]
        anchor = self.anchor
        return np.stack(
            [
                xl[:, 0] + anchor[:, 0],
                xl[:, 1] + anchor[:, 1],
                xl[:, 2] + anchor[:, 2],
                psi,
                c * vx + s * vy,
                -s * vx + c * vy,
                xl[:, 6],
                xl[:, 7],
            ],
            axis=1,
        )

    def to_learned(self, xv: np.ndarray) -> np.ndarray:
        dpsi = np.angle(np.exp(1j * (xv[:, 3] - self.desired_yaw_rad)))
        return np.concatenate([xv[:, :3] - self.anchor, dpsi[:, None], ground_velocity(xv)], axis=1)

    def __call__(self, xl: np.ndarray, a: np.ndarray, step: float):
        """One step of length ``step`` (s): next X and the realised acceleration."""
        xv_next = self.step_fn(x=self.to_vehicle(xl).T, a=a.T, dt=step)[0].T
        xl_next = self.to_learned(xv_next)
        realised = (xl_next[:, 4:] - xl[:, 4:]) / step
        return xl_next, realised


def _random_learned_states(rng: np.random.Generator, count: int) -> np.ndarray:
    """Rollout starts X (count, 8) around the anchor: ±0.6 m, ±0.3 rad, ±0.05 m/s, ±0.05 rad/s."""
    return np.concatenate(
        [
            rng.uniform(-0.6, 0.6, (count, 3)),
            rng.uniform(-0.3, 0.3, (count, 1)),
            rng.uniform(-0.05, 0.05, (count, 3)),
            rng.uniform(-0.05, 0.05, (count, 1)),
        ],
        axis=1,
    )


def _solve_vehicle(
    q_i: float, settings: IRLSettings, data, w0: np.ndarray, interval_steps: int
) -> irl.IRLResult:
    """Eq (12)-(17) for one vehicle from its rollouts, cost Q(X) = q_i‖δp‖² + q_ψ δψ², R."""
    qpsi = float(settings.yaw_weight)

    def state_cost(x: np.ndarray) -> np.ndarray:
        return q_i * np.sum(x[:, :3] ** 2, axis=1) + qpsi * x[:, 3] ** 2

    problem = irl.IRLProblem(
        state_dim=8,
        input_dim=4,
        state_cost=state_cost,
        input_weight=np.asarray(settings.input_weight, dtype=float),
        value_basis=irl.quadratic_basis(8),
        policy_basis=irl.linear_basis(8),
    )
    return irl.solve_off_policy_irl(
        problem,
        data,
        w0,
        interval_steps,
        delta_V=settings.delta_V,
        delta_tau=settings.delta_tau,
        rel_tol=settings.rel_tol,
        max_iterations=settings.max_iterations,
    )


# --------------------------------------------------------------------------- thrust-level policy
# ``control.policy_input: thrust`` (the paper's eq 11 / eq 17: the policy outputs τ_i itself).
# Design (docs/paper-mapping.md, "Controller", and PITFALLS "Thrust-level IRL"):
#   X = [R_z(ψ)ᵀ(p − p_ref) (saturated), wrap(ψ − ψ_des), u, v, w, r]   (8, body frame)
#   τ = τ_ff + W_τ ϖ_τ(X),   ϖ_τ = [X, ∂h/∂ν]   (12 features)
#   V = W_v ϖ_v(X),           ϖ_v = [X_i X_j (i ≤ j), h_u, h_v, h_w, h_r]   (40 features)
# with h_k(ν_k) the part of |ν_k − c_k|³ beyond second order about the equilibrium (ν = 0, relative
# velocity −c_k), c = R_z(ψ_des)ᵀ v̂^c(anchor) the body-frame *estimated* current at the formation
# point (c_r = 0). The only model-based term is the constant hold thrust τ_ff: the thrust that
# keeps the twin (Ξ^DT, estimated current) at rest at its formation point (inverse_dynamics at
# that one state with zero acceleration); the state-dependent inversion is not in this path.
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
    err = _saturated_error(NUMPY, *body.T, max_error_m)
    dpsi = _wrap_angle(NUMPY, x[:, 3] - desired_yaw_rad)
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
    diagnostics : the learning checks (:func:`learn_thrust_policies`).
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


@dataclass(frozen=True)
class ThrustIRLSettings:
    """Data, exploration, stopping and checking settings of the thrust-level IRL (SI units)."""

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
    behaviour_policy: str
    retries: int
    table1_norm: str
    start_speed_mps: float
    check_transit_starts: int
    check_transit_error_m: float
    check_transit_speed_mps: float
    drag_feature_speed: str
    stop_rule: str
    dt_s: float

    @classmethod
    def from_config(
        cls, control: ControlConfig, dt_s: float, thrust_limits: np.ndarray
    ) -> ThrustIRLSettings:
        """The thrust-IRL fields of the ``control`` section; ``dt_s`` (s) the rollouts' step,
        ``thrust_limits`` the vehicle's (the twin rollouts saturate like the plant)."""
        return cls(
            input_weight=np.asarray(control.thrust_input_weight_R, dtype=float),
            yaw_weight=control.yaw_weight,
            delta_V=control.delta_V,
            delta_tau=control.delta_tau,
            rel_tol=control.irl_rel_tol,
            max_iterations=control.irl_max_iterations,
            interval_s=control.irl_interval_s,
            rollouts=control.thrust_irl_rollouts,
            rollout_s=control.irl_rollout_s,
            start_error_m=control.thrust_irl_start_error_m,
            exploration_N=np.asarray(control.thrust_irl_exploration_N, dtype=float),
            initial_kp=np.asarray(control.thrust_initial_kp, dtype=float),
            initial_kd=np.asarray(control.thrust_initial_kd, dtype=float),
            max_error_m=control.thrust_max_error_m,
            thrust_limits=np.asarray(thrust_limits, dtype=float),
            check_starts=control.irl_check_starts,
            check_rollout_s=control.irl_check_rollout_s,
            check_start_error_m=control.irl_check_start_error_m,
            initial_policy=control.thrust_initial_policy,
            behaviour_policy=control.thrust_behaviour_policy,
            retries=control.thrust_irl_retries,
            table1_norm=control.thrust_table1_norm,
            start_speed_mps=control.thrust_irl_start_speed_mps,
            check_transit_starts=control.irl_check_transit_starts,
            check_transit_error_m=control.irl_check_transit_error_m,
            check_transit_speed_mps=control.irl_check_transit_speed_mps,
            drag_feature_speed=control.thrust_drag_feature_speed,
            stop_rule=control.thrust_stop_rule,
            dt_s=dt_s,
        )


class PolicyNotAdmissibleError(RuntimeError):
    """A learned policy failed the admissibility test on the twin (a closed-loop rollout from one
    of the check starts did not settle with a finite cost): the policy iteration failed."""


def _thrust_rollout_step(n_neurons: int) -> ca.Function:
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
def _compiled_thrust_rollout_step(n_neurons: int, n_vehicles: int) -> BufferedFunction:
    fn = compiled_build(_thrust_rollout_step, n_neurons)
    shared = [fn.index_in("alpha"), fn.index_in("limits"), fn.index_in("dt")]
    return BufferedFunction(fn.map("irl_thrust_rollout_map", "serial", n_vehicles, shared, []))


def _flow_alpha_or_still(flow_alpha: np.ndarray | None) -> np.ndarray:
    """The estimated RBF weights (P, 5), or one zero-weight neuron (no current) when None."""
    if flow_alpha is None or np.size(flow_alpha) == 0:
        return np.array([[0.0, 0.0, 0.0, 0.0, 1.0]])
    return np.asarray(flow_alpha, dtype=float).reshape(-1, 5)


class _ThrustTwinRollouts:
    """``copies`` twins per vehicle in the virtual replica under thrust (vehicle states): the
    input is the learned part u = τ − τ_ff; the step saturates τ and integrates eq (1) (Ξ^DT, the
    estimated flow, no surface) and returns the applied u."""

    def __init__(self, twin_theta, flow_alpha, hold, anchor_m, copies, settings) -> None:
        n = twin_theta.shape[0]
        self.hold = np.repeat(hold, copies, axis=0)
        self.anchor = np.repeat(anchor_m, copies, axis=0)
        self.step_fn = _compiled_thrust_rollout_step(flow_alpha.shape[0], n * copies)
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
    q_i: float, settings: ThrustIRLSettings, current: np.ndarray, desired_yaw: float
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


def initial_thrust_weights(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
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


def learn_thrust_policies(
    q: np.ndarray,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray | None,
    settings: ThrustIRLSettings,
    rng: np.random.Generator,
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
) -> ThrustPolicy:
    """Learn τ_i by off-policy IRL (eq 11-17) on the twins' full 4-DOF model, then check it.

    Data: ``settings.rollouts`` twin rollouts per vehicle (θ̂ = ``twin_theta``, the estimated RBF
    flow ``flow_alpha`` (P, 5) or no current when None/empty — the no-twin baseline passes its
    nominal parameters and no estimate), starting within ±``start_error_m`` of the vehicle's
    formation point, under the behaviour policy (``behaviour_policy``) plus sum-of-sinusoids
    exploration; thrust saturates as on the plant; the model is never inverted along a rollout.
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
    alpha = _flow_alpha_or_still(flow_alpha)
    field = RBFField(alpha)
    vc, jac = field.velocity_and_jacobian(anchor_m, 0.0)
    c_yaw, s_yaw = np.cos(desired_yaw_rad), np.sin(desired_yaw_rad)
    body_c = np.stack([c_yaw * vc[:, 0] + s_yaw * vc[:, 1], -s_yaw * vc[:, 0] + c_yaw * vc[:, 1],
                       vc[:, 2], np.zeros(n)], axis=1)
    hold = hold_thrust(anchor_m, desired_yaw_rad, twin_theta, vc, jac)
    hand_pd = initial_thrust_weights(settings.initial_kp, settings.initial_kd)
    if settings.initial_policy == "twin_lqr":
        lin_a, lin_b = twin_linearisation(field, anchor_m, desired_yaw_rad, twin_theta, hold)
        w0 = np.stack([
            linearised_lqr_weights(lin_a[i], lin_b[i], float(q[i]), settings.yaw_weight,
                                   settings.input_weight)
            for i in range(n)
        ])
    else:
        w0 = np.repeat(hand_pd[None], n, axis=0)
    w_behaviour = w0 if settings.behaviour_policy == "initial" else np.repeat(hand_pd[None], n, 0)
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


def _function_metrics(problem: irl.IRLProblem, data, settings: ThrustIRLSettings):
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
    settings: ThrustIRLSettings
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
        rollouts = _ThrustTwinRollouts(self.twin_theta[rows], self.alpha, self.hold[rows],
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
        rollouts = _ThrustTwinRollouts(self.twin_theta[rows], self.alpha, self.hold[rows],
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


def learn_policies(
    q: np.ndarray,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray | None,
    settings: IRLSettings | ThrustIRLSettings,
    rng: np.random.Generator,
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
) -> LearnedPolicy | ThrustPolicy:
    """Learn one policy per vehicle by off-policy IRL on twin rollouts (eq 11-17).

    With :class:`ThrustIRLSettings` (``control.policy_input: thrust``) this is
    :func:`learn_thrust_policies`; with :class:`IRLSettings` (``acceleration``) the policy below.
    ``flow_alpha`` None (or empty) means no current estimate (the no-twin baseline with nominal
    parameters).

    Each vehicle's twin (its parameters θ̂ = ``twin_theta``, the estimated RBF flow ``flow_alpha``
    (P, 5)) is rolled out in the virtual replica from random states around ``anchor_m`` (its
    place in the formation), under the initial policy plus a small sum-of-sinusoids exploration;
    the realised accelerations are recorded. The learner sees only (X, a) samples and the cost
    Q(X) = q_i‖δp‖² + q_ψ δψ², R.
    """
    if isinstance(settings, ThrustIRLSettings):
        return learn_thrust_policies(
            q, twin_theta, flow_alpha, settings, rng, anchor_m, desired_yaw_rad
        )
    n = q.shape[0]
    b = settings.rollouts
    dt = settings.dt_s
    n_steps = int(round(settings.rollout_s / dt))
    interval_steps = max(1, int(round(settings.interval_s / dt)))
    w0 = initial_policy_weights(settings.initial_gain)
    alpha = _flow_alpha_or_still(flow_alpha)
    rollouts = _TwinRollouts(twin_theta, alpha, anchor_m, desired_yaw_rad, b)
    x0 = _random_learned_states(rng, n * b)
    explore = irl.SumOfSinusoids(amplitude=settings.exploration_mps2, n_components=6)
    data = irl.collect_rollouts(
        rollouts, lambda xl: xl @ w0.T, x0, dt, n_steps, explore, rng, batched=True
    )
    results = [
        _solve_vehicle(float(q[i]), settings, data[i * b : (i + 1) * b], w0, interval_steps)
        for i in range(n)
    ]
    return LearnedPolicy(
        policy_weights=np.stack([r.policy_weights for r in results]),
        value_weights=np.stack([r.value_weights for r in results]),
        iterations=np.asarray([r.iterations for r in results]),
        converged=np.asarray([r.converged for r in results]),
        table1_iteration=np.asarray(
            [-1 if r.table1_iteration is None else r.table1_iteration for r in results]
        ),
        history=tuple(r.history for r in results),
    )


def _casadi_thrust_features(
    ops, x: list, reference: list, desired_yaw, max_error, current, speed_lo=None, speed_hi=None
):
    """ϖ_τ(X) (16 scalars) of :func:`_thrust_policy_features` on CasADi scalars (the drag terms
    at ν clipped to [``speed_lo``, ``speed_hi``] (4 each) when given)."""
    cs, sn = ops.cos(x[3]), ops.sin(x[3])
    dx, dy, dz = (x[k] - reference[k] for k in range(3))
    err = _saturated_error(ops, cs * dx + sn * dy, -sn * dx + cs * dy, dz, max_error)
    state = [*err, _wrap_angle(ops, x[3] - desired_yaw), x[4], x[5], x[6], x[7]]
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
    inertia = _inertia_columns([extra["theta_ctrl"][k] for k in range(N_THETA)])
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
