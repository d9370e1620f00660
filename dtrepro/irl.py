"""Generic off-policy integral reinforcement learning (IRL), eq (12)-(17).

The learner applies to any control-affine system ``xdot = f(x) + g(x) u`` with running cost
``Q(x) + u^T R u`` and never reads ``f`` or ``g``: it sees only sampled states, the inputs that
were actually applied, and the cost. It is the off-policy policy iteration of Vrabie & Lewis
(2009) in the data-driven form of Jiang & Jiang (2012), written exactly as the paper's
eq (12)-(17).

Derivation (eq 12-13)
---------------------
Let ``u^n(x) = W_tau^n varpi_tau(x)`` be the current policy and ``V^n`` its value. Along a
trajectory driven by *any* input ``u`` (the behaviour policy plus exploration),

    dV^n/dt = grad V^n . (f + g u^n) + grad V^n . g (u - u^n)
            = -(Q + u^nT R u^n) - 2 (u^{n+1})^T R (u - u^n),                      (12)

because the policy evaluation equation gives the first term and the policy improvement
``u^{n+1} = -1/2 R^{-1} g^T grad V^n`` gives the second. Integrating over ``[t, t+T]``:

    W_v^n [varpi_v(x(t+T)) - varpi_v(x(t))]
      + sum_k 2 (E R)_k . W_tau,k^{n+1} = -int (Q + u^nT R u^n) dt,            (13), (15)

with ``E = int varpi_tau(x) (u - u^n)^T dt`` (``n_p x m``), ``W_tau,k`` the ``k``-th row of the
actor weight matrix (the paper's "k-th column" of its transposed layout) and ``(E R)_k`` the
``k``-th column of ``E R``; for diagonal ``R = diag(r_k)`` the coefficient is
``2 r_k int varpi_tau (u_k - u^n_k) dt``, the paper's ``varepsilon_{u,k}``. One linear
least-squares problem per iteration in ``(W_v^n, W_tau^{n+1})`` jointly (eq 16-17); ``f`` and
``g`` have dropped out.

Quadrature
----------
Every integral is assembled from per-sample-step pieces (see :func:`compute_interval_integrals`):
functions of the state use the trapezoid rule on the samples; the applied input is, by default,
held constant over a sample step (zero-order hold, ``u`` of shape ``(K, m)``), and then
``int_{t_k}^{t_{k+1}} varpi(x) u dt = u_k * trapezoid(varpi)`` (the "piecewise-constant-input
rule"). A plain trapezoid on ``varpi(x) u`` would mix ``u_{k+1}`` into step ``k`` and is wrong
for held inputs. Inputs sampled as a continuous signal at the knots (shape ``(K+1, m)``) use the
trapezoid rule on the product. Both rules are second order in the sample step.

Units are those of the user's system: time in seconds, the cost in cost units per second, so
``V`` is in cost units and the weights carry whatever units the bases imply. The paper's stop
thresholds (Table 1: ``delta_V = 0.3``, ``delta_tau = 0.4``) are absolute Euclidean norms of weight
changes and therefore depend on that scaling.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

__all__ = [
    "ExplorationSignal",
    "FilteredNoise",
    "IRLDataError",
    "IRLProblem",
    "IRLResult",
    "IntervalIntegrals",
    "IterationRecord",
    "LinearBasis",
    "QuadraticBasis",
    "SumOfSinusoids",
    "TrajectoryData",
    "collect_rollouts",
    "compute_interval_integrals",
    "linear_basis",
    "matrix_to_quadratic_weights",
    "quadratic_basis",
    "quadratic_weights_to_matrix",
    "solve_off_policy_irl",
]

ArrayFunction = Callable[[np.ndarray], np.ndarray]


def _frozen_array(values: np.ndarray | Sequence[float], name: str, ndim: int) -> np.ndarray:
    array = np.array(values, dtype=float, copy=True)
    if array.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------------------------
# Problem definition and bases
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IRLProblem:
    """What the learner is told about the problem: cost and bases, never the dynamics.

    Parameters
    ----------
    state_dim : int
        Dimension ``n`` of the state ``x``.
    input_dim : int
        Dimension ``m`` of the input ``u``.
    state_cost : callable
        ``Q(x)``: ``(K, n) -> (K,)``, the state part of the running cost of eq (10), in cost
        units per second. Must be vectorised over rows.
    input_weight : ndarray
        ``R`` of eq (10): shape ``(m,)`` (the diagonal ``r_k``) or ``(m, m)`` symmetric positive
        definite (the paper uses a diagonal ``R``; a full one is handled by the same equations).
        Stored as the read-only ``(m, m)`` matrix.
    value_basis : callable
        ``varpi_v``: ``(K, n) -> (K, n_v)``, eq (14). Should not contain a constant (it cancels in
        ``varpi_v(x(t+T)) - varpi_v(x(t))`` and makes the data matrix rank deficient).
    policy_basis : callable
        ``varpi_tau``: ``(K, n) -> (K, n_p)``, eq (14); the policy is ``u = W_tau varpi_tau(x)``
        with ``W_tau`` of shape ``(m, n_p)``.
    """

    state_dim: int
    input_dim: int
    state_cost: ArrayFunction
    input_weight: np.ndarray
    value_basis: ArrayFunction
    policy_basis: ArrayFunction

    def __post_init__(self) -> None:
        if self.state_dim < 1 or self.input_dim < 1:
            raise ValueError("state_dim and input_dim must be positive")
        weight = np.array(self.input_weight, dtype=float)
        if weight.ndim == 1:
            weight = np.diag(weight)
        if weight.shape != (self.input_dim, self.input_dim):
            raise ValueError(
                f"input_weight must have shape ({self.input_dim},) or "
                f"({self.input_dim}, {self.input_dim}), got {np.shape(self.input_weight)}"
            )
        if not np.all(np.isfinite(weight)) or not np.allclose(weight, weight.T):
            raise ValueError("input_weight must be finite and symmetric")
        if np.linalg.eigvalsh(weight).min() <= 0.0:
            raise ValueError("input_weight must be positive definite")
        weight.setflags(write=False)
        object.__setattr__(self, "input_weight", weight)

    @property
    def input_weight_matrix(self) -> np.ndarray:
        """``R`` as an ``(m, m)`` matrix."""
        return self.input_weight

    def evaluate_value_basis(self, x: np.ndarray) -> np.ndarray:
        """``varpi_v(x)`` with shape checks, ``(K, n) -> (K, n_v)``."""
        return _evaluate(self.value_basis, x, "value_basis")

    def evaluate_policy_basis(self, x: np.ndarray) -> np.ndarray:
        """``varpi_tau(x)`` with shape checks, ``(K, n) -> (K, n_p)``."""
        return _evaluate(self.policy_basis, x, "policy_basis")

    def evaluate_state_cost(self, x: np.ndarray) -> np.ndarray:
        """``Q(x)`` with shape checks, ``(K, n) -> (K,)``."""
        values = np.asarray(self.state_cost(x), dtype=float)
        if values.shape != (x.shape[0],):
            raise ValueError(f"state_cost must return shape ({x.shape[0]},), got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("state_cost returned non-finite values")
        return values


def _evaluate(basis: ArrayFunction, x: np.ndarray, name: str) -> np.ndarray:
    values = np.asarray(basis(x), dtype=float)
    if values.ndim != 2 or values.shape[0] != x.shape[0]:
        raise ValueError(f"{name} must map (K, n) to (K, n_basis); got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} returned non-finite values")
    return values


@dataclass(frozen=True)
class QuadraticBasis:
    """Quadratic monomials ``x_i x_j`` for ``i <= j`` in row-major order.

    For ``n = 2`` the features are ``[x1^2, x1 x2, x2^2]``. A quadratic form ``x^T P x`` has
    weights ``P_ii`` on ``x_i^2`` and ``2 P_ij`` on ``x_i x_j`` (``i < j``); see
    :func:`quadratic_weights_to_matrix`.
    """

    state_dim: int

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """The ``(i, j)`` index pairs, ``i <= j``, in feature order."""
        n = self.state_dim
        return tuple((i, j) for i in range(n) for j in range(i, n))

    @property
    def size(self) -> int:
        """Number of features, ``n (n + 1) / 2``."""
        return self.state_dim * (self.state_dim + 1) // 2

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        rows, cols = np.triu_indices(self.state_dim)
        return x[:, rows] * x[:, cols]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d varpi / d x``: ``(K, n) -> (K, n_features, n)``."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        rows, cols = np.triu_indices(self.state_dim)
        jac = np.zeros((x.shape[0], rows.size, self.state_dim))
        features = np.arange(rows.size)
        jac[:, features, rows] += x[:, cols]
        jac[:, features, cols] += x[:, rows]
        return jac


@dataclass(frozen=True)
class LinearBasis:
    """The state itself, ``varpi(x) = x``; with it a linear policy ``u = W x`` has ``W = -K``."""

    state_dim: int

    @property
    def size(self) -> int:
        """Number of features, ``n``."""
        return self.state_dim

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.atleast_2d(np.asarray(x, dtype=float)).copy()

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d varpi / d x``: ``(K, n) -> (K, n, n)``."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return np.broadcast_to(np.eye(self.state_dim), (x.shape[0], self.state_dim, self.state_dim))


def quadratic_basis(n: int) -> QuadraticBasis:
    """Quadratic monomials ``x_i x_j``, ``i <= j`` (value basis for linear-quadratic problems)."""
    return QuadraticBasis(n)


def linear_basis(n: int) -> LinearBasis:
    """Linear features ``x`` (policy basis for linear-quadratic problems)."""
    return LinearBasis(n)


def quadratic_weights_to_matrix(weights: np.ndarray, n: int) -> np.ndarray:
    """Symmetric ``P`` with ``x^T P x = weights . quadratic_basis(n)(x)``.

    Parameters
    ----------
    weights : ndarray, shape (n (n + 1) / 2,)
        Weights on the :class:`QuadraticBasis` features.
    n : int
        State dimension.

    Returns
    -------
    ndarray, shape (n, n)
        ``P_ii = w_ii`` and ``P_ij = P_ji = w_ij / 2`` for ``i < j``.
    """
    weights = np.asarray(weights, dtype=float)
    rows, cols = np.triu_indices(n)
    if weights.shape != (rows.size,):
        raise ValueError(f"expected {rows.size} weights for n = {n}, got shape {weights.shape}")
    matrix = np.zeros((n, n))
    matrix[rows, cols] = np.where(rows == cols, weights, weights / 2.0)
    matrix[cols, rows] = matrix[rows, cols]
    return matrix


def matrix_to_quadratic_weights(matrix: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quadratic_weights_to_matrix` for a symmetric ``P``."""
    matrix = np.asarray(matrix, dtype=float)
    n = matrix.shape[0]
    if matrix.shape != (n, n):
        raise ValueError("matrix must be square")
    symmetric = 0.5 * (matrix + matrix.T)
    rows, cols = np.triu_indices(n)
    return np.where(rows == cols, symmetric[rows, cols], 2.0 * symmetric[rows, cols])


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TrajectoryData:
    """One sampled trajectory: what the learner sees.

    Parameters
    ----------
    t : ndarray, shape (K + 1,)
        Sample times in s, strictly increasing (need not be uniform).
    x : ndarray, shape (K + 1, n)
        States at the sample times.
    u : ndarray, shape (K, m) or (K + 1, m)
        The *realised* (actually applied) inputs. Shape ``(K, m)``: input ``u[k]`` held constant
        over ``[t[k], t[k+1])`` (zero-order hold; if the realised input varies inside the step,
        pass its step average). Shape ``(K + 1, m)``: a continuous input sampled at the knots.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    def __post_init__(self) -> None:
        t = _frozen_array(self.t, "t", 1)
        x = _frozen_array(self.x, "x", 2)
        u = _frozen_array(self.u, "u", 2)
        if t.size < 2:
            raise ValueError("a trajectory needs at least two samples")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("sample times t must be strictly increasing")
        if x.shape[0] != t.size:
            raise ValueError(f"x has {x.shape[0]} rows, expected {t.size} (one per sample time)")
        if u.shape[0] not in (t.size - 1, t.size):
            raise ValueError(
                f"u has {u.shape[0]} rows, expected {t.size - 1} (held) or {t.size} (knots)"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "u", u)

    @property
    def n_steps(self) -> int:
        """Number of sample steps ``K``."""
        return self.t.size - 1

    @property
    def input_hold(self) -> Literal["zoh", "knots"]:
        """``"zoh"`` for inputs held over each step, ``"knots"`` for inputs sampled at knots."""
        return "zoh" if self.u.shape[0] == self.n_steps else "knots"


@dataclass(frozen=True, eq=False)
class IntervalIntegrals:
    """Per-interval integrals from which every iteration's regression of eq (16) is built.

    All integrals are over one interval ``[t, t + T]``; ``N`` intervals in total.

    Attributes
    ----------
    value_basis_increment : ndarray, shape (N, n_v)
        ``varpi_v(x(t+T)) - varpi_v(x(t))`` (the paper's ``varepsilon_v``).
    state_cost : ndarray, shape (N,)
        ``int Q(x) dt`` in cost units.
    policy_basis_gram : ndarray, shape (N, n_p, n_p)
        ``int varpi_tau varpi_tau^T dt`` (gives ``int u^nT R u^n`` and ``int varpi_tau u^nT``).
    policy_basis_input : ndarray, shape (N, n_p, m)
        ``int varpi_tau(x) u^T dt`` with the realised input ``u``.
    durations : ndarray, shape (N,)
        Interval lengths ``T`` in s.
    """

    value_basis_increment: np.ndarray
    state_cost: np.ndarray
    policy_basis_gram: np.ndarray
    policy_basis_input: np.ndarray
    durations: np.ndarray

    def __post_init__(self) -> None:
        n_rows = np.shape(self.state_cost)[0] if np.ndim(self.state_cost) == 1 else -1
        shapes_ok = (
            n_rows >= 0
            and np.ndim(self.value_basis_increment) == 2
            and np.ndim(self.policy_basis_gram) == 3
            and np.ndim(self.policy_basis_input) == 3
            and np.ndim(self.durations) == 1
            and {
                np.shape(self.value_basis_increment)[0],
                np.shape(self.policy_basis_gram)[0],
                np.shape(self.policy_basis_input)[0],
                np.shape(self.durations)[0],
            }
            == {n_rows}
        )
        if not shapes_ok:
            raise ValueError("IntervalIntegrals arrays must share their first dimension N")
        for name in (
            "value_basis_increment",
            "state_cost",
            "policy_basis_gram",
            "policy_basis_input",
            "durations",
        ):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"IntervalIntegrals.{name} contains non-finite values")

    @property
    def n_intervals(self) -> int:
        """Number of intervals ``N`` (rows of the regression)."""
        return self.state_cost.size

    @staticmethod
    def concatenate(parts: Sequence[IntervalIntegrals]) -> IntervalIntegrals:
        """Stack the intervals of several :class:`IntervalIntegrals`."""
        if not parts:
            raise ValueError("nothing to concatenate")
        return IntervalIntegrals(
            value_basis_increment=np.concatenate([p.value_basis_increment for p in parts]),
            state_cost=np.concatenate([p.state_cost for p in parts]),
            policy_basis_gram=np.concatenate([p.policy_basis_gram for p in parts]),
            policy_basis_input=np.concatenate([p.policy_basis_input for p in parts]),
            durations=np.concatenate([p.durations for p in parts]),
        )


def compute_interval_integrals(
    problem: IRLProblem,
    data: Sequence[TrajectoryData],
    interval_steps: int,
    *,
    stride: int | None = None,
) -> IntervalIntegrals:
    """Turn sampled trajectories into the interval integrals of eq (15).

    Each trajectory is cut into intervals of ``interval_steps`` sample steps
    (``T = interval_steps * dt`` for uniform sampling), starting every ``stride`` steps
    (default: ``interval_steps``, i.e. back-to-back, non-overlapping); samples left over at the
    end are not used.

    Quadrature, per sample step ``[t_k, t_{k+1}]`` of length ``h``: state functions by the
    trapezoid rule, ``h (phi(x_k) + phi(x_{k+1})) / 2``; the input term by the
    piecewise-constant-input rule ``u_k h (varpi(x_k) + varpi(x_{k+1})) / 2`` for held inputs, or
    the trapezoid rule ``h (varpi(x_k) u_k + varpi(x_{k+1}) u_{k+1}) / 2`` for knot-sampled
    inputs. Interval integrals are differences of cumulative sums (vectorised).

    Parameters
    ----------
    problem : IRLProblem
        Supplies ``Q`` and the bases.
    data : sequence of TrajectoryData
        Sampled trajectories (states and realised inputs).
    interval_steps : int
        Number of sample steps per interval ``[t, t + T]``.
    stride : int, optional
        Steps between the starts of consecutive intervals.

    Returns
    -------
    IntervalIntegrals
    """
    if interval_steps < 1:
        raise ValueError("interval_steps must be >= 1")
    stride = interval_steps if stride is None else stride
    if stride < 1:
        raise ValueError("stride must be >= 1")
    if isinstance(data, TrajectoryData):
        data = [data]
    parts = []
    for trajectory in data:
        if trajectory.x.shape[1] != problem.state_dim:
            raise ValueError(
                f"trajectory state dimension {trajectory.x.shape[1]} != {problem.state_dim}"
            )
        if trajectory.u.shape[1] != problem.input_dim:
            raise ValueError(
                f"trajectory input dimension {trajectory.u.shape[1]} != {problem.input_dim}"
            )
        starts = np.arange(0, trajectory.n_steps - interval_steps + 1, stride)
        if starts.size == 0:
            continue
        ends = starts + interval_steps
        x = trajectory.x
        h = np.diff(trajectory.t)
        value_features = problem.evaluate_value_basis(x)
        policy_features = problem.evaluate_policy_basis(x)
        state_cost = problem.evaluate_state_cost(x)

        half_h = 0.5 * h
        cost_steps = half_h * (state_cost[:-1] + state_cost[1:])
        outer = policy_features[:, :, None] * policy_features[:, None, :]
        gram_steps = half_h[:, None, None] * (outer[:-1] + outer[1:])
        if trajectory.input_hold == "zoh":
            feature_trapezoid = half_h[:, None] * (policy_features[:-1] + policy_features[1:])
            input_steps = feature_trapezoid[:, :, None] * trajectory.u[:, None, :]
        else:
            product = policy_features[:, :, None] * trajectory.u[:, None, :]
            input_steps = half_h[:, None, None] * (product[:-1] + product[1:])

        def window(steps: np.ndarray, starts: np.ndarray = starts, ends: np.ndarray = ends):
            cumulative = np.concatenate([np.zeros((1,) + steps.shape[1:]), np.cumsum(steps, 0)])
            return cumulative[ends] - cumulative[starts]

        parts.append(
            IntervalIntegrals(
                value_basis_increment=value_features[ends] - value_features[starts],
                state_cost=window(cost_steps),
                policy_basis_gram=window(gram_steps),
                policy_basis_input=window(input_steps),
                durations=trajectory.t[ends] - trajectory.t[starts],
            )
        )
    if not parts:
        raise ValueError("no trajectory is long enough for one interval of interval_steps steps")
    return IntervalIntegrals.concatenate(parts)


# --------------------------------------------------------------------------------------------
# Exploration and rollouts
# --------------------------------------------------------------------------------------------


class ExplorationSignal(Protocol):
    """Anything that draws an exploration sequence of shape ``(n_steps, n_rollouts, m)``."""

    def sample(
        self, rng: np.random.Generator, n_rollouts: int, input_dim: int, dt: float, n_steps: int
    ) -> np.ndarray: ...


@dataclass(frozen=True)
class SumOfSinusoids:
    """Sum of sinusoids with random frequencies and phases, independent per rollout and input.

    ``e(t) = sqrt(2 / M) * a * sum_i sin(omega_i t + phi_i)`` with ``omega_i`` uniform in
    ``frequency_range`` (rad/s) and ``phi_i`` uniform in ``[0, 2 pi)``; the RMS of each channel
    is ``a`` (``amplitude``, in input units, scalar or per input) and its peak at most
    ``a sqrt(2 M)``. Evaluated at the start of each sample step and held over it.
    """

    amplitude: float | Sequence[float] = 1.0
    n_components: int = 8
    frequency_range: tuple[float, float] = (0.5, 20.0)

    def sample(
        self, rng: np.random.Generator, n_rollouts: int, input_dim: int, dt: float, n_steps: int
    ) -> np.ndarray:
        """Draw the sequence, shape ``(n_steps, n_rollouts, input_dim)``."""
        low, high = self.frequency_range
        if not 0.0 <= low <= high or self.n_components < 1:
            raise ValueError("need 0 <= low <= high frequency and n_components >= 1")
        shape = (n_rollouts, input_dim, self.n_components)
        frequencies = rng.uniform(low, high, size=shape)
        phases = rng.uniform(0.0, 2.0 * math.pi, size=shape)
        times = dt * np.arange(n_steps)
        waves = np.sin(times[:, None, None, None] * frequencies + phases).sum(axis=-1)
        amplitude = np.broadcast_to(np.asarray(self.amplitude, dtype=float), (input_dim,))
        return math.sqrt(2.0 / self.n_components) * amplitude * waves


@dataclass(frozen=True)
class FilteredNoise:
    """First-order low-pass filtered Gaussian noise (stationary Ornstein-Uhlenbeck samples).

    ``e_{k+1} = a e_k + sqrt(1 - a^2) sigma xi_k`` with ``a = exp(-dt / time_constant)``,
    ``e_0 ~ N(0, sigma^2)``; ``std`` (``sigma``, input units, scalar or per input) is the
    stationary standard deviation, ``time_constant`` in s. Held over each sample step.
    """

    std: float | Sequence[float] = 1.0
    time_constant: float = 0.1

    def sample(
        self, rng: np.random.Generator, n_rollouts: int, input_dim: int, dt: float, n_steps: int
    ) -> np.ndarray:
        """Draw the sequence, shape ``(n_steps, n_rollouts, input_dim)``."""
        if self.time_constant <= 0.0:
            raise ValueError("time_constant must be positive")
        std = np.broadcast_to(np.asarray(self.std, dtype=float), (input_dim,))
        decay = math.exp(-dt / self.time_constant)
        shocks = rng.standard_normal((n_steps, n_rollouts, input_dim))
        signal = np.empty_like(shocks)
        signal[0] = shocks[0]
        gain = math.sqrt(1.0 - decay**2)
        for k in range(1, n_steps):
            signal[k] = decay * signal[k - 1] + gain * shocks[k]
        return std * signal


def collect_rollouts(
    simulate_step: Callable[..., np.ndarray | tuple[np.ndarray, np.ndarray]],
    behaviour_policy: ArrayFunction | None,
    x0s: np.ndarray,
    dt: float,
    n_steps: int,
    exploration: ExplorationSignal | np.ndarray | None,
    rng: np.random.Generator,
    *,
    t0: float = 0.0,
    batched: bool = True,
    input_dim: int | None = None,
) -> list[TrajectoryData]:
    """Roll out a simulator under a behaviour policy plus exploration (the data of eq 13).

    The commanded input over step ``k`` is ``u_b(x_k) + e_k``, held over ``[t_k, t_k + dt)``.

    Parameters
    ----------
    simulate_step : callable
        ``simulate_step(x, u, dt) -> x_next`` or ``-> (x_next, u_realised)``: the only access to
        the system. With ``batched=True`` it receives ``(B, n)`` states and ``(B, m)`` inputs for
        all ``B`` rollouts at once; otherwise one ``(n,)``, ``(m,)`` pair at a time. When it
        returns ``u_realised`` (e.g. after saturation, or the step average of an input that
        varies inside the step), that is what is recorded — the learner must regress on what was
        applied, not on what was commanded.
    behaviour_policy : callable or None
        ``u_b``: ``(B, n) -> (B, m)``; ``None`` means zero.
    x0s : ndarray, shape (B, n)
        Initial states, one rollout each.
    dt : float
        Sample step in s.
    n_steps : int
        Number of steps per rollout.
    exploration : ExplorationSignal, ndarray of shape (n_steps, B, m), or None
        Additive exploration; ``None`` for none. Needed for a full-rank regression.
    rng : numpy.random.Generator
        Source of randomness for the exploration signal.
    t0 : float, optional
        Start time in s.
    batched : bool, optional
        Whether ``simulate_step`` and ``behaviour_policy`` are vectorised over rollouts.
    input_dim : int, optional
        ``m``; needed only when neither a behaviour policy nor an exploration array fixes it.

    Returns
    -------
    list of TrajectoryData
        One per initial state, with ``n_steps + 1`` samples and held inputs ``(n_steps, m)``.

    Raises
    ------
    FloatingPointError
        If a state becomes non-finite (the behaviour policy does not keep the system bounded).
    """
    x = np.array(np.atleast_2d(x0s), dtype=float)
    n_rollouts = x.shape[0]
    if n_steps < 1 or dt <= 0.0:
        raise ValueError("need n_steps >= 1 and dt > 0")

    def policy_batch(states: np.ndarray) -> np.ndarray | None:
        if behaviour_policy is None:
            return None
        if batched:
            return np.asarray(behaviour_policy(states), dtype=float)
        return np.stack([np.asarray(behaviour_policy(s), dtype=float) for s in states])

    first = policy_batch(x)
    if first is not None:
        policy_dim = first.reshape(n_rollouts, -1).shape[1]
        if input_dim is not None and input_dim != policy_dim:
            raise ValueError(f"behaviour policy returns {policy_dim} inputs, not {input_dim}")
        input_dim = policy_dim
    signal = _exploration_signal(exploration, rng, n_rollouts, input_dim, dt, n_steps)
    input_dim = signal.shape[-1]
    states = np.empty((n_steps + 1, n_rollouts, x.shape[1]))
    inputs = np.empty((n_steps, n_rollouts, input_dim))
    states[0] = x
    for k in range(n_steps):
        behaviour = first if k == 0 else policy_batch(x)
        command = signal[k] if behaviour is None else behaviour.reshape(signal[k].shape) + signal[k]
        if batched:
            out = simulate_step(x, command, dt)
        else:
            outs = [simulate_step(x[b], command[b], dt) for b in range(n_rollouts)]
            if isinstance(outs[0], tuple):
                out = (np.stack([o[0] for o in outs]), np.stack([o[1] for o in outs]))
            else:
                out = np.stack(outs)
        if isinstance(out, tuple):
            x_next, realised = out
            realised = np.asarray(realised, dtype=float).reshape(command.shape)
        else:
            x_next, realised = out, command
        x = np.asarray(x_next, dtype=float).reshape(x.shape)
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"non-finite state at step {k + 1} of the rollout")
        states[k + 1] = x
        inputs[k] = realised
    times = t0 + dt * np.arange(n_steps + 1)
    return [TrajectoryData(t=times, x=states[:, b], u=inputs[:, b]) for b in range(n_rollouts)]


def _exploration_signal(
    exploration: ExplorationSignal | np.ndarray | None,
    rng: np.random.Generator,
    n_rollouts: int,
    input_dim: int | None,
    dt: float,
    n_steps: int,
) -> np.ndarray:
    """The additive exploration e_k, shape ``(n_steps, n_rollouts, m)``: the given array, a
    signal sampled from ``rng`` or zeros; ``m`` = ``input_dim`` or the array's last axis."""
    if isinstance(exploration, np.ndarray):
        signal = np.asarray(exploration, dtype=float)
        if input_dim is None:
            input_dim = signal.shape[-1]
    elif exploration is not None:
        if input_dim is None:
            raise ValueError("give input_dim, a behaviour policy or an exploration array")
        signal = exploration.sample(rng, n_rollouts, input_dim, dt, n_steps)
    else:
        if input_dim is None:
            raise ValueError("give input_dim, a behaviour policy or an exploration signal")
        signal = np.zeros((n_steps, n_rollouts, input_dim))
    if signal.shape != (n_steps, n_rollouts, input_dim):
        raise ValueError(
            f"exploration has shape {signal.shape}, expected {(n_steps, n_rollouts, input_dim)}"
        )
    return signal


# --------------------------------------------------------------------------------------------
# Learner
# --------------------------------------------------------------------------------------------


class IRLDataError(ValueError):
    """The regression of eq (16) is rank deficient or ill-conditioned.

    Attributes
    ----------
    iteration : int
        Policy-iteration index ``n`` at which it happened.
    rank : int
        Numerical rank of the (column-equilibrated) data matrix.
    n_unknowns : int
        Number of unknowns ``n_v + m n_p``.
    n_intervals : int
        Number of intervals (rows of the data matrix).
    max_condition : float
        The condition-number limit that was applied.
    condition_number : float
        Ratio of extreme singular values (``inf`` if singular).
    singular_values : ndarray
        All singular values, descending.
    """

    def __init__(
        self,
        iteration: int,
        rank: int,
        n_unknowns: int,
        condition_number: float,
        singular_values: np.ndarray,
        max_condition: float,
        n_intervals: int,
    ) -> None:
        self.iteration = iteration
        self.rank = rank
        self.n_unknowns = n_unknowns
        self.condition_number = condition_number
        self.singular_values = singular_values
        self.max_condition = max_condition
        self.n_intervals = n_intervals
        shown = np.array2string(singular_values, precision=3, max_line_width=200)
        super().__init__(
            f"IRL data matrix at iteration {iteration} ({n_intervals} intervals x {n_unknowns} "
            f"unknowns) is rank deficient or ill-conditioned: numerical rank {rank}, condition "
            f"number {condition_number:.3e} (limit {max_condition:.1e}); singular values of the "
            f"column-equilibrated matrix {shown}. Add exploration, initial states or data, or "
            "pass rank_deficiency='min_norm' to accept a flagged minimum-norm solution."
        )


@dataclass(frozen=True, eq=False)
class IterationRecord:
    """Diagnostics of one policy-iteration step ``n`` (evaluation of ``u^n``, eq 15-17).

    Attributes
    ----------
    iteration : int
        ``n``: the policy ``u^n`` evaluated (``n = 0`` is the initial policy).
    value_weights : ndarray, shape (n_v,)
        ``W_v^n``.
    policy_weights : ndarray, shape (m, n_p)
        ``W_tau^{n+1}``.
    value_weight_change : float or None
        ``||W_v^n - W_v^{n-1}||`` (Euclidean; times the value scales when the solver was given
        ``weight_metrics``: the RMS change of V); ``None`` at ``n = 0``.
    policy_weight_change : float
        ``||W_tau^{n+1} - W_tau^n||`` (Frobenius; the RMS change of u likewise).
    residual_norm : float
        ``||X w - y||`` of the least-squares problem, cost units.
    relative_residual : float
        ``||X w - y|| / ||y||``.
    rank : int
        Numerical rank of the column-equilibrated data matrix.
    condition_number : float
        Its condition number.
    rank_deficient : bool
        Whether the minimum-norm fallback was used.
    table1_met : bool
        Whether ``value_weight_change <= delta_V`` and ``policy_weight_change <= delta_tau``.
    relative_met : bool
        Whether the relative tolerance was met (``True`` if it is disabled).
    """

    iteration: int
    value_weights: np.ndarray
    policy_weights: np.ndarray
    value_weight_change: float | None
    policy_weight_change: float
    residual_norm: float
    relative_residual: float
    rank: int
    condition_number: float
    rank_deficient: bool
    table1_met: bool
    relative_met: bool


@dataclass(frozen=True, eq=False)
class IRLResult:
    """Outcome of :func:`solve_off_policy_irl`.

    Attributes
    ----------
    problem : IRLProblem
        The problem solved (for evaluating the bases).
    value_weights : ndarray, shape (n_v,)
        Final critic weights ``W_v^n`` (``V(x) = W_v . varpi_v(x)``).
    policy_weights : ndarray, shape (m, n_p)
        Final actor weights ``W_tau^{n+1}`` (``u(x) = W_tau varpi_tau(x)``).
    iterations : int
        Number of policy-iteration steps performed (least-squares solves).
    converged : bool
        Whether every requested stop rule held at the last step and that step's regression was
        full rank and well conditioned (a flagged minimum-norm answer never counts as
        converged).
    table1_iteration : int or None
        First ``n`` at which the paper's rule (``delta_V``, ``delta_tau``) held.
    rank_deficient : bool
        Whether any step used the minimum-norm fallback.
    history : tuple of IterationRecord
        One record per step.
    """

    problem: IRLProblem
    value_weights: np.ndarray
    policy_weights: np.ndarray
    iterations: int
    converged: bool
    table1_iteration: int | None
    rank_deficient: bool
    history: tuple[IterationRecord, ...] = field(repr=False)

    def policy(self, x: np.ndarray) -> np.ndarray:
        """Learnt policy ``u = W_tau varpi_tau(x)``: ``(K, n) -> (K, m)`` (or ``(n,) -> (m,)``)."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        u = self.problem.evaluate_policy_basis(np.atleast_2d(x)) @ self.policy_weights.T
        return u[0] if single else u

    def value(self, x: np.ndarray) -> np.ndarray:
        """Learnt value ``V = W_v . varpi_v(x)``: ``(K, n) -> (K,)`` (or ``(n,) -> ()``)."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        v = self.problem.evaluate_value_basis(np.atleast_2d(x)) @ self.value_weights
        return v[0] if single else v


def _regression(
    integrals: IntervalIntegrals, policy_weights: np.ndarray, input_weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Data matrix ``X`` (``N x (n_v + m n_p)``) and target ``y`` of eq (16) for ``u^n``."""
    gram = integrals.policy_basis_gram
    # int varpi_tau (u - u^n)^T dt, shape (N, n_p, m)
    deviation = integrals.policy_basis_input - np.einsum("nij,kj->nik", gram, policy_weights)
    # coefficient of W_tau[k, j] is 2 (E R)[n, j, k]
    actor_columns = 2.0 * np.einsum("njl,lk->nkj", deviation, input_weight)
    n_rows = integrals.n_intervals
    matrix = np.concatenate(
        [integrals.value_basis_increment, actor_columns.reshape(n_rows, -1)], axis=1
    )
    policy_cost = np.einsum("kl,ki,nij,lj->n", input_weight, policy_weights, gram, policy_weights)
    target = -(integrals.state_cost + policy_cost)
    return matrix, target


def _solve_least_squares(
    matrix: np.ndarray,
    target: np.ndarray,
    iteration: int,
    max_condition: float,
    rank_deficiency: Literal["raise", "min_norm"],
) -> tuple[np.ndarray, int, float, bool]:
    """Solve ``min ||X w - y||`` (eq 17) for the column-equilibrated ``X``.

    The normal equations of eq (17), ``(X Xᵀ) W = X Y`` in the paper's layout, are solved through
    the eigen-decomposition of the (small, n_unknowns²) Gram matrix: its eigenvalues are the
    squared singular values of ``X``, which give the rank and the condition number. This avoids
    an SVD of the tall data matrix (thousands of rows), which was the learner's bottleneck.

    The Gram matrix squares the singular values, so it resolves them only down to
    ``σ_max · max(rows, n) · sqrt(eps)``. A matrix with a singular value below that but a
    condition number within ``max_condition`` is solved through the SVD of ``X`` itself, which
    resolves them to numpy's ``matrix_rank`` tolerance ``σ_max · max(rows, n) · eps``.
    """
    n_rows, n_unknowns = matrix.shape
    scales = np.linalg.norm(matrix, axis=0)
    scales[scales == 0.0] = 1.0
    scaled = matrix / scales
    gram = scaled.T @ scaled
    eigenvalues, vectors = np.linalg.eigh(gram)
    order = np.argsort(eigenvalues)[::-1]
    eigenvalues, vectors = eigenvalues[order], vectors[:, order]
    singular = np.sqrt(np.maximum(eigenvalues, 0.0))
    eps = np.finfo(float).eps
    tolerance = singular[0] * max(n_rows, n_unknowns) * np.sqrt(eps) if singular.size else 0

    def solve_kept(kept: np.ndarray) -> np.ndarray:
        projected = vectors[:, kept].T @ (scaled.T @ target)
        return vectors[:, kept] @ (projected / eigenvalues[kept])

    full = singular.size == n_unknowns <= n_rows and singular[-1] > 0.0
    if full and singular[-1] <= tolerance and singular[0] / singular[-1] <= max_condition:
        left, singular, right_t = np.linalg.svd(scaled, full_matrices=False)
        tolerance = singular[0] * max(n_rows, n_unknowns) * eps

        def solve_kept(kept: np.ndarray) -> np.ndarray:
            return right_t[kept].T @ ((left[:, kept].T @ target) / singular[kept])

    kept = singular > tolerance
    rank = int(np.count_nonzero(kept))
    smallest = singular[-1] if singular.size == n_unknowns else 0.0
    condition = float(singular[0] / smallest) if smallest > 0.0 else math.inf
    deficient = rank < n_unknowns or condition > max_condition
    if deficient and rank_deficiency == "raise":
        raise IRLDataError(
            iteration, rank, n_unknowns, condition, singular.copy(), max_condition, n_rows
        )
    if deficient:
        # minimum-norm solution of the equilibrated problem: drop directions below the
        # tolerance and those that make the kept block worse than max_condition
        kept &= singular >= singular[0] / max_condition
    solution = solve_kept(kept) / scales
    if not np.all(np.isfinite(solution)):
        raise FloatingPointError(f"non-finite IRL weights at iteration {iteration}")
    return solution, rank, condition, deficient


def solve_off_policy_irl(
    problem: IRLProblem,
    data: Sequence[TrajectoryData] | IntervalIntegrals,
    initial_policy_weights: np.ndarray,
    interval_steps: int,
    *,
    delta_V: float,  # noqa: N803 - the paper's symbol
    delta_tau: float,
    rel_tol: float | None,
    max_iterations: int,
    stride: int | None = None,
    max_condition: float = 1e8,
    rank_deficiency: Literal["raise", "min_norm"] = "raise",
    weight_metrics: tuple[np.ndarray, np.ndarray] | None = None,
) -> IRLResult:
    """Off-policy IRL policy iteration from data only (eq 12-17).

    For ``n = 0, 1, ...``: build one least-squares problem (eq 15-16) from the interval
    integrals and the current actor weights ``W_tau^n``, solve it (eq 17) for ``W_v^n`` and
    ``W_tau^{n+1}`` together, and stop when the paper's rule
    ``||W_v^n - W_v^{n-1}|| <= delta_V`` and ``||W_tau^{n+1} - W_tau^n|| <= delta_tau`` (Table 1)
    holds and, if ``rel_tol`` is given, also ``||W_v^n - W_v^{n-1}|| <= rel_tol ||W_v^n||`` and
    ``||W_tau^{n+1} - W_tau^n|| <= rel_tol ||W_tau^{n+1}||``. Norms are Euclidean/Frobenius norms
    of the weight changes (the paper's ``||V^n - V^{n-1}||`` read on the weights), so the
    absolute thresholds depend on how the bases and cost are scaled.

    The same data serve every iteration (off-policy); the system's ``f`` and ``g`` are never
    needed. The initial policy should be admissible (stabilising with finite cost) for the
    iteration to have its textbook meaning; the data may come from any behaviour policy.

    Parameters
    ----------
    problem : IRLProblem
        Cost and bases.
    data : sequence of TrajectoryData, or IntervalIntegrals
        Sampled trajectories with realised inputs, or their precomputed interval integrals.
    initial_policy_weights : ndarray, shape (m, n_p)
        ``W_tau^0``.
    interval_steps : int
        Sample steps per interval ``T`` (ignored if ``data`` is already integrated).
    delta_V, delta_tau : float
        The paper's absolute stop thresholds (Table 1: 0.3 and 0.4), in the units of the
        value and policy weights (required: they depend on the scaling of the user's problem).
    rel_tol : float or None
        Relative stop tolerance applied on top of the paper's rule; ``None`` to stop on the
        paper's rule alone.
    max_iterations : int
        Maximum number of policy-iteration steps.
    stride : int, optional
        Steps between interval starts (default ``interval_steps``).
    max_condition : float, optional
        Largest acceptable condition number of the column-equilibrated data matrix (columns
        scaled to unit norm, so the number does not depend on the units of the bases). Well
        excited data give single or double digits; the relative error of the data (quadrature,
        noise) times this number bounds the relative error of the weights, so noisy data want a
        much smaller limit than the default.
    rank_deficiency : {"raise", "min_norm"}, optional
        On a rank-deficient or ill-conditioned data matrix: raise :class:`IRLDataError`
        (default), or use the truncated-SVD minimum-norm solution and flag it in the result.
    weight_metrics : (ndarray (n_v, n_v), ndarray (n_p, n_p)), optional
        Gram matrices G of the value and policy bases over a set of states (e.g.
        ``ΦᵀΦ / K`` over the data): the stop rules then measure a weight change Δw by
        ``sqrt(Δwᵀ G Δw)`` (per input row for the policy, summed) — the RMS over those states
        of the change of the *functions* V and u, in cost and input units. The weights
        themselves are unchanged. Default: the Euclidean norms of the weights.

    Returns
    -------
    IRLResult

    Raises
    ------
    IRLDataError
        Rank-deficient or ill-conditioned regression with ``rank_deficiency="raise"``, or fewer
        intervals than unknowns.
    """
    if isinstance(data, IntervalIntegrals):
        integrals = data
    else:
        integrals = compute_interval_integrals(problem, data, interval_steps, stride=stride)
    policy_weights = _checked_start(problem, integrals, initial_policy_weights, max_iterations,
                                    max_condition, rank_deficiency)
    n_value = integrals.value_basis_increment.shape[1]
    input_weight = problem.input_weight_matrix
    history: list[IterationRecord] = []
    previous_value: np.ndarray | None = None
    table1_iteration: int | None = None
    converged = False
    for iteration in range(max_iterations):
        matrix, target = _regression(integrals, policy_weights, input_weight)
        solution, rank, condition, deficient = _solve_least_squares(
            matrix, target, iteration, max_condition, rank_deficiency
        )
        record = _iteration_record(
            iteration, matrix, target, solution, n_value, policy_weights, previous_value,
            (rank, condition, deficient), delta_V, delta_tau, rel_tol, weight_metrics,
        )
        history.append(record)
        if record.table1_met and table1_iteration is None:
            table1_iteration = iteration
        previous_value = record.value_weights
        policy_weights = record.policy_weights
        if record.table1_met and record.relative_met:
            converged = not deficient
            break

    for record in history:
        record.value_weights.setflags(write=False)
        record.policy_weights.setflags(write=False)
    return IRLResult(
        problem=problem,
        value_weights=history[-1].value_weights,
        policy_weights=history[-1].policy_weights,
        iterations=len(history),
        converged=converged,
        table1_iteration=table1_iteration,
        rank_deficient=any(record.rank_deficient for record in history),
        history=tuple(history),
    )


def _checked_start(
    problem: IRLProblem,
    integrals: IntervalIntegrals,
    initial_policy_weights: np.ndarray,
    max_iterations: int,
    max_condition: float,
    rank_deficiency: str,
) -> np.ndarray:
    """``W_tau^0`` as a float array, after checking the solver's arguments against the data:
    shape (m, n_p), finite, at least one iteration, and enough intervals for the unknowns."""
    if max_iterations < 1:
        raise ValueError("max_iterations must be >= 1")
    if rank_deficiency not in ("raise", "min_norm"):
        raise ValueError("rank_deficiency must be 'raise' or 'min_norm'")
    n_value = integrals.value_basis_increment.shape[1]
    n_policy = integrals.policy_basis_gram.shape[1]
    m = problem.input_dim
    policy_weights = np.array(initial_policy_weights, dtype=float)
    if policy_weights.shape != (m, n_policy):
        raise ValueError(
            f"initial_policy_weights must have shape ({m}, {n_policy}), got {policy_weights.shape}"
        )
    if not np.all(np.isfinite(policy_weights)):
        raise ValueError("initial_policy_weights must be finite")
    n_unknowns = n_value + m * n_policy
    if integrals.n_intervals < n_unknowns and rank_deficiency == "raise":
        raise IRLDataError(
            0,
            integrals.n_intervals,
            n_unknowns,
            math.inf,
            np.array([]),
            max_condition,
            integrals.n_intervals,
        )
    return policy_weights


def _metric_norm(weights: np.ndarray, gram: np.ndarray | None) -> float:
    """Euclidean/Frobenius norm of ``weights`` ((n,) or (m, n)), or with a Gram matrix ``gram``
    (n, n) ``sqrt(Σ_rows w G wᵀ)``: the RMS of the function with those weights over the states
    ``gram`` was built from."""
    if gram is None:
        return float(np.linalg.norm(weights))
    w = np.atleast_2d(weights)
    return float(np.sqrt(max(float(np.einsum("ki,ij,kj->", w, gram, w)), 0.0)))


def _iteration_record(
    iteration: int,
    matrix: np.ndarray,
    target: np.ndarray,
    solution: np.ndarray,
    n_value: int,
    policy_weights: np.ndarray,
    previous_value: np.ndarray | None,
    regression: tuple[int, float, bool],
    delta_V: float,  # noqa: N803 - the paper's symbol
    delta_tau: float,
    rel_tol: float | None,
    weight_metrics: tuple[np.ndarray, np.ndarray] | None = None,
) -> IterationRecord:
    """Step ``n``'s weights ``W_v^n``, ``W_tau^{n+1}`` from the eq (17) solution, their changes,
    the fit residual and the stop rules (paper's absolute and the relative one) on them;
    ``regression`` = (rank, condition number, rank deficient) of the solve."""
    rank, condition, deficient = regression
    value_weights = solution[:n_value]
    next_policy = solution[n_value:].reshape(policy_weights.shape)
    residual = float(np.linalg.norm(matrix @ solution - target))
    target_norm = float(np.linalg.norm(target))
    value_metric, policy_metric = (None, None) if weight_metrics is None else weight_metrics
    value_change = None
    if previous_value is not None:
        value_change = _metric_norm(value_weights - previous_value, value_metric)
    policy_change = _metric_norm(next_policy - policy_weights, policy_metric)
    table1_met = (
        value_change is not None and value_change <= delta_V and policy_change <= delta_tau
    )
    if rel_tol is None:
        relative_met = True
    else:
        tiny = np.finfo(float).tiny
        relative_met = (
            value_change is not None
            and value_change <= rel_tol * max(_metric_norm(value_weights, value_metric), tiny)
            and policy_change <= rel_tol * max(_metric_norm(next_policy, policy_metric), tiny)
        )
    return IterationRecord(
        iteration=iteration,
        value_weights=value_weights.copy(),
        policy_weights=next_policy.copy(),
        value_weight_change=value_change,
        policy_weight_change=policy_change,
        residual_norm=residual,
        relative_residual=residual / target_norm if target_norm > 0.0 else 0.0,
        rank=rank,
        condition_number=condition,
        rank_deficient=deficient,
        table1_met=table1_met,
        relative_met=relative_met,
    )
