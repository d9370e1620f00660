"""Where eq (4)-(6) sample the motion-integral errors (windows, instants, pairs), how the rows
of δ^E are stacked, and the data-validity rule of the surface band.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dtrepro import dynamics as dyn
from dtrepro.estimation.settings import EstimatorSettings
from dtrepro.survey import SurveyLog


@dataclass(frozen=True)
class SampleSchedule:
    """Where eq (4)-(5) sample the motion-integral errors (step indices into the log).

    Parameters
    ----------
    window_end_steps : ndarray, shape (M,)
        Step index of t^m, m = 1..M (cumulative windows [t^0, t^m]).
    absolute_steps : ndarray, shape (M, A)
        Step indices of the absolute errors e^A, A per window in (t^{m−1}, t^m], the last at
        t^m (paper: A = 1, at t^m only).
    relative_steps : ndarray, shape (M, S)
        Step indices of t^m_s, s = 1..S, in (t^{m−1}, t^m] (the last is t^m).
    pairs : tuple of (int, int)
        Neighbour pairs (i, j); e^R_ij is about p_ij = p_j − p_i.
    """

    window_end_steps: np.ndarray
    absolute_steps: np.ndarray
    relative_steps: np.ndarray
    pairs: tuple[tuple[int, int], ...]

    @property
    def steps(self) -> np.ndarray:
        """Sorted union of all sampled step indices."""
        return np.unique(np.concatenate([self.absolute_steps.ravel(),
                                         self.relative_steps.ravel()]))


def ring_pairs(n_vehicles: int) -> tuple[tuple[int, int], ...]:
    """The ring (0,1), (1,2), …, (N−1,0) (one pair for N = 2, none for N = 1)."""
    if n_vehicles < 2:
        return ()
    if n_vehicles == 2:
        return ((0, 1),)
    return tuple((i, (i + 1) % n_vehicles) for i in range(n_vehicles))


def sample_schedule(n_steps: int, n_vehicles: int, settings: EstimatorSettings) -> SampleSchedule:
    """The M windows and S relative instants per window over a log of ``n_steps`` steps."""
    m, s = settings.windows, settings.samples_per_window
    n_abs = settings.absolute_samples_per_window
    if n_steps < m * max(s, n_abs):
        raise ValueError(f"a log of {n_steps} steps cannot hold {m} windows x {s} samples")
    ends = np.rint(np.arange(1, m + 1) * n_steps / m).astype(int)
    starts = np.concatenate([[0], ends[:-1]])

    def instants(count: int) -> np.ndarray:
        frac = np.arange(1, count + 1)[None, :] / count
        return np.rint(starts[:, None] + frac * (ends - starts)[:, None]).astype(int)

    rel = instants(s)
    pairs = ring_pairs(n_vehicles) if settings.pairs is None else settings.pairs
    for i, j in pairs:
        if not (0 <= i < n_vehicles and 0 <= j < n_vehicles and i != j):
            raise ValueError(f"invalid pair ({i}, {j}) for {n_vehicles} vehicles")
    return SampleSchedule(ends, instants(n_abs), rel, tuple(pairs))


def _stack_errors(positions: np.ndarray, schedule: SampleSchedule) -> np.ndarray:
    """Stack eq (6) from positions (N, K+1 or sampled, 3) indexed by step: [E^R; E^A] (flat)."""
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    rel_steps = schedule.relative_steps.ravel()
    relative = positions[j_idx][:, rel_steps] - positions[i_idx][:, rel_steps]  # (pairs, MS, 3)
    absolute = positions[:, schedule.absolute_steps.ravel()]  # (N, M A, 3)
    return np.concatenate([relative.reshape(-1), absolute.reshape(-1)])


def _stack_sensitivities(sens: np.ndarray, schedule: SampleSchedule) -> np.ndarray:
    """Rows of L = ∂V^E/∂α in the order of :func:`_stack_errors`; sens is (N, steps, 3, n)."""
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    n = sens.shape[-1]
    rel_steps = schedule.relative_steps.ravel()
    relative = sens[j_idx][:, rel_steps] - sens[i_idx][:, rel_steps]
    absolute = sens[:, schedule.absolute_steps.ravel()]
    return np.concatenate([relative.reshape(-1, n), absolute.reshape(-1, n)], axis=0)


def in_surface_band(log: SurveyLog, twin_theta: np.ndarray, margin_m: float) -> np.ndarray:
    """Samples (K+1, N) whose *measured* depth lies in the twin's own hull band,
    z_meas > −h/2 − ``margin_m``.

    h is the twin's ``hull_height_m`` (θ of the twin, never the plant's): a hull of height h
    centred on z breaches the surface at z > −h/2. There the plant's buoyancy and thrust fade
    with the submerged fraction s(z) = clip(1/2 − z/h, 0, 1)
    (:func:`dtrepro.dynamics.submerged_fraction`), while the twin's eq (1) of eq (4)-(7) is
    submerged (s ≡ 1) and explains the lost buoyancy and thrust by a vertical current (lake,
    swarm survey: −0.11 m/s at z ≈ −0.07 m, s = 0.97).
    """
    theta = np.asarray(twin_theta, dtype=float)
    theta = np.broadcast_to(theta, (log.n_vehicles, dyn.N_THETA)) if theta.ndim == 1 else theta
    breach = -0.5 * theta[:, dyn.THETA_INDEX["hull_height_m"]] - margin_m
    return log.position_meas[:, :, 2] > breach[None, :]


def excluded_by_rule(log: SurveyLog, twin_theta: np.ndarray,
                     settings: EstimatorSettings) -> np.ndarray | None:
    """The samples (K+1, N) the data-validity rule ``settings.surface_band_samples`` leaves
    out (:func:`in_surface_band` for "exclude"), or None for "keep" (every sample used)."""
    return SURFACE_BAND_RULES[settings.surface_band_samples](log, twin_theta,
                                                            settings.surface_band_margin_m)


def _keep_every_sample(log: SurveyLog, twin_theta: np.ndarray, margin_m: float) -> None:
    """"keep": no sample is excluded."""
    return None


# ``surface_band_samples``: (log, twin θ, margin) -> excluded samples (K+1, N) or None
SURFACE_BAND_RULES: dict[str, Callable[[SurveyLog, np.ndarray, float], np.ndarray | None]] = {
    "exclude": in_surface_band,
    "keep": _keep_every_sample,
}


def error_rows_kept(schedule: SampleSchedule, excluded: np.ndarray) -> np.ndarray:
    """Rows of δ^E (eq 6, the order of :func:`_stack_errors`) that the rule keeps (bool).

    The windows of eq (4)-(5) are cumulative, [t^0, t]: an error sampled at t integrates the
    twin's model over everything before it, so a vehicle's errors are left out from its first
    excluded sample on (even after it left the band); a relative error e^R_ij when either vehicle
    is. ``excluded`` is (K+1, N), indexed by step.
    """
    tainted = np.logical_or.accumulate(np.asarray(excluded, dtype=bool), axis=0)
    i_idx = np.array([i for i, _ in schedule.pairs], dtype=int)
    j_idx = np.array([j for _, j in schedule.pairs], dtype=int)
    rel = tainted[schedule.relative_steps.ravel()]  # (M S, N)
    rel_out = (rel[:, i_idx] | rel[:, j_idx]).T  # (pairs, M S)
    abs_out = tainted[schedule.absolute_steps.ravel()].T  # (N, M A)
    return np.repeat(np.concatenate([~rel_out.ravel(), ~abs_out.ravel()]), 3)


def surface_band_exclusion(log: SurveyLog, twin_theta: np.ndarray,
                           settings: EstimatorSettings) -> dict[str, float]:
    """What the data-validity rule does to a log: ``rows_excluded`` (eq 4-5 rows of δ^E left
    out, :func:`error_rows_kept`), ``rows`` (all of them), ``samples_in_band_fraction`` (logged
    samples of every vehicle in the band, :func:`in_surface_band`, whatever the rule)."""
    schedule = sample_schedule(log.n_steps, log.n_vehicles, settings)
    band = in_surface_band(log, twin_theta, settings.surface_band_margin_m)
    excluded = excluded_by_rule(log, twin_theta, settings)
    rows = 3 * (len(schedule.pairs) * schedule.relative_steps.size
                + log.n_vehicles * schedule.absolute_steps.size)
    kept = rows if excluded is None else int(error_rows_kept(schedule, excluded).sum())
    return {"rows_excluded": rows - kept, "rows": rows,
            "samples_in_band_fraction": float(band.mean())}
