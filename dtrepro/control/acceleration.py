"""The acceleration policy input (``control.policy.kind: acceleration``): a = Ŵ_τ X through the
model layer.

* **Policy.** The learned input is the inertial acceleration a = [p̈; ψ̈] (per unit of the
  learned weights R) on X_i = [p_i − p_i^ref, ψ_i − ψ_des, ṗ_i, r_i] (8 states; linear policy
  basis, quadratic value basis). The thrust that realises it comes from the model layer
  (:func:`dtrepro.control.geometry.inverse_dynamics`: the twin's Ξ^DT and the estimated flow).
* **IRL (eq 11-17).** The policy is learnt off-policy in the twin (noise-free virtual data):
  rollouts of the twin vehicle under the model layer, behaviour policy = initial policy + a small
  sum-of-sinusoids exploration, regression on the *realised* acceleration. The learner never
  reads the model (:func:`dtrepro.irl.solve_off_policy_irl` gets data only).
* **Barriers of eq (10).** −gain·∇(barrier cost) is added to the learned acceleration
  (:func:`casadi_vehicle_accel`; numpy: :mod:`dtrepro.barriers`).

:class:`AccelerationInput` is the :class:`~dtrepro.control.base.PolicyInput` of this reading.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, ClassVar

import casadi as ca
import numpy as np

from dtrepro import irl
from dtrepro.backend import CASADI
from dtrepro.barriers import BarrierSettings, casadi_barrier_accel
from dtrepro.compiled import BufferedFunction, compiled_build
from dtrepro.control.base import (
    Policy,
    closed_loop_step,
    flow_alpha_or_still,
    mapped_step,
)
from dtrepro.control.geometry import (
    CONTROLLER_PARAMETERS,
    casadi_inverse_dynamics,
    ground_velocity,
    ground_velocity_terms,
    inverse_dynamics,
    learned_state,
    saturated_error,
    wrap_angle,
)
from dtrepro.dynamics import N_THETA, casadi_rk4_step
from dtrepro.flow import rbf_velocity_casadi

if TYPE_CHECKING:
    from dtrepro.config import ControlConfig
    from dtrepro.control.geometry import SwarmGeometry
    from dtrepro.flow import FlowField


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
    err = saturated_error(ops, own[0] - ref[0], own[1] - ref[1], own[2] - ref[2], max_error)
    dpsi = wrap_angle(ops, own[3] - desired_yaw)
    state = ca.vertcat(*err, dpsi, *ground_velocity_terms(ops, [own[k] for k in range(8)]))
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
class AccelerationPolicy:
    """Learned weights of eq (14) for a group of vehicles (a :class:`~dtrepro.control.base.Policy`).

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


#: inputs of the compiled closed-loop step common to every stacked vehicle
SHARED_STEP_INPUTS = (
    "offsets",
    "target",
    "obstacle_base",
    "obstacle_height",
    "obstacle_radius",
    "params",
    "alpha_ctrl",
    "limits",
    "dt",
)


