"""Eq (10)'s barriers: the gradient is the barrier cost's, zero outside its range, and it keeps the
distances where they matter (the ``*-crossing`` configs collide without it)."""

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from dtrepro.backend import CASADI, NUMPY
from dtrepro.barriers import (
    FAR_AWAY_M,
    BarrierSettings,
    PairTracks,
    PairTrackSettings,
    _cylinder_surface_offset,
    auv_barrier_accel,
    casadi_barrier_accel,
    eq10_barrier_cost,
    obstacle_barrier_accel,
    pair_barrier_view,
)
from dtrepro.check import evaluate
from dtrepro.config import ConfigError, ControlConfig, SafetyConfig, SensorConfig, load_scenario
from dtrepro.flow import RBFField
from dtrepro.metrics import simulation_metrics
from dtrepro.runner import ArtifactWriter, StageContext, stage_rng
from dtrepro.simulate import VARIANTS, simulate
from dtrepro.stages import common
from dtrepro.stages import simulate as sim_stage

EQ10 = BarrierSettings.from_config(
    ControlConfig(barrier={"kind": "eq10", "tie_break": 0.0}), SafetyConfig()
)
POTENTIAL = BarrierSettings.from_config(
    ControlConfig(barrier={"kind": "potential_field"}), SafetyConfig()
)
SENSING_M = 1.5
BASE = np.array([[0.0, 0.0, -1.0], [0.8, 0.3, -1.2]])
HEIGHT, RADIUS = np.array([1.0, 0.6]), np.array([0.15, 0.3])


def _pair_cost(ops, p, others, s: BarrierSettings):
    """Σ_j b(‖p − p_j‖ − R#) of the eq10 form (p symbolic or numeric (3,))."""
    total = 0.0
    for q in others:
        d = p - q
        dist = ops.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        g = dist - s.min_separation_m
        total = total + eq10_barrier_cost(ops, g, s.k_ij, s.eq10_auv_range_m, s.eq10_floor_m)
    return total


def _obstacle_cost(ops, p, s: BarrierSettings = EQ10):
    """Σ_m b(surface distance − ρ) of the eq10 form over the sensed cylinders."""
    total = 0.0
    for base, h, r in zip(BASE, HEIGHT, RADIUS, strict=True):
        *_, dist = _cylinder_surface_offset(ops, *(p[c] - base[c] for c in range(3)), h, r)
        g = dist - s.safe_distance_m
        b = eq10_barrier_cost(ops, g, s.k_o, s.eq10_obstacle_range_m, s.eq10_floor_m)
        total = total + ops.where(dist <= SENSING_M, b, 0.0)
    return total


def _jacobian(cost_fn, point):
    p = ca.SX.sym("p", 3)
    fn = ca.Function("grad", [p], [ca.jacobian(cost_fn(CASADI, p), p)])
    return np.asarray(fn(point)).ravel()


def _finite_difference(cost_fn, point, h=1e-7):
    out = np.empty(3)
    for c in range(3):
        step = np.zeros(3)
        step[c] = h
        out[c] = (cost_fn(NUMPY, point + step) - cost_fn(NUMPY, point - step)) / (2 * h)
    return out


def test_auv_barrier_is_minus_gain_times_the_gradient_of_the_eq10_cost():
    rng = np.random.default_rng(0)
    n_checked = 0
    draws = 0
    while draws < 30:
        pos = rng.normal(scale=0.15, size=(4, 3))
        gaps = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(4, 1)]
        if (gaps - EQ10.min_separation_m).min() <= EQ10.eq10_floor_m + 5e-3:
            continue  # below the floor the push is the floor's (a bound, not b's gradient)
        draws += 1
        acc, active = auv_barrier_accel(np.broadcast_to(pos[None], (4, 4, 3)), EQ10)
        for i in range(4):
            others = np.delete(pos, i, axis=0)
            cost = lambda ops, p, o=others: _pair_cost(ops, p, o, EQ10)  # noqa: E731
            grad = _jacobian(cost, pos[i])
            np.testing.assert_allclose(acc[i], -EQ10.eq10_gain_s2 * grad, rtol=1e-9, atol=1e-12)
            fd = _finite_difference(cost, pos[i])
            np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * max(1.0, abs(fd).max()))
            assert active[i] == bool(np.any(grad != 0.0))
            n_checked += bool(active[i])
    assert n_checked >= 20  # most draws put some pair inside the range


