"""The estimator's own RBF family (flow.estimator.family): data-driven start, P̂ selection, the
identifiability rule and numbers, and the oracle's direct fit (dtrepro.estimation)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dtrepro import estimation as est
from dtrepro import flow
from dtrepro.config import ConfigError, EstimatorConfig, EstimatorFamilyConfig, load_scenario
from dtrepro.estimation.static_fit import _whitened_atoms
from dtrepro.flow_judge import fit_rbf_direct

SETTINGS = dataclasses.replace(est.EstimatorSettings.from_config(EstimatorConfig()), backend="vm")
FAMILY = est.FamilySettings.from_config(EstimatorFamilyConfig())
# two neurons beside a straight track (x = 0, z = -0.5, y from 0 to 6 m) and a second track
TRUE_ALPHA = flow.make_alpha(np.array([0.4, -0.3]), np.array([[0.8, 1.5, -0.2], [-0.6, 4.5, -1.0]]),
                             np.array([1.4, 1.6]))


def track_points(n: int = 60) -> np.ndarray:
    y = np.linspace(0.0, 6.0, n)
    first = np.column_stack([np.zeros(n), y, np.full(n, -0.5)])
    second = np.column_stack([np.full(n, 0.8), y, np.full(n, -1.0)])
    return np.vstack([first, second])


def samples_of(alpha: np.ndarray, points: np.ndarray, sigma: float, rng) -> est.LocalCurrents:
    v = flow.rbf_velocity(points, alpha) + rng.normal(0.0, sigma, points.shape)
    info = np.broadcast_to(np.eye(3) / sigma**2, (len(points), 3, 3)).copy()
    return est.LocalCurrents(points, v, info, np.zeros((0, 3)), 0)


def test_parameter_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    alpha = np.column_stack([rng.normal(size=3), rng.normal(size=(3, 3)), rng.uniform(1, 2, 3)])
    points = rng.normal(size=(9, 3))
    v, jac = est.rbf_velocity_and_parameter_jacobian(points, alpha.ravel())
    np.testing.assert_allclose(v, flow.rbf_velocity(points, alpha), atol=1e-15)
    h = 1e-6
    for k in range(alpha.size):
        up, down = alpha.ravel().copy(), alpha.ravel().copy()
        up[k] += h
        down[k] -= h
        numeric = (flow.rbf_velocity(points, up) - flow.rbf_velocity(points, down)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], numeric, atol=1e-8)


@pytest.mark.parametrize(("speed_scale", "weight_ridge"), [(0.5, 0.0), (0.0, 1e-3), (0.2, 1e-2)])
def test_projected_layout_jacobian_matches_central_differences(speed_scale, weight_ridge):
    """The incremental start's refinement: Golub-Pereyra's closed-form Jacobian of the
    variable-projection residual (weights solved out, the speed ridge depending on σ) equals
    central differences of the residual, and its weights are the stacked least squares'."""
    rng = np.random.default_rng(0)
    n = 40
    positions = rng.uniform(-2.0, 2.0, (n, 3))
    mix = 0.3 * rng.normal(size=(n, 3, 3)) + 3.0 * np.eye(3)
    chol = np.linalg.cholesky(np.einsum("sij,skj->sik", mix, mix))
    target = 0.05 * rng.normal(size=3 * n)
    problem = est.ProjectedLayoutResidual(positions, chol, target, speed_scale, weight_ridge)
    x = np.column_stack([rng.uniform(-1.0, 1.0, (3, 3)), rng.uniform(0.8, 2.0, 3)]).ravel()
    jac = problem.jacobian(x)
    step = 1e-6
    central = np.column_stack([(problem.residual(x + step * e) - problem.residual(x - step * e))
                               / (2 * step) for e in np.eye(x.size)])  # fmt: skip
    assert jac.shape == (3 * n + 3, 12)
    np.testing.assert_allclose(jac, central, rtol=0, atol=1e-8 * np.abs(jac).max())
    layout = x.reshape(3, 4)
    atoms = _whitened_atoms(positions, chol, layout[:, :3], layout[:, 3])
    ridge = est.neuron_speed_ridge(layout[:, 3], speed_scale, weight_ridge)
    stacked = np.vstack([atoms, np.diag(np.sqrt(ridge))])
    omega = np.linalg.lstsq(stacked, np.r_[target, np.zeros(3)], rcond=None)[0]
    np.testing.assert_allclose(problem.weights(x), omega, rtol=1e-10)
    np.testing.assert_allclose(problem.residual(x), stacked @ omega - np.r_[target, np.zeros(3)],
                               atol=1e-14)


