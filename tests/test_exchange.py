"""Eq (9) over the channels (dtrepro/exchange.py) and the conventional baseline's disturbance
rejection (dtrepro/control/rejection.py): known answers on hand-built set-ups, and short closed
loops on the acoustic channel."""

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from dtrepro.config import (
    AcousticChannel,
    BernoulliLoss,
    EnergyConfig,
    EventSync,
    PeriodicSync,
    load_scenario,
)
from dtrepro.control import DisturbanceObserver, IntegralAction, SwarmGeometry
from dtrepro.control.geometry import inertia_diagonal, reference_positions
from dtrepro.dynamics import rhs
from dtrepro.energy import EnergyModel
from dtrepro.exchange import AcousticExchange, IdealExchange, stale_receptions, sync_part_s
from dtrepro.flow import RBFField
from dtrepro.metrics import simulation_metrics
from dtrepro.runner import ArtifactWriter, StageContext, stage_rng
from dtrepro.simulate import VARIANTS, simulate
from dtrepro.stages import common
from dtrepro.stages import simulate as sim_stage

K4 = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
START = np.array([[0.0, 0.0, -1.0], [2.0, 0.0, -1.0], [0.0, 2.0, -1.0], [2.0, 2.0, -1.0]])


def _setup(channel=None, sync=None, **extra):
    """The attributes an exchange reads, for four AUVs on a 2 m square (K4)."""
    states = np.zeros((4, 8))
    states[:, :3] = START
    return SimpleNamespace(
        links=K4,
        own_position="measured",
        sensing_radius_m=1.5,
        start_states=states,
        pair_tracks=SimpleNamespace(filtered=False),
        dt_s=0.05,
        channel=channel or AcousticChannel(kind="acoustic", jitter_s=0.0),
        sync=sync or PeriodicSync(),
        message_bits=256.0,
        bit_rate_bps=1000.0,
        energy=EnergyModel.from_config(EnergyConfig()),
        window_s=5.0,
        sync_s=1.0,
        **extra,
    )


def _acoustic(variant="dt", **kwargs):
    setup = _setup(**kwargs)
    channel = setup.channel
    setup.sync_s = sync_part_s(channel, 4, 256.0, 1000.0, 1.0)
    return AcousticExchange(setup, VARIANTS[variant], np.random.default_rng(0)), setup


def _states(positions):
    x = np.zeros((4, 8))
    x[:, :3] = positions
    return x


def _run(exchange, steps, positions, twins=None):
    """Drive ``exchange`` for ``steps`` control steps with fixed measured positions."""
    x = _states(positions)
    for k in range(steps):
        exchange.communicate(k * 0.05, x, x, True, twins)
    return x


def test_sync_part_is_at_least_one_full_round():
    channel = AcousticChannel(kind="acoustic")
    round_s = channel.round_s(4, 256.0, 1000.0)
    assert round_s == pytest.approx(4 * (0.256 + 0.01 + 100.0 / 1500.0))
    assert sync_part_s(channel, 4, 256.0, 1000.0, 1.0) == pytest.approx(round_s)  # 1 s < 1 round
    assert sync_part_s(channel, 4, 256.0, 1000.0, 3.0) == pytest.approx(2 * round_s)
    slots = channel.model_copy(update={"periodic_sync_part": "slot_starts"})
    assert sync_part_s(slots, 4, 256.0, 1000.0, 1.0) == 1.0
    assert sync_part_s(SimpleNamespace(kind="ideal"), 4, 256.0, 1000.0, 1.0) == 1.0


def test_twin_variant_sends_one_round_per_window_and_no_twin_every_slot():
    dt, _ = _acoustic("dt")
    nodt, _ = _acoustic("no-dt")
    steps = int(round(10.0 / 0.05))  # two windows of 5 s
    _run(dt, steps, START)
    _run(nodt, steps, START)
    slot = dt.channel.tdma.slot_s
    dt_rows, nodt_rows = dt.channel.log(), nodt.channel.log()
    sends = np.unique(dt_rows.t_send_s)
    expected = np.concatenate([w + slot * np.arange(4) for w in (0.0, 5.0)])
    np.testing.assert_allclose(sends, expected, atol=1e-9)  # AUVs 1-4, from each window's start
    assert len(dt_rows) == 8 * 3  # every broadcast reaches the 3 planned neighbours of K4
    nodt_sends = np.unique(nodt_rows.t_send_s)
    np.testing.assert_allclose(nodt_sends, slot * np.arange(nodt_sends.size), atol=1e-9)
    assert nodt_sends.size == int(np.ceil(10.0 / slot - 1e-9))
    assert dt_rows.delivered.all() and nodt_rows.delivered.all()


