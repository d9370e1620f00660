"""Where the survey's vehicles go: the goal of each AUV at every step of the survey.

Two plans (``flow.survey.plan``):

* ``formation`` (the shipped one, the paper's own data source in spirit): every AUV heads for its
  desired position in the formation at the target; its goal is constant.
* ``coverage``: the operating region where e_c is evaluated is shared out over the AUVs in
  strips across x (the AUVs, sorted by their start x, take the strips left to right); in its
  strip each AUV flies ``coverage_legs`` legs along y, spread across the strip, each leg a
  diagonal in depth between the region's deep and shallow levels (the shallow one kept at or
  below ``max_goal_depth_m``), alternating deep-to-shallow and shallow-to-deep between
  neighbours and between legs. The goal is a carrot that moves along this path at the
  guidance's top speed and stops at its end, so the survey's duration and speed are today's.

:func:`coverage_path` and :func:`carrot_goals` are pure geometry (no config, no truth);
:func:`coverage_track_problem` says why a plan cannot be flown (the config refuses it by name).
"""

from __future__ import annotations

import numpy as np


def operating_box(positions: np.ndarray, margin_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box of ``positions`` (m, (k, 3): the starts and the desired final positions) grown by
    ``margin_m`` (3,), its top capped at the surface z = 0: where e_c is evaluated."""
    pts = np.asarray(positions, dtype=float)
    margin = np.asarray(margin_m, dtype=float)
    lower, upper = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    upper[2] = min(upper[2], 0.0)
    return lower, upper


def _levels(lower: np.ndarray, upper: np.ndarray, max_goal_depth_m: float) -> tuple[float, float]:
    """The deep and shallow depths of the legs: a quarter of the region's height inside its
    bottom and top, the shallow one at or below ``max_goal_depth_m``."""
    height = upper[2] - lower[2]
    deep = lower[2] + 0.25 * height
    shallow = min(upper[2] - 0.25 * height, max_goal_depth_m)
    return deep, max(shallow, deep)


def coverage_path(starts: np.ndarray, lower: np.ndarray, upper: np.ndarray, legs: int,
                  max_goal_depth_m: float) -> list[np.ndarray]:
    """Each AUV's coverage path: its start, then its legs' end points (m), one (k, 3) array per
    AUV (module docstring)."""
    starts = np.asarray(starts, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    n = starts.shape[0]
    width = (upper[0] - lower[0]) / n
    deep, shallow = _levels(lower, upper, max_goal_depth_m)
    paths: list[np.ndarray] = [np.zeros((0, 3))] * n
    for strip, i in enumerate(np.argsort(starts[:, 0], kind="stable")):
        left = lower[0] + strip * width
        near_low = abs(starts[i, 1] - lower[1]) <= abs(starts[i, 1] - upper[1])
        ends = (lower[1], upper[1]) if near_low else (upper[1], lower[1])
        points = [starts[i]]
        for leg in range(legs):
            x = left + (leg + 0.5) * width / legs
            y0, y1 = ends if leg % 2 == 0 else ends[::-1]
            z0, z1 = (deep, shallow) if (strip + leg) % 2 == 0 else (shallow, deep)
            points += [np.array([x, y0, z0]), np.array([x, y1, z1])]
        paths[i] = np.array(points)
    return paths


def path_length_m(path: np.ndarray) -> float:
    """Length of a polyline (k, 3) (m)."""
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def carrot_goals(paths: list[np.ndarray], speed_mps: float, dt_s: float,
                 n_steps: int) -> np.ndarray:
    """The goal of every AUV at every step (n_steps, N, 3): the point at arc length
    min(speed × t, path length) along its path, t = k dt."""
    goals = np.empty((n_steps, len(paths), 3))
    travelled = speed_mps * dt_s * np.arange(n_steps)
    for i, path in enumerate(paths):
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        s = np.minimum(travelled, arc[-1])
        for axis in range(3):
            goals[:, i, axis] = np.interp(s, arc, path[:, axis])
    return goals


def coverage_track_problem(starts: np.ndarray, lower: np.ndarray, upper: np.ndarray, legs: int,
                           max_goal_depth_m: float, speed_mps: float,
                           duration_s: float) -> tuple[str, str] | None:
    """(field, reason) when the coverage plan cannot be flown in the survey, else None: its
    longest path is longer than the survey covers at the guidance's top speed, or the region
    lies above ``max_goal_depth_m`` (its legs would leave it)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    if lower[2] > max_goal_depth_m:
        return ("flow.survey.max_goal_depth_m",
                f"{max_goal_depth_m:g} m is below the whole operating region (its bottom is at "
                f"{lower[2]:.3g} m): the coverage legs would leave it")
    paths = coverage_path(starts, lower, upper, legs, max_goal_depth_m)
    longest = max(path_length_m(p) for p in paths)
    reach = speed_mps * duration_s
    if longest > reach:
        return ("flow.survey.coverage_legs",
                f"{legs} legs need {longest:.3g} m of track, but flow.survey.duration_s x "
                f"guidance_max_speed_mps covers {reach:.3g} m")
    return None
