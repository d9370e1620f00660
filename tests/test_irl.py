"""Known-answer tests of the generic off-policy IRL solver (dtrepro.irl, eq 12-17)."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are

from dtrepro.irl import (
    FilteredNoise,
    IntervalIntegrals,
    IRLDataError,
    IRLProblem,
    SumOfSinusoids,
    TrajectoryData,
    collect_rollouts,
    compute_interval_integrals,
    linear_basis,
    matrix_to_quadratic_weights,
    quadratic_basis,
    quadratic_weights_to_matrix,
    solve_off_policy_irl,
)

# the solver's stop rule (no defaults in the generic solver): Table 1's δ_V = 0.3, δ_τ = 0.4,
# and the relative tolerance and iteration cap these known answers use
STOP_RULE = {"delta_V": 0.3, "delta_tau": 0.4, "rel_tol": 1e-6, "max_iterations": 50}


def solve(*args, **options):
    """:func:`solve_off_policy_irl` with :data:`STOP_RULE` unless ``options`` change it."""
    return solve_off_policy_irl(*args, **{**STOP_RULE, **options})


# --------------------------------------------------------------------------------------------
# helpers: systems the learner never sees except through simulate_step
# --------------------------------------------------------------------------------------------


def exact_zoh_step(a: np.ndarray, b: np.ndarray, dt: float):
    """Exact zero-order-hold discretisation of xdot = A x + B u, batched over rows."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    transition = expm(block * dt)
    a_d, b_d = transition[:n, :n], transition[:n, n:]

    def step(x: np.ndarray, u: np.ndarray, step_dt: float) -> np.ndarray:
        assert step_dt == dt
        return x @ a_d.T + u @ b_d.T

    return step


def lq_problem(q: np.ndarray, r: np.ndarray) -> IRLProblem:
    n = q.shape[0]
    m = r.shape[0]
    return IRLProblem(
        state_dim=n,
        input_dim=m,
        state_cost=lambda x: np.einsum("ki,ij,kj->k", x, q, x),
        input_weight=r,
        value_basis=quadratic_basis(n),
        policy_basis=linear_basis(n),
    )


def riccati(a, b, q, r):
    r_matrix = np.diag(r) if np.ndim(r) == 1 else r
    p = solve_continuous_are(a, b, q, r_matrix)
    return p, np.linalg.solve(r_matrix, b.T @ p)


def relative_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(estimate - truth) / np.linalg.norm(truth))


UNSTABLE_A = np.array([[0.0, 1.0], [2.0, -1.0]])  # eigenvalues 1 and -2
UNSTABLE_B = np.array([[0.0], [1.0]])
UNSTABLE_K0 = np.array([[4.0, 2.0]])  # A - B K0 has eigenvalues -1, -2

DOUBLE_INTEGRATOR_A = np.block(
    [[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]]
)
DOUBLE_INTEGRATOR_B = np.vstack([np.zeros((2, 2)), np.eye(2)])
DOUBLE_INTEGRATOR_K0 = np.array([[1.0, 0.0, 2.0, 0.0], [0.0, 1.0, 0.0, 2.0]])


def lq_data(a, b, k0, seed, *, dt=0.01, n_steps=300, n_rollouts=10, amplitude=1.0):
    rng = np.random.default_rng(seed)
    x0s = rng.uniform(-1.0, 1.0, (n_rollouts, a.shape[0]))
    return collect_rollouts(
        exact_zoh_step(a, b, dt),
        lambda x: -x @ k0.T,
        x0s,
        dt,
        n_steps,
        SumOfSinusoids(amplitude),
        rng,
    )