def test_obstacle_barrier_is_minus_gain_times_the_gradient_of_the_eq10_cost():
    rng = np.random.default_rng(1)
    pts = np.column_stack(
        [rng.uniform(-0.7, 1.5, 200), rng.uniform(-0.7, 1.0, 200), rng.uniform(-1.6, 0.3, 200)]
    )
    *_, dist = _cylinder_surface_offset(
        NUMPY, *(pts[:, None, c] - BASE[None, :, c] for c in range(3)), HEIGHT, RADIUS
    )
    # outside ρ + the floor (below the floor the push is the floor's: a bound, not b's gradient)
    pts = pts[(dist - EQ10.safe_distance_m > EQ10.eq10_floor_m + 5e-3).all(axis=1)]
    acc, active = obstacle_barrier_accel(pts, np.zeros_like(pts), BASE, HEIGHT, RADIUS, 1.5, EQ10)
    n_active = 0
    for k, p in enumerate(pts):
        grad = _jacobian(_obstacle_cost, p)
        np.testing.assert_allclose(acc[k], -EQ10.eq10_gain_s2 * grad, rtol=1e-9, atol=1e-12)
        fd = _finite_difference(_obstacle_cost, p)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * max(1.0, abs(fd).max()))
        n_active += bool(active[k])
    assert n_active >= 30


@pytest.mark.parametrize("settings", [EQ10, POTENTIAL], ids=["eq10", "potential_field"])
def test_barriers_are_zero_outside_their_range_and_off_means_none(settings):
    eq10 = bool(settings.eq10)
    auv_range = settings.eq10_auv_range_m if eq10 else settings.auv_range_m
    gap = settings.min_separation_m + auv_range
    pos = np.array([[0.0, 0.0, -1.0], [gap + 1e-9, 0.0, -1.0], [0.0, gap - 1e-3, -1.0]])
    acc, active = auv_barrier_accel(np.broadcast_to(pos[None], (3, 3, 3)), settings)
    assert np.all(acc[1] == 0.0) and not active[1]  # AUV 2: just outside both ranges
    assert active[0] and active[2]  # AUVs 1 and 3: just inside one another's range
    obs_range = settings.eq10_obstacle_range_m if eq10 else settings.obstacle_range_m
    wall = RADIUS[0] + settings.safe_distance_m + obs_range
    pts = np.array([[wall + 1e-9, 0.0, -0.5], [wall - 1e-3, 0.0, -0.5], [0.2, 0.0, -0.5]])
    acc_o, active_o = obstacle_barrier_accel(
        pts, np.zeros_like(pts), BASE[:1], HEIGHT[:1], RADIUS[:1], SENSING_M, settings
    )
    assert np.all(acc_o[0] == 0.0) and not active_o[0]
    assert active_o[1] and acc_o[1, 0] > 0.0 and acc_o[2, 0] > 0.0
    off = replace(settings, enabled=0.0)
    acc, active = auv_barrier_accel(np.broadcast_to(pos[None], (3, 3, 3)), off)
    acc_o, active_o = obstacle_barrier_accel(
        pts, np.zeros_like(pts), BASE[:1], HEIGHT[:1], RADIUS[:1], SENSING_M, off
    )
    assert not active.any() and not active_o.any()
    assert np.all(acc == 0.0) and np.all(acc_o == 0.0)


def test_eq10_cost_and_gradient_vanish_continuously_at_the_range():
    s = EQ10
    g_on = s.eq10_auv_range_m
    g = np.array([g_on - 1e-4, g_on - 1e-6, g_on, g_on + 1e-3])
    b = eq10_barrier_cost(NUMPY, g, s.k_ij, g_on, s.eq10_floor_m)
    assert b[0] > b[1] > 0.0 and b[2] == 0.0 and b[3] == 0.0
    assert b[1] < 1e-6  # C0 and, since b ~ (g_on − g)², C1: no jump in the push
    # the leading term is eq (10)'s k/g²
    small = 0.02
    lead = eq10_barrier_cost(NUMPY, np.array(small), s.k_ij, g_on, s.eq10_floor_m)
    assert lead == pytest.approx(s.k_ij / small**2 * (1 - small / g_on) ** 2)


