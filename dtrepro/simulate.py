"""The closed loop: plant AUVs, sensors, windowed communication (eq 9), twins and controllers.

One fixed-step loop over time, vectorised over vehicles, writing into preallocated arrays and
returning an immutable :class:`SimResult`. It does no I/O and no plotting.

Per step (dt):
1. sensors measure the plant (position, depth, heading, ground velocity, yaw rate) with noise;
2. eq (9): in the first ``sync_s`` of every window T_w the AUVs exchange measured positions over the
   planned links (each directed message goes into the ledger); otherwise AUV i sees its
   neighbours' twins and its own twin's position (``comm.own_position.kind: twin``: the on-board
   copy of :class:`~dtrepro.twin.OwnPosition`). In the no-twin variants (``no-dt``, ``no-dt-model``,
   ``no-dt-rejection``) there are no twins and every step is a sync step. On the acoustic channel
   (``comm.channel.kind: acoustic``) the messages cross a shared TDMA medium and AUV i sees its
   copies of its neighbours, re-anchored by what it received (:mod:`dtrepro.exchange`);
3. every AUV evaluates its learned policy on its local formation error and adds the barrier
   gradients (all AUVs and obstacles within sensing range): under ``control.policy.kind:
   thrust`` the policy gives τ = τ_ff(Ξ^DT) + Ŵ_τ ϖ_τ(X) and the barrier accelerations become
   thrust with the twin's inertia; under ``acceleration`` the acceleration is turned into thrust
   by the model layer (twin parameters, estimated flow); ``no-dt-rejection`` adds its disturbance
   rejection's thrust (:mod:`dtrepro.control.rejection`); thrust saturates;
4. the twins do the same on their own states (the virtual swarm);
5. plant (true parameters, true flow, surface) and twins (Ξ^DT, estimated flow) are integrated;
6. at the end of each sync part the twins take a filtered correction towards the measurements and,
   when matching is on, their mass is matched (eq 18-20).

Named parts: :func:`_measure` (sensors), :class:`_Schedule` (the windows T_w), the exchange (eq 9:
views and the message ledger, :func:`dtrepro.exchange.make_exchange`), :class:`_Plant` (true states
and parameters, the mass change), :class:`dtrepro.twin.DigitalTwin` (the twins),
:class:`_DriftingObstacles`, :class:`SwarmModels` (controllers, model layer and integrator; numpy
or compiled, chosen once by :func:`swarm_models`) and :class:`_Record` (the preallocated
trajectory).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from dtrepro.barriers import PairTrackSettings
from dtrepro.compiled import BufferedFunction
from dtrepro.control import (
    BarrierSettings,
    Policy,
    PolicyInput,
    Rejection,
    SwarmGeometry,
    auv_barrier_accel,
    controller_parameters,
    ground_velocity,
    obstacle_barrier_accel,
    reference_positions,
)
from dtrepro.dynamics import THETA_INDEX, rk4_step, saturate_thrust
from dtrepro.energy import EnergyModel
from dtrepro.exchange import make_exchange
from dtrepro.flow import FlowField
from dtrepro.formation import formation_offsets
from dtrepro.survey import SensorNoise
from dtrepro.twin import DigitalTwin, MatchingSettings, OwnPosition, SyncReport, onboard_twins

if TYPE_CHECKING:
    from dtrepro.config import ChangeConfig, ChannelConfig, ObstacleConfig, SwarmConfig, SyncConfig

MASS = THETA_INDEX["mass_kg"]


@dataclass(frozen=True)
class Variant:
    """Which parts of the method run: twins, windowed exchange (eq 9), matching, the change, and
    the model knowledge of the controllers (``knowledge``):

    - ``"twin"``: the twin's parameter set Ξ^DT (matched when matching runs) and the estimated
      flow, policies learned on that twin model (the method, and ``no-dt-model``);
    - ``"nominal"``: the paper's no-DT baseline ("eliminate the DT models", refs 8-15): the
      vehicle's nominal (datasheet) parameters — the twins' prior Ξ^DT, never matched — no flow
      estimate (zero current), policies learned on that nominal model without current.

    ``rejects_disturbance``: the conventional baseline's disturbance rejection
    (:mod:`dtrepro.control.rejection`, ``control.rejection``); ``no-dt-rejection`` is ``no-dt``
    with it.

    ``readings`` says which config the variant runs under: ``"scenario"`` (the scenario's own
    reading switches) or ``"paper"`` (every controller and eq (9) switch at the paper's reading,
    :func:`dtrepro.readings.at_paper_reading`; the ``dt-literal`` variant, reported beside ``dt``
    wherever a scenario keeps an easier reading).

    The stage builds the :class:`SimSetup` of a variant's knowledge; the loop itself only reads
    ``twins``, ``windowed``, ``matching`` and ``change``.
    """

    name: str
    twins: bool
    windowed: bool
    matching: bool
    change: bool
    knowledge: str = "twin"
    readings: str = "scenario"
    rejects_disturbance: bool = False  # the baseline's disturbance rejection (no-dt-rejection)


VARIANTS = {
    "dt": Variant("dt", twins=True, windowed=True, matching=True, change=False),
    "dt-literal": Variant(
        "dt-literal", twins=True, windowed=True, matching=True, change=False, readings="paper"
    ),
    "no-dt": Variant(
        "no-dt", twins=False, windowed=False, matching=False, change=False, knowledge="nominal"
    ),
    "no-dt-model": Variant(
        "no-dt-model", twins=False, windowed=False, matching=False, change=False
    ),
    "no-dt-rejection": Variant(
        "no-dt-rejection", twins=False, windowed=False, matching=False, change=False,
        knowledge="nominal", rejects_disturbance=True,
    ),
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
    tether_time_s: np.ndarray | None  # (K,) s, inf = free drift; None: no tethers at all

    @classmethod
    def from_config(cls, obstacles: list[ObstacleConfig]) -> Obstacles:
        """The scenario's ``obstacles`` list (``tether_time_s: null`` = free drift, T = ∞)."""
        return cls(
            base_m=np.array([o.base_centre_m for o in obstacles], dtype=float).reshape(-1, 3),
            height_m=np.array([o.height_m for o in obstacles], dtype=float),
            radius_m=np.array([o.radius_m for o in obstacles], dtype=float),
            drifting=np.array([o.drifting for o in obstacles], dtype=bool),
            tether_time_s=np.array([o.tether_time_s or np.inf for o in obstacles], dtype=float),
        )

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

    @classmethod
    def from_config(cls, change: ChangeConfig, swarm: SwarmConfig) -> MassChange:
        """The ``change`` section: AUVs (1-based in the config) move to ``new_depth_m``."""
        new = formation_offsets(swarm.ring_offsets_m)
        auvs = np.asarray(change.auvs, dtype=int) - 1
        new[auvs, 2] = change.new_depth_m - swarm.target_m[2]
        return cls(change.time_s, auvs, change.mass_drop_fraction, new)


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
    pair_tracks: PairTrackSettings  # what the pair term of eq (10) reads (raw or filtered)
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
    policy_auv: Policy
    policy_twin: Policy
    policy_input: PolicyInput  # what the policies output (control.policy.kind): learns, commands
    rejection: Rejection  # the no-dt-rejection variant's disturbance rejection (control.rejection)
    own_position: str  # "measured" | "twin": AUV i's own position outside the sync part
    own_twin_input: str  # what AUV i's on-board copy of its twin integrates (twin.OwnPosition)
    channel: ChannelConfig  # comm.channel: the medium eq (9)'s messages cross
    sync: SyncConfig  # comm.sync: when the twins' AUVs transmit on the acoustic channel
    bit_rate_bps: float  # the channel's bit rate (energy.bit_rate_bps)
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
    own_position_m: np.ndarray  # (K, N, 3) the own position AUV i's controller used (eq 9)
    yaw_meas: np.ndarray  # (K+1, N)
    sync: np.ndarray
    info: dict = field(default_factory=dict)
    ledger_delivered: np.ndarray | None = None  # (L,) 1/0, acoustic channel only
    ledger_delay_s: np.ndarray | None = None  # (L,) arrival − send, NaN when lost
    ledger_stale: np.ndarray | None = None  # (L,) 1: the receiver's information was stale


