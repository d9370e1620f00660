"""Tests of the survey log and the flow estimator of eq (4)-(7) (dtrepro.survey, .estimation)."""

from __future__ import annotations

import dataclasses
import inspect
import shutil

import numpy as np
import pytest

from dtrepro import dynamics as dyn
from dtrepro import estimation as est
from dtrepro import flow, survey
from dtrepro.config import EstimatorConfig, SensorConfig, SurveyConfig
from dtrepro.estimation.lsq import _gauss_newton
from dtrepro.estimation.problem import _field_change_function, _Problem
from dtrepro.estimation.twin_model import _TwinModel

# the heavy (pool-size) tests use CasADi's JIT when a C compiler is there; results are identical
BACKEND = "jit" if shutil.which("gcc") or shutil.which("cc") else "vm"

# the configured estimator (flow.estimator defaults: the one source of the settings) and sensors
CONFIG = EstimatorConfig()
SENSOR_NOISE = survey.SensorNoise.from_config(SensorConfig())
GUIDANCE = survey.GuidanceGains.from_config(SurveyConfig())


def configured(**changes) -> est.EstimatorSettings:
    """The configured settings with ``changes`` (backend: :data:`BACKEND` unless given)."""
    return dataclasses.replace(est.EstimatorSettings.from_config(CONFIG),
                               **{"backend": BACKEND, **changes})


# pool-like setup (configs/pool.yaml): 4 neurons, ADCP reading of the paper, BlueROV2 Heavy
CENTRES = np.array([[-1.5, 1.5, -1.2], [1.5, 2.5, 0.2], [-1.0, 5.0, 0.4], [2.0, 5.5, -1.4]])
WIDTHS = np.array([1.6, 1.8, 1.7, 1.5])
ADCP_P, ADCP_V = [1.0, 4.6, -0.2], [-0.017, 0.052, -0.038]
STARTS = np.array([[-0.9, 0.5, -0.3], [0.9, 0.5, -0.3], [-1.5, 0.0, -1.0], [1.5, 0.0, -1.0]])
GOALS = STARTS + np.array([0.0, 5.4, 0.0])
LIMITS = [80.0, 80.0, 80.0, 10.0]
WORKSPACE = ([-3.0, -1.0, -1.6], [3.0, 7.0, 0.0])
# the documented perturbed start: no current (ω = 0), centres moved by (0.3, −0.3, 0.2) m,
# widths 15 % too wide
SHIFT, WIDTH_SCALE = np.array([0.3, -0.3, 0.2]), 1.15


def perturbed_start() -> np.ndarray:
    return flow.make_alpha(np.zeros(4), CENTRES + SHIFT, WIDTHS * WIDTH_SCALE)


@pytest.fixture(scope="module")
def truth() -> flow.RBFField:
    return flow.rbf_truth_for_scenario(CENTRES, WIDTHS, ADCP_P, ADCP_V)


@pytest.fixture(scope="module")
def theta() -> np.ndarray:
    return np.tile(dyn.bluerov2_heavy().with_neutral_buoyancy().to_vector(), (4, 1))


@pytest.fixture(scope="module")
def grid(truth):
    return flow.field_on_grid(truth, *WORKSPACE, (17, 19, 5))


def pool_log(truth, theta, noise, seed=0, duration=60.0):
    return survey.run_survey(theta, truth, STARTS, GOALS, duration, 0.05, noise,
                             np.random.default_rng(seed), LIMITS, start_yaw=np.pi / 2,
                             gains=GUIDANCE)


@pytest.fixture(scope="module")
def clean_log(truth, theta):
    return pool_log(truth, theta, survey.NO_NOISE)


@pytest.fixture(scope="module")
def noisy_log(truth, theta):
    return pool_log(truth, theta, SENSOR_NOISE)


def flow_error(grid, alpha) -> np.ndarray:
    points, v_true = grid
    return np.linalg.norm(v_true - flow.rbf_velocity(points, alpha), axis=1)


def small_log(field, noise=survey.NO_NOISE, duration=20.0, dt=0.1, seed=3, gains=GUIDANCE):
    theta = dyn.bluerov2_heavy().with_neutral_buoyancy().to_vector()
    starts = np.array([[0.0, 0.0, -0.8], [1.0, 0.0, -0.6]])
    goals = starts + np.array([0.5, 2.0, -0.2])
    log = survey.run_survey(np.tile(theta, (2, 1)), field, starts, goals, duration, dt, noise,
                            np.random.default_rng(seed), LIMITS, gains=gains)
    return log, theta


