"""Ocean generators for tests and benchmarks: seeded random truths inside the model class.

A *random ocean* is a truth "alpha*" of the paper's class (eq 2-3) that nobody tuned: P* Gaussian
neurons with centres uniform in the swarm's workspace (grown by a margin), widths uniform in a
range, and one ADCP reading — a point drawn uniformly in the workspace (never above the surface
z = 0), a direction uniform on the sphere, a log-uniform speed — that the field reproduces exactly
(the weights are the minimum-norm solution of ``v(p_c) = v^c``,
:func:`dtrepro.flow.rbf_truth_for_scenario`, the same solve as the scenario truths). Everything
follows from the ocean's own seed; the scenario's root seed (sensor noise) is independent of it,
so one ocean can be surveyed under many noise seeds.

Acceptance rule (stated, not tuned): the min-norm weights of neurons that are all far from p_c are
huge, and the field elsewhere is then orders of magnitude faster than its own reading. A draw is
accepted when the mean speed over the workspace (on a :data:`SPEED_CHECK_GRID` grid) lies within
``[1/r, r]`` times the reading speed (``r = max_speed_ratio``, default 3); otherwise the next draw
of the same generator is taken. About 80 % of the draws pass in the three shipped geometries.

The out-of-class truths (:class:`dtrepro.flow.VortexField`, :class:`dtrepro.flow.TidalField`) are
built from their config sections by :func:`dtrepro.stages.common.true_field`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtrepro.flow import RBFField, field_on_grid, rbf_truth_for_scenario

__all__ = [
    "SPEED_CHECK_GRID",
    "RandomOcean",
    "RandomOceanSettings",
    "draw_random_ocean",
]

SPEED_CHECK_GRID = (9, 9, 5)
"""Points per axis (x, y, z) of the workspace grid on which a draw's mean speed is checked."""


@dataclass(frozen=True)
class RandomOceanSettings:
    """The ranges of a random ocean (built from ``flow.random`` by :meth:`from_config`).

    Attributes
    ----------
    seed : int
        The ocean's own seed (``numpy.random.default_rng``).
    neuron_count_range : (int, int)
        P* is drawn uniformly from ``[lo, hi]`` inclusive (lo >= 3: the reading has 3 components).
    width_range_m : (float, float)
        sigma_p uniform in ``[lo, hi]`` (m).
    reading_speed_range_mps : (float, float)
        |v^c| log-uniform in ``[lo, hi]`` (m/s).
    margin_m : float
        The centres' box is the workspace grown by this on every side (m).
    speed_ratio : float
        Acceptance: workspace mean speed within ``[1/ratio, ratio]`` x |v^c|.
    draw_limit : int
        Draws tried before :func:`draw_random_ocean` gives up.
    """

    seed: int
    neuron_count_range: tuple[int, int]
    width_range_m: tuple[float, float]
    reading_speed_range_mps: tuple[float, float]
    margin_m: float
    speed_ratio: float
    draw_limit: int

    @classmethod
    def from_config(cls, section) -> RandomOceanSettings:
        """From a :class:`dtrepro.config.RandomOceanConfig` (``flow.random``)."""
        return cls(
            seed=int(section.seed),
            neuron_count_range=(int(section.n_neurons[0]), int(section.n_neurons[1])),
            width_range_m=(float(section.width_m[0]), float(section.width_m[1])),
            reading_speed_range_mps=(
                float(section.adcp_speed_mps[0]),
                float(section.adcp_speed_mps[1]),
            ),
            margin_m=float(section.workspace_margin_m),
            speed_ratio=float(section.max_speed_ratio),
            draw_limit=int(section.max_draws),
        )


@dataclass(frozen=True)
class RandomOcean:
    """One accepted draw.

    Attributes
    ----------
    field : RBFField
        The truth alpha* (eq 2-3).
    reading_position_m, reading_velocity_mps : (3,) ndarray
        The ADCP reading p_c (m), v^c (m/s) that ``field`` reproduces exactly.
    draws : int
        How many draws it took (1 = the first was accepted).
    workspace_speed_mean_mps : float
        Its mean speed over the workspace grid (m/s), the quantity of the acceptance rule.
    """

    field: RBFField
    reading_position_m: np.ndarray
    reading_velocity_mps: np.ndarray
    draws: int
    workspace_speed_mean_mps: float


def _one_draw(
    rng: np.random.Generator,
    settings: RandomOceanSettings,
    lower_m: np.ndarray,
    upper_m: np.ndarray,
) -> tuple[RBFField, np.ndarray, np.ndarray]:
    """Draw neurons and a reading, solve the weights; ``(field, p_c, v^c)``."""
    lo_n, hi_n = settings.neuron_count_range
    n_neurons = int(rng.integers(lo_n, hi_n + 1))
    margin = settings.margin_m
    centres = rng.uniform(lower_m - margin, upper_m + margin, size=(n_neurons, 3))
    widths = rng.uniform(*settings.width_range_m, size=n_neurons)
    reading_upper = upper_m.copy()
    reading_upper[2] = min(upper_m[2], 0.0)  # an ADCP reads below the surface
    position = rng.uniform(lower_m, reading_upper)
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    log_lo, log_hi = np.log(settings.reading_speed_range_mps)
    speed = float(np.exp(rng.uniform(log_lo, log_hi)))
    velocity = speed * direction
    return rbf_truth_for_scenario(centres, widths, position, velocity), position, velocity


def draw_random_ocean(
    settings: RandomOceanSettings, workspace_lower_m: np.ndarray, workspace_upper_m: np.ndarray
) -> RandomOcean:
    """Draw the random ocean of ``settings.seed`` over a workspace box.

    Parameters
    ----------
    settings : RandomOceanSettings
        Ranges and seed.
    workspace_lower_m, workspace_upper_m : (3,) arrays
        Opposite corners of the scenario's workspace (m): the box of the start positions, the
        target and the desired final positions (:func:`dtrepro.stages.common.workspace_box`).

    Returns
    -------
    RandomOcean
        The first draw that meets the acceptance rule (module docstring).

    Raises
    ------
    ValueError
        If no draw in ``settings.draw_limit`` is accepted, or the box is inverted.
    """
    lower = np.asarray(workspace_lower_m, dtype=float).reshape(3)
    upper = np.asarray(workspace_upper_m, dtype=float).reshape(3)
    if np.any(upper < lower) or lower[2] > 0.0:
        raise ValueError(f"workspace box is inverted or above the surface: {lower}, {upper}")
    rng = np.random.default_rng(settings.seed)
    for draw in range(1, settings.draw_limit + 1):
        try:
            field, position, velocity = _one_draw(rng, settings, lower, upper)
        except ValueError:  # a rank-deficient reading system: draw again
            continue
        _, v = field_on_grid(field, lower, upper, SPEED_CHECK_GRID)
        mean_speed = float(np.linalg.norm(v, axis=1).mean())
        ratio = mean_speed / float(np.linalg.norm(velocity))
        if 1.0 / settings.speed_ratio <= ratio <= settings.speed_ratio:
            return RandomOcean(field, position, velocity, draw, mean_speed)
    raise ValueError(
        f"random ocean seed {settings.seed}: no draw in {settings.draw_limit} has a workspace "
        f"mean speed within {settings.speed_ratio:g}x of its reading (flow.random.max_draws)"
    )
