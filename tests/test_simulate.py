"""Closed loop on short horizons: stress start, determinism, ledger structure, twins."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dtrepro.config import load_scenario
from dtrepro.flow import RBFField
from dtrepro.metrics import inter_auv_distances, simulation_metrics
from dtrepro.runner import ArtifactWriter, StageContext, stage_rng
from dtrepro.simulate import VARIANTS, simulate
from dtrepro.stages import common
from dtrepro.stages import simulate as sim_stage

K4 = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])


def _pool_setup(*overrides: str):
    cfg = load_scenario("pool", ["sim.horizon_s=20", "change.time_s=12", *overrides])
    ctx = StageContext(cfg, Path("."), "sim", ArtifactWriter(Path(".")), stage_rng(cfg.seed, "sim"))
    # the estimate the controllers get: the configured layout with no current knowledge
    estimated = RBFField(common.layout_alpha(cfg))
    geo, policies = sim_stage.learn(cfg, ctx, estimated, K4)
    return cfg, sim_stage.build_setup(cfg, K4, estimated, policies["auv"], policies["twin"])


@pytest.fixture(scope="module")
def pool_setup():
    return _pool_setup("control.policy.kind=thrust")


@pytest.fixture(scope="module")
def pool_setup_acceleration():
    return _pool_setup("control.policy.kind=acceleration")


@pytest.mark.xdist_group("pool_setup")  # one worker computes pool_setup once
def test_stress_start_keeps_every_pair_apart(pool_setup):
    cfg, setup = pool_setup
    starts = setup.start_states.copy()
    starts[:, :3] = [[-0.2, 0.5, -0.5], [0.2, 0.5, -0.5], [-0.2, 0.1, -0.5], [0.2, 0.1, -0.5]]
    d0 = np.linalg.norm(starts[:, None, :3] - starts[None, :, :3], axis=-1)
    assert d0[np.triu_indices(4, 1)].min() == pytest.approx(0.4)
    stress = replace(setup, start_states=starts)
    for name in ("no-dt", "dt"):
        res = simulate(stress, VARIANTS[name], np.random.default_rng(5))
        dist, _ = inter_auv_distances(res)
        assert dist.min() > 0.25, name
        assert res.barrier_active.any()


@pytest.mark.xdist_group("pool_setup")  # one worker computes pool_setup once
def test_same_seed_same_trajectory(pool_setup):
    _, setup = pool_setup
    short = replace(setup, horizon_s=6.0)
    a = simulate(short, VARIANTS["dt"], np.random.default_rng(11))
    b = simulate(short, VARIANTS["dt"], np.random.default_rng(11))
    c = simulate(short, VARIANTS["dt"], np.random.default_rng(12))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x_twin, b.x_twin)
    assert not np.array_equal(a.x, c.x)


@pytest.mark.xdist_group("pool_setup")  # one worker computes both pool setups once
@pytest.mark.parametrize(
    "variant, policy_input",
    [("dt", "thrust"), ("no-dt", "thrust"), ("matching", "thrust"), ("dt", "acceleration"),
     ("matching", "acceleration")],
)
def test_compiled_step_equals_the_numpy_path(request, variant, policy_input):
    """The compiled controller + model step is the numpy controller + model step (both policy
    inputs)."""
    fixture = "pool_setup" if policy_input == "thrust" else "pool_setup_acceleration"
    _, setup = request.getfixturevalue(fixture)
    starts = setup.start_states.copy()  # 0.32 m apart: the inter-AUV barriers act at once
    starts[:, :3] = [[-0.16, 0.5, -0.5], [0.16, 0.5, -0.5], [-0.16, 0.18, -0.5], [0.16, 0.18, -0.5]]
    short = replace(setup, horizon_s=8.0, start_states=starts)
    fast = simulate(short, VARIANTS[variant], np.random.default_rng(3))
    slow = simulate(
        replace(short, compiled_models=False), VARIANTS[variant], np.random.default_rng(3)
    )
    np.testing.assert_allclose(fast.x, slow.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.tau, slow.tau, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(fast.barrier_active, slow.barrier_active)
    assert fast.barrier_active.any()
    if fast.x_twin is not None:
        np.testing.assert_allclose(fast.x_twin, slow.x_twin, rtol=0, atol=1e-9)


@pytest.mark.xdist_group("pool_setup")  # one worker computes pool_setup once
def test_windowed_ledger_and_twins(pool_setup):
    cfg, setup = pool_setup
    short = replace(setup, horizon_s=10.0)
    dt_res = simulate(short, VARIANTS["dt"], np.random.default_rng(1))
    nodt = simulate(short, VARIANTS["no-dt"], np.random.default_rng(1))
    steps = int(round(10.0 / cfg.sim.dt_s))
    sync_steps = int(round(2 * cfg.comm.sync_s / cfg.sim.dt_s))  # two windows of 5 s
    assert dt_res.ledger_t.size == sync_steps * 2 * len(K4)
    assert nodt.ledger_t.size == steps * 2 * len(K4)
    phase = np.mod(dt_res.ledger_t + 1e-9, cfg.comm.window_T_w_s)
    assert phase.max() < cfg.comm.sync_s  # messages only in the first part of each T_w (eq 9)
    assert nodt.x_twin is None and dt_res.x_twin is not None
    assert dt_res.matching_t.size == 2  # one matching step per window
    np.testing.assert_allclose(
        dt_res.ledger_distance_m,
        np.linalg.norm(
            dt_res.x[np.rint(dt_res.ledger_t / cfg.sim.dt_s).astype(int), dt_res.ledger_src, :3]
            - dt_res.x[np.rint(dt_res.ledger_t / cfg.sim.dt_s).astype(int), dt_res.ledger_dst, :3],
            axis=1,
        ),
    )
    m = simulation_metrics(dt_res, cfg.safety.safe_distance_rho_m, {})
    for key in (
        "swarm.final_error_max_m",
        "twin.final_matching_error_max_m",
        "matching.param_error_final",
        "swarm.min_obstacle_clearance_m",
        "energy.total_J",
    ):
        assert np.isfinite(m[key]), key
    assert m["irl.barrier_mode"] == "gradient"


@pytest.mark.xdist_group("pool_setup")  # one worker computes pool_setup once
def test_mass_change_is_applied_to_the_plant_only(pool_setup):
    cfg, setup = pool_setup
    res = simulate(
        replace(setup, horizon_s=cfg.change.time_s + 6.0),
        VARIANTS["no-matching"],
        np.random.default_rng(2),
    )
    true_mass = res.matching_true_mass_kg
    assert true_mass[0, 2] == pytest.approx(13.5) and true_mass[-1, 2] == pytest.approx(13.5 * 0.7)
    assert np.all(res.matching_mass_kg == res.matching_mass_kg[0])  # the twins are not told
    # the desired depth of AUVs 3 and 4 rises to -0.2 m
    assert res.target_m[2] + res.offsets_m[-1, 2, 2] == pytest.approx(-0.2)


def test_obstacles_and_change_come_from_the_config():
    from dtrepro.simulate import MassChange, Obstacles

    cfg = load_scenario("lake")
    obs = Obstacles.from_config(cfg.obstacles)
    assert obs.count == len(cfg.obstacles)
    expected = [o.tether_time_s or np.inf for o in cfg.obstacles]
    np.testing.assert_array_equal(obs.tether_time_s, expected)
    change = MassChange.from_config(cfg.change, cfg.swarm)
    np.testing.assert_array_equal(change.auvs, np.asarray(cfg.change.auvs) - 1)
    np.testing.assert_allclose(
        change.new_offsets_m[change.auvs, 2], cfg.change.new_depth_m - cfg.swarm.target_m[2]
    )


@pytest.mark.xdist_group("pool_setup")  # one worker computes pool_setup once
def test_eq9_own_position_is_the_on_board_twin_outside_the_sync_part(pool_setup):
    """Eq (9) literally: outside the sync part AUV i's controller uses its own twin's position
    (the on-board copy), in the sync part its measurement; the decomposition metrics exist."""
    cfg, setup = pool_setup
    short = replace(setup, horizon_s=10.0, own_position="twin", own_twin_input="measured_velocity")
    res = simulate(short, VARIANTS["dt"], np.random.default_rng(4))
    sync = res.sync
    np.testing.assert_array_equal(res.own_position_m[sync], res.position_meas[:-1][sync])
    off = ~sync
    assert not np.allclose(res.own_position_m[off], res.position_meas[:-1][off])
    # dead reckoning from the sync state stays within a few cm of the truth over 4 s
    assert np.abs(res.own_position_m[off] - res.x[:-1][off, :, :3]).max() < 0.1
    m = simulation_metrics(res, cfg.safety.safe_distance_rho_m, {})
    for key in (
        "twin.prediction_drift_max_m",
        "twin.prediction_drift_true_max_m",
        "control.estimate_error_final_max_m",
        "control.believed_swarm_error_final_max_m",
    ):
        assert np.isfinite(m[key]) and m[key] >= 0.0, key
    measured = simulate(replace(short, own_position="measured"), VARIANTS["dt"],
                        np.random.default_rng(4))
    np.testing.assert_array_equal(measured.own_position_m, measured.position_meas[:-1])


def test_window_ends_and_prediction_drift_by_hand():
    from types import SimpleNamespace

    from dtrepro.metrics import prediction_drift, window_ends

    sync = np.array([True, False, False, True, False, False])
    np.testing.assert_array_equal(window_ends(sync), [3])
    x = np.zeros((7, 1, 8))
    twin = np.zeros((7, 1, 8))
    twin[3, 0, :3] = [0.3, 0.4, 0.0]  # 0.5 m from the truth at the first sync after a window
    meas = np.zeros((7, 1, 3))
    meas[3, 0] = [0.3, 0.0, 0.0]
    res = SimpleNamespace(x=x, x_twin=twin, position_meas=meas, sync=sync)
    to_meas, to_truth = prediction_drift(res)
    np.testing.assert_allclose(to_meas, [[0.4]])
    np.testing.assert_allclose(to_truth, [[0.5]])


def test_the_papers_no_dt_knows_no_twin_and_no_current(tmp_path):
    """The paper's no-dt: nominal parameters (the twins' prior, never matched), zero current,
    policies learned on that model; no-dt-model keeps the estimate."""
    cfg = load_scenario("pool", ["sim.horizon_s=4", "change.time_s=2"])
    ctx = StageContext(cfg, tmp_path, "sim", ArtifactWriter(tmp_path), stage_rng(cfg.seed, "sim"))
    setup, policies, summary = sim_stage.nominal_knowledge(cfg, ctx, K4)
    assert set(policies) == {"nominal"} and summary["irl.converged"] in (0, 1)
    grid = np.array([[0.0, 3.0, -0.5], [1.0, 5.0, -1.0]])
    np.testing.assert_array_equal(setup.estimated_flow.velocity(grid, 0.0), 0.0)
    np.testing.assert_array_equal(setup.twin_theta, common.twin_theta(cfg))
    assert VARIANTS["no-dt"].knowledge == "nominal" and VARIANTS["no-dt-model"].knowledge == "twin"
    res = simulate(setup, VARIANTS["no-dt"], np.random.default_rng(1))
    assert res.x_twin is None and res.ledger_t.size == 80 * 2 * len(K4)