# --------------------------------------------------------------------------- data side
def test_survey_log_shapes_and_sensor_noise(truth, theta, clean_log):
    log = clean_log
    assert log.n_vehicles == 4 and log.n_steps == 1200 and log.dt == 0.05
    assert log.position_meas.shape == (1201, 4, 3) and log.tau_applied.shape == (1200, 4, 4)
    np.testing.assert_array_equal(log.initial_velocity, 0.0)
    np.testing.assert_allclose(log.position_meas[0], STARTS, atol=0)
    # the vehicles stay submerged (the twin model has no surface) and travel towards the goals
    assert np.all(log.position_meas[:, :, 2] < -0.125)
    assert np.all(log.position_meas[-1, :, 1] - STARTS[:, 1] > 3.5)
    assert np.all(np.abs(log.tau_applied) <= np.array(LIMITS) + 1e-12)
    # same seed, noise on: the measurement errors have the configured spread
    noisy = pool_log(truth, theta, SENSOR_NOISE, seed=11)
    rerun = pool_log(truth, theta, SENSOR_NOISE, seed=11)
    np.testing.assert_array_equal(noisy.position_meas, rerun.position_meas)
    with pytest.raises(ValueError):
        dataclasses.replace(log, dt=0.1)  # times no longer spaced by dt


def test_schedule_and_residual_count():
    settings = configured(estimate_start=False)
    sched = est.sample_schedule(1200, 4, settings)
    np.testing.assert_array_equal(sched.window_end_steps, [200, 400, 600, 800, 1000, 1200])
    np.testing.assert_array_equal(sched.relative_steps[0], np.arange(20, 201, 20))
    np.testing.assert_array_equal(sched.relative_steps[:, -1], sched.window_end_steps)
    assert sched.pairs == ((0, 1), (1, 2), (2, 3), (3, 0))
    # paper eq (6): 3 (N M + |pairs| M S) = 3 (24 + 240) = 792 rows (PITFALLS' count)
    assert 3 * (4 * 6 + len(sched.pairs) * 6 * 10) == 792
    assert est.ring_pairs(2) == ((0, 1),) and est.ring_pairs(1) == ()
    with pytest.raises(ValueError):
        est.sample_schedule(30, 4, settings)


def test_no_current_gives_zero_motion_integral_errors():
    """Eq (4) with twin θ = plant θ and no current: dead reckoning is exact, δ^E = 0."""
    log, theta = small_log(flow.UniformField([0.0, 0.0, 0.0]))
    errors = est.motion_integral_errors(log, theta, configured(windows=4))
    assert errors.absolute.shape == (2, 4, 1, 3) and errors.relative.shape == (1, 4, 10, 3)
    np.testing.assert_allclose(errors.vector, 0.0, atol=1e-12)


def test_uniform_current_errors_grow_with_the_drift():
    """A uniform current v0: e^A(t^m) ≈ v0 (t^m − t^0) minus the start-up lag (τ ≈ 1.5 s)."""
    v0 = np.array([0.03, -0.02, 0.01])
    log, theta = small_log(flow.UniformField(v0), duration=40.0)
    errors = est.motion_integral_errors(log, theta, configured(windows=4))
    t_end = log.t[errors.schedule.window_end_steps]
    expected = v0[None, None, :] * t_end[None, :, None]
    lag = np.linalg.norm(v0) * 2.0 * 1.45
    assert np.max(np.abs(errors.absolute[:, :, 0, :] - expected)) < lag
    assert np.max(np.abs(errors.relative)) < 0.1 * np.max(np.abs(errors.absolute))


def test_constant_current_fit_recovers_a_uniform_current():
    v0 = np.array([0.03, -0.02, 0.01])
    log, theta = small_log(flow.UniformField(v0), duration=40.0)
    fit = est.fit_constant_current(log, theta, configured(windows=4))
    np.testing.assert_allclose(fit, v0, atol=1e-9)


# --------------------------------------------------------------------------- known answers
def test_noise_free_recovery_from_a_perturbed_start(truth, theta, clean_log, grid):
    """In-model truth, no noise, twin θ = plant θ: α* to 1e-8 from ω = 0, shifted centres and
    widths 15 % off, using only the log."""
    start = perturbed_start()
    assert np.max(np.abs(start - truth.alpha)) > 0.25
    e = est.estimate_flow(clean_log, theta, start, configured())
    assert e.converged and e.status == "converged", e.status
    np.testing.assert_allclose(e.alpha, truth.alpha, rtol=0, atol=1e-8)
    np.testing.assert_allclose(e.start_offsets, 0.0, atol=1e-8)
    assert e.residual_norm < 1e-8 < e.initial_residual_norm
    assert e.n_residuals == 792 + 12  # eq (6) plus the three start rows per vehicle
    assert np.max(flow_error(grid, e.alpha)) < 1e-9
    assert e.singular_values.size == 20 and e.singular_values.min() > 0
    np.testing.assert_array_equal(e.initial_alpha, start)
    # the history is finite and ends with a negligible step
    assert all(np.isfinite(h["residual_norm"]) for h in e.history)
    assert e.history[-1]["step_norm"] <= 0.3


def test_noise_free_weights_only_with_the_true_layout(truth, theta, clean_log):
    start = truth.alpha.copy()
    start[:, 0] = 0.0
    e = est.estimate_flow(clean_log, theta, start,
                          configured(free="weights", estimate_start=False))
    assert e.converged
    np.testing.assert_allclose(e.alpha, truth.alpha, rtol=0, atol=1e-8)
    assert e.singular_values.size == 4
    assert e.n_residuals == 792