@pytest.mark.parametrize("settings", [EQ10, POTENTIAL], ids=["eq10", "potential_field"])
def test_casadi_barrier_is_the_numpy_barrier(settings):
    settings = replace(settings, tie_break=0.5)
    rng = np.random.default_rng(3)
    n, k = 4, BASE.shape[0]
    own = ca.SX.sym("own", 3)
    goal = ca.SX.sym("goal", 2)
    sensed = ca.SX.sym("sensed", 3, n)
    others = ca.SX.sym("others", 1, n)
    accel, active = casadi_barrier_accel(
        CASADI,
        own,
        (goal[0], goal[1]),
        sensed,
        others,
        ca.DM(BASE.T),
        ca.DM(HEIGHT[None]),
        ca.DM(RADIUS[None]),
        SENSING_M,
        settings,
        k,
    )
    fn = ca.Function("b", [own, goal, sensed, others], [ca.vertcat(*accel), active])
    for _ in range(20):
        pos = rng.normal(scale=0.3, size=(n, 3)) + [0.3, 0.1, -0.6]
        goal_dir = rng.normal(size=(n, 3))
        a_auv, act_auv = auv_barrier_accel(np.broadcast_to(pos[None], (n, n, 3)), settings)
        a_obs, act_obs = obstacle_barrier_accel(
            pos, goal_dir, BASE, HEIGHT, RADIUS, SENSING_M, settings
        )
        for i in range(n):
            mask = np.ones((1, n))
            mask[0, i] = 0.0
            got, act = fn(pos[i], goal_dir[i, :2], pos.T, mask)
            np.testing.assert_allclose(
                np.asarray(got).ravel(), a_auv[i] + a_obs[i], rtol=1e-12, atol=1e-12
            )
            assert (float(act) > 0) == bool(act_auv[i] | act_obs[i])


def test_a_floor_outside_the_range_is_one_line_naming_the_field():
    with pytest.raises(ConfigError, match="control.barrier.floor_m"):
        load_scenario("pool", ["control.barrier.floor_m=0.2"])


# ------------------------------------------------------------------- what the pair term reads
TRACKS = PairTrackSettings.from_config(ControlConfig(), SensorConfig())
DT_S = 0.05


def _noisy_pair_run(spacing_m, speed_mps, steps, seed):
    """Two AUVs, AUV 2 at ``spacing_m`` in x from AUV 1 plus ``speed_mps`` t in y, sensed with
    the sensors' noise; returns the true and the raw / filtered relative positions p_1 − p_2."""
    rng = np.random.default_rng(seed)
    tracks = PairTracks(TRACKS, 2, DT_S)
    sigma = np.array([TRACKS.horizontal_sigma_m] * 2 + [TRACKS.depth_sigma_m])
    in_range = np.ones((2, 2), dtype=bool)
    true, raw, filt = [], [], []
    for k in range(steps):
        p = np.array([[0.0, 0.0, -1.0], [spacing_m, speed_mps * k * DT_S, -1.0]])
        sensed = p + sigma * rng.standard_normal((2, 3))
        filt.append(tracks.update(sensed, in_range)[0, 1].copy())
        true.append(p[0] - p[1])
        raw.append(sensed[0] - sensed[1])
    return np.array(true), np.array(raw), np.array(filt)


def test_pair_filter_cuts_the_sensor_noise_and_follows_a_moving_neighbour():
    for speed in (0.0, 0.3):  # at rest, and a neighbour passing at 0.3 m/s
        true, raw, filt = _noisy_pair_run(0.4, speed, 2000, seed=4)
        settled = slice(200, None)
        raw_err = np.linalg.norm(raw - true, axis=1)[settled]
        filt_err = np.linalg.norm(filt - true, axis=1)[settled]
        # σ_a = 1 m/s² (config): RMS 2.3 cm against the raw 4.2 cm
        assert np.sqrt(np.mean(filt_err**2)) < 0.6 * np.sqrt(np.mean(raw_err**2)), speed
        assert abs(np.mean((filt - true)[settled, 1])) < 2e-3  # no lag on constant velocity
    # a track starts on the first sensed relative position: no transient from zero
    _, raw, filt = _noisy_pair_run(0.4, 0.0, 1, seed=5)
    np.testing.assert_array_equal(filt[0], raw[0])