def test_a_copy_moves_only_with_a_received_message():
    exchange, _ = _acoustic("no-dt")
    moved = START + np.array([0.3, -0.2, 0.1])
    x = _states(moved)
    # AUV 1's slot starts at t = 0; its message (the measured position at t = 0) arrives after
    # the airtime, the propagation and the processing delay
    exchange.communicate(0.0, x, x, True)
    _, view, _ = exchange.views(x, None, True)
    np.testing.assert_allclose(view[1, 0], START[0])  # sent, not yet arrived
    arrival = 0.256 + 2.0 / 1500.0 + 0.09
    t = 0.05
    while t < arrival:
        exchange.communicate(t, x, x, True)
        t += 0.05
    exchange.communicate(t, x, x, True)
    _, view, _ = exchange.views(x, None, True)
    np.testing.assert_allclose(view[1, 0], moved[0])  # received: AUV 2's copy of AUV 1
    np.testing.assert_allclose(view[1, 3], START[3])  # AUV 4 has not sent yet
    lost, _ = _acoustic("no-dt", channel=AcousticChannel(
        kind="acoustic", loss=BernoulliLoss(kind="bernoulli", p=1.0)
    ))
    _run(lost, 100, moved)
    _, view, _ = lost.views(x, None, True)
    others = [0, 2, 3]  # (its own entry is its own measurement)
    np.testing.assert_allclose(view[1, others], START[others])  # nothing arrived: starts stay
    assert not lost.channel.log().delivered.any()


def test_the_twin_fills_the_gap_between_messages():
    exchange, _ = _acoustic("dt")
    x = _states(START)
    estimate = x.copy()
    for k in range(40):  # 2 s: the first round has arrived everywhere
        exchange.communicate(k * 0.05, x, x, True, estimate)
    step = np.array([0.1, 0.0, 0.0])
    after = estimate.copy()
    after[:, :3] += step
    exchange.twin_moved(estimate, after)
    _, view, _ = exchange.views(x, None, False)
    for i, j in K4:
        np.testing.assert_allclose(view[i, j], START[j] + step)  # anchor + the twin's motion
        np.testing.assert_allclose(view[j, i], START[i] + step)


def test_event_trigger_sends_on_prediction_error_and_heartbeat():
    sync = EventSync(kind="event", threshold_m=0.1, heartbeat_s=4.0, min_interval_s=1.5)
    exchange, _ = _acoustic("dt", sync=sync)
    x = _states(START)
    for k in range(int(round(12.0 / 0.05))):  # still: only the first messages and heartbeats
        exchange.communicate(k * 0.05, x, x, True, x)
    sends = exchange.channel.log()
    auv1 = np.unique(sends.t_send_s[sends.src == 0])
    gaps = np.diff(auv1)
    assert auv1[0] == 0.0 and np.all(gaps >= 4.0 - 1e-9) and np.all(gaps < 4.0 + 1.4)
    moved = START.copy()
    moved[2] += [0.5, 0.0, 0.0]  # AUV 3 departs from its own prediction by 0.5 m
    x2 = _states(moved)
    before = len(exchange.channel.log())
    t0 = 12.0
    for k in range(int(round(2.0 / 0.05))):
        exchange.communicate(t0 + k * 0.05, x2, x2, True, x2)
    new = exchange.channel.log()
    fresh = new.src[before:]
    assert 2 in fresh.tolist()  # AUV 3 sent within one round of the departure
    np.testing.assert_allclose(exchange.own_prediction()[2], moved[2])


def test_stale_flag_marks_a_reception_after_a_long_silence():
    from dtrepro.channel import Receptions

    rows = Receptions(
        t_send_s=np.array([0.0, 1.0, 20.0]),
        t_arrival_s=np.array([0.3, 1.3, 20.3]),
        src=np.array([0, 0, 0]),
        dst=np.array([1, 1, 1]),
        distance_m=np.ones(3),
        bits=np.full(3, 256.0),
        delivered=np.array([True, True, True]),
        energy_J=np.zeros(3),
    )
    np.testing.assert_array_equal(stale_receptions(rows, 10.0), [0, 0, 1])


def test_ideal_exchange_sends_every_link_in_the_sync_part():
    setup = _setup(channel=SimpleNamespace(kind="ideal"))
    exchange = IdealExchange(setup, 3)
    x = _states(START)
    for k in range(3):
        exchange.communicate(k * 0.05, x, x, True)
    exchange.communicate(0.15, x, x, False)
    ledger = exchange.ledger(256.0, setup.energy)
    assert ledger["ledger_t"].size == 3 * 2 * len(K4)
    assert exchange.info() == {}


# --------------------------------------------------------------------------- disturbance rejection
def _geometry():
    adjacency = np.zeros((4, 4), dtype=bool)
    adjacency[K4[:, 0], K4[:, 1]] = adjacency[K4[:, 1], K4[:, 0]] = True
    return SwarmGeometry(
        START - START[0], adjacency, START[0], np.array([1.0, 0, 0, 0]), 0.5, 0.0
    )


