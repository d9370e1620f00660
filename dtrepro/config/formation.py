"""``swarm.formation``: formations and starts generated for a swarm of any size.

The paper's scenarios write the formation by hand: four ring offsets γ_12, …, γ_41 (γ_ij =
p_j − p_i) and four start positions. A swarm of 16 to 256 AUVs needs them generated. A
``formation`` section gives the shape, the number of AUVs ``n``, the spacing and the number of
depth layers; the schema turns it into the same two lists, ``ring_offsets_m`` (they close:
they are the differences of consecutive points around one cycle) and ``start_positions_m`` (a
jittered lattice away from the target, so the swarm starts out of formation). Everything
downstream reads the two lists, as it does for a hand-written swarm.

The formation's frame: *forward* f is the horizontal direction from the start lattice's centre
to the target (+y when the start sits straight above or below it), *lateral* l = f × z (to the
right of f), and depth layers stack downwards, ``spacing_m`` apart, below the leader's. AUV 1,
the leader, sits at the formation's front (at ``target_m`` when the swarm has formed); every
other desired point is behind or beside it. Pure Python (``math``, ``random``): the config layer
imports no numpy.
"""

from __future__ import annotations

import itertools
import math
import random
from typing import Annotated, Literal

from pydantic import Field, model_validator

from dtrepro.config._base import (
    FieldRuleError,
    NonNegFloat,
    PositiveFloat,
    Strict,
    Vec3,
    kind_union,
)

Point = tuple[float, float, float]


# --------------------------------------------------------------------------- the sections
class JitteredLatticeStart(Strict):
    """Start positions: a near-square lattice per depth layer, each point moved by a seeded jitter.

    The lattice's top layer is centred at ``target_m + centre_offset_m``; its other layers lie
    below it, one ``spacing_m`` apart. AUVs take the start slots in the order of their desired
    points (front to back, left to right, layer by layer), so the paths to the formation do not
    cross more than they must.
    """

    kind: Literal["jittered_lattice"] = "jittered_lattice"
    centre_offset_m: Vec3 = Field(
        [0.0, -6.0, -0.4],
        description="the start lattice's top-layer centre relative to swarm.target_m (m)",
    )
    spacing_m: PositiveFloat | None = Field(
        None, description="distance between neighbouring start slots (m); null = the formation's"
    )
    jitter_m: NonNegFloat = Field(
        0.1, description="each coordinate moves by a uniform draw in [-jitter_m, jitter_m] (m)"
    )
    seed: int = Field(
        0, ge=0, description="the jitter's own seed (not the run's: the starts are config)"
    )


class _Shape(Strict):
    """What every generated formation has; a shape adds ``layer_points(count)``: one layer's
    points in (forward a, lateral b), in cycle order, its first point in front."""

    n: int = Field(ge=2, le=4096, description="number of AUVs")
    spacing_m: PositiveFloat = Field(description="distance between neighbouring desired points (m)")
    depth_layers: int = Field(1, ge=1, description="layers of the formation, spacing_m apart in z")
    start: JitteredLatticeStart = JitteredLatticeStart()

    @model_validator(mode="after")
    def _fits(self) -> _Shape:
        if self.depth_layers > self.n:
            raise FieldRuleError("depth_layers", f"{self.depth_layers} layers for {self.n} AUVs")
        spacing = self.start.spacing_m or self.spacing_m
        if self.start.jitter_m >= 0.25 * spacing:
            raise FieldRuleError(
                "start.jitter_m",
                f"{self.start.jitter_m:g} m is not below a quarter of the start spacing "
                f"({spacing:g} m): two start slots could meet",
            )
        return self


class RingFormation(_Shape):
    """Each layer a circle whose neighbouring points are ``spacing_m`` apart (chord)."""

    kind: Literal["ring"]

    def layer_points(self, count: int) -> list[tuple[float, float]]:
        return _ring(count, self.spacing_m)


class LatticeFormation(_Shape):
    """Each layer a near-square grid, ``spacing_m`` apart, rows behind the leader's row."""

    kind: Literal["lattice"]

    def layer_points(self, count: int) -> list[tuple[float, float]]:
        return _grid(count, self.spacing_m)