def test_kmeans_finds_separated_clusters_and_widths_follow_the_spacing():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 4.0, -1.0]])
    points = np.vstack([c + rng.normal(0, 0.1, (30, 3)) for c in centres])
    found = est.kmeans_centres(points, 3, np.random.default_rng(1))
    order = [int(np.argmin(np.linalg.norm(found - c, axis=1))) for c in centres]
    assert sorted(order) == [0, 1, 2]
    np.testing.assert_allclose(found[order], centres, atol=0.1)
    widths = est.spacing_widths(centres, 0.5, 0.1)
    # nearest-neighbour distances 4, 4 and 4 (first) -> mean 4 (x 0.5)
    np.testing.assert_allclose(widths, 0.5 * np.mean([4.0, 4.0, np.sqrt(17.0)]))
    assert est.spacing_widths(centres[:1], 2.0, 0.7)[0] == 0.7
    with pytest.raises(ValueError):
        est.kmeans_centres(points[:2], 3, rng)


def test_direct_fit_recovers_a_field_in_the_family_from_noise_free_samples():
    """The oracle's fit: the family (P̂ = 2) fitted to the true current along the tracks, from
    the data-driven start only, reproduces the field on and near the tracks."""
    points = track_points()
    velocities = flow.rbf_velocity(points, TRUE_ALPHA)
    alpha = fit_rbf_direct(points, velocities, 2, FAMILY, SETTINGS, np.random.default_rng(5))
    assert alpha.shape == (2, 5)
    near = points + np.array([0.2, 0.1, 0.1])
    err = np.linalg.norm(flow.rbf_velocity(near, alpha) - flow.rbf_velocity(near, TRUE_ALPHA),
                         axis=1)
    speed = np.linalg.norm(flow.rbf_velocity(near, TRUE_ALPHA), axis=1)
    assert err.mean() < 0.02 * speed.mean()


def test_incremental_start_is_deterministic_nested_and_finds_the_neurons():
    """The default data start (``centre_placement: incremental``): no random draw (the same
    layouts twice, whatever the generator), one fit per P̂ = 1, 2, 3 whose misfit does not
    grow with P̂, and at P̂ = 2 the two neurons of a field in the family, from noisy samples
    (χ² near its expectation, centres within 0.3 m)."""
    rng = np.random.default_rng(4)
    sigma = 0.002
    samples = samples_of(TRUE_ALPHA, track_points(), sigma, rng)
    layouts = est.incremental_layouts(samples, 3, FAMILY, 0.0)
    again = est.incremental_layouts(samples, 3, FAMILY, 0.0)
    assert [a.shape for _, a in layouts] == [(1, 5), (2, 5), (3, 5)]
    for (cost, alpha), (cost2, alpha2) in zip(layouts, again, strict=True):
        assert cost == cost2 and np.array_equal(alpha, alpha2)
    costs = [cost for cost, _ in layouts]
    assert costs[0] > costs[1] >= costs[2] - 1e-9
    n_rows = 3 * len(samples.positions)
    assert costs[1] < 1.5 * n_rows  # χ² of a right model: about the row count
    found = layouts[1][1]
    for centre in TRUE_ALPHA[:, 1:4]:
        assert np.min(np.linalg.norm(found[:, 1:4] - centre, axis=1)) < 0.3
    via_candidates = est.static_start_candidates(samples, 2, FAMILY, SETTINGS,
                                                 np.random.default_rng(99))
    assert len(via_candidates) == 1 and np.array_equal(via_candidates[0][1], found)


def test_neuron_speed_ridge_is_the_prior_on_the_peak_speed():
    """A neuron of eq (3) is fastest at |ω| / (e σ²): measured on a fine grid, and the ridge
    1 / (e σ² S)² makes a neuron at peak speed S cost exactly one χ² unit."""
    axis = np.linspace(-3.0, 3.0, 61)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    for omega, sigma in ((1.0, 1.0), (-0.3, 2.0), (2.5, 0.5)):
        alpha = np.array([[omega, 0.0, 0.0, 0.0, sigma]])
        peak = np.linalg.norm(flow.rbf_velocity(grid * sigma, alpha), axis=1).max()
        assert peak == pytest.approx(abs(omega) / (np.e * sigma**2), rel=2e-3)
        ridge = est.neuron_speed_ridge(np.array([sigma]), 0.7)[0]
        at_scale = 0.7 * np.e * sigma**2  # the weight whose peak speed is S = 0.7 m/s
        assert ridge * at_scale**2 == pytest.approx(1.0)
    np.testing.assert_array_equal(est.neuron_speed_ridge(np.array([1.0, 2.0]), 0.0, 0.25),
                                  [0.25, 0.25])


