"""The swarm controller of eq (10)-(17), built on the generic IRL solver (:mod:`dtrepro.irl`).

Structure (docs/paper-mapping.md, "Controller"):

* **Cost of eq (10), local form.** For AUV i with neighbours N_i held at their current positions,
  Σ_j ᾱ‖e_ij‖² + β‖e_1tar‖² = q_i ‖p_i − p_i^ref‖² + const, with q_i = ᾱ|N_i| + β_i and
  p_i^ref = (ᾱ Σ_j (p_j − γ_ij) + β_i p_t) / q_i (γ_ij = p_j − p_i). The learned part of the policy
  acts on X_i = [p_i − p_i^ref, ψ_i − ψ_des, ṗ_i, r_i] (8 states).
* **Model-based layer.** The learned input is the inertial acceleration a = [p̈; ψ̈] (per unit of
  the learned weights R). The thrust that realises it is computed from the vehicle model of eq (1)
  with the *twin's* parameter set Ξ^DT and the *estimated* flow (inverse dynamics,
  :func:`inverse_dynamics`). This is where the twin parameters enter the controller: a wrong mass
  or buoyancy in Ξ^DT means the realised acceleration differs from the learned one, which is what
  the matching of eq (18)-(20) corrects.
* **IRL (eq 11-17).** The policy a = W_τ X is learnt off-policy in the twin (noise-free virtual
  data, as PITFALLS recommends): rollouts of the twin vehicle under the model layer, behaviour
  policy = initial policy + small exploration, regression on the *realised* acceleration. The
  learner never reads the model (:func:`dtrepro.irl.solve_off_policy_irl` gets data only).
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
from dtrepro.flow import rbf_velocity_casadi, rbf_velocity_casadi_function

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


def learn_policies(
    q: np.ndarray,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray,
    settings: IRLSettings,
    rng: np.random.Generator,
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
) -> LearnedPolicy:
    """Learn one policy per vehicle by off-policy IRL on twin rollouts (eq 11-17).

    Each vehicle's twin (its parameters θ̂ = ``twin_theta``, the estimated RBF flow ``flow_alpha``
    (P, 5)) is rolled out in the virtual replica from random states around ``anchor_m`` (its
    place in the formation), under the initial policy plus a small sum-of-sinusoids exploration;
    the realised accelerations are recorded. The learner sees only (X, a) samples and the cost
    Q(X) = q_i‖δp‖² + q_ψ δψ², R.
    """
    n = q.shape[0]
    b = settings.rollouts
    dt = settings.dt_s
    n_steps = int(round(settings.rollout_s / dt))
    interval_steps = max(1, int(round(settings.interval_s / dt)))
    w0 = initial_policy_weights(settings.initial_gain)
    rollouts = _TwinRollouts(twin_theta, flow_alpha, anchor_m, desired_yaw_rad, b)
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