# --------------------------------------------------------------------------- sensing
def _measure(x: np.ndarray, noise: SensorNoise, rng: np.random.Generator) -> np.ndarray:
    """Measured state (N, 8): noisy position, depth, yaw; body velocity from noisy ground speed.

    The 8N standard normals are drawn in one call, in the order of one draw per quantity
    (horizontal position (N, 2), depth, yaw, ground velocity (N, 3), yaw rate): the same numbers
    as separate draws, with one call instead of five."""
    n = x.shape[0]
    z = rng.standard_normal(8 * n)
    meas = np.empty_like(x)
    meas[:, 0:2] = x[:, 0:2] + noise.position_sigma_m * z[: 2 * n].reshape(n, 2)
    meas[:, 2] = x[:, 2] + noise.depth_sigma_m * z[2 * n : 3 * n]
    meas[:, 3] = x[:, 3] + noise.yaw_sigma_rad * z[3 * n : 4 * n]
    vel = ground_velocity(x)
    vel[:, :3] += noise.velocity_sigma_mps * z[4 * n : 7 * n].reshape(n, 3)
    vel[:, 3] += noise.yaw_rate_sigma_rad_s * z[7 * n :]
    c, s = np.cos(meas[:, 3]), np.sin(meas[:, 3])
    meas[:, 4] = c * vel[:, 0] + s * vel[:, 1]
    meas[:, 5] = -s * vel[:, 0] + c * vel[:, 1]
    meas[:, 6] = vel[:, 2]
    meas[:, 7] = vel[:, 3]
    return meas


