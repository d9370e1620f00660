"""Controller pieces: model layer, local cost, barriers, IRL-learned gains vs Riccati."""

import numpy as np
import pytest

from dtrepro.control import (
    AccelerationInput,
    BarrierSettings,
    SwarmGeometry,
    auv_barrier_accel,
    casadi_inverse_dynamics,
    casadi_vehicle_accel,
    controller_parameters,
    cylinder_offsets,
    ground_velocity,
    inverse_dynamics,
    learn_policies,
    learned_state,
    obstacle_barrier_accel,
    reference_positions,
    riccati_double_integrator,
)
from dtrepro.dynamics import bluerov2_heavy, rhs, stack_theta
from dtrepro.flow import RBFField

ALPHA = np.array(
    [[0.5, 0, 0, 0, 2.0], [-0.3, 1, 2, -1, 1.5], [0.2, -1, 3, 0, 2.2], [0.1, 2, 1, -2, 1.8]]
)


def _states(n, rng):
    x = rng.normal(size=(n, 8)) * 0.3
    x[:, 2] -= 1.0
    return x


def test_inverse_dynamics_realises_the_acceleration():
    rng = np.random.default_rng(0)
    n = 6
    x = _states(n, rng)
    a = rng.normal(size=(n, 4)) * 0.2
    theta = stack_theta([bluerov2_heavy()] * n)
    field = RBFField(ALPHA)
    v, g = field.velocity_and_jacobian(x[:, :3])
    tau = inverse_dynamics(x, a, theta, v, g)
    xdot = rhs(x, tau, v, g, theta, surface=False)
    # realised inertial acceleration d/dt [J(ψ)ν] = J(ψ)(ν̇ + S(r)ν)
    psi, r = x[:, 3], x[:, 7]
    c, s = np.cos(psi), np.sin(psi)
    nud = xdot[:, 4:]
    ax = c * (nud[:, 0] - r * x[:, 5]) - s * (nud[:, 1] + r * x[:, 4])
    ay = s * (nud[:, 0] - r * x[:, 5]) + c * (nud[:, 1] + r * x[:, 4])
    np.testing.assert_allclose(np.stack([ax, ay, nud[:, 2], nud[:, 3]], 1), a, atol=1e-12)
    fn = casadi_inverse_dynamics(ALPHA.shape[0], n)
    tau_c = np.asarray(fn(x.T, a.T, theta.T, np.tile(ALPHA.reshape(-1, 1), (1, n)))).T
    np.testing.assert_allclose(tau_c, tau, atol=1e-10)


def test_ground_velocity_rotates_body_velocity():
    x = np.zeros((1, 8))
    x[0, 3] = np.pi / 2
    x[0, 4] = 1.0  # surge while facing +y
    np.testing.assert_allclose(ground_velocity(x)[0], [0.0, 1.0, 0.0, 0.0], atol=1e-15)


def test_reference_positions_minimise_the_local_cost():
    offsets = np.array([[0, 0, 0], [1.8, 0, 0], [-0.6, -0.5, -0.7], [2.4, -0.5, -0.7]])
    adj = ~np.eye(4, dtype=bool)
    geo = SwarmGeometry(
        offsets, adj, np.array([-0.9, 5.9, -0.1]), np.array([1.0, 0, 0, 0]), 0.5, 0.0
    )
    rng = np.random.default_rng(1)
    pos = rng.normal(size=(4, 3))
    view = np.broadcast_to(pos[None], (4, 4, 3))
    ref = reference_positions(geo, view)

    def cost(i, p):
        c = sum(
            0.5 * np.sum(((pos[j] - p) - (offsets[j] - offsets[i])) ** 2)
            for j in range(4)
            if j != i
        )
        return c + geo.beta[i] * np.sum((p - geo.target_m) ** 2)

    for i in range(4):
        base = cost(i, ref[i])
        for d in np.eye(3) * 1e-3:
            assert cost(i, ref[i] + d) > base and cost(i, ref[i] - d) > base
    # in formation at the target every reference is the AUV's own desired position
    desired = geo.target_m + offsets
    ref0 = reference_positions(geo, np.broadcast_to(desired[None], (4, 4, 3)))
    np.testing.assert_allclose(ref0, desired, atol=1e-12)


