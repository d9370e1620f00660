"""The closed loop: plant AUVs, sensors, windowed communication (eq 9), twins and controllers.

One fixed-step loop over time, vectorised over vehicles, writing into preallocated arrays and
returning an immutable :class:`SimResult`. It does no I/O and no plotting.

Per step (dt):
1. sensors measure the plant (position, depth, heading, ground velocity, yaw rate) with noise;
2. eq (9): in the first ``sync_s`` of every window T_w the AUVs exchange measured positions over the
   planned links (each directed message goes into the ledger); otherwise AUV i sees its
   neighbours' twins. In the ``no-dt`` variant there are no twins and every step is a sync step;
3. every AUV evaluates its learned policy on its local formation error, adds the barrier gradients
   (all AUVs and obstacles within sensing range), and turns the acceleration into thrust with the
   model layer (twin parameters, estimated flow); thrust saturates;
4. the twins do the same on their own states (the virtual swarm);
5. plant (true parameters, true flow, surface) and twins (Ξ^DT, estimated flow) are integrated;
6. at the end of each sync part the twins take a filtered correction towards the measurements and,
   when matching is on, their mass is matched (eq 18-20).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from dtrepro.compiled import BufferedFunction, compiled_build
from dtrepro.control import (
    BarrierSettings,
    LearnedPolicy,
    SwarmGeometry,
    auv_barrier_accel,
    casadi_inverse_dynamics,
    casadi_vehicle_accel,
    controller_parameters,
    ground_velocity,
    inverse_dynamics,
    learned_state,
    obstacle_barrier_accel,
    reference_positions,
)
from dtrepro.dynamics import N_THETA, THETA_INDEX, casadi_rk4_step, rk4_step, saturate_thrust
from dtrepro.energy import EnergyModel, message_energy_J
from dtrepro.flow import FlowField, rbf_velocity_casadi
from dtrepro.survey import SensorNoise
from dtrepro.twin import MatchingSettings, apply_phi, match_parameters

MASS = THETA_INDEX["mass_kg"]


@dataclass(frozen=True)
class Variant:
    """Which parts of the method run: twins, windowed exchange (eq 9), matching, the change."""

    name: str
    twins: bool
    windowed: bool
    matching: bool
    change: bool


VARIANTS = {
    "dt": Variant("dt", twins=True, windowed=True, matching=True, change=False),
    "no-dt": Variant("no-dt", twins=False, windowed=False, matching=False, change=False),
    "no-matching": Variant("no-matching", twins=True, windowed=True, matching=False, change=True),
    "matching": Variant("matching", twins=True, windowed=True, matching=True, change=True),
}


@dataclass(frozen=True)
class Obstacles:
    """Vertical cylinders: base centres (K, 3), heights (K,), radii (K,), drifting (K,) bool.

    A drifting cylinder moves with the true current at its mid-height centre and, when moored
    (finite ``tether_time_s``), relaxes back to its anchor: ṗ_o = v^c(p_o) − (p_o − anchor)/T.
    """

    base_m: np.ndarray
    height_m: np.ndarray
    radius_m: np.ndarray
    drifting: np.ndarray
    tether_time_s: np.ndarray | None = None  # (K,) s, inf = free drift

    @property
    def count(self) -> int:
        return int(self.base_m.shape[0])


@dataclass(frozen=True)
class MassChange:
    """At ``time_s`` the true mass of ``auvs`` (0-based) drops by ``fraction`` and their
    desired offsets become ``new_offsets_m`` (their new operating depth)."""

    time_s: float
    auvs: np.ndarray
    fraction: float
    new_offsets_m: np.ndarray


@dataclass(frozen=True)
class SimSetup:
    """Everything the loop needs (built from a config by the stage layer)."""

    dt_s: float
    horizon_s: float
    start_states: np.ndarray  # (N, 8)
    plant_theta: np.ndarray  # (N, nθ) true parameters Ξ
    twin_theta: np.ndarray  # (N, nθ) twin prior Ξ^DT
    true_flow: FlowField
    estimated_flow: FlowField | None
    estimated_alpha: np.ndarray | None
    geometry: SwarmGeometry
    links: np.ndarray  # (E, 2) planned topology, 0-based
    barrier: BarrierSettings
    obstacles: Obstacles
    sensing_radius_m: float
    noise: SensorNoise
    thrust_limits: np.ndarray
    window_s: float
    sync_s: float
    message_bits: float
    energy: EnergyModel
    max_error_m: float
    twin_sync_gain: float
    matching: MatchingSettings
    change: MassChange | None
    policy_auv: LearnedPolicy
    policy_twin: LearnedPolicy
    own_position: str = "measured"
    compiled_models: bool = True  # compiled CasADi step when both flows are RBF; False: numpy


@dataclass(frozen=True)
class SimResult:
    """Immutable trajectory of one run (SI units; AUV index 0-based in arrays).

    t (K+1,) s; x (K+1, N, 8) plant states; x_twin (K+1, N, 8) or None; tau, tau_twin (K, N, 4);
    obstacles_base_m (K+1, M, 3); ledger_* (L,) message table; matching_* per sync window;
    barrier_active (K, N) bool; sync (K,) bool.
    """

    variant: str
    t: np.ndarray
    x: np.ndarray
    x_twin: np.ndarray | None
    tau: np.ndarray
    tau_twin: np.ndarray | None
    obstacles_base_m: np.ndarray
    obstacles_height_m: np.ndarray
    obstacles_radius_m: np.ndarray
    links: np.ndarray
    offsets_m: np.ndarray  # (K+1, N, 3) desired offsets in force
    target_m: np.ndarray
    ledger_t: np.ndarray
    ledger_src: np.ndarray
    ledger_dst: np.ndarray
    ledger_bits: np.ndarray
    ledger_distance_m: np.ndarray
    ledger_energy_J: np.ndarray
    matching_t: np.ndarray
    matching_mass_kg: np.ndarray  # (W, N)
    matching_drag_factor: np.ndarray  # (W, N) drag factor relative to the prior damping
    matching_true_mass_kg: np.ndarray  # (W, N)
    matching_iterations: np.ndarray  # (W, N)
    matching_converged: np.ndarray  # (W, N)
    matching_change_detected: np.ndarray  # (W, N)
    barrier_active: np.ndarray
    position_meas: np.ndarray  # (K+1, N, 3) what the AUVs' own sensors gave
    yaw_meas: np.ndarray  # (K+1, N)
    sync: np.ndarray
    info: dict = field(default_factory=dict)


def _flow_fn(field: FlowField | None):
    if field is None:
        return None
    return lambda points, t: field.velocity_and_jacobian(points, t)


def _measure(x: np.ndarray, noise: SensorNoise, rng: np.random.Generator) -> np.ndarray:
    """Measured state (N, 8): noisy position, depth, yaw; body velocity from noisy ground speed."""
    n = x.shape[0]
    meas = np.empty_like(x)
    meas[:, 0:2] = x[:, 0:2] + noise.position_sigma_m * rng.standard_normal((n, 2))
    meas[:, 2] = x[:, 2] + noise.depth_sigma_m * rng.standard_normal(n)
    meas[:, 3] = x[:, 3] + noise.yaw_sigma_rad * rng.standard_normal(n)
    vel = ground_velocity(x)
    vel[:, :3] += noise.velocity_sigma_mps * rng.standard_normal((n, 3))
    vel[:, 3] += noise.yaw_rate_sigma_rad_s * rng.standard_normal(n)
    c, s = np.cos(meas[:, 3]), np.sin(meas[:, 3])
    meas[:, 4] = c * vel[:, 0] + s * vel[:, 1]
    meas[:, 5] = -s * vel[:, 0] + c * vel[:, 1]
    meas[:, 6] = vel[:, 2]
    meas[:, 7] = vel[:, 3]
    return meas


def _accel(
    setup: SimSetup,
    geometry: SwarmGeometry,
    policy: LearnedPolicy,
    own_state: np.ndarray,
    neighbour_view: np.ndarray,
    sensed_positions: np.ndarray,
    obstacle_base: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration command of a group from its view of the swarm: learned policy + barriers."""
    ref = reference_positions(geometry, neighbour_view)
    xl = learned_state(own_state, ref, geometry.desired_yaw_rad, setup.max_error_m)
    accel = policy.accel(xl)
    a_auv, act_auv = auv_barrier_accel(sensed_positions, setup.barrier)
    obs = setup.obstacles
    a_obs, act_obs = obstacle_barrier_accel(
        own_state[:, :3],
        ref - own_state[:, :3],
        obstacle_base,
        obs.height_m,
        obs.radius_m,
        setup.sensing_radius_m,
        setup.barrier,
    )
    accel[:, :3] += a_auv + a_obs
    return accel, act_auv | act_obs


