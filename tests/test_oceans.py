"""Ocean generators (dtrepro.oceans, flow.truth random / tidal / vortex) and the CI profile of the
random-ocean benchmark (bench/flow_oceans.py): three oceans per geometry through the flow stage."""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dtrepro import runner
from dtrepro.config import ConfigError, load_scenario
from dtrepro.flow import RBFField, TidalField, VortexField, field_on_grid
from dtrepro.oceans import SPEED_CHECK_GRID, RandomOceanSettings, draw_random_ocean
from dtrepro.stages import STAGES, common

_SPEC = importlib.util.spec_from_file_location(
    "flow_oceans", Path(__file__).resolve().parent.parent / "bench" / "flow_oceans.py"
)
flow_oceans = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(flow_oceans)

GEOMETRIES = ("pool", "lake", "sea")
SEEDS = flow_oceans.ocean_seeds()


def random_cfg(geometry: str, seed: int, *extra: str):
    return load_scenario(geometry, ["flow.truth=random", f"flow.random.seed={seed}", *extra])


# ------------------------------------------------------------------------- the seeds file


def test_seeds_file_has_50_distinct_seeds_per_geometry():
    assert set(SEEDS) == set(GEOMETRIES)
    for seeds in SEEDS.values():
        assert len(seeds) == 50 and len(set(seeds)) == 50
    everything = [s for seeds in SEEDS.values() for s in seeds]
    assert len(set(everything)) == len(everything)  # no two geometries share a draw sequence


# ---------------------------------------------------------------------- random in-class oceans


@pytest.mark.parametrize("geometry", GEOMETRIES)
def test_random_ocean_is_in_range_and_reproduces_its_reading(geometry):
    lower, upper = common.workspace_box(load_scenario(geometry))
    for seed in SEEDS[geometry][:10]:
        cfg = random_cfg(geometry, seed)
        section = cfg.flow.random
        ocean = common.random_ocean(cfg)
        alpha = ocean.field.alpha
        assert section.n_neurons[0] <= alpha.shape[0] <= section.n_neurons[1]
        assert np.all((alpha[:, 4] >= section.width_m[0]) & (alpha[:, 4] <= section.width_m[1]))
        margin = section.workspace_margin_m
        assert np.all(alpha[:, 1:4] >= lower - margin) and np.all(alpha[:, 1:4] <= upper + margin)
        assert np.all(ocean.reading_position_m >= lower)
        assert np.all(ocean.reading_position_m <= upper)
        speed = np.linalg.norm(ocean.reading_velocity_mps)
        assert section.adcp_speed_mps[0] <= speed <= section.adcp_speed_mps[1]
        # the reading is reproduced exactly, by the truth the stages use
        truth = common.true_field(cfg)
        np.testing.assert_allclose(
            truth.velocity(ocean.reading_position_m), ocean.reading_velocity_mps, atol=1e-12
        )
        p_c, v_c = common.truth_reading(cfg)
        np.testing.assert_array_equal(p_c, ocean.reading_position_m)
        np.testing.assert_array_equal(v_c, ocean.reading_velocity_mps)
        # the acceptance rule holds: workspace mean speed within max_speed_ratio of the reading
        _, v = field_on_grid(truth, lower, upper, SPEED_CHECK_GRID)
        ratio = np.linalg.norm(v, axis=1).mean() / speed
        assert 1 / section.max_speed_ratio <= ratio <= section.max_speed_ratio


def test_random_ocean_is_deterministic_and_independent_of_the_noise_seed():
    first = common.true_field(random_cfg("pool", 7))
    again = common.true_field(load_scenario("pool", ["flow.truth=random", "flow.random.seed=7"],
                                            seed=12345))  # fmt: skip
    np.testing.assert_array_equal(first.alpha, again.alpha)
    other = common.true_field(random_cfg("pool", 8))
    assert other.alpha.shape != first.alpha.shape or not np.allclose(other.alpha, first.alpha)


def test_random_oceans_spread_over_the_ranges():
    """Over the 50 pool seeds the draws use the whole configured ranges (not one shape)."""
    oceans = [common.random_ocean(random_cfg("pool", s)) for s in SEEDS["pool"]]
    counts = {o.field.n_neurons for o in oceans}
    assert counts == set(range(3, 9))
    speeds = np.array([np.linalg.norm(o.reading_velocity_mps) for o in oceans])
    assert speeds.min() < 0.04 and speeds.max() > 0.15
    assert max(o.draws for o in oceans) <= 10  # the acceptance rule rarely redraws


