"""Generated formations (``swarm.formation``): shapes with known answers, closure, spacing, starts
out of formation, the resolved config re-validating, and the hand-written swarm unchanged."""

from __future__ import annotations

import itertools
import math

import pytest

from dtrepro.config import load_scenario
from dtrepro.config.formation import layer_counts
from dtrepro.config.swarm import SwarmConfig

TARGET = [1.0, 10.0, -0.5]
KINDS = ["ring", "lattice", "wedge", "ellipse"]
SIZES = [(4, 1), (16, 1), (64, 2), (256, 4)]


def _swarm(**formation) -> SwarmConfig:
    return SwarmConfig(target_m=TARGET, formation={"spacing_m": 1.0, **formation})


def _distances(points) -> list[float]:
    return sorted(math.dist(p, q) for p, q in itertools.combinations(points, 2))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("n", "layers"), SIZES)
def test_every_shape_closes_keeps_its_spacing_and_starts_apart(kind, n, layers):
    swarm = _swarm(kind=kind, n=n, depth_layers=layers)
    desired = swarm.desired_positions_m()
    assert swarm.n_auv == n and len(swarm.start_positions_m) == n
    closure = [math.fsum(g[c] for g in swarm.ring_offsets_m) for c in range(3)]
    assert max(map(abs, closure)) <= 1e-9
    assert desired[0] == pytest.approx(TARGET)
    # the ellipse spaces its points along the perimeter: a chord is a little shorter
    assert _distances(desired)[0] >= (0.8 if kind == "ellipse" else 1.0 - 1e-9)
    # jitter 0.1 m on each coordinate of a 1 m lattice
    assert _distances(swarm.start_positions_m)[0] >= 1.0 - 2 * math.sqrt(3) * 0.1
    assert max(p[2] for p in desired) == pytest.approx(TARGET[2])
    depths = sorted({round(p[2], 9) for p in desired})
    assert len(depths) == layers
    # out of formation: the start lattice is centred 6 m behind the target
    away = [math.dist(s, d) for s, d in zip(swarm.start_positions_m, desired, strict=True)]
    assert sum(away) / n > 2.0


@pytest.mark.parametrize("kind", KINDS)
def test_a_resolved_config_revalidates_to_the_same_swarm(kind):
    swarm = _swarm(kind=kind, n=12, depth_layers=2)
    again = SwarmConfig.model_validate(swarm.model_dump())
    assert again == swarm
    assert again.ring_offsets_m == swarm.ring_offsets_m


def test_ring_of_four_is_a_unit_square_with_the_leader_in_front():
    swarm = _swarm(kind="ring", n=4)
    desired = swarm.desired_positions_m()
    assert _distances(desired) == pytest.approx([1, 1, 1, 1, math.sqrt(2), math.sqrt(2)])
    # forward is +y (the start lattice sits at -y of the target): the leader is the front point
    assert desired[0][1] == max(p[1] for p in desired)
    assert [math.hypot(*g) for g in swarm.ring_offsets_m] == pytest.approx([1, 1, 1, 1])


def test_ring_of_n_lies_on_its_circle():
    n = 10
    swarm = _swarm(kind="ring", n=n)
    radius = 1.0 / (2 * math.sin(math.pi / n))
    desired = swarm.desired_positions_m()
    centre = [TARGET[0], TARGET[1] - radius, TARGET[2]]
    assert [math.dist(p, centre) for p in desired] == pytest.approx([radius] * n)


def test_lattice_of_nine_is_a_three_by_three_grid():
    desired = _swarm(kind="lattice", n=9).desired_positions_m()
    xs = sorted({round(p[0], 9) for p in desired})
    ys = sorted({round(p[1], 9) for p in desired})
    assert xs == pytest.approx([0.0, 1.0, 2.0]) and ys == pytest.approx([8.0, 9.0, 10.0])
    assert desired[0][:2] == pytest.approx([1.0, 10.0])  # front row, centre column


def test_wedge_puts_each_follower_behind_on_an_arm():
    swarm = _swarm(kind="wedge", n=7, half_angle_deg=30.0)
    desired = swarm.desired_positions_m()
    for p in desired[1:]:
        back, side = TARGET[1] - p[1], abs(p[0] - TARGET[0])
        assert back > 0
        assert math.degrees(math.atan2(side, back)) == pytest.approx(30.0)
    ranks = sorted(round(math.dist(p, desired[0]), 9) for p in desired[1:])
    assert ranks == pytest.approx([1, 1, 2, 2, 3, 3])


def test_ellipse_perimeter_spacing_and_axis_ratio():
    n = 40
    desired = _swarm(kind="ellipse", n=n, axis_ratio=3.0).desired_positions_m()
    lateral = max(p[0] for p in desired) - min(p[0] for p in desired)
    forward = max(p[1] for p in desired) - min(p[1] for p in desired)
    assert lateral / forward == pytest.approx(3.0, rel=0.02)
    cycle = desired + desired[:1]
    steps = [math.dist(p, q) for p, q in itertools.pairwise(cycle)]
    assert sum(steps) == pytest.approx(n * 1.0, rel=0.01)
    assert max(steps) / min(steps) < 1.1


def test_forward_follows_the_start_offset():
    swarm = _swarm(kind="wedge", n=5, start={"centre_offset_m": [8.0, 0.0, -0.4]})
    desired = swarm.desired_positions_m()
    # the start sits at +x of the target, so the swarm travels along -x: followers at larger x
    assert all(p[0] > TARGET[0] for p in desired[1:])
    assert sum(p[0] for p in swarm.start_positions_m) / 5 == pytest.approx(TARGET[0] + 8.0, abs=0.1)


def test_the_start_jitter_is_seeded_and_only_moves_the_starts():
    a = _swarm(kind="lattice", n=16, start={"seed": 1})
    b = _swarm(kind="lattice", n=16, start={"seed": 1})
    c = _swarm(kind="lattice", n=16, start={"seed": 2})
    assert a.start_positions_m == b.start_positions_m != c.start_positions_m
    assert a.ring_offsets_m == c.ring_offsets_m


def test_starts_are_assigned_front_to_back():
    """The AUV whose desired point is in front takes a front start slot: paths do not cross."""
    swarm = _swarm(kind="lattice", n=16, start={"jitter_m": 0.0})
    desired, starts = swarm.desired_positions_m(), swarm.start_positions_m
    by_desired = sorted(range(16), key=lambda i: -desired[i][1])
    fronts = [starts[i][1] for i in by_desired]
    assert fronts == sorted(fronts, reverse=True)


def test_layer_counts_split_evenly():
    assert layer_counts(10, 3) == [4, 3, 3]
    assert layer_counts(256, 4) == [64] * 4


def test_a_generated_pool_swarm_passes_the_scenario_checks():
    cfg = load_scenario(
        "pool",
        overrides=[
            "swarm.ring_offsets_m=null",
            "swarm.start_positions_m=null",
            "swarm.formation={kind: ring, n: 4, spacing_m: 1.5}",
        ],
    )
    assert cfg.swarm.n_auv == 4
    assert cfg.swarm.desired_positions_m()[0] == pytest.approx(cfg.swarm.target_m)


def test_the_hand_written_swarm_is_unchanged():
    swarm = load_scenario("pool").swarm
    assert swarm.formation is None
    assert swarm.ring_offsets_m[0] == [1.8, 0.0, 0.0]
