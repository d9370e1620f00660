"""The barrier terms of eq (10), as the acceleration the policy layer adds to the learned command.

Eq (10) writes, for AUV i,

    g_i = … + Σ_{j ∈ N_i} k_ij / (‖p_i − p_j‖ − R#)² + Σ_{m ∈ Θ_i} k_o,i / (‖p_i − p_io^m‖ − ρ)² + …

(k_ij = 0.4, k_o = 0.6, R# = 0.2 m, ρ = 0.25 m in Table 1; the formula's weights, not the swapped
sentence after it — READING-NOTES). Each term is k/g² of a gap g: g = ‖p_i − p_j‖ − R# for a pair,
g = (distance to the obstacle's surface) − ρ for an obstacle (the scenarios' obstacles are vertical
cylinders, so the surface distance replaces the centre distance of the paper's covering spheres).
All AUVs within the sensing radius count as neighbours of the barrier (PITFALLS: with ring
neighbours pairs 1-3 and 2-4 would have no term); an obstacle is in Θ_i while it is sensed.

**Why a gradient and not a learned term.** The learned bases (linear/quadratic in the swarm-error
state) cannot carry k/g² and the exploration data never come near an obstacle (PITFALLS), and a
barrier in V that depends on position only would not enter the policy at all (the policy
improvement step τ = −½R⁻¹Bᵀ∂V/∂X reads ∂V/∂v). So the barrier enters as the acceleration

    a_i = −gain · ∇_{p_i} b_i(p_i),

which composes with any policy layer (an inertial acceleration, converted to thrust by the
policy's own layer). Two forms (``control.barrier.kind``):

``eq10`` (the default)
    b(g) = k (1/g − 1/g_on)² for g < g_on and 0 beyond — the term k/g² of eq (10) (its leading
    term) switched off smoothly at g_on: b and ∇b are continuous, zero outside the range (the
    paper's term never vanishes: at a formation spacing of 0.4 m it would dominate ᾱ‖e_ij‖² and bend
    the formation). g is floored at ``floor_m`` (singular at contact); the thrust limits bound the
    push. gain = T²/(4r): the policy improvement step with V's barrier part over one eq (11)
    interval T at a frozen gradient, ∂V/∂v ≈ (T²/2) ∇b, a = −½ r⁻¹ ∂V/∂v.
``potential_field`` (the earlier reading)
    b(g) = k (1/g² − 1/g_on²) for g < g_on, cut hard at g_on, |∇b| capped at ``gradient_cap`` (also
    for g ≤ 0), gain 1e-3 — none of its constants is in Table 1.

Both add a tangential tie-break round cylinders (``tie_break``, not eq 10: a vehicle on a cylinder's
axis otherwise stalls behind it). ``control.barrier.kind: none`` removes every barrier term.

**What the pair term reads** (``control.barrier.pair.kind``). Eq (10) writes ‖p_i − p_j‖; a
vehicle knows only its sensors. ``filtered`` (the default): AUV i keeps one constant-velocity
Kalman filter per sensed neighbour j on the measured relative position z_ij = p̃_i − p̃_j (its
own and j's sensed position, σ of each from the ``sensors`` section; white acceleration
``pair.accel_sigma_mps2``), and the pair term acts on the filtered gap ‖d̂_ij‖ − R#
(:class:`PairTracks`). ``measured``: the raw sensed positions (each 2 cm noisy in x, y), the
earlier reading — at a formation spacing 5 cm outside the term's range it kicks on noise.

The expressions are written once against a :mod:`dtrepro.backend` op vocabulary: the numpy
functions (:func:`auv_barrier_accel`, :func:`obstacle_barrier_accel`) and the CasADi one
(:func:`casadi_barrier_accel`, used by the compiled step) are the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dtrepro.backend import NUMPY

if TYPE_CHECKING:
    from dtrepro.config import ControlConfig, SafetyConfig, SensorConfig

#: position given to an AUV that is not sensed (out of sensing range): no pair term acts
FAR_AWAY_M = 1e6


@dataclass(frozen=True)
class BarrierSettings:
    """The barrier terms of eq (10) for one scenario (see the module docstring).

    Every field is a number, so the settings travel as one parameter vector into the compiled
    step: ``enabled`` 1/0 (``control.barrier.kind`` not ``none``), ``eq10`` 1 for the eq10
    form, 0 for the potential field. Gaps g are in m, gains in s² (eq10) or m/s² per unit
    (potential field).
    """

    enabled: float
    eq10: float
    k_ij: float
    k_o: float
    min_separation_m: float  # R#
    safe_distance_m: float  # ρ
    auv_range_m: float  # potential field: g_on for AUV pairs
    obstacle_range_m: float  # potential field: g_on for obstacles
    gain: float  # potential field
    gradient_cap: float  # potential field
    eq10_gain_s2: float
    eq10_auv_range_m: float
    eq10_obstacle_range_m: float
    eq10_floor_m: float
    tie_break: float

    @classmethod
    def from_config(cls, control: ControlConfig, safety: SafetyConfig) -> BarrierSettings:
        """The barrier terms of ``control.barrier`` with k_ij, k_o of the ``control`` section and
        R#, ρ of the ``safety`` one.

        The compiled step reads every number and selects the form by ``eq10``; the numbers of the
        form not chosen (and of both under ``kind: none``, which reads as the eq10 form disabled)
        are that form's schema defaults, never acting.
        """
        from dtrepro.config.control import Eq10Barrier, PotentialFieldBarrier

        barrier = control.barrier
        eq10 = barrier if barrier.kind == "eq10" else Eq10Barrier()
        field = (barrier if barrier.kind == "potential_field"
                 else PotentialFieldBarrier(kind="potential_field"))
        return cls(
            enabled=0.0 if barrier.kind == "none" else 1.0,
            eq10=0.0 if barrier.kind == "potential_field" else 1.0,
            k_ij=control.k_ij,
            k_o=control.k_o,
            min_separation_m=safety.min_separation_R_m,
            safe_distance_m=safety.safe_distance_rho_m,
            auv_range_m=field.auv_range_m,
            obstacle_range_m=field.obstacle_range_m,
            gain=field.gain,
            gradient_cap=field.gradient_cap,
            eq10_gain_s2=eq10.gain_s2,
            eq10_auv_range_m=eq10.auv_range_m,
            eq10_obstacle_range_m=eq10.obstacle_range_m,
            eq10_floor_m=eq10.floor_m,
            tie_break=(field if barrier.kind == "potential_field" else eq10).tie_break,
        )

    @property
    def mode(self) -> str:
        """``"off"``, ``"gradient:eq10"`` or ``"gradient:potential_field"`` (numeric settings)."""
        if not self.enabled:
            return "off"
        return "gradient:eq10" if self.eq10 else "gradient:potential_field"


# --------------------------------------------------------------------------- one term k/g²
def eq10_barrier_cost(ops, g, k, g_on, floor_m):
    """b(g) = k (1/g − 1/g_on)² for g < g_on, else 0; g floored at ``floor_m`` (eq 10, smooth)."""
    safe_g = ops.fmax(g, floor_m)
    inner = 1.0 / safe_g - 1.0 / g_on
    return ops.where(g < g_on, k * inner * inner, 0.0)


def _eq10_gradient_magnitude(ops, g, k, g_on, floor_m):
    """−db/dg of :func:`eq10_barrier_cost` (≥ 0): 2k (1/g − 1/g_on) / g² inside the range."""
    safe_g = ops.fmax(g, floor_m)
    mag = 2.0 * k * (1.0 / safe_g - 1.0 / g_on) / (safe_g * safe_g)
    return ops.where(g < g_on, mag, 0.0)


def potential_field_cost(ops, g, k, g_on):
    """b(g) = k (1/g² − 1/g_on²) for 0 < g < g_on, else 0 (the ``potential_field`` form)."""
    safe_g = ops.fmax(g, 1e-6)
    return ops.where(g < g_on, k * (1.0 / (safe_g * safe_g) - 1.0 / (g_on * g_on)), 0.0)


def _potential_field_gradient_magnitude(ops, g, k, g_on, cap):
    safe_g = ops.fmax(g, 1e-6)
    mag = ops.fmin(2.0 * k / safe_g**3, cap)
    mag = ops.where(g <= 0.0, cap, mag)
    return ops.where(g < g_on, mag, 0.0)


def _gradient_magnitude(ops, g, k, eq10_range, pf_range, settings: BarrierSettings):
    """−db/dg of the selected form (unscaled; the gain is applied to the summed push)."""
    eq10 = _eq10_gradient_magnitude(ops, g, k, eq10_range, settings.eq10_floor_m)
    pf = _potential_field_gradient_magnitude(ops, g, k, pf_range, settings.gradient_cap)
    return ops.where(settings.eq10 > 0.5, eq10, pf)


def _scale(ops, settings: BarrierSettings):
    """The gain of the selected form times the on/off switch."""
    return ops.where(settings.eq10 > 0.5, settings.eq10_gain_s2, settings.gain) * settings.enabled


# --------------------------------------------------------------------------- inter-AUV terms
def _auv_repulsion(ops, dx, dy, dz, settings: BarrierSettings):
    """Gradient magnitude and its push components for pair differences d = p_i − p_j."""
    dist = ops.sqrt(dx * dx + dy * dy + dz * dz)
    g = dist - settings.min_separation_m
    mag = _gradient_magnitude(
        ops, g, settings.k_ij, settings.eq10_auv_range_m, settings.auv_range_m, settings
    )
    mag = mag * settings.enabled
    inv = mag / ops.fmax(dist, 1e-9)
    return mag, dx * inv, dy * inv, dz * inv


def auv_barrier_accel(
    positions_seen_m: np.ndarray, settings: BarrierSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Repulsion from every other AUV (all AUVs in range are dynamic obstacles, R#).

    Parameters
    ----------
    positions_seen_m : (N, N, 3) position of AUV j as sensed by AUV i (the diagonal is own; AUVs
        out of sensing range far away).

    Returns
    -------
    accel (N, 3) m/s² = −gain ∇_{p_i} Σ_j b(‖p_i − p_j‖ − R#), active (N,) bool — whether any pair
    term acted.
    """
    own = np.einsum("iik->ik", positions_seen_m)
    diff = own[:, None, :] - positions_seen_m  # p_i - p_j
    n = own.shape[0]
    mag, *push = _auv_repulsion(NUMPY, diff[..., 0], diff[..., 1], diff[..., 2], settings)
    mag[np.arange(n), np.arange(n)] = 0.0
    accel = np.stack([np.where(np.eye(n, dtype=bool), 0.0, c).sum(axis=1) for c in push], axis=1)
    return _scale(NUMPY, settings) * accel, (mag > 0).any(axis=1)