def test_acceptance_rule_redraws_and_refuses():
    lower, upper = np.array([-1.0, 0.0, -1.5]), np.array([1.0, 6.0, -0.1])
    settings = RandomOceanSettings.from_config(load_scenario("pool").flow.random)
    strict = replace(settings, speed_ratio=1.05, draw_limit=500)
    ocean = draw_random_ocean(strict, lower, upper)
    assert ocean.draws > 1
    ratio = ocean.workspace_speed_mean_mps / np.linalg.norm(ocean.reading_velocity_mps)
    assert 1 / 1.05 <= ratio <= 1.05
    hopeless = replace(settings, speed_ratio=1.0, draw_limit=3)
    with pytest.raises(ValueError, match="max_draws"):
        draw_random_ocean(hopeless, lower, upper)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("flow.random.n_neurons=[2, 5]", "flow.random.n_neurons"),
        ("flow.random.n_neurons=[6, 4]", "flow.random.n_neurons"),
        ("flow.random.width_m=[0.0, 2.0]", "flow.random.width_m"),
        ("flow.random.adcp_speed_mps=[0.3, 0.1]", "flow.random.adcp_speed_mps"),
        ("flow.random.seed=-1", "flow.random.seed"),
        ("flow.random.max_speed_ratio=0.5", "flow.random.max_speed_ratio"),
        ("flow.tidal.shear_depth_m=0", "flow.tidal.shear_depth_m"),
        ("flow.truth=gyre", "flow.truth"),
    ],
)
def test_bad_generator_settings_name_the_field(override, field):
    with pytest.raises(ConfigError) as info:
        load_scenario("pool", [override])
    message = str(info.value)
    assert message.startswith(field) and "\n" not in message


# -------------------------------------------------------------------------- out of class


@pytest.mark.parametrize("geometry", GEOMETRIES)
@pytest.mark.parametrize("kind", ["vortex", "tidal"])
def test_out_of_class_truths_reproduce_the_reading_and_are_divergence_free(geometry, kind):
    cfg = load_scenario(geometry, [f"flow.truth={kind}"])
    truth = common.true_field(cfg)
    assert isinstance(truth, VortexField if kind == "vortex" else TidalField)
    assert not isinstance(truth, RBFField)
    p_c, v_c = common.truth_reading(cfg)
    np.testing.assert_allclose(truth.velocity(p_c), v_c, atol=1e-12)
    lower, upper = common.workspace_box(cfg)
    points, v = field_on_grid(truth, lower, upper, (7, 9, 4))
    _, jac = truth.velocity_and_jacobian(points)
    assert np.max(np.abs(np.trace(jac, axis1=1, axis2=2))) <= 1e-10 * max(1.0, np.abs(jac).max())
    np.testing.assert_array_equal(common.true_field(cfg).velocity(points), v)  # deterministic


# --------------------------------------------------------------- CI profile of the benchmark


QUICK_SPECS = [p for p in flow_oceans.ocean_points(SEEDS, quick=True, extra=[])
               if p["kind"] == "random"]  # fmt: skip


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """``quick_run(k)``: the benchmark's --quick random point k run through the flow stage in this
    process (the stage itself, no figures), once per worker; three oceans per geometry."""
    assert len(QUICK_SPECS) == 3 * len(GEOMETRIES)
    out = tmp_path_factory.mktemp("oceans")
    cache: dict[int, tuple] = {}

    def run(k: int) -> tuple:
        if k not in cache:
            point = QUICK_SPECS[k]
            cfg = load_scenario(str(point["geometry"]), list(point["overrides"]))
            point_dir = out / str(point["ocean"])
            sdir = runner.scenario_dir(point_dir, cfg)
            scheduler = runner.FigureScheduler(cfg, sdir, [], ["flow"], workers=1)
            runner.run_stage("flow", STAGES["flow"], cfg, point_dir, None, scheduler)
            metrics = json.loads((sdir / "flow" / "metrics.json").read_text())
            cache[k] = (point, cfg, metrics,
                        json.loads((sdir / "flow" / "alpha.json").read_text()))
        return cache[k]

    return run


