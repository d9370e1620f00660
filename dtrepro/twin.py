"""Digital twins: synchronisation and the virtual-real matching of eq (18)-(20).

A twin is the plant model of eq (1) with the twin parameter set Ξ^DT and the *estimated* flow; it
never sees the plant except through measurements (positions, heading, velocity) exchanged in the
first part of each window T_w and the thrust its AUV applied.

Matching (eq 18-20). φ_i = the twin's rigid-body mass m̂_i (buoyancy B = ρ g ∇ stays known: the
hull volume does not change, and at hover only m g − B is observable, so mass and buoyancy cannot
be matched together — PITFALLS). In the sync part of a window, the twin's prediction of AUV i's
motion is replayed from the measured state at the start of the interval with the thrust the AUV
applied; φ_i minimises

    V_ei = μ Σ_k ‖ê_i(t_k)‖² Δt + (φ_i − φ_i^prev)ᵀ Q (φ_i − φ_i^prev) + μ T_rest ‖ê_i(t_end)‖²

where ê_i = p̂_i − p_i over the interval (eq 18 with the prior penalty read as a penalty on the
change of φ, so Q does not pull masses to zero) and the last term stands for V_ei(e_i(t+T)) of
eq (19): the error at the end of the interval persisting over the rest of the window. The replay
also frees the initial position (a nuisance term of the noisy initial fix).
Gauss-Newton with CasADi sensitivities; stop when |V_ei^n − V_ei^{n−1}| ≤ δ_Ve and
|φ^{n+1} − φ^n| ≤ δ_φ (Table 1), plus a relative tolerance; masses stay within physical bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from dtrepro.dynamics import N_INPUT, N_STATE, N_THETA, THETA_INDEX, casadi_rk4_step
from dtrepro.flow import rbf_velocity_casadi

MASS = THETA_INDEX["mass_kg"]
NFREE = 4  # initial position (3) + mass


@dataclass(frozen=True)
class MatchingSettings:
    mu: float = 1.0
    prior_weight_Q: float = 1e-5
    delta_Ve: float = 0.5
    delta_phi: float = 0.6
    rel_tol: float = 1e-4
    max_iterations: int = 20
    terminal_time_s: float = 1.0
    forgetting: float = 0.8
    change_sigma: float = 4.0
    mass_bounds_factor: tuple[float, float] = (0.3, 3.0)


@dataclass(frozen=True)
class MatchingStep:
    """Result of one matching step for all AUVs (arrays over AUVs)."""

    mass_kg: np.ndarray
    information: np.ndarray
    cost_before: np.ndarray
    cost_after: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


@lru_cache(maxsize=8)
def replay_functions(n_steps: int, n_neurons: int) -> tuple[ca.Function, ca.Function]:
    """CasADi replay of the twin over ``n_steps`` held-thrust steps and its Jacobian.

    ``replay(x0[8], tau[4 x S], dt, theta[nθ], alpha[5P]) -> positions[3 x S]`` (after each step).
    The replay includes the surface (the twin is the plant model: a vehicle floating at the surface
    is explained by its buoyancy, which is what lets matching recover a surfaced vehicle's mass)
    and ``replay_jac(...) -> (positions, d positions / d [p0, m])`` with the 4 free inputs: the
    initial position (3, a nuisance of the noisy initial fix) and the mass; the initial velocity
    is the measured one (freeing it too made the mass estimate noise-dominated).
    """
    n_flow = 5 * n_neurons
    if n_neurons > 0:
        step = casadi_rk4_step(rbf_velocity_casadi, n_flow, surface=True)
    else:
        step = casadi_rk4_step(None, 0, surface=True)
    x0 = ca.SX.sym("x0", N_STATE)
    tau = ca.SX.sym("tau", N_INPUT, n_steps)
    dt = ca.SX.sym("dt")
    theta = ca.SX.sym("theta", N_THETA)
    alpha = ca.SX.sym("alpha", n_flow)
    x = x0
    cols = []
    for k in range(n_steps):
        x = step(x, tau[:, k], dt, theta, alpha)
        cols.append(x[0:3])
    pos = ca.horzcat(*cols)
    free = ca.vertcat(x0[0:3], theta[MASS])
    jac = ca.jacobian(ca.vec(pos), free)
    replay = ca.Function("replay", [x0, tau, dt, theta, alpha], [pos])
    replay_jac = ca.Function("replay_jac", [x0, tau, dt, theta, alpha], [ca.vec(pos), jac])
    return replay, replay_jac


def match_mass(
    x0_meas: np.ndarray,
    tau: np.ndarray,
    positions_meas: np.ndarray,
    dt: float,
    twin_theta: np.ndarray,
    flow_alpha: np.ndarray | None,
    settings: MatchingSettings,
    prior_mass_kg: np.ndarray,
    prior_weight: np.ndarray | None = None,
) -> MatchingStep:
    """One matching step (eq 18-20) for every AUV.

    Parameters
    ----------
    x0_meas : (N, 8) measured state at the start of the sync interval.
    tau : (S, N, 4) thrust applied by each AUV over the interval.
    positions_meas : (S, N, 3) measured positions after each step.
    twin_theta : (N, nθ) the twins' current parameters (mass is the start value).
    flow_alpha : (P, 5) estimated flow, or None.
    prior_mass_kg : (N,) the masses before this step (the penalty's centre).
    prior_weight : (N,) Q per AUV (kg⁻²); default ``settings.prior_weight_Q``. The simulator passes
        the information accumulated over past windows (recursive least squares with forgetting).
    """
    s_steps, n, _ = tau.shape
    n_neurons = 0 if flow_alpha is None else flow_alpha.shape[0]
    alpha_vec = np.zeros(0) if flow_alpha is None else np.asarray(flow_alpha).reshape(-1)
    _, replay_jac = replay_functions(s_steps, n_neurons)
    jac_map = replay_jac.map(n)
    theta = np.array(twin_theta, dtype=float)
    x0 = np.array(x0_meas, dtype=float)
    lo, hi = settings.mass_bounds_factor
    m_lo, m_hi = lo * prior_mass_kg, hi * prior_mass_kg
    w = np.full(s_steps, settings.mu * dt)
    w[-1] += settings.mu * settings.terminal_time_s
    wrow = np.repeat(w, 3)  # vec(pos) is column-major: (x,y,z) of step 0, then step 1, ...
    # per AUV, vec(pos (3, S)) column-major = [x_1, y_1, z_1, x_2, ...]
    target = np.transpose(positions_meas, (1, 0, 2)).reshape(n, 3 * s_steps)
    # map() stacks the AUVs' inputs side by side: tau blocks (4, S) per AUV
    tau_h = np.transpose(tau, (2, 1, 0)).reshape(4, n * s_steps)
    alpha_h = np.tile(alpha_vec[:, None], (1, n))

    def evaluate(x0_: np.ndarray, th: np.ndarray):
        pos, jac = jac_map(x0_.T, tau_h, dt, th.T, alpha_h)
        pos = np.asarray(pos).T  # (N, 3S)
        jac = np.asarray(jac).reshape(3 * s_steps, n, NFREE).transpose(1, 0, 2)  # (N, 3S, 4)
        return pos - target, jac

    q_prior = np.full(n, settings.prior_weight_Q) if prior_weight is None else np.asarray(prior_weight)

    def cost(res: np.ndarray, m: np.ndarray) -> np.ndarray:
        return (res**2 * wrow).sum(axis=1) + q_prior * (m - prior_mass_kg) ** 2

    res, jac = evaluate(x0, theta)
    v_before = cost(res, theta[:, MASS])
    v_prev = v_before.copy()
    iters = np.zeros(n, dtype=int)
    done = np.zeros(n, dtype=bool)
    damping = np.full(n, 1e-6)  # Levenberg-Marquardt, per AUV
    for it in range(settings.max_iterations):
        jw = jac * wrow[None, :, None]
        h = np.einsum("nri,nrj->nij", jw, jac)
        grad = np.einsum("nri,nr->ni", jw, res)
        h[:, 3, 3] += q_prior
        grad[:, 3] += q_prior * (theta[:, MASS] - prior_mass_kg)
        diag = np.einsum("nii->ni", h)
        h = h + damping[:, None, None] * np.eye(NFREE)[None] * (1e-12 + diag)[:, :, None]
        step = -np.linalg.solve(h, grad[..., None])[..., 0]
        step[done] = 0.0
        x0_new = x0.copy()
        x0_new[:, 0:3] += step[:, 0:3]
        th_new = theta.copy()
        th_new[:, MASS] = np.clip(theta[:, MASS] + step[:, 3], m_lo, m_hi)
        res_new, jac_new = evaluate(x0_new, th_new)
        v_new = cost(res_new, th_new[:, MASS])
        better = (v_new <= v_prev) | done
        damping = np.where(better, np.maximum(damping / 3.0, 1e-9), damping * 10.0)
        dphi = np.abs(th_new[:, MASS] - theta[:, MASS])
        x0 = np.where(better[:, None], x0_new, x0)
        theta = np.where(better[:, None], th_new, theta)
        res = np.where(better[:, None], res_new, res)
        jac = np.where(better[:, None, None], jac_new, jac)
        dv = np.abs(v_prev - np.where(better, v_new, v_prev))
        v_prev = np.where(better, v_new, v_prev)
        iters = np.where(done, iters, it + 1)
        stop = (dv <= settings.delta_Ve) & (dphi <= settings.delta_phi)
        stop &= dphi <= settings.rel_tol * np.maximum(theta[:, MASS], 1e-9)
        done |= (stop & better) | (damping > 1e8)
        if done.all():
            break
    jw = jac * wrow[None, :, None]
    h = np.einsum("nri,nrj->nij", jw, jac)
    # information on the mass from this window alone (Schur complement of the nuisance p0)
    h_pp = h[:, :3, :3] + 1e-12 * np.eye(3)[None]
    h_pm = h[:, :3, 3]
    info = h[:, 3, 3] - np.einsum("ni,ni->n", h_pm, np.linalg.solve(h_pp, h_pm[..., None])[..., 0])
    return MatchingStep(
        mass_kg=theta[:, MASS].copy(),
        information=np.maximum(info, 0.0),
        cost_before=v_before,
        cost_after=v_prev,
        iterations=iters,
        converged=done,
    )