@dataclass(frozen=True)
class AccelerationInput:
    """The acceleration policy input: its IRL data and stopping settings (SI units) and the
    :class:`~dtrepro.control.base.PolicyInput` methods.

    input_weight : R (4,) on the learned acceleration; yaw_weight : q_ψ; delta_V, delta_tau :
    Table 1's δ_V, δ_τ; rel_tol, max_iterations : the policy iteration's stop; interval_s : the
    eq (11) interval T (s); rollouts, rollout_s : twin rollouts per vehicle and their length (s);
    exploration_mps2 : RMS of the sinusoid exploration (m/s²); max_error_m : saturation of the
    formation error in X (m); dt_s : the rollouts' step (s); initial_gain : (k_p, k_d) of the
    initial policy (:func:`initial_policy_weights`).
    """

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
    max_error_m: float
    dt_s: float
    initial_gain: tuple[float, float] = (0.02, 0.3)  # (k_p, k_d) of the initial policy

    kind: ClassVar[str] = "acceleration"
    basis_doc: ClassVar[dict[str, str]] = {
        "state": "X = [x - x_ref, y - y_ref, z - z_ref, psi - psi_des, xdot, ydot, zdot, r]",
        "value": "quadratic monomials X_i X_j (i <= j), 36 terms",
        "policy": "linear X (8 terms) per input; input = [xddot, yddot, zddot, psiddot]",
    }

    @classmethod
    def from_config(
        cls, control: ControlConfig, dt_s: float, thrust_limits: np.ndarray
    ) -> AccelerationInput:
        """The IRL settings of the ``control`` section; ``dt_s`` (s) the rollouts' step
        (``thrust_limits``: the model layer does not saturate the twin rollouts)."""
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
            exploration_mps2=control.policy.exploration_mps2,
            max_error_m=control.policy.max_error_m,
            dt_s=dt_s,
        )

    def learn(
        self,
        q: np.ndarray,
        twin_theta: np.ndarray,
        flow_alpha: np.ndarray | None,
        rng: np.random.Generator,
        anchor_m: np.ndarray,
        desired_yaw_rad: float,
    ) -> AccelerationPolicy:
        """See :meth:`dtrepro.control.base.PolicyInput.learn`.

        Each vehicle's twin (its parameters θ̂ = ``twin_theta``, the estimated RBF flow
        ``flow_alpha`` (P, 5)) is rolled out in the virtual replica from random states around
        ``anchor_m`` (its place in the formation), under the initial policy plus a small
        sum-of-sinusoids exploration; the realised accelerations are recorded. The learner sees
        only (X, a) samples and the cost Q(X) = q_i‖δp‖² + q_ψ δψ², R.
        """
        n = q.shape[0]
        b = self.rollouts
        dt = self.dt_s
        n_steps = int(round(self.rollout_s / dt))
        interval_steps = max(1, int(round(self.interval_s / dt)))
        w0 = initial_policy_weights(self.initial_gain)
        alpha = flow_alpha_or_still(flow_alpha)
        rollouts = _TwinRollouts(twin_theta, alpha, anchor_m, desired_yaw_rad, b)
        x0 = _random_learned_states(rng, n * b)
        explore = irl.SumOfSinusoids(amplitude=self.exploration_mps2, n_components=6)
        data = irl.collect_rollouts(
            rollouts, lambda xl: xl @ w0.T, x0, dt, n_steps, explore, rng, batched=True
        )
        results = [
            _solve_vehicle(float(q[i]), self, data[i * b : (i + 1) * b], w0, interval_steps)
            for i in range(n)
        ]
        return AccelerationPolicy(
            policy_weights=np.stack([r.policy_weights for r in results]),
            value_weights=np.stack([r.value_weights for r in results]),
            iterations=np.asarray([r.iterations for r in results]),
            converged=np.asarray([r.converged for r in results]),
            table1_iteration=np.asarray(
                [-1 if r.table1_iteration is None else r.table1_iteration for r in results]
            ),
            history=tuple(r.history for r in results),
        )

    def thrust(
        self,
        policy: AccelerationPolicy,
        own_x: np.ndarray,
        reference_m: np.ndarray,
        barrier_accel: np.ndarray,
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> np.ndarray:
        """Learned acceleration + barriers through the model layer: τ = inverse dynamics of
        a = Ŵ_τ X + [a_barrier; 0] with Ξ^DT ``theta`` and the estimated flow at the vehicles."""
        xl = learned_state(own_x, reference_m, geometry.desired_yaw_rad, self.max_error_m)
        accel = policy.accel(xl)
        accel[:, :3] += barrier_accel
        est = estimated_flow
        vc, jac = (None, None) if est is None else est.velocity_and_jacobian(own_x[:, :3], 0.0)
        return inverse_dynamics(own_x, accel, theta, vc, jac)

    def compiled_step(
        self, n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int
    ) -> ca.Function:
        """:func:`_closed_loop_step` compiled once per machine, mapped over ``n_vehicles``."""
        return _compiled_step(n_neurons, n_vehicles, n_auv, n_obstacles)

    def step_constants(self, policies: list[Policy], alpha_ctrl: np.ndarray) -> dict:
        """Ŵ_τ of every stacked vehicle (4, 8·M) and the controllers' flow ``alpha_ctrl``."""
        weights = np.concatenate([pol.policy_weights for pol in policies])  # (M, 4, 8)
        return {"policy_weights": weights.transpose(1, 0, 2).reshape(4, -1),
                "alpha_ctrl": alpha_ctrl}

    def step_inputs(
        self,
        policies: list[Policy],
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> dict:
        """None: the model layer reads Ξ^DT and the flow at every step."""
        return {}

    def summary(self, policies: dict[str, Policy], q: np.ndarray) -> dict:
        """The learned gains of x, y, z against the closed-form Riccati solution of ẍ = a
        (:func:`riccati_double_integrator`): the largest relative error."""
        r = np.asarray(self.input_weight, dtype=float)
        worst = 0.0
        for pol in policies.values():
            for i in range(pol.policy_weights.shape[0]):
                for axis in range(3):
                    _, k = riccati_double_integrator(float(q[i]), float(r[axis]))
                    learned = -pol.policy_weights[i, axis, [axis, axis + 4]]
                    worst = max(worst, float(np.max(np.abs(learned - k) / k)))
        return {"irl.riccati_gain_rel_error_max": worst}



def _closed_loop_step(n_neurons: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """A control step of one vehicle: the acceleration command (:func:`casadi_vehicle_accel`),
    the model-layer thrust realising it (Ξ^DT ``theta_ctrl``, the estimated flow ``alpha_ctrl``),
    saturation and RK4 of eq (1) with the surface model (:func:`~dtrepro.control.base.
    closed_loop_step`)."""
    ctrl = casadi_vehicle_accel(n_auv, n_obstacles)
    idf = casadi_inverse_dynamics(n_neurons, 1)
    command = {name: ca.SX.sym(name, *ctrl.size_in(i)) for i, name in enumerate(ctrl.name_in())}
    accel, active = ctrl(*command.values())
    command["theta_ctrl"] = ca.SX.sym("theta_ctrl", N_THETA)
    command["alpha_ctrl"] = ca.SX.sym("alpha_ctrl", 5 * n_neurons)
    tau = idf(command["own"], accel, command["theta_ctrl"], command["alpha_ctrl"])
    return closed_loop_step("swarm_step", command, tau, active, n_neurons)


@lru_cache(maxsize=16)
def _compiled_step(n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """:func:`_closed_loop_step` compiled to C once per machine (:mod:`dtrepro.compiled`) and
    mapped over ``n_vehicles`` stacked vehicles, the inputs of :data:`SHARED_STEP_INPUTS`
    shared."""
    fn = compiled_build(_closed_loop_step, n_neurons, n_auv, n_obstacles)
    return mapped_step(fn, "swarm_step_map", SHARED_STEP_INPUTS, n_vehicles)


# --------------------------------------------------------------------------- IRL in the twin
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
    q_i: float, settings: AccelerationInput, data, w0: np.ndarray, interval_steps: int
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