QUICK_POINTS = [(str(p["geometry"]), str(p["ocean"])) for p in QUICK_SPECS]


def quick_group(geometry: str):
    """The xdist group of a geometry's quick points: one worker computes a geometry's three
    runs once, and the three geometries spread over the workers (``make test``: ``-n 2
    --dist loadgroup``)."""
    return pytest.mark.xdist_group(f"quick_oceans_{geometry}")


# `make test` runs one quick point per geometry (the cheapest flow stage of its three on a fresh
# clone, ~25-40 CPU-s each); the other six (45-80 CPU-s each, about a quarter of the CPU of
# `make test` before issue 24) and the tests that read all three runs of a geometry are `slow`:
# `make test-all` and .ci/run (`make test-slow`) run them (docs/benchmarks.md, issue 24).
FAST_QUICK_POINTS = {("pool", "random-1"), ("lake", "random-1002"), ("sea", "random-2001")}


def quick_params(known: dict[tuple[str, str], str]) -> list:
    """One parameter per quick point, in its geometry's group, a strict xfail where ``known``
    gives the measured reason, ``slow`` unless in ``FAST_QUICK_POINTS``."""
    return [pytest.param(k, id=f"{g}-{o}", marks=[quick_group(g), *(
        [pytest.mark.xfail(strict=True, reason=known[(g, o)])] if (g, o) in known else []), *(
        [] if (g, o) in FAST_QUICK_POINTS else [pytest.mark.slow])])
        for k, (g, o) in enumerate(QUICK_POINTS)]  # fmt: skip


# slow: each reads the three quick runs of its geometry (two of them slow)
GEOMETRY_PARAMS = [pytest.param(g, marks=[quick_group(g), pytest.mark.slow]) for g in GEOMETRIES]
KNOWN_FAILURES: dict[tuple[str, str], str] = {
    # (geometry, ocean) -> reason, each a strict xfail. The session-5 estimator (start from the
    # config's truth layout, shifted) failed sea random-2002 (e_c 0.061 > mean speed 0.049 m/s);
    # the data start passes it, so the entry is gone.
}


@pytest.mark.parametrize("which", quick_params(KNOWN_FAILURES))
def test_quick_profile_run_finishes_with_a_finite_error_below_the_mean_speed(quick_run, which):
    point, cfg, metrics, _alpha = quick_run(which)
    assert cfg.flow.survey.duration_s == 20.0  # the CI profile's short survey
    e_c, speed = metrics["flow.e_c_mean_mps"], metrics["flow.true_speed_mean_mps"]
    assert math.isfinite(e_c) and speed > 0
    # better than predicting no current at all (whose e_c is exactly the mean speed)
    assert e_c < speed, f"{point['geometry']} {point['ocean']}: e_c {e_c} >= speed {speed}"


_ORACLE_GAP = "CI profile (20 s survey, P̂ = P*), measured at session 9: e_c {} > 1.5 x oracle {}"
KNOWN_ORACLE_FAILURES: dict[tuple[str, str], str] = {
    # (geometry, ocean) -> reason, each a strict xfail of the literal rule
    # e_c <= 1.5 x oracle. Session 9: P̂ = P* is now each ocean's own draw (session 8 ran P̂ = 4
    # on every ocean), so the noise-free oracle is often near exact and no estimate from noisy
    # data comes within 1.5x of it; the rule holds on pool 3 (1.49x) and lake 1003 only.
    ("pool", "random-1"): _ORACLE_GAP.format("1.13e-2", "2.1e-3 m/s"),
    ("pool", "random-2"): _ORACLE_GAP.format("9.3e-2", "3.2e-2 m/s"),
    ("lake", "random-1001"): _ORACLE_GAP.format("2.4e-2", "5.2e-3 m/s (session 10; 2.1e-3 before "
                                                "the closed-form refinement Jacobian)"),
    ("lake", "random-1002"): _ORACLE_GAP.format("9.1e-3", "3.0e-4 m/s"),
    ("sea", "random-2001"): _ORACLE_GAP.format("3.4e-3", "9e-6 m/s"),
    ("sea", "random-2002"): _ORACLE_GAP.format("2.5e-2", "9.8e-3 m/s"),
    ("sea", "random-2003"): _ORACLE_GAP.format("1.26e-2", "6.1e-3 m/s"),
}
_FLOOR_GAP = ("CI profile (20 s survey, P̂ = P*), measured at session 9: e_c {} > 1.5 x max(oracle, "
              "data floor {}); eq 7's residual is lower at the floor (a basin the start missed)")
