"""Static fits of eq (3) to current samples: the numpy field and parameter Jacobian, the
safeguarded LM fit of α to local currents, the information-weighted misfit, and the
variable-projection residual over the layout with the weights solved linearly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from dtrepro.estimation.lsq import _gauss_newton
from dtrepro.estimation.segment_currents import LocalCurrents
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.estimation.twin_model import _static_rbf_function
from dtrepro.flow import alpha_from_vector, rbf_neuron_velocities


def rbf_velocity_and_parameter_jacobian(points: np.ndarray, params: np.ndarray
                                        ) -> tuple[np.ndarray, np.ndarray]:
    """Eq (3) at ``points`` (n, 3) and its analytic Jacobian with respect to α (numpy).

    Per neuron v_p = g_p q_p with g_p = ω_p σ_p⁻⁴ exp(−|d|² / 2σ_p²), d = p − c_p and
    q_p = (d_y d_z / 2, −d_x d_z, d_x d_y / 2): ∂v_p/∂ω_p = v_p / ω_p (computed without the
    division), ∂v_p/∂c_p = −∂v_p/∂p, ∂v_p/∂σ_p = v_p (|d|²/σ_p³ − 4/σ_p).

    Returns
    -------
    v : ndarray, shape (n, 3)
        Velocity (m/s).
    jac : ndarray, shape (n, 3, 5P)
        ∂v/∂α, columns in the row-major order of α ([ω, c_x, c_y, c_z, σ] per neuron).
    """
    alpha = np.asarray(params, dtype=float).reshape(-1, 5)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = pts[:, None, :] - alpha[None, :, 1:4]  # (n, P, 3)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    inv_s2 = 1.0 / alpha[:, 4] ** 2
    r2 = dx * dx + dy * dy + dz * dz
    g0 = inv_s2 * inv_s2 * np.exp(-0.5 * r2 * inv_s2)  # (n, P): g / ω
    q = np.stack([0.5 * dy * dz, -dx * dz, 0.5 * dx * dy], axis=-1)  # (n, P, 3)
    dv_domega = g0[..., None] * q
    v_p = alpha[:, 0][None, :, None] * dv_domega
    # ∂q/∂d (3 x 3 per point and neuron) and ∂g/∂d = −g d / σ²
    zero = np.zeros_like(dx)
    dq = np.stack([np.stack([zero, 0.5 * dz, 0.5 * dy], -1),
                   np.stack([-dz, zero, -dx], -1),
                   np.stack([0.5 * dy, 0.5 * dx, zero], -1)], axis=-2)  # (n, P, 3, 3)
    g = alpha[:, 0][None, :] * g0
    dv_dd = g[..., None, None] * dq - v_p[..., :, None] * (d * inv_s2[None, :, None])[..., None, :]
    sigma = alpha[:, 4]
    dv_dsigma = v_p * (r2 / sigma**3 - 4.0 / sigma)[..., None]
    n, p_count = g.shape
    jac = np.empty((n, 3, p_count, 5))
    jac[..., 0] = dv_domega.transpose(0, 2, 1)
    jac[..., 1:4] = -dv_dd.transpose(0, 2, 1, 3)
    jac[..., 4] = dv_dsigma.transpose(0, 2, 1)
    return v_p.sum(axis=1), jac.reshape(n, 3, 5 * p_count)


def _numpy_field_function(n_params: int, n_points: int) -> Callable:
    """``(alpha (5P), points (3, n)) -> (v (3, n), ∂vec(v)/∂alpha (3 n, 5P))`` by
    :func:`rbf_velocity_and_parameter_jacobian`."""

    def fun(params: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v, jac = rbf_velocity_and_parameter_jacobian(points.T, params)
        return v.T, jac.reshape(3 * n_points, -1)

    return fun


# ``jacobian`` of :func:`fit_rbf_to_currents`: (5P, n) -> eq (3) and ∂v/∂α at n points
STATIC_JACOBIANS: dict[str, Callable[[int, int], Callable]] = {
    "casadi": _static_rbf_function,
    "numpy": _numpy_field_function,
}


def fit_rbf_to_currents(
    samples: LocalCurrents,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    max_fit_iterations: int = 200,
    layout_prior_m: float = 0.5,
    jacobian: str = "casadi",
) -> tuple[np.ndarray, int]:
    """The RBF α of eq (3) that best fits current samples (a cheap static nonlinear fit).

    Minimises Σ_s (v(p_s; α) − v̂_s)ᵀ W_s (v(p_s; α) − v̂_s) (W_s: the samples' information)
    by the same safeguarded LM as eq (7): first the weights ω with the layout of
    ``initial_alpha`` fixed (linear, one step), then all 5P parameters, run to convergence
    (the paper's δ_α is not applied: the fit costs milliseconds).

    Parameters
    ----------
    samples : LocalCurrents
        Current samples (from :func:`local_currents`).
    initial_alpha : ndarray, shape (P, 5)
        Start (its layout is kept in the weights phase).
    settings : EstimatorSettings
        LM settings (``min_width_m``, damping, backtracks, ``rel_tol``); its
        ``max_iterations`` (eq 7's) is not used.
    max_fit_iterations : int
        Maximum LM iterations of the full phase.
    layout_prior_m : float
        Weak prior on the layout: rows (c_p − c_p^(0)) / s and (σ_p − σ_p^(0)) / s with this s
        (m). Without it a neuron that the samples hardly see (a weak one far from the path) can
        drift away and shrink to a vanishing width, from which eq (7) cannot revive it.
    jacobian : {"casadi", "numpy"}
        Where eq (3) and ∂v/∂α come from: the CasADi map (the ``local_currents`` start of
        ``family.start: truth_layout``) or :func:`rbf_velocity_and_parameter_jacobian` (~10x
        faster; the data start and the oracle, which run many fits).

    ``settings.start_weight_prior_m3ps`` (> 0) adds rows ω_p / s_ω (a zero-mean prior on the
    weights, m³/s): the samples then cannot give a neuron they hardly see (far from the path) a
    huge ω that only cancels at the path, which eq (7) would then spend its iterations undoing.

    Returns
    -------
    alpha : ndarray, shape (P, 5)
    iterations : int
        LM iterations of both phases.
    """
    alpha0 = np.asarray(initial_alpha, dtype=float).reshape(-1, 5)
    params0 = alpha0.reshape(-1)
    n_pts = samples.positions.shape[0]
    fun = STATIC_JACOBIANS[jacobian](params0.size, n_pts)
    chol = np.linalg.cholesky(samples.information)  # W_s = C Cᵀ: residual Cᵀ (v − v̂)
    pts = samples.positions.T
    target = samples.currents
    if not layout_prior_m > 0:
        raise ValueError("layout_prior_m must be > 0 (inf: no prior)")
    layout = np.arange(params0.size) % 5 != 0
    prior_weight = 1.0 / layout_prior_m
    weight_prior = settings.start_weight_prior_m3ps

    def make(free: np.ndarray) -> tuple[Callable, Callable, Callable]:
        def full(z: np.ndarray) -> np.ndarray:
            params = params_base.copy()
            params[free] = z
            return params

        def res_jac(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            v, jac = fun(full(z), pts)
            diff = np.asarray(v).T - target  # (n, 3)
            r = np.einsum("sji,sj->si", chol, diff).ravel()
            j = np.asarray(jac).reshape(n_pts, 3, -1)[:, :, free]
            j = np.einsum("sji,sjk->sik", chol, j).reshape(3 * n_pts, -1)
            prior_rows = np.eye(params0.size)[layout][:, free] * prior_weight
            r_prior = prior_weight * (full(z) - params0)[layout]
            if weight_prior > 0:
                weight_rows = np.eye(params0.size)[~layout][:, free] / weight_prior
                prior_rows = np.concatenate([prior_rows, weight_rows])
                r_prior = np.concatenate([r_prior, full(z)[~layout] / weight_prior])
            return np.concatenate([r, r_prior]), np.concatenate([j, prior_rows])

        def valid(z: np.ndarray) -> bool:
            return bool(np.all(np.isfinite(z))
                        and np.all(full(z)[4::5] >= settings.min_width_m))

        return res_jac, (lambda z: res_jac(z)[0]), valid

    static = replace(settings, delta_alpha=0.0, method="lm", stat_tol=0.0)
    iterations = 0
    params_base = params0.copy()
    for free in (np.arange(params0.size) % 5 == 0, np.ones(params0.size, dtype=bool)):
        res_jac, res, valid = make(free)
        out = _gauss_newton(res, res_jac, params_base[free], int(free.sum()), valid,
                            replace(static, max_iterations=1 if free.sum() < free.size
                                    else max_fit_iterations))
        params_base = params_base.copy()
        params_base[free] = out.z
        iterations += out.iterations
    return alpha_from_vector(params_base), iterations


def static_fit_cost(samples: LocalCurrents, alpha: np.ndarray) -> float:
    """Σ_s (v(p_s; α) − v̂_s)ᵀ W_s (v(p_s; α) − v̂_s): the information-weighted misfit of eq (3)
    to the current samples (a χ² when W_s are the samples' inverse covariances)."""
    v, _ = rbf_velocity_and_parameter_jacobian(samples.positions, alpha)
    diff = v - samples.currents
    return float(np.einsum("si,sij,sj->", diff, samples.information, diff))


def _whitened_atoms(positions: np.ndarray, chol: np.ndarray, centres: np.ndarray,
                    widths: np.ndarray) -> np.ndarray:
    """Columns C_sᵀ v(p_s; ω = 1, c_j, σ_j) stacked over the samples (3 n_s, n_atoms): each
    neuron's current at the sample ``positions`` with unit weight, in the samples' information
    metric (``chol``: C_s with W_s = C_s C_sᵀ, (n_s, 3, 3))."""
    if len(centres) == 0:
        return np.zeros((3 * len(positions), 0))
    alpha = np.column_stack([np.ones(len(centres)), centres, widths])
    velocity = np.stack(rbf_neuron_velocities(positions, alpha), axis=1)  # (s, 3, n)
    return np.einsum("sji,sjn->sin", chol, velocity).reshape(-1, len(centres))


def _projected_weights(atoms: np.ndarray, target: np.ndarray,
                       ridge: float | np.ndarray) -> np.ndarray:
    """ω minimising ‖A ω − y‖² + Σ_j ridge_j ω_j² (least squares on the stacked system;
    ``ridge`` a scalar or one per column)."""
    k = atoms.shape[1]
    root = np.sqrt(np.broadcast_to(np.asarray(ridge, dtype=float), (k,)))
    stacked = np.vstack([atoms, np.diag(root)])
    return np.linalg.lstsq(stacked, np.r_[target, np.zeros(k)], rcond=None)[0]


def neuron_speed_ridge(widths_m: np.ndarray, speed_scale_mps: float,
                       weight_ridge: float = 0.0) -> np.ndarray:
    """Ridge per neuron of the prior on its peak speed (1/(m²/s)², one per width).

    A neuron of eq (3) with weight ω_p and width σ_p is at most |ω_p| / (e σ_p²) fast (m/s; at
    √2 σ_p from its centre, off its axis; the tests measure it on a grid). A zero-mean Gaussian
    prior of scale
    ``speed_scale_mps`` on that peak speed is the ridge 1 / (e σ_p² S)² on ω_p, added to the
    uniform ``weight_ridge`` (0 scale: no speed prior).
    """
    widths = np.asarray(widths_m, dtype=float)
    if speed_scale_mps <= 0:
        return np.full(widths.shape, float(weight_ridge))
    return weight_ridge + 1.0 / (np.e * widths**2 * speed_scale_mps) ** 2


class ProjectedLayoutResidual:
    """The residual of eq (3) fitted to current samples with the weights projected out
    (variable projection), as a function of the layout x = [c_p, σ_p] per neuron, and its
    closed-form Jacobian.

    r(x) = Ã(x) ω(x) − ỹ with Ã = [A; diag(√ρ)], ỹ = [y; 0]: A's columns are each neuron's
    unit-weight current at the samples in their information metric (``chol``: C_s with
    W_s = C_s C_sᵀ), y the samples' currents in the same metric, ρ_p the ridge of
    :func:`neuron_speed_ridge` (it depends on σ_p) and ω(x) = Ã⁺ỹ. The Jacobian is Golub and
    Pereyra's: ∂r/∂x_k = P⊥ (∂Ã/∂x_k) ω − (Ã⁺)ᵀ (∂Ã/∂x_k)ᵀ r, P⊥ = I − ÃÃ⁺; each x_k moves one
    column of Ã (its neuron's), whose derivative is :func:`rbf_velocity_and_parameter_jacobian`
    at unit weight (and ∂√ρ_p/∂σ_p in the ridge row).

    Parameters
    ----------
    positions : ndarray, shape (n, 3)
        Sample positions (m).
    chol : ndarray, shape (n, 3, 3)
        C_s of the samples' information W_s = C_s C_sᵀ ((m/s)⁻¹).
    target : ndarray, shape (3 n,)
        C_sᵀ v̂_s stacked (the whitened currents).
    speed_scale_mps, weight_ridge : float
        The ridge's parameters (:func:`neuron_speed_ridge`).
    """

    def __init__(self, positions: np.ndarray, chol: np.ndarray, target: np.ndarray,
                 speed_scale_mps: float, weight_ridge: float) -> None:
        self.positions, self.chol, self.target = positions, chol, target
        self.speed_scale, self.weight_ridge = speed_scale_mps, weight_ridge

    def _ridge_root(self, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """√ρ_p and ∂√ρ_p/∂σ_p per neuron."""
        ridge = neuron_speed_ridge(widths, self.speed_scale, self.weight_ridge)
        root = np.sqrt(ridge)
        if self.speed_scale <= 0:
            return root, np.zeros_like(root)
        d_ridge = -4.0 / (np.e**2 * widths**5 * self.speed_scale**2)
        return root, np.divide(d_ridge, 2.0 * root, out=np.zeros_like(root), where=root > 0)

    def _solved(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A (3 n, P), ρ (P,) and ω(x) at the layout x."""
        layout = np.asarray(x, dtype=float).reshape(-1, 4)
        atoms = _whitened_atoms(self.positions, self.chol, layout[:, :3], layout[:, 3])
        ridge = neuron_speed_ridge(layout[:, 3], self.speed_scale, self.weight_ridge)
        return atoms, ridge, _projected_weights(atoms, self.target, ridge)

    def weights(self, x: np.ndarray) -> np.ndarray:
        """ω(x) (m²/s per neuron)."""
        return self._solved(x)[2]

    def residual(self, x: np.ndarray) -> np.ndarray:
        """r(x), shape (3 n + P,)."""
        atoms, ridge, omega = self._solved(x)
        return np.r_[atoms @ omega - self.target, np.sqrt(ridge) * omega]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂r/∂x, shape (3 n + P, 4 P), columns in the order of x ([c_x, c_y, c_z, σ] per
        neuron)."""
        layout = np.asarray(x, dtype=float).reshape(-1, 4)
        k = len(layout)
        unit = np.column_stack([np.ones(k), layout])
        _, jac = rbf_velocity_and_parameter_jacobian(self.positions, unit)  # (n, 3, 5k)
        whitened = np.einsum("sji,sjm->sim", self.chol, jac).reshape(-1, k, 5)
        root, d_root = self._ridge_root(layout[:, 3])
        system = np.vstack([whitened[:, :, 0], np.diag(root)])  # Ã
        rhs = np.r_[self.target, np.zeros(k)]  # ỹ
        u, s, vt = np.linalg.svd(system, full_matrices=False)
        keep = s > np.finfo(float).eps * max(system.shape) * s.max(initial=0.0)
        u, s, vt = u[:, keep], s[keep], vt[keep]
        omega = vt.T @ ((u.T @ rhs) / s)
        r = system @ omega - rhs
        ridge_rows = np.zeros((k, k, 4))
        ridge_rows[np.arange(k), np.arange(k), 3] = d_root
        d_columns = np.vstack([whitened[:, :, 1:].reshape(-1, 4 * k),
                               ridge_rows.reshape(k, 4 * k)])  # ∂(column j)/∂x_(j, m)
        owner = np.repeat(np.arange(k), 4)
        projected = (d_columns - u @ (u.T @ d_columns)) * omega[owner]
        pinv_t = (u / s) @ vt  # (Ã⁺)ᵀ
        return projected - pinv_t[:, owner] * (d_columns.T @ r)
