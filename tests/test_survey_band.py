"""The surface-band data rule of eq (4)-(7) (``flow.estimator.surface_band_samples``).

A sample whose measured depth lies in the twin's own hull band (z_meas > −h/2 − margin, h the
twin's ``hull_height_m``) is one the submerged twin model cannot explain; with ``exclude`` a
vehicle's eq (4)-(5) rows are left out from its first such sample on, and every local-current
segment holding one is not fitted.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dtrepro import dynamics as dyn
from dtrepro import estimation as est
from dtrepro import survey
from dtrepro.config import ConfigError, EstimatorConfig, load_scenario
from dtrepro.estimation.problem import _Problem
from dtrepro.flow import UniformField

HULL = dyn.THETA_INDEX["hull_height_m"]


def settings(**changes) -> est.EstimatorSettings:
    """The configured estimator settings (a short log: 4 windows, 5 instants each)."""
    base = est.EstimatorSettings.from_config(EstimatorConfig())
    return dataclasses.replace(base, **{"windows": 4, "samples_per_window": 5,
                                        "absolute_samples_per_window": 5, "backend": "vm",
                                        **changes})


def synthetic_log(depths: np.ndarray, dt: float = 0.1) -> survey.SurveyLog:
    """A log whose measured depths are ``depths`` (K+1, N); x, y on a line, no thrust."""
    k1, n = depths.shape
    positions = np.zeros((k1, n, 3))
    positions[:, :, 0] = np.arange(n)[None, :]
    positions[:, :, 1] = 0.01 * np.arange(k1)[:, None]
    positions[:, :, 2] = depths
    return survey.SurveyLog(t=np.arange(k1) * dt, position_meas=positions,
                            yaw_meas=np.zeros((k1, n)), tau_applied=np.zeros((k1 - 1, n, 4)),
                            initial_velocity=np.zeros((n, 4)), dt=dt)


def twin(n: int, hull_m: float = 0.15) -> np.ndarray:
    theta = np.tile(dyn.bluerov2_heavy().with_neutral_buoyancy().to_vector(), (n, 1))
    theta[:, HULL] = hull_m
    return theta


def test_band_is_the_twins_breach_depth_plus_margin():
    """z_meas > −h/2 − margin with the twin's own h, per vehicle."""
    depths = np.array([[-0.08, -0.07, -0.20], [-0.06, -0.10, -0.16]])
    theta = twin(3)
    theta[2, HULL] = 0.35  # vehicle 2's twin has a taller hull: band from −0.175 m
    band = est.in_surface_band(synthetic_log(depths), theta, 0.0)
    np.testing.assert_array_equal(band, [[False, True, False], [True, False, True]])
    wide = est.in_surface_band(synthetic_log(depths), theta, 0.075)  # z_meas > −h for h = 0.15
    np.testing.assert_array_equal(wide, [[True, True, True], [True, True, True]])
    assert est.excluded_by_rule(synthetic_log(depths), theta,
                                settings(surface_band_samples="keep")) is None


def test_rows_are_dropped_from_a_vehicles_first_band_sample_on_and_none_else():
    """Vehicle 1 enters the band at step 23 and leaves at 30: its absolute rows and the
    relative rows of its pairs (0,1), (1,2) from step 23 on are dropped; nothing else."""
    n, k = 3, 40
    depths = np.full((k + 1, n), -0.5)
    depths[23:30, 1] = -0.05
    log = synthetic_log(depths)
    s = settings()
    schedule = est.sample_schedule(k, n, s)
    kept = est.error_rows_kept(schedule, est.in_surface_band(log, twin(n), 0.0))
    rel_steps = schedule.relative_steps.ravel()
    abs_steps = schedule.absolute_steps.ravel()
    expected_rel = np.array([[not (1 in pair and step >= 23) for step in rel_steps]
                             for pair in schedule.pairs])
    expected_abs = np.array([[not (i == 1 and step >= 23) for step in abs_steps]
                             for i in range(n)])
    expected = np.repeat(np.concatenate([expected_rel.ravel(), expected_abs.ravel()]), 3)
    np.testing.assert_array_equal(kept, expected)
    assert 0 < np.count_nonzero(~kept) < kept.size
    # vehicle 1 left the band at step 30, and its later samples stay out (cumulative windows)
    assert not kept[3 * (len(schedule.pairs) * rel_steps.size) + 3 * abs_steps.size
                    + 3 * (abs_steps.size - 1)]
    counts = est.surface_band_exclusion(log, twin(n), s)
    assert counts["rows_excluded"] == np.count_nonzero(~kept) and counts["rows"] == kept.size
    assert counts["samples_in_band_fraction"] == pytest.approx(7 / (3 * 41))
    none = est.surface_band_exclusion(log, twin(n), settings(surface_band_samples="keep"))
    assert none["rows_excluded"] == 0


