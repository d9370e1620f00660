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


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """The benchmark's --quick random points, run through the flow stage in this process (the
    stage itself, no figures), three oceans per geometry."""
    out = tmp_path_factory.mktemp("oceans")
    points = [p for p in flow_oceans.ocean_points(SEEDS, quick=True, extra=[])
              if p["kind"] == "random"]  # fmt: skip
    assert len(points) == 3 * len(GEOMETRIES)
    runs = []
    for point in points:
        cfg = load_scenario(str(point["geometry"]), list(point["overrides"]))
        point_dir = out / str(point["ocean"])
        sdir = runner.scenario_dir(point_dir, cfg)
        scheduler = runner.FigureScheduler(cfg, sdir, [], ["flow"], workers=1)
        runner.run_stage("flow", STAGES["flow"], cfg, point_dir, None, scheduler)
        metrics = json.loads((sdir / "flow" / "metrics.json").read_text())
        runs.append((point, cfg, metrics, json.loads((sdir / "flow" / "alpha.json").read_text())))
    return runs


QUICK_POINTS = [
    (str(p["geometry"]), str(p["ocean"]))
    for p in flow_oceans.ocean_points(SEEDS, quick=True, extra=[])
    if p["kind"] == "random"
]
KNOWN_FAILURES: dict[tuple[str, str], str] = {
    # (geometry, ocean) -> reason, each a strict xfail. The session-5 estimator (start from the
    # config's truth layout, shifted) failed sea random-2002 (e_c 0.061 > mean speed 0.049 m/s);
    # the data start passes it, so the entry is gone.
}


@pytest.mark.parametrize(
    "which",
    [
        pytest.param(k, id=f"{g}-{o}", marks=pytest.mark.xfail(
            strict=True, reason=KNOWN_FAILURES[(g, o)]) if (g, o) in KNOWN_FAILURES else ())
        for k, (g, o) in enumerate(QUICK_POINTS)
    ],
)  # fmt: skip
def test_quick_profile_run_finishes_with_a_finite_error_below_the_mean_speed(quick_runs, which):
    point, cfg, metrics, _alpha = quick_runs[which]
    assert cfg.flow.survey.duration_s == 20.0  # the CI profile's short survey
    e_c, speed = metrics["flow.e_c_mean_mps"], metrics["flow.true_speed_mean_mps"]
    assert math.isfinite(e_c) and speed > 0
    # better than predicting no current at all (whose e_c is exactly the mean speed)
    assert e_c < speed, f"{point['geometry']} {point['ocean']}: e_c {e_c} >= speed {speed}"


def test_quick_profile_truth_reproduces_its_reading(quick_runs):
    for _point, cfg, _metrics, alpha in quick_runs:
        assert alpha["truth_kind"] == "random"
        truth = RBFField(np.asarray(alpha["true"]))  # the truth the stage wrote
        np.testing.assert_array_equal(truth.alpha, common.true_field(cfg).alpha)
        p_c, v_c = common.truth_reading(cfg)
        np.testing.assert_allclose(truth.velocity(p_c), v_c, atol=1e-12)


def test_quick_profile_summary_tables(quick_runs):
    """The benchmark's summary of these runs: every geometry with 3 ok oceans, finite stats."""
    points, rows = [], []
    for point, _cfg, metrics, _alpha in quick_runs:
        points.append(point)
        rows.append({"kind": "random", "status": "ok",
                     **{k: float(metrics.get(k, math.nan)) for k in flow_oceans.METRICS}})
    summary = flow_oceans.summarise(points, rows)
    for geometry in GEOMETRIES:
        entry = summary[geometry]
        assert entry["random_ok"] == 3
        assert 0 < entry["e_c_over_speed_median"] < 1  # typically better than no current
        assert entry["e_c_over_speed_median"] <= entry["e_c_over_speed_p90"]
    assert "| pool | 3 / 3 |" in flow_oceans.markdown(summary, "quick")