# --------------------------------------------------------------------------- obstacle terms
def _cylinder_surface_offset(ops, rx, ry, rz, height_m, radius_m):
    """Vector from the nearest surface point of a vertical cylinder to a point and its signed
    distance (negative inside), for the point relative to the base centre (rx, ry, rz)."""
    zc = ops.fmin(ops.fmax(rz, 0.0), height_m)
    rho = ops.sqrt(rx * rx + ry * ry)
    safe = ops.fmax(rho, 1e-9)
    off_axis = rho > 1e-9
    ux = ops.where(off_axis, rx / safe, 1.0)
    uy = ops.where(off_axis, ry / safe, 0.0)
    inside_h = ops.logical_and(rz >= 0.0, rz <= height_m)
    # nearest surface point: side wall (clipped height) or cap disc
    ring = ops.where(inside_h, radius_m, ops.fmin(rho, radius_m))
    vx, vy, vz = rx - ring * ux, ry - ring * uy, rz - zc
    dist = ops.sqrt(vx * vx + vy * vy + vz * vz)
    inside = ops.logical_and(inside_h, rho < radius_m)
    return (
        ops.where(inside, ux, vx),
        ops.where(inside, uy, vy),
        ops.where(inside, 0.0, vz),
        ops.where(inside, rho - radius_m, dist),
    )