def test_problem_keeps_exactly_the_rows_the_rule_keeps():
    """The residual under ``exclude`` is the residual under ``keep`` restricted to the kept
    rows (and the 3N start rows); its Jacobian likewise."""
    n, k = 3, 40
    depths = np.full((k + 1, n), -0.5)
    depths[31:, 2] = -0.02
    log = synthetic_log(depths)
    theta = twin(n)
    problems = {rule: _Problem(log, theta, settings(surface_band_samples=rule), "constant",
                                   np.zeros(3), np.ones(3, dtype=bool))
                for rule in ("keep", "exclude")}
    kept = est.error_rows_kept(problems["keep"].schedule, est.in_surface_band(log, theta, 0.0))
    z = np.array([0.01, -0.02, 0.03, *np.linspace(-0.01, 0.01, 3 * n)])
    r_keep, j_keep = problems["keep"].residual_and_jacobian(z)
    r_excl, j_excl = problems["exclude"].residual_and_jacobian(z)
    rows = np.concatenate([kept, np.ones(3 * n, dtype=bool)])
    assert problems["exclude"].n_residuals == r_excl.size == np.count_nonzero(rows)
    assert problems["keep"].n_residuals == r_keep.size == rows.size
    np.testing.assert_array_equal(r_excl, r_keep[rows])
    np.testing.assert_array_equal(j_excl, j_keep[rows])
    np.testing.assert_array_equal(problems["exclude"].residual(z), r_excl)


def test_everything_in_the_band_is_refused():
    log = synthetic_log(np.full((41, 2), -0.01))
    with pytest.raises(ValueError, match="surface_band_samples"):
        _Problem(log, twin(2), settings(), "constant", np.zeros(3), np.ones(3, dtype=bool))


def breaching_log(v: np.ndarray) -> tuple[survey.SurveyLog, np.ndarray]:
    """Noise-free 20 s plant log (surface model on) under a uniform current: vehicle 0 stays
    deep, vehicle 1 is steered up through the surface band and held there."""
    theta = dyn.bluerov2_heavy().with_neutral_buoyancy().to_vector()
    starts = np.array([[0.0, 0.0, -0.8], [1.0, 0.0, -0.5]])
    goals = np.array([[0.5, 2.0, -0.8], [1.5, 2.0, 0.02]])
    gains = survey.GuidanceGains(kp_n_per_m=30.0, kd_n_s_per_m=40.0, max_speed_mps=0.15)
    log = survey.run_survey(np.tile(theta, (2, 1)), UniformField(v), starts, goals, 20.0, 0.1,
                            survey.NO_NOISE, np.random.default_rng(3), [80.0, 80.0, 80.0, 10.0],
                            gains=gains)
    return log, np.tile(theta, (2, 1))