def test_observer_recovers_a_constant_force_on_the_nominal_model():
    theta = np.tile(common.plant_theta(load_scenario("pool")), (1, 1))[:4]
    dob = DisturbanceObserver(time_constant_s=0.5, limit_N=100.0, dt_s=0.05, n_auv=4)
    force = np.array([[6.0, -4.0, 2.0, 0.1]] * 4)
    x = np.zeros((4, 8))
    x[:, :3] = START
    tau = np.zeros((4, 4))
    for _ in range(200):  # Euler steps of eq (1) with the unmodelled force added
        bias = dob.thrust(_geometry(), x, np.repeat(START[None], 4, axis=0), theta)
        dob.applied(tau)
        x = x + 0.05 * rhs(x, tau + force, None, None, theta, surface=False)
        tau = bias
    np.testing.assert_allclose(dob.estimate_N, force, rtol=1e-6)
    assert inertia_diagonal(theta).shape == (4, 4)


def test_integral_action_integrates_the_reference_error_and_clips():
    geometry = _geometry()
    action = IntegralAction(gain_N_per_m_s=2.0, limit_N=1.0, dt_s=0.05, n_auv=4)
    own = np.zeros((4, 8))
    own[:, :3] = START
    own[:, 3] = np.pi / 2  # facing +y: an inertial +x force is a body −y (sway) force
    own[0, 0] -= 0.5  # the leader 0.5 m short of its reference in x
    view = np.repeat(START[None], 4, axis=0)
    error = reference_positions(geometry, view) - own[:, :3]
    body = action.thrust(geometry, own, view, None)
    np.testing.assert_allclose(action.force_N, 2.0 * 0.05 * error)
    np.testing.assert_allclose(body[0, :2], [0.0, -2.0 * 0.05 * error[0, 0]], atol=1e-12)
    for _ in range(1000):
        action.thrust(geometry, own, view, None)
    assert np.linalg.norm(action.force_N[0]) == pytest.approx(1.0)
    assert action.fresh().force_N.sum() == 0.0


# --------------------------------------------------------------------------- closed loops
@pytest.fixture(scope="module")
def acoustic_pool():
    cfg = load_scenario("pool", ["sim.horizon_s=16", "change.time_s=12",
                                 "control.policy.kind=acceleration",
                                 "comm.channel.kind=acoustic"])
    ctx = StageContext(cfg, Path("."), "sim", ArtifactWriter(Path(".")), stage_rng(cfg.seed, "sim"))
    estimated = RBFField(common.layout_alpha(cfg))
    _, policies = sim_stage.learn(cfg, ctx, estimated, K4)
    return cfg, sim_stage.build_setup(cfg, K4, estimated, policies["auv"], policies["twin"])


@pytest.mark.xdist_group("acoustic_pool")
def test_acoustic_closed_loop_ledger_and_metrics(acoustic_pool):
    cfg, setup = acoustic_pool
    res = simulate(setup, VARIANTS["dt"], np.random.default_rng(3))
    nodt = simulate(setup, VARIANTS["no-dt"], np.random.default_rng(3))
    assert res.ledger_delivered is not None and res.ledger_delivered.all()
    delay = res.ledger_delay_s
    assert delay.min() >= 0.256 + 0.09 and delay.max() <= 0.256 + 0.09 + 0.01 + 0.07
    m = simulation_metrics(res, cfg.safety.safe_distance_rho_m, {})
    n = simulation_metrics(nodt, cfg.safety.safe_distance_rho_m, {})
    assert m["comm.transmissions"] == 4 * 4  # one round in each of the windows at 0, 5, 10, 15 s
    assert n["comm.transmissions"] > 3 * m["comm.transmissions"]
    assert m["comm.age_max_s"] < cfg.comm.window_T_w_s + 1.0
    assert n["comm.age_max_s"] < 2 * n["comm.tdma_round_s"]
    assert m["comm.lost"] == 0 and m["comm.delivery_ratio"] == 1.0
    assert np.all(np.isfinite(res.x))


@pytest.mark.xdist_group("acoustic_pool")
def test_acoustic_loss_is_seeded_and_costs_energy(acoustic_pool):
    _, setup = acoustic_pool
    lossy = replace(setup, channel=AcousticChannel(
        kind="acoustic", loss=BernoulliLoss(kind="bernoulli", p=0.3)
    ))
    a = simulate(lossy, VARIANTS["no-dt"], np.random.default_rng(5))
    b = simulate(lossy, VARIANTS["no-dt"], np.random.default_rng(5))
    np.testing.assert_array_equal(a.ledger_delivered, b.ledger_delivered)
    np.testing.assert_array_equal(a.x, b.x)
    share = 1.0 - a.ledger_delivered.mean()
    assert 0.2 < share < 0.4
    assert np.all(a.ledger_energy_J > 0)  # a lost message costs its energy too