def test_start_offsets_carry_over_between_phases(theta, noisy_log):
    """A second estimate given the first one's α̂ and start offsets starts at its residual (known
    answer: the same point), and the weights-first start hands its phase-1 offsets to phase 2
    (no jump of the residual at the phase change)."""
    settings = configured(free="weights", max_iterations=3)
    first = est.estimate_flow(noisy_log, theta, perturbed_start(), settings)
    assert np.max(np.abs(first.start_offsets)) > 1e-3  # the offsets moved
    again = est.estimate_flow(noisy_log, theta, first.alpha, settings, first.start_offsets)
    assert again.initial_residual_norm == pytest.approx(first.residual_norm, rel=1e-9)
    fresh = est.estimate_flow(noisy_log, theta, first.alpha, settings)
    assert fresh.initial_residual_norm > 1.05 * first.residual_norm
    two = est.estimate_flow_weights_first(
        noisy_log, theta, perturbed_start(),
        configured(max_iterations=1), weight_iterations=3)
    phase1 = [h for h in two.history if h["phase"] == "weights"]
    phase2 = [h for h in two.history if h["phase"] == "all"]
    assert phase2[0]["residual_norm"] <= phase1[-1]["residual_norm"]
    with pytest.raises(ValueError):
        est.estimate_flow(noisy_log, theta, first.alpha, settings, np.zeros((3, 3)))


def test_default_noise_degrades_gracefully_and_beats_the_baseline(truth, theta, noisy_log,
                                                                 grid):
    """2 cm / 1 cm / 0.5° noise, 4 AUVs, 60 s: e_c mean over the work space ~1e-3 m/s; the
    constant current fitted to the same data is ≥ 10x worse."""
    settings = configured()
    e = est.estimate_flow(noisy_log, theta, perturbed_start(), settings)
    assert e.converged, e.status
    e_c = flow_error(grid, e.alpha)
    speed = np.linalg.norm(grid[1], axis=1).mean()
    assert 0.03 < speed < 0.07  # in-model truth of ~5 cm/s mean speed
    assert e_c.mean() < 2e-3
    assert e_c.max() < 1e-2
    v0 = est.fit_constant_current(noisy_log, theta, settings)
    baseline = np.linalg.norm(grid[1] - v0, axis=1)
    assert baseline.mean() > 10 * e_c.mean()
    # the residual is at the noise level: rms ~ the 2 cm sensor noise
    rms = e.residual_norm / np.sqrt(e.n_residuals)
    assert 0.01 < rms < 0.04


def test_plain_gauss_newton_from_a_poor_start_reports_divergence(theta, noisy_log):
    """Eq (7) literally (λ = 1, no safeguard, unweighted residual) from a poor start: a status,
    never NaN. (With the configured 1/σ axis weights the same start ends rank deficient at the
    third linearisation instead of leaving the admissible widths at the second.)"""
    poor = flow.make_alpha(np.full(4, 0.3), CENTRES + SHIFT, WIDTHS * WIDTH_SCALE)
    literal = configured(method="gn", axis_weights=(1.0, 1.0, 1.0))
    gn = est.estimate_flow(noisy_log, theta, poor, literal)
    assert not gn.converged and gn.status.startswith("diverged"), gn.status
    assert np.all(np.isfinite(gn.alpha)) and np.isfinite(gn.residual_norm)
    assert gn.residual_norm <= gn.initial_residual_norm  # the best iterate is returned
    # from ω = 0 the centre and width columns of L vanish: LᵀL is singular
    rank = est.estimate_flow(noisy_log, theta, perturbed_start(), literal)
    assert rank.status.startswith("rank_deficient") and np.all(np.isfinite(rank.alpha))
    # the safeguarded default converges from the same poor start
    lm = est.estimate_flow(noisy_log, theta, poor, dataclasses.replace(literal, method="lm"))
    assert lm.converged and lm.residual_norm < 0.05 * gn.residual_norm


