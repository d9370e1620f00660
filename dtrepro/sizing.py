"""Sized before it starts: the step counts and largest arrays of a run, estimated from the config.

A run whose arrays would not fit this machine would start, compute for seconds or minutes and
then die of a ``MemoryError`` (``sim.dt_s=1e-6``: 149 GiB) or run for hours
(``flow.grid_shape=[1000,1000,100]``). :func:`check_run_size` refuses such a config before any
stage starts, with one line naming the setting to change, unless the caller forces it
(``--force``). Nothing here computes science; the counts mirror the stages' own arithmetic:

- closed loop (eq 9-20, ``simulate.simulate``): ``round(horizon_s / dt_s)`` steps of N vehicles,
  each step storing the plant and twin states (8 + 8), the plant and twin thrusts (4 + 4), the
  desired offsets (3), the measured position and yaw (3 + 1), the own position the controller
  used (3) as float64, a barrier flag, three
  coordinates per obstacle, and per link and direction one ledger entry (4 values; at most
  N · min(cap, N − 1) messages per step without the twin);
- survey (``survey.run_survey``): ``round(duration_s / dt_s)`` steps of N vehicles logging the
  measured position, yaw and thrust (3 + 1 + 4 values);
- IRL rollouts (eq 11-17, ``control.learn_policies``): per vehicle ``irl_rollouts`` rollouts of
  ``round(irl_rollout_s / sim.dt_s)`` steps (state 8, acceleration 4, exploration 4), batched
  over vehicles and rollouts, once for the AUVs' policies, once for the twins' and once for the
  paper's no-dt baseline (the nominal model);
- flow grid (e_c, eq 2-3): ``prod(grid_shape)`` points with coordinates, true, estimated and
  baseline velocities (4 × 3 values);
- estimator (eq 4-7): residuals ``3 (pairs · M · S + N · M · A)`` (S, A capped at the survey steps
  per window, as the flow stage does) by parameters ``5 P`` (``P`` with ``free: weights``) plus
  ``3 N`` start positions: the Jacobian of eq (7).

Memory is the largest of these, not their sum (the stages run one after another); the text a CSV
writer builds from an array comes on top of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dtrepro.config import ConfigError, Scenario
from dtrepro.stages import SIM_VARIANTS

BYTES_PER_VALUE = 8
"""float64."""
MAX_ARRAY_BYTES = 4 * 2**30
"""Largest single stage's arrays accepted without ``--force`` (4 GiB of the machine's 24)."""
MAX_GRID_POINTS = 10**6
"""Largest e_c grid accepted without ``--force`` (the pool's is 17 · 19 · 5 = 1615)."""
MAX_TOTAL_STEPS = 10**7
"""Most integration steps (all variants, survey, rollouts) accepted without ``--force``: at the
pool's ~0.4 ms per swarm step, over an hour."""
CLOSED_LOOP_VARIANTS = len(SIM_VARIANTS)
"""dt, dt-literal, no-dt, no-dt-model, matching, no-matching: each a closed loop of
``sim.horizon_s``."""
IRL_GROUPS = 5
"""Policy groups learned per run: the AUVs' and the twins' (dt), the same two under the paper's
readings (dt-literal), and the nominal one (no-dt)."""


class RunTooLargeError(ConfigError):
    """The run's estimated size is over a limit; the message names the setting to change."""


@dataclass(frozen=True)
class Part:
    """One stage's share of a run: steps it integrates and bytes of its largest arrays."""

    name: str
    steps: int
    array_bytes: int
    settings: str
    """The dotted config fields that set this part's size (named in a refusal)."""
    advice: str
    """What to change to make it smaller."""


@dataclass(frozen=True)
class RunSize:
    """Estimated size of a run (see the module docstring for how each part is counted)."""

    parts: tuple[Part, ...]
    grid_points: int

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.parts)

    @property
    def largest(self) -> Part:
        return max(self.parts, key=lambda p: p.array_bytes)


