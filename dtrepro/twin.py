"""Digital twins: synchronisation and the virtual-real matching of eq (18)-(20).

A twin is the plant model of eq (1) with the twin parameter set Ξ^DT and the *estimated* flow; it
never sees the plant except through measurements (positions, heading, velocity) exchanged in the
first part of each window T_w and the thrust its AUV applied.

Matching (eq 18-20). φ_i = [m̂_i, d̂_i]: the twin's rigid-body mass (kg) and a drag factor that
scales the prior linear and quadratic damping of surge, sway and heave. Buoyancy B = ρ g ∇ stays
known (the hull volume does not change; at hover only m g − B is observable, so mass and buoyancy
cannot be matched together — PITFALLS); added mass is left at its prior (it acts only through
accelerations and is weakly identifiable from one-second windows). In the sync part of a window,
the twin's prediction of AUV i's motion is replayed from the measured state at the start of the
interval with the thrust the AUV applied; φ_i minimises

    V_ei = μ Σ_k ‖ê_i(t_k)‖² Δt + (φ_i − φ_i^prev)ᵀ Q (φ_i − φ_i^prev) + μ T_end ‖ê_i(t_end)‖²

where ê_i = p̂_i − p_i over the interval (eq 18 with the prior penalty read as a penalty on the
change of φ, so Q does not pull masses to zero). V_ei(e_i(t+T)) of eq (19), the value of what
follows, is carried by Q: the information accumulated over past windows; the optional end-error
weight T_end is 0 by default. The replay also frees the initial position (a nuisance term of the
noisy initial fix).
Levenberg-Marquardt with CasADi sensitivities; stop when |V_ei^n − V_ei^{n−1}| ≤ δ_Ve and
‖φ^{n+1} − φ^n‖ ≤ δ_φ (Table 1), plus a relative tolerance; φ stays within physical bounds.
Q (recursive least squares with forgetting) is reset when a window's estimate is inconsistent with
it (a changed vehicle): :meth:`DigitalTwin.match`.

:class:`DigitalTwin` is the swarm's twins as one object: Ξ^DT, φ, Q, their states and the
sync-part record they are matched on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Protocol

import casadi as ca
import numpy as np

from dtrepro.compiled import compiled_build
from dtrepro.dynamics import N_INPUT, N_STATE, N_THETA, THETA_INDEX, casadi_rk4_step
from dtrepro.flow import rbf_velocity_casadi

if TYPE_CHECKING:
    from dtrepro.config import MatchingConfig

MASS = THETA_INDEX["mass_kg"]


#: Matching settings the config does not expose (the values every result was produced with):
#: relative stop tolerance on φ, mass bounds relative to the prior mass, drag-factor bounds.
MATCHING_REL_TOL = 1e-4
MASS_BOUNDS_FACTOR = (0.3, 3.0)
DRAG_BOUNDS = (0.5, 2.0)


@dataclass(frozen=True)
class MatchingSettings:
    """Settings of eq (18)-(20); built from the config's ``matching`` section by
    :meth:`from_config` (no defaults of their own).

    Parameters
    ----------
    mu : μ, weight of the squared position error (per s).
    prior_weight_Q : base Q on the change of (mass (kg⁻²), drag factor).
    delta_Ve, delta_phi, rel_tol : stop tests |ΔV_ei| ≤ δ_Ve, ‖Δφ‖ ≤ δ_φ, max |Δφ_k/φ_k| ≤ rel_tol.
    max_iterations : Levenberg-Marquardt iterations per window.
    terminal_time_s : extra weight (s) on the interval's end error.
    forgetting : Q of the next window = forgetting · (Q + this window's information).
    change_sigma : |Δφ| in standard deviations that signals a changed vehicle.
    mass_bounds_factor : (lower, upper) mass relative to the prior mass.
    drag_bounds : (lower, upper) drag factor.
    """

    mu: float
    prior_weight_Q: tuple[float, float]
    delta_Ve: float
    delta_phi: float
    rel_tol: float
    max_iterations: int
    terminal_time_s: float
    forgetting: float
    change_sigma: float
    mass_bounds_factor: tuple[float, float]
    drag_bounds: tuple[float, float]

    @classmethod
    def from_config(cls, matching: MatchingConfig) -> MatchingSettings:
        """The settings of the ``matching`` section (Q = (Q_mass, Q_drag)); the stop tolerance
        and the bounds the config does not expose are :data:`MATCHING_REL_TOL`,
        :data:`MASS_BOUNDS_FACTOR` and :data:`DRAG_BOUNDS`."""
        return cls(
            mu=matching.mu,
            prior_weight_Q=(matching.prior_weight_Q_mass, matching.prior_weight_Q_drag),
            delta_Ve=matching.delta_Ve,
            delta_phi=matching.delta_phi,
            rel_tol=MATCHING_REL_TOL,
            max_iterations=matching.max_iterations,
            terminal_time_s=matching.terminal_time_s,
            forgetting=matching.forgetting,
            change_sigma=matching.change_sigma,
            mass_bounds_factor=MASS_BOUNDS_FACTOR,
            drag_bounds=DRAG_BOUNDS,
        )


PHI_NAMES = ("mass_kg", "drag_factor")
N_PHI = len(PHI_NAMES)
NFREE = 3 + N_PHI  # initial position (3) + φ
DAMPING = [THETA_INDEX[f"{kind}_damping_{d}"] for kind in ("linear", "quadratic") for d in "uvw"]


def apply_phi(prior_theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Twin parameters from the prior set and φ = [mass, drag factor] (N, nθ)."""
    theta = np.array(prior_theta, dtype=float)
    theta[:, MASS] = phi[:, 0]
    theta[:, DAMPING] = prior_theta[:, DAMPING] * phi[:, 1:2]
    return theta


@dataclass(frozen=True)
class MatchingStep:
    """Result of one matching step for all AUVs (arrays over AUVs)."""

    phi: np.ndarray  # (N, 2)
    information: np.ndarray  # (N, 2, 2) of this window alone
    cost_before: np.ndarray
    cost_after: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


@lru_cache(maxsize=8)
def replay_functions(n_steps: int, n_neurons: int) -> tuple[ca.Function, ca.Function]:
    """CasADi replay of the twin over ``n_steps`` held-thrust steps and its Jacobian.

    ``replay(x0[8], tau[4 x S], dt, theta[nθ], alpha[5P], phi[2]) -> positions[3 x S]`` with θ the
    prior set and φ applied as in :func:`apply_phi`; ``replay_jac`` also returns
    d positions / d [p0, φ]. The initial position is free (a nuisance of the noisy fix); the initial
    velocity is the measured one (freeing it too made the estimates noise-dominated). The replay
    includes the surface: the twin is the plant model, and a vehicle floating at the surface is
    explained by its buoyancy, which is what lets matching recover a surfaced vehicle's mass.
    """
    n_flow = 5 * n_neurons
    if n_neurons > 0:
        step = casadi_rk4_step(rbf_velocity_casadi, n_flow, surface=True)
    else:
        step = casadi_rk4_step(flow=None, n_flow_params=0, surface=True)
    # one held-thrust step with its forward sensitivity S = d x / d [p0, φ] (the derivative of the
    # discrete RK4 map, so the replayed Jacobian is exact); folded over the steps by mapaccum
    x = ca.SX.sym("x", N_STATE)
    sens = ca.SX.sym("S", N_STATE, NFREE)
    tau_k = ca.SX.sym("tau", N_INPUT)
    dt_s = ca.SX.sym("dt")
    theta_s = ca.SX.sym("theta", N_THETA)
    alpha_s = ca.SX.sym("alpha", n_flow)
    phi_s = ca.SX.sym("phi", N_PHI)
    entries = [theta_s[k] for k in range(N_THETA)]
    entries[MASS] = phi_s[0]
    for k in DAMPING:
        entries[k] = theta_s[k] * phi_s[1]
    x_next = step(x, tau_k, dt_s, ca.vertcat(*entries), alpha_s)
    sens_next = ca.mtimes(ca.jacobian(x_next, x), sens) + ca.horzcat(
        ca.SX.zeros(N_STATE, 3), ca.jacobian(x_next, phi_s)
    )
    aug = ca.Function(
        "replay_step", [x, sens, tau_k, dt_s, theta_s, alpha_s, phi_s], [x_next, sens_next]
    )
    fold = aug.mapaccum("replay_fold", n_steps, 2)
    x0 = ca.MX.sym("x0", N_STATE)
    tau = ca.MX.sym("tau", N_INPUT, n_steps)
    dt = ca.MX.sym("dt")
    theta = ca.MX.sym("theta", N_THETA)
    alpha = ca.MX.sym("alpha", n_flow)
    phi = ca.MX.sym("phi", N_PHI)
    s0 = ca.DM.zeros(N_STATE, NFREE)
    s0[0:3, 0:3] = ca.DM.eye(3)  # the free initial position
    xs, ss = fold(x0, s0, tau, dt, theta, alpha, phi)
    pos = xs[0:3, :]
    jac = ca.vertcat(*ca.horzsplit(ss[0:3, :], NFREE))  # rows (x, y, z) of step 1, step 2, ...
    replay = ca.Function("replay", [x0, tau, dt, theta, alpha, phi], [pos])
    replay_jac = ca.Function("replay_jac", [x0, tau, dt, theta, alpha, phi], [ca.vec(pos), jac])
    return replay, replay_jac


@lru_cache(maxsize=8)
def _compiled_replay_jacobian(n_steps: int, n_neurons: int, n_vehicles: int) -> ca.Function:
    """``replay_jac`` compiled to C once per machine (:mod:`dtrepro.compiled`), mapped over the
    AUVs (one library serves every swarm size)."""
    return compiled_build(_replay_jacobian, n_steps, n_neurons).map(n_vehicles)


def _replay_jacobian(n_steps: int, n_neurons: int) -> ca.Function:
    return replay_functions(n_steps, n_neurons)[1]


def match_parameters(
    x0_meas: np.ndarray,
    tau: np.ndarray,
    positions_meas: np.ndarray,
    dt: float,
    prior_theta: np.ndarray,
    phi_start: np.ndarray,
    flow_alpha: np.ndarray | None,
    settings: MatchingSettings,
    prior_weight: np.ndarray | None = None,
) -> MatchingStep:
    """One matching step (eq 18-20) for every AUV: φ minimising V_ei over one sync interval.

    Parameters
    ----------
    x0_meas : (N, 8) measured state at the start of the sync interval.
    tau : (S, N, 4) thrust applied by each AUV over the interval.
    positions_meas : (S, N, 3) measured positions after each step.
    prior_theta : (N, nθ) the twins' prior parameters (damping at the prior values).
    phi_start : (N, 2) current φ (the centre of the penalty).
    flow_alpha : (P, 5) estimated flow, or None.
    prior_weight : (N, 2, 2) Q per AUV; default diag(``settings.prior_weight_Q``).
    """
    s_steps, n, _ = tau.shape
    n_neurons = 0 if flow_alpha is None else flow_alpha.shape[0]
    alpha_vec = np.zeros(0) if flow_alpha is None else np.asarray(flow_alpha).reshape(-1)
    jac_map = _compiled_replay_jacobian(s_steps, n_neurons, n)
    theta = np.asarray(prior_theta, dtype=float)
    x0 = np.array(x0_meas, dtype=float)
    phi0 = np.array(phi_start, dtype=float)
    phi = phi0.copy()
    lower = np.stack(
        [
            settings.mass_bounds_factor[0] * prior_theta[:, MASS],
            np.full(n, settings.drag_bounds[0]),
        ],
        axis=1,
    )
    upper = np.stack(
        [
            settings.mass_bounds_factor[1] * prior_theta[:, MASS],
            np.full(n, settings.drag_bounds[1]),
        ],
        axis=1,
    )
    w = np.full(s_steps, settings.mu * dt)
    w[-1] += settings.mu * settings.terminal_time_s
    wrow = np.repeat(w, 3)  # vec(pos) is column-major: (x, y, z) of step 1, then step 2, ...
    target = np.transpose(positions_meas, (1, 0, 2)).reshape(n, 3 * s_steps)
    tau_h = np.transpose(tau, (2, 1, 0)).reshape(4, n * s_steps)  # map(): AUV blocks side by side
    alpha_h = np.tile(alpha_vec[:, None], (1, n))
    if prior_weight is None:
        q_prior = np.tile(np.diag(settings.prior_weight_Q)[None], (n, 1, 1))
    else:
        q_prior = np.asarray(prior_weight, dtype=float)

    def evaluate(x0_: np.ndarray, phi_: np.ndarray):
        pos, jac = jac_map(x0_.T, tau_h, dt, theta.T, alpha_h, phi_.T)
        pos = np.asarray(pos).T  # (N, 3S)
        jac = np.asarray(jac).reshape(3 * s_steps, n, NFREE).transpose(1, 0, 2)  # (N, 3S, NFREE)
        return pos - target, jac

    def cost(res: np.ndarray, phi_: np.ndarray) -> np.ndarray:
        d = phi_ - phi0
        return (res**2 * wrow).sum(axis=1) + np.einsum("ni,nij,nj->n", d, q_prior, d)

    res, jac = evaluate(x0, phi)
    v_before = cost(res, phi)
    v_prev = v_before.copy()
    iters = np.zeros(n, dtype=int)
    done = np.zeros(n, dtype=bool)
    damping = np.full(n, 1e-6)  # Levenberg-Marquardt, per AUV
    for it in range(settings.max_iterations):
        jw = jac * wrow[None, :, None]
        h = np.einsum("nri,nrj->nij", jw, jac)
        grad = np.einsum("nri,nr->ni", jw, res)
        h[:, 3:, 3:] += q_prior
        grad[:, 3:] += np.einsum("nij,nj->ni", q_prior, phi - phi0)
        diag = np.einsum("nii->ni", h)
        h = h + damping[:, None, None] * np.eye(NFREE)[None] * (1e-12 + diag)[:, :, None]
        step = -np.linalg.solve(h, grad[..., None])[..., 0]
        step[done] = 0.0
        x0_new = x0.copy()
        x0_new[:, 0:3] += step[:, 0:3]
        phi_new = np.clip(phi + step[:, 3:], lower, upper)
        res_new, jac_new = evaluate(x0_new, phi_new)
        v_new = cost(res_new, phi_new)
        better = (v_new <= v_prev) | done
        damping = np.where(better, np.maximum(damping / 3.0, 1e-9), damping * 10.0)
        dphi = np.linalg.norm(phi_new - phi, axis=1)
        rel = np.max(np.abs(phi_new - phi) / np.maximum(np.abs(phi), 1e-9), axis=1)
        x0 = np.where(better[:, None], x0_new, x0)
        phi = np.where(better[:, None], phi_new, phi)
        res = np.where(better[:, None], res_new, res)
        jac = np.where(better[:, None, None], jac_new, jac)
        dv = np.abs(v_prev - np.where(better, v_new, v_prev))
        v_prev = np.where(better, v_new, v_prev)
        iters = np.where(done, iters, it + 1)
        stop = (dv <= settings.delta_Ve) & (dphi <= settings.delta_phi) & (rel <= settings.rel_tol)
        done |= (stop & better) | (damping > 1e8)
        if done.all():
            break
    jw = jac * wrow[None, :, None]
    h = np.einsum("nri,nrj->nij", jw, jac)
    # information on φ from this window alone (Schur complement of the nuisance p0)
    h_pp = h[:, :3, :3] + 1e-12 * np.eye(3)[None]
    h_pf = h[:, :3, 3:]
    info = h[:, 3:, 3:] - np.einsum("npi,npj->nij", h_pf, np.linalg.solve(h_pp, h_pf))
    return MatchingStep(
        phi=phi,
        information=info,
        cost_before=v_before,
        cost_after=v_prev,
        iterations=iters,
        converged=done,
    )


@dataclass(frozen=True)
class SyncReport:
    """What the twins did at the end of one sync part (arrays over AUVs).

    mass_kg, drag_factor : φ after the window (the twins' Ξ^DT from now on);
    iterations, converged, change_detected : of the matching step (0 / False when it did not run).
    """

    mass_kg: np.ndarray
    drag_factor: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    change_detected: np.ndarray


class DigitalTwin:
    """The N AUVs' digital twins (one object, arrays over the vehicles so the loop stays batched).

    A twin is the model of eq (1) with its own parameter set Ξ^DT (the prior set with φ of
    eq (18)-(20) applied: :func:`apply_phi`), the *estimated* flow and its own state. It sees its
    AUV only through what the AUV measured and the thrust it applied in the sync part of each
    window T_w (:meth:`step` records them); at the end of the sync part :meth:`end_sync_part` runs
    the matching (:meth:`match`) and the filtered correction (:meth:`sync`). It owns the recursive
    matching information Q (recursive least squares with forgetting), φ and the prior set.

    Parameters
    ----------
    prior_theta : (N, nθ) the prior parameter set Ξ^DT (damping at its prior values).
    start_states : (N, 8) the twins' initial states (the AUVs' configured start).
    estimated_alpha : (P, 5) the estimated flow the twins live in.
    settings : matching settings (eq 18-20).
    dt_s : the loop's time step (s).
    sync_gain : share of the mean (measured − twin) state error taken at each sync.
    measurement_sigma_m : position noise (m) the change test scales its σ by.
    """

    def __init__(
        self,
        prior_theta: np.ndarray,
        start_states: np.ndarray,
        estimated_alpha: np.ndarray | None,
        settings: MatchingSettings,
        dt_s: float,
        sync_gain: float,
        measurement_sigma_m: float,
    ) -> None:
        self.prior_theta = np.array(prior_theta, dtype=float)
        self.theta = np.array(prior_theta, dtype=float)
        self.state = np.array(start_states, dtype=float)
        self.estimated_alpha = estimated_alpha
        self.settings = settings
        self.dt_s = dt_s
        self.sync_gain = sync_gain
        self.measurement_sigma_m = measurement_sigma_m
        n = self.prior_theta.shape[0]
        self.phi = np.stack([self.prior_theta[:, MASS], np.ones(n)], axis=1)
        self._base_q = np.tile(np.diag(settings.prior_weight_Q)[None], (n, 1, 1))
        self.information = self._base_q  # Q of the next window, (N, 2, 2)
        self._clear_window()

    def _clear_window(self) -> None:
        self._measured: list[np.ndarray] = []
        self._own: list[np.ndarray] = []
        self._applied: list[np.ndarray] = []

    def step(
        self,
        next_state: np.ndarray,
        measured: np.ndarray | None = None,
        applied_thrust: np.ndarray | None = None,
    ) -> None:
        """Advance to ``next_state`` (N, 8): the RK4 step of eq (1) with Ξ^DT and the estimated
        flow, integrated by the swarm model layer in the same batched call as the plants.

        In a sync part, ``measured`` (N, 8) is what the AUVs measured at the start of the step and
        ``applied_thrust`` (N, 4) what they applied over it; both are kept with the twins' own
        state for :meth:`end_sync_part`.
        """
        if measured is not None:
            self._measured.append(measured)
            self._own.append(self.state.copy())
            self._applied.append(applied_thrust)
        self.state = next_state

    def end_sync_part(self, matching: bool) -> SyncReport:
        """End of a sync part: matching (when on and the part has two samples or more), then the
        filtered correction; returns what was done."""
        measured = np.stack(self._measured)
        own = np.stack(self._own)
        n = self.state.shape[0]
        iterations, converged = np.zeros(n, dtype=int), np.zeros(n, dtype=bool)
        flagged = np.zeros(n, dtype=bool)
        if matching and len(self._applied) > 1:
            step, flagged = self.match(
                self._measured[0], np.stack(self._applied)[:-1], measured[1:, :, :3]
            )
            iterations, converged = step.iterations, step.converged
        report = SyncReport(
            mass_kg=self.theta[:, MASS].copy(),
            drag_factor=self.phi[:, 1].copy(),
            iterations=iterations,
            converged=converged,
            change_detected=flagged,
        )
        self.sync(measured, own)
        self._clear_window()
        return report

    def sync(self, measured: np.ndarray, own: np.ndarray) -> None:
        """The filtered correction x̂ ← x̂ + gain · mean_k (x_meas(t_k) − x̂(t_k)) over the sync
        part (yaw error wrapped to (−π, π]); ``measured``, ``own`` (S, N, 8)."""
        correction = (measured - own).mean(axis=0)
        correction[:, 3] = np.angle(np.exp(1j * correction[:, 3]))
        self.state = self.state + self.sync_gain * correction

    def match(
        self, start_measured: np.ndarray, thrust: np.ndarray, positions_measured: np.ndarray
    ) -> tuple[MatchingStep, np.ndarray]:
        """One window of eq (18)-(20) with recursive information and a change test.

        Pass 1 fits the window with the small base prior Q0 only to test for a change: a parameter
        whose pass-1 estimate is inconsistent with the accumulated one (|Δφ_k| > ``change_sigma``
        standard deviations) has changed, and its accumulated information is dropped. Pass 2
        solves with the (possibly reset) accumulated information as Q (recursive least squares);
        then Q ← forgetting · (Q + this window's information). Updates φ, Ξ^DT and Q; returns the
        pass-2 step and which AUVs were flagged as changed (N,).

        Parameters
        ----------
        start_measured : (N, 8) measured state at the start of the sync part.
        thrust : (S, N, 4) thrust the AUVs applied; positions_measured : (S, N, 3) after each step.
        """
        ms = self.settings
        q0 = self._base_q
        args = (
            start_measured,
            thrust,
            positions_measured,
            self.dt_s,
            self.prior_theta,
            self.phi,
            self.estimated_alpha,
            ms,
        )
        first = match_parameters(*args, prior_weight=q0)
        info = first.information + 1e-12 * np.eye(2)[None]
        # the cost weighs each sample by w = μ·Δt (not 1/σ²), so an estimate's variance is
        # σ_n² · w · (information)⁻¹
        w = ms.mu * self.dt_s
        q_acc = self.information
        var = w * (
            np.einsum("nii->ni", np.linalg.inv(info)) + np.einsum("nii->ni", np.linalg.inv(q_acc))
        )
        changed = np.abs(first.phi - self.phi) > ms.change_sigma * self.measurement_sigma_m * (
            np.sqrt(var)
        )  # (N, 2)
        keep = ~changed
        q_use = (
            q_acc * (keep[:, :, None] & keep[:, None, :])
            + q0 * changed[:, :, None] * np.eye(2)[None]
        )
        step = match_parameters(*args, prior_weight=q_use)
        new_q = ms.forgetting * (q_use + step.information)
        eye = np.eye(2)[None]
        self.information = np.maximum(new_q, q0) * eye + new_q * (1 - eye)
        self.phi = step.phi
        self.theta = apply_phi(self.prior_theta, self.phi)
        return step, changed.any(axis=1)


@lru_cache(maxsize=8)
def _compiled_twin_step(n_neurons: int, n_vehicles: int) -> ca.Function:
    """The RK4 step of eq (1) with the surface (the twin is the plant model) compiled once per
    machine and mapped over ``n_vehicles``."""
    return compiled_build(_twin_step, n_neurons).map(n_vehicles)


def _twin_step(n_neurons: int) -> ca.Function:
    if n_neurons > 0:
        return casadi_rk4_step(rbf_velocity_casadi, 5 * n_neurons, surface=True)
    return casadi_rk4_step(flow=None, n_flow_params=0, surface=True)


class OwnPosition(Protocol):
    """AUV i's own on-board copy of its twin: the p̂_i of eq (9) outside the sync part.

    Eq (9) writes p̂_i − p̂_j − γ_ij outside the sync part. The neighbours' twins p̂_j are the
    virtual swarm (:class:`DigitalTwin`, driven by the twins' policy τ̂*, which any AUV can
    evaluate from what was exchanged at the last sync). AUV i's own twin can also use what only
    AUV i knows on board: one class per ``comm.own_twin_input`` value (:data:`OWN_POSITIONS`),
    built by :func:`onboard_twins`.
    """

    def position(self, virtual_twin_state: np.ndarray) -> np.ndarray:
        """p̂_i (N, 3) as AUV i's controller uses it outside the sync part."""
        ...

    def step(
        self, theta: np.ndarray, measured: np.ndarray, applied_thrust: np.ndarray, in_sync: bool
    ) -> None:
        """Advance the copies over one step: ``theta`` (N, nθ) the twins' Ξ^DT in force over the
        step, ``measured`` (N, 8) what the AUVs measured at its start, ``applied_thrust`` (N, 4)
        the thrust they applied over it, ``in_sync`` whether it is in a sync part."""
        ...

    def end_sync_part(self) -> None:
        """The end of a sync part (the copy's correction towards the measurements)."""
        ...


class TwinPolicyPosition:
    """``twin_policy``: p̂_i is the virtual twin itself (nothing on board is used)."""

    def __init__(self, start_states, estimated_alpha, dt_s: float, sync_gain: float) -> None:
        pass

    def position(self, virtual_twin_state: np.ndarray) -> np.ndarray:
        """The virtual twin's position (N, 3)."""
        return virtual_twin_state[:, :3]

    def step(self, theta, measured, applied_thrust, in_sync: bool) -> None:
        """Nothing to advance: the virtual twin moves in :class:`DigitalTwin`."""

    def end_sync_part(self) -> None:
        """Nothing to correct."""


class _CorrectedCopy:
    """An on-board copy of the twin's state propagated by :meth:`_advance`; over each sync part
    its error to the measurements is recorded, and at the end of the sync part it takes the same
    filtered correction as the virtual twin (:meth:`DigitalTwin.sync`, gain ``sync_gain``).

    Parameters
    ----------
    start_states : (N, 8) the AUVs' configured start.
    estimated_alpha : (P, 5) the estimated flow, or None.
    dt_s : the loop's time step (s).
    sync_gain : share of the mean (measured − copy) state error taken at each sync.
    """

    def __init__(
        self,
        start_states: np.ndarray,
        estimated_alpha: np.ndarray | None,
        dt_s: float,
        sync_gain: float,
    ) -> None:
        self.state = np.array(start_states, dtype=float)
        self.dt_s = dt_s
        self.sync_gain = sync_gain
        self._measured: list[np.ndarray] = []
        self._own: list[np.ndarray] = []

    def position(self, virtual_twin_state: np.ndarray) -> np.ndarray:
        """The copy's position (N, 3)."""
        return self.state[:, :3]

    def step(
        self, theta: np.ndarray, measured: np.ndarray, applied_thrust: np.ndarray, in_sync: bool
    ) -> None:
        """See :meth:`OwnPosition.step`."""
        if in_sync:
            self._measured.append(measured)
            self._own.append(self.state.copy())
        self.state = self._advance(theta, measured, applied_thrust)

    def _advance(self, theta, measured, applied_thrust) -> np.ndarray:
        raise NotImplementedError

    def end_sync_part(self) -> None:
        """The filtered correction towards the sync part's measurements (as
        :meth:`DigitalTwin.sync`)."""
        if not self._measured:
            return
        correction = (np.stack(self._measured) - np.stack(self._own)).mean(axis=0)
        correction[:, 3] = np.angle(np.exp(1j * correction[:, 3]))
        self.state = self.state + self.sync_gain * correction
        self._measured, self._own = [], []


class AppliedThrustPosition(_CorrectedCopy):
    """``applied_thrust``: the twin's model (eq 1 with Ξ^DT after matching, the *estimated* flow,
    the surface) integrated with the thrust AUV i actually applied."""

    def __init__(self, start_states, estimated_alpha, dt_s: float, sync_gain: float) -> None:
        super().__init__(start_states, estimated_alpha, dt_s, sync_gain)
        from dtrepro.compiled import BufferedFunction

        n = self.state.shape[0]
        alpha = np.zeros((0, 5)) if estimated_alpha is None else np.asarray(estimated_alpha)
        self._step_fn = BufferedFunction(_compiled_twin_step(alpha.shape[0], n))
        self._step_fn.bind("flow_params", np.tile(alpha.reshape(-1, 1), (1, n)))
        self._step_fn.bind("dt", dt_s)

    def _advance(self, theta, measured, applied_thrust) -> np.ndarray:
        (nxt,) = self._step_fn(x=self.state.T, tau=applied_thrust.T, theta=theta.T)
        return nxt.T


class MeasuredVelocityPosition(_CorrectedCopy):
    """``measured_velocity``: the kinematics of eq (1), ṗ = J(ψ) ν, integrated with AUV i's
    measured yaw and body velocity (DVL / IMU; no model and no flow estimate)."""

    def _advance(self, theta, measured, applied_thrust) -> np.ndarray:
        psi, u, v, w = measured[:, 3], measured[:, 4], measured[:, 5], measured[:, 6]
        c, s = np.cos(psi), np.sin(psi)  # ṗ = J(ψ) ν (eq 1's kinematics)
        state = self.state.copy()
        state[:, 0] += self.dt_s * (c * u - s * v)
        state[:, 1] += self.dt_s * (s * u + c * v)
        state[:, 2] += self.dt_s * w
        state[:, 3:] = measured[:, 3:]
        return state


#: every ``comm.own_twin_input`` value and the :class:`OwnPosition` that implements it
OWN_POSITIONS: dict[str, type] = {
    "twin_policy": TwinPolicyPosition,
    "applied_thrust": AppliedThrustPosition,
    "measured_velocity": MeasuredVelocityPosition,
}
#: What AUV i's on-board copy of its own twin integrates between syncs (``comm.own_twin_input``).
OWN_TWIN_INPUTS = tuple(OWN_POSITIONS)


def onboard_twins(
    mode: str,
    start_states: np.ndarray,
    estimated_alpha: np.ndarray | None,
    dt_s: float,
    sync_gain: float,
) -> OwnPosition:
    """The :class:`OwnPosition` of ``mode`` (``comm.own_twin_input``, one of
    :data:`OWN_TWIN_INPUTS`) from the AUVs' start (N, 8), the estimated flow (P, 5) or None, the
    loop's step (s) and the sync gain."""
    if mode not in OWN_POSITIONS:
        raise ValueError(f"own twin input must be one of {OWN_TWIN_INPUTS}, not {mode!r}")
    return OWN_POSITIONS[mode](start_states, estimated_alpha, dt_s, sync_gain)


