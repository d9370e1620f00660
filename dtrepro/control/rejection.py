"""Disturbance rejection for the conventional no-twin baseline (``no-dt-rejection``).

The paper's baseline without DT models (refs 8-15) has no disturbance rejection: with nominal
parameters and no flow estimate its learned policy holds a steady error in a current (0.06 m in
the pool) or, where the current is strong, limit-cycles at the thrust limits (3.5 m in the sea).
The paper says such controllers still accomplish the swarm task, so the baseline is also run with
what they have (``control.rejection.kind``), beside the learned policy, which is untouched:

- ``observer``: a disturbance observer on the measured body velocities. The lumped force the
  nominal model does not explain, d = M ν̇ − M f(x) − τ (f: eq 1's ν̇ at zero thrust under the
  nominal parameters and no current), is estimated from consecutive measurements, low-pass
  filtered with ``time_constant_s``, clipped to ``limit_N``, and −d̂ is added to the commanded
  thrust: the vehicle then behaves as the nominal model its policy was learned on.
- ``integral``: integral action on the measured formation and target error e_i = p_i^ref − p_i
  (p_i^ref of eq 10 from the received neighbours and, for the leader, the target): the force
  F_i = k_I ∫ e_i dt (norm clipped to ``limit_N``), in the body frame with the measured yaw.

Both read only the AUV's own measurements, the neighbours' received positions, the nominal
parameters and the applied thrust; neither reads the current or the true parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from dtrepro.control.geometry import SwarmGeometry, inertia_diagonal, reference_positions
from dtrepro.dynamics import rhs


class Rejection(Protocol):
    """A baseline's disturbance rejection: a thrust (N, 4) added to the command of each step."""

    def fresh(self) -> Rejection:
        """A copy at its initial state (one per run)."""
        ...

    def thrust(self, geometry: SwarmGeometry, own_x: np.ndarray, views_m: np.ndarray,
               theta: np.ndarray) -> np.ndarray:
        """The added thrust at this step (``own_x`` (N, 8) measured, ``views_m`` (N, N, 3) the
        AUVs' views, ``theta`` (N, nθ) the parameters the controller believes)."""
        ...

    def applied(self, tau: np.ndarray) -> None:
        """The thrust (N, 4) the AUVs applied over the step (after saturation)."""
        ...


def _body(force_inertial: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((force_inertial.shape[0], 4))
    out[:, 0] = c * force_inertial[:, 0] + s * force_inertial[:, 1]
    out[:, 1] = -s * force_inertial[:, 0] + c * force_inertial[:, 1]
    out[:, 2] = force_inertial[:, 2]
    return out


@dataclass
class IntegralAction:
    """F_i = k_I ∫ (p_i^ref − p_i) dt (module docstring): ``gain_N_per_m_s`` k_I, ``limit_N``
    the anti-windup clip of |F_i|, ``dt_s`` the control step, ``n_auv`` the AUVs."""

    gain_N_per_m_s: float
    limit_N: float
    dt_s: float
    n_auv: int
    force_N: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.force_N = np.zeros((self.n_auv, 3))

    def fresh(self) -> IntegralAction:
        return replace(self)  # __post_init__ sets the state to zero

    def thrust(self, geometry, own_x, views_m, theta) -> np.ndarray:
        error = reference_positions(geometry, views_m) - own_x[:, :3]
        f = self.force_N + self.gain_N_per_m_s * self.dt_s * error
        norm = np.linalg.norm(f, axis=1, keepdims=True)
        self.force_N = f * np.minimum(1.0, self.limit_N / np.maximum(norm, 1e-12))
        return _body(self.force_N, own_x[:, 3])

    def applied(self, tau: np.ndarray) -> None:
        """Integral action does not read the applied thrust."""


@dataclass
class DisturbanceObserver:
    """d̂ ← d̂ + (dt / T) (M (ν_k − ν_{k−1}) / dt − M f(x_{k−1}) − τ_{k−1} − d̂) (module
    docstring): ``time_constant_s`` T, ``limit_N`` the clip of each channel of d̂ (N, N·m),
    ``dt_s`` the control step, ``n_auv`` the AUVs."""

    time_constant_s: float
    limit_N: float
    dt_s: float
    n_auv: int
    estimate_N: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.estimate_N = np.zeros((self.n_auv, 4))
        self._previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._tau: np.ndarray | None = None

    def fresh(self) -> DisturbanceObserver:
        return replace(self)  # __post_init__ sets the state to zero

    def thrust(self, geometry, own_x, views_m, theta) -> np.ndarray:
        nu = own_x[:, 4:8]
        if self._previous is not None and self._tau is not None:
            nu_prev, free_prev, inertia = self._previous
            raw = inertia * ((nu - nu_prev) / self.dt_s - free_prev) - self._tau
            gain = min(1.0, self.dt_s / self.time_constant_s)
            self.estimate_N = np.clip(
                self.estimate_N + gain * (raw - self.estimate_N), -self.limit_N, self.limit_N
            )
        still = np.zeros((own_x.shape[0], 4))
        free = rhs(own_x, still, current=None, current_jacobian=None, theta=theta)[:, 4:]
        self._previous = (nu.copy(), free, inertia_diagonal(theta))
        return -self.estimate_N

    def applied(self, tau: np.ndarray) -> None:
        self._tau = np.array(tau, dtype=float)


def rejection_from_config(cfg, dt_s: float, n_auv: int) -> Rejection:
    """The ``control.rejection`` section's disturbance rejection for ``n_auv`` AUVs."""
    if cfg.kind == "integral":
        return IntegralAction(cfg.gain_N_per_m_s, cfg.limit_N, dt_s, n_auv)
    return DisturbanceObserver(cfg.time_constant_s, cfg.limit_N, dt_s, n_auv)
