"""Eq (1): the 4-DOF AUV model used by the plant, the digital twins and the flow estimator.

Frames and state
----------------
Inertial frame x, y, z with **z up** (depths are negative); yaw ψ about z, counter-clockwise.
Body frame with roll = pitch = 0, so the body heave axis is the inertial z axis. Per vehicle the
state is ``STATE_NAMES = (x, y, z, psi, u, v, w, r)`` in (m, m, m, rad, m/s, m/s, m/s, rad/s) and
the input is ``INPUT_NAMES = (tau_u, tau_v, tau_w, tau_r)`` in (N, N, N, N·m).

Model (reading of eq 1, see READING-NOTES "Eq (1)")
---------------------------------------------------
With J(ψ) = blkdiag(R_z(ψ), 1), ν = [u, v, w, r] the absolute body velocity, the body-frame current
ν_c = R_z(ψ)ᵀ v^c(p) (the paper's ``v^J = J v^c`` read as the usual Fossen transpose) and the
relative velocity ν_r = ν − [ν_c; 0]::

    η̇ = J(ψ) ν                                    (= J(ψ) ν_r + [v^c; 0], the first line of eq 1)
    M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = s(z) τ

so that, with M = M_RB + M_A = diag(m + a_u, m + a_v, m + a_w, I_z + a_r) (diagonal: no solve),

    M ν̇ = s(z) τ − C_RB(ν) ν − C_A(ν_r) ν_r − D(ν_r) ν_r − g(z) + M_A [ν̇_c; 0],
    ν̇_c = −S(r) ν_c + R_zᵀ G R_z ν_lin,      S(r) = [[0, −r, 0], [r, 0, 0], [0, 0, 0]],

where G = ∂v^c/∂p is the spatial Jacobian of the current (the field is taken stationary: a
time-varying field's ∂v^c/∂t is not included). With z up and the origin at the centre of gravity

* C_RB(ν) ν = [−m r v, m r u, 0, 0]                       (ω × m v; does no work: νᵀ C_RB ν = 0)
* C_A(ν_r) ν_r = [−a_v v_r r, a_u u_r r, 0, (a_v − a_u) u_r v_r]   (Kirchhoff; Munk moment;
  ν_rᵀ C_A ν_r = 0)
* D(ν_r) ν_r = (d_lin + d_quad |ν_r|) ∘ ν_r               (elementwise, as identified)
* g(z) = [0, 0, W − s(z) B, 0],  W = m g,  B = ρ g ∇       (the paper omits restoring forces)

a_* are added-mass *magnitudes* (Fossen's −X_u̇, …). These forms make the relative-velocity
dynamics Galilean invariant: in a uniform, constant current ν̇_r depends only on ν_r, r and τ,
also while turning (tests check it).

Surface (plant only)
--------------------
``surface=True`` multiplies the buoyancy and all four thrust channels by the submerged fraction
of a hull of height h (``hull_height_m``) centred on z, piecewise linear::

    s(z) = clip(1/2 − z / h, 0, 1)        (s = 1 for z ≤ −h/2, s = 0 for z ≥ +h/2)

A buoyant vehicle therefore floats at z* = h (1/2 − W/B) ∈ (−h/2, h/2) and a vehicle above the
water falls back (only its weight acts). Added mass and damping are kept at their submerged values
(a simplification: the vehicle near the surface is still mostly in water). Twins and controllers
use ``surface=False`` (s ≡ 1), as PITFALLS advises.

One source for numpy and CasADi
-------------------------------
:func:`_rhs_columns` builds the right-hand side once from column expressions and an ``ops``
namespace; :func:`rhs` evaluates it on batched numpy columns (no loop over vehicles) and
:func:`casadi_rhs` on CasADi SX scalars.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from dtrepro.backend import CASADI, NUMPY

if TYPE_CHECKING:
    from dtrepro.config import TwinErrorConfig, VehicleParamsConfig

STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "psi", "u", "v", "w", "r")
STATE_UNITS: tuple[str, ...] = ("m", "m", "m", "rad", "m/s", "m/s", "m/s", "rad/s")
INPUT_NAMES: tuple[str, ...] = ("tau_u", "tau_v", "tau_w", "tau_r")
INPUT_UNITS: tuple[str, ...] = ("N", "N", "N", "N·m")
N_STATE = len(STATE_NAMES)
N_INPUT = len(INPUT_NAMES)

_DOF = ("u", "v", "w", "r")
THETA_NAMES: tuple[str, ...] = (
    ("mass_kg", "inertia_z_kg_m2")
    + tuple(f"added_mass_{d}" for d in _DOF)
    + tuple(f"linear_damping_{d}" for d in _DOF)
    + tuple(f"quadratic_damping_{d}" for d in _DOF)
    + ("volume_m3", "water_density_kg_m3", "gravity_m_s2", "hull_height_m")
)
"""Names of the flat parameter vector θ (units: kg, kg·m², added mass kg / kg·m², linear damping
N·s/m / N·m·s/rad, quadratic damping N·s²/m² / N·m·s²/rad², m³, kg/m³, m/s², m)."""
N_THETA = len(THETA_NAMES)
THETA_INDEX: dict[str, int] = {name: k for k, name in enumerate(THETA_NAMES)}


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one vehicle for eq (1) (all magnitudes, SI units).

    Parameters
    ----------
    mass_kg : float
        Rigid-body mass m (kg).
    inertia_z_kg_m2 : float
        Yaw moment of inertia I_z (kg·m²).
    added_mass : sequence of 4 float
        Added-mass magnitudes (a_u, a_v, a_w, a_r) = (−X_u̇, −Y_v̇, −Z_ẇ, −N_ṙ) (kg, kg, kg, kg·m²).
    linear_damping : sequence of 4 float
        Linear damping magnitudes (N·s/m for u, v, w; N·m·s/rad for r).
    quadratic_damping : sequence of 4 float
        Quadratic damping magnitudes (N·s²/m² for u, v, w; N·m·s²/rad² for r).
    volume_m3 : float
        Displaced volume ∇ (m³); buoyancy B = ρ g ∇.
    water_density_kg_m3 : float
        Water density ρ (kg/m³).
    gravity_m_s2 : float
        Gravitational acceleration g (m/s²).
    hull_height_m : float
        Hull height h over which buoyancy and thrust fade at the surface (m).
    """

    mass_kg: float
    inertia_z_kg_m2: float
    added_mass: tuple[float, float, float, float]
    linear_damping: tuple[float, float, float, float]
    quadratic_damping: tuple[float, float, float, float]
    volume_m3: float
    water_density_kg_m3: float
    gravity_m_s2: float
    hull_height_m: float

    def __post_init__(self) -> None:
        for name in ("added_mass", "linear_damping", "quadratic_damping"):
            value = tuple(float(c) for c in np.asarray(getattr(self, name), dtype=float).ravel())
            if len(value) != 4:
                raise ValueError(f"{name} needs 4 entries (u, v, w, r), got {len(value)}")
            object.__setattr__(self, name, value)
        for name in (
            "mass_kg",
            "inertia_z_kg_m2",
            "volume_m3",
            "water_density_kg_m3",
            "gravity_m_s2",
            "hull_height_m",
        ):
            object.__setattr__(self, name, float(getattr(self, name)))
        positive = ("mass_kg", "inertia_z_kg_m2", "water_density_kg_m3", "gravity_m_s2",
                    "hull_height_m")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.volume_m3 >= 0.0:
            raise ValueError(f"volume_m3 must be >= 0, got {self.volume_m3}")
        if min(self.added_mass) < 0 or min(self.linear_damping) < 0 or min(
            self.quadratic_damping
        ) < 0:
            raise ValueError("added mass and damping are magnitudes and must be >= 0")

    @property
    def weight_n(self) -> float:
        """Weight W = m g (N)."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def buoyancy_n(self) -> float:
        """Buoyancy B = ρ g ∇ of the fully submerged hull (N)."""
        return self.water_density_kg_m3 * self.gravity_m_s2 * self.volume_m3

    @property
    def inertia_diagonal(self) -> np.ndarray:
        """Diagonal of M = M_RB + M_A (kg, kg, kg, kg·m²)."""
        m = self.mass_kg
        rigid = np.array([m, m, m, self.inertia_z_kg_m2])
        return rigid + np.asarray(self.added_mass)

    def with_neutral_buoyancy(self) -> VehicleParams:
        """Return a copy trimmed neutral: volume set so that W = B (ρ ∇ = m)."""
        return dataclasses.replace(self, volume_m3=self.mass_kg / self.water_density_kg_m3)

    def to_vector(self) -> np.ndarray:
        """Flat parameter vector θ, ordered as :data:`THETA_NAMES`."""
        return np.array(
            [self.mass_kg, self.inertia_z_kg_m2, *self.added_mass, *self.linear_damping,
             *self.quadratic_damping, self.volume_m3, self.water_density_kg_m3,
             self.gravity_m_s2, self.hull_height_m],
            dtype=float,
        )

    @classmethod
    def from_config(cls, cfg: VehicleParamsConfig) -> VehicleParams:
        """Eq (1) parameters from the ``vehicle.plant`` section; ``volume_m3: null`` trims the
        vehicle neutral (∇ = m / ρ, so W = B)."""
        volume = cfg.volume_m3
        if volume is None:
            volume = cfg.mass_kg / cfg.water_density_kg_m3
        return cls(
            mass_kg=cfg.mass_kg,
            inertia_z_kg_m2=cfg.inertia_z_kg_m2,
            added_mass=tuple(cfg.added_mass),
            linear_damping=tuple(cfg.linear_damping),
            quadratic_damping=tuple(cfg.quadratic_damping),
            volume_m3=volume,
            water_density_kg_m3=cfg.water_density_kg_m3,
            gravity_m_s2=cfg.gravity_m_s2,
            hull_height_m=cfg.hull_height_m,
        )

    def with_twin_errors(self, errors: TwinErrorConfig) -> VehicleParams:
        """The twin's prior set Ξ^DT: these parameters with the configured relative errors.

        ``mass_factor`` scales the mass and the displaced volume (the inertia; the trim W − B
        scales with them), ``weight_factor`` the mass alone (W − B moves); added mass, linear
        and quadratic damping by their factors; hull height and environment exact.
        """
        return dataclasses.replace(
            self,
            mass_kg=self.mass_kg * errors.mass_factor * errors.weight_factor,
            volume_m3=self.volume_m3 * errors.mass_factor,
            added_mass=tuple(a * errors.added_mass_factor for a in self.added_mass),
            linear_damping=tuple(d * errors.linear_damping_factor for d in self.linear_damping),
            quadratic_damping=tuple(
                d * errors.quadratic_damping_factor for d in self.quadratic_damping
            ),
        )

    @classmethod
    def from_vector(cls, theta: Sequence[float] | np.ndarray) -> VehicleParams:
        """Inverse of :meth:`to_vector`."""
        th = np.asarray(theta, dtype=float).ravel()
        if th.size != N_THETA:
            raise ValueError(f"theta needs {N_THETA} entries, got {th.size}")
        return cls(
            mass_kg=th[0],
            inertia_z_kg_m2=th[1],
            added_mass=tuple(th[2:6]),
            linear_damping=tuple(th[6:10]),
            quadratic_damping=tuple(th[10:14]),
            volume_m3=th[14],
            water_density_kg_m3=th[15],
            gravity_m_s2=th[16],
            hull_height_m=th[17],
        )


def bluerov2_heavy() -> VehicleParams:
    """BlueROV2 Heavy, von Benzon et al. 2022 (J. Mar. Sci. Eng. 10:1898), Table A1, 4-DOF subset.

    Returns the published identification: W = 132.570 N, B = 131.588 N (W − B = +0.982 N, the
    vehicle sinks slowly); use :meth:`VehicleParams.with_neutral_buoyancy` for a trimmed vehicle.
    """
    return VehicleParams(
        mass_kg=13.5,
        inertia_z_kg_m2=0.37,
        added_mass=(6.36, 7.12, 18.68, 0.222),
        linear_damping=(13.7, 0.0, 33.0, 0.0),
        quadratic_damping=(141.0, 217.0, 190.0, 1.5),
        volume_m3=0.0134,
        water_density_kg_m3=1000.0,
        gravity_m_s2=9.82,
        hull_height_m=0.25,
    )


def stack_theta(params: Sequence[VehicleParams]) -> np.ndarray:
    """Batched parameters: one row θ_i per vehicle, shape (N, N_THETA)."""
    return np.stack([p.to_vector() for p in params], axis=0)


# --------------------------------------------------------------------------- the one builder


def submerged_fraction(ops: Any, z: Any, hull_height: Any) -> Any:
    """Submerged fraction s(z) = clip(1/2 − z/h, 0, 1) of a hull of height h centred on z (z up)."""
    return ops.fmin(ops.fmax(0.5 - z / hull_height, 0.0), 1.0)


def _rhs_columns(
    ops: Any,
    x: Sequence[Any],
    tau: Sequence[Any],
    vc: Sequence[Any],
    G: Sequence[Sequence[Any]] | None,
    th: Sequence[Any],
    surface: bool,
    current_rate: Callable[[Sequence[Any]], Sequence[Any]] | None = None,
) -> list[Any]:
    """Eq (1) right-hand side as 8 column expressions (numpy arrays or CasADi scalars).

    ``x``: 8 state columns, ``tau``: 4 input columns, ``vc``: 3 inertial current columns,
    ``G[a][b] = ∂v^c_a/∂p_b`` (or None for a zero Jacobian), ``th``: N_THETA parameter columns.
    ``current_rate``, if given, replaces ``G``: a callable mapping the inertial velocity ṗ (3
    columns) to the rate G ṗ of the current seen along the path (a directional derivative, which
    CasADi forms more cheaply than the full Jacobian).
    """
    _, _, z, psi, u, v, w, r = x
    m, iz = th[0], th[1]
    a_u, a_v, a_w, a_r = th[2:6]
    dl_u, dl_v, dl_w, dl_r = th[6:10]
    dq_u, dq_v, dq_w, dq_r = th[10:14]
    volume, rho, grav, hull = th[14:18]

    c, s = ops.cos(psi), ops.sin(psi)
    # kinematics η̇ = J(ψ) ν
    xd = c * u - s * v
    yd = s * u + c * v
    zd = w
    # body-frame current ν_c = R_zᵀ v^c and relative velocity ν_r
    uc = c * vc[0] + s * vc[1]
    vcb = -s * vc[0] + c * vc[1]
    wc = vc[2]
    ur, vr, wr = u - uc, v - vcb, w - wc
    # ν̇_c = −S(r) ν_c + R_zᵀ G ṗ (G ṗ = rate of the current seen along the path)
    if current_rate is not None:
        g0, g1, g2 = current_rate([xd, yd, zd])
    elif G is not None:
        g0 = G[0][0] * xd + G[0][1] * yd + G[0][2] * zd
        g1 = G[1][0] * xd + G[1][1] * yd + G[1][2] * zd
        g2 = G[2][0] * xd + G[2][1] * yd + G[2][2] * zd
    if G is None and current_rate is None:
        duc, dvc, dwc = r * vcb, -r * uc, 0.0
    else:
        duc = r * vcb + c * g0 + s * g1
        dvc = -r * uc - s * g0 + c * g1
        dwc = g2
    if surface:
        frac = submerged_fraction(ops, z, hull)
        t_u, t_v, t_w, t_r = (frac * t for t in tau)
        buoyancy = frac * (rho * grav * volume)
    else:
        t_u, t_v, t_w, t_r = tau
        buoyancy = rho * grav * volume
    weight = m * grav
    f_u = (t_u + m * r * v + a_v * vr * r - (dl_u + dq_u * ops.fabs(ur)) * ur + a_u * duc)
    f_v = (t_v - m * r * u - a_u * ur * r - (dl_v + dq_v * ops.fabs(vr)) * vr + a_v * dvc)
    f_w = (t_w + (buoyancy - weight) - (dl_w + dq_w * ops.fabs(wr)) * wr + a_w * dwc)
    f_r = (t_r - (a_v - a_u) * ur * vr - (dl_r + dq_r * ops.fabs(r)) * r)
    return [
        xd,
        yd,
        zd,
        r,
        f_u / (m + a_u),
        f_v / (m + a_v),
        f_w / (m + a_w),
        f_r / (iz + a_r),
    ]


# --------------------------------------------------------------------------- numpy (batched)
def rhs(
    x: np.ndarray,
    tau: np.ndarray,
    current: np.ndarray | None,
    current_jacobian: np.ndarray | None,
    theta: np.ndarray,
    surface: bool = False,
) -> np.ndarray:
    """Eq (1) state derivative for a batch of vehicles (numpy; no loop over vehicles).

    Parameters
    ----------
    x : ndarray, shape (N, 8) or (8,)
        States ordered as :data:`STATE_NAMES` (m, rad, m/s, rad/s).
    tau : ndarray, shape (N, 4) or (4,)
        Body forces and yaw moment (N, N, N, N·m).
    current : ndarray, shape (N, 3) or (3,), or None
        Inertial current v^c at each vehicle's position (m/s); None = no current.
    current_jacobian : ndarray, shape (N, 3, 3) or (3, 3), or None
        G[k, a, b] = ∂v^c_a/∂p_b at each position (1/s); None = uniform current.
    theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        Parameter vectors (one per vehicle, or one shared), see :data:`THETA_NAMES`.
    surface : bool
        Apply the plant's surface model s(z) (buoyancy and thrust fade as the hull breaches).

    Returns
    -------
    ndarray, same leading shape as ``x``
        ẋ = [η̇; ν̇].
    """
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    x2 = x.reshape(1, N_STATE) if single else x
    tau2 = np.asarray(tau, dtype=float).reshape(-1, N_INPUT)
    th = np.asarray(theta, dtype=float)
    # columns as views (iterating a transposed array yields its columns)
    th_cols = list(th.T) if th.ndim == 2 else list(th)
    if current is None:
        vc_cols: list[Any] = [0.0, 0.0, 0.0]
    else:
        vc_cols = list(np.asarray(current, dtype=float).reshape(-1, 3).T)
    if current_jacobian is None:
        g_cols = None
    else:
        g = list(np.asarray(current_jacobian, dtype=float).reshape(-1, 9).T)
        g_cols = [g[0:3], g[3:6], g[6:9]]
    cols = _rhs_columns(NUMPY, list(x2.T), list(tau2.T), vc_cols, g_cols, th_cols,
                        surface)
    n = max(x2.shape[0], tau2.shape[0], th.shape[0] if th.ndim == 2 else 1)
    out = np.empty((n, N_STATE))
    for k, col in enumerate(cols):
        out[:, k] = col
    return out[0] if single else out


FlowFunction = Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]]
"""flow_fn(points (N, 3) m, t s) -> (velocity (N, 3) m/s, jacobian (N, 3, 3) 1/s)."""


def rk4_step(
    x: np.ndarray,
    tau: np.ndarray,
    dt: float,
    theta: np.ndarray,
    flow_fn: FlowFunction | None,
    t: float = 0.0,
    surface: bool = True,
) -> np.ndarray:
    """One classical Runge–Kutta step of eq (1) for a batch of vehicles (numpy).

    Parameters
    ----------
    x : ndarray, shape (N, 8)
        States at time ``t``.
    tau : ndarray, shape (N, 4)
        Input, held constant over the step (zero-order hold).
    dt : float
        Step (s).
    theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        Vehicle parameters.
    flow_fn : callable or None
        ``flow_fn(points, t) -> (v, G)``, evaluated at each RK4 stage position and time; None
        means no current.
    t : float
        Time at the start of the step (s).
    surface : bool
        Plant surface model (default True: this is the plant integrator; twins pass False).

    Returns
    -------
    ndarray, shape (N, 8)
        State at ``t + dt``.
    """
    x = np.asarray(x, dtype=float)

    def f(state: np.ndarray, time: float) -> np.ndarray:
        if flow_fn is None:
            return rhs(state, tau, None, current_jacobian=None, theta=theta, surface=surface)
        v, jac = flow_fn(np.atleast_2d(state)[..., :3], time)
        return rhs(state, tau, v, jac, theta, surface)

    k1 = f(x, t)
    k2 = f(x + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = f(x + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = f(x + dt * k3, t + dt)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def saturate_thrust(tau: np.ndarray, limits: Sequence[float] | np.ndarray) -> np.ndarray:
    """Clip each input channel to ±limits (N, N, N, N·m); works on any (..., 4) array."""
    lim = np.asarray(limits, dtype=float)
    if np.any(lim < 0):
        raise ValueError("thrust limits must be >= 0")
    return np.clip(np.asarray(tau, dtype=float), -lim, lim)


# --------------------------------------------------------------------------- CasADi
def _rhs_sx(x: ca.SX, tau: ca.SX, vc: ca.SX, G: ca.SX | None, theta: ca.SX,
            surface: bool) -> ca.SX:
    g_cols = None if G is None else [[G[a, b] for b in range(3)] for a in range(3)]
    cols = _rhs_columns(
        CASADI,
        [x[k] for k in range(N_STATE)],
        [tau[k] for k in range(N_INPUT)],
        [vc[k] for k in range(3)],
        g_cols,
        [theta[k] for k in range(N_THETA)],
        surface,
    )
    return ca.vertcat(*cols)


def casadi_rhs(surface: bool = False) -> ca.Function:
    """Eq (1) as a CasADi SX function ``rhs(x, tau, vc, G, theta) -> xdot``.

    Shapes x (8,), tau (4,), vc (3,), G (3, 3), theta (N_THETA,) -> xdot (8,). Built from the
    same expression builder as :func:`rhs`; ``G[a, b] = ∂v^c_a/∂p_b``.
    """
    x = ca.SX.sym("x", N_STATE)
    tau = ca.SX.sym("tau", N_INPUT)
    vc = ca.SX.sym("vc", 3)
    G = ca.SX.sym("G", 3, 3)
    theta = ca.SX.sym("theta", N_THETA)
    xdot = _rhs_sx(x, tau, vc, G, theta, surface)
    return ca.Function("rhs", [x, tau, vc, G, theta], [xdot],
                       ["x", "tau", "vc", "G", "theta"], ["xdot"])


CasadiFlow = Callable[[ca.SX, ca.SX], ca.SX] | ca.Function
"""Symbolic flow ``flow(p SX(3,), params SX(n,)) -> v SX(3,)`` or a CasADi Function (p, params)."""


def casadi_rhs_with_flow(
    x: ca.SX,
    tau: ca.SX,
    theta: ca.SX,
    flow: CasadiFlow | None,
    flow_params: ca.SX,
    surface: bool = False,
    lookup_offset: ca.SX | None = None,
) -> ca.SX:
    """Eq (1) ẋ as an SX expression with a symbolic current field v^c(p; params).

    The added-mass term needs only the rate G ṗ of the current along the path; it is formed as
    a directional derivative (``casadi.jtimes``) of ``flow`` along ṗ = R_z(ψ) ν_lin, cheaper for
    CasADi than the full 3 × 3 Jacobian and identical in value.

    Parameters
    ----------
    x, tau, theta : casadi.SX
        State (8,), input (4,) and parameters (N_THETA,), symbolic or expressions.
    flow : callable, casadi.Function or None
        ``flow(p, params) -> v`` (inertial current, m/s); None = no current.
    flow_params : casadi.SX
        Parameters of the field (e.g. the flattened RBF α).
    surface : bool
        Surface model (default False, as for twins and estimators).
    lookup_offset : casadi.SX, optional
        The current is looked up at p + ``lookup_offset`` instead of the state's own position p
        (m, shape (3,)): the estimator's measured-path reading of eq (4), where the current is
        taken along the measured track (see :mod:`dtrepro.estimation`).
    """
    cols_x = [x[k] for k in range(N_STATE)]
    cols_tau = [tau[k] for k in range(N_INPUT)]
    cols_th = [theta[k] for k in range(N_THETA)]
    if flow is None:
        cols = _rhs_columns(CASADI, cols_x, cols_tau, [0.0, 0.0, 0.0], G=None, th=cols_th,
                            surface=surface)
        return ca.vertcat(*cols)
    p = ca.SX.sym("p", 3)
    v_p = flow(p, flow_params)
    if isinstance(v_p, (tuple, list)):  # a Function returning (v, G, ...): take v
        v_p = v_p[0]
    v_p = ca.reshape(ca.SX(v_p), 3, 1)
    direction = ca.SX.sym("direction", 3)
    field = ca.Function("field", [p, direction, flow_params],
                        [v_p, ca.jtimes(v_p, p, direction)])
    lookup = x[0:3] if lookup_offset is None else x[0:3] + lookup_offset
    velocity, _ = field(lookup, ca.SX.zeros(3), flow_params)

    def current_rate(p_dot: Sequence[Any]) -> list[Any]:
        _, rate = field(lookup, ca.vertcat(*p_dot), flow_params)
        return [rate[k] for k in range(3)]

    cols = _rhs_columns(CASADI, cols_x, cols_tau, [velocity[k] for k in range(3)], G=None,
                        th=cols_th, surface=surface, current_rate=current_rate)
    return ca.vertcat(*cols)


def casadi_rk4_step(
    flow: CasadiFlow | None = None,
    n_flow_params: int = 0,
    surface: bool = False,
) -> ca.Function:
    """One RK4 step of eq (1) as a CasADi SX function with symbolic θ and flow parameters.

    Parameters
    ----------
    flow : callable, casadi.Function or None
        Symbolic current ``flow(p, params) -> v`` (e.g. ``flow.rbf_velocity_casadi`` with the
        flattened α as ``params``); the rate of the current along the path needed by the
        M_A ν̇_c term is taken by CasADi (see :func:`casadi_rhs_with_flow`). None = no current.
    n_flow_params : int
        Length of the flow parameter vector (5P for the RBF field, 3 for a constant current).
    surface : bool
        Surface model (twins and estimators use False).

    Returns
    -------
    casadi.Function
        ``rk4_step(x[8], tau[4], dt, theta[N_THETA], flow_params[n]) -> x_next[8]``; τ held over
        the step. Derivatives with respect to any input (θ for matching, α for the estimator)
        come from CasADi.
    """
    x = ca.SX.sym("x", N_STATE)
    tau = ca.SX.sym("tau", N_INPUT)
    dt = ca.SX.sym("dt")
    theta = ca.SX.sym("theta", N_THETA)
    params = ca.SX.sym("flow_params", n_flow_params)
    xs = ca.SX.sym("xs", N_STATE)
    f = ca.Function("f", [xs, tau, theta, params],
                    [casadi_rhs_with_flow(xs, tau, theta, flow, params, surface)])
    k1 = f(x, tau, theta, params)
    k2 = f(x + 0.5 * dt * k1, tau, theta, params)
    k3 = f(x + 0.5 * dt * k2, tau, theta, params)
    k4 = f(x + dt * k3, tau, theta, params)
    x_next = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("rk4_step", [x, tau, dt, theta, params], [x_next],
                       ["x", "tau", "dt", "theta", "flow_params"], ["x_next"])