class WedgeFormation(_Shape):
    """Each layer a V: the leader at the apex, the others alternately on the right and left arm."""

    kind: Literal["wedge"]
    half_angle_deg: Annotated[float, Field(gt=0, lt=90, allow_inf_nan=False)] = Field(
        35.0, description="angle of each arm to the backward direction"
    )

    def layer_points(self, count: int) -> list[tuple[float, float]]:
        return _wedge(count, self.spacing_m, self.half_angle_deg)


class EllipseFormation(_Shape):
    """Each layer an ellipse, its lateral axis ``axis_ratio`` × its forward axis, the points
    ``spacing_m`` apart along its perimeter."""

    kind: Literal["ellipse"]
    axis_ratio: Annotated[float, Field(ge=1, le=20, allow_inf_nan=False)] = 2.0

    def layer_points(self, count: int) -> list[tuple[float, float]]:
        return _ellipse(count, self.spacing_m, self.axis_ratio)


FormationConfig = kind_union(RingFormation, LatticeFormation, WedgeFormation, EllipseFormation)
"""``swarm.formation``: a generated formation, told apart by ``kind``."""


# --------------------------------------------------------------------------- the generator
def layer_counts(n: int, layers: int) -> list[int]:
    """AUVs per depth layer: as even as possible, the upper layers taking the remainder."""
    base, extra = divmod(n, layers)
    return [base + (1 if k < extra else 0) for k in range(layers)]


def _grid(count: int, spacing: float) -> list[tuple[float, float]]:
    """``count`` points of a near-square grid in (forward a, lateral b), row 0 in front (a = 0),
    visited row by row, alternately left-to-right and right-to-left (one cycle closes it)."""
    cols = math.ceil(math.sqrt(count))
    out = []
    for k in range(count):
        row, col = divmod(k, cols)
        if row % 2:
            col = cols - 1 - col
        in_row = min(cols, count - row * cols)  # a short last row is centred
        out.append((-row * spacing, (col - (in_row - 1) / 2) * spacing))
    return out


def _ring(count: int, spacing: float) -> list[tuple[float, float]]:
    if count == 1:
        return [(0.0, 0.0)]
    radius = spacing / (2.0 * math.sin(math.pi / count))
    angles = [2 * math.pi * j / count for j in range(count)]
    return [(radius * (math.cos(t) - 1.0), radius * math.sin(t)) for t in angles]


def _ellipse(count: int, spacing: float, axis_ratio: float) -> list[tuple[float, float]]:
    """Points at equal perimeter distance on an ellipse of perimeter ``count · spacing``, the
    first at its front (forward semi-axis B, lateral semi-axis ``axis_ratio`` · B)."""
    if count == 1:
        return [(0.0, 0.0)]
    samples = 4096
    unit = [(math.cos(2 * math.pi * k / samples), axis_ratio * math.sin(2 * math.pi * k / samples))
            for k in range(samples + 1)]
    arc = [0.0]
    for p, q in itertools.pairwise(unit):
        arc.append(arc[-1] + math.dist(p, q))
    scale = count * spacing / arc[-1]  # the forward semi-axis B
    out, k = [], 0
    for j in range(count):
        s = j * arc[-1] / count
        while arc[k + 1] < s:
            k += 1
        w = (s - arc[k]) / (arc[k + 1] - arc[k])
        a = unit[k][0] + w * (unit[k + 1][0] - unit[k][0])
        b = unit[k][1] + w * (unit[k + 1][1] - unit[k][1])
        out.append((scale * (a - 1.0), scale * b))
    return out