# --------------------------------------------------------------------------- schedule (T_w)
@dataclass(frozen=True)
class _Schedule:
    """Time grid and the sync parts of the windows T_w: t (K+1,) s; sync (K,) whether step k is
    in a sync part (every step without the windowed exchange); sync_end (K,) whether a sync part
    ends after step k (only with the windowed exchange)."""

    t: np.ndarray
    sync: np.ndarray
    sync_end: np.ndarray

    @classmethod
    def build(cls, setup: SimSetup, windowed: bool) -> _Schedule:
        k_steps = int(round(setup.horizon_s / setup.dt_s))
        t = setup.dt_s * np.arange(k_steps + 1)
        phase = np.mod(t[:-1] + 1e-9, setup.window_s)
        sync = (phase < setup.sync_s - 1e-9) if windowed else np.ones(k_steps, dtype=bool)
        sync_end = np.zeros(k_steps, dtype=bool)
        if windowed:
            sync_end[np.flatnonzero(sync[:-1] & ~sync[1:])] = True
        return cls(t, sync, sync_end)

    @property
    def steps(self) -> int:
        return self.sync.size


# --------------------------------------------------------------------------- the world
class _Plant:
    """The real AUVs: states, true parameters Ξ, and the mission geometry in force (the mass
    change of the changing-environment experiment alters both)."""

    def __init__(self, setup: SimSetup, change: MassChange | None) -> None:
        self.state = np.array(setup.start_states, dtype=float)
        self.theta = np.array(setup.plant_theta, dtype=float)
        self.geometry = setup.geometry
        self._change = change

    def apply_change(self, t: float) -> None:
        """At the change time: the changed AUVs lose mass and get their new desired offsets."""
        change = self._change
        if change is None or t < change.time_s - 1e-9:
            return
        self.theta[change.auvs, MASS] *= 1.0 - change.fraction
        g = self.geometry
        self.geometry = SwarmGeometry(
            change.new_offsets_m, g.adjacency, g.target_m, g.beta, g.alpha_bar, g.desired_yaw_rad
        )
        self._change = None


class _DriftingObstacles:
    """Obstacle bases over time: a drifting cylinder moves with the true current at its mid-height
    centre and, moored, relaxes to its anchor: ṗ_o = v^c(p_o) − (p_o − anchor)/T (Euler, dt)."""

    def __init__(self, obstacles: Obstacles, true_flow: FlowField, dt_s: float) -> None:
        self.obstacles, self.true_flow, self.dt_s = obstacles, true_flow, dt_s
        self.base = np.array(obstacles.base_m, dtype=float)
        self.anchor = self.base.copy()

    def drift(self, t: float) -> None:
        obs = self.obstacles
        drift = obs.drifting
        if not obs.count or not drift.any():
            return
        base = self.base
        mid = base[drift] + np.array([0.0, 0.0, 1.0]) * (0.5 * obs.height_m[drift])[:, None]
        vel = self.true_flow.velocity(mid, t)
        if obs.tether_time_s is not None:
            vel = vel - (base[drift] - self.anchor[drift]) / obs.tether_time_s[drift, None]
        base[drift] += self.dt_s * vel