def test_estimator_never_reads_the_truth(truth, theta, clean_log, monkeypatch):
    """The estimator's inputs are the log, θ_twin, α^(0) and settings; numeric field
    evaluations are disabled while it runs."""
    assert list(inspect.signature(est.estimate_flow).parameters) == [
        "log", "twin_theta", "initial_alpha", "settings", "initial_start_offsets",
        "frozen_layout"]
    assert [f.name for f in dataclasses.fields(survey.SurveyLog)] == [
        "t", "position_meas", "yaw_meas", "tau_applied", "initial_velocity", "dt"]

    def forbidden(*args, **kwargs):
        raise AssertionError("the estimator evaluated a numeric flow field")

    for name in ("rbf_velocity", "rbf_velocity_and_jacobian"):
        monkeypatch.setattr(flow, name, forbidden)
    for cls in (flow.RBFField, flow.UniformField, flow.VortexField):
        monkeypatch.setattr(cls, "velocity", forbidden)
        monkeypatch.setattr(cls, "velocity_and_jacobian", forbidden)
    e = est.estimate_flow(clean_log, theta, perturbed_start(), configured(max_iterations=2))
    assert e.iterations == 2 and e.status == "max_iterations"
    # the data-driven start as well: its inputs are the same, and it evaluates no numeric field
    assert list(inspect.signature(est.estimate_flow_local_currents).parameters) == [
        "log", "twin_theta", "initial_alpha", "settings", "segment_s"]
    local = est.estimate_flow_local_currents(
        clean_log, theta, perturbed_start(), configured(max_iterations=1), CONFIG.init_segment_s)
    assert local.iterations == 1 and local.init_iterations > 0
    # the field-space stop evaluates the estimate's own eq (3) field with CasADi only
    fts = est.estimate_flow(clean_log, theta, perturbed_start(),
                            configured(max_iterations=2, field_tol_mps=1e-4))
    assert fts.iterations == 2 and "field_change_mps" in fts.history[0]
    # the family's own data-driven start (the default): no α^(0) at all, no field evaluation
    assert list(inspect.signature(est.estimate_flow_data_start).parameters) == [
        "log", "twin_theta", "n_neurons", "settings", "family", "segment_s", "rng"]
    # random layouts (session 7's "box"): two starts screened, one iteration each
    family = dataclasses.replace(est.FamilySettings.from_config(CONFIG.family), n_starts=2,
                                 n_screened=2, screen_iterations=1, centre_placement="box")
    data = est.estimate_flow_data_start(clean_log, theta, 4, configured(max_iterations=2),
                                        family, CONFIG.init_segment_s, np.random.default_rng(0))
    assert data.alpha.shape == (4, 5) and data.selected_n_neurons == 4
    assert data.iterations == 2 and data.discarded_screen_iterations == 1
    assert data.covariance.shape == (np.count_nonzero(data.free_mask),) * 2
    # the default incremental start: one deterministic start per segment length, none discarded
    family = dataclasses.replace(family, centre_placement="incremental")
    data = est.estimate_flow_data_start(clean_log, theta, 4, configured(max_iterations=2),
                                        family, CONFIG.init_segment_s, np.random.default_rng(0))
    assert data.alpha.shape == (4, 5) and data.iterations <= 2
    assert data.discarded_screen_iterations == 0


def test_local_currents_recover_a_uniform_current_without_noise():
    """Known answer: noise-free log under a uniform current (in the segment model's class) with
    twin = plant: every segment's current is the true one and the first segments' starts are
    the measured starts."""
    v = np.array([0.08, -0.05, 0.02])
    # the gentle guidance this known answer was calibrated with (with the configured 100 N/m,
    # 200 N·s/m two of the twelve segments come out 2.8e-4 m/s off)
    gentle = survey.GuidanceGains(kp_n_per_m=30.0, kd_n_s_per_m=40.0, max_speed_mps=0.15)
    log, theta = small_log(flow.UniformField(v), duration=12.0, gains=gentle)
    lc = est.local_currents(log, theta, segment_s=2.0, axis_weights=CONFIG.axis_weights)
    assert lc.currents.shape == (2 * 6, 3) and lc.positions.shape == (12, 3)
    np.testing.assert_allclose(lc.currents, np.tile(v, (12, 1)), rtol=0, atol=2e-4)
    np.testing.assert_allclose(lc.start_offsets, 0.0, atol=1e-4)
    assert 1 <= lc.iterations <= 10
    assert np.all(np.linalg.eigvalsh(lc.information) > 0)
    with pytest.raises(ValueError):
        est.local_currents(log, theta, 0.2, CONFIG.axis_weights)  # 2 steps per segment


def test_static_rbf_fit_recovers_the_field_from_its_samples(truth):
    """Known answer: exact current samples of the in-model truth at scattered points give back
    α* (weights first with the perturbed layout, then all 5P; the layout prior switched off)."""
    rng = np.random.default_rng(5)
    points = rng.uniform(*WORKSPACE, size=(120, 3))
    information = np.tile(np.eye(3) * 1e4, (120, 1, 1))
    samples = est.LocalCurrents(points, truth.velocity(points), information, np.zeros((4, 3)), 0)
    alpha, iterations = est.fit_rbf_to_currents(samples, perturbed_start(), configured(),
                                                layout_prior_m=float("inf"))
    np.testing.assert_allclose(alpha, truth.alpha, rtol=0, atol=1e-6)
    assert iterations >= 2
    # the default weak prior (0.5 m) pulls the layout towards the start, but stays close
    pulled, _ = est.fit_rbf_to_currents(samples, perturbed_start(), configured())
    assert 1e-4 < np.max(np.abs(pulled - truth.alpha)) < 0.3
    with pytest.raises(ValueError):
        est.fit_rbf_to_currents(samples, perturbed_start(), configured(), layout_prior_m=0.0)


