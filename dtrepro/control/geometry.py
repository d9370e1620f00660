"""The controller's geometry and model-based layer (eq 1, eq 10), shared by both policy inputs.

* **Model-based layer.** The thrust that realises an inertial acceleration a = [p̈; ψ̈] under
  eq (1) with the *twin's* parameter set Ξ^DT and the *estimated* flow (:func:`inverse_dynamics`,
  :func:`casadi_inverse_dynamics`): a wrong mass or buoyancy in Ξ^DT means the realised
  acceleration differs from the commanded one, which is what the matching of eq (18)-(20)
  corrects.
* **Cost of eq (10), local form.** For AUV i with neighbours N_i held at their current positions,
  Σ_j ᾱ‖e_ij‖² + β‖e_1tar‖² = q_i ‖p_i − p_i^ref‖² + const, with q_i = ᾱ|N_i| + β_i and
  p_i^ref = (ᾱ Σ_j (p_j − γ_ij) + β_i p_t) / q_i (γ_ij = p_j − p_i) (:class:`SwarmGeometry`,
  :func:`reference_positions`, :func:`learned_state`).
* The ``params`` vector of the compiled controllers (:data:`CONTROLLER_PARAMETERS`).

Every function is vectorised over vehicles; the numpy and CasADi forms share one expression
(:mod:`dtrepro.backend`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dtrepro.backend import CASADI, NUMPY
from dtrepro.barriers import BarrierSettings
from dtrepro.dynamics import N_THETA, THETA_INDEX, casadi_rhs, rhs
from dtrepro.flow import rbf_velocity_casadi_function


# --------------------------------------------------------------------------- model-based layer
def inertia_diagonal(theta: np.ndarray) -> np.ndarray:
    """Diagonal of M = M_RB + M_A for parameter vectors θ (N, nθ) → (N, 4)."""
    th = np.atleast_2d(theta)
    m = th[:, THETA_INDEX["mass_kg"]]
    iz = th[:, THETA_INDEX["inertia_z_kg_m2"]]
    added = th[:, [THETA_INDEX[f"added_mass_{d}"] for d in "uvwr"]]
    return np.stack([m, m, m, iz], axis=1) + added


def ground_velocity_terms(ops, x: list) -> list:
    """[ẋ, ẏ, ż, ψ̇] = J(ψ) ν from the state components (numpy columns or CasADi scalars)."""
    c, s = ops.cos(x[3]), ops.sin(x[3])
    return [c * x[4] - s * x[5], s * x[4] + c * x[5], x[6], x[7]]


def ground_velocity(x: np.ndarray) -> np.ndarray:
    """Inertial velocity [ẋ, ẏ, ż, ψ̇] = J(ψ) ν for states (N, 8) → (N, 4)."""
    return np.stack(ground_velocity_terms(NUMPY, list(x.T)), axis=1)


def desired_body_rates(ops, x: list, accel: list) -> list:
    """ν̇_des = −S(r)ν + J(ψ)ᵀ a (one expression for numpy columns and CasADi scalars)."""
    psi, u, v, r = x[3], x[4], x[5], x[7]
    c, s = ops.cos(psi), ops.sin(psi)
    return [
        r * v + c * accel[0] + s * accel[1],
        -r * u - s * accel[0] + c * accel[1],
        accel[2],
        accel[3],
    ]


def inertia_columns(th: list) -> list:
    """diag(M) = [m + X_u̇, m + Y_v̇, m + Z_ẇ, I_z + N_ṙ] from the first components of θ (CasADi
    scalars or numpy columns)."""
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
    nu_dot = np.stack(desired_body_rates(NUMPY, list(x.T), list(accel.T)), axis=1)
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
    desired = desired_body_rates(CASADI, [x[k] for k in range(8)], [a[k] for k in range(4)])
    inertia = inertia_columns([th[k] for k in range(N_THETA)])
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


def wrap_angle(ops, a):
    """Angle wrapped to (−π, π] (the same as ``np.angle(np.exp(1j a))``)."""
    return ops.atan2(ops.sin(a), ops.cos(a))


def saturated_error(ops, ex, ey, ez, max_error_m: float):
    """Position error scaled down to norm ``max_error_m`` if it is longer."""
    norm = ops.sqrt(ex * ex + ey * ey + ez * ez)
    scale = ops.fmin(1.0, max_error_m / ops.fmax(norm, 1e-12))
    return ex * scale, ey * scale, ez * scale


def learned_state(
    x: np.ndarray, reference_m: np.ndarray, desired_yaw_rad: float, max_error_m: float
) -> np.ndarray:
    """X_i = [p − p_ref (saturated to ``max_error_m``), wrap(ψ − ψ_des), ṗ, r] (N, 8)."""
    err = saturated_error(NUMPY, *(x[:, :3] - reference_m).T, max_error_m)
    dpsi = wrap_angle(NUMPY, x[:, 3] - desired_yaw_rad)
    return np.concatenate([np.stack(err, axis=1), dpsi[:, None], ground_velocity(x)], axis=1)


CONTROLLER_PARAMETERS = (
    "alpha_bar",
    "max_error_m",
    "desired_yaw_rad",
    "sensing_radius_m",
    *BarrierSettings.__dataclass_fields__,
)
"""Order of the ``params`` input of :func:`dtrepro.control.acceleration.casadi_vehicle_accel`."""


def controller_parameters(
    alpha_bar: float,
    max_error_m: float,
    desired_yaw_rad: float,
    sensing_radius_m: float,
    barrier: BarrierSettings,
) -> np.ndarray:
    """The ``params`` vector of the compiled controllers (order: :data:`CONTROLLER_PARAMETERS`)."""
    fields = [getattr(barrier, name) for name in BarrierSettings.__dataclass_fields__]
    return np.array([alpha_bar, max_error_m, desired_yaw_rad, sensing_radius_m, *fields], float)