def cylinder_offsets(
    points_m: np.ndarray, base_m: np.ndarray, height_m: np.ndarray, radius_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vector from the nearest point of each vertical cylinder's surface to each point.

    Parameters
    ----------
    points_m : (..., N, 3); base_m : (..., K, 3) base centres (leading axes broadcast, e.g. time);
    height_m, radius_m : (K,).

    Returns
    -------
    vec (..., N, K, 3) from the surface point to the point (outward), dist (..., N, K) signed
    distance to the surface (negative inside).
    """
    rel = points_m[..., :, None, :] - base_m[..., None, :, :]
    h = np.asarray(height_m, dtype=float)
    r = np.asarray(radius_m, dtype=float)
    vx, vy, vz, dist = _cylinder_surface_offset(
        NUMPY, rel[..., 0], rel[..., 1], rel[..., 2], h, r
    )
    return np.stack([vx, vy, vz], axis=-1), dist


def _obstacle_repulsion(ops, vx, vy, vz, dist, gx, gy, sensing_radius_m, settings):
    """Gradient magnitude and push (with the tie-break) for surface offsets v, goal direction g."""
    g = dist - settings.safe_distance_m
    mag = _gradient_magnitude(
        ops, g, settings.k_o, settings.eq10_obstacle_range_m, settings.obstacle_range_m, settings
    )
    mag = ops.where(dist <= sensing_radius_m, mag, 0.0) * settings.enabled
    inv = 1.0 / ops.fmax(ops.sqrt(vx * vx + vy * vy + vz * vz), 1e-9)
    ux, uy, uz = vx * inv, vy * inv, vz * inv
    # tie-break: horizontal tangent (−u_y, u_x, 0), on the side the goal lies
    side = ops.sign(-uy * gx + ux * gy)
    side = ops.where(side == 0.0, 1.0, side) * settings.tie_break
    return mag, mag * (ux - side * uy), mag * (uy + side * ux), mag * uz


def obstacle_barrier_accel(
    positions_m: np.ndarray,
    goal_direction: np.ndarray,
    obstacles_base_m: np.ndarray,
    obstacles_height_m: np.ndarray,
    obstacles_radius_m: np.ndarray,
    sensing_radius_m: float,
    settings: BarrierSettings,
) -> tuple[np.ndarray, np.ndarray]:
    """Repulsion from the obstacles each AUV knows (Θ_i), with a tangential tie-break.

    Parameters
    ----------
    positions_m : (N, 3); goal_direction : (N, 3) direction towards p_i^ref;
    obstacles_* : (K, …) cylinders; an obstacle is in Θ_i while its surface is within
    ``sensing_radius_m`` of AUV i.

    Returns
    -------
    accel (N, 3) m/s² = −gain ∇_{p_i} Σ_m b(d_im − ρ) plus the tie-break, active (N,) bool.
    """
    n = positions_m.shape[0]
    if obstacles_base_m.shape[0] == 0:
        return np.zeros((n, 3)), np.zeros(n, dtype=bool)
    vec, dist = cylinder_offsets(
        positions_m, obstacles_base_m, obstacles_height_m, obstacles_radius_m
    )
    mag, *push = _obstacle_repulsion(
        NUMPY,
        vec[..., 0],
        vec[..., 1],
        vec[..., 2],
        dist,
        goal_direction[:, 0:1],
        goal_direction[:, 1:2],
        sensing_radius_m,
        settings,
    )
    accel = np.stack([c.sum(axis=1) for c in push], axis=1)
    return _scale(NUMPY, settings) * accel, (mag > 0).any(axis=1)


# --------------------------------------------------------------------------- the CasADi form
def casadi_barrier_accel(
    ops, own, goal, sensed, others, base, height, radius, sensing_radius_m, settings, n_obstacles
):
    """One vehicle's barrier acceleration on CasADi symbols (the numpy functions' expressions).

    Parameters
    ----------
    ops : the CasADi op vocabulary (:data:`dtrepro.backend.CASADI`).
    own : (≥3,) own position first; goal : (gx, gy) direction towards p_i^ref (tie-break side);
    sensed : (3×N) other AUVs as sensed; others : (1×N) 1 for j ≠ i;
    base (3×K), height, radius (1×K) : the cylinders; settings : :class:`BarrierSettings` of
    symbols or numbers; n_obstacles : K (0: no obstacle terms).

    Returns
    -------
    accel : list of 3 expressions (m/s²), active : expression > 0 when a term acted.
    """
    import casadi as ca

    mag, *push = _auv_repulsion(
        ops, own[0] - sensed[0, :], own[1] - sensed[1, :], own[2] - sensed[2, :], settings
    )
    repulsion = [ca.sum2(c * others) for c in push]
    active = ca.sum2(mag * others)
    if n_obstacles:
        rel = [own[c] - base[c, :] for c in range(3)]
        vx, vy, vz, dist = _cylinder_surface_offset(ops, *rel, height, radius)
        mag_o, *push_o = _obstacle_repulsion(
            ops, vx, vy, vz, dist, goal[0], goal[1], sensing_radius_m, settings
        )
        repulsion = [a + ca.sum2(b) for a, b in zip(repulsion, push_o, strict=True)]
        active = active + ca.sum2(mag_o)
    scale = _scale(ops, settings)
    return [scale * c for c in repulsion], active


# ------------------------------------------------------------------- what the pair term reads
@dataclass(frozen=True)
class PairTrackSettings:
    """The neighbour filter of the pair term (``control.barrier.pair``).

    ``filtered`` False: the pair term reads the raw sensed positions (no filter runs).
    Standard deviations: ``accel_sigma_mps2`` of the relative acceleration (piecewise-constant
    white acceleration per step), ``horizontal_sigma_m`` / ``depth_sigma_m`` of ONE sensed
    position (x, y / z; a relative measurement p̃_i − p̃_j has √2 of it), ``start_speed_sigma_mps``
    of the relative velocity when a track starts.
    """

    filtered: bool
    accel_sigma_mps2: float
    horizontal_sigma_m: float
    depth_sigma_m: float
    start_speed_sigma_mps: float

    @classmethod
    def from_config(cls, control: ControlConfig, sensors: SensorConfig) -> PairTrackSettings:
        """The filter of ``control.barrier.pair`` with the position noise of the ``sensors``
        section; under ``barrier.kind: none`` (no pair term acts) and ``pair.kind: measured`` (no
        filter runs) the filter's numbers are its schema defaults."""
        from dtrepro.config.control import FilteredPairInput

        pair = getattr(control.barrier, "pair", None) or FilteredPairInput()
        track = pair if pair.kind == "filtered" else FilteredPairInput()
        return cls(
            filtered=pair.kind == "filtered",
            accel_sigma_mps2=track.accel_sigma_mps2,
            horizontal_sigma_m=sensors.position_sigma_m,
            depth_sigma_m=sensors.depth_sigma_m,
            start_speed_sigma_mps=track.start_speed_sigma_mps,
        )