KNOWN_DATA_FLOOR_FAILURES: dict[tuple[str, str], str] = {
    # (geometry, ocean) -> reason, each a strict xfail of e_c <= 1.5 x max(oracle, data floor):
    # the data floor is eq (7) on the same noisy log continued from the oracle's alpha, what the
    # data and the twin leave in the family's best noise-free basin (session 9)
    ("pool", "random-1"): _FLOOR_GAP.format("1.13e-2", "3.2e-3 m/s"),
    ("pool", "random-2"): _FLOOR_GAP.format("9.3e-2", "3.6e-2 m/s"),
    # lake random-1001 (session 9: floor 7.1e-3, a miss) passes since session 10, vacuously: the
    # oracle's α moved with the closed-form refinement Jacobian (2.1e-3 -> 5.2e-3 m/s) and eq
    # (7) continued from it ends at e_c 1.07 m/s with a lower residual than the estimate's
    # (2.4e-2): the objective prefers a field the truth is far from (docs/benchmarks.md, s. 10)
}


KNOWN_OVERCONFIDENT: dict[tuple[str, str], str] = {
    # (geometry, ocean) -> reason, each a strict xfail of issue 27's bar: mean σ̂ >= 0.2 x e_c
}


@pytest.mark.parametrize("which", quick_params(KNOWN_OVERCONFIDENT))
def test_quick_profile_uncertainty_is_never_5x_overconfident(quick_run, which):
    """Issue 27: the predictive σ̂ (:func:`dtrepro.estimation.field_uncertainty`) is never five
    times smaller than the actual e_c, and the stage reports its calibration and identifiable
    region (judged against the truth in flow_judge)."""
    point, _cfg, metrics, _alpha = quick_run(which)
    ratio = metrics["flow.sigma_over_e_c"]
    assert ratio >= 0.2, f"{point['geometry']} {point['ocean']}: mean σ̂ / e_c = {ratio:.3g}"
    assert 0.0 <= metrics["flow.calibration_within_2sigma_share"] <= 1.0
    assert 0.0 <= metrics["flow.identifiable_share"] <= 1.0
    assert metrics["flow.sigma_mean_mps"] >= metrics["flow.estimate_standard_error_mps"]


@pytest.mark.parametrize("which", quick_params(KNOWN_DATA_FLOOR_FAILURES))
def test_quick_profile_estimate_within_1_5x_its_data_floor(quick_run, which):
    """The rule against what the data can determine: e_c <= 1.5 x max(oracle e_c, data floor
    e_c), the data floor being eq (7) on the estimator's own log continued from the oracle's
    alpha (:func:`dtrepro.flow_judge.data_floor`)."""
    point, _cfg, metrics, _alpha = quick_run(which)
    e_c = metrics["flow.e_c_mean_mps"]
    floor = metrics["flow.data_floor_e_c_mean_mps"]
    assert math.isfinite(floor) and floor >= 0
    reference = max(metrics["flow.oracle_e_c_mean_mps"], floor)
    assert metrics["flow.estimate_over_data_floor"] == pytest.approx(e_c / reference)
    assert e_c <= flow_oceans.ORACLE_FACTOR * reference, (
        f"{point['geometry']} {point['ocean']}: e_c {e_c:.3g} > 1.5 x {reference:.3g}")


@pytest.mark.parametrize("which", quick_params(KNOWN_ORACLE_FAILURES))
def test_quick_profile_estimate_within_1_5x_its_oracle(quick_run, which):
    """Issue 14's rule per random ocean: the estimate's e_c <= 1.5 x the oracle's (the same
    family fitted to the true current along the same tracks, no noise, no dynamics)."""
    point, _cfg, metrics, _alpha = quick_run(which)
    e_c, oracle = metrics["flow.e_c_mean_mps"], metrics["flow.oracle_e_c_mean_mps"]
    assert math.isfinite(oracle) and oracle >= 0
    assert e_c <= flow_oceans.ORACLE_FACTOR * oracle, (
        f"{point['geometry']} {point['ocean']}: e_c {e_c:.3g} > 1.5 x oracle {oracle:.3g}")