# --------------------------------------------------------------------------- the swarm model layer
class SwarmModels(Protocol):
    """Controllers, model layer and integrator of a stack of vehicles (N plants, then N twins).

    :meth:`step`: every controller's acceleration command (learned policy + barrier gradients,
    eq 10) from its view, the thrust realising it under the model (Ξ^DT of ``ctrl_theta``, the
    estimated flow), saturation, and one RK4 step of eq (1) of every stacked vehicle in its own
    world (plants: true parameters and flow, with the surface; twins: Ξ^DT, the estimated flow).
    ``thrust_bias`` (N, 4), when given, is added to the plants' commanded thrust before
    saturation (the no-dt-integral baseline's integral thrust).
    Returns thrust (M, 4), next states (M, 8) and whether a barrier acted (M,).
    """

    def step(
        self,
        ctrl_x: np.ndarray,
        views_m: np.ndarray,
        sensed_m: np.ndarray,
        geometry: SwarmGeometry,
        obstacle_base_m: np.ndarray,
        ctrl_theta: np.ndarray,
        true_x: np.ndarray,
        true_theta: np.ndarray,
        t: float,
        thrust_bias: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def swarm_models(setup: SimSetup, n_plants: int, n_twins: int) -> SwarmModels:
    """The one place the evaluation path is chosen: compiled CasADi (one call per step, built
    from the same eq (1) / eq (2) / eq (10) expressions) when both flows are RBF fields and
    ``setup.compiled_models``; the numpy functions otherwise. Both give the same numbers to
    rounding (tests/test_simulate.py)."""
    rbf = getattr(setup.true_flow, "alpha", None) is not None
    if setup.compiled_models and rbf and setup.estimated_alpha is not None:
        return CompiledSwarmModels(setup, n_plants, n_twins)
    return NumpySwarmModels(setup, n_plants, n_twins)


def _barrier_accel(
    setup: SimSetup,
    own_state: np.ndarray,
    reference_m: np.ndarray,
    sensed_positions: np.ndarray,
    obstacle_base: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Barrier gradients of eq (10) as inertial accelerations (N, 3) and whether any acted."""
    a_auv, act_auv = auv_barrier_accel(sensed_positions, setup.barrier)
    obs = setup.obstacles
    a_obs, act_obs = obstacle_barrier_accel(
        own_state[:, :3],
        reference_m - own_state[:, :3],
        obstacle_base,
        obs.height_m,
        obs.radius_m,
        setup.sensing_radius_m,
        setup.barrier,
    )
    return a_auv + a_obs, act_auv | act_obs


def _group_thrust(
    setup: SimSetup,
    geometry: SwarmGeometry,
    policy: Policy,
    own_state: np.ndarray,
    neighbour_view: np.ndarray,
    sensed_positions: np.ndarray,
    obstacle_base: np.ndarray,
    theta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Unsaturated thrust (N, 4) of a group and whether a barrier acted: the references p_i^ref
    from its view of the swarm, the barrier accelerations of eq (10), and the policy input's
    thrust (:meth:`dtrepro.control.PolicyInput.thrust`, Ξ^DT = ``theta``, the estimated flow)."""
    ref = reference_positions(geometry, neighbour_view)
    a_barrier, active = _barrier_accel(setup, own_state, ref, sensed_positions, obstacle_base)
    tau = setup.policy_input.thrust(
        policy, own_state, ref, a_barrier, theta, geometry, setup.estimated_flow
    )
    return tau, active


def _flow_fn(field: FlowField | None):
    if field is None:
        return None
    return lambda points, t: field.velocity_and_jacobian(points, t)


class NumpySwarmModels:
    """:class:`SwarmModels` on the numpy functions (any flow field)."""

    def __init__(self, setup: SimSetup, n_plants: int, n_twins: int) -> None:
        self.setup, self.n_plants, self.n_twins = setup, n_plants, n_twins
        self.policies = [setup.policy_auv, setup.policy_twin][: 1 + (n_twins > 0)]

    def step(
        self, ctrl_x, views_m, sensed_m, geometry, obstacle_base_m, ctrl_theta, true_x,
        true_theta, t, thrust_bias=None,
    ):
        """See :class:`SwarmModels`."""
        setup, n = self.setup, self.n_plants
        commands = []
        for g, policy in enumerate(self.policies):
            rows = slice(g * n, (g + 1) * n)
            commands.append(
                _group_thrust(
                    setup,
                    geometry,
                    policy,
                    ctrl_x[rows],
                    views_m[rows],
                    sensed_m[rows],
                    obstacle_base_m,
                    ctrl_theta[rows],
                )
            )
        thrust = np.concatenate([tau for tau, _ in commands])
        if thrust_bias is not None:
            thrust[:n] += thrust_bias
        active = np.concatenate([act for _, act in commands])
        est = setup.estimated_flow
        tau = saturate_thrust(thrust, setup.thrust_limits)
        x_next = np.empty_like(true_x)
        dt = setup.dt_s
        true_flow = _flow_fn(setup.true_flow)
        x_next[:n] = rk4_step(true_x[:n], tau[:n], dt, true_theta[:n], true_flow, t=t)
        if self.n_twins:
            x_next[n:] = rk4_step(true_x[n:], tau[n:], dt, true_theta[n:], _flow_fn(est), t=t)
        return tau, x_next, active


class CompiledSwarmModels:
    """:class:`SwarmModels` as one compiled CasADi call per step (the policy input's closed-loop
    step, :meth:`dtrepro.control.PolicyInput.compiled_step`, mapped over the stack), its inputs
    bound by name; inputs that never change are bound once, those that change only with the
    controllers' parameters or the formation points when they change."""

    def __init__(self, setup: SimSetup, n_plants: int, n_twins: int) -> None:
        n, total = n_plants, n_plants + n_twins
        true_alpha, est_alpha = setup.true_flow.alpha, setup.estimated_alpha
        p = max(true_alpha.shape[0], est_alpha.shape[0])
        pad = lambda a: np.vstack([a, np.tile([0.0, 0.0, 0.0, 0.0, 1.0], (p - a.shape[0], 1))])  # noqa: E731
        t_col = pad(np.asarray(true_alpha)).reshape(-1, 1)
        e_col = pad(np.asarray(est_alpha)).reshape(-1, 1)
        obs = setup.obstacles
        n_obstacles = max(obs.count, 1)  # a far-away dummy when there is none
        self.setup = setup
        self.policy_input = setup.policy_input
        self.step_fn = BufferedFunction(self.policy_input.compiled_step(p, total, n, n_obstacles))
        geometry = setup.geometry
        self.groups = total // n
        self.policies = [setup.policy_auv, setup.policy_twin][: self.groups]
        if obs.count:
            heights = np.asarray(obs.height_m, dtype=float)[None]
            radii = np.asarray(obs.radius_m, dtype=float)[None]
        else:
            heights, radii = np.ones((1, 1)), np.full((1, 1), 0.1)
        constants = {
            "adjacency": np.tile(geometry.adjacency.astype(float), (self.groups, 1)).ravel(),
            "beta": np.tile(geometry.beta, self.groups)[None],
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
            "alpha_true": np.hstack([np.tile(t_col, (1, n_plants)), np.tile(e_col, (1, n_twins))]),
            "limits": np.asarray(setup.thrust_limits, dtype=float),
            "dt": setup.dt_s,
            "tau_bias": np.zeros((4, total)),
            **self.policy_input.step_constants(self.policies, e_col),
        }
        for name, value in constants.items():
            self.step_fn.bind(name, value)
        self._geometry = None
        self._input_theta: np.ndarray | None = None

    def step(
        self, ctrl_x, views_m, sensed_m, geometry, obstacle_base_m, ctrl_theta, true_x,
        true_theta, t, thrust_bias=None,
    ):
        """See :class:`SwarmModels`."""
        base = obstacle_base_m if obstacle_base_m.shape[0] else np.array([[1e6, 1e6, -1e6]])
        inputs = {
            "own": ctrl_x.T,
            "view": views_m.reshape(-1, 3).T,
            "sensed": sensed_m.reshape(-1, 3).T,
            "obstacle_base": base.T,
            "theta_ctrl": ctrl_theta.T,
            "x_true": true_x.T,
            "theta_true": true_theta.T,
        }
        if thrust_bias is not None:
            bias = np.zeros((4, true_x.shape[0]))
            bias[:, : thrust_bias.shape[0]] = thrust_bias.T
            inputs["tau_bias"] = bias
        if geometry is not self._geometry:  # the desired offsets change with the geometry
            self._geometry = geometry
            inputs["offsets"] = geometry.offsets_m.T
            inputs["own_offset"] = np.tile(geometry.offsets_m, (self.groups, 1)).T
            inputs["target"] = geometry.target_m
        stale = self._input_theta is None or not np.array_equal(ctrl_theta, self._input_theta)
        if stale or "offsets" in inputs:
            # e.g. τ_ff: changes only with the twins' parameters (matching) or the formation points
            self._input_theta = np.array(ctrl_theta)
            inputs.update(self.policy_input.step_inputs(
                self.policies, ctrl_theta, geometry, self.setup.estimated_flow
            ))
        tau, nxt, active = self.step_fn(**inputs)
        return tau.T, nxt.T, active[0] > 0.5


# --------------------------------------------------------------------------- records
class _Record:
    """The preallocated arrays a run fills in, turned into a :class:`SimResult` at the end."""

    def __init__(self, schedule: _Schedule, n: int, n_obstacles: int, twins: bool) -> None:
        k1 = schedule.steps + 1
        self.x = np.empty((k1, n, 8))
        self.x_twin = np.empty((k1, n, 8)) if twins else None
        self.tau = np.empty((k1 - 1, n, 4))
        self.tau_twin = np.empty((k1 - 1, n, 4)) if twins else None
        self.obstacles_base_m = np.empty((k1, n_obstacles, 3))
        self.offsets_m = np.empty((k1, n, 3))
        self.barrier_active = np.zeros((k1 - 1, n), dtype=bool)
        self.position_meas = np.empty((k1, n, 3))
        self.own_position_m = np.empty((k1 - 1, n, 3))
        self.yaw_meas = np.empty((k1, n))
        w = int(schedule.sync_end.sum())
        self.matching_t = np.empty(w)
        self.matching_mass_kg = np.empty((w, n))
        self.matching_drag_factor = np.empty((w, n))
        self.matching_true_mass_kg = np.empty((w, n))
        self.matching_iterations = np.zeros((w, n), dtype=int)
        self.matching_converged = np.zeros((w, n), dtype=bool)
        self.matching_change_detected = np.zeros((w, n), dtype=bool)
        self.windows = 0

    def measurement(self, k: int, meas: np.ndarray) -> None:
        self.position_meas[k], self.yaw_meas[k] = meas[:, :3], meas[:, 3]

    def state(self, k: int, plant: _Plant, twin: DigitalTwin | None, base_m: np.ndarray) -> None:
        self.x[k] = plant.state
        if twin is not None:
            self.x_twin[k] = twin.state
        self.obstacles_base_m[k] = base_m
        self.offsets_m[k] = plant.geometry.offsets_m

    def control(self, k: int, own: np.ndarray, tau: np.ndarray, active: np.ndarray) -> None:
        n = self.tau.shape[1]
        self.own_position_m[k] = own[:n, :3]
        self.tau[k] = tau[:n]
        if self.tau_twin is not None:
            self.tau_twin[k] = tau[n:]
        self.barrier_active[k] = active[:n]

    def matching(self, t: float, report: SyncReport, true_mass_kg: np.ndarray) -> None:
        w = self.windows
        self.matching_t[w] = t
        self.matching_mass_kg[w] = report.mass_kg
        self.matching_drag_factor[w] = report.drag_factor
        self.matching_true_mass_kg[w] = true_mass_kg
        self.matching_iterations[w] = report.iterations
        self.matching_converged[w] = report.converged
        self.matching_change_detected[w] = report.change_detected
        self.windows += 1

    def result(self, **fields) -> SimResult:
        arrays = dict(vars(self))
        w = arrays.pop("windows")
        for name in [k for k in arrays if k.startswith("matching_")]:
            arrays[name] = arrays[name][:w]
        return SimResult(**arrays, **fields)


def _twins(setup: SimSetup) -> DigitalTwin:
    noise = setup.noise
    return DigitalTwin(
        setup.twin_theta,
        setup.start_states,
        setup.estimated_alpha,
        setup.matching,
        setup.dt_s,
        setup.twin_sync_gain,
        measurement_sigma_m=max(noise.position_sigma_m, noise.depth_sigma_m, 1e-4),
    )


def _onboard_twins(setup: SimSetup) -> OwnPosition:
    return onboard_twins(
        setup.own_twin_input,
        setup.start_states,
        setup.estimated_alpha,
        setup.dt_s,
        setup.twin_sync_gain,
    )


def _stacked(plants: np.ndarray, twins: np.ndarray | None) -> np.ndarray:
    return plants if twins is None else np.concatenate([plants, twins])


# --------------------------------------------------------------------------- the loop
def simulate(
    setup: SimSetup, variant: Variant, rng: np.random.Generator, progress=None
) -> SimResult:
    """Run one variant of the closed loop and return its trajectory (the steps of the module
    docstring; ``progress.advance`` is called about 100 times)."""
    schedule = _Schedule.build(setup, variant.windowed)
    n = setup.start_states.shape[0]
    (meas_rng,) = rng.spawn(1)  # first: the acoustic channel's stream is spawned after it
    plant = _Plant(setup, setup.change if variant.change else None)
    twin = _twins(setup) if variant.twins else None
    onboard = _onboard_twins(setup) if variant.twins else None
    prior_theta = np.array(setup.twin_theta, dtype=float)  # what controllers believe without twins
    exchange = make_exchange(setup, variant, int(schedule.sync.sum()), rng)
    obstacles = _DriftingObstacles(setup.obstacles, setup.true_flow, setup.dt_s)
    models = swarm_models(setup, n, n if twin is not None else 0)
    record = _Record(schedule, n, setup.obstacles.count, twins=twin is not None)
    rejection = setup.rejection.fresh() if variant.rejects_disturbance else None
    record.state(0, plant, twin, obstacles.base)
    tick = max(1, schedule.steps // 100)
    for k in range(schedule.steps):
        tk = schedule.t[k]
        plant.apply_change(tk)
        meas = _measure(plant.state, setup.noise, meas_rng)  # 1. sensors
        record.measurement(k, meas)
        in_sync = bool(schedule.sync[k])
        twin_state = None if twin is None else twin.state
        exchange.communicate(tk, meas, plant.state, in_sync, twin_state)  # 2. eq (9): messages
        own_twin = None if twin is None else onboard.position(twin_state)
        ctrl_x, views, sensed = exchange.views(meas, twin_state, in_sync, own_twin)
        believed = prior_theta if twin is None else twin.theta  # Ξ^DT
        bias = None  # no-dt-rejection: its observer's or integral's thrust
        if rejection is not None:
            bias = rejection.thrust(plant.geometry, ctrl_x, views, believed)
        # 3.-5. controllers, model-layer thrust, saturation, RK4 of plants and twins
        tau, nxt, active = models.step(
            ctrl_x,
            views,
            sensed,
            plant.geometry,
            obstacles.base,
            _stacked(believed, None if twin is None else believed),
            _stacked(plant.state, twin_state),
            _stacked(plant.theta, None if twin is None else twin.theta),
            tk,
            bias,  # no-dt-rejection: the baseline's disturbance rejection
        )
        record.control(k, ctrl_x, tau, active)
        if rejection is not None:
            rejection.applied(tau[:n])
        if twin is not None:
            onboard.step(twin.theta, meas, tau[:n], in_sync)
            exchange.twin_moved(twin.state, nxt[n:])
            twin.step(nxt[n:], meas if in_sync else None, tau[:n])
        obstacles.drift(tk)
        plant.state = nxt[:n]
        if twin is not None and schedule.sync_end[k]:  # 6. end of a sync part
            report = twin.end_sync_part(matching=variant.matching)
            onboard.end_sync_part()
            record.matching(schedule.t[k + 1], report, plant.theta[:, MASS])
        record.state(k + 1, plant, twin, obstacles.base)
        if not np.all(np.isfinite(plant.state)):
            t_next = schedule.t[k + 1]
            raise FloatingPointError(f"plant state became non-finite at t = {t_next:.2f} s")
        if progress is not None and (k + 1) % tick == 0:
            progress.advance(tick)
    record.measurement(schedule.steps, _measure(plant.state, setup.noise, meas_rng))
    obs = setup.obstacles
    return record.result(
        variant=variant.name,
        t=schedule.t,
        obstacles_height_m=np.asarray(obs.height_m, dtype=float),
        obstacles_radius_m=np.asarray(obs.radius_m, dtype=float),
        links=exchange.links,
        target_m=np.asarray(setup.geometry.target_m, dtype=float),
        **exchange.ledger(setup.message_bits, setup.energy),
        sync=schedule.sync,
        info={
            "barrier_mode": "gradient" if setup.barrier.enabled else "off",
            "barrier_form": "eq10" if setup.barrier.eq10 else "potential_field",
            "barrier_pair_input": "filtered" if setup.pair_tracks.filtered else "measured",
            "own_position": setup.own_position,
            "own_twin_input": setup.own_twin_input,
            **exchange.info(),
        },
    )