class PairTracks:
    """One constant-velocity Kalman filter per ordered pair (i, j) and axis on d_ij = p_i − p_j.

    State per pair and axis: (d, ḋ); model d_{k+1} = d_k + Δt ḋ_k + ½Δt² a, ḋ_{k+1} = ḋ_k + Δt a
    with a ~ N(0, σ_a²) per step, so Q = σ_a² [[Δt⁴/4, Δt³/2], [Δt³/2, Δt²]]; measurement
    z_ij = p̃_i − p̃_j with variance 2σ² (two independent sensed positions). A track starts (d = z,
    ḋ = 0, P = diag(2σ², σ_v²)) when j comes into AUV i's sensing range and ends when it leaves.
    Reads only sensed positions (never the plant's state).

    Parameters
    ----------
    settings : :class:`PairTrackSettings`; n_auv : N; dt_s : Δt (s), the control step.
    """

    def __init__(self, settings: PairTrackSettings, n_auv: int, dt_s: float) -> None:
        self.dt_s = dt_s
        sigma = np.array([settings.horizontal_sigma_m] * 2 + [settings.depth_sigma_m])
        self.meas_var = 2.0 * sigma**2  # (3,) m²
        q = settings.accel_sigma_mps2**2
        self.q11, self.q12, self.q22 = q * dt_s**4 / 4, q * dt_s**3 / 2, q * dt_s**2
        self.start_speed_var = settings.start_speed_sigma_mps**2
        shape = (n_auv, n_auv, 3)
        self.d, self.v = np.zeros(shape), np.zeros(shape)
        self.p11, self.p12, self.p22 = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self.tracked = np.zeros((n_auv, n_auv), dtype=bool)

    def update(self, sensed_m: np.ndarray, in_range: np.ndarray) -> np.ndarray:
        """One step: predict every track, correct it with the sensed relative position.

        Parameters
        ----------
        sensed_m : (N, 3) positions as sensed (AUV i's own measurement; what the others sense of
            i); in_range : (N, N) bool, j sensed by i (the diagonal is ignored).

        Returns
        -------
        d̂ (N, N, 3) m, the filtered p_i − p_j (meaningful where ``in_range``).
        """
        z = sensed_m[:, None, :] - sensed_m[None, :, :]
        dt = self.dt_s
        # predict (F = [[1, Δt], [0, 1]])
        self.d += dt * self.v
        p11 = self.p11 + dt * (2.0 * self.p12 + dt * self.p22) + self.q11
        p12 = self.p12 + dt * self.p22 + self.q12
        p22 = self.p22 + self.q22
        # correct (H = [1, 0])
        s = p11 + self.meas_var
        k1, k2 = p11 / s, p12 / s
        innovation = z - self.d
        self.d += k1 * innovation
        self.v += k2 * innovation
        self.p11, self.p12, self.p22 = (1 - k1) * p11, (1 - k1) * p12, p22 - k2 * p12
        # tracks that start now
        start = in_range & ~self.tracked
        if start.any():
            self.d[start], self.v[start] = z[start], 0.0
            self.p11[start], self.p12[start] = self.meas_var, 0.0
            self.p22[start] = self.start_speed_var
        self.tracked = in_range.copy()
        return self.d


def pair_barrier_view(
    own_m: np.ndarray, relative_m: np.ndarray, in_range: np.ndarray
) -> np.ndarray:
    """(N, N, 3) the other AUVs placed at own_i − d_ij (the diagonal own, unsensed far away), so
    that the pair term's difference p_i − p_j is d_ij whichever own position it is given."""
    n = own_m.shape[0]
    view = own_m[:, None, :] - relative_m
    view[~in_range] = FAR_AWAY_M
    idx = np.arange(n)
    view[idx, idx] = own_m
    return view
