"""The estimator's data: what the sensors gave during a survey, and a stand-in data source.

:class:`SurveyLog` is the *only* input of the flow estimator (eq 4-7, :mod:`dtrepro.estimation`):
measured positions (USBL/UWB x, y; depth sensor z), measured yaw (IMU), the thrust that was
applied, the initial velocity (vehicles start at rest) and the sample step. It holds no truth.

:func:`run_survey` produces such a log: the plant AUVs (eq 1 with the surface model) travel
through the work space under the TRUE current with simple guidance towards goal positions — a
saturated PD on the *measured* position with yaw held at its initial measured value. It is only a
stand-in data source; the swarm run's own first windows can replace it, because the estimator
consumes nothing but the log.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dtrepro import dynamics as dyn
from dtrepro.compiled import BufferedFunction, compiled_build
from dtrepro.config import SensorConfig, SurveyConfig
from dtrepro.flow import FlowField, rbf_velocity_casadi


@dataclass(frozen=True)
class SensorNoise:
    """White Gaussian measurement noise of the paper's sensor class (standard deviations).

    No defaults: the configuration's ``sensors`` section (:class:`dtrepro.config.SensorConfig`)
    is the one source, through :meth:`from_config`.

    Parameters
    ----------
    position_sigma_m : float
        Horizontal position (USBL/UWB) x and y (m).
    depth_sigma_m : float
        Depth sensor z (m).
    yaw_sigma_rad : float
        IMU yaw (rad).
    velocity_sigma_mps : float
        Ground velocity (DVL/IMU) per axis (m/s); used by the closed loop's own-state feedback.
    yaw_rate_sigma_rad_s : float
        Yaw rate (rad/s); closed loop only.
    """

    position_sigma_m: float
    depth_sigma_m: float
    yaw_sigma_rad: float
    velocity_sigma_mps: float
    yaw_rate_sigma_rad_s: float

    @classmethod
    def from_config(cls, sensors: SensorConfig) -> SensorNoise:
        """The noise of the ``sensors`` section (its angles in degrees, here in radians)."""
        return cls(
            position_sigma_m=sensors.position_sigma_m,
            depth_sigma_m=sensors.depth_sigma_m,
            yaw_sigma_rad=float(np.deg2rad(sensors.yaw_sigma_deg)),
            velocity_sigma_mps=sensors.velocity_sigma_mps,
            yaw_rate_sigma_rad_s=float(np.deg2rad(sensors.yaw_rate_sigma_deg_s)),
        )

    def __post_init__(self) -> None:
        for name in ("position_sigma_m", "depth_sigma_m", "yaw_sigma_rad", "velocity_sigma_mps",
                     "yaw_rate_sigma_rad_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0")


NO_NOISE = SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SurveyLog:
    """Sensor record of N vehicles over K steps of length dt.

    Parameters
    ----------
    t : ndarray, shape (K+1,)
        Sample times (s), uniform with step ``dt``.
    position_meas : ndarray, shape (K+1, N, 3)
        Measured positions (m), z up.
    yaw_meas : ndarray, shape (K+1, N)
        Measured yaw (rad).
    tau_applied : ndarray, shape (K, N, 4)
        Applied thrust (N, N, N, N·m), held over [t_k, t_k+1).
    initial_velocity : ndarray, shape (N, 4)
        Body velocity [u, v, w, r] at t_0 (m/s, rad/s); vehicles start at rest (zeros).
    dt : float
        Sample and hold step (s).
    """

    t: np.ndarray
    position_meas: np.ndarray
    yaw_meas: np.ndarray
    tau_applied: np.ndarray
    initial_velocity: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        for name in ("t", "position_meas", "yaw_meas", "tau_applied", "initial_velocity"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dt", float(self.dt))
        k1, n = self.position_meas.shape[:2]
        if self.t.shape != (k1,):
            raise ValueError(f"t must have shape ({k1},), got {self.t.shape}")
        if self.position_meas.shape != (k1, n, 3):
            raise ValueError("position_meas must have shape (K+1, N, 3)")
        if self.yaw_meas.shape != (k1, n):
            raise ValueError("yaw_meas must have shape (K+1, N)")
        if self.tau_applied.shape != (k1 - 1, n, 4):
            raise ValueError("tau_applied must have shape (K, N, 4)")
        if self.initial_velocity.shape != (n, 4):
            raise ValueError("initial_velocity must have shape (N, 4)")
        if not self.dt > 0 or k1 < 2:
            raise ValueError("need dt > 0 and at least one step")
        if not np.allclose(np.diff(self.t), self.dt, rtol=1e-9, atol=1e-12):
            raise ValueError("t must be uniformly spaced by dt")

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles N."""
        return int(self.position_meas.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of steps K."""
        return int(self.tau_applied.shape[0])

    @property
    def duration_s(self) -> float:
        """t_K − t_0 (s)."""
        return float(self.t[-1] - self.t[0])


@dataclass(frozen=True)
class GuidanceGains:
    """Gains of the survey's stand-in guidance (saturated inertial PD, yaw hold).

    The inertial force is F = k_d (v_cmd − v̂) with v_cmd = (k_p / k_d)(p_goal − p_meas), its
    horizontal part clipped to ``max_speed_mps`` in norm and its vertical part to
    ±``max_speed_mps`` (so depth is held while travelling), i.e. the PD
    F = k_p (p_goal − p_meas) − k_d v̂ while the command is not saturated; v̂ is a low-pass
    filtered finite difference of the measured positions.

    The first three are the configuration's (``flow.survey.guidance_*``,
    :class:`dtrepro.config.SurveyConfig`) and have no defaults here (:meth:`from_config`); the
    yaw hold and the filter are the library's own.

    Parameters
    ----------
    kp_n_per_m, kd_n_s_per_m : float
        Position PD gains on each inertial axis (N/m, N·s/m).
    max_speed_mps : float
        Saturation of the commanded speed (m/s): slow transits give the current time to act.
    kp_yaw_nm_per_rad, kd_yaw_nm_s_per_rad : float
        Yaw-hold PD gains (N·m/rad, N·m·s/rad).
    velocity_filter_s : float
        Time constant of the first-order filter on finite-differenced measurements that gives
        the D term its velocity (s).
    """

    kp_n_per_m: float
    kd_n_s_per_m: float
    max_speed_mps: float
    kp_yaw_nm_per_rad: float = 4.0
    kd_yaw_nm_s_per_rad: float = 1.0
    velocity_filter_s: float = 0.5

    @classmethod
    def from_config(cls, survey: SurveyConfig) -> GuidanceGains:
        """The gains of the ``flow.survey`` section."""
        return cls(
            kp_n_per_m=survey.guidance_kp_n_per_m,
            kd_n_s_per_m=survey.guidance_kd_n_s_per_m,
            max_speed_mps=survey.guidance_max_speed_mps,
        )

    def thrust(self, goal: np.ndarray, p_meas: np.ndarray, yaw_meas: np.ndarray,
               yaw_ref: np.ndarray, velocity: np.ndarray, yaw_rate: np.ndarray) -> np.ndarray:
        """Body thrust τ (N, 4) of the saturated inertial PD and the yaw hold (unsaturated).

        ``goal``, ``p_meas`` and ``velocity`` (the filtered inertial velocity estimate) are
        (N, 3); ``yaw_meas``, ``yaw_ref`` and ``yaw_rate`` (N,). The inertial force is rotated
        into the body frame with the measured yaw: τ_uv = R_z(ψ_meas)ᵀ F_xy.
        """
        v_cmd = (self.kp_n_per_m / self.kd_n_s_per_m) * (goal - p_meas)
        speed = np.linalg.norm(v_cmd[:, 0:2], axis=1, keepdims=True)
        v_cmd[:, 0:2] *= np.minimum(1.0, self.max_speed_mps / np.maximum(speed, 1e-12))
        v_cmd[:, 2] = np.clip(v_cmd[:, 2], -self.max_speed_mps, self.max_speed_mps)
        force = self.kd_n_s_per_m * (v_cmd - velocity)
        c, s = np.cos(yaw_meas), np.sin(yaw_meas)
        tau = np.empty((p_meas.shape[0], 4))
        tau[:, 0] = c * force[:, 0] + s * force[:, 1]  # R_z(ψ_meas)ᵀ F
        tau[:, 1] = -s * force[:, 0] + c * force[:, 1]
        tau[:, 2] = force[:, 2]
        tau[:, 3] = (-self.kp_yaw_nm_per_rad * _wrap(yaw_meas - yaw_ref)
                     - self.kd_yaw_nm_s_per_rad * yaw_rate)
        return tau


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@lru_cache(maxsize=8)
def _compiled_plant_step(n_neurons: int, n_vehicles: int) -> BufferedFunction:
    """RK4 step of eq (1) with the surface model in an RBF current, compiled (one library per
    machine, :mod:`dtrepro.compiled`) and mapped over the vehicles (dt and α shared)."""
    step = compiled_build(_plant_step, n_neurons)
    return BufferedFunction(step.map("survey_step", "serial", n_vehicles, [2, 4], []))


def _plant_step(n_neurons: int) -> ca.Function:
    return dyn.casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=True)


def run_survey(
    plant_theta: np.ndarray,
    true_field: FlowField,
    start_positions: np.ndarray,
    goal_positions: np.ndarray,
    duration_s: float,
    dt: float,
    noise: SensorNoise,
    rng: np.random.Generator,
    thrust_limits: Sequence[float] | np.ndarray,
    start_yaw: float | np.ndarray = 0.0,
    *,
    gains: GuidanceGains,
    compiled: bool = True,
) -> SurveyLog:
    """Simulate the plant AUVs under the true current and record what the sensors give.

    Parameters
    ----------
    plant_theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        Plant parameters (eq 1), see :data:`dtrepro.dynamics.THETA_NAMES`.
    true_field : FlowField
        The true current (read here, by the simulated world; never by the estimator).
    start_positions : ndarray, shape (N, 3)
        Start positions (at rest) (m).
    goal_positions : ndarray, shape (N, 3) or (K, N, 3)
        Goal positions (m): one per vehicle, or one per vehicle and step (a plan's carrot,
        :mod:`dtrepro.survey_plan`).
    duration_s, dt : float
        Survey length and step (s); the plant is integrated with RK4 (surface model on) and τ is
        held over each step.
    noise : SensorNoise
        Measurement noise: x, y with ``position_sigma_m``, z with ``depth_sigma_m``, yaw with
        ``yaw_sigma_rad``.
    rng : numpy.random.Generator
        Source of the measurement noise.
    thrust_limits : sequence of 4 float
        Saturation of (τ_u, τ_v, τ_w, τ_r) (N, N, N, N·m).
    start_yaw : float or ndarray (N,)
        Initial yaw (rad), held by the guidance.
    gains : GuidanceGains
        Guidance gains (:meth:`GuidanceGains.from_config`).
    compiled : bool
        For an RBF truth, integrate with the compiled CasADi step (the same eq (1) expression;
        equal to the numpy path to rounding); otherwise, or if False, with :func:`rk4_step`.

    Returns
    -------
    SurveyLog
        Measurements at the K+1 sample times, the applied thrust and the zero initial velocity.
    """
    start = np.asarray(start_positions, dtype=float)
    goal = np.asarray(goal_positions, dtype=float)
    n = start.shape[0]
    n_steps = int(round(duration_s / dt))
    if start.shape != (n, 3) or goal.shape not in ((n, 3), (n_steps, n, 3)):
        raise ValueError("start_positions must have shape (N, 3) and goal_positions (N, 3) or "
                         "(K, N, 3)")
    if n_steps < 1:
        raise ValueError("duration_s must cover at least one step")
    theta = np.asarray(plant_theta, dtype=float)
    limits = np.asarray(thrust_limits, dtype=float)
    sigma_p = np.array([noise.position_sigma_m, noise.position_sigma_m, noise.depth_sigma_m])

    x = np.zeros((n, dyn.N_STATE))
    x[:, 0:3] = start
    x[:, 3] = np.broadcast_to(np.asarray(start_yaw, dtype=float), (n,))

    def measure(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = state[:, 0:3] + rng.standard_normal((n, 3)) * sigma_p
        yaw = _wrap(state[:, 3] + rng.standard_normal(n) * noise.yaw_sigma_rad)
        return p, yaw

    def flow_fn(points: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        return true_field.velocity_and_jacobian(points, t)

    true_alpha = getattr(true_field, "alpha", None)
    stepper = None
    if compiled and true_alpha is not None:
        stepper = _compiled_plant_step(int(np.shape(true_alpha)[0]), n)
        alpha_col = np.asarray(true_alpha, dtype=float).reshape(-1)
        theta_cols = np.broadcast_to(theta, (n, dyn.N_THETA)).T

    positions = np.empty((n_steps + 1, n, 3))
    yaws = np.empty((n_steps + 1, n))
    taus = np.empty((n_steps, n, 4))
    positions[0], yaws[0] = measure(x)
    yaw_ref = yaws[0].copy()
    vel_est = np.zeros((n, 3))
    rate_est = np.zeros(n)
    blend = dt / (gains.velocity_filter_s + dt)
    for k in range(n_steps):
        p_m, yaw_m = positions[k], yaws[k]
        if k > 0:
            vel_est += blend * ((p_m - positions[k - 1]) / dt - vel_est)
            rate_est += blend * (_wrap(yaw_m - yaws[k - 1]) / dt - rate_est)
        tau = dyn.saturate_thrust(
            gains.thrust(goal if goal.ndim == 2 else goal[k], p_m, yaw_m, yaw_ref, vel_est,
                         rate_est), limits)
        taus[k] = tau
        if stepper is None:
            x = dyn.rk4_step(x, tau, dt, theta, flow_fn, t=k * dt, surface=True)
        else:
            x = stepper(x.T, tau.T, dt, theta_cols, alpha_col)[0].T
        positions[k + 1], yaws[k + 1] = measure(x)
    return SurveyLog(
        t=np.arange(n_steps + 1) * dt,
        position_meas=positions,
        yaw_meas=yaws,
        tau_applied=taus,
        initial_velocity=np.zeros((n, 4)),
        dt=dt,
    )