def test_excluding_the_band_recovers_a_uniform_current_the_breach_biases():
    """Twin = plant but submerged: with every sample the constant-current fit explains the
    breached vehicle's lost buoyancy and thrust by a current; without the band it is exact."""
    v = np.array([0.04, -0.03, 0.01])
    log, theta = breaching_log(v)
    band = est.in_surface_band(log, theta, 0.0)
    assert band[:, 0].sum() == 0 and 0.2 < band[:, 1].mean() < 0.9
    kept = est.fit_constant_current(log, theta, settings(surface_band_samples="keep",
                                                         windows=6, samples_per_window=10,
                                                         absolute_samples_per_window=10))
    excluded = est.fit_constant_current(log, theta, settings(windows=6, samples_per_window=10,
                                                             absolute_samples_per_window=10))
    assert np.abs(excluded - v).max() < 1e-6
    assert np.abs(kept - v).max() > 1e3 * np.abs(excluded - v).max()


def test_local_currents_skip_segments_holding_an_excluded_sample():
    """Segments with a band sample are not fitted and counted; the others are the same fits as
    without the rule (independent replays)."""
    v = np.array([0.04, -0.03, 0.01])
    log, theta = breaching_log(v)
    weights = tuple(EstimatorConfig().axis_weights)
    band = est.in_surface_band(log, theta, 0.0)
    every = est.local_currents(log, theta, 2.0, weights)
    some = est.local_currents(log, theta, 2.0, weights, excluded=band)
    length = 20
    holding = [any(band[s * length:(s + 1) * length + 1, 1]) for s in range(10)]
    assert some.excluded_segments == sum(holding) > 0 and every.excluded_segments == 0
    assert every.dropped_segments == 0 and some.dropped_segments == 0
    keep = np.concatenate([np.ones(10, dtype=bool), ~np.array(holding)])
    np.testing.assert_allclose(some.currents, every.currents[keep], rtol=0, atol=1e-12)
    np.testing.assert_allclose(some.currents, np.tile(v, (len(some.currents), 1)), atol=2e-4)
    # the band's segments, were they fitted, would report currents off by centimetres per second
    assert np.abs(every.currents[~keep] - v).max(axis=1).min() > 1e-2
    np.testing.assert_allclose(some.start_offsets, every.start_offsets, atol=1e-12)


def test_config_switch_values_and_margin_are_checked():
    cfg = load_scenario("pool")
    assert cfg.flow.estimator.surface_band_samples == "exclude"
    assert cfg.flow.estimator.surface_band_margin_m == 0.0
    with pytest.raises(ConfigError, match="surface_band_samples"):
        load_scenario("pool", overrides=["flow.estimator.surface_band_samples=drop"])
    with pytest.raises(ConfigError, match="surface_band_margin_m"):
        load_scenario("pool", overrides=["flow.estimator.surface_band_margin_m=-0.1"])


# ------------------------------------------------ the paced swarm survey (flow.survey.swarm_pace)


def test_leg_targets_advance_at_the_pace_and_stop_at_the_destination():
    from dtrepro.stages.survey import leg_step_counts, leg_targets

    steps = leg_step_counts(1200, 10.0, 0.05)
    assert steps == [200] * 6
    assert leg_step_counts(1210, 10.0, 0.05) == [200] * 6 + [10]
    start, target = np.array([0.0, 0.5, -0.3]), np.array([0.0, 5.9, -0.1])
    targets = leg_targets(start, target, 0.1, steps, 0.05)
    travelled = np.linalg.norm(targets - start, axis=1)
    np.testing.assert_allclose(travelled, [1.0, 2.0, 3.0, 4.0, 5.0, np.linalg.norm(target - start)])
    np.testing.assert_allclose(targets[-1], target)
    direction = (targets - start) / travelled[:, None]
    np.testing.assert_allclose(direction, np.tile((target - start) / travelled[-1], (6, 1)))


