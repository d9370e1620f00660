"""What every policy input of the controller does (:class:`PolicyInput`), and the pieces they share.

A policy input (``control.policy.kind``) says what the learned policy of eq (14) outputs: an
inertial acceleration turned into thrust by the model layer (:mod:`dtrepro.control.acceleration`)
or the thrust τ_i itself (:mod:`dtrepro.control.thrust`, eq 11/17). Each is one object, chosen
once from the config (:data:`dtrepro.control.POLICY_INPUTS`), that learns the policies in the twin
(eq 11-17), gives a group's thrust for its state (the numpy loop) and builds the compiled
closed-loop step with the constants bound into it (the compiled loop); the loop and the stage call
these methods and never ask which input they hold.

Shared here: the learned-policy record (:class:`Policy`), the saturated thrust + RK4 tail of the
compiled closed-loop step (:func:`closed_loop_step`, :func:`mapped_step`), the flow the twin
rollouts use without an estimate (:func:`flow_alpha_or_still`) and the learner's refusal
(:class:`PolicyNotAdmissibleError`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Protocol

import casadi as ca
import numpy as np

from dtrepro.dynamics import N_THETA, casadi_rk4_step
from dtrepro.flow import rbf_velocity_casadi

if TYPE_CHECKING:
    from dtrepro.control.geometry import SwarmGeometry
    from dtrepro.flow import FlowField


class PolicyNotAdmissibleError(RuntimeError):
    """A learned policy failed the admissibility test on the twin (a closed-loop rollout from one
    of the check starts did not settle with a finite cost): the policy iteration failed."""


class Policy(Protocol):
    """The learned weights of eq (14) for a group of N vehicles (both policy inputs).

    policy_weights : (N, 4, n_τ) actor weights Ŵ_τ; value_weights : (N, n_v) critic weights Ŵ_v;
    iterations, converged, table1_iteration : (N,) per vehicle (−1: Table 1's rule never met);
    history : per vehicle, the :class:`dtrepro.irl.IterationRecord` of every iteration.
    """

    policy_weights: np.ndarray
    value_weights: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    table1_iteration: np.ndarray
    history: tuple


class PolicyInput(Protocol):
    """One policy input of eq (14): its settings (SI units) and everything that depends on what
    the policy outputs.

    ``kind`` is its ``control.policy.kind`` value; ``basis_doc`` describes its state, value and
    policy bases for ``weights.json``.
    """

    kind: ClassVar[str]
    basis_doc: ClassVar[dict[str, str]]

    def learn(
        self,
        q: np.ndarray,
        twin_theta: np.ndarray,
        flow_alpha: np.ndarray | None,
        rng: np.random.Generator,
        anchor_m: np.ndarray,
        desired_yaw_rad: float,
    ) -> Policy:
        """One policy per vehicle by off-policy IRL on twin rollouts (eq 11-17): cost weights
        ``q`` (N,) of eq (10), the twins' parameters Ξ^DT ``twin_theta`` (N, nθ), the estimated
        RBF flow ``flow_alpha`` (P, 5) (None or empty: no current), the formation points
        ``anchor_m`` (N, 3) and the heading ψ_des (rad)."""
        ...

    def thrust(
        self,
        policy: Policy,
        own_x: np.ndarray,
        reference_m: np.ndarray,
        barrier_accel: np.ndarray,
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> np.ndarray:
        """Unsaturated thrust (N, 4) of a group (numpy): the learned policy at the controllers'
        states ``own_x`` (N, 8) about the references p_i^ref ``reference_m`` (N, 3), plus the
        barrier accelerations of eq (10) ``barrier_accel`` (N, 3), under the controllers'
        parameters ``theta`` (N, nθ) and the estimated flow."""
        ...

    def compiled_step(
        self, n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int
    ) -> ca.Function:
        """The compiled closed-loop step (:func:`closed_loop_step` with this input's command)
        mapped over ``n_vehicles`` stacked vehicles."""
        ...

    def step_constants(self, policies: list[Policy], alpha_ctrl: np.ndarray) -> dict:
        """This input's constants of the compiled step for the stacked groups ``policies``
        (``alpha_ctrl`` (5P, 1): the controllers' estimated flow)."""
        ...

    def step_inputs(
        self,
        policies: list[Policy],
        theta: np.ndarray,
        geometry: SwarmGeometry,
        estimated_flow: FlowField | None,
    ) -> dict:
        """Inputs of the compiled step that change only with the controllers' parameters
        ``theta`` (stacked, (G·N, nθ)) or with the formation points (``geometry``)."""
        ...

    def summary(self, policies: dict[str, Policy], q: np.ndarray) -> dict:
        """This input's checks of the learned policies for ``metrics.json``."""
        ...


def flow_alpha_or_still(flow_alpha: np.ndarray | None) -> np.ndarray:
    """The estimated RBF weights (P, 5), or one zero-weight neuron (no current) when None."""
    if flow_alpha is None or np.size(flow_alpha) == 0:
        return np.array([[0.0, 0.0, 0.0, 0.0, 1.0]])
    return np.asarray(flow_alpha, dtype=float).reshape(-1, 5)


def closed_loop_step(
    name: str, command: dict, tau_command: ca.SX, active: ca.SX, n_neurons: int
) -> ca.Function:
    """One control step of one vehicle as a CasADi function: the thrust command ``tau_command``
    (an expression of the symbols ``command``), saturated to ``limits``, and one RK4 step of
    eq (1) with the surface model of the vehicle in its own world (``x_true``, ``theta_true``,
    ``alpha_true``: a plant's true state, parameters and flow, or a twin's).

    Inputs: ``command``'s, then ``x_true``, ``theta_true``, ``alpha_true``, ``limits``, ``dt``,
    ``tau_bias`` (added to the command before saturation: the no-dt-integral baseline's integral
    thrust, zero otherwise);
    outputs ``tau`` (applied thrust), ``x_next`` and ``active`` (1 if a barrier acted).
    """
    step = casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=True)
    world = {
        "x_true": ca.SX.sym("x_true", 8),
        "theta_true": ca.SX.sym("theta_true", N_THETA),
        "alpha_true": ca.SX.sym("alpha_true", 5 * n_neurons),
        "limits": ca.SX.sym("limits", 4),
        "dt": ca.SX.sym("dt"),
        "tau_bias": ca.SX.sym("tau_bias", 4),
    }
    lim = world["limits"]
    tau = ca.fmin(ca.fmax(tau_command + world["tau_bias"], -lim), lim)
    nxt = step(world["x_true"], tau, world["dt"], world["theta_true"], world["alpha_true"])
    inputs = {**command, **world}
    return ca.Function(
        name, list(inputs.values()), [tau, nxt, active], list(inputs), ["tau", "x_next", "active"]
    )


def mapped_step(fn: ca.Function, name: str, shared: tuple[str, ...], n_vehicles: int):
    """``fn`` mapped over ``n_vehicles`` stacked vehicles (serial), the inputs named in
    ``shared`` common to all."""
    return fn.map(name, "serial", n_vehicles, [fn.index_in(s) for s in shared], [])