@pytest.mark.parametrize("geometry", GEOMETRY_PARAMS)
def test_quick_profile_truth_reproduces_its_reading(quick_run, geometry):
    mine = [k for k, (g, _o) in enumerate(QUICK_POINTS) if g == geometry]
    assert len(mine) == 3
    for _point, cfg, _metrics, alpha in map(quick_run, mine):
        assert alpha["truth_kind"] == "random"
        truth = RBFField(np.asarray(alpha["true"]))  # the truth the stage wrote
        np.testing.assert_array_equal(truth.alpha, common.true_field(cfg).alpha)
        p_c, v_c = common.truth_reading(cfg)
        np.testing.assert_allclose(truth.velocity(p_c), v_c, atol=1e-12)


@pytest.mark.parametrize("geometry", GEOMETRY_PARAMS)
def test_quick_profile_summary_tables(quick_run, geometry):
    """The benchmark's summary of a geometry's runs: 3 ok oceans, finite stats."""
    points, rows = [], []
    for index in (k for k, (g, _o) in enumerate(QUICK_POINTS) if g == geometry):
        point, _cfg, metrics, _alpha = quick_run(index)
        points.append(point)
        rows.append({"ocean": point["ocean"], "kind": "random", "status": "ok",
                     **{key: float(metrics.get(key, math.nan)) for key in flow_oceans.METRICS}})
    summary = flow_oceans.summarise(points, rows)
    assert list(summary) == [geometry]
    entry = summary[geometry]
    assert entry["random_ok"] == 3
    assert 0 < entry["e_c_over_speed_median"] < 1  # typically better than no current
    assert entry["e_c_over_speed_median"] <= entry["e_c_over_speed_p90"]
    assert 0 <= entry["fraction_within_1.5x_data_floor"] <= 1
    assert f"| {geometry} | 3 / 3 |" in flow_oceans.markdown(summary, "quick")


def test_bars_marked_as_not_reproducing_are_shown_apart(synthetic_ocean_rows):
    """A bar of ``EXPECTED_FAIL`` fails as "expected fail" and passes as "unexpected pass"; an
    unmarked bar keeps pass / FAIL (as ``dtrepro check`` treats a threshold marked expected:
    fail)."""
    assert ("pool", "verdict_1.5x_oracle_on_90pct") in flow_oceans.EXPECTED_FAIL
    for n_within, label in ((5, "expected fail"), (10, "unexpected pass")):
        points, rows, _ = synthetic_ocean_rows("pool", n_within)
        summary = flow_oceans.summarise(points, rows)
        entry = summary["pool"]
        assert entry["fraction_within_1.5x_oracle"] == pytest.approx(n_within / 10)
        assert entry["fraction_selected_equals_true"] == 1.0
        md = flow_oceans.markdown(summary, "synthetic")
        assert f"{n_within / 10:.0%} of 10: {label}" in md
        assert f"- pool `verdict_1.5x_oracle_on_90pct`: {label} (" in md
    assert flow_oceans.verdict_label(False, "unmarked", "verdict_1.5x_oracle_on_90pct") == "FAIL"
    assert flow_oceans.verdict_label(True, "unmarked", "verdict_1.5x_oracle_on_90pct") == "pass"
    assert flow_oceans.verdict_label(None, "pool", "verdict_1.5x_oracle_on_90pct") == "n/a"


# ------------------------------------------ segments the submerged twin cannot explain (breaching)


def _uniform_log(v: np.ndarray):
    """A noise-free 12 s, two-vehicle guidance log under a uniform current (twin = plant)."""
    from dtrepro import dynamics as dyn
    from dtrepro import survey
    from dtrepro.flow import UniformField

    theta = dyn.bluerov2_heavy().with_neutral_buoyancy().to_vector()
    starts = np.array([[0.0, 0.0, -0.8], [1.0, 0.0, -0.6]])
    gains = survey.GuidanceGains(kp_n_per_m=30.0, kd_n_s_per_m=40.0, max_speed_mps=0.15)
    log = survey.run_survey(np.tile(theta, (2, 1)), UniformField(v), starts,
                            starts + np.array([0.5, 2.0, -0.2]), 12.0, 0.1, survey.NO_NOISE,
                            np.random.default_rng(3), [80.0, 80.0, 80.0, 10.0], gains=gains)
    return log, theta