def test_local_currents_start_and_statistical_stop(truth, theta, noisy_log, grid):
    """The data-driven start reaches the eq (7) minimum in fewer eq (7) iterations than the
    documented start, reports its own iterations and seconds, and the statistical stop ends
    earlier than the relative tolerance at the same e_c (within 5 %)."""
    base = configured()
    direct = est.estimate_flow(noisy_log, theta, perturbed_start(), base)
    local = est.estimate_flow_local_currents(
        noisy_log, theta, perturbed_start(), dataclasses.replace(base, lm_initial_damping=1e-3),
        CONFIG.init_segment_s)
    assert local.converged, local.status
    assert local.iterations < direct.iterations
    assert local.init_iterations > 0 and 0 < local.init_seconds < local.seconds
    np.testing.assert_array_equal(local.initial_alpha, perturbed_start())
    assert local.residual_norm == pytest.approx(direct.residual_norm, rel=1e-3)
    e_direct, e_local = flow_error(grid, direct.alpha).mean(), flow_error(grid, local.alpha).mean()
    assert e_local == pytest.approx(e_direct, rel=0.05)
    stat = est.estimate_flow(noisy_log, theta, perturbed_start(),
                             dataclasses.replace(base, stat_tol=0.01))
    assert stat.converged and stat.iterations <= direct.iterations
    assert flow_error(grid, stat.alpha).mean() == pytest.approx(e_direct, rel=0.05)


def test_field_space_stop_recovers_the_truth_and_measures_the_field_change():
    """Known answer: noise-free log of an in-model truth (twin = plant). A tight field-space
    stop (1e-7 m/s) recovers α* in no more iterations than the relative tolerance; a loose one
    (1e-5 m/s) stops far earlier with the current at the surveyed positions recovered (to
    < 1 % of the start's error) but not α (a field-space rule, not a parameter-space one); the
    recorded change of every accepted step is the rms change of eq (3) at those positions."""
    alpha = flow.make_alpha([0.4, -0.3, 0.2], [[0, 1, -1], [1, 2, 0], [-1, 1.5, -0.5]],
                            [1.5, 1.6, 1.3])
    log, theta = small_log(flow.RBFField(alpha), duration=20.0)
    start = alpha.copy()
    start[:, 0] *= 0.5
    start[:, 1:4] += 0.1
    # unweighted, no extra damping after halved steps, the damped step without geodesic
    # acceleration (session 7's): the settings this known answer was calibrated with (with the
    # configured 1/σ weights and backtrack factor the tight stop ends 1.0e-5 from α*, after 46
    # iterations instead of 30)
    base = configured(windows=3, axis_weights=(1.0, 1.0, 1.0), backtrack_damping_factor=1.0,
                      lm_acceleration="none")
    ref = est.estimate_flow(log, theta, start, base)
    assert ref.converged
    tight = est.estimate_flow(log, theta, start, dataclasses.replace(base, field_tol_mps=1e-7))
    assert tight.converged and tight.iterations <= ref.iterations
    np.testing.assert_allclose(tight.alpha, alpha, rtol=0, atol=1e-5)
    changes = [h["field_change_mps"] for h in tight.history if h["accepted"]]
    assert all(c >= 0 for c in changes) and changes[-1] <= 1e-7 < changes[0]
    assert all(np.isnan(h["field_change_mps"]) for h in tight.history if not h["accepted"])
    loose = est.estimate_flow(log, theta, start, dataclasses.replace(base, field_tol_mps=1e-5))
    assert loose.converged and 2 * loose.iterations <= ref.iterations
    points = log.position_meas.reshape(-1, 3)
    v_true = flow.rbf_velocity(points, alpha)

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((flow.rbf_velocity(points, a) - v_true) ** 2, 1))))

    assert rms(loose.alpha) < 0.01 * rms(start) and np.max(np.abs(loose.alpha - alpha)) > 1e-2
    # the measure itself: rms over the points of ‖v(p; α_new) − v(p; α_old)‖ (m/s)
    problem = _Problem(log, theta, base, "rbf", start.ravel(), np.ones(15, dtype=bool))
    sampled = log.position_meas[problem.model.steps].reshape(-1, 3)
    change = _field_change_function(problem, sampled)
    z_new = problem.z0.copy()
    z_new[:15] = alpha.ravel()
    expected = np.sqrt(np.mean(np.sum((flow.rbf_velocity(sampled, alpha)
                                       - flow.rbf_velocity(sampled, start)) ** 2, axis=1)))
    assert change(problem.z0, z_new) == pytest.approx(expected, rel=1e-12)


@pytest.mark.skipif(BACKEND != "jit", reason="no C compiler for CasADi's JIT")
def test_vm_and_jit_backends_agree():
    alpha = flow.make_alpha([0.4, -0.3, 0.2], [[0, 1, -1], [1, 2, 0], [-1, 1.5, -0.5]],
                            [1.5, 1.6, 1.3])
    log, theta = small_log(flow.RBFField(alpha), duration=12.0)
    start = alpha.copy()
    start[:, 0] *= 0.5
    start[:, 1:4] += 0.1
    out = [est.estimate_flow(log, theta, start, configured(windows=3, backend=b))
           for b in ("vm", "jit")]
    assert out[0].iterations == out[1].iterations
    np.testing.assert_allclose(out[0].alpha, out[1].alpha, rtol=0, atol=1e-10)


