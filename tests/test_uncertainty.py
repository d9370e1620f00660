"""The flow estimate's predictive uncertainty σ̂ (dtrepro.estimation.uncertainty) and its
metrics: known answers for the coverage gap, the twin's parameter spread against a refit with
the perturbed twin, the misfit part on noise-free in-class data, and the calibration metrics."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from dtrepro import estimation as est
from dtrepro import flow, survey
from dtrepro.metrics import calibration_metrics, uncertainty_metrics
from tests.test_estimation import (
    CONFIG,
    WORKSPACE,
    configured,
    pool_log,
)
from tests.test_estimation import theta as theta  # noqa: F401  (fixtures)
from tests.test_estimation import truth as truth  # noqa: F401


@pytest.fixture(scope="module")
def clean_short_log(truth, theta):  # noqa: F811
    """The pool-like survey, noise free, twin = plant, 30 s."""
    return pool_log(truth, theta, survey.NO_NOISE, duration=30.0)


@pytest.fixture(scope="module")
def exact_estimate(truth, theta, clean_short_log):  # noqa: F811
    """Eq (7) started at α*: stays there (noise free, twin exact)."""
    return est.estimate_flow(clean_short_log, theta, truth.alpha, configured())


def test_coverage_gap_of_one_sample_is_the_gaussian_process_posterior():
    samples = np.zeros((1, 3))
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [50.0, 0.0, 0.0]])
    gap = est.coverage_gap(samples, points, length_m=1.5, nugget=0.25)
    d2 = np.sum(points**2, axis=1)
    expected = 1.0 - np.exp(-d2 / 1.5**2) / 1.25  # 1 − k² / (1 + nugget), k = exp(−d²/2ℓ²)
    np.testing.assert_allclose(gap, expected, rtol=1e-12, atol=1e-12)
    assert gap[-1] == pytest.approx(1.0) and gap[0] == pytest.approx(0.2)


def test_coverage_gap_falls_with_more_samples_and_stays_in_the_unit_interval():
    rng = np.random.default_rng(0)
    points = rng.uniform(-3, 3, (200, 3))
    few = est.coverage_gap(rng.uniform(-3, 3, (5, 3)), points, 1.0, 0.01)
    many = est.coverage_gap(np.vstack([rng.uniform(-3, 3, (5, 3)),
                                       rng.uniform(-3, 3, (200, 3))]), points, 1.0, 0.01)
    assert np.all((few >= 0) & (few <= 1)) and np.all((many >= 0) & (many <= 1))
    assert many.mean() < 0.5 * few.mean()


def test_twin_spread_is_the_first_order_shift_of_a_refit_with_the_perturbed_twin(
        theta, clean_short_log, exact_estimate):  # noqa: F811
    """Oracle: eq (7) refitted with the quadratic damping 3 % higher moves the field by what
    the linear response −(JᵀJ)⁺ Jᵀ Δr predicts, to 20 % (mean over the grid)."""
    settings = configured()
    points, _ = flow.field_on_grid(flow.UniformField(np.zeros(3)), *WORKSPACE, (9, 9, 3))
    fraction = 0.03
    spread, groups = est.twin_parameter_spread(
        clean_short_log, theta, settings, exact_estimate, points,
        {"quadratic_damping": fraction, "mass": 0.0})
    assert set(groups) == {"quadratic_damping"} and groups["quadratic_damping"] > 0
    moved = theta.copy()
    moved[:, list(est.TWIN_PARAMETER_GROUPS["quadratic_damping"])] *= 1.0 + fraction
    refit = est.estimate_flow(clean_short_log, moved, exact_estimate.alpha,
                              dataclasses.replace(settings, max_iterations=30),
                              exact_estimate.start_offsets)
    actual = np.linalg.norm(flow.rbf_velocity(points, refit.alpha)
                            - flow.rbf_velocity(points, exact_estimate.alpha), axis=1)
    assert actual.mean() > 1e-5  # the twin's error does bend the field
    assert spread.mean() == pytest.approx(actual.mean(), rel=0.2)
    # with no stated uncertainty the part vanishes
    none, _ = est.twin_parameter_spread(clean_short_log, theta, settings, exact_estimate,
                                        points, {"added_mass": 0.0})
    np.testing.assert_array_equal(none, 0.0)


def test_misfit_part_is_small_on_the_tracks_and_the_current_far_from_them(
        theta, clean_short_log, exact_estimate):  # noqa: F811
    """Noise free, in class, the exact α: the local currents agree with the estimate (m small
    against the field's speed A); at a point 30 m from every track f = 1 and σ_misfit = A."""
    settings = configured()
    on_track = clean_short_log.position_meas[::100].reshape(-1, 3)
    far = np.array([[30.0, 30.0, -1.0]])
    misfit, gap, scale, speed = est.misfit_and_coverage(
        clean_short_log, theta, settings, exact_estimate, np.vstack([on_track, far]),
        tuple(CONFIG.family.segment_s))
    assert speed > 0.02 and scale < 0.1 * speed
    assert np.all(gap[:-1] < 0.05) and gap[-1] == pytest.approx(1.0)
    assert misfit[-1] == pytest.approx(speed, rel=1e-6)
    assert np.all(misfit[:-1] < 0.2 * speed)


def test_field_uncertainty_adds_its_parts_and_reads_no_truth(theta, clean_short_log,
                                                            exact_estimate):  # noqa: F811
    assert list(inspect.signature(est.field_uncertainty).parameters) == [
        "log", "twin_theta", "settings", "estimate", "points", "twin_fractions", "segment_s"]
    points, _ = flow.field_on_grid(flow.UniformField(np.zeros(3)), *WORKSPACE, (5, 5, 2))
    u = est.field_uncertainty(clean_short_log, theta, configured(), exact_estimate, points,
                              {"linear_damping": 0.05}, (3.0,))
    np.testing.assert_allclose(u.sigma_mps**2, u.fit_mps**2 + u.twin_mps**2 + u.misfit_mps**2,
                               rtol=1e-12)
    np.testing.assert_allclose(
        u.fit_mps, est.field_standard_error(exact_estimate.alpha, exact_estimate.covariance,
                                            exact_estimate.free_mask, points), rtol=1e-12)
    assert set(u.twin_group_mps) == {"linear_damping"}
    assert np.all(np.isfinite(u.sigma_mps)) and np.all(u.sigma_mps > 0)


def test_calibration_and_uncertainty_metrics_known_answers():
    v_true = np.zeros((4, 3))
    v_pred = np.array([[0.1, 0, 0], [0.0, 0.2, 0], [0, 0, 0.3], [0.4, 0, 0]])
    sigma = np.array([0.1, 0.1, 0.1, 0.1])  # errors 0.1, 0.2, 0.3, 0.4: two within 2σ̂
    cal = calibration_metrics(v_true, v_pred, sigma)
    assert cal["flow.calibration_within_2sigma_share"] == 0.5
    assert cal["flow.sigma_over_e_c"] == pytest.approx(0.1 / 0.25)

    parts = est.FieldUncertainty(sigma, sigma / 2, sigma / 2, sigma / 2, np.array([0, 0.5, 1, 1]),
                                 0.01, 0.2, {"mass": 0.003})
    e_c = np.array([0.1, 0.2, 0.3, 0.4])
    m = uncertainty_metrics(parts, v_pred, e_c, identifiable_fraction=0.5)
    # σ̂ = 0.1 <= 0.5 ‖v̂‖ where ‖v̂‖ >= 0.2: the last three points
    assert m["flow.identifiable_share"] == 0.75
    assert m["flow.e_c_identifiable_mean_mps"] == pytest.approx(0.3)
    assert m["flow.sigma_mean_mps"] == pytest.approx(0.1)
    assert m["flow.sigma_twin_mass_mean_mps"] == 0.003
    assert m["flow.coverage_gap_mean"] == pytest.approx(0.625)
    nowhere = uncertainty_metrics(parts, v_pred, e_c, identifiable_fraction=0.01)
    assert nowhere["flow.identifiable_share"] == 0.0
    assert np.isnan(nowhere["flow.e_c_identifiable_mean_mps"])


def test_joint_twin_estimate_recovers_a_weight_error_and_the_field(truth, theta,
                                                                  clean_short_log):  # noqa: F811
    """Oracle: noise free, the twin's mass 3 % high (a weight error: the displaced volume is
    right). Started at α* the joint estimate (prior width 5 %) brings the mass factor back to
    1/1.03 and keeps the field; eq (7) alone with that twin bends the field."""
    settings = dataclasses.replace(configured(), max_iterations=40)
    wrong = theta.copy()
    wrong[:, list(est.TWIN_PARAMETER_GROUPS["weight"])] *= 1.03
    bent = est.estimate_flow(clean_short_log, wrong, truth.alpha, settings)
    points, v_true = flow.field_on_grid(truth, *WORKSPACE, (9, 9, 3))

    def e_c(alpha):
        return float(np.linalg.norm(flow.rbf_velocity(points, alpha) - v_true, axis=1).mean())

    at_truth = dataclasses.replace(bent, alpha=truth.alpha.copy(),
                                   start_offsets=np.zeros_like(bent.start_offsets))
    joint, twin = est.estimate_flow_and_twin(clean_short_log, wrong, settings, at_truth,
                                             {"weight": 0.05, "mass": 0.0})
    assert set(twin.factors) == {"weight"} and joint.converged
    assert twin.factors["weight"] == pytest.approx(1 / 1.03, rel=1e-4)  # the prior pulls a hair
    np.testing.assert_allclose(twin.theta[:, 0], theta[:, 0], rtol=1e-4)
    assert e_c(joint.alpha) < 1e-5 < 0.01 * e_c(bent.alpha)
    assert joint.iterations > at_truth.iterations
    assert joint.covariance.shape == bent.covariance.shape
    doc = twin.as_document()
    assert doc["groups"]["weight"]["prior_fraction"] == 0.05 and len(doc["theta"]) == 4


def test_the_sim_stage_seeds_its_twins_with_the_parameters_the_flow_stage_estimated(tmp_path):
    import json

    from dtrepro.config import load_scenario
    from dtrepro.stages import common
    from dtrepro.stages import simulate as sim_stage

    class Inputs:  # the part of StageContext the sim stage reads the flow artifact through
        def __init__(self, document):
            self.document = document

        def read_json(self, stage, name):
            assert (stage, name) == ("flow", "alpha.json")
            return json.loads(json.dumps(self.document))

    prior = load_scenario("pool")
    np.testing.assert_array_equal(sim_stage.twin_theta(prior, Inputs({})),
                                  common.twin_theta(prior))
    cfg = load_scenario("pool", ["flow.estimator.twin_parameters=estimated"])
    estimated = common.twin_theta(cfg) * 1.01
    got = sim_stage.twin_theta(cfg, Inputs({"twin": {"theta": estimated.tolist()}}))
    np.testing.assert_array_equal(got, estimated)
    with pytest.raises(FileNotFoundError, match="no estimated twin"):
        sim_stage.twin_theta(cfg, Inputs({"estimated": []}))