def _potential_field_settings() -> BarrierSettings:
    from dtrepro.config import ControlConfig, SafetyConfig

    control = ControlConfig(barrier={"kind": "potential_field"})
    return BarrierSettings.from_config(control, SafetyConfig())


SETTINGS = _potential_field_settings()  # the earlier reading; eq10 in tests/test_barriers.py


def test_auv_barrier_repels_only_in_range():
    pos = np.array([[0.0, 0, -1], [0.3, 0, -1], [3.0, 0, -1]])
    seen = np.broadcast_to(pos[None], (3, 3, 3))
    acc, active = auv_barrier_accel(seen, SETTINGS)
    assert acc[0, 0] < 0 < acc[1, 0]  # pushed apart along x
    np.testing.assert_allclose(acc[0], -acc[1])
    np.testing.assert_allclose(acc[2], 0.0)
    assert list(active) == [True, True, False]


def test_cylinder_offsets_and_obstacle_barrier():
    base = np.array([[0.0, 0.0, -1.0]])
    h, r = np.array([1.0]), np.array([0.15])
    pts = np.array([[0.5, 0.0, -0.5], [0.0, 0.0, 0.5], [0.05, 0.0, -0.5], [3.0, 0, -0.5]])
    vec, dist = cylinder_offsets(pts, base, h, r)
    np.testing.assert_allclose(dist[:, 0], [0.35, 0.5, -0.10, 2.85], atol=1e-12)
    goal = np.array([[0.0, 1.0, 0.0]] * 4)
    acc, active = obstacle_barrier_accel(pts, goal, base, h, r, 1.5, SETTINGS)
    assert acc[0, 0] > 0  # pushed away from the wall
    assert acc[0, 1] > 0  # tie-break towards the goal side
    assert acc[1, 2] > 0  # above the cap: pushed up
    assert not active[3] and np.all(acc[3] == 0)


def test_casadi_vehicle_accel_equals_the_numpy_controller():
    """The compiled step's controller is the numpy one: policy + AUV + obstacle barriers."""
    rng = np.random.default_rng(7)
    n, k = 5, 3
    offsets = rng.normal(size=(n, 3))
    adj = rng.random((n, n)) < 0.6
    adj = (adj | adj.T) & ~np.eye(n, dtype=bool)
    adj[0, 1] = adj[1, 0] = True
    beta = np.zeros(n)
    beta[0] = 1.0
    geo = SwarmGeometry(offsets, adj, np.array([0.5, 6.0, -0.3]), beta, 0.7, 0.4)
    weights = rng.normal(size=(n, 4, 8))
    base = np.array([[0.0, 0.0, -1.5], [0.3, 0.2, -1.0], [2.0, 1.0, -2.0]])
    height, radius = np.array([1.4, 0.8, 1.0]), np.array([0.15, 0.3, 0.2])
    fn = casadi_vehicle_accel(n, k)
    params = controller_parameters(geo.alpha_bar, 0.35, geo.desired_yaw_rad, 1.5, SETTINGS)
    n_active = 0
    for trial in range(20):
        own = rng.normal(size=(n, 8)) * 0.4
        own[:, 2] -= 1.0
        if trial == 0:
            own[0, :3] = [0.02, 0.0, -1.0]  # inside a cylinder
            own[1, :3] = [0.0, 0.0, -1.0]  # on its axis
            own[2, :3] = own[3, :3] + [0.1, 0.0, 0.0]  # two AUVs closer than R#
        view = np.broadcast_to(rng.normal(size=(n, 3))[None], (n, n, 3))
        sensed = np.broadcast_to(own[None, :, :3], (n, n, 3))
        ref = reference_positions(geo, view)
        expected = np.einsum("nij,nj->ni", weights, learned_state(own, ref, 0.4, 0.35))
        a_auv, act_auv = auv_barrier_accel(sensed, SETTINGS)
        a_obs, act_obs = obstacle_barrier_accel(
            own[:, :3], ref - own[:, :3], base, height, radius, 1.5, SETTINGS
        )
        expected[:, :3] += a_auv + a_obs
        for i in range(n):
            others = np.ones(n)
            others[i] = 0.0
            accel, active = fn(
                own[i],
                view[i].T,
                adj[i][None].astype(float),
                offsets.T,
                offsets[i],
                beta[i],
                geo.target_m,
                weights[i],
                sensed[i].T,
                others[None],
                base.T,
                height[None],
                radius[None],
                params,
            )
            np.testing.assert_allclose(
                np.asarray(accel).ravel(), expected[i], rtol=1e-12, atol=1e-12
            )
            assert bool(float(active)) == bool(act_auv[i] | act_obs[i])
            n_active += bool(float(active))
    assert n_active >= 3  # the barrier branches were exercised


