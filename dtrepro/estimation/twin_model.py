"""The CasADi side of the estimator: the twin's eq (1) model replayed over a survey log with a
symbolic current (RK4 with forward sensitivities, folded over the steps, mapped over the
vehicles; VM or cached C), the constant-current segment replays of the local currents, and eq
(3) with its parameter Jacobian. The only module of the estimator that imports CasADi.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from dtrepro import dynamics as dyn
from dtrepro.compiled import compiled_build
from dtrepro.estimation.sampling import SampleSchedule
from dtrepro.flow import rbf_velocity_casadi
from dtrepro.survey import SurveyLog

_FlowExpr = Callable[[Any, Any], Any]


def _constant_flow(p: Any, v0: Any) -> Any:
    return v0


_FLOWS: dict[str, _FlowExpr] = {"rbf": rbf_velocity_casadi, "constant": _constant_flow}


@lru_cache(maxsize=16)
def _augmented_rhs(
    flow_kind: str,
    n_params: int,
    sens_index: tuple[int, ...] | None,
    start_sensitivity: bool,
) -> ca.Function:
    """Eq (1) ẋ with a symbolic current, and (with ``sens_index``) its variational equation
    Ṡ = (∂ẋ/∂x) S + ∂ẋ/∂(params[sens_index]) [+ 3 zero columns for the start position]."""
    flow = _FLOWS[flow_kind]
    x = ca.SX.sym("x", dyn.N_STATE)
    tau = ca.SX.sym("tau", dyn.N_INPUT)
    theta = ca.SX.sym("theta", dyn.N_THETA)
    a = ca.SX.sym("a", n_params)
    xdot = dyn.casadi_rhs_with_flow(x, tau, theta, flow, a, surface=False)
    if sens_index is None:
        return ca.Function("f", [x, tau, theta, a], [xdot])
    n_sens = len(sens_index) + (3 if start_sensitivity else 0)
    sens = ca.SX.sym("S", dyn.N_STATE, n_sens)
    d_params = ca.jacobian(xdot, ca.vertcat(*[a[k] for k in sens_index]))
    if start_sensitivity:
        d_params = ca.horzcat(d_params, ca.SX.zeros(dyn.N_STATE, 3))
    sdot = ca.mtimes(ca.jacobian(xdot, x), sens) + d_params
    return ca.Function("f_aug", [x, sens, tau, theta, a], [xdot, sdot])


def _heading_rk4_step(f: ca.Function, dt: float, n_params: int,
                      n_sens: int | None) -> ca.Function:
    """One RK4 step of ``f`` with the heading re-anchored to the measured yaw.

    ψ is an input, so its sensitivity restarts at zero. Without ``n_sens``:
    ``step(x, tau, psi, theta, a) -> x⁺``; with it (``f`` the augmented right-hand side):
    ``step(x, S, tau, psi, theta, a) -> (x⁺, S⁺)``.
    """
    xs = ca.MX.sym("x", dyn.N_STATE)
    psi = ca.MX.sym("psi")
    tau_m = ca.MX.sym("tau", dyn.N_INPUT)
    theta_m = ca.MX.sym("theta", dyn.N_THETA)
    a_m = ca.MX.sym("a", n_params)
    x0 = ca.vertcat(xs[0:3], psi, xs[4:8])
    if n_sens is not None:
        ss = ca.MX.sym("S", dyn.N_STATE, n_sens)
        s0 = ca.vertcat(ss[0:3, :], ca.MX.zeros(1, n_sens), ss[4:8, :])
        k1, l1 = f(x0, s0, tau_m, theta_m, a_m)
        k2, l2 = f(x0 + 0.5 * dt * k1, s0 + 0.5 * dt * l1, tau_m, theta_m, a_m)
        k3, l3 = f(x0 + 0.5 * dt * k2, s0 + 0.5 * dt * l2, tau_m, theta_m, a_m)
        k4, l4 = f(x0 + dt * k3, s0 + dt * l3, tau_m, theta_m, a_m)
        return ca.Function(
            "step", [xs, ss, tau_m, psi, theta_m, a_m],
            [x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4),
             s0 + (dt / 6.0) * (l1 + 2 * l2 + 2 * l3 + l4)])
    k1 = f(x0, tau_m, theta_m, a_m)
    k2 = f(x0 + 0.5 * dt * k1, tau_m, theta_m, a_m)
    k3 = f(x0 + 0.5 * dt * k2, tau_m, theta_m, a_m)
    k4 = f(x0 + dt * k3, tau_m, theta_m, a_m)
    return ca.Function("step", [xs, tau_m, psi, theta_m, a_m],
                       [x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)])


def _anchored_rk4_step(flow_kind: str, n_params: int, dt: float,
                       sens_index: tuple[int, ...] | None,
                       start_sensitivity: bool) -> ca.Function:
    """One RK4 step of eq (1) with the current taken along the measured track.

    Like :func:`_heading_rk4_step` (heading re-anchored to the measured yaw ψ_k), and the
    current's lookup position re-anchored to the measured position p_k: within the step the
    current is v^c(p_k + (p − p(t_k)); α), i.e. at the measured position moved by the model's own
    displacement during the step (eq 4's 𝒫(p_i(t), α) at the actual p_i(t); with noise-free data
    and the plant's model this is the plant's RK4 step exactly). The model's position still
    integrates its own velocity; only the current's argument is anchored, so α no longer feeds
    back through the predicted path into the current it sees.

    Without ``sens_index``: ``step(x, tau, psi, p_meas, theta, a) -> x⁺``; with it:
    ``step(x, S, tau, psi, p_meas, theta, a) -> (x⁺, S⁺)``, S⁺ = (∂x⁺/∂x) S + ∂x⁺/∂a_sel
    [+ 3 zero columns for the start position], the exact derivative of the step map.
    """
    flow = _FLOWS[flow_kind]
    x = ca.SX.sym("x", dyn.N_STATE)
    tau = ca.SX.sym("tau", dyn.N_INPUT)
    psi = ca.SX.sym("psi")
    p_meas = ca.SX.sym("p_meas", 3)
    theta = ca.SX.sym("theta", dyn.N_THETA)
    a = ca.SX.sym("a", n_params)
    x0 = ca.vertcat(x[0:3], psi, x[4:8])
    offset = p_meas - x[0:3]

    def f(state: ca.SX) -> ca.SX:
        return dyn.casadi_rhs_with_flow(state, tau, theta, flow, a, surface=False,
                                        lookup_offset=offset)

    k1 = f(x0)
    k2 = f(x0 + 0.5 * dt * k1)
    k3 = f(x0 + 0.5 * dt * k2)
    k4 = f(x0 + dt * k3)
    x_next = x0 + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    if sens_index is None:
        return ca.Function("step", [x, tau, psi, p_meas, theta, a], [x_next])
    n_a = len(sens_index)
    n_sens = n_a + (3 if start_sensitivity else 0)
    sens = ca.SX.sym("S", dyn.N_STATE, n_sens)
    a_sel = ca.vertcat(*[a[k] for k in sens_index])
    d_params = ca.jacobian(x_next, a_sel) if n_a else ca.SX.zeros(dyn.N_STATE, 0)
    if start_sensitivity:
        d_params = ca.horzcat(d_params, ca.SX.zeros(dyn.N_STATE, 3))
    s_next = ca.mtimes(ca.jacobian(x_next, x), sens) + d_params
    return ca.Function("step", [x, sens, tau, psi, p_meas, theta, a], [x_next, s_next])


@lru_cache(maxsize=16)
def _trajectory_function(backend: str, **graph_args: Any) -> ca.Function:
    """:func:`_trajectory_graph` of ``graph_args`` (its arguments, by name), in CasADi's VM
    (``backend="vm"``) or as cached C ("jit"); the graph's arguments reach the backend in the
    order of its signature (that tuple is part of the compiled library's key)."""
    ordered = tuple(graph_args[name] for name in inspect.signature(_trajectory_graph).parameters)
    return BACKENDS[backend](_trajectory_graph, *ordered)


def _virtual_machine(build: Callable[..., ca.Function], *args: Any) -> ca.Function:
    """"vm": the graph evaluated by CasADi's virtual machine."""
    return build(*args)


# ``backend``: (builder, *its arguments) -> the Function evaluated by the VM or cached C
BACKENDS: dict[str, Callable[..., ca.Function]] = {
    "vm": _virtual_machine,
    "jit": compiled_build,
}


def _trajectory_graph(
    flow_kind: str,
    n_params: int,
    sens_index: tuple[int, ...] | None,
    start_sensitivity: bool,
    n_vehicles: int,
    n_steps: int,
    dt: float,
    steps: tuple[int, ...],
    current_at: str,
) -> ca.Function:
    """CasADi Function ``(params, x0 (8,N), tau (4,KN), psi (1,KN), theta (nθ,KN))`` ->
    positions (3, N·n_s) at the sampled steps [and sensitivities (3, N·n_s·n_S)].

    ``current_at="measured"`` (:func:`_anchored_rk4_step`) adds the input ``p_meas (3,KN)``
    after ``psi``: the measured positions at the start of every step.

    Per-step inputs are vehicle-major (vehicle i, step k at column i K + k). With ``sens_index``
    the forward sensitivity S = ∂x/∂(params[sens_index], p_i(t^0)) of every vehicle (n_S =
    len(sens_index) [+ 3 for its own start position]) is folded along with the state.
    """
    n_th = dyn.N_THETA
    with_sensitivity = sens_index is not None
    f = _augmented_rhs(flow_kind, n_params, sens_index, start_sensitivity)
    n_a = len(sens_index) if with_sensitivity else 0
    n_sens = n_a + (3 if start_sensitivity else 0) if with_sensitivity else None

    # two levels of nested unrolled loops build fastest (CasADi's default base 10 nests more)
    fold_options = {"base": max(10, int(np.ceil(np.sqrt(n_steps))))}
    measured = current_at == "measured"
    if measured:
        step = _anchored_rk4_step(flow_kind, n_params, dt, sens_index, start_sensitivity)
    else:
        step = _heading_rk4_step(f, dt, n_params, n_sens)
    fold = step.mapaccum("fold", n_steps, 2 if with_sensitivity else 1, fold_options)
    swarm = fold.map(n_vehicles)

    params = ca.MX.sym("params", n_params)
    x_init = ca.MX.sym("x0", dyn.N_STATE, n_vehicles)
    taus = ca.MX.sym("tau", dyn.N_INPUT, n_steps * n_vehicles)
    psis = ca.MX.sym("psi", 1, n_steps * n_vehicles)
    pms = [ca.MX.sym("p_meas", 3, n_steps * n_vehicles)] if measured else []
    thetas = ca.MX.sym("theta", n_th, n_steps * n_vehicles)
    a_rep = ca.repmat(params, 1, n_steps * n_vehicles)
    # the state after step k (time t_{k+1}) of vehicle i is column i K + k
    steps_arr = np.asarray(steps, dtype=int)
    cols = (np.arange(n_vehicles)[:, None] * n_steps + (steps_arr - 1)[None, :]).ravel()
    if with_sensitivity:
        s_single = np.zeros((dyn.N_STATE, n_sens))
        if start_sensitivity:
            s_single[0:3, n_a:] = np.eye(3)
        s_init = ca.DM(np.tile(s_single, (1, n_vehicles)))
        x_all, s_all = swarm(x_init, s_init, taus, psis, *pms, thetas, a_rep)
        s_cols = (cols[:, None] * n_sens + np.arange(n_sens)[None, :]).ravel()
        outputs = [x_all[0:3, cols.tolist()], s_all[0:3, s_cols.tolist()]]
    else:
        x_all = swarm(x_init, taus, psis, *pms, thetas, a_rep)
        outputs = [x_all[0:3, cols.tolist()]]
    return ca.Function("trajectory", [params, x_init, taus, psis, *pms, thetas], outputs)


class _TwinModel:
    """The twin's eq (1) model on a survey log: positions at the sampled steps (and their
    sensitivities to the free flow parameters and to each vehicle's start position)."""

    def __init__(self, log: SurveyLog, twin_theta: np.ndarray, schedule: SampleSchedule,
                 flow_kind: str, n_params: int, sens_index: tuple[int, ...],
                 start_sensitivity: bool, backend: str, current_at: str) -> None:
        n, k = log.n_vehicles, log.n_steps
        theta = np.asarray(twin_theta, dtype=float)
        theta = np.broadcast_to(theta, (n, dyn.N_THETA)) if theta.ndim == 1 else theta
        if theta.shape != (n, dyn.N_THETA):
            raise ValueError(f"twin_theta must have shape ({n}, {dyn.N_THETA})")
        x0 = np.zeros((dyn.N_STATE, n))
        x0[0:3] = log.position_meas[0].T
        x0[3] = log.yaw_meas[0]
        x0[4:8] = log.initial_velocity.T
        self._x0 = x0
        self._data = [
            np.transpose(log.tau_applied, (2, 1, 0)).reshape(dyn.N_INPUT, n * k),
            log.yaw_meas[:-1].T.reshape(1, n * k),
            np.repeat(theta.T, k, axis=1),
        ]
        if current_at == "measured" and flow_kind != "constant":
            # measured positions at the start of every step, vehicle-major like the others
            p_meas = np.transpose(log.position_meas[:-1], (2, 1, 0)).reshape(3, n * k)
            self._data.insert(2, np.ascontiguousarray(p_meas))
        else:
            current_at = "model"  # a constant current does not depend on the position
        self.steps = schedule.steps
        self.step_slot = np.full(k + 1, -1, dtype=int)
        self.step_slot[self.steps] = np.arange(self.steps.size)
        problem = {"flow_kind": flow_kind, "n_params": n_params, "n_vehicles": n, "n_steps": k,
                   "dt": float(log.dt), "steps": tuple(int(s) for s in self.steps),
                   "current_at": current_at, "backend": backend}
        # positions only (p̄, backtracking trials)
        self._f = _trajectory_function(sens_index=None, start_sensitivity=False, **problem)
        # positions and sensitivities, built on first use
        self._fs_args = {"sens_index": sens_index, "start_sensitivity": start_sensitivity,
                         **problem}
        self.n_vehicles = n
        self.n_sens = len(sens_index) + (3 if start_sensitivity else 0)

    def _start(self, start_offset: np.ndarray | None) -> np.ndarray:
        if start_offset is None:
            return self._x0
        x0 = self._x0.copy()
        x0[0:3] += start_offset.T
        return x0

    def positions(self, params: np.ndarray, start_offset: np.ndarray | None = None
                  ) -> np.ndarray:
        """Model positions (N, n_s, 3) at the sampled steps."""
        out = np.asarray(self._f(params, self._start(start_offset), *self._data))
        return out.T.reshape(self.n_vehicles, self.steps.size, 3)

    def positions_and_sensitivities(self, params: np.ndarray,
                                    start_offset: np.ndarray | None = None
                                    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, n_s, 3) and their sensitivities (N, n_s, 3, n_S)."""
        fs = _trajectory_function(**self._fs_args)
        pos, sens = fs(params, self._start(start_offset), *self._data)
        pos = np.asarray(pos).T.reshape(self.n_vehicles, self.steps.size, 3)
        sens = np.asarray(sens).reshape(3, self.n_vehicles, self.steps.size, self.n_sens)
        return pos, np.transpose(sens, (1, 2, 0, 3))


def _slot_schedule(schedule: SampleSchedule, step_slot: np.ndarray) -> SampleSchedule:
    """The same schedule with step indices replaced by slots in the model output."""
    return SampleSchedule(step_slot[schedule.window_end_steps],
                          step_slot[schedule.absolute_steps],
                          step_slot[schedule.relative_steps], schedule.pairs)


@lru_cache(maxsize=8)
def _segment_function(n_steps: int, dt: float, n_segments: int) -> ca.Function:
    """:func:`_segment_graph` as cached C, mapped over ``n_segments`` segments."""
    return compiled_build(_segment_graph, n_steps, dt).map(n_segments)


def _segment_graph(n_steps: int, dt: float) -> ca.Function:
    """``(z (9, n), tau (4, n L), psi (1, n L), theta (nθ, n L))`` -> positions (3 (L+1), n) and
    their Jacobian (3 (L+1), 9 n) for n segments of L steps of the twin model (eq 1) under a
    constant current; z = [v^c (3); p(t_0) (3); body velocity u, v, w at t_0 (3)]."""
    f = _augmented_rhs("constant", 3, sens_index=None, start_sensitivity=False)
    step = _heading_rk4_step(f, dt, 3, n_sens=None)
    fold = step.mapaccum("fold", n_steps, 1, {"base": max(10, int(np.ceil(np.sqrt(n_steps))))})
    z = ca.MX.sym("z", 9)
    taus = ca.MX.sym("tau", dyn.N_INPUT, n_steps)
    psis = ca.MX.sym("psi", 1, n_steps)
    thetas = ca.MX.sym("theta", dyn.N_THETA, n_steps)
    x0 = ca.vertcat(z[3:6], psis[0], z[6:9], 0.0)
    x_all = fold(x0, taus, psis, thetas, ca.repmat(z[0:3], 1, n_steps))
    pos = ca.vec(ca.horzcat(z[3:6], x_all[0:3, :]))
    return ca.Function("segment", [z, taus, psis, thetas], [pos, ca.jacobian(pos, z)])


@lru_cache(maxsize=8)
def _static_rbf_function(n_params: int, n_points: int) -> ca.Function:
    """``(alpha (5P), points (3, n)) -> (v (3, n), ∂vec(v)/∂alpha (3 n, 5P))`` (eq 3)."""
    a = ca.SX.sym("a", n_params)
    p = ca.SX.sym("p", 3)
    v = rbf_velocity_casadi(p, a)
    single = ca.Function("v", [a, p], [v, ca.jacobian(v, a)])
    mapped = single.map(n_points)
    a_m = ca.MX.sym("a", n_params)
    pts = ca.MX.sym("p", 3, n_points)
    v_all, j_all = mapped(a_m, pts)
    # columns of j_all: point-major blocks of 5P columns -> stack as rows
    jac = ca.vertcat(*[j_all[:, i * n_params:(i + 1) * n_params] for i in range(n_points)])
    return ca.Function("static_rbf", [a_m, pts], [v_all, jac])


@lru_cache(maxsize=8)
def _rbf_field_function(n_params: int, n_points: int) -> ca.Function:
    """``(alpha (5P), points (3, n)) -> v (3, n)`` (m/s, eq 3), mapped over the points."""
    a = ca.SX.sym("a", n_params)
    p = ca.SX.sym("p", 3)
    return ca.Function("v", [a, p], [rbf_velocity_casadi(p, a)]).map(n_points)