def test_local_currents_drop_a_segment_whose_replay_is_not_finite():
    """Lake random-1004 (the hull breaching, the replay diverging) crashed in pinv's SVD
    ("Eigenvalues did not converge"); now such a segment is dropped by the stated rule and the
    others keep their exact currents."""
    from dtrepro.config import EstimatorConfig
    from dtrepro.estimation import local_currents

    v = np.array([0.08, -0.05, 0.02])
    log, theta = _uniform_log(v)
    weights = tuple(EstimatorConfig().axis_weights)
    clean = local_currents(log, theta, 2.0, weights)
    assert clean.dropped_segments == 0 and clean.currents.shape == (12, 3)
    positions = log.position_meas.copy()
    positions[25, 0] = np.nan  # inside vehicle 0's second 2 s segment (steps 20-40)
    broken = replace(log, position_meas=positions)
    lc = local_currents(log=broken, twin_theta=theta, segment_s=2.0, axis_weights=weights)
    assert lc.dropped_segments == 1 and lc.currents.shape == (11, 3)
    assert lc.positions.shape == (11, 3) and np.isfinite(lc.information).all()
    np.testing.assert_allclose(lc.currents, np.tile(v, (11, 1)), rtol=0, atol=2e-4)
    np.testing.assert_allclose(lc.positions, np.delete(clean.positions, 1, axis=0))
    assert np.all(np.linalg.eigvalsh(lc.information) > 0)
    everything = replace(log, position_meas=np.full_like(log.position_meas, np.nan))
    with pytest.raises(ValueError, match="no segment"):
        local_currents(everything, theta, 2.0, weights)


def test_segment_gauss_newton_freezes_a_segment_that_goes_non_finite():
    """The batched solver's rule on a linear model: segment 1 turns non-finite after its first
    step, keeps its last finite iterate and is reported not kept; segment 0 is solved."""
    from dtrepro.estimation.segment_currents import _segment_gauss_newton

    target = np.arange(9.0)

    def evaluate(z):
        r = np.repeat(z - target, 2, axis=1)  # (2, 18): each unknown seen twice
        jac = np.tile(np.repeat(np.eye(9), 2, axis=0), (2, 1, 1))
        r[1] = np.nan if np.any(z[1] != 0) else r[1]
        return r, jac

    z0 = np.zeros((2, 9))
    r0, jac0 = evaluate(z0)
    z, r, _jac, kept, iterations = _segment_gauss_newton(evaluate, z0, r0, jac0, 10)
    np.testing.assert_array_equal(kept, [True, False])
    np.testing.assert_allclose(z[0], target)
    np.testing.assert_array_equal(z[1], 0.0)
    assert np.isfinite(r).all() and 1 <= iterations <= 3


# ------------------------------------------------------------ the swarm survey's depth reading


def test_swarm_survey_below_the_surface_band_lowers_only_the_target():
    from dtrepro.formation import desired_positions
    from dtrepro.stages.survey import survey_mission

    for geometry in GEOMETRIES:
        cfg = load_scenario(geometry, ["flow.survey.source=swarm"])
        assert survey_mission(cfg) is cfg  # the paper's reading: the swarm's own mission
        low = load_scenario(geometry, ["flow.survey.source=swarm",
                                       "flow.survey.swarm_depth=below_surface_band"])
        moved = survey_mission(low)
        depths = desired_positions(moved.swarm.target_m, moved.swarm.ring_offsets_m)[:, 2]
        assert depths.max() == pytest.approx(low.flow.survey.max_goal_depth_m)
        assert moved.swarm.target_m[:2] == low.swarm.target_m[:2]
        assert moved.swarm.start_positions_m == low.swarm.start_positions_m
        assert moved.swarm.ring_offsets_m == low.swarm.ring_offsets_m
    with pytest.raises(ConfigError) as info:
        load_scenario("pool", ["flow.survey.swarm_depth=deep"])
    assert str(info.value).startswith("flow.survey.swarm_depth")