def test_paced_swarm_survey_is_one_log_from_rest_whose_leader_keeps_the_pace(tmp_path):
    """The legs join into one uniform log (no jump at a leg boundary beyond the sensor noise)
    and the leader never runs ahead of its paced target by more than a formation's slack; the
    mission flown at once runs far ahead of it."""
    import json

    from dtrepro.runner import run_stages
    from dtrepro.stages.survey import log_from_document

    sets = ["flow.survey.source=swarm", "flow.survey.duration_s=20",
            "flow.survey.swarm_leg_s=5", "flow.survey.swarm_pace_mps=0.1"]
    travelled = {}
    for pace in ("paced", "mission"):
        cfg = load_scenario("pool", [*sets, f"flow.survey.swarm_pace={pace}"])
        run_stages(cfg, tmp_path / pace, ("topology", "survey"))
        doc = json.loads((tmp_path / pace / "pool/survey/log.json").read_text())
        log = log_from_document(doc)
        assert log.position_meas.shape == (401, 4, 3) and log.tau_applied.shape == (400, 4, 4)
        np.testing.assert_allclose(np.diff(log.t), 0.05)
        start = np.asarray(cfg.swarm.start_positions_m[0])
        travelled[pace] = np.linalg.norm(log.position_meas[:, 0] - start, axis=1)
        steps = np.linalg.norm(np.diff(log.position_meas, axis=0), axis=2)
        assert steps.max() < 0.2  # 2 cm noise at ~0.1 m/s: no restart jump between legs
    assert travelled["paced"].max() < 0.1 * 20.0 + 0.3  # the paced target is 2 m along at 20 s
    assert travelled["mission"].max() > 3.0


# ------------------------------------- the swarm's own windows against the scenario's flow bars

# measured on the config seed (docs/benchmarks.md, session 8); strict: a fix must be marked
_LAKE_MISSION = pytest.mark.xfail(strict=True, reason="lake, the swarm's mission: the data start "
                                  "(incremental) ends in a wrong basin, e_c 5.68e-3 m/s in 41 "
                                  "iterations (from alpha* 8.66e-4)")
_POOL_MISSION = pytest.mark.xfail(strict=True, reason="pool, the swarm's mission: e_c 1.22e-3 "
                                  "m/s, the twin's +-2 % damping / added-mass errors at the "
                                  "mission's 0.3-0.5 m/s crossing (twin = plant: 5.2e-4)")


@pytest.mark.parametrize("scenario,overrides", [
    ("sea", []),
    # the incremental start ends in a wrong basin on the pool's paced tracks (4.64e-3 m/s in
    # 50 iterations, docs/benchmarks.md session 8): session 7's random box start meets the bar
    pytest.param("pool", ["flow.survey.swarm_pace=paced",
                          "flow.survey.swarm_depth=below_surface_band",
                          "flow.estimator.family.centre_placement=box"], marks=pytest.mark.slow),
    pytest.param("lake", ["flow.survey.swarm_pace=paced",
                          "flow.survey.swarm_depth=below_surface_band"], marks=pytest.mark.slow),
    pytest.param("pool", [], marks=[pytest.mark.slow, _POOL_MISSION]),
    pytest.param("lake", [], marks=[pytest.mark.slow, _LAKE_MISSION]),
])
def test_swarm_source_meets_the_flow_bars_on_the_config_seed(tmp_path, scenario, overrides):
    """``flow.survey.source: swarm`` with the surface-band rule (default ``exclude``): the
    scenario's gating ``flow.*`` bars (a bar marked expected: fail does not gate) on its config
    seed, the swarm flown as its mission (sea) or paced (0.2 m/s) below the surface band."""
    from typer.testing import CliRunner

    from dtrepro.check import collect_metrics, evaluate, gate_passed
    from dtrepro.cli import app

    args = ["estimate-flow", scenario, "--out", str(tmp_path)]
    for item in ["flow.survey.source=swarm", *overrides]:
        args += ["--set", item]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    bars = [t for t in load_scenario(scenario).thresholds if t.metric.startswith("flow.")]
    rows = evaluate(bars, collect_metrics(tmp_path / scenario))
    assert {row.metric for row in rows} >= {"flow.e_c_mean_mps", "flow.baseline_over_estimate"}
    failed = [(r.metric, r.value, r.op, r.bound) for r in rows if r.gates and not r.passed]
    assert gate_passed(rows), f"{scenario} {overrides}: {failed}"
