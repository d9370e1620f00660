"""The 3-D flow field of the paper: the Gaussian-RBF model of eq (2)-(3) and the scenario truths.

Frame: inertial, x (sway) and y (surge) horizontal, z (heave) **up**, all in metres; depths are
negative. Velocities are in m/s.

The paper's flow model (Methods, "Construction of digital twin model", eq 2) is built from a
scalar kernel

.. math:: \\phi(p, \\alpha) = \\sum_{p=1}^P \\omega_p \\exp(-\\|p - c_p\\|^2 / (2\\sigma_p^2))

and the velocity

.. math:: v = [\\tfrac12 \\phi_{yz},\\; -\\phi_{xz},\\; \\tfrac12 \\phi_{xy}]^T ,

which is divergence-free for any smooth :math:`\\phi` (the three mixed-derivative contributions
to :math:`\\nabla\\cdot v` are :math:`\\tfrac12\\phi_{xyz} - \\phi_{xyz} + \\tfrac12\\phi_{xyz}`).
Eq (3) writes the same thing out for Gaussians:
:math:`\\partial^2\\phi_p/\\partial y\\partial z = \\phi_p (y-c^y_p)(z-c^z_p)/\\sigma_p^4`,
and so on.

Parameters: ``alpha`` is a ``(P, 5)`` array whose rows are
``alpha_p = [omega_p, c_p^x, c_p^y, c_p^z, sigma_p]`` (omega in m^2/s so that v is in m/s when
the lengths are in m; the centre in m; the width sigma in m). Flattened row-major it is the
paper's :math:`\\alpha \\in R^{5P}`.

Single source. The field (and its spatial Jacobian) is written once, in
:func:`_rbf_neuron_velocity_terms` / :func:`_rbf_neuron_jacobian_terms`, as element-wise
expressions over "per-neuron" arrays plus an ``ops`` namespace (``exp``, ``sum_neurons``). The
numpy path feeds ``(K, P)`` arrays and sums over the last axis; the CasADi path feeds ``(1, P)``
symbolic rows and sums with ``casadi.sum2``. Both therefore evaluate the same expression.

Truths. :func:`rbf_truth_for_scenario` builds the paper's "alpha*" from neuron centres and widths
with the weights solved so that the field reproduces the one ADCP reading exactly
(:func:`rbf_weights_for_reading`). :class:`VortexField` is a truth *outside* the model class (a
sum of finite-length Lamb-Oseen vortex tubes with arbitrary axes plus a uniform part), matched
to the same reading by :func:`vortex_truth_for_reading`. :class:`TidalField` is a second truth
outside the class (a depth- and cross-stream-sheared tidal stream that veers with depth and turns
slowly in time), matched to the reading in closed form by :func:`tidal_truth_for_reading`. Seeded
random truths *inside* the class are drawn by :mod:`dtrepro.oceans`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from dtrepro.backend import CASADI, NUMPY

__all__ = [
    "FlowField",
    "RBFField",
    "TidalField",
    "UniformField",
    "VortexField",
    "VortexTube",
    "alpha_from_vector",
    "alpha_to_vector",
    "field_on_grid",
    "make_alpha",
    "rbf_jacobian_casadi",
    "rbf_truth_for_scenario",
    "rbf_velocity",
    "rbf_velocity_and_jacobian",
    "rbf_velocity_casadi",
    "rbf_velocity_casadi_function",
    "rbf_weights_for_reading",
    "tidal_truth_for_reading",
    "vortex_truth_for_reading",
]

#: Relative singular-value threshold below which the 3 x P reading system counts as rank-deficient.
READING_RANK_RTOL = 1e-9

# --------------------------------------------------------------------------------------------
# The single expression source (eq 2-3 and the spatial Jacobian)
# --------------------------------------------------------------------------------------------



def _rbf_neuron_velocity_terms(dx: Any, dy: Any, dz: Any, omega: Any, sigma: Any, ops: Any):
    """Per-neuron contributions to eq (3), before the sum over neurons.

    Parameters
    ----------
    dx, dy, dz
        ``x - c_p^x`` etc. (m), one entry per neuron (numpy broadcast ``(K, P)`` or CasADi
        ``(1, P)``).
    omega, sigma
        Neuron weights (m^2/s) and widths (m), broadcastable against ``dx``.
    ops
        Namespace with ``exp``.

    Returns
    -------
    tuple
        ``(vx_p, vy_p, vz_p, g, inv_sigma2)`` where ``v*_p`` are the per-neuron velocity
        contributions (m/s), ``g = phi_p / sigma_p^4`` and ``inv_sigma2 = 1 / sigma_p^2``
        (reused by the Jacobian).
    """
    # Per-neuron constants first, so the numpy path does fewer (K, P)-sized operations.
    inv_sigma2 = 1.0 / (sigma * sigma)
    # g = phi_p / sigma_p^4 with phi_p = omega_p exp(-|p - c_p|^2 / (2 sigma_p^2))
    g = (omega * inv_sigma2 * inv_sigma2) * ops.exp(
        (dx * dx + dy * dy + dz * dz) * (-0.5 * inv_sigma2)
    )
    g_dz = g * dz
    vx_p = (0.5 * g_dz) * dy  # 1/2 d2phi/dydz
    vy_p = -g_dz * dx  # -d2phi/dxdz
    vz_p = (0.5 * g) * (dx * dy)  # 1/2 d2phi/dxdy
    return vx_p, vy_p, vz_p, g, inv_sigma2


def _rbf_neuron_jacobian_terms(dx: Any, dy: Any, dz: Any, g: Any, inv_sigma2: Any):
    """Per-neuron contributions to the spatial Jacobian ``G[a][b] = dv_a/dp_b`` (1/s).

    Uses ``d(g d_a d_b)/dp_c = g (-d_c d_a d_b / sigma^2 + delta_ca d_b + delta_cb d_a)``. The
    trace is ``h/2 - h + h/2 = 0`` with ``h = -g dx dy dz / sigma^2``, exactly as the
    divergence of eq (2).
    """
    h = -g * dx * dy * dz * inv_sigma2
    one_x = 1.0 - dx * dx * inv_sigma2
    one_y = 1.0 - dy * dy * inv_sigma2
    one_z = 1.0 - dz * dz * inv_sigma2
    return (
        (0.5 * h, 0.5 * g * dz * one_y, 0.5 * g * dy * one_z),
        (-g * dz * one_x, -h, -g * dx * one_z),
        (0.5 * g * dy * one_x, 0.5 * g * dx * one_y, 0.5 * h),
    )


# --------------------------------------------------------------------------------------------
# Parameter helpers
# --------------------------------------------------------------------------------------------


def make_alpha(weights: np.ndarray, centres_m: np.ndarray, widths_m: np.ndarray) -> np.ndarray:
    """Assemble the ``(P, 5)`` parameter array ``[omega, c^x, c^y, c^z, sigma]`` (eq 2).

    Parameters
    ----------
    weights : (P,) array
        Neuron weights omega_p (m^2/s).
    centres_m : (P, 3) array
        Neuron centres c_p (m).
    widths_m : (P,) array
        Neuron widths sigma_p (m), positive.

    Returns
    -------
    (P, 5) ndarray
    """
    centres = np.asarray(centres_m, dtype=float).reshape(-1, 3)
    n_neurons = centres.shape[0]
    weights = np.broadcast_to(np.asarray(weights, dtype=float), (n_neurons,))
    widths = np.broadcast_to(np.asarray(widths_m, dtype=float), (n_neurons,))
    if np.any(widths <= 0.0):
        raise ValueError("neuron widths sigma_p must be positive")
    return np.column_stack([weights, centres, widths])


def alpha_to_vector(alpha: np.ndarray) -> np.ndarray:
    """Flatten a ``(P, 5)`` alpha row-major to the paper's ``5P`` vector (eq 2)."""
    return _as_alpha(alpha).reshape(-1).copy()