def test_a_screened_start_whose_model_is_not_finite_is_discarded(monkeypatch):
    from dtrepro.estimation import starts

    def not_finite(*_args, **_kwargs):
        raise ValueError("the model is not finite at the initial parameters")

    monkeypatch.setattr(starts, "estimate_flow", not_finite)
    assert starts._screen_start(None, None, None, None, None) is None

    def other(*_args, **_kwargs):
        raise ValueError("something else")

    monkeypatch.setattr(starts, "estimate_flow", other)
    with pytest.raises(ValueError, match="something else"):
        starts._screen_start(None, None, None, None, None)


# ------------------------------------------ the reading "model order known" and the data floor


def test_model_order_known_on_a_random_ocean_is_its_own_draw():
    """P̂ = P* means the random ocean's own neuron count, not the scenario's (session 8's bench
    ran P̂ = 4 on every ocean); an out-of-class truth has no P* and is not labelled known."""
    from dtrepro.stages import flow as flow_stage

    counts = set()
    for seed in (1, 2, 3, 11):
        cfg = load_scenario("pool", ["flow.truth=random", f"flow.random.seed={seed}"])
        n = flow_stage.resolved_n_neurons(cfg)
        assert n == common.true_field(cfg).alpha.shape[0]
        assert flow_stage.model_order_known(cfg)
        counts.add(n)
    assert len(counts) > 1  # the draws differ, and so does P̂
    vortex = load_scenario("pool", ["flow.truth=vortex"])
    assert flow_stage.resolved_n_neurons(vortex) == len(vortex.flow.neuron_widths_m)
    assert not flow_stage.model_order_known(vortex)
    assert flow_stage.model_order_known(load_scenario("pool"))
    chosen = load_scenario("pool", ["flow.truth=random", "flow.estimator.family.n_neurons=5"])
    assert flow_stage.resolved_n_neurons(chosen) == 5 and not flow_stage.model_order_known(chosen)


def _fit(residual_norm, n_residuals=1000, n_free=20, n_offsets=4):
    """A FlowEstimate with only what :func:`data_floor_metrics` reads (n_offsets start offsets of
    3 components each)."""
    from dtrepro.estimation import FlowEstimate

    return FlowEstimate(alpha=np.zeros((4, 5)), initial_alpha=np.zeros((4, 5)), iterations=1,
                        converged=True, status="converged", history=[], seconds=0.0,
                        n_residuals=n_residuals, free="all", residual_norm=residual_norm,
                        free_mask=np.ones(n_free, dtype=bool),
                        start_offsets=np.zeros((n_offsets, 3)))


def test_data_floor_metrics_known_answers():
    from dtrepro.metrics import data_floor_metrics

    v_true = np.zeros((4, 3))
    v_floor = np.tile([0.0, 0.0, 0.002], (4, 1))  # floor e_c = 2e-3 everywhere
    estimate = _fit(2.0)  # σ̂² = 4 / (1000 - 32)
    variance = 4.0 / 968
    assert estimate.residual_variance == pytest.approx(variance)
    # the floor's residual lower by a χ² difference just over 1: a search loss
    lower = np.sqrt(4.0 - 1.01 * variance)
    m = data_floor_metrics(v_true, v_floor, 3e-3, 1e-12, estimate, _fit(lower))
    assert m["flow.data_floor_e_c_mean_mps"] == pytest.approx(2e-3)
    assert m["flow.estimate_over_data_floor"] == pytest.approx(1.5)  # 3e-3 / max(1e-12, 2e-3)
    assert m["flow.search_loss"] == 1
    assert m["flow.residual_norm"] == 2.0 and m["flow.data_floor_residual_norm"] == lower
    # just under 1: the data cannot tell the two apart
    m = data_floor_metrics(v_true, v_floor, 3e-3, 1e-12, estimate,
                           _fit(np.sqrt(4.0 - 0.99 * variance)))
    assert m["flow.search_loss"] == 0
    # the oracle is the larger reference: the ratio is taken to it
    m = data_floor_metrics(v_true, v_floor, 3e-3, 6e-3, estimate, _fit(2.5))
    assert m["flow.estimate_over_data_floor"] == pytest.approx(0.5)
    assert m["flow.search_loss"] == 0
    # eq (7) not finite at the oracle's α: NaN, search loss unknown (-1)
    m = data_floor_metrics(v_true, None, 3e-3, 6e-3, estimate, None)
    assert math.isnan(m["flow.data_floor_e_c_mean_mps"]) and m["flow.search_loss"] == -1