def test_settings_validation():
    with pytest.raises(ValueError):
        configured(field_tol_mps=-1e-4)
    with pytest.raises(ValueError):
        configured(free="centres")
    with pytest.raises(ValueError):
        configured(method="newton")
    with pytest.raises(ValueError):
        configured(axis_weights=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError):
        configured(stat_tol=-1.0)
    s = configured(pairs=[[0, 2], [1, 3]])
    assert s.pairs == ((0, 2), (1, 3))
    with pytest.raises(ValueError):
        est.sample_schedule(1200, 2, s)  # the pairs name vehicles 2 and 3 of a two-vehicle log


def test_settings_have_one_source_the_config():
    """Every estimator setting the config defines is copied from it (no library default of its
    own), and so is the sensor noise: changing the config changes the settings."""
    config_fields = set(EstimatorConfig.model_fields)
    for f in dataclasses.fields(est.EstimatorSettings):
        name = "windows_M" if f.name == "windows" else f.name
        has_default = f.default is not dataclasses.MISSING
        assert has_default != (name in config_fields), f.name  # config field xor own default
    changed = CONFIG.model_copy(update={"windows_M": 4, "axis_weights": [1.0, 2.0, 3.0],
                                        "backtrack_damping_factor": 2.0, "backend": "vm",
                                        "current_at": "model", "method": "gn"})
    s = est.EstimatorSettings.from_config(changed)
    assert (s.windows, s.axis_weights, s.backtrack_damping_factor) == (4, (1.0, 2.0, 3.0), 2.0)
    assert (s.backend, s.current_at, s.method) == ("vm", "model", "gn")
    for name in config_fields & {f.name for f in dataclasses.fields(s)}:
        assert getattr(s, name) == getattr(changed, name) or name == "axis_weights", name
    # the library's functions take no keyword default named like a config field either
    for module in (est, survey):
        for _, function in inspect.getmembers(module, inspect.isfunction):
            for p in inspect.signature(function).parameters.values():
                assert p.default is p.empty or p.name not in config_fields, (function, p.name)
    assert not any(f.default is not dataclasses.MISSING
                   for f in dataclasses.fields(survey.SensorNoise))
    noise = survey.SensorNoise.from_config(SensorConfig(yaw_sigma_deg=2.0,
                                                        yaw_rate_sigma_deg_s=1.0))
    assert noise.yaw_sigma_rad == pytest.approx(np.radians(2.0), rel=1e-15)
    assert noise.yaw_rate_sigma_rad_s == pytest.approx(np.radians(1.0), rel=1e-15)
    assert (noise.position_sigma_m, noise.depth_sigma_m, noise.velocity_sigma_mps) == (
        0.02, 0.01, 0.005)
    gains = survey.GuidanceGains.from_config(SurveyConfig(guidance_kp_n_per_m=7.0,
                                                          guidance_kd_n_s_per_m=9.0,
                                                          guidance_max_speed_mps=0.3))
    assert (gains.kp_n_per_m, gains.kd_n_s_per_m, gains.max_speed_mps) == (7.0, 9.0, 0.3)
    assert [f.name for f in dataclasses.fields(survey.GuidanceGains)
            if f.default is dataclasses.MISSING] == ["kp_n_per_m", "kd_n_s_per_m", "max_speed_mps"]
    # the sampling cap to a short log
    short = configured().fit_sampling_to_log(30)
    assert (short.samples_per_window, short.absolute_samples_per_window) == (5, 1)


def test_compiled_survey_equals_the_numpy_survey(truth, theta):
    """The survey's compiled RK4 step is the numpy eq (1) step (same noise draws)."""
    args = (theta, truth, STARTS, GOALS, 10.0, 0.05, SENSOR_NOISE)
    fast = survey.run_survey(*args, np.random.default_rng(4), LIMITS, start_yaw=np.pi / 2,
                             gains=GUIDANCE)
    slow = survey.run_survey(*args, np.random.default_rng(4), LIMITS, start_yaw=np.pi / 2,
                             gains=GUIDANCE, compiled=False)
    np.testing.assert_allclose(fast.position_meas, slow.position_meas, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.tau_applied, slow.tau_applied, rtol=0, atol=1e-7)


def test_compiled_backend_equals_the_vm(truth, theta):
    """backend="jit" (generated C, disk-cached) evaluates the same eq (4)-(7) model as the VM."""
    if BACKEND != "jit":
        pytest.skip("no C compiler: only the VM is available")
    log = pool_log(truth, theta, SENSOR_NOISE, seed=5, duration=12.0)
    results = [
        est.estimate_flow(log, theta, perturbed_start(),
                          configured(max_iterations=2, samples_per_window=5, backend=backend))
        for backend in ("vm", "jit")
    ]
    np.testing.assert_allclose(results[1].alpha, results[0].alpha, rtol=0, atol=1e-9)
    assert results[1].iterations == results[0].iterations