def _closed_loop(cfg: Scenario) -> Part:
    n = cfg.swarm.n_auv
    steps = int(round(cfg.sim.horizon_s / cfg.sim.dt_s))
    messages = n * min(cfg.topology.cap, n - 1)
    values = 34 * n + 3 * len(cfg.obstacles) + 4 * messages
    per_step = values * BYTES_PER_VALUE + n
    return Part(
        "closed loop",
        CLOSED_LOOP_VARIANTS * steps,
        (steps + 1) * per_step,
        "sim.horizon_s / sim.dt_s",
        "shorten sim.horizon_s or raise sim.dt_s",
    )


def _survey(cfg: Scenario) -> Part:
    steps = cfg.flow.survey.n_steps
    per_step = 8 * cfg.swarm.n_auv * BYTES_PER_VALUE
    return Part(
        "survey",
        steps,
        (steps + 1) * per_step,
        "flow.survey.duration_s / dt_s",
        "shorten flow.survey.duration_s or raise flow.survey.dt_s",
    )


def _irl(cfg: Scenario) -> Part:
    c = cfg.control
    rollout_steps = int(round(c.irl.rollout_s / cfg.sim.dt_s))
    batch = cfg.swarm.n_auv * c.policy.rollouts
    return Part(
        "IRL rollouts",
        IRL_GROUPS * rollout_steps,
        (rollout_steps + 1) * batch * 16 * BYTES_PER_VALUE,
        "control.policy.rollouts, control.irl.rollout_s",
        "fewer or shorter rollouts",
    )


def _grid(cfg: Scenario) -> Part:
    points = math.prod(cfg.flow.grid_shape)
    return Part(
        "flow grid", 0, points * 12 * BYTES_PER_VALUE, "flow.grid_shape", "use a coarser grid"
    )


def _estimator(cfg: Scenario) -> Part:
    e = cfg.flow.estimator
    n = cfg.swarm.n_auv
    per_window = max(cfg.flow.survey.n_steps // e.windows_M, 1)
    relative = min(e.samples_per_window, per_window)
    absolute = min(e.absolute_samples_per_window, per_window)
    pairs = 1 if n == 2 else n
    residuals = 3 * (pairs * e.windows_M * relative + n * e.windows_M * absolute)
    neurons = len(cfg.flow.neuron_centres_m)
    parameters = (5 * neurons if e.free == "all" else neurons) + (3 * n if e.estimate_start else 0)
    return Part(
        "estimator Jacobian",
        0,
        residuals * parameters * BYTES_PER_VALUE,
        "flow.estimator.windows_M, samples_per_window, absolute_samples_per_window",
        "fewer windows or samples per window",
    )


def estimate_run_size(cfg: Scenario) -> RunSize:
    """Step counts and largest arrays of ``dtrepro run`` for ``cfg`` (no array is allocated)."""
    parts = (_closed_loop(cfg), _survey(cfg), _irl(cfg), _grid(cfg), _estimator(cfg))
    return RunSize(parts, math.prod(cfg.flow.grid_shape))


def _gib(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.3g} GiB"


def check_run_size(cfg: Scenario, force: bool = False) -> RunSize:
    """Estimate the run's size; raise :class:`RunTooLargeError` (one line) over a limit.

    Parameters
    ----------
    cfg : Scenario
        The validated scenario.
    force : bool
        Return the estimate even over a limit (``--force``).

    Returns
    -------
    RunSize
        The estimate (also when within the limits).
    """
    size = estimate_run_size(cfg)
    if force:
        return size
    if size.grid_points > MAX_GRID_POINTS:
        raise RunTooLargeError(
            f"flow.grid_shape: {size.grid_points:.3g} grid points (limit {MAX_GRID_POINTS:.0e}): "
            "use a coarser grid, or --force"
        )
    big = size.largest
    if big.array_bytes > MAX_ARRAY_BYTES:
        raise RunTooLargeError(
            f"{big.settings}: the {big.name} needs ~{_gib(big.array_bytes)} of arrays "
            f"(limit {_gib(MAX_ARRAY_BYTES)}): {big.advice}, or --force"
        )
    if size.total_steps > MAX_TOTAL_STEPS:
        slowest = max(size.parts, key=lambda p: p.steps)
        raise RunTooLargeError(
            f"{slowest.settings}: the run integrates {size.total_steps:.3g} steps "
            f"(limit {MAX_TOTAL_STEPS:.0e}; the {slowest.name} {slowest.steps:.3g}): "
            f"{slowest.advice}, or --force"
        )
    return size
