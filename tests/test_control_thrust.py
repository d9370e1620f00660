"""The thrust-level learned policy (control.policy.kind: thrust): bases, hold thrust, barrier
conversion, the learning checks and a known answer (LQR of the linearised linear-damping twin)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from dtrepro import irl
from dtrepro.config import ControlConfig
from dtrepro.control import (
    PolicyNotAdmissibleError,
    ThrustInput,
    barrier_thrust,
    body_error_state,
    hold_thrust,
    inertia_diagonal,
    learn_policies,
    linearised_lqr_weights,
    twin_linearisation,
)
from dtrepro.control.thrust import (
    _check_admissible,
    _drag_excess,
    _thrust_policy_features,
    _thrust_value_features,
)
from dtrepro.dynamics import THETA_INDEX, bluerov2_heavy, rhs, stack_theta
from dtrepro.flow import RBFField

ALPHA = np.array([[0.4, -1.0, 0.5, -0.5, 1.5], [-0.2, 1.0, -0.5, -0.5, 2.0]])
LIMITS = np.array([80.0, 80.0, 80.0, 10.0])


def _settings(**overrides) -> ThrustInput:
    return replace(ThrustInput.from_config(ControlConfig(), 0.05, LIMITS), **overrides)


def test_drag_features_are_the_gradients_of_the_value_terms():
    rng = np.random.default_rng(1)
    current = np.array([0.1, -0.05, 0.02])
    x = np.concatenate([rng.normal(size=(50, 4)) * 0.2, rng.uniform(-0.3, 0.3, (50, 4))], axis=1)
    h, g, g2 = _drag_excess(x, current, 0.4)
    eps = 1e-6
    step = np.zeros(8)
    step[4:] = eps
    hp, gp, _ = _drag_excess(x + step, current, 0.4)
    hm, gm, _ = _drag_excess(x - step, current, 0.4)
    np.testing.assert_allclose((hp - hm) / (2 * eps), g, atol=1e-8)
    np.testing.assert_allclose((gp - gm) / (2 * eps), g2, atol=1e-6)
    # beyond second order about rest: h, h' vanish at ν = 0, e_ψ = 0
    h0, g0, _ = _drag_excess(np.zeros((1, 8)), current, 0.4)
    np.testing.assert_allclose(h0, 0.0, atol=1e-15)
    np.testing.assert_allclose(g0, 0.0, atol=1e-15)
    value = _thrust_value_features(x, current, 0.4)
    policy = _thrust_policy_features(x, current, 0.4)
    assert value.shape == (50, 44) and policy.shape == (50, 16)
    # the policy features are the ν-gradients of the non-quadratic value features
    np.testing.assert_allclose(policy[:, 8:12], g)
    np.testing.assert_allclose(policy[:, 12:16], x[:, :4] * g2)


def test_body_error_state_rotates_and_saturates():
    x = np.zeros((2, 8))
    x[:, 3] = [np.pi / 2, 0.0]
    x[:, :3] = [[0.0, 0.2, 0.0], [3.0, 4.0, 0.0]]
    xl = body_error_state(x, np.zeros((2, 3)), 0.0, 0.5)
    np.testing.assert_allclose(xl[0, :3], [0.2, 0.0, 0.0], atol=1e-12)  # body surge error
    np.testing.assert_allclose(xl[1, :3], [0.3, 0.4, 0.0], atol=1e-12)  # norm 5 m → 0.5 m
    np.testing.assert_allclose(xl[0, 3], np.pi / 2)


def test_hold_thrust_keeps_the_twin_at_rest_in_the_current():
    theta = stack_theta([bluerov2_heavy(), bluerov2_heavy().with_neutral_buoyancy()])
    anchor = np.array([[0.5, 0.2, -1.0], [0.5, 0.2, -1.0]])
    field = RBFField(ALPHA)
    vc, jac = field.velocity_and_jacobian(anchor, 0.0)
    assert np.linalg.norm(vc, axis=1).min() > 1e-3  # a real current to hold against
    tau = hold_thrust(anchor, 0.3, theta, vc, jac)
    rest = np.concatenate([anchor, np.full((2, 1), 0.3), np.zeros((2, 4))], axis=1)
    np.testing.assert_allclose(rhs(rest, tau, vc, jac, theta)[:, 4:], 0.0, atol=1e-12)
    # the sinking BlueROV2 needs W − B = 0.982 N more upward hold thrust than the trimmed one
    assert tau[0, 2] - tau[1, 2] == pytest.approx(0.982, abs=1e-3)


def test_barrier_thrust_is_inertia_times_the_body_acceleration():
    theta = stack_theta([bluerov2_heavy()])
    x = np.zeros((1, 8))
    x[0, 3] = np.pi / 2  # facing +y: an inertial +y push is body surge
    tau = barrier_thrust(x, np.array([[0.0, 0.1, 0.2]]), theta)
    m = inertia_diagonal(theta)[0]
    np.testing.assert_allclose(tau[0], [0.1 * m[0], 0.0, 0.2 * m[2], 0.0], atol=1e-12)


def test_admissibility_check_raises_on_a_policy_that_does_not_settle():
    start = np.tile([0.3, 0.0, 0.0, 0.2, 0, 0, 0, 0], (3, 1))
    settled = start * 0.01
    _check_admissible(np.ones(3), start, settled, np.zeros(3, int))  # no error
    drifted = settled.copy()
    drifted[1, 2] = 0.4
    with pytest.raises(PolicyNotAdmissibleError, match="vehicle 1"):
        _check_admissible(np.ones(3), start, drifted, np.zeros(3, int))
    with pytest.raises(PolicyNotAdmissibleError):
        _check_admissible(np.array([1.0, np.inf, 1.0]), start, settled, np.zeros(3, int))


def test_thrust_policy_learns_and_passes_its_checks_in_a_current():
    theta = stack_theta([bluerov2_heavy().with_neutral_buoyancy()] * 2)
    anchor = np.array([[0.5, 0.2, -1.0], [-0.4, 0.1, -0.8]])
    pol = learn_policies(
        np.array([1.5, 1.0]), theta, ALPHA, _settings(), np.random.default_rng(0), anchor, 0.0
    )
    # admissible (no PolicyNotAdmissibleError) and the paper's stop rule met (here at 6 and 20:
    # the ≤ 15 target of issue 13 is a reported metric, irl.iterations_to_table1, not assumed)
    assert (pol.table1_iteration >= 0).all()
    d = pol.diagnostics
    assert d["condition_number_max"].max() < 200
    assert np.median(d["value_vs_rollout_rel"]) <= 0.25
    assert d["value_vs_rollout_rel"].max() <= 0.5
    assert np.abs(pol.body_current_mps[:, :3]).max() > 1e-3


def test_no_flow_estimate_is_no_current():
    """The no-twin baseline: nominal parameters, no flow estimate (None) — zero current terms."""
    theta = stack_theta([bluerov2_heavy().with_neutral_buoyancy()])
    pol = learn_policies(
        np.array([1.0]), theta, None, _settings(), np.random.default_rng(2), np.zeros((1, 3)), 0.0
    )
    np.testing.assert_array_equal(pol.body_current_mps, 0.0)
    np.testing.assert_allclose(pol.hold(theta), 0.0, atol=1e-12)
    assert pol.converged.all()


def _lqr_gain(q: float, r: float, mass: float, damping: float) -> np.ndarray:
    """K of ė = ν, M ν̇ = τ − d ν with cost q e² + r τ² (scipy CARE)."""
    a = np.array([[0.0, 1.0], [0.0, -damping / mass]])
    b = np.array([[0.0], [1.0 / mass]])
    p = solve_continuous_are(a, b, np.diag([q, 0.0]), np.array([[r]]))
    return (b.T @ p / r)[0]


def test_linear_damping_twin_gives_the_lqr_of_the_linearised_model():
    """Known answer: without quadratic drag and current the learned position/velocity gains are
    the LQR gains of the linearised (decoupled) 4-DOF model."""
    vehicle = bluerov2_heavy().with_neutral_buoyancy()
    theta = stack_theta([vehicle])
    theta[0, [THETA_INDEX[f"quadratic_damping_{d}"] for d in "uvwr"]] = 0.0
    theta[0, [THETA_INDEX[f"linear_damping_{d}"] for d in "uvwr"]] = [13.7, 15.0, 33.0, 0.5]
    settings = _settings(start_error_m=0.3)
    q = 1.5
    pol = learn_policies(
        np.array([q]), theta, None, settings, np.random.default_rng(4), np.zeros((1, 3)), 0.0
    )
    assert pol.converged.all()
    mass = inertia_diagonal(theta)[0]
    damping = theta[0, [THETA_INDEX[f"linear_damping_{d}"] for d in "uvwr"]]
    r = settings.input_weight
    ratios = []
    for axis in range(4):
        qa = q if axis < 3 else settings.yaw_weight
        k = _lqr_gain(qa, r[axis], mass[axis], damping[axis])
        ratios.append(-pol.policy_weights[0, axis, [axis, axis + 4]] / k)
    ratios = np.array(ratios)
    # position gains to 3 %; velocity gains to 15 % (the |ν|³ value terms, spurious on this twin,
    # take part of the velocity feedback through their gradient features with finite data)
    np.testing.assert_allclose(ratios[:, 0], 1.0, atol=0.03, err_msg=str(ratios))
    np.testing.assert_allclose(ratios[:, 1], 1.0, atol=0.15, err_msg=str(ratios))
    assert np.median(pol.diagnostics["value_vs_rollout_rel"]) < 0.05


def test_twin_lqr_start_is_the_lqr_of_the_linearised_twin():
    """control.policy.initial_policy: twin_lqr — the linearisation of the twin at rest (no current,
    linear damping only) is the decoupled mass-damper, and W_τ⁰ is its LQR gain per axis."""
    vehicle = bluerov2_heavy().with_neutral_buoyancy()
    theta = stack_theta([vehicle])
    theta[0, [THETA_INDEX[f"quadratic_damping_{d}"] for d in "uvwr"]] = 0.0
    damping = np.array([13.7, 15.0, 33.0, 0.5])
    theta[0, [THETA_INDEX[f"linear_damping_{d}"] for d in "uvwr"]] = damping
    anchor = np.array([[0.3, -0.2, -1.0]])
    still = RBFField(np.array([[0.0, 0.0, 0.0, 0.0, 1.0]]))
    hold = hold_thrust(anchor, 0.7, theta, None, None)
    a, b = twin_linearisation(still, anchor, 0.7, theta, hold)
    mass = inertia_diagonal(theta)[0]
    np.testing.assert_allclose(a[0, :4, 4:], np.eye(4), atol=1e-8)
    np.testing.assert_allclose(np.diag(a[0, 4:, 4:]), -damping / mass, rtol=1e-6)
    np.testing.assert_allclose(b[0, 4:], np.diag(1.0 / mass), rtol=1e-6, atol=1e-9)
    r = _settings().input_weight
    w0 = linearised_lqr_weights(a[0], b[0], 1.5, 1.0, r)
    assert w0.shape == (4, 16) and not w0[:, 8:].any()
    for axis in range(4):
        k = _lqr_gain(1.5 if axis < 3 else 1.0, r[axis], mass[axis], damping[axis])
        np.testing.assert_allclose(-w0[axis, [axis, axis + 4]], k, rtol=1e-6)
    # stabilising: the start of the policy iteration is admissible on the linearisation
    assert np.linalg.eigvals(a[0] + b[0] @ w0[:, :8]).real.max() < 0.0


def test_function_norms_move_only_the_stop_rule():
    """control.policy.table1_norm: function_rms — the policy iteration is the same; the recorded
    changes (on which Table 1's rule is read) are the RMS over the states of the change of the
    functions u and V, not the weights' norms."""
    a = np.array([[0.0, 1.0], [0.0, -0.5]])
    b = np.array([[0.0], [1.0]])
    problem = irl.IRLProblem(
        state_dim=2, input_dim=1, state_cost=lambda x: np.sum(x**2, axis=1),
        input_weight=np.array([1.0]), value_basis=irl.quadratic_basis(2),
        policy_basis=irl.linear_basis(2),
    )
    rng = np.random.default_rng(3)

    def step(x, u, dt):
        return x + dt * (x @ a.T + u @ b.T)

    data = irl.collect_rollouts(step, lambda x: -x @ np.array([[1.0, 1.0]]).T,
                                rng.uniform(-1, 1, (6, 2)), 0.01, 300,
                                irl.SumOfSinusoids(1.0), rng)
    stop = {"delta_V": 0.3, "delta_tau": 0.4, "rel_tol": 1e-9, "max_iterations": 12}
    w0 = np.array([[-1.0, -1.0]])
    raw = irl.solve_off_policy_irl(problem, data, w0, 10, **stop)
    states = rng.uniform(-0.5, 0.5, (200, 2))
    phi_v, phi_p = problem.evaluate_value_basis(states), problem.evaluate_policy_basis(states)
    metrics = (phi_v.T @ phi_v / 200, phi_p.T @ phi_p / 200)
    rms = irl.solve_off_policy_irl(problem, data, w0, 10, weight_metrics=metrics, **stop)
    assert raw.iterations >= 3
    for r_raw, r_rms in zip(raw.history, rms.history, strict=False):
        np.testing.assert_allclose(r_rms.policy_weights, r_raw.policy_weights)
        prev = w0 if r_raw.iteration == 0 else raw.history[r_raw.iteration - 1].policy_weights
        du = phi_p @ (r_raw.policy_weights - prev).T  # change of u at each state
        assert r_rms.policy_weight_change == pytest.approx(np.sqrt(np.mean(du**2)))
        if r_raw.iteration:
            dv = phi_v @ (r_raw.value_weights - raw.history[r_raw.iteration - 1].value_weights)
            assert r_rms.value_weight_change == pytest.approx(np.sqrt(np.mean(dv**2)))


def test_a_vehicle_that_fails_its_check_is_learned_again(monkeypatch):
    """control.policy.retries: a vehicle failing the admissibility test is learned again
    from fresh twin data (counted); with no retries left the learner raises."""
    from dtrepro.control import thrust

    calls = []
    real = thrust._inadmissible

    def first_check_fails_vehicle_1(costs, start, end):
        bad = real(costs, start, end)
        calls.append(len(costs))
        if len(calls) == 1:
            bad = bad.copy()
            bad[: len(costs) // 2] = True  # every check start of vehicle 1 (of 2)
        return bad

    monkeypatch.setattr(thrust, "_inadmissible", first_check_fails_vehicle_1)
    theta = stack_theta([bluerov2_heavy().with_neutral_buoyancy()] * 2)
    anchor = np.array([[0.5, 0.2, -1.0], [-0.4, 0.1, -0.8]])
    quick = {"rollouts": 12, "rollout_s": 10.0, "check_rollout_s": 20.0, "check_starts": 4,
             "check_transit_starts": 0}
    pol = learn_policies(np.array([1.5, 1.0]), theta, ALPHA, _settings(retries=1, **quick),
                         np.random.default_rng(5), anchor, 0.0)
    np.testing.assert_array_equal(pol.diagnostics["retries"], [1, 0])
    assert calls == [8, 4]  # the retry learns and checks vehicle 1 only
    calls.clear()
    with pytest.raises(PolicyNotAdmissibleError, match="vehicle 1"):
        learn_policies(np.array([1.5, 1.0]), theta, ALPHA, _settings(retries=0, **quick),
                       np.random.default_rng(5), anchor, 0.0)


def test_drag_features_are_held_at_the_data_speed_range():
    """control.policy.drag_feature_speed: data_range — inside the bounds the policy features are
    the unclipped ones; outside, the drag terms are those at the nearest bound and X keeps the
    raw velocity (no extrapolation of h', h'' beyond the data)."""
    rng = np.random.default_rng(7)
    current = np.array([0.2, -0.1, 0.0])
    bounds = np.array([[[-0.2, -0.1, -0.15, -0.3], [0.25, 0.1, 0.15, 0.3]]])
    inside = np.concatenate([rng.normal(size=(20, 4)) * 0.2, rng.uniform(-0.09, 0.09, (20, 4))],
                            axis=1)
    np.testing.assert_allclose(_thrust_policy_features(inside, current, 0.3, bounds),
                               _thrust_policy_features(inside, current, 0.3))
    fast = inside.copy()
    fast[:, 4:8] *= 20.0  # far outside the bounds
    clipped = fast.copy()
    clipped[:, 4:8] = np.clip(fast[:, 4:8], bounds[:, 0], bounds[:, 1])
    held = _thrust_policy_features(fast, current, 0.3, bounds)
    np.testing.assert_allclose(held[:, 8:], _thrust_policy_features(clipped, current, 0.3)[:, 8:])
    np.testing.assert_array_equal(held[:, :8], fast)
