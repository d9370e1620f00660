"""The acoustic channel (dtrepro.channel) and its schema (dtrepro.config.channel): known answers
against independent oracles (closed forms, hand computations, binomial and Markov-chain bounds)."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from dtrepro.channel import (
    Channel,
    EventTrigger,
    Receptions,
    TdmaSchedule,
    _delivery_ratio,
    age_summary,
    airtime_s,
    energy_terms_J,
    event_due,
    information_age,
    slot_s,
    tdma_round_s,
)
from dtrepro.config import EnergyConfig, Strict
from dtrepro.config.channel import (
    AcousticChannel,
    ChannelConfig,
    EventSync,
    GilbertElliottLoss,
    IdealChannel,
    PeriodicSync,
    RangeLoss,
    SyncConfig,
)
from dtrepro.config.loading import _format_error
from dtrepro.energy import EnergyModel, message_energy_J

BITS, RATE = 256.0, 1e3  # Table 1: 10^3 bps; comm.message_bits
ENERGY = EnergyModel.from_config(EnergyConfig())
QUIET = {"jitter_s": 0.0, "processing_delay_s": 0.0, "extra_delay_s": 0.0}


def acoustic(**changes) -> AcousticChannel:
    return AcousticChannel.model_validate({"kind": "acoustic", **changes})


def channel(cfg, n_auv=4, seed=1, max_degree=3) -> Channel:
    return Channel(cfg, n_auv, BITS, RATE, ENERGY, np.random.default_rng(seed), max_degree)


def line(n: int, spacing_m: float = 2.0) -> np.ndarray:
    """N AUVs on the x axis, ``spacing_m`` apart."""
    pos = np.zeros((n, 3))
    pos[:, 0] = spacing_m * np.arange(n)
    return pos


def run_broadcasts(ch: Channel, sender_of, receivers_of, positions, n_sends: int) -> Receptions:
    """``n_sends`` broadcasts, one per TDMA slot."""
    for k in range(n_sends):
        ch.broadcast(k * ch.tdma.slot_s, sender_of(k), positions, receivers_of(k))
    return ch.log()


# --------------------------------------------------------------------------- TDMA timing
def test_tdma_round_known_answer():
    cfg = acoustic(guard_time_s=0.01, max_range_m=100.0)
    assert airtime_s(BITS, RATE) == pytest.approx(0.256)
    assert tdma_round_s(4, cfg, BITS, RATE) == pytest.approx(4 * (0.256 + 0.01 + 100 / 1500))
    assert tdma_round_s(4, cfg, BITS, RATE) == pytest.approx(1.330667, abs=1e-6)
    # the issue's ~1.1 s for four 256-bit broadcasts at 1 kbit/s: > 1 s even with no guard, 10 m
    assert tdma_round_s(4, acoustic(guard_time_s=0.0, max_range_m=10.0), BITS, RATE) > 1.0
    # a unicast slot carries one message per planned neighbour back to back
    assert slot_s(cfg, BITS, RATE, 3) == pytest.approx(3 * 0.256 + 0.01 + 100 / 1500)
    unicast = channel(acoustic(energy_per="unicast"), max_degree=2)
    assert unicast.tdma.slot_s == pytest.approx(slot_s(unicast.cfg, BITS, RATE, 2))


def test_tdma_schedule_owner_and_slot_starts():
    sched = TdmaSchedule(n_auv=4, slot_s=0.3)
    assert sched.round_s == pytest.approx(1.2)
    t = np.array([0.0, 0.29, 0.3, 0.6, 0.95, 1.2, 1.5])
    assert sched.owner(t, 0.0).tolist() == [0, 0, 1, 2, 3, 0, 1]
    assert sched.owner(5.0 + 0.3, 5.0) == 1  # restarted at a window's start
    auv, start = sched.starts_in(0.0, 2.4, 0.0)  # two rounds: each AUV owns one slot per round
    assert auv.tolist() == [0, 1, 2, 3, 0, 1, 2, 3]
    np.testing.assert_allclose(start, 0.3 * np.arange(8))
    auv, start = sched.starts_in(0.3, 0.6, 0.0)  # half-open [t0, t1)
    assert auv.tolist() == [1] and start == pytest.approx([0.3])
    auv, _ = sched.starts_in(5.0, 5.05, 5.0)  # a control step of 0.05 s at a window's start
    assert auv.tolist() == [0]
    assert sched.starts_in(0.31, 0.59, 0.0)[0].size == 0


def test_broadcast_on_a_busy_medium_is_refused():
    ch = channel(acoustic())
    ch.broadcast(0.0, 0, line(4), [1])
    with pytest.raises(ValueError, match="medium is busy"):
        ch.broadcast(0.5 * ch.tdma.slot_s, 1, line(4), [0])
    ch.broadcast(ch.tdma.slot_s, 1, line(4), [0])  # the next slot is free


# --------------------------------------------------------------------------- ideal channel
def test_ideal_channel_delivers_everything_at_once():
    ch = channel(IdealChannel(), max_degree=3)
    pos = line(4, 1.5)
    for k in range(50):  # every AUV at every step, no medium access
        for i in range(4):
            ch.broadcast(0.05 * k, i, pos, [j for j in range(4) if j != i])
    log = ch.log()
    assert len(log) == 50 * 12 and log.delivered.all()
    np.testing.assert_array_equal(log.t_arrival_s, log.t_send_s)
    np.testing.assert_array_equal(log.energy_J, message_energy_J(BITS, log.distance_m, ENERGY))
    assert len(ch.arrivals(0.05 * 49)) == len(log) and len(ch.arrivals(10.0)) == 0


# --------------------------------------------------------------------------- delays
def test_propagation_delay_is_distance_over_sound_speed():
    ch = channel(acoustic(**QUIET), n_auv=4)
    pos = np.array([[0.0, 0, 0], [30.0, 0, 0], [0, 40.0, 0], [0, 0, -75.0]])
    rows = ch.broadcast(0.0, 0, pos, [1, 2, 3])
    np.testing.assert_allclose(rows.distance_m, [30.0, 40.0, 75.0])
    np.testing.assert_allclose(rows.t_arrival_s - 0.256, np.array([30.0, 40.0, 75.0]) / 1500)


def test_processing_jitter_and_extra_delay():
    cfg = acoustic(processing_delay_s=0.09, jitter_s=0.02, extra_delay_s=0.5)
    ch = channel(cfg, n_auv=30)
    log = run_broadcasts(ch, lambda k: k % 30, lambda k: [(k + 1) % 30], line(30, 1.0), 600)
    fixed = log.t_send_s + 0.256 + log.distance_m / 1500 + 0.09 + 0.5
    jitter = log.t_arrival_s - fixed
    assert jitter.min() >= 0 and jitter.max() <= 0.02
    assert jitter.mean() == pytest.approx(0.01, abs=4 * 0.02 / math.sqrt(12 * 600))


def test_arrivals_returns_each_delivered_row_once_when_it_has_arrived():
    ch = channel(acoustic(**QUIET, loss={"kind": "bernoulli", "p": 0.5}), n_auv=8)
    pos = line(8, 150.0 / 7)
    for k in range(8):
        ch.broadcast(k * ch.tdma.slot_s, k, pos, [j for j in range(8) if j != k])
    log, got = ch.log(), []
    for t in np.arange(0.0, 5.0, 0.05):
        now = ch.arrivals(t)
        assert (now.t_arrival_s <= t + 1e-9).all() and now.delivered.all()
        got.append(now)
    got = Receptions.concat(got)
    assert len(got) == int(log.delivered.sum()) and len(got) < len(log)
    def key(r: Receptions) -> list:
        return sorted(zip(r.t_send_s.tolist(), r.src.tolist(), r.dst.tolist(), strict=True))

    assert key(got) == key(log.select(log.delivered))


# --------------------------------------------------------------------------- loss models
def test_bernoulli_loss_rate_within_binomial_bound():
    p, n_auv, sends = 0.3, 41, 500
    ch = channel(acoustic(loss={"kind": "bernoulli", "p": p}), n_auv=n_auv)
    others = lambda k: [j for j in range(n_auv) if j != k % n_auv]  # noqa: E731
    log = run_broadcasts(ch, lambda k: k % n_auv, others, line(n_auv, 1.0), sends)
    n = len(log)
    assert n == sends * (n_auv - 1)
    assert abs((~log.delivered).mean() - p) <= 5 * math.sqrt(p * (1 - p) / n)
    lost = log.select(~log.delivered)
    np.testing.assert_array_equal(lost.energy_J > 0, True)  # lost packets cost energy too


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_bernoulli_extremes(p):
    ch = channel(acoustic(loss={"kind": "bernoulli", "p": p}), n_auv=4)
    log = run_broadcasts(ch, lambda k: k % 4, lambda k: [(k + 1) % 4], line(4), 200)
    assert log.delivered.all() if p == 0 else not log.delivered.any()


def test_gilbert_elliott_helpers_closed_form():
    ge = GilbertElliottLoss(
        kind="gilbert_elliott", step_s=0.5, p_good_to_bad_per_step=0.1, p_bad_to_good_per_step=0.4,
        loss_good=0.05, loss_bad=0.9,
    )
    assert ge.bad_share == pytest.approx(0.1 / 0.5)
    assert ge.mean_loss == pytest.approx(0.8 * 0.05 + 0.2 * 0.9)
    assert ge.mean_burst_s == pytest.approx(0.5 / 0.4)
    made = GilbertElliottLoss.from_mean(0.3, 3.0, 1.0)  # the 30 % with 3 s bursts
    assert made.mean_loss == pytest.approx(0.3) and made.mean_burst_s == pytest.approx(3.0)
    assert made.p_bad_to_good_per_step == pytest.approx(1 / 3)
    assert made.p_good_to_bad_per_step == pytest.approx((1 / 3) * 0.3 / 0.7)
    with pytest.raises(ValidationError):
        GilbertElliottLoss.from_mean(0.3, 0.5, 1.0)  # a burst shorter than a step


def _ge_log(p_gb, p_bg, n_links, n_steps, every=1, seed=3):
    """Sender 0 broadcasts to ``n_links`` receivers once every ``every`` chain steps."""
    loss = {"kind": "gilbert_elliott", "step_s": 1.0, "p_good_to_bad_per_step": p_gb,
            "p_bad_to_good_per_step": p_bg}
    ch = channel(acoustic(loss=loss), n_auv=n_links + 1, seed=seed)
    pos, receivers = line(n_links + 1, 1.0), list(range(1, n_links + 1))
    for k in range(n_steps):
        ch.broadcast(float(k * every), 0, pos, receivers)
    return (~ch.log().delivered).reshape(n_steps, n_links)  # (steps, links) lost


def test_gilbert_elliott_stationary_loss_and_mean_burst():
    p_gb, p_bg, links, steps = 0.1, 0.25, 20, 4000
    lost = _ge_log(p_gb, p_bg, links, steps)  # loss_good 0, loss_bad 1: lost == bad state
    pi, lam = p_gb / (p_gb + p_bg), 1 - p_gb - p_bg
    n = lost.size
    # variance of a stationary two-state chain's mean: π(1 − π)/n · (1 + λ)/(1 − λ)
    assert abs(lost.mean() - pi) <= 5 * math.sqrt(pi * (1 - pi) / n * (1 + lam) / (1 - lam))
    bursts = []
    for col in lost.T:  # lengths of the runs of lost messages, interior runs only
        edges = np.flatnonzero(np.diff(np.concatenate([[0], col.astype(int), [0]])))
        runs = (edges[1::2] - edges[::2])[1:-1]
        bursts.extend(runs.tolist())
    b = np.asarray(bursts, dtype=float)  # geometric with mean 1/p_bg, sd sqrt(1 − p_bg)/p_bg
    assert abs(b.mean() - 1 / p_bg) <= 5 * math.sqrt(1 - p_bg) / p_bg / math.sqrt(b.size)


def test_gilbert_elliott_skipped_steps_follow_the_matrix_power():
    p_gb, p_bg, every = 0.2, 0.3, 3
    lost = _ge_log(p_gb, p_bg, 20, 4000, every=every, seed=5)
    P = np.array([[1 - p_gb, p_gb], [p_bg, 1 - p_bg]])
    stay_bad = np.linalg.matrix_power(P, every)[1, 1]  # oracle: P(bad at k+3 | bad at k)
    prev, nxt = lost[:-1].ravel(), lost[1:].ravel()
    m = prev.sum()
    observed = (prev & nxt).sum() / m
    assert abs(observed - stay_bad) <= 5 * math.sqrt(stay_bad * (1 - stay_bad) / m)


def test_range_table_interpolation_at_and_between_points():
    ahoi = RangeLoss(kind="range", distances_m=[12, 152, 200], delivery_ratios=[0.95, 0.52, 0.0])
    d = np.array([0.0, 12.0, 82.0, 152.0, 176.0, 200.0, 500.0])
    expected = [0.95, 0.95, (0.95 + 0.52) / 2, 0.52, 0.26, 0.0, 0.0]
    np.testing.assert_allclose(_delivery_ratio(ahoi, d), expected)
    one = RangeLoss(kind="range", distances_m=[10.0], delivery_ratios=[0.7])
    np.testing.assert_allclose(_delivery_ratio(one, np.array([0.0, 10.0, 99.0])), 0.7)


def test_range_loss_delivery_ratio_on_the_channel():
    loss = {"kind": "range", "distances_m": [12, 152, 200], "delivery_ratios": [0.95, 0.52, 0.0]}
    n_auv = 41
    pos = np.zeros((n_auv, 3))
    pos[1:, 0] = 82.0  # every receiver 82 m from the sender: ratio 0.735
    ch = channel(acoustic(loss=loss, max_range_m=250.0), n_auv=n_auv)
    log = run_broadcasts(ch, lambda k: 0, lambda k: list(range(1, n_auv)), pos, 500)
    q = 0.735
    assert abs(log.delivered.mean() - q) <= 5 * math.sqrt(q * (1 - q) / len(log))


def test_beyond_max_range_is_lost():
    ch = channel(acoustic(max_range_m=50.0), n_auv=3)
    rows = ch.broadcast(0.0, 0, np.array([[0.0, 0, 0], [49.0, 0, 0], [51.0, 0, 0]]), [1, 2])
    assert rows.delivered.tolist() == [True, False]


# --------------------------------------------------------------------------- outages
def _outage_log(outage, sender_of, receivers_of, n_sends=40):
    slot = channel(acoustic(), n_auv=4).tdma.slot_s
    t0, t1 = 10 * slot, 22 * slot  # on the slot grid: the ends are exact
    ch = channel(acoustic(outages=[{**outage, "t0_s": t0, "t1_s": t1}]), n_auv=4)
    return run_broadcasts(ch, sender_of, receivers_of, line(4), n_sends), ch.tdma.slot_s, t0, t1


def test_auv_outage_silences_sending_exactly_on_t0_t1():
    log, slot, t0, t1 = _outage_log({"auv": 2}, lambda k: 1, lambda k: [0, 2])  # AUV 2 = index 1
    sent = np.unique(log.t_send_s)
    expected = [k * slot for k in range(40) if not (t0 <= k * slot < t1)]
    np.testing.assert_allclose(sent, expected)
    assert log.delivered.all() and np.isclose(sent, t1).any() and not np.isclose(sent, t0).any()


def test_auv_outage_silences_receiving_exactly_on_t0_t1():
    log, slot, t0, t1 = _outage_log({"auv": 3}, lambda k: 0, lambda k: [1, 2])  # AUV 3 = index 2
    to_2 = log.select(log.dst == 2)
    silent = (to_2.t_send_s >= t0) & (to_2.t_send_s < t1)
    np.testing.assert_array_equal(to_2.delivered, ~silent)
    assert silent.sum() == 12 and log.select(log.dst == 1).delivered.all()


def test_link_outage_silences_both_directions_only():
    log, slot, t0, t1 = _outage_log(
        {"link": [1, 2]}, lambda k: k % 2, lambda k: [1 - k % 2, 2]
    )
    in_window = (log.t_send_s >= t0) & (log.t_send_s < t1)
    on_link = ((log.src == 0) & (log.dst == 1)) | ((log.src == 1) & (log.dst == 0))
    np.testing.assert_array_equal(log.delivered, ~(in_window & on_link))
    assert (on_link & ~log.delivered).sum() == 12


# --------------------------------------------------------------------------- seeds
def _seeded_log(seed):
    loss = {"kind": "gilbert_elliott", "p_good_to_bad_per_step": 0.2, "p_bad_to_good_per_step": 0.4,
            "loss_good": 0.1}
    ch = channel(acoustic(loss=loss, jitter_s=0.05), n_auv=4, seed=seed)
    return run_broadcasts(ch, lambda k: k % 4, lambda k: [j for j in range(4) if j != k % 4],
                          line(4), 300)


def test_same_seed_same_results():
    a, b, c = _seeded_log(7), _seeded_log(7), _seeded_log(8)
    for name in ("t_arrival_s", "delivered", "energy_J", "distance_m"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.t_arrival_s, c.t_arrival_s)


def test_an_outage_does_not_shift_other_draws():
    """Every broadcast draws the same number of uniforms, silenced or not."""
    plain = channel(acoustic(loss={"kind": "bernoulli", "p": 0.4}), seed=4)
    cut = channel(acoustic(loss={"kind": "bernoulli", "p": 0.4},
                           outages=[{"auv": 1, "t0_s": 0.0, "t1_s": 3.0}]), seed=4)
    a = run_broadcasts(plain, lambda k: k % 4, lambda k: [(k + 1) % 4], line(4), 40)
    b = run_broadcasts(cut, lambda k: k % 4, lambda k: [(k + 1) % 4], line(4), 40)
    late = a.t_send_s > 3.5
    np.testing.assert_array_equal(a.delivered[late], b.delivered[b.t_send_s > 3.5])


# --------------------------------------------------------------------------- energy
def test_energy_terms_sum_to_e_total():
    for kind in ("paper", "thorp"):
        model = EnergyModel.from_config(EnergyConfig(model=kind))
        d = np.array([0.5, 3.0, 40.0])
        electronics, amplifier = energy_terms_J(BITS, d, model)
        np.testing.assert_allclose(electronics, BITS * 50e-9)
        np.testing.assert_allclose(2 * electronics + amplifier, message_energy_J(BITS, d, model))
    _, amplifier = energy_terms_J(BITS, 2.0, ENERGY)
    assert amplifier == pytest.approx(BITS * 1e-3 * 4.2 * 10 ** (-9.5) * 0.15 * math.exp(0.07))


def test_broadcast_energy_reading():
    pos = np.array([[0.0, 0, 0], [3.0, 0, 0], [0, 4.0, 0], [0, 0, 12.0]])
    ch = channel(acoustic(), n_auv=4)
    one = ch.broadcast(0.0, 0, pos, [1])  # one receiver: E_total(m, l)
    assert one.energy_J[0] == pytest.approx(float(message_energy_J(BITS, 3.0, ENERGY)), rel=1e-12)
    rows = ch.broadcast(ch.tdma.slot_s, 0, pos, [1, 2, 3])
    e_elec = BITS * 50e-9
    amp_far = BITS * 1e-3 * 4.2 * 10 ** (-9.5) * 0.15 * math.exp(0.035 * 12.0)
    assert rows.energy_J.sum() == pytest.approx(e_elec + amp_far + 3 * e_elec, rel=1e-12)
    unicast = channel(acoustic(energy_per="unicast"), n_auv=4).broadcast(0.0, 0, pos, [1, 2, 3])
    np.testing.assert_allclose(unicast.energy_J, message_energy_J(BITS, [3.0, 4.0, 12.0], ENERGY))
    # unicast: message r of the slot (r = 1, 2, 3) is complete after r airtimes
    jitter = unicast.t_arrival_s - 0.256 * np.arange(1, 4) - unicast.distance_m / 1500 - 0.09
    assert (jitter >= 0).all() and (jitter <= 0.01).all()


# --------------------------------------------------------------------------- event trigger
def test_event_due_rules():
    cfg = EventSync(kind="event", threshold_m=0.1, heartbeat_s=3.0, min_interval_s=1.0)
    last = np.array([-np.inf, 0.0, 0.0, 0.0, 0.0])
    err = np.array([0.0, 0.2, 0.05, 0.2, 0.0])
    t = np.array([0.0, 0.5, 2.9, 1.0, 3.0])
    due = [bool(event_due(t[i], err[i : i + 1], last[i : i + 1], cfg)[0]) for i in range(5)]
    assert due == [True, False, False, True, True]  # first; too soon; quiet; error; heartbeat


def test_event_trigger_respects_min_interval_and_heartbeat():
    cfg = EventSync(kind="event", threshold_m=0.05, heartbeat_s=2.0, min_interval_s=0.6)
    rng = np.random.default_rng(11)
    n, dt = 6, 0.05
    trig = EventTrigger(cfg, n)
    predicted = np.zeros((n, 3))
    sends = [[] for _ in range(n)]
    for k in range(4000):
        t = k * dt
        measured = predicted + rng.normal(0, 0.03, (n, 3)) * (k // 400 % 2)  # quiet, then noisy
        due = trig.due(t, measured, predicted)
        trig.sent(t, due)
        for i in np.flatnonzero(due):
            sends[i].append(t)
    for s in sends:
        gaps = np.diff(s)
        assert gaps.min() >= 0.6 - 1e-9  # never twice within min_interval
        assert gaps.max() <= 2.0 + dt + 1e-9  # always within heartbeat (one step of slack)
        assert s[0] == 0.0
    quiet = [np.diff([x for x in s if x < 20.0 - dt]) for s in sends]  # error 0: heartbeats only
    np.testing.assert_allclose(np.concatenate(quiet), 2.0, atol=1e-9)


# --------------------------------------------------------------------------- age of information
def test_information_age_against_a_brute_force_oracle():
    rng = np.random.default_rng(2)
    m = 60
    t_send = np.sort(rng.uniform(0, 20, m))
    rows = Receptions(
        t_send, t_send + rng.uniform(0.1, 3.0, m),  # large jitter: arrivals out of order
        rng.integers(0, 3, m), rng.integers(0, 3, m), np.ones(m), np.full(m, BITS),
        rng.random(m) < 0.7, np.zeros(m),
    )
    pairs = np.array([[0, 1], [1, 0], [2, 1], [1, 2], [0, 2]])
    t = np.linspace(0, 25, 251)
    age = information_age(t, rows, pairs, known_at_s=None)
    aged0 = information_age(t, rows, pairs, known_at_s=0.0)
    for p, (i, j) in enumerate(pairs):
        for k, tk in enumerate(t):
            ok = rows.delivered & (rows.dst == i) & (rows.src == j) & (rows.t_arrival_s <= tk)
            want = tk - rows.t_send_s[ok].max() if ok.any() else np.nan
            np.testing.assert_allclose(age[k, p], want)
            np.testing.assert_allclose(aged0[k, p], want if ok.any() else tk)


def test_age_summary():
    age = np.array([[np.nan, 1.0], [2.0, 3.0], [4.0, 12.0]])
    s = age_summary(age, stale_age_s=3.5)
    a = np.array([1.0, 2.0, 3.0, 4.0, 12.0])
    assert s == {"mean_s": pytest.approx(a.mean()), "p95_s": pytest.approx(np.percentile(a, 95)),
                 "max_s": 12.0, "stale_fraction": pytest.approx(2 / 5)}
    assert math.isnan(age_summary(np.full((2, 2), np.nan), 1.0)["mean_s"])


# --------------------------------------------------------------------------- bad config values
class _Comm(Strict):
    """The two sections as the comm section will hold them."""

    channel: ChannelConfig = IdealChannel()
    sync: SyncConfig = PeriodicSync()


A = {"kind": "acoustic"}
BAD = [
    ({"channel": {"kind": "radio"}}, "channel"),
    ({"channel": {"kind": "ideal", "jitter_s": 0.1}}, "channel.jitter_s: unknown key"),
    ({"channel": {**A, "bit_rate_bps": 64.0}}, "channel.bit_rate_bps: unknown key"),
    ({"channel": {**A, "guard_time_s": -0.01}}, "channel.guard_time_s"),
    ({"channel": {**A, "sound_speed_mps": 0.0}}, "channel.sound_speed_mps"),
    ({"channel": {**A, "max_range_m": -1.0}}, "channel.max_range_m"),
    ({"channel": {**A, "processing_delay_s": -0.1}}, "channel.processing_delay_s"),
    ({"channel": {**A, "jitter_s": float("nan")}}, "channel.jitter_s"),
    ({"channel": {**A, "extra_delay_s": -0.5}}, "channel.extra_delay_s"),
    ({"channel": {**A, "stale_age_s": 0.0}}, "channel.stale_age_s"),
    ({"channel": {**A, "medium_access": "aloha"}}, "channel.medium_access"),
    ({"channel": {**A, "energy_per": "link"}}, "channel.energy_per"),
    ({"channel": {**A, "loss": {"kind": "erasure"}}}, "channel.loss"),
    ({"channel": {**A, "loss": {"kind": "bernoulli", "p": 1.5}}}, "channel.loss.p"),
    ({"channel": {**A, "loss": {"kind": "bernoulli", "p": -0.1}}}, "channel.loss.p"),
    ({"channel": {**A, "loss": {"kind": "bernoulli", "p": True}}}, "channel.loss.p"),
    ({"channel": {**A, "loss": {"kind": "bernoulli"}}}, "channel.loss.p: missing required key"),
    ({"channel": {**A, "loss": {"kind": "none", "p": 0.1}}}, "channel.loss.p: unknown key"),
    ({"channel": {**A, "loss": {"kind": "gilbert_elliott", "p_good_to_bad_per_step": 0.0,
                                "p_bad_to_good_per_step": 0.3}}},
     "channel.loss.p_good_to_bad_per_step"),
    ({"channel": {**A, "loss": {"kind": "gilbert_elliott", "p_good_to_bad_per_step": 0.1,
                                "p_bad_to_good_per_step": 1.2}}},
     "channel.loss.p_bad_to_good_per_step"),
    ({"channel": {**A, "loss": {"kind": "gilbert_elliott", "p_good_to_bad_per_step": 0.1,
                                "p_bad_to_good_per_step": 0.3, "loss_bad": 1.1}}},
     "channel.loss.loss_bad"),
    ({"channel": {**A, "loss": {"kind": "gilbert_elliott", "p_good_to_bad_per_step": 0.1,
                                "p_bad_to_good_per_step": 0.3, "step_s": 0.0}}},
     "channel.loss.step_s"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [12, 12],
                                "delivery_ratios": [0.9, 0.5]}}}, "channel.loss.distances_m.1"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [12, 152, 100],
                                "delivery_ratios": [0.9, 0.5, 0.1]}}},
     "channel.loss.distances_m.2"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [12, 152, 200],
                                "delivery_ratios": [0.9, 0.5, 0.6]}}},
     "channel.loss.delivery_ratios.2"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [12, 152],
                                "delivery_ratios": [0.9]}}}, "channel.loss.delivery_ratios"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [12],
                                "delivery_ratios": [1.2]}}}, "channel.loss.delivery_ratios.0"),
    ({"channel": {**A, "loss": {"kind": "range", "distances_m": [-1.0],
                                "delivery_ratios": [0.5]}}}, "channel.loss.distances_m.0"),
    ({"channel": {**A, "outages": [{"auv": 1, "t0_s": 5.0, "t1_s": 5.0}]}},
     "channel.outages.0.t1_s"),
    ({"channel": {**A, "outages": [{"auv": 1, "t0_s": -1.0, "t1_s": 5.0}]}},
     "channel.outages.0.t0_s"),
    ({"channel": {**A, "outages": [{"auv": 0, "t0_s": 0.0, "t1_s": 5.0}]}},
     "channel.outages.0.auv"),
    ({"channel": {**A, "outages": [{"t0_s": 0.0, "t1_s": 5.0}]}}, "channel.outages.0.auv"),
    ({"channel": {**A, "outages": [{"auv": 1, "link": [1, 2], "t0_s": 0.0, "t1_s": 5.0}]}},
     "channel.outages.0.auv"),
    ({"channel": {**A, "outages": [{"link": [2, 2], "t0_s": 0.0, "t1_s": 5.0}]}},
     "channel.outages.0.link"),
    ({"channel": {**A, "outages": [{"link": [1, 2, 3], "t0_s": 0.0, "t1_s": 5.0}]}},
     "channel.outages.0.link"),
    ({"sync": {"kind": "aperiodic"}}, "sync"),
    ({"sync": {"kind": "periodic", "threshold_m": 0.1}}, "sync.threshold_m: unknown key"),
    ({"sync": {"kind": "event", "threshold_m": 0.0, "heartbeat_s": 5.0}}, "sync.threshold_m"),
    ({"sync": {"kind": "event", "threshold_m": -0.1, "heartbeat_s": 5.0}}, "sync.threshold_m"),
    ({"sync": {"kind": "event", "threshold_m": 0.1, "heartbeat_s": 0.0}}, "sync.heartbeat_s"),
    ({"sync": {"kind": "event", "threshold_m": 0.1, "heartbeat_s": 5.0, "min_interval_s": -1}},
     "sync.min_interval_s"),
    ({"sync": {"kind": "event", "threshold_m": 0.1, "heartbeat_s": 1.0, "min_interval_s": 2.0}},
     "sync.min_interval_s"),
]


@pytest.mark.parametrize(("data", "path"), BAD, ids=[p for _, p in BAD])
def test_bad_value_refused_with_the_field_named(data, path):
    with pytest.raises(ValidationError) as exc:
        _Comm.model_validate(data)
    message = _format_error(exc.value)
    assert "\n" not in message
    head = message.split(":", 1)[0]
    assert head == path.split(":", 1)[0], message
    if ":" in path:
        assert message.startswith(path), message


def test_good_configs_and_defaults():
    comm = _Comm()
    assert comm.channel.kind == "ideal" and comm.sync.kind == "periodic"
    cfg = _Comm.model_validate({"channel": {"kind": "acoustic"}}).channel
    assert (cfg.sound_speed_mps, cfg.medium_access, cfg.energy_per) == (1500.0, "tdma", "broadcast")
    assert cfg.loss.kind == "none" and cfg.outages == []
    full = _Comm.model_validate({
        "channel": {**A, "loss": {"kind": "range", "distances_m": [12, 152, 200],
                                  "delivery_ratios": [0.95, 0.52, 0.0]},
                    "outages": [{"auv": 2, "t0_s": 30.0, "t1_s": 60.0},
                                {"link": [1, 3], "t0_s": 0.0, "t1_s": 1.0}]},
        "sync": {"kind": "event", "threshold_m": 0.05, "heartbeat_s": 5.0, "min_interval_s": 1.4},
    })
    assert full.channel.loss.delivery_ratios[-1] == 0.0 and full.sync.min_interval_s == 1.4
    assert _Comm.model_validate(full.model_dump()) == full  # round trip through plain data