def alpha_from_vector(alpha_vector: np.ndarray) -> np.ndarray:
    """Inverse of :func:`alpha_to_vector`: a ``5P`` vector to a ``(P, 5)`` array."""
    vector = np.asarray(alpha_vector, dtype=float).reshape(-1)
    if vector.size == 0 or vector.size % 5 != 0:
        raise ValueError(f"alpha vector length must be a positive multiple of 5, got {vector.size}")
    return vector.reshape(-1, 5).copy()


def _as_alpha(alpha: np.ndarray) -> np.ndarray:
    arr = np.asarray(alpha, dtype=float)
    if arr.ndim == 1:
        if arr.size % 5 != 0 or arr.size == 0:
            raise ValueError(f"alpha vector length must be a multiple of 5, got {arr.size}")
        arr = arr.reshape(-1, 5)
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f"alpha must have shape (P, 5), got {arr.shape}")
    return arr


def _as_points(points: np.ndarray) -> tuple[np.ndarray, bool]:
    arr = np.asarray(points, dtype=float)
    single = arr.ndim == 1
    arr = arr.reshape(1, 3) if single else arr
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (K, 3) or (3,), got {np.shape(points)}")
    return arr, single


# --------------------------------------------------------------------------------------------
# numpy path
# --------------------------------------------------------------------------------------------


def _numpy_terms(points: np.ndarray, alpha: np.ndarray):
    dx = points[:, 0:1] - alpha[:, 1]
    dy = points[:, 1:2] - alpha[:, 2]
    dz = points[:, 2:3] - alpha[:, 3]
    return dx, dy, dz, _rbf_neuron_velocity_terms(dx, dy, dz, alpha[:, 0], alpha[:, 4], NUMPY)