class _Models:
    """Model layer and integrator for a stack of vehicles: plants (true flow) then twins.

    With RBF fields for both the truth and the estimate, the inverse dynamics of the controllers
    and one RK4 step of all vehicles are single calls of CasADi functions mapped over the stack
    (built from the same eq (1) / eq (2) expressions as the numpy path); otherwise the numpy
    functions are used.
    """

    def __init__(self, setup: SimSetup, n_plants: int, n_twins: int) -> None:
        self.n_plants, self.n_twins = n_plants, n_twins
        self.true_flow, self.est_flow = setup.true_flow, setup.estimated_flow
        self.dt = setup.dt_s
        total = n_plants + n_twins
        true_alpha = getattr(setup.true_flow, "alpha", None)
        est_alpha = setup.estimated_alpha
        self.compiled = setup.compiled_models and true_alpha is not None and est_alpha is not None
        if self.compiled:
            p = max(true_alpha.shape[0], est_alpha.shape[0])
            pad = lambda a: np.vstack([a, np.tile([0.0, 0.0, 0.0, 0.0, 1.0], (p - a.shape[0], 1))])  # noqa: E731
            t_col = pad(np.asarray(true_alpha)).reshape(-1, 1)
            e_col = pad(np.asarray(est_alpha)).reshape(-1, 1)
            n = n_plants
            obs = setup.obstacles
            n_obstacles = max(obs.count, 1)  # a far-away dummy when there is none
            self.step_fn = BufferedFunction(_compiled_step(p, total, n, n_obstacles))
            geometry = setup.geometry
            self.groups = total // n
            policies = [setup.policy_auv, setup.policy_twin][: self.groups]
            weights = np.concatenate([pol.policy_weights for pol in policies])  # (total, 4, 8)
            if obs.count:
                heights = np.asarray(obs.height_m, dtype=float)[None]
                radii = np.asarray(obs.radius_m, dtype=float)[None]
            else:
                heights, radii = np.ones((1, 1)), np.full((1, 1), 0.1)
            # inputs that never change are copied into the step's buffers once
            constants = {
                "adjacency": np.tile(geometry.adjacency.astype(float), (self.groups, 1)).ravel(),
                "beta": np.tile(geometry.beta, self.groups)[None],
                "policy_weights": weights.transpose(1, 0, 2).reshape(4, -1),
                "others": np.tile(1.0 - np.eye(n), (self.groups, 1)).ravel(),
                "obstacle_height": heights,
                "obstacle_radius": radii,
                "params": controller_parameters(
                    geometry.alpha_bar,
                    setup.max_error_m,
                    geometry.desired_yaw_rad,
                    setup.sensing_radius_m,
                    setup.barrier,
                ),
                "alpha_ctrl": e_col,
                "alpha_true": np.hstack(
                    [np.tile(t_col, (1, n_plants)), np.tile(e_col, (1, n_twins))]
                ),
                "limits": np.asarray(setup.thrust_limits, dtype=float),
                "dt": self.dt,
            }
            names = [self.step_fn.fn.name_in(i) for i in range(self.step_fn.fn.n_in())]
            for name, value in constants.items():
                self.step_fn.bind(names.index(name), value)
            self._geometry = None

    def _thrust(self, x: np.ndarray, accel: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """numpy path: controller thrust for the stacked states (estimated flow on every row)."""
        if self.est_flow is None:
            vc, jac = None, None
        else:
            vc, jac = self.est_flow.velocity_and_jacobian(x[:, :3], 0.0)
        return inverse_dynamics(x, accel, theta, vc, jac)

    def controlled_step(
        self,
        x_ctrl: np.ndarray,
        views_m: np.ndarray,
        sensed_m: np.ndarray,
        geometry: SwarmGeometry,
        obstacle_base_m: np.ndarray,
        theta_ctrl: np.ndarray,
        x_true: np.ndarray,
        theta_true: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Compiled models only: controller (learned policy + barriers), model-layer thrust,
        saturation and the RK4 step of every stacked vehicle in one call.

        ``x_ctrl`` (M, 8) the controllers' states, ``views_m`` / ``sensed_m`` (M, N, 3) what each
        controller sees of the AUVs (M = N plants, then N twins). Returns thrust (M, 4), next
        true states (M, 8) and whether a barrier acted (M,).
        """
        base = obstacle_base_m if obstacle_base_m.shape[0] else np.array([[1e6, 1e6, -1e6]])
        fresh = geometry is not self._geometry  # the desired offsets change with the geometry
        self._geometry = geometry
        tau, nxt, active = self.step_fn(
            x_ctrl.T,
            views_m.reshape(-1, 3).T,
            None,  # adjacency, bound
            geometry.offsets_m.T if fresh else None,
            np.tile(geometry.offsets_m, (self.groups, 1)).T if fresh else None,
            None,  # beta
            geometry.target_m if fresh else None,
            None,  # policy weights
            sensed_m.reshape(-1, 3).T,
            None,  # others
            base.T,
            None,  # obstacle heights
            None,  # obstacle radii
            None,  # controller parameters
            theta_ctrl.T,
            None,  # estimated α
            x_true.T,
            theta_true.T,
            None,  # α of each stacked vehicle's world
            None,  # thrust limits
            None,  # dt
        )
        return tau.T, nxt.T, active[0] > 0.5

    def advance(
        self,
        x_ctrl: np.ndarray,
        accel: np.ndarray,
        theta_ctrl: np.ndarray,
        x_true: np.ndarray,
        theta_true: np.ndarray,
        limits: np.ndarray,
        t: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """numpy path: saturated controller thrust and the next true state of every vehicle."""
        tau = saturate_thrust(self._thrust(x_ctrl, accel, theta_ctrl), limits)
        return tau, self._step(x_true, tau, theta_true, t)

    def _step(self, x: np.ndarray, tau: np.ndarray, theta: np.ndarray, t: float) -> np.ndarray:
        """numpy path: one RK4 step, plants in the true flow, twins in the estimated one."""
        n = self.n_plants
        out = np.empty_like(x)
        out[:n] = rk4_step(x[:n], tau[:n], self.dt, theta[:n], _flow_fn(self.true_flow), t=t)
        if self.n_twins:
            out[n:] = rk4_step(x[n:], tau[n:], self.dt, theta[n:], _flow_fn(self.est_flow), t=t)
        return out


_SHARED_STEP_INPUTS = (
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


@lru_cache(maxsize=16)
def _compiled_step(n_neurons: int, n_vehicles: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """:func:`_vehicle_step` compiled to C once per machine (:mod:`dtrepro.compiled`) and mapped
    over ``n_vehicles`` stacked vehicles. Inputs in :data:`_SHARED_STEP_INPUTS` are shared."""
    fn = compiled_build(_vehicle_step, n_neurons, n_auv, n_obstacles)
    shared = [fn.index_in(name) for name in _SHARED_STEP_INPUTS]
    return fn.map("swarm_step_map", "serial", n_vehicles, shared, [])


def _vehicle_step(n_neurons: int, n_auv: int, n_obstacles: int) -> ca.Function:
    """One CasADi function for a control step of one vehicle: controller
    (:func:`dtrepro.control.casadi_vehicle_accel`), model-layer thrust, saturation, RK4 of eq (1)
    with the surface model."""
    ctrl = casadi_vehicle_accel(n_auv, n_obstacles)
    idf = casadi_inverse_dynamics(n_neurons, 1)
    step = casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=True)
    names = list(ctrl.name_in())
    syms = [ca.SX.sym(name, *ctrl.size_in(i)) for i, name in enumerate(names)]
    accel, active = ctrl(*syms)
    extra = {
        "theta_ctrl": ca.SX.sym("theta_ctrl", N_THETA),
        "alpha_ctrl": ca.SX.sym("alpha_ctrl", 5 * n_neurons),
        "x_true": ca.SX.sym("x_true", 8),
        "theta_true": ca.SX.sym("theta_true", N_THETA),
        "alpha_true": ca.SX.sym("alpha_true", 5 * n_neurons),
        "limits": ca.SX.sym("limits", 4),
        "dt": ca.SX.sym("dt"),
    }
    lim = extra["limits"]
    tau = ca.fmin(ca.fmax(idf(syms[0], accel, extra["theta_ctrl"], extra["alpha_ctrl"]), -lim), lim)
    nxt = step(extra["x_true"], tau, extra["dt"], extra["theta_true"], extra["alpha_true"])
    names += list(extra)
    return ca.Function(
        "swarm_step",
        syms + list(extra.values()),
        [tau, nxt, active],
        names,
        ["tau", "x_next", "active"],
    )


def simulate(
    setup: SimSetup, variant: Variant, rng: np.random.Generator, progress=None
) -> SimResult:
    """Run one variant of the closed loop and return its trajectory."""
    dt = setup.dt_s
    k_steps = int(round(setup.horizon_s / dt))
    n = setup.start_states.shape[0]
    links = np.asarray(setup.links, dtype=int).reshape(-1, 2)
    directed = np.concatenate([links, links[:, ::-1]])  # (2E, 2) src, dst
    obs = setup.obstacles
    twins = variant.twins
    matching_on = variant.matching and twins
    change = setup.change if variant.change else None

    # ---- preallocated records
    t = dt * np.arange(k_steps + 1)
    xs = np.empty((k_steps + 1, n, 8))
    xs_twin = np.empty((k_steps + 1, n, 8)) if twins else None
    taus = np.empty((k_steps, n, 4))
    taus_twin = np.empty((k_steps, n, 4)) if twins else None
    obstacle_track = np.empty((k_steps + 1, obs.count, 3))
    offsets_track = np.empty((k_steps + 1, n, 3))
    barrier_active = np.zeros((k_steps, n), dtype=bool)
    phase = np.mod(t[:-1] + 1e-9, setup.window_s)
    sync = (phase < setup.sync_s - 1e-9) if variant.windowed else np.ones(k_steps, dtype=bool)
    n_sync = int(sync.sum())
    n_msg = n_sync * directed.shape[0]
    led_t = np.empty(n_msg)
    led_src = np.empty(n_msg, dtype=int)
    led_dst = np.empty(n_msg, dtype=int)
    led_d = np.empty(n_msg)
    sync_ends = np.flatnonzero(sync[:-1] & ~sync[1:]) + 1 if variant.windowed else np.array([], int)
    n_windows = sync_ends.size
    m_t = np.empty(n_windows)
    m_mass = np.empty((n_windows, n))
    m_drag = np.empty((n_windows, n))
    m_true = np.empty((n_windows, n))
    m_iter = np.zeros((n_windows, n), dtype=int)
    m_conv = np.zeros((n_windows, n), dtype=bool)
    m_flag = np.zeros((n_windows, n), dtype=bool)

    # ---- state
    x = np.array(setup.start_states, dtype=float)
    x_twin = x.copy() if twins else None
    plant_theta = np.array(setup.plant_theta, dtype=float)
    twin_theta = np.array(setup.twin_theta, dtype=float)
    geometry = setup.geometry
    base = np.array(obs.base_m, dtype=float)
    anchor = base.copy()
    models = _Models(setup, n, n if twins else 0)
    sync_meas: list[np.ndarray] = []
    sync_twin: list[np.ndarray] = []
    sync_tau: list[np.ndarray] = []
    sync_start_meas: np.ndarray | None = None
    changed = False
    prior_theta = np.array(setup.twin_theta, dtype=float)
    phi = np.stack([prior_theta[:, MASS], np.ones(n)], axis=1)
    q_acc = np.tile(np.diag(setup.matching.prior_weight_Q)[None], (n, 1, 1))
    msg = 0
    window = 0
    (meas_rng,) = rng.spawn(1)

    xs[0] = x
    pos_meas = np.empty((k_steps + 1, n, 3))
    yaw_meas = np.empty((k_steps + 1, n))
    if twins:
        xs_twin[0] = x_twin
    obstacle_track[0] = base
    offsets_track[0] = geometry.offsets_m
    tick = max(1, k_steps // 100)
    for k in range(k_steps):
        tk = t[k]
        if change is not None and not changed and tk >= change.time_s - 1e-9:
            plant_theta[change.auvs, MASS] *= 1.0 - change.fraction
            geometry = SwarmGeometry(
                change.new_offsets_m,
                geometry.adjacency,
                geometry.target_m,
                geometry.beta,
                geometry.alpha_bar,
                geometry.desired_yaw_rad,
            )
            changed = True
        meas = _measure(x, setup.noise, meas_rng)
        pos_meas[k] = meas[:, :3]
        yaw_meas[k] = meas[:, 3]
        in_sync = bool(sync[k])
        # --- AUV controllers: view of neighbours per eq (9)
        if in_sync or not twins:
            view_pos = meas[:, :3]
            own = meas
        else:
            view_pos = x_twin[:, :3]
            own = meas
            if setup.own_position == "twin":
                own = meas.copy()
                own[:, :3] = x_twin[:, :3]
        view = np.repeat(view_pos[None, :, :], n, axis=0)  # (i, j): j as i sees it
        sensed = _sensed_positions(meas[:, :3], setup.sensing_radius_m)
        if not models.compiled:
            accel, act = _accel(setup, geometry, setup.policy_auv, own, view, sensed, base)
            barrier_active[k] = act
        if in_sync and directed.size:
            sl = slice(msg, msg + directed.shape[0])
            led_t[sl] = tk
            led_src[sl] = directed[:, 0]
            led_dst[sl] = directed[:, 1]
            led_d[sl] = np.linalg.norm(x[directed[:, 0], :3] - x[directed[:, 1], :3], axis=1)
            msg += directed.shape[0]
        # --- twins: the virtual swarm on its own states (measured neighbours in the sync part)
        if twins:
            twin_view_pos = meas[:, :3] if in_sync else x_twin[:, :3]
            twin_view = np.repeat(twin_view_pos[None, :, :], n, axis=0)
            idx = np.arange(n)
            twin_view[idx, idx] = x_twin[:, :3]
            twin_sensed = np.repeat(x_twin[None, :, :3], n, axis=0)
            stack_x = np.concatenate([own, x_twin])
            stack_theta = np.concatenate([twin_theta, twin_theta])
        else:
            stack_x, stack_theta = own, twin_theta
        true_x = np.concatenate([x, x_twin]) if twins else x
        true_theta = np.concatenate([plant_theta, twin_theta]) if twins else plant_theta
        # controllers (learned policy + barriers), model-layer thrust (Ξ^DT, estimated flow),
        # saturation, and one RK4 step of plants (true parameters and flow, surface) and twins
        # (Ξ^DT, estimated flow)
        if models.compiled:
            views = np.concatenate([view, twin_view]) if twins else view
            seen = np.concatenate([sensed, twin_sensed]) if twins else sensed
            stack_tau, nxt, act_all = models.controlled_step(
                stack_x, views, seen, geometry, base, stack_theta, true_x, true_theta
            )
            barrier_active[k] = act_all[:n]
        else:
            stack_a = accel
            if twins:
                accel_twin, _ = _accel(
                    setup, geometry, setup.policy_twin, x_twin, twin_view, twin_sensed, base
                )
                stack_a = np.concatenate([accel, accel_twin])
            stack_tau, nxt = models.advance(
                stack_x, stack_a, stack_theta, true_x, true_theta, setup.thrust_limits, tk
            )
        tau = stack_tau[:n]
        taus[k] = tau
        if twins:
            tau_twin = stack_tau[n:]
            taus_twin[k] = tau_twin
            if in_sync:
                sync_meas.append(meas)
                sync_twin.append(x_twin.copy())
                sync_tau.append(tau)
                if sync_start_meas is None:
                    sync_start_meas = meas
            x_next, x_twin = nxt[:n], nxt[n:]
        else:
            x_next = nxt
        if obs.count:
            drift = obs.drifting
            if drift.any():
                mid = base[drift] + np.array([0.0, 0.0, 1.0]) * (0.5 * obs.height_m[drift])[:, None]
                vel = setup.true_flow.velocity(mid, tk)
                if obs.tether_time_s is not None:
                    vel = vel - (base[drift] - anchor[drift]) / obs.tether_time_s[drift, None]
                base[drift] += dt * vel
        x = x_next
        # --- end of a sync part: filtered twin correction and matching
        if twins and window < n_windows and k + 1 == sync_ends[window]:
            meas_arr = np.stack(sync_meas)
            twin_arr = np.stack(sync_twin)
            if matching_on and len(sync_tau) > 1:
                step, q_acc, flagged = _matching_window(
                    setup,
                    sync_start_meas,
                    np.stack(sync_tau)[:-1],
                    meas_arr[1:, :, :3],
                    prior_theta,
                    phi,
                    q_acc,
                )
                phi = step.phi
                twin_theta = apply_phi(prior_theta, phi)
                m_iter[window] = step.iterations
                m_conv[window] = step.converged
                m_flag[window] = flagged
            m_t[window] = t[k + 1]
            m_mass[window] = twin_theta[:, MASS]
            m_drag[window] = phi[:, 1]
            m_true[window] = plant_theta[:, MASS]
            gain = setup.twin_sync_gain
            correction = (meas_arr - twin_arr).mean(axis=0)
            correction[:, 3] = np.angle(np.exp(1j * correction[:, 3]))
            x_twin = x_twin + gain * correction
            sync_meas, sync_twin, sync_tau, sync_start_meas = [], [], [], None
            window += 1
        xs[k + 1] = x
        if twins:
            xs_twin[k + 1] = x_twin
        obstacle_track[k + 1] = base
        offsets_track[k + 1] = geometry.offsets_m
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"plant state became non-finite at t = {t[k + 1]:.2f} s")
        if progress is not None and (k + 1) % tick == 0:
            progress.advance(tick)

    last = _measure(x, setup.noise, meas_rng)
    pos_meas[k_steps], yaw_meas[k_steps] = last[:, :3], last[:, 3]
    energy = message_energy_J(setup.message_bits, led_d[:msg], setup.energy)
    return SimResult(
        variant=variant.name,
        t=t,
        x=xs,
        x_twin=xs_twin,
        tau=taus,
        tau_twin=taus_twin,
        obstacles_base_m=obstacle_track,
        obstacles_height_m=np.asarray(obs.height_m, dtype=float),
        obstacles_radius_m=np.asarray(obs.radius_m, dtype=float),
        links=links,
        offsets_m=offsets_track,
        target_m=np.asarray(setup.geometry.target_m, dtype=float),
        ledger_t=led_t[:msg],
        ledger_src=led_src[:msg],
        ledger_dst=led_dst[:msg],
        ledger_bits=np.full(msg, float(setup.message_bits)),
        ledger_distance_m=led_d[:msg],
        ledger_energy_J=energy,
        matching_t=m_t[:window],
        matching_mass_kg=m_mass[:window],
        matching_drag_factor=m_drag[:window],
        matching_true_mass_kg=m_true[:window],
        matching_iterations=m_iter[:window],
        matching_converged=m_conv[:window],
        matching_change_detected=m_flag[:window],
        barrier_active=barrier_active,
        position_meas=pos_meas,
        yaw_meas=yaw_meas,
        sync=sync,
        info={"barrier_mode": "gradient", "own_position": setup.own_position},
    )


def _matching_window(setup, x0_meas, tau, positions_meas, prior_theta, phi, q_acc):
    """One window of eq (18)-(20) with recursive information and a change test.

    Pass 1 fits the window with the small base prior Q0 only to test for a change: a parameter
    whose pass-1 estimate is inconsistent with the accumulated one (|Δφ_k| > ``change_sigma``
    standard deviations) has changed, and its accumulated information is dropped. Pass 2 solves
    with the (possibly reset) accumulated information as Q (recursive least squares); then
    Q ← forgetting · (Q + this window's information).
    """
    ms = setup.matching
    n = phi.shape[0]
    q0 = np.tile(np.diag(ms.prior_weight_Q)[None], (n, 1, 1))
    args = (x0_meas, tau, positions_meas, setup.dt_s, prior_theta, phi, setup.estimated_alpha, ms)
    first = match_parameters(*args, prior_weight=q0)
    info = first.information + 1e-12 * np.eye(2)[None]
    # the cost weighs each sample by w = μ·Δt (not 1/σ²), so an estimate's variance is
    # σ_n² · w · (information)⁻¹
    noise = max(setup.noise.position_sigma_m, setup.noise.depth_sigma_m, 1e-4)
    w = ms.mu * setup.dt_s
    var = w * (
        np.einsum("nii->ni", np.linalg.inv(info)) + np.einsum("nii->ni", np.linalg.inv(q_acc))
    )
    changed = np.abs(first.phi - phi) > ms.change_sigma * noise * np.sqrt(var)  # (N, 2)
    keep = ~changed
    q_use = (
        q_acc * (keep[:, :, None] & keep[:, None, :]) + q0 * changed[:, :, None] * np.eye(2)[None]
    )
    step = match_parameters(*args, prior_weight=q_use)
    new_q = ms.forgetting * (q_use + step.information)
    eye = np.eye(2)[None]
    new_q = np.maximum(new_q, q0) * eye + new_q * (1 - eye)
    return step, new_q, changed.any(axis=1)


def _sensed_positions(positions: np.ndarray, sensing_radius_m: float) -> np.ndarray:
    """(N, N, 3): AUV j as sensed by AUV i (its measured position); out of range → far away."""
    n = positions.shape[0]
    seen = np.repeat(positions[None, :, :], n, axis=0)  # np.broadcast_to costs ~8 µs a call
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    far = d > sensing_radius_m
    seen[far] = 1e6
    idx = np.arange(n)
    seen[idx, idx] = positions
    return seen