# --------------------------------------------------------------------------- measured-track reading
def test_measured_track_sensitivities_match_finite_differences():
    """The anchored step (current along the measured track, eq 4's P(p_i(t), α)) has exact
    sensitivities: ∂positions/∂(α, start) equal central differences of the positions."""
    alpha = flow.make_alpha([0.4, -0.3, 0.2], [[0, 1, -1], [1, 2, 0], [-1, 1.5, -0.5]],
                            [1.5, 1.6, 1.3])
    log, theta = small_log(flow.RBFField(alpha), noise=SENSOR_NOISE, duration=8.0)
    settings = configured(windows=2, samples_per_window=4, current_at="measured")
    schedule = est.sample_schedule(log.n_steps, log.n_vehicles, settings)
    sens_index = tuple(range(alpha.size))
    model = _TwinModel(log, theta, schedule, "rbf", alpha.size, sens_index, True, "vm",
                           "measured")
    params = alpha.ravel() * 1.1 + 0.05
    offsets = np.array([[0.01, -0.02, 0.005], [-0.01, 0.0, 0.02]])
    _, sens = model.positions_and_sensitivities(params, offsets)
    h = 1e-6
    for k in range(alpha.size):
        dp = np.zeros_like(params)
        dp[k] = h
        fd = (model.positions(params + dp, offsets)
              - model.positions(params - dp, offsets)) / (2 * h)
        np.testing.assert_allclose(sens[..., k], fd, rtol=1e-5, atol=1e-8)
    for i in range(2):
        for a in range(3):
            do = np.zeros_like(offsets)
            do[i, a] = h
            fd = (model.positions(params, offsets + do)
                  - model.positions(params, offsets - do)) / (2 * h)
            np.testing.assert_allclose(sens[i, ..., alpha.size + a], fd[i], rtol=1e-5, atol=1e-8)


def test_measured_track_takes_the_current_at_the_measured_positions():
    """On a noise-free log both readings replay the plant at α*; with noisy positions only the
    measured-track model moves with them (the current is looked up along the measured track)."""
    alpha = flow.make_alpha([0.4, -0.3, 0.2], [[0, 1, -1], [1, 2, 0], [-1, 1.5, -0.5]],
                            [1.5, 1.6, 1.3])
    clean, theta = small_log(flow.RBFField(alpha), duration=8.0)
    settings = configured(windows=2, samples_per_window=4)
    schedule = est.sample_schedule(clean.n_steps, clean.n_vehicles, settings)
    replay = {}
    for mode in ("measured", "model"):
        model = _TwinModel(clean, theta, schedule, "rbf", alpha.size, (), False, "vm",
                               mode)
        replay[mode] = model.positions(alpha.ravel())
        measured = clean.position_meas[model.steps].transpose(1, 0, 2)
        np.testing.assert_allclose(replay[mode], measured, rtol=0, atol=1e-9)
    # the track after t^0 displaced by 1 m in x (same start): only the measured-track replay,
    # which looks the current up there, changes; the model reading never reads it
    track = clean.position_meas.copy()
    track[1:, :, 0] += 1.0
    shifted = dataclasses.replace(clean, position_meas=track)
    for mode in ("measured", "model"):
        model = _TwinModel(shifted, theta, schedule, "rbf", alpha.size, (), False, "vm", mode)
        change = np.max(np.abs(model.positions(alpha.ravel()) - replay[mode]))
        assert change > 1e-3 if mode == "measured" else change == 0.0


def test_backtracked_steps_raise_the_damping():
    """LM safeguard: a step accepted after k halvings multiplies μ by factor^k (from ≥ 1e-6)."""
    def res_jac(z):
        x, y = z
        return np.array([10 * (y - x * x), 1 - x]), np.array([[-20 * x, 10.0], [-1.0, 0.0]])

    out = {}
    for factor in (1.0, 4.0):
        settings = configured(backtrack_damping_factor=factor, delta_alpha=1e-10,
                                         rel_tol=1e-12, max_iterations=200,
                                         lm_initial_damping=1e-8)
        out[factor] = _gauss_newton(lambda z: res_jac(z)[0], res_jac,
                                        np.array([-1.2, 1.0]), 2, lambda z: True, settings)
        np.testing.assert_allclose(out[factor].z, [1.0, 1.0], atol=1e-6)
    raised = [h for h in out[4.0].history if h["accepted"] and h["backtracks"] > 0]
    assert raised, "the Rosenbrock valley needs halved steps"
    for h in raised:
        assert h["damping"] >= 1e-6 * 4.0 ** h["backtracks"]
    with pytest.raises(ValueError):
        configured(backtrack_damping_factor=0.5)


