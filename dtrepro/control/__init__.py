"""The swarm controller of eq (10)-(17), built on the generic IRL solver (:mod:`dtrepro.irl`).

Modules (docs/paper-mapping.md, "Controller"):

* :mod:`~dtrepro.control.geometry`: the local cost of eq (10) (:class:`SwarmGeometry`, p_i^ref,
  the learned state) and the model-based layer (inverse dynamics of eq 1 with the twin's Ξ^DT and
  the estimated flow);
* :mod:`~dtrepro.control.base`: the :class:`PolicyInput` protocol — what a policy input does:
  learn the policies in the twin (eq 11-17), give a group's thrust for its state, build the
  compiled closed-loop step and its bound constants — and the pieces its implementations share;
* :mod:`~dtrepro.control.thrust` (``control.policy.kind: thrust``, the paper's eq 11/17): the
  policy outputs τ_i = τ_ff + Ŵ_τ ϖ_τ(X), learned on the twin's 4-DOF model;
* :mod:`~dtrepro.control.acceleration` (``acceleration``): the policy outputs an inertial
  acceleration that the model layer turns into thrust;
* :mod:`~dtrepro.control.rejection`: the conventional no-twin baseline's disturbance rejection
  (``no-dt-rejection``: a disturbance observer or integral action beside the learned policy);
* the barriers of eq (10) live in :mod:`dtrepro.barriers` (re-exported here).

:data:`POLICY_INPUTS` maps each ``control.policy.kind`` value to its implementation;
:func:`policy_input_from_config` chooses it once from the config. Nothing here integrates the
plant or reads true parameters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dtrepro.barriers import (
    BarrierSettings,
    auv_barrier_accel,
    casadi_barrier_accel,
    cylinder_offsets,
    obstacle_barrier_accel,
)
from dtrepro.control.acceleration import (
    AccelerationInput,
    AccelerationPolicy,
    casadi_vehicle_accel,
    initial_policy_weights,
    riccati_double_integrator,
)
from dtrepro.control.base import Policy, PolicyInput, PolicyNotAdmissibleError
from dtrepro.control.geometry import (
    CONTROLLER_PARAMETERS,
    SwarmGeometry,
    casadi_inverse_dynamics,
    controller_parameters,
    ground_velocity,
    inertia_diagonal,
    inverse_dynamics,
    learned_state,
    reference_positions,
)
from dtrepro.control.rejection import (
    DisturbanceObserver,
    IntegralAction,
    Rejection,
    rejection_from_config,
)
from dtrepro.control.thrust import (
    ThrustBases,
    ThrustInput,
    ThrustPolicy,
    barrier_thrust,
    body_error_state,
    casadi_vehicle_thrust,
    hold_thrust,
    linearised_lqr_weights,
    twin_linearisation,
)

if TYPE_CHECKING:
    from dtrepro.config import ControlConfig

#: every ``control.policy.kind`` value and the :class:`PolicyInput` that implements it
POLICY_INPUTS: dict[str, type] = {cls.kind: cls for cls in (ThrustInput, AccelerationInput)}


def policy_input_from_config(
    control: ControlConfig, dt_s: float, thrust_limits: np.ndarray
) -> PolicyInput:
    """The policy input of the ``control`` section with its settings (``dt_s`` (s) the twin
    rollouts' step, ``thrust_limits`` the vehicle's: the thrust rollouts saturate like the
    plant)."""
    return POLICY_INPUTS[control.policy.kind].from_config(control, dt_s, thrust_limits)


def learn_policies(
    q: np.ndarray,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray | None,
    policy_input: PolicyInput,
    rng: np.random.Generator,
    anchor_m: np.ndarray,
    desired_yaw_rad: float,
) -> Policy:
    """Learn one policy per vehicle by off-policy IRL on twin rollouts (eq 11-17) with the policy
    input ``policy_input`` (:meth:`PolicyInput.learn`). ``flow_alpha`` None (or empty) means no
    current estimate (the no-twin baseline with nominal parameters)."""
    return policy_input.learn(q, twin_theta, flow_alpha, rng, anchor_m, desired_yaw_rad)


__all__ = [
    "CONTROLLER_PARAMETERS",
    "POLICY_INPUTS",
    "AccelerationInput",
    "DisturbanceObserver",
    "IntegralAction",
    "Rejection",
    "rejection_from_config",
    "AccelerationPolicy",
    "BarrierSettings",
    "Policy",
    "PolicyInput",
    "PolicyNotAdmissibleError",
    "SwarmGeometry",
    "ThrustBases",
    "ThrustInput",
    "ThrustPolicy",
    "auv_barrier_accel",
    "barrier_thrust",
    "body_error_state",
    "casadi_barrier_accel",
    "casadi_inverse_dynamics",
    "casadi_vehicle_accel",
    "casadi_vehicle_thrust",
    "controller_parameters",
    "cylinder_offsets",
    "ground_velocity",
    "hold_thrust",
    "inertia_diagonal",
    "initial_policy_weights",
    "inverse_dynamics",
    "learn_policies",
    "learned_state",
    "linearised_lqr_weights",
    "obstacle_barrier_accel",
    "policy_input_from_config",
    "reference_positions",
    "riccati_double_integrator",
    "twin_linearisation",
]