def vrabie_lewis_rk4(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Vrabie & Lewis (2009) example, RK4 with the input held over the step."""

    def rhs(state):
        x1, x2 = state[:, 0], state[:, 1]
        return np.stack(
            [
                -x1 + x2,
                -0.5 * (x1 + x2) + 0.5 * x2 * np.sin(x1) ** 2 + np.sin(x1) * u[:, 0],
            ],
            axis=1,
        )

    k1 = rhs(x)
    k2 = rhs(x + 0.5 * dt * k1)
    k3 = rhs(x + 0.5 * dt * k2)
    k4 = rhs(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def vrabie_lewis_problem() -> IRLProblem:
    return IRLProblem(
        state_dim=2,
        input_dim=1,
        state_cost=lambda x: np.sum(x**2, axis=1),
        input_weight=np.array([1.0]),
        value_basis=quadratic_basis(2),
        policy_basis=lambda x: np.stack([np.sin(x[:, 0]) * x[:, 0], np.sin(x[:, 0]) * x[:, 1]], 1),
    )


# --------------------------------------------------------------------------------------------
# bases and quadrature
# --------------------------------------------------------------------------------------------


def test_quadratic_weights_round_trip_and_jacobian():
    rng = np.random.default_rng(1)
    n = 4
    basis = quadratic_basis(n)
    root = rng.standard_normal((n, n))
    p = root @ root.T
    weights = matrix_to_quadratic_weights(p)
    np.testing.assert_allclose(quadratic_weights_to_matrix(weights, n), p, atol=1e-14)
    x = rng.standard_normal((7, n))
    np.testing.assert_allclose(basis(x) @ weights, np.einsum("ki,ij,kj->k", x, p, x), atol=1e-12)
    # analytic Jacobian against central differences
    eps = 1e-6
    numeric = np.stack(
        [(basis(x + eps * e) - basis(x - eps * e)) / (2 * eps) for e in np.eye(n)], axis=-1
    )
    np.testing.assert_allclose(basis.jacobian(x), numeric, atol=1e-8)
    assert basis.size == 10 and basis(x).shape == (7, 10)
    assert basis.pairs[:4] == ((0, 0), (0, 1), (0, 2), (0, 3))


def test_interval_integrals_exact_on_linear_trajectory_with_held_inputs():
    """x(t) = t on a non-uniform grid: the trapezoid and held-input rules are exact here."""
    problem = IRLProblem(
        state_dim=1,
        input_dim=2,
        state_cost=lambda x: 3.0 * x[:, 0],
        input_weight=np.array([1.0, 1.0]),
        value_basis=quadratic_basis(1),
        policy_basis=lambda x: np.hstack([np.ones_like(x), x]),
    )
    rng = np.random.default_rng(2)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.05, 40))])
    u = rng.standard_normal((40, 2))
    data = TrajectoryData(t=t, x=t[:, None], u=u)
    integrals = compute_interval_integrals(problem, [data], interval_steps=8)
    assert integrals.n_intervals == 5
    starts, ends = np.arange(0, 40, 8), np.arange(8, 41, 8)
    np.testing.assert_allclose(integrals.durations, t[ends] - t[starts])
    np.testing.assert_allclose(integrals.value_basis_increment[:, 0], t[ends] ** 2 - t[starts] ** 2)
    np.testing.assert_allclose(integrals.state_cost, 1.5 * (t[ends] ** 2 - t[starts] ** 2))
    for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
        lo, hi = t[s:e], t[s + 1 : e + 1]
        # int [1, t]^T u dt with u held per step: sum_k u_k [h, (hi^2 - lo^2)/2]
        expected = np.stack([hi - lo, 0.5 * (hi**2 - lo**2)], axis=1).T @ u[s:e]
        np.testing.assert_allclose(integrals.policy_basis_input[i], expected, atol=1e-14)
        np.testing.assert_allclose(integrals.policy_basis_gram[i][0, 0], t[e] - t[s])
        np.testing.assert_allclose(
            integrals.policy_basis_gram[i][0, 1], 0.5 * (t[e] ** 2 - t[s] ** 2)
        )


def test_interval_integrals_second_order_and_stride():
    """int_0^1 t^2 dt by the trapezoid rule: error (h^2)/6 per unit time, halving h quarters it."""
    problem = IRLProblem(
        1, 1, lambda x: x[:, 0] ** 2, np.array([1.0]), linear_basis(1), linear_basis(1)
    )
    errors = []
    for n_steps in (10, 20, 40):
        t = np.linspace(0.0, 1.0, n_steps + 1)
        data = TrajectoryData(t=t, x=t[:, None], u=np.zeros((n_steps, 1)))
        integrals = compute_interval_integrals(problem, [data], interval_steps=n_steps)
        errors.append(integrals.state_cost[0] - 1.0 / 3.0)
        np.testing.assert_allclose(errors[-1], (1.0 / n_steps) ** 2 / 6.0, rtol=1e-10)
    t = np.linspace(0.0, 1.0, 21)
    data = TrajectoryData(t=t, x=t[:, None], u=np.zeros((20, 1)))
    overlapping = compute_interval_integrals(problem, [data], interval_steps=10, stride=5)
    np.testing.assert_allclose(overlapping.durations, [0.5, 0.5, 0.5])


def test_trajectory_data_validation():
    t = np.linspace(0.0, 1.0, 5)
    with pytest.raises(ValueError, match="non-finite"):
        TrajectoryData(t=t, x=np.full((5, 2), np.nan), u=np.zeros((4, 1)))
    with pytest.raises(ValueError, match="rows"):
        TrajectoryData(t=t, x=np.zeros((5, 2)), u=np.zeros((3, 1)))
    with pytest.raises(ValueError, match="increasing"):
        TrajectoryData(t=t[::-1], x=np.zeros((5, 2)), u=np.zeros((4, 1)))
    held = TrajectoryData(t=t, x=np.zeros((5, 2)), u=np.zeros((4, 1)))
    knots = TrajectoryData(t=t, x=np.zeros((5, 2)), u=np.zeros((5, 1)))
    assert held.input_hold == "zoh" and knots.input_hold == "knots"
    with pytest.raises(ValueError):
        held.x[0, 0] = 1.0  # read-only arrays


def test_exploration_signals_statistics():
    rng = np.random.default_rng(3)
    sines = SumOfSinusoids(amplitude=[0.5, 2.0], n_components=6).sample(rng, 200, 2, 0.01, 2000)
    assert sines.shape == (2000, 200, 2)
    np.testing.assert_allclose(np.sqrt(np.mean(sines**2, axis=(0, 1))), [0.5, 2.0], rtol=0.05)
    noise = FilteredNoise(std=0.3, time_constant=0.2).sample(rng, 100, 1, 0.01, 2000)
    np.testing.assert_allclose(noise.std(), 0.3, rtol=0.05)
    lag = round(0.2 / 0.01)
    correlation = np.mean(noise[lag:] * noise[:-lag]) / np.mean(noise**2)
    np.testing.assert_allclose(correlation, np.exp(-1.0), atol=0.05)


# --------------------------------------------------------------------------------------------
# known answers: linear-quadratic problems reproduce the Riccati solution
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_unstable_two_state_system_matches_riccati(seed):
    q, r = np.eye(2), np.array([1.0])
    data = lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, seed)
    result = solve(lq_problem(q, r), data, -UNSTABLE_K0, interval_steps=10)
    p_true, k_true = riccati(UNSTABLE_A, UNSTABLE_B, q, r)
    p_learned = quadratic_weights_to_matrix(result.value_weights, 2)
    assert result.converged and not result.rank_deficient
    assert relative_error(p_learned, p_true) < 1e-2
    assert relative_error(-result.policy_weights, k_true) < 1e-2
    # Kleinman's iteration converges quadratically: a handful of steps
    assert result.iterations <= 8
    assert result.table1_iteration is not None and result.table1_iteration < result.iterations
    assert result.history[result.table1_iteration].table1_met
    assert not any(rec.table1_met for rec in result.history[: result.table1_iteration])
    # the learnt policy and value evaluate as the Riccati ones
    x = np.random.default_rng(9).standard_normal((5, 2))
    np.testing.assert_allclose(result.policy(x), -x @ k_true.T, rtol=2e-2, atol=1e-3)
    np.testing.assert_allclose(result.value(x), np.einsum("ki,ij,kj->k", x, p_true, x), rtol=2e-2)
    assert result.policy(x[0]).shape == (1,) and np.ndim(result.value(x[0])) == 0


@pytest.mark.parametrize(
    ("input_weight", "q_diagonal"),
    [
        (np.array([1.0, 2.0]), [1.0, 1.0, 0.0, 0.0]),
        (np.array([[1.0, 0.3], [0.3, 2.0]]), [2.0, 1.0, 0.1, 0.0]),  # full SPD R
    ],
)
def test_double_integrator_pair_matches_riccati(input_weight, q_diagonal):
    q = np.diag(q_diagonal)
    data = lq_data(DOUBLE_INTEGRATOR_A, DOUBLE_INTEGRATOR_B, DOUBLE_INTEGRATOR_K0, seed=4)
    result = solve(
        lq_problem(q, input_weight), data, -DOUBLE_INTEGRATOR_K0, interval_steps=10
    )
    p_true, k_true = riccati(DOUBLE_INTEGRATOR_A, DOUBLE_INTEGRATOR_B, q, input_weight)
    assert result.converged
    assert relative_error(quadratic_weights_to_matrix(result.value_weights, 4), p_true) < 1e-2
    assert relative_error(-result.policy_weights, k_true) < 1e-2
    assert result.history[-1].condition_number < 1e3


def test_continuous_input_sampled_at_knots_matches_riccati():
    """Continuous-time feedback (not held), recorded at the knots: the trapezoid input rule."""
    q, r = np.eye(2), np.array([1.0])
    rng = np.random.default_rng(5)
    dt, n_steps, substeps = 0.01, 300, 4
    frequencies = rng.uniform(0.5, 20.0, (8, 8))
    phases = rng.uniform(0.0, 2 * np.pi, (8, 8))

    def command(x, time):  # (B, 2), scalar -> (B, 1)
        exploration = 0.5 * np.sin(frequencies * time + phases).sum(axis=1)
        return -x @ UNSTABLE_K0.T + exploration[:, None]

    def rhs(x, time):
        return x @ UNSTABLE_A.T + command(x, time) @ UNSTABLE_B.T

    x = rng.uniform(-1.0, 1.0, (8, 2))
    states, inputs = [x], [command(x, 0.0)]
    h = dt / substeps
    for k in range(n_steps * substeps):
        time = k * h
        k1 = rhs(x, time)
        k2 = rhs(x + 0.5 * h * k1, time + 0.5 * h)
        k3 = rhs(x + 0.5 * h * k2, time + 0.5 * h)
        k4 = rhs(x + h * k3, time + h)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (k + 1) % substeps == 0:
            states.append(x)
            inputs.append(command(x, time + h))
    t = dt * np.arange(n_steps + 1)
    states, inputs = np.array(states), np.array(inputs)
    data = [TrajectoryData(t=t, x=states[:, b], u=inputs[:, b]) for b in range(8)]
    assert data[0].input_hold == "knots"
    result = solve(lq_problem(q, r), data, -UNSTABLE_K0, interval_steps=10)
    p_true, k_true = riccati(UNSTABLE_A, UNSTABLE_B, q, r)
    assert result.converged
    assert relative_error(quadratic_weights_to_matrix(result.value_weights, 2), p_true) < 1e-2
    assert relative_error(-result.policy_weights, k_true) < 1e-2


def test_realised_inputs_are_what_counts():
    """Saturating actuator: regress on the applied input, not the commanded one (PITFALLS)."""
    q, r = np.eye(2), np.array([1.0])
    exact = exact_zoh_step(UNSTABLE_A, UNSTABLE_B, 0.01)

    def saturating(x, u, dt):
        applied = np.clip(u, -1.0, 1.0)
        return exact(x, applied, dt), applied

    def saturating_silent(x, u, dt):
        return exact(x, np.clip(u, -1.0, 1.0), dt)

    p_true, k_true = riccati(UNSTABLE_A, UNSTABLE_B, q, r)
    errors, residuals = {}, {}
    for name, step in (("realised", saturating), ("commanded", saturating_silent)):
        rng = np.random.default_rng(6)
        x0s = rng.uniform(-0.3, 0.3, (10, 2))
        data = collect_rollouts(
            step, lambda x: -x @ UNSTABLE_K0.T, x0s, 0.01, 300, SumOfSinusoids(1.0), rng
        )
        saturated = np.mean([np.mean(np.abs(d.u) >= 1.0) for d in data])
        result = solve(lq_problem(q, r), data, -UNSTABLE_K0, interval_steps=10)
        errors[name] = relative_error(-result.policy_weights, k_true)
        residuals[name] = result.history[-1].relative_residual
        if name == "realised":
            assert saturated > 0.2  # the actuator really saturates in these data
            assert np.all(np.abs(np.concatenate([d.u for d in data])) <= 1.0)
    assert errors["realised"] < 1e-2
    assert errors["commanded"] > 0.3
    # the fit residual is the diagnostic that exposes the mismatch
    assert residuals["realised"] < 1e-3 < 0.1 < residuals["commanded"]


# --------------------------------------------------------------------------------------------
# known answer: Vrabie & Lewis (2009) nonlinear example
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vrabie_lewis_nonlinear_example(seed):
    """V* = x1^2/2 + x2^2, u* = -sin(x1) x2; learnt from data of the open loop plus probing."""
    rng = np.random.default_rng(seed)
    data = collect_rollouts(
        vrabie_lewis_rk4,
        None,
        rng.uniform(-1.0, 1.0, (10, 2)),
        0.01,
        500,
        SumOfSinusoids(1.0, frequency_range=(0.5, 10.0)),
        rng,
        input_dim=1,
    )
    result = solve(vrabie_lewis_problem(), data, np.zeros((1, 2)), interval_steps=10)
    assert result.converged
    np.testing.assert_allclose(result.value_weights, [0.5, 0.0, 1.0], atol=2e-2)
    np.testing.assert_allclose(result.policy_weights, [[0.0, -1.0]], atol=2e-2)
    x = rng.uniform(-1.0, 1.0, (20, 2))
    np.testing.assert_allclose(result.policy(x)[:, 0], -np.sin(x[:, 0]) * x[:, 1], atol=2e-2)


# --------------------------------------------------------------------------------------------
# data quality, determinism, model-freeness
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("behaviour_gain", [UNSTABLE_K0, np.array([[5.0, 3.0]])])
def test_rank_deficient_data_detected(behaviour_gain):
    """No exploration and a decaying state: the data cannot separate the unknowns."""
    problem = lq_problem(np.eye(2), np.array([1.0]))
    rng = np.random.default_rng(7)
    data = collect_rollouts(
        exact_zoh_step(UNSTABLE_A, UNSTABLE_B, 0.01),
        lambda x: -x @ behaviour_gain.T,
        rng.uniform(-1.0, 1.0, (10, 2)),
        0.01,
        300,
        None,
        rng,
    )
    with pytest.raises(IRLDataError) as caught:
        solve(problem, data, -UNSTABLE_K0, interval_steps=10)
    error = caught.value
    assert error.n_unknowns == 5
    assert error.rank < 5 or error.condition_number > 1e8
    assert error.singular_values.shape == (5,)
    assert "rank" in str(error) and "condition number" in str(error)
    fallback = solve(
        problem, data, -UNSTABLE_K0, interval_steps=10, rank_deficiency="min_norm"
    )
    assert fallback.rank_deficient and not fallback.converged
    assert fallback.history[0].rank_deficient
    assert np.all(np.isfinite(fallback.value_weights))
    assert np.all(np.isfinite(fallback.policy_weights))


def test_unbatched_simulator_and_realised_input_tuple():
    """A one-rollout-at-a-time simulator gives the same data as the batched one."""
    batched_step = exact_zoh_step(UNSTABLE_A, UNSTABLE_B, 0.01)

    def single_step(x, u, dt):
        applied = np.clip(u, -0.5, 0.5)
        return batched_step(x[None], applied[None], dt)[0], applied

    def batch_step(x, u, dt):
        applied = np.clip(u, -0.5, 0.5)
        return batched_step(x, applied, dt), applied

    runs = []
    for step, batched in ((single_step, False), (batch_step, True)):
        rng = np.random.default_rng(8)
        policy = (lambda x: -UNSTABLE_K0 @ x) if not batched else (lambda x: -x @ UNSTABLE_K0.T)
        runs.append(
            collect_rollouts(
                step,
                policy,
                rng.uniform(-1, 1, (3, 2)),
                0.01,
                50,
                FilteredNoise(0.5),
                rng,
                batched=batched,
            )
        )
    for single, batch in zip(*runs, strict=True):
        np.testing.assert_allclose(single.x, batch.x, atol=1e-14)
        np.testing.assert_allclose(single.u, batch.u, atol=1e-14)
        assert np.max(np.abs(single.u)) <= 0.5


def test_too_few_intervals_detected():
    data = lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, seed=0, n_steps=20, n_rollouts=2)
    with pytest.raises(IRLDataError, match="4 intervals x 5 unknowns"):
        solve(
            lq_problem(np.eye(2), np.array([1.0])), data, -UNSTABLE_K0, interval_steps=10
        )


def test_same_seed_same_answer_and_precomputed_integrals():
    problem = lq_problem(np.eye(2), np.array([1.0]))
    first = solve(
        problem, lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, 11), -UNSTABLE_K0, 10
    )
    data = lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, 11)
    second = solve(problem, data, -UNSTABLE_K0, 10)
    integrals = compute_interval_integrals(problem, data, 10)
    assert isinstance(integrals, IntervalIntegrals)
    third = solve(problem, integrals, -UNSTABLE_K0, 10)
    for other in (second, third):
        np.testing.assert_array_equal(first.value_weights, other.value_weights)
        np.testing.assert_array_equal(first.policy_weights, other.policy_weights)
        assert first.iterations == other.iterations
    different = solve(
        problem, lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, 12), -UNSTABLE_K0, 10
    )
    assert not np.array_equal(first.value_weights, different.value_weights)


def test_learner_is_never_given_the_dynamics():
    """By construction: neither the problem nor the solver has a slot for f or g."""
    solver_parameters = set(inspect.signature(solve_off_policy_irl).parameters)
    assert solver_parameters.isdisjoint({"f", "g", "dynamics", "drift", "input_matrix", "model"})
    assert {"problem", "data", "initial_policy_weights", "interval_steps"} <= solver_parameters
    problem_fields = {f.name for f in dataclasses.fields(IRLProblem)}
    assert problem_fields == {
        "state_dim",
        "input_dim",
        "state_cost",
        "input_weight",
        "value_basis",
        "policy_basis",
    }
    data_fields = {f.name for f in dataclasses.fields(TrajectoryData)}
    assert data_fields == {"t", "x", "u"}


def test_stop_rules_table1_only_and_history():
    """rel_tol=None stops at the paper's absolute rule; the relative rule runs further."""
    problem = lq_problem(np.eye(2), np.array([1.0]))
    data = lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, 0)
    paper_only = solve(problem, data, -UNSTABLE_K0, 10, rel_tol=None)
    tight = solve(problem, data, -UNSTABLE_K0, 10, rel_tol=1e-9)
    assert paper_only.converged and tight.converged
    assert paper_only.iterations == paper_only.table1_iteration + 1
    assert tight.table1_iteration == paper_only.table1_iteration
    assert tight.iterations > paper_only.iterations
    assert tight.history[0].value_weight_change is None
    last = tight.history[-1]
    assert last.policy_weight_change <= 1e-9 * np.linalg.norm(last.policy_weights)
    assert all(rec.rank == 5 and np.isfinite(rec.condition_number) for rec in tight.history)
    capped = solve(problem, data, -UNSTABLE_K0, 10, rel_tol=0.0, max_iterations=3)
    assert capped.iterations == 3 and not capped.converged