def test_data_floor_is_eq7_from_the_oracles_alpha_on_the_estimators_own_log(flow_context):
    """The floor continues eq (7) on the same log and twin from the α it is given: from the
    estimate's own α̂ it stays at (or below) the estimate's residual."""
    from dtrepro.estimation import EstimatorSettings, estimate_flow
    from dtrepro.flow_judge import data_floor
    from dtrepro.stages import flow as flow_stage

    cfg = load_scenario("pool", ["flow.survey.duration_s=20.0"])
    ctx = flow_context(cfg)
    truth = common.true_field(cfg)
    log = flow_stage.survey_log(cfg, ctx, truth)
    twin = common.twin_theta(cfg)
    settings = EstimatorSettings.from_config(cfg.flow.estimator).fit_sampling_to_log(log.n_steps)
    alpha = np.asarray(truth.alpha, dtype=float)
    est = estimate_flow(log, twin, alpha, replace(settings, max_iterations=3))
    floor = data_floor(log, twin, settings, est.alpha, est.start_offsets)
    assert floor is not None
    assert floor.residual_norm <= est.residual_norm * (1 + 1e-9)


def test_calibration_summary_known_answers():
    """bench/flow_oceans.py's issue-27 table: the random oceans' median 2σ̂ share against 85 %,
    every point's σ̂ / e_c against 0.2 (out-of-class fields included), failed points left out."""
    bench = flow_oceans

    def row(ocean, kind, share, ratio, status="ok"):
        return {"ocean": ocean, "kind": kind, "status": status,
                "flow.calibration_within_2sigma_share": share, "flow.sigma_over_e_c": ratio,
                "flow.identifiable_share": 0.5, "flow.e_c_identifiable_mean_mps": 1.0,
                "flow.e_c_mean_mps": 2.0}

    rows = [row("random-1", "random", 0.80, 1.0), row("random-2", "random", 0.90, 3.0),
            row("random-3", "random", 0.95, 0.5), row("vortex", "vortex", 0.10, 0.15),
            row("random-4", "random", math.nan, math.nan, status="failed")]
    c = bench.calibration_summary(rows)
    assert c["n"] == 4 and c["random_share_within_2sigma_median"] == 0.90
    assert c["verdict_share_median_85pct"] is True
    assert c["overconfident"] == ["vortex"] and c["verdict_never_5x_overconfident"] is False
    assert c["sigma_over_e_c_min"] == 0.15 and c["e_c_identifiable_over_e_c_median"] == 0.5
    assert c["two_sigma_below_e_c"] == ["vortex"]  # σ̂ / e_c 0.5 counts as 2σ̂ >= e_c


def test_twin_error_summary_known_answers(tmp_path):
    """bench/flow_oceans.py --against: e_c ocean by ocean over the reference run's, the share
    within 1.5 x against 80 %; oceans missing or failed in either run and out-of-class fields
    left out; the reference read back from its points.csv."""
    bench = flow_oceans

    def row(ocean, e_c, kind="random", status="ok"):
        return {"geometry": "pool", "ocean": ocean, "kind": kind, "status": status,
                "flow.e_c_mean_mps": e_c}

    reference = [row("random-1", 1.0), row("random-2", 2.0), row("random-3", 1.0),
                 row("random-4", 1.0, status="failed"), row("vortex", 1.0, kind="vortex"),
                 row("random-5", 1.0)]
    rows = [row("random-1", 1.4), row("random-2", 4.0), row("random-3", 0.5),
            row("random-4", 1.0), row("vortex", 9.0, kind="vortex"), row("random-6", 1.0),
            row("random-5", 1.5)]
    bench.write_outputs(tmp_path, [], reference, {}, "")
    t = bench.twin_error_summary(rows, bench.read_points(tmp_path))
    assert t["n"] == 4 and t["outside"] == ["random-2"]
    assert t["share_within_1.5x"] == 0.75 and t["verdict_within_1.5x_on_80pct"] is False
    assert t["ratio_median"] == pytest.approx(1.45) and t["ratio_max"] == 2.0
    assert bench.twin_error_summary(rows, [])["verdict_within_1.5x_on_80pct"] is None