def _wedge(count: int, spacing: float, half_angle_deg: float) -> list[tuple[float, float]]:
    """The apex, then the right arm outwards and the left arm back inwards (one cycle)."""
    theta = math.radians(half_angle_deg)
    right = [(-r * spacing * math.cos(theta), r * spacing * math.sin(theta))
             for r in range(1, count // 2 + 1)]
    left = [(-r * spacing * math.cos(theta), -r * spacing * math.sin(theta))
            for r in range(1, (count - 1) // 2 + 1)]
    return [(0.0, 0.0), *right, *reversed(left)]


def _frame(centre_offset_m: list[float]) -> tuple[tuple[float, float], tuple[float, float]]:
    """Forward f (from the start's centre to the target, horizontal) and lateral l = f × z."""
    dx, dy = -centre_offset_m[0], -centre_offset_m[1]
    norm = math.hypot(dx, dy)
    f = (dx / norm, dy / norm) if norm > 1e-9 else (0.0, 1.0)
    return f, (f[1], -f[0])


def _to_world(a: float, b: float, dz: float, f, lat) -> Point:
    return (a * f[0] + b * lat[0], a * f[1] + b * lat[1], dz)


def formation_points(shape: _Shape, target_m: list[float]) -> list[Point]:
    """Desired final positions (m), AUV 1 (the leader) at ``target_m``, in ring order."""
    f, lat = _frame(shape.start.centre_offset_m)
    local: list[tuple[float, float, float]] = []
    for layer, count in enumerate(layer_counts(shape.n, shape.depth_layers)):
        points = shape.layer_points(count)
        if layer == 0:
            # the leader: the front point nearest the centre line; the cycle starts there
            ahead = max(a for a, _ in points)
            front = [k for k, (a, _) in enumerate(points) if a == ahead]
            lead = min(front, key=lambda k: (abs(points[k][1]), points[k][1]))
            points = points[lead:] + points[:lead]
        if layer % 2:
            points = points[:1] + points[:0:-1]  # turn back: shorter links between layers
        local += [(a, b, -layer * shape.spacing_m) for a, b in points]
    a0, b0, _ = local[0]
    return [
        tuple(t + w for t, w in zip(target_m, _to_world(a - a0, b - b0, dz, f, lat), strict=True))
        for a, b, dz in local
    ]


def ring_offsets(points: list[Point]) -> list[list[float]]:
    """γ_k,k+1 = p_{k+1} − p_k around the cycle, the last one γ_N1 = p_1 − p_N.

    The last offset is minus the sum of the others, so the offsets close to the last bit.
    """
    n = len(points)
    out = [[points[k + 1][c] - points[k][c] for c in range(3)] for k in range(n - 1)]
    out.append([-math.fsum(g[c] for g in out) for c in range(3)])
    return out


def start_points(shape: _Shape, target_m: list[float], desired: list[Point]) -> list[Point]:
    """The jittered start lattice (m): each layer a near-square grid (:func:`_grid`) centred on
    ``target_m + start.centre_offset_m``; slot k, k-th front to back, left to right, layer by
    layer, is taken by the AUV whose desired point ranks k-th the same way."""
    start = shape.start
    spacing = start.spacing_m or shape.spacing_m
    f, lat = _frame(start.centre_offset_m)

    def rank(p: Point) -> tuple[float, float, float]:
        forward, lateral = p[0] * f[0] + p[1] * f[1], p[0] * lat[0] + p[1] * lat[1]
        return (round(-p[2], 6), round(-forward, 6), lateral)

    slots: list[Point] = []
    for layer, count in enumerate(layer_counts(shape.n, shape.depth_layers)):
        half_depth = (math.ceil(count / math.ceil(math.sqrt(count))) - 1) / 2 * spacing
        slots += [_to_world(a + half_depth, b, -layer * spacing, f, lat)
                  for a, b in _grid(count, spacing)]
    slots.sort(key=rank)
    centre = [t + o for t, o in zip(target_m, start.centre_offset_m, strict=True)]
    draw, jitter = random.Random(start.seed), start.jitter_m
    slots = [
        tuple(c + s + draw.uniform(-jitter, jitter) for c, s in zip(centre, slot, strict=True))
        for slot in slots
    ]
    order = sorted(range(len(desired)), key=lambda i: rank(desired[i]))
    starts: list[Point] = [(0.0, 0.0, 0.0)] * len(desired)
    for slot, auv in zip(slots, order, strict=True):
        starts[auv] = slot
    return starts


def generate(shape: _Shape, target_m: list[float]) -> tuple[list[list[float]], list[list[float]]]:
    """``(ring_offsets_m, start_positions_m)`` of ``shape`` for a leader bound for ``target_m``."""
    desired = formation_points(shape, target_m)
    starts = start_points(shape, target_m, desired)
    return ring_offsets(desired), [list(p) for p in starts]