def test_filtered_pair_term_does_not_kick_on_noise_at_the_formation_spacing():
    """The sea's pairs 0.40 m apart (gap 0.20 m, 5 cm outside the term's range): the raw sensed
    positions bring the pair term on in 4.1 % of the steps, the filtered gap in 0.25 %."""
    true, raw, filt = _noisy_pair_run(0.4, 0.0, 3000, seed=6)
    own = np.array([[0.0, 0.0, -1.0], [0.4, 0.0, -1.0]])
    in_range = np.ones((2, 2), dtype=bool)

    def active_share(rel):
        hits = 0
        for d in rel:
            view = pair_barrier_view(own, np.array([[np.zeros(3), d], [-d, np.zeros(3)]]), in_range)
            _, active = auv_barrier_accel(view, EQ10)
            hits += bool(active[0])
        return hits / len(rel)

    assert active_share(true) == 0.0
    assert active_share(raw) > 0.02
    assert active_share(filt[200:]) < 0.1 * active_share(raw)


def test_pair_view_gives_the_relative_position_whatever_the_own_position():
    rng = np.random.default_rng(7)
    own = rng.normal(size=(3, 3))
    rel = rng.normal(scale=0.3, size=(3, 3, 3))
    in_range = np.array([[True, True, False], [True, True, True], [False, True, True]])
    view = pair_barrier_view(own, rel, in_range)
    for i in range(3):
        np.testing.assert_array_equal(view[i, i], own[i])
        for j in range(3):
            if i != j and in_range[i, j]:
                np.testing.assert_allclose(own[i] - view[i, j], rel[i, j], atol=1e-15)
    assert np.all(view[0, 2] == FAR_AWAY_M) and np.all(view[2, 0] == FAR_AWAY_M)


def test_pair_tracks_restart_when_a_neighbour_comes_back_into_range():
    tracks = PairTracks(TRACKS, 2, DT_S)
    on, off = np.ones((2, 2), bool), np.eye(2, dtype=bool)
    a = np.array([[0.0, 0.0, -1.0], [0.5, 0.0, -1.0]])
    for _ in range(50):
        tracks.update(a, on)
    tracks.update(a, off)
    b = np.array([[0.0, 0.0, -1.0], [1.2, 0.4, -1.0]])
    np.testing.assert_array_equal(tracks.update(b, on)[1, 0], b[1] - b[0])


# --------------------------------------------------------------------------- where they matter
def _setup(name: str):
    """The crossing config's closed loop, as the sim stage builds it (complete graph: eq 8 with
    d ≤ 3 on four AUVs; the configured neuron layout as the flow estimate, no current known)."""
    cfg = load_scenario(name)
    n = cfg.swarm.n_auv
    links = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    ctx = StageContext(cfg, Path("."), "sim", ArtifactWriter(Path(".")), stage_rng(cfg.seed, "sim"))
    estimated = RBFField(common.layout_alpha(cfg))
    _, policies = sim_stage.learn(cfg, ctx, estimated, links)
    return cfg, sim_stage.build_setup(cfg, links, estimated, policies["auv"], policies["twin"])


def _rows(cfg, setup, variant: str):
    res = simulate(setup, VARIANTS[variant], np.random.default_rng(cfg.seed))
    metrics = {f"sim/{variant}": simulation_metrics(res, cfg.safety.safe_distance_rho_m, {})}
    thresholds = [t for t in cfg.thresholds if t.metric.startswith(f"sim/{variant}:")]
    assert {t.metric.split(":")[1] for t in thresholds} == {
        "swarm.min_inter_auv_distance_m",
        "swarm.min_obstacle_clearance_m",
    }
    return evaluate(thresholds, metrics)


@pytest.mark.parametrize("name", ["pool-crossing", "lake-crossing", "sea-crossing"])
def test_crossing_collides_without_barriers_and_keeps_every_distance_with_them(name):
    cfg, setup = _setup(name)
    assert cfg.control.barrier.kind == "eq10"
    off = replace(setup, barrier=replace(setup.barrier, enabled=0.0))
    for variant in ("dt", "no-dt"):
        on_rows = _rows(cfg, setup, variant)
        assert all(r.passed for r in on_rows), [(r.metric, r.value) for r in on_rows]
        off_rows = _rows(cfg, off, variant)
        assert not any(r.passed for r in off_rows), [(r.metric, r.value) for r in off_rows]
        # "collide": a pair inside R# and a vehicle inside an obstacle's ρ
        by_metric = {r.metric.split(":")[1]: r.value for r in off_rows}
        assert by_metric["swarm.min_inter_auv_distance_m"] < cfg.safety.min_separation_R_m
        assert by_metric["swarm.min_obstacle_clearance_m"] < 0.0