def test_start_weight_prior_keeps_an_unseen_neuron_small(truth):
    """Samples that one neuron hardly sees (far from them) leave its ω free; the start's weight
    prior keeps it near zero instead of a huge value cancelling at the samples."""
    rng = np.random.default_rng(7)
    points = rng.uniform([-2.0, 0.0, -1.2], [0.0, 3.0, -0.2], size=(80, 3))
    information = np.tile(np.eye(3) * 1e4, (80, 1, 1))
    samples = est.LocalCurrents(points, truth.velocity(points)
                                + rng.normal(0.0, 0.01, (80, 3)), information, np.zeros((4, 3)), 0)
    start = perturbed_start()
    start[3, 1:4] = [9.0, 9.0, -0.8]   # a neuron ~8 m from every sample
    free, _ = est.fit_rbf_to_currents(samples, start, configured())
    held, _ = est.fit_rbf_to_currents(
        samples, start, configured(start_weight_prior_m3ps=20.0))
    assert abs(held[3, 0]) < 5.0 < abs(free[3, 0])
    # the samples' field is still fitted as well (to the noise)
    for alpha in (free, held):
        fit = np.linalg.norm(flow.rbf_velocity(points, alpha) - truth.velocity(points), axis=1)
        assert fit.mean() < 0.01


def test_geodesic_acceleration_follows_a_curved_valley_in_fewer_iterations():
    """Transtrum's geodesic acceleration on the Rosenbrock residual (a curved, narrow valley like
    eq 7's ω–σ valley): the same minimum, in fewer iterations than the damped step alone, and
    the correction is used (2‖a‖/‖v‖ ≤ 0.75, recorded) on most iterations."""
    def res_jac(z):
        x, y = z
        return np.array([10 * (y - x * x), 1 - x]), np.array([[-20 * x, 10.0], [-1.0, 0.0]])

    runs = {}
    for mode in ("none", "geodesic"):
        settings = configured(lm_acceleration=mode, delta_alpha=1e-10, rel_tol=1e-12,
                              max_iterations=200, lm_initial_damping=1e-3)
        runs[mode] = _gauss_newton(lambda z: res_jac(z)[0], res_jac,
                                       np.array([-1.2, 1.0]), 2, lambda z: True, settings)
        np.testing.assert_allclose(runs[mode].z, [1.0, 1.0], atol=1e-6)
        assert runs[mode].converged
    assert runs["geodesic"].iterations < runs["none"].iterations
    ratios = [h["acceleration_ratio"] for h in runs["geodesic"].history
              if "acceleration_ratio" in h]
    assert ratios and np.median(ratios) < 0.75
    assert all("acceleration_ratio" not in h for h in runs["none"].history)


def test_eq7_speed_prior_rows_and_their_jacobian():
    """With ``prior_peak_speed_mps`` = S, eq (7)'s residual gains one row per neuron,
    s ω_p / (e σ_p² S) (s the residual scale), and its Jacobian those rows' exact derivatives
    in the free unknowns; the error rows are untouched. Without it there is no such row."""
    alpha = flow.make_alpha(np.array([0.3, -0.2]), np.array([[0.5, 1.0, -0.7], [1.2, 2.0, -0.4]]),
                            np.array([1.2, 1.5]))
    log, theta = small_log(flow.RBFField(alpha), duration=8.0)
    plain = configured(backend="vm", estimate_start=True)
    with_prior = dataclasses.replace(plain, prior_peak_speed_mps=0.4, prior_residual_scale=0.02)
    free = np.ones(alpha.size, dtype=bool)
    free[3] = False  # a frozen centre coordinate has no column
    base = _Problem(log, theta, plain, "rbf", alpha.ravel(), free)
    problem = _Problem(log, theta, with_prior, "rbf", alpha.ravel(), free)
    assert problem.n_residuals == base.n_residuals + 2 and base.n_prior == 0
    z = problem.z0 + 0.01 * np.random.default_rng(1).normal(size=problem.z0.size)
    r, jac = problem.residual_and_jacobian(z)
    r0, jac0 = base.residual_and_jacobian(z)
    np.testing.assert_array_equal(r[:-2], r0)
    np.testing.assert_array_equal(jac[:-2], jac0)
    params = problem.split(z)[0].reshape(-1, 5)
    expected = 0.02 * params[:, 0] / (np.e * params[:, 4] ** 2 * 0.4)
    np.testing.assert_allclose(r[-2:], expected, rtol=1e-14)
    np.testing.assert_allclose(problem.residual(z), r, rtol=0, atol=1e-12)
    step = 1e-7
    central = np.column_stack([(problem.residual(z + step * e)[-2:]
                                - problem.residual(z - step * e)[-2:]) / (2 * step)
                               for e in np.eye(z.size)])  # fmt: skip
    np.testing.assert_allclose(jac[-2:], central, rtol=1e-6, atol=1e-9)


def test_compiled_keys_cover_every_estimator_module_a_builder_imports():
    """A C library of the estimator is keyed on the source of the module its builder lives in
    and of every module that one imports, transitively: modules inside the package are
    followed by their dotted names (a stale library must never be loaded)."""
    from dtrepro import compiled

    files = compiled.module_source_files("dtrepro.estimation.twin_model")
    assert {"estimation.twin_model", "estimation.sampling", "estimation.settings", "dynamics",
            "flow", "compiled"} <= set(files)
    assert all(path.is_file() for path in files.values())
    assert "estimation.segment_currents" in compiled.module_source_files(
        "dtrepro.estimation.segment_currents")
    assert (compiled.model_source_digest("dtrepro.estimation.twin_model")
            != compiled.model_source_digest("dtrepro.estimation.segment_currents"))