def rbf_velocity(points: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Current velocity of the RBF flow model at points (eq 2, written out as eq 3).

    Parameters
    ----------
    points : (K, 3) array
        Positions p = [x, y, z] (m), z up. A single ``(3,)`` point is accepted and gives ``(3,)``.
    alpha : (P, 5) array
        Rows ``[omega_p (m^2/s), c_p^x, c_p^y, c_p^z (m), sigma_p (m)]``; a flattened ``(5P,)``
        vector is also accepted.

    Returns
    -------
    (K, 3) ndarray
        Current velocity v^c (m/s). Vectorised over points and neurons.
    """
    pts, single = _as_points(points)
    _, _, _, (vx_p, vy_p, vz_p, _, _) = _numpy_terms(pts, _as_alpha(alpha))
    sum_n = NUMPY.sum_last
    v = np.stack([sum_n(vx_p), sum_n(vy_p), sum_n(vz_p)], axis=-1)
    return v[0] if single else v


def rbf_neuron_velocities(points: np.ndarray, alpha: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each neuron's term of eq (3) at points, not summed: (v_x, v_y, v_z), each (K, P) (m/s).

    The columns of eq (3)'s linear dependence on the weights when ω_p = 1 (variable
    projection in :func:`dtrepro.estimation.incremental_layouts`).
    """
    pts, _ = _as_points(points)
    _, _, _, (vx_p, vy_p, vz_p, _, _) = _numpy_terms(pts, _as_alpha(alpha))
    return vx_p, vy_p, vz_p


def rbf_velocity_and_jacobian(
    points: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (eq 3) and its analytic spatial Jacobian.

    Parameters
    ----------
    points : (K, 3) array
        Positions (m). A single ``(3,)`` point gives ``(3,)`` and ``(3, 3)``.
    alpha : (P, 5) array
        Flow parameters, see :func:`rbf_velocity`.

    Returns
    -------
    v : (K, 3) ndarray
        Velocity (m/s).
    G : (K, 3, 3) ndarray
        ``G[k, a, b] = dv_a/dp_b`` at point k ((m/s)/m = 1/s). Its trace is zero (eq 2 is
        divergence-free).
    """
    pts, single = _as_points(points)
    dx, dy, dz, (vx_p, vy_p, vz_p, g, inv_s2) = _numpy_terms(pts, _as_alpha(alpha))
    # One einsum-free stack: (K, P, 12) summed over P in a single reduction.
    jac_terms = _rbf_neuron_jacobian_terms(dx, dy, dz, g, inv_s2)
    stacked = np.stack([vx_p, vy_p, vz_p, *(t for row in jac_terms for t in row)], axis=-1)
    summed = stacked.sum(axis=1)
    v = summed[:, :3]
    jac = summed[:, 3:].reshape(-1, 3, 3)
    return (v[0], jac[0]) if single else (v, jac)


# --------------------------------------------------------------------------------------------
# CasADi path (same expression builder)
# --------------------------------------------------------------------------------------------

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def _to_casadi(value: Any) -> Any:
    if isinstance(value, _CASADI_TYPES):
        return value
    return ca.DM(np.asarray(value, dtype=float).reshape(-1))


def _casadi_terms(p: Any, alpha: Any):
    p = _to_casadi(p)
    alpha = _to_casadi(alpha)
    if p.numel() != 3:
        raise ValueError(f"p must have 3 elements, got {p.numel()}")
    if not alpha.is_vector():
        raise ValueError("alpha must be a 5P vector (row-major flattening of (P, 5)), not a matrix")
    if alpha.numel() == 0 or alpha.numel() % 5 != 0:
        raise ValueError(f"alpha must have 5P elements, got {alpha.numel()}")
    n_neurons = alpha.numel() // 5
    # Row-major (P, 5) flattened == column-major (5, P): column p is alpha_p.
    table = ca.reshape(ca.vec(alpha), 5, n_neurons)
    dx = p[0] - table[1, :]
    dy = p[1] - table[2, :]
    dz = p[2] - table[3, :]
    terms = _rbf_neuron_velocity_terms(dx, dy, dz, table[0, :], table[4, :], CASADI)
    return dx, dy, dz, terms


def rbf_velocity_casadi(p: Any, alpha: Any) -> Any:
    """Eq (3) as a CasADi expression (the same builder as :func:`rbf_velocity`).

    Parameters
    ----------
    p : casadi SX/MX/DM or array, 3 elements
        Position (m).
    alpha : casadi SX/MX/DM or array, 5P elements
        Flow parameters flattened row-major from ``(P, 5)``.

    Returns
    -------
    casadi expression, shape (3, 1)
        Velocity (m/s).
    """
    _, _, _, (vx_p, vy_p, vz_p, _, _) = _casadi_terms(p, alpha)
    sum_n = CASADI.sum_last
    return ca.vertcat(sum_n(vx_p), sum_n(vy_p), sum_n(vz_p))


def rbf_jacobian_casadi(p: Any, alpha: Any) -> Any:
    """Analytic spatial Jacobian ``dv/dp`` (3 x 3, 1/s) as a CasADi expression (same builder)."""
    dx, dy, dz, (_, _, _, g, inv_s2) = _casadi_terms(p, alpha)
    sum_n = CASADI.sum_last
    rows = _rbf_neuron_jacobian_terms(dx, dy, dz, g, inv_s2)
    return ca.vertcat(*(ca.horzcat(*(sum_n(t) for t in row)) for row in rows))


@lru_cache(maxsize=32)
def rbf_velocity_casadi_function(
    n_neurons: int, symbolic: Literal["SX", "MX"] = "SX"
) -> ca.Function:
    """A cached ``casadi.Function`` ``(p[3], alpha[5P]) -> (v[3], G[3x3])`` for P neurons.

    Parameters
    ----------
    n_neurons : int
        Number of neurons P.
    symbolic : {"SX", "MX"}
        Symbolic type of the graph.

    Returns
    -------
    casadi.Function
        Named ``rbf_velocity`` with inputs ``p``, ``alpha`` and outputs ``v`` (m/s), ``G`` (1/s).
    """
    sym = ca.SX if symbolic == "SX" else ca.MX
    p = sym.sym("p", 3)
    alpha = sym.sym("alpha", 5 * n_neurons)
    return ca.Function(
        "rbf_velocity",
        [p, alpha],
        [rbf_velocity_casadi(p, alpha), rbf_jacobian_casadi(p, alpha)],
        ["p", "alpha"],
        ["v", "G"],
    )


# --------------------------------------------------------------------------------------------
# Matching the model to the ADCP reading
# --------------------------------------------------------------------------------------------


def _solve_min_norm_exact(matrix: np.ndarray, rhs: np.ndarray, what: str) -> np.ndarray:
    """Minimum-norm solution of ``matrix @ x = rhs`` for a 3 x n matrix of full row rank."""
    if matrix.shape[1] < 3:
        raise ValueError(
            f"{what}: need at least 3 unknowns to match a 3-D reading, got {matrix.shape[1]}"
        )
    left, singular, right_t = np.linalg.svd(matrix, full_matrices=False)
    if (
        not np.isfinite(singular).all()
        or singular[0] == 0.0
        or (singular[-1] <= READING_RANK_RTOL * singular[0])
    ):
        raise ValueError(
            f"{what}: the 3 x {matrix.shape[1]} system at the reading position is rank-deficient "
            f"(singular values {singular}); move the centres or the reading off symmetry planes"
        )
    # Pseudo-inverse from the SVD: x = V diag(1/s) U^T b (minimum norm, exact for full row rank).
    return right_t.T @ ((left.T @ rhs) / singular)


def rbf_weights_for_reading(
    centres_m: np.ndarray,
    widths_m: np.ndarray,
    reading_position_m: np.ndarray,
    reading_velocity_mps: np.ndarray,
) -> np.ndarray:
    """Minimum-norm neuron weights omega so that the RBF field reproduces one ADCP reading.

    v (eq 3) is linear in omega: ``v(p_c) = B omega`` with ``B[:, p]`` the velocity of neuron p
    with unit weight. The minimum-norm omega with ``B omega = v^c`` is returned.

    Parameters
    ----------
    centres_m : (P, 3) array
        Neuron centres (m).
    widths_m : (P,) array
        Neuron widths sigma_p (m).
    reading_position_m : (3,) array
        ADCP position p_c (m).
    reading_velocity_mps : (3,) array
        ADCP velocity v^c (m/s).

    Returns
    -------
    (P,) ndarray
        Weights omega_p (m^2/s).

    Raises
    ------
    ValueError
        If P < 3 or B is rank-deficient at p_c (e.g. p_c on a symmetry plane of every neuron).
    """
    unit = make_alpha(np.ones(np.asarray(centres_m).reshape(-1, 3).shape[0]), centres_m, widths_m)
    position = np.asarray(reading_position_m, dtype=float).reshape(1, 3)
    velocity = np.asarray(reading_velocity_mps, dtype=float).reshape(3)
    _, _, _, (vx_p, vy_p, vz_p, _, _) = _numpy_terms(position, unit)
    basis = np.vstack([vx_p[0], vy_p[0], vz_p[0]])  # (3, P)
    return _solve_min_norm_exact(basis, velocity, "rbf_weights_for_reading")


# --------------------------------------------------------------------------------------------
# Field objects
# --------------------------------------------------------------------------------------------


@runtime_checkable
class FlowField(Protocol):
    """A steady (or time-dependent) current field in the inertial frame.

    ``velocity(points, t)`` returns ``(K, 3)`` m/s; ``velocity_and_jacobian`` adds the spatial
    Jacobian ``G[k, a, b] = dv_a/dp_b`` (1/s), needed for the added-mass term of eq (1).
    """

    def velocity_and_jacobian(
        self, points: np.ndarray, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def velocity(self, points: np.ndarray, t: float = 0.0) -> np.ndarray: ...


def _frozen_array(value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RBFField(FlowField):
    """The paper's model class (eq 2-3): a truth "alpha*" or an estimate.

    Parameters
    ----------
    alpha : (P, 5) array
        Rows ``[omega_p (m^2/s), c_p^x, c_p^y, c_p^z (m), sigma_p (m)]``. Stored read-only.
    """

    alpha: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", _frozen_array(_as_alpha(self.alpha)))

    @property
    def n_neurons(self) -> int:
        """Number of neurons P."""
        return int(self.alpha.shape[0])

    @property
    def alpha_vector(self) -> np.ndarray:
        """The paper's flattened ``5P`` parameter vector."""
        return alpha_to_vector(self.alpha)

    def velocity(self, points: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Velocity (m/s) at ``(K, 3)`` points (m); steady, so ``t`` (s) is ignored."""
        return rbf_velocity(points, self.alpha)

    def velocity_and_jacobian(
        self, points: np.ndarray, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Velocity (m/s) and spatial Jacobian (1/s); ``t`` (s) is ignored."""
        return rbf_velocity_and_jacobian(points, self.alpha)


@dataclass(frozen=True, eq=False)
class UniformField(FlowField):
    """A constant current (the constant-current baseline); its Jacobian is zero.

    Parameters
    ----------
    velocity_mps : (3,) array
        The current (m/s).
    """

    velocity_mps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_mps", _frozen_array(self.velocity_mps, (3,)))

    def velocity(self, points: np.ndarray, t: float = 0.0) -> np.ndarray:
        """The constant velocity (m/s) repeated for every point."""
        pts, single = _as_points(points)
        v = np.broadcast_to(self.velocity_mps, pts.shape).copy()
        return v[0] if single else v

    def velocity_and_jacobian(
        self, points: np.ndarray, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The constant velocity (m/s) and a zero Jacobian (1/s)."""
        pts, single = _as_points(points)
        v = np.broadcast_to(self.velocity_mps, pts.shape).copy()
        jac = np.zeros((pts.shape[0], 3, 3))
        return (v[0], jac[0]) if single else (v, jac)


@dataclass(frozen=True, eq=False)
class VortexTube:
    """One finite-length Lamb-Oseen vortex tube with an arbitrary axis.

    With ``r = p - centre``, axial coordinate ``xi = a . r``, radial vector
    ``d = r - xi a`` and ``s = |d|^2``, the velocity is

    ``v = E(xi) * Gamma / (2 pi) * (1 - exp(-s / r_c^2)) / s * (a x d)``,
    ``E(xi) = exp(-xi^2 / (2 L^2))``,

    i.e. the Lamb-Oseen swirl (azimuthal speed ``Gamma / (2 pi r) (1 - exp(-r^2/r_c^2))``)
    faded along the axis. It is divergence-free: the swirl is a divergence-free planar field
    perpendicular to ``a`` and ``grad E`` is parallel to ``a``, hence orthogonal to the swirl.
    It is not of the RBF form of eq (2).

    Parameters
    ----------
    centre_m : (3,) array
        A point on the axis (m).
    axis : (3,) array
        Axis direction (normalised on construction; sense sets the rotation by the right-hand
        rule for positive circulation).
    circulation_m2ps : float
        Circulation Gamma (m^2/s).
    core_radius_m : float
        Core radius r_c (m); peak azimuthal speed ~ 0.0716 Gamma / r_c at r ~ 1.12 r_c.
    axial_length_m : float
        Axial fade length L (m); ``inf`` gives an infinite tube.
    """

    centre_m: np.ndarray
    axis: np.ndarray
    circulation_m2ps: float
    core_radius_m: float
    axial_length_m: float = float("inf")

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis, dtype=float).reshape(3)
        norm = float(np.linalg.norm(axis))
        if norm == 0.0:
            raise ValueError("vortex axis must be non-zero")
        if self.core_radius_m <= 0.0 or self.axial_length_m <= 0.0:
            raise ValueError("core radius and axial length must be positive")
        object.__setattr__(self, "centre_m", _frozen_array(self.centre_m, (3,)))
        object.__setattr__(self, "axis", _frozen_array(axis / norm))
        object.__setattr__(self, "circulation_m2ps", float(self.circulation_m2ps))
        object.__setattr__(self, "core_radius_m", float(self.core_radius_m))
        object.__setattr__(self, "axial_length_m", float(self.axial_length_m))

    def with_circulation(self, circulation_m2ps: float) -> VortexTube:
        """A copy with another circulation (m^2/s)."""
        return VortexTube(
            self.centre_m, self.axis, circulation_m2ps, self.core_radius_m, self.axial_length_m
        )


def _swirl_profile(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``g(u) = (1 - e^-u)/u`` and ``g'(u)``, accurate also as ``u -> 0`` (series below 1e-2)."""
    small = u < 1e-2
    u_safe = np.where(small, 1.0, u)
    e = np.exp(-u_safe)
    g_big = -np.expm1(-u_safe) / u_safe
    gp_big = (e * (1.0 + u_safe) - 1.0) / (u_safe * u_safe)
    # g(u) = sum_n (-u)^n/(n+1)!, g'(u) = sum_{n>=1} (-1)^n n u^(n-1)/(n+1)!
    g_small = 1.0 + u * (-1 / 2 + u * (1 / 6 + u * (-1 / 24 + u * (1 / 120 + u * (-1 / 720)))))
    gp_small = -1 / 2 + u * (1 / 3 + u * (-1 / 8 + u * (1 / 30 + u * (-1 / 144 + u / 840))))
    return np.where(small, g_small, g_big), np.where(small, gp_small, gp_big)


@dataclass(frozen=True, eq=False)
class VortexField(FlowField):
    """A divergence-free truth outside the RBF model class: vortex tubes plus a uniform current.

    Parameters
    ----------
    tubes : tuple of VortexTube
        The vortices (see :class:`VortexTube`).
    uniform_mps : (3,) array
        Added uniform current (m/s); default zero.

    Notes
    -----
    Vectorised over points and tubes; the Jacobian is analytic:
    ``G = E K (2 f'(s) (a x d) d^T + f(s) [a]_x) + E'(xi) v_swirl a^T`` with ``K = Gamma/2pi``,
    ``f(s) = (1 - e^{-s/r_c^2})/s`` and ``[a]_x`` the cross-product matrix. Its trace is zero.
    """

    tubes: tuple[VortexTube, ...]
    uniform_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _centres: np.ndarray = field(init=False, repr=False)
    _axes: np.ndarray = field(init=False, repr=False)
    _strength: np.ndarray = field(init=False, repr=False)
    _inv_rc2: np.ndarray = field(init=False, repr=False)
    _inv_len2: np.ndarray = field(init=False, repr=False)
    _axis_cross: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        tubes = tuple(self.tubes)
        object.__setattr__(self, "tubes", tubes)
        object.__setattr__(self, "uniform_mps", _frozen_array(self.uniform_mps, (3,)))
        n = len(tubes)
        centres = np.array([t.centre_m for t in tubes], dtype=float).reshape(n, 3)
        axes = np.array([t.axis for t in tubes], dtype=float).reshape(n, 3)
        strength = np.array([t.circulation_m2ps / (2.0 * np.pi) for t in tubes], dtype=float)
        inv_rc2 = np.array([1.0 / t.core_radius_m**2 for t in tubes], dtype=float)
        inv_len2 = np.array([1.0 / t.axial_length_m**2 for t in tubes], dtype=float)
        cross = np.zeros((n, 3, 3))
        cross[:, 0, 1], cross[:, 0, 2] = -axes[:, 2], axes[:, 1]
        cross[:, 1, 0], cross[:, 1, 2] = axes[:, 2], -axes[:, 0]
        cross[:, 2, 0], cross[:, 2, 1] = -axes[:, 1], axes[:, 0]
        for name, value in [
            ("_centres", centres),
            ("_axes", axes),
            ("_strength", strength),
            ("_inv_rc2", inv_rc2),
            ("_inv_len2", inv_len2),
            ("_axis_cross", cross),
        ]:
            object.__setattr__(self, name, _frozen_array(value))

    def _per_tube(self, pts: np.ndarray):
        rel = pts[:, None, :] - self._centres[None, :, :]  # (K, T, 3)
        xi = np.einsum("ktj,tj->kt", rel, self._axes)
        radial = rel - xi[..., None] * self._axes[None]
        s = np.einsum("ktj,ktj->kt", radial, radial)
        g, gp = _swirl_profile(s * self._inv_rc2)
        f = g * self._inv_rc2  # (1 - e^{-s/rc^2}) / s
        fp = gp * self._inv_rc2 * self._inv_rc2  # df/ds
        envelope = np.exp(-0.5 * xi * xi * self._inv_len2)
        a_cross_d = np.cross(self._axes[None], radial)
        swirl = (self._strength * f)[..., None] * a_cross_d  # (K, T, 3), before the envelope
        return radial, xi, fp, f, envelope, a_cross_d, swirl

    def velocity(self, points: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Velocity (m/s) at ``(K, 3)`` points (m); steady, ``t`` ignored."""
        pts, single = _as_points(points)
        if not self.tubes:
            v = np.broadcast_to(self.uniform_mps, pts.shape).copy()
        else:
            _, _, _, _, envelope, _, swirl = self._per_tube(pts)
            v = np.einsum("kt,ktj->kj", envelope, swirl) + self.uniform_mps
        return v[0] if single else v

    def velocity_and_jacobian(
        self, points: np.ndarray, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Velocity (m/s) and analytic spatial Jacobian ``G[k, a, b] = dv_a/dp_b`` (1/s)."""
        pts, single = _as_points(points)
        if not self.tubes:
            v = np.broadcast_to(self.uniform_mps, pts.shape).copy()
            jac = np.zeros((pts.shape[0], 3, 3))
        else:
            radial, xi, fp, f, envelope, a_cross_d, swirl = self._per_tube(pts)
            v = np.einsum("kt,ktj->kj", envelope, swirl) + self.uniform_mps
            strength = self._strength
            # d(swirl)/dp = K (2 f' (a x d) d^T + f [a]_x)
            swirl_jac = (2.0 * strength * fp)[..., None, None] * (
                a_cross_d[..., :, None] * radial[..., None, :]
            ) + (strength * f)[..., None, None] * self._axis_cross[None]
            d_envelope = -xi * self._inv_len2 * envelope  # dE/dxi
            jac = np.einsum("kt,ktab->kab", envelope, swirl_jac) + np.einsum(
                "kt,kta,tb->kab", d_envelope, swirl, self._axes
            )
        return (v[0], jac[0]) if single else (v, jac)


def vortex_truth_for_reading(
    tubes: tuple[VortexTube, ...] | list[VortexTube],
    reading_position_m: np.ndarray,
    reading_velocity_mps: np.ndarray,
    mode: Literal["circulations", "uniform"] = "circulations",
) -> VortexField:
    """A :class:`VortexField` that reproduces the ADCP reading exactly.

    Parameters
    ----------
    tubes : sequence of VortexTube
        Tube geometry (and, for ``mode="uniform"``, circulations).
    reading_position_m, reading_velocity_mps : (3,) arrays
        ADCP position p_c (m) and velocity v^c (m/s).
    mode : {"circulations", "uniform"}
        ``"circulations"``: the field is linear in the circulations; solve the minimum-norm
        circulations with ``v(p_c) = v^c`` (needs >= 3 tubes whose swirls at p_c span R^3) and no
        uniform part. ``"uniform"``: keep the given circulations and add the uniform current
        ``v^c - v_tubes(p_c)``.

    Returns
    -------
    VortexField

    Raises
    ------
    ValueError
        In ``"circulations"`` mode if the 3 x T system at p_c is rank-deficient.
    """
    tubes = tuple(tubes)
    position = np.asarray(reading_position_m, dtype=float).reshape(3)
    velocity = np.asarray(reading_velocity_mps, dtype=float).reshape(3)
    if mode == "uniform":
        residual = velocity - VortexField(tubes).velocity(position)
        return VortexField(tubes, residual)
    if mode != "circulations":
        raise ValueError(f"unknown mode {mode!r}")
    basis = (
        np.column_stack(
            [VortexField((tube.with_circulation(1.0),)).velocity(position) for tube in tubes]
        )
        if tubes
        else np.zeros((3, 0))
    )
    circulations = _solve_min_norm_exact(basis, velocity, "vortex_truth_for_reading")
    return VortexField(
        tuple(t.with_circulation(c) for t, c in zip(tubes, circulations, strict=True))
    )


# --------------------------------------------------------------------------------------------
# A sheared tidal current (second out-of-class truth)
# --------------------------------------------------------------------------------------------


def _unit_heading(angle_rad: np.ndarray) -> np.ndarray:
    """Horizontal unit vectors ``[cos a, sin a, 0]`` for an array of angles (rad)."""
    angle = np.asarray(angle_rad, dtype=float)
    return np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=-1)


@dataclass(frozen=True, eq=False)
class TidalField(FlowField):
    """A sheared, veering tidal stream: a divergence-free truth outside the RBF model class.

    With the reference point ``p_r`` (the ADCP position), the stream heading
    ``theta(t) = heading_rad + 2 pi t / T`` (the tide turning with period ``T``), the along-stream
    unit vector ``e(t) = [cos theta, sin theta, 0]``, the cross-stream unit vector
    ``n(t) = [-sin theta, cos theta, 0]``, the cross-stream coordinate ``eta = n . (p - p_r)`` and
    the cross-stream profile ``c(eta) = a tanh(eta / L)``, the velocity is

    ``v(p, t) = U [f(z) e(theta + kappa (z - z_r)) + c(eta) e(t)] + w (1 + c(eta)) z_hat``,
    ``f(z) = exp((z - z_r) / D)``,

    i.e. a horizontal stream of speed ``U`` at the reference depth that decays with depth over
    ``D`` (depth shear), veers by ``kappa`` rad per metre of depth (an Ekman-like spiral), is
    sheared across the stream by the fraction ``a`` over the width ``L``, plus a vertical current
    ``w`` sheared across the stream the same way. At ``p_r`` and ``t = 0`` it is exactly
    ``[U cos heading, U sin heading, w]``.

    Divergence-free: the depth-sheared part is horizontal and depends on z only; the
    cross-stream part points along ``e`` and depends on ``eta`` only, with ``n . e = 0``; the
    vertical part depends on ``eta`` only (no z). It is not of the form of eq (2): it does not decay
    away from any centre.

    Parameters
    ----------
    reference_m : (3,) array
        ``p_r`` (m): where the stream equals ``[U e, w]``; its z is the reference depth ``z_r``.
    speed_mps : float
        Horizontal speed ``U`` at ``p_r`` (m/s), >= 0.
    heading_rad : float
        Stream heading at t = 0 (rad, from +x towards +y).
    vertical_mps : float
        Vertical current ``w`` at ``p_r`` (m/s), z up.
    shear_depth_m : float
        E-folding depth ``D`` of the depth shear (m), > 0.
    veer_rad_per_m : float
        Veering ``kappa`` of the heading per metre of height (rad/m).
    cross_shear_fraction : float
        ``a``: the cross-stream shear as a fraction of the speed (dimensionless).
    cross_shear_width_m : float
        ``L``: the width over which the cross-stream shear acts (m), > 0.
    tidal_period_s : float
        ``T``: the tide's turning period (s), > 0 (12.42 h for the M2 tide).
    """

    reference_m: np.ndarray
    speed_mps: float
    heading_rad: float
    vertical_mps: float
    shear_depth_m: float
    veer_rad_per_m: float
    cross_shear_fraction: float
    cross_shear_width_m: float
    tidal_period_s: float

    def __post_init__(self) -> None:
        if self.shear_depth_m <= 0.0 or self.cross_shear_width_m <= 0.0:
            raise ValueError("shear depth and cross-stream width must be positive")
        if self.tidal_period_s <= 0.0 or self.speed_mps < 0.0:
            raise ValueError("the tidal period must be positive and the speed non-negative")
        object.__setattr__(self, "reference_m", _frozen_array(self.reference_m, (3,)))
        for name in (
            "speed_mps", "heading_rad", "vertical_mps", "shear_depth_m", "veer_rad_per_m",
            "cross_shear_fraction", "cross_shear_width_m", "tidal_period_s",
        ):  # fmt: skip
            object.__setattr__(self, name, float(getattr(self, name)))

    def _parts(self, pts: np.ndarray, t: float):
        heading = self.heading_rad + 2.0 * np.pi * float(t) / self.tidal_period_s
        along, cross = _unit_heading(heading), _unit_heading(heading + 0.5 * np.pi)
        rel = pts - self.reference_m
        height = rel[:, 2]
        depth_profile = np.exp(height / self.shear_depth_m)
        veered = heading + self.veer_rad_per_m * height
        tanh_eta = np.tanh(rel @ cross / self.cross_shear_width_m)
        cross_profile = self.cross_shear_fraction * tanh_eta
        return along, cross, depth_profile, veered, tanh_eta, cross_profile

    def velocity(self, points: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Velocity (m/s) at ``(K, 3)`` points (m) and time ``t`` (s)."""
        v, _ = self.velocity_and_jacobian(points, t)
        return v

    def velocity_and_jacobian(
        self, points: np.ndarray, t: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Velocity (m/s) and analytic spatial Jacobian ``G[k, a, b] = dv_a/dp_b`` (1/s).

        ``G = U (f'(z) e(veered) + f(z) kappa e'(veered)) z_hat^T
        + (a / L) sech^2(eta / L) (U e + w z_hat) n^T``; its trace is zero (``e``, ``e'`` are
        horizontal, ``n . e = 0``).
        """
        pts, single = _as_points(points)
        along, cross, depth_profile, veered, tanh_eta, cross_profile = self._parts(pts, t)
        u, w = self.speed_mps, self.vertical_mps
        v = u * (depth_profile[:, None] * _unit_heading(veered) + cross_profile[:, None] * along)
        v[:, 2] += w * (1.0 + cross_profile)
        d_depth = (u * depth_profile)[:, None] * (
            _unit_heading(veered) / self.shear_depth_m
            + self.veer_rad_per_m * _unit_heading(veered + 0.5 * np.pi)
        )  # dv/dz of the depth-sheared part, (K, 3)
        sech2 = 1.0 - tanh_eta * tanh_eta
        d_cross = (self.cross_shear_fraction / self.cross_shear_width_m) * sech2
        stream = u * along + np.array([0.0, 0.0, w])  # (3,)
        jac = d_cross[:, None, None] * (stream[None, :, None] * cross[None, None, :])
        jac[:, :, 2] += d_depth
        return (v[0], jac[0]) if single else (v, jac)


def tidal_truth_for_reading(
    reading_position_m: np.ndarray,
    reading_velocity_mps: np.ndarray,
    shear_depth_m: float,
    veer_rad_per_m: float,
    cross_shear_fraction: float,
    cross_shear_width_m: float,
    tidal_period_s: float,
) -> TidalField:
    """A :class:`TidalField` that reproduces the ADCP reading exactly at t = 0 (closed form).

    The reference point is p_c, so at p_c the field is ``[U cos heading, U sin heading, w]``:
    ``U`` is the horizontal speed of v^c, the heading its direction (0 when v^c is vertical) and
    ``w`` its vertical component.

    Parameters
    ----------
    reading_position_m, reading_velocity_mps : (3,) arrays
        ADCP position p_c (m) and velocity v^c (m/s).
    shear_depth_m, veer_rad_per_m, cross_shear_fraction, cross_shear_width_m, tidal_period_s
        The shape of the stream, see :class:`TidalField` (m, rad/m, -, m, s).

    Returns
    -------
    TidalField
    """
    velocity = np.asarray(reading_velocity_mps, dtype=float).reshape(3)
    horizontal = float(np.hypot(velocity[0], velocity[1]))
    heading = float(np.arctan2(velocity[1], velocity[0])) if horizontal > 0.0 else 0.0
    return TidalField(
        reference_m=np.asarray(reading_position_m, dtype=float),
        speed_mps=horizontal,
        heading_rad=heading,
        vertical_mps=float(velocity[2]),
        shear_depth_m=shear_depth_m,
        veer_rad_per_m=veer_rad_per_m,
        cross_shear_fraction=cross_shear_fraction,
        cross_shear_width_m=cross_shear_width_m,
        tidal_period_s=tidal_period_s,
    )


# --------------------------------------------------------------------------------------------
# Scenario truth and grids
# --------------------------------------------------------------------------------------------


def rbf_truth_for_scenario(
    centres_m: np.ndarray,
    widths_m: np.ndarray,
    reading_position_m: np.ndarray,
    reading_velocity_mps: np.ndarray,
) -> RBFField:
    """The paper's truth "alpha*": given neurons, weights matched to the ADCP reading.

    See :func:`rbf_weights_for_reading` for the parameters and the ValueError it raises.
    """
    weights = rbf_weights_for_reading(centres_m, widths_m, reading_position_m, reading_velocity_mps)
    return RBFField(make_alpha(weights, centres_m, widths_m))


def field_on_grid(
    flow: FlowField,
    lower_m: np.ndarray,
    upper_m: np.ndarray,
    shape: tuple[int, int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """Evaluate a field on a regular box grid (for e_c maps and mean-speed statistics).

    Parameters
    ----------
    flow : FlowField
        Field to evaluate (at t = 0).
    lower_m, upper_m : (3,) arrays
        Opposite corners of the box (m), inclusive.
    shape : (nx, ny, nz)
        Points per axis.

    Returns
    -------
    points : (nx*ny*nz, 3) ndarray
        Grid points (m), ``indexing="ij"`` order (x slowest, z fastest), so
        ``points.reshape(nx, ny, nz, 3)`` recovers the grid.
    v : (nx*ny*nz, 3) ndarray
        Velocities (m/s).
    """
    lower = np.asarray(lower_m, dtype=float).reshape(3)
    upper = np.asarray(upper_m, dtype=float).reshape(3)
    axes = [np.linspace(lower[i], upper[i], int(shape[i])) for i in range(3)]
    mesh = np.meshgrid(*axes, indexing="ij")
    points = np.stack([m.reshape(-1) for m in mesh], axis=-1)
    return points, flow.velocity(points)