def test_incremental_start_gives_no_neuron_a_weight_the_samples_cannot_carry():
    """Two neurons' field, noisy samples, P̂ = 5 (three neurons too many): without the speed
    prior (session 8) one of the extra atoms, which the samples barely see, takes a weight
    that makes it thousands of times faster than the fastest sample (~1e12 with session 9's
    finite-difference refinement, 2.6e3 with the closed-form Jacobian); with it every neuron's
    peak speed stays within a few times the samples', and the misfit hardly changes. The
    weights say the same: without the prior the largest is over 100 times the truth's largest
    (130 against 0.4 m²/s), with it within 2 times."""
    samples = samples_of(TRUE_ALPHA, track_points(), 0.002, np.random.default_rng(3))
    fastest = np.linalg.norm(samples.currents, axis=1).max()
    true_weight = np.abs(TRUE_ALPHA[:, 0]).max()

    def peak_ratio(factor):
        family = dataclasses.replace(FAMILY, neuron_speed_prior_factor=factor)
        cost, alpha = est.incremental_layouts(samples, 5, family, 0.0)[-1]
        peak = (np.abs(alpha[:, 0]) / (np.e * alpha[:, 4] ** 2)).max() / fastest
        return peak, cost, np.abs(alpha[:, 0]).max()

    unregularised, cost_free, weight_free = peak_ratio(0.0)
    regularised, cost_prior, weight_prior = peak_ratio(FAMILY.neuron_speed_prior_factor)
    assert FAMILY.neuron_speed_prior_factor == 10.0  # the config default
    assert unregularised > 1e3
    assert weight_free > 100 * true_weight
    assert regularised < 5.0
    assert weight_prior < 2 * true_weight
    assert cost_prior < 1.1 * cost_free + 10.0


def test_exchange_passes_swap_a_greedy_neuron_out_of_a_wrong_basin():
    """Three neurons beside the tracks (draw 8): the greedy order alone ends at a misfit 12 times
    the χ² expectation; exchanging each neuron for the atom that best explains what the others
    leave brings it to the expectation. The exchange never raises the misfit and adds no
    random draw."""
    r = np.random.default_rng(8)
    alpha = flow.make_alpha(r.normal(0, 0.5, 3), np.column_stack(
        [r.uniform(-1, 1.5, 3), r.uniform(0, 6, 3), r.uniform(-1.5, 0, 3)]), r.uniform(0.8, 2, 3))
    samples = samples_of(alpha, track_points(), 0.002, r)
    n_rows = 3 * len(samples.positions)
    greedy = est.incremental_layouts(samples, 3, FAMILY, 0.0)
    family = dataclasses.replace(FAMILY, exchange_passes=2)
    swapped = est.incremental_layouts(samples, 3, family, 0.0)
    assert FAMILY.exchange_passes == 0  # the config default
    assert greedy[-1][0] > 10 * n_rows
    assert swapped[-1][0] < 1.5 * n_rows
    for (cost, a), (cost2, a2) in zip(greedy[:-1], swapped[:-1], strict=True):
        assert cost == cost2 and np.array_equal(a, a2)  # only P̂'s own layout is exchanged
    again = est.incremental_layouts(samples, 3, family, 0.0)
    assert np.array_equal(again[-1][1], swapped[-1][1])


def test_incremental_and_box_candidates_put_the_deterministic_start_first():
    """``centre_placement: incremental_and_box``: the incremental start, then the box fits best
    first; the estimate screens the first one plus ``n_screened`` of them per segment length."""
    samples = samples_of(TRUE_ALPHA, track_points(), 0.002, np.random.default_rng(4))
    family = dataclasses.replace(FAMILY, centre_placement="incremental_and_box", n_starts=4)
    candidates = est.static_start_candidates(samples, 2, family, SETTINGS,
                                             np.random.default_rng(0))
    assert len(candidates) == 1 + 4
    greedy = est.incremental_layouts(samples, 2, FAMILY, 0.0)[-1]
    assert candidates[0][0] == greedy[0] and np.array_equal(candidates[0][1], greedy[1])
    box_costs = [cost for cost, _ in candidates[1:]]
    assert box_costs == sorted(box_costs)