def test_learned_gains_match_riccati():
    theta = stack_theta([bluerov2_heavy().with_neutral_buoyancy()] * 2)
    q = np.array([2.5, 1.5])
    r = np.array([0.5, 0.5, 0.5, 5.0])
    s = AccelerationInput(
        input_weight=r,
        yaw_weight=1.0,
        delta_V=0.3,
        delta_tau=0.4,
        rel_tol=1e-6,
        max_iterations=30,
        interval_s=0.5,
        rollouts=6,
        rollout_s=20,
        exploration_mps2=0.02,
        max_error_m=0.35,
        dt_s=0.05,
    )
    pol = learn_policies(q, theta, ALPHA, s, np.random.default_rng(0), np.zeros((2, 3)), 0.0)
    assert pol.converged.all()
    assert (pol.table1_iteration >= 0).all()
    for i in range(2):
        for axis in range(3):
            _, k = riccati_double_integrator(q[i], r[axis])
            learned = -pol.policy_weights[i, axis, [axis, axis + 4]]
            np.testing.assert_allclose(learned, k, rtol=0.01)
        _, k = riccati_double_integrator(1.0, r[3])
        np.testing.assert_allclose(-pol.policy_weights[i, 3, [3, 7]], k, rtol=0.02)


def test_riccati_closed_form():
    from scipy.linalg import solve_continuous_are

    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    p_ref = solve_continuous_are(a, b, np.diag([2.0, 0.0]), np.array([[3.0]]))
    p, k = riccati_double_integrator(2.0, 3.0)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10)
    np.testing.assert_allclose(k, (b.T @ p_ref / 3.0)[0], rtol=1e-10)


@pytest.mark.parametrize("n", [4, 64])
def test_inverse_dynamics_is_batched(n):
    rng = np.random.default_rng(n)
    x = _states(n, rng)
    a = rng.normal(size=(n, 4)) * 0.1
    theta = stack_theta([bluerov2_heavy()] * n)
    full = inverse_dynamics(x, a, theta, None, None)
    one = np.concatenate(
        [
            inverse_dynamics(x[k : k + 1], a[k : k + 1], theta[k : k + 1], None, None)
            for k in range(n)
        ]
    )
    np.testing.assert_allclose(full, one, atol=1e-12)


def test_barrier_and_irl_settings_come_from_the_config():
    from dtrepro.config import ControlConfig, SafetyConfig

    control = ControlConfig(k_ij=0.7, policy={"kind": "acceleration"},
                            barrier={"kind": "potential_field"})
    safety = SafetyConfig(min_separation_R_m=0.3)
    barrier = BarrierSettings.from_config(control, safety)
    assert (barrier.k_ij, barrier.k_o) == (0.7, control.k_o)
    assert barrier.min_separation_m == 0.3
    assert barrier.safe_distance_m == safety.safe_distance_rho_m
    assert barrier.gradient_cap == control.barrier.gradient_cap
    irl_settings = AccelerationInput.from_config(control, 0.05, np.full(4, 80.0))
    assert irl_settings.rel_tol == control.irl.rel_tol
    assert irl_settings.max_iterations == control.irl.max_iterations
    np.testing.assert_array_equal(irl_settings.input_weight, control.policy.input_weight_R)
    assert irl_settings.dt_s == 0.05