def test_stop_rule_is_the_callers():
    """The generic solver has no stop thresholds of its own: the caller (the swarm's config, a
    user's problem) passes δ_V, δ_τ, the relative tolerance and the iteration cap."""
    parameters = inspect.signature(solve_off_policy_irl).parameters
    for name in STOP_RULE:
        assert parameters[name].default is inspect.Parameter.empty, name
        assert parameters[name].kind is inspect.Parameter.KEYWORD_ONLY, name
    data = lq_data(UNSTABLE_A, UNSTABLE_B, UNSTABLE_K0, 0)
    with pytest.raises(TypeError, match="delta_V"):
        solve_off_policy_irl(lq_problem(np.eye(2), np.array([1.0])), data, -UNSTABLE_K0, 10)


def test_a_singular_value_below_the_grams_resolution_is_decided_by_the_svd():
    """Condition 1e6 (within the 1e8 limit) but a smallest singular value the Gram route cannot
    resolve (σ_min < σ_max · rows · sqrt(eps)): solved as full rank through the SVD, equal to
    numpy's least squares; a truly singular matrix is still refused."""
    from dtrepro.irl import _solve_least_squares

    rng = np.random.default_rng(3)
    rows, n = 400, 8
    left, _ = np.linalg.qr(rng.standard_normal((rows, n)))
    right, _ = np.linalg.qr(rng.standard_normal((n, n)))
    matrix = left @ np.diag(np.geomspace(1.0, 1e-6, n)) @ right.T
    target = rng.standard_normal(rows)
    scaled = matrix / np.linalg.norm(matrix, axis=0)
    singular = np.linalg.svd(scaled, compute_uv=False)
    assert singular[-1] < singular[0] * rows * np.sqrt(np.finfo(float).eps)  # the Gram's blind spot
    solution, rank, condition, deficient = _solve_least_squares(matrix, target, 1, 1e8, "raise")
    assert rank == n and not deficient and condition == pytest.approx(singular[0] / singular[-1])
    expected = np.linalg.lstsq(matrix, target, rcond=None)[0]
    np.testing.assert_allclose(solution, expected, rtol=1e-6)
    singular_matrix = matrix.copy()
    singular_matrix[:, -1] = singular_matrix[:, 0]
    with pytest.raises(IRLDataError):
        _solve_least_squares(singular_matrix, target, 1, 1e8, "raise")