def test_bic_selects_the_true_neuron_count_of_noisy_samples():
    rng = np.random.default_rng(2)
    samples = samples_of(TRUE_ALPHA, track_points(), 0.002, rng)
    family = dataclasses.replace(FAMILY, select_candidates=(1, 2, 3), n_starts=16)
    chosen, bic = est.select_n_neurons(samples, family, SETTINGS, np.random.default_rng(0))
    assert chosen == 2 and set(bic) == {1, 2, 3}, bic
    assert bic[1] > bic[2] + 100  # one neuron cannot explain two


def test_weight_t_values_come_from_the_estimates_own_covariance():
    """The identifiability rule's number: |ω_p| / se(ω_p) with se from the estimate's covariance
    of its free parameters; a neuron whose weight was not free gets 0."""
    alpha = TRUE_ALPHA.copy()
    free = np.ones(10, dtype=bool)
    free[5] = False  # the second neuron's weight fixed
    cov = np.diag(np.arange(1.0, 10.0) * 1e-4)  # 9 free parameters
    estimate = est.FlowEstimate(alpha=alpha, initial_alpha=alpha, iterations=1, converged=True,
                                status="converged", history=[], seconds=0.0, n_residuals=10,
                                free="all", covariance=cov, free_mask=free)
    t = est.estimate_weight_t_values(estimate)
    np.testing.assert_allclose(t, [0.4 / np.sqrt(1e-4), 0.0])


def test_field_standard_error_is_the_linear_propagation_for_the_weights():
    """With only the weights free, v is linear in ω: se(p)² = g(p) C g(p)ᵀ exactly."""
    points = track_points(5)
    cov = np.array([[4e-4, 1e-4], [1e-4, 9e-4]])
    free = np.arange(10) % 5 == 0
    se = est.field_standard_error(TRUE_ALPHA, cov, free, points)
    g = np.stack([flow.rbf_velocity(points, np.where(np.arange(10) == k, 1.0, TRUE_ALPHA.ravel()
                                                     * (np.arange(10) % 5 != 0)))
                  for k in (0, 5)], axis=-1)
    expected = np.sqrt(np.einsum("nij,jk,nik->n", g, cov, g))
    np.testing.assert_allclose(se, expected, rtol=1e-6)
    with pytest.raises(ValueError):
        est.field_standard_error(TRUE_ALPHA, cov[:1, :1], free, points)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (["flow.estimator.family.start=truth_layout", "flow.estimator.family.n_neurons=3"],
         "n_neurons"),
        (["flow.estimator.family.n_starts=2", "flow.estimator.family.n_screened=3"], "n_screened"),
        (["flow.estimator.family.n_neurons=0"], "n_neurons"),
        (["flow.estimator.family.n_neurons=some"], "n_neurons"),
        (["flow.estimator.family.segment_s=[100]"], "flow.estimator.family.segment_s"),
        (["flow.estimator.family.segment_s=[3, 0.1]"], "flow.estimator.family.segment_s"),
        (["flow.estimator.family.segment_s=[0]"], "segment_s"),
        (["flow.estimator.family.segment_s=[]"], "segment_s"),
        (["flow.estimator.family.screen_score=best"], "screen_score"),
        (["flow.estimator.family.refine_width_range_m=[2.0, 1.0]"], "refine_width_range_m"),
        (["flow.estimator.family.dictionary_spacing_m=0"], "dictionary_spacing_m"),
        (["flow.estimator.family.centre_placement=grid"], "centre_placement"),
        (["flow.estimator.lm_acceleration=second"], "lm_acceleration"),
    ],
)
def test_family_config_mistakes_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field):
        load_scenario("pool", overrides=overrides)


def test_family_settings_copy_the_config_section():
    section = EstimatorFamilyConfig(n_starts=7, select_candidates=[3, 4])
    family = est.FamilySettings.from_config(section)
    assert family.n_starts == 7 and family.select_candidates == (3, 4)
    assert {f.name for f in dataclasses.fields(family)} <= set(EstimatorFamilyConfig.model_fields)
