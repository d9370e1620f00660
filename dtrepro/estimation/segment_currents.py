"""Local currents: piecewise-constant currents fitted on short segments of each vehicle's log
(batched Gauss–Newton over independent segment replays), the samples of the data-driven starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtrepro import dynamics as dyn
from dtrepro.estimation.results import EstimationError
from dtrepro.estimation.twin_model import _segment_function
from dtrepro.survey import SurveyLog


def _segments_excluded(excluded: np.ndarray | None, vehicles: np.ndarray, starts: np.ndarray,
                       length: int) -> np.ndarray:
    """Local-current segments (vehicle, [start, start + length]) holding an excluded sample."""
    if excluded is None:
        return np.zeros(vehicles.size, dtype=bool)
    cols = starts[:, None] + np.arange(length + 1)[None, :]
    return np.asarray(excluded, dtype=bool)[cols, vehicles[:, None]].any(axis=1)


@dataclass(frozen=True)
class LocalCurrents:
    """Current samples along the path from short open-loop replays (the ``local_currents`` start).

    Parameters
    ----------
    positions : ndarray, shape (n_seg, 3)
        Mean measured position of each segment (m): where its current sample is placed.
    currents : ndarray, shape (n_seg, 3)
        Constant current v̂_s (m/s) that best explains the segment.
    information : ndarray, shape (n_seg, 3, 3)
        Inverse covariance of v̂_s (s²/m²), from the segment's Gauss–Newton normal matrix and the
        pooled residual variance.
    start_offsets : ndarray, shape (N, 3)
        Fitted start of each vehicle's first segment minus its measured start (m).
    iterations : int
        Batched Gauss–Newton iterations (all segments linearised together count as one).
    dropped_segments : int
        Segments whose replay went non-finite (:func:`_segment_gauss_newton`), left out of the
        arrays above.
    excluded_segments : int
        Segments holding a sample the data-validity rule excludes (``excluded`` of
        :func:`local_currents`), not fitted.
    segments : ndarray of int, shape (n_seg, 2), optional
        Each kept segment's vehicle and first step in the log (two fits of logs with the same
        steps are compared segment by segment through it).
    """

    positions: np.ndarray
    currents: np.ndarray
    information: np.ndarray
    start_offsets: np.ndarray
    iterations: int
    dropped_segments: int = 0
    excluded_segments: int = 0
    segments: np.ndarray | None = None


def local_currents(
    log: SurveyLog,
    twin_theta: np.ndarray,
    segment_s: float,
    axis_weights: tuple[float, float, float],
    max_segment_iterations: int = 10,
    excluded: np.ndarray | None = None,
) -> LocalCurrents:
    """Piecewise-constant currents along each vehicle's path from the log alone.

    Each vehicle's log is cut into segments of ``segment_s``; on every segment the twin model
    (eq 1, heading re-anchored to the measured yaw, as in eq 4-7) is replayed open loop under an
    unknown constant current v̂_s from an unknown start (position and body velocity: 6 nuisance
    parameters), fitted to the segment's measured positions by batched Gauss–Newton (9 unknowns
    per segment; the segments are independent, so the normal matrices are block diagonal). Short
    replays keep each fit nearly linear, unlike the 60 s replay of eq (7).

    Parameters
    ----------
    log : SurveyLog
        Sensor record (the only data).
    twin_theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        The twin's parameters.
    segment_s : float
        Segment length (s; config ``flow.estimator.init_segment_s``).
    axis_weights : (float, float, float)
        Weights of the x, y, z position errors (1/σ up to a common factor;
        :attr:`EstimatorSettings.axis_weights`).
    max_segment_iterations : int
        Maximum batched Gauss–Newton iterations.
    excluded : ndarray of bool, shape (K+1, N), optional
        Samples the data-validity rule leaves out (:func:`excluded_by_rule`): a segment holding
        one is not fitted (its replay starts afresh, so the next segments stay usable); a
        vehicle whose first segment is excluded gets a zero start offset.

    Returns
    -------
    LocalCurrents
    """
    n, k = log.n_vehicles, log.n_steps
    length = int(round(segment_s / log.dt))
    if length < 5 or length > k:
        raise ValueError(f"segment_s = {segment_s} s gives {length} steps; need 5..{k}")
    per_vehicle = k // length
    theta = np.asarray(twin_theta, dtype=float)
    theta = np.broadcast_to(theta, (n, dyn.N_THETA)) if theta.ndim == 1 else theta
    vehicles = np.repeat(np.arange(n), per_vehicle)
    starts = np.tile(np.arange(per_vehicle) * length, n)
    out = _segments_excluded(excluded, vehicles, starts, length)
    if np.all(out):
        raise EstimationError("local_currents: every segment holds a sample the rule excludes")
    vehicles, starts = vehicles[~out], starts[~out]
    n_seg = vehicles.size
    cols = (starts[:, None] + np.arange(length)[None, :])  # (n_seg, L) steps held
    taus = log.tau_applied[cols, vehicles[:, None]]  # (n_seg, L, 4)
    data = [taus.transpose(2, 0, 1).reshape(dyn.N_INPUT, n_seg * length),
            log.yaw_meas[cols, vehicles[:, None]].reshape(1, n_seg * length),
            np.repeat(theta[vehicles].T, length, axis=1)]
    meas_cols = starts[:, None] + np.arange(length + 1)[None, :]
    measured = log.position_meas[meas_cols, vehicles[:, None]]  # (n_seg, L+1, 3)
    fun = _segment_function(length, float(log.dt), n_seg)
    w = np.tile(np.asarray(axis_weights, dtype=float), length + 1)  # (3 (L+1),)

    def evaluate(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos, jac = fun(z.T, *data)
        pos = np.asarray(pos).T  # (n_seg, 3 (L+1))
        jac = np.asarray(jac).reshape(3 * (length + 1), n_seg, 9).transpose(1, 0, 2)
        r = w * (pos - measured.reshape(n_seg, -1))
        return r, w[None, :, None] * jac

    z = np.zeros((n_seg, 9))
    z[:, 3:6] = measured[:, 0]
    r, jac = evaluate(z)
    z, r, jac, kept, iterations = _segment_gauss_newton(evaluate, z, r, jac,
                                                        max_segment_iterations)
    if not np.any(kept):
        raise EstimationError("local_currents: no segment of the log has a finite "
                              "constant-current fit")
    first = np.flatnonzero(starts == 0)
    start_offsets = np.zeros((n, 3))
    start_offsets[vehicles[first]] = z[first, 3:6] - log.position_meas[0, vehicles[first]]
    r, jac, z = r[kept], jac[kept], z[kept]
    normal = np.einsum("sri,srj->sij", jac, jac)
    dof = r.size - z.size
    variance = float(np.sum(r * r)) / max(dof, 1)
    # only finite blocks reach pinv: its SVD ("Eigenvalues did not converge") failed on the
    # non-finite normal matrices of diverged segments, not on finite ill-conditioned ones
    cov = np.linalg.pinv(normal, hermitian=True)[:, 0:3, 0:3] * variance
    return LocalCurrents(
        positions=measured.mean(axis=1)[kept],
        currents=z[:, 0:3].copy(),
        information=np.linalg.inv(cov),
        start_offsets=start_offsets,
        iterations=iterations,
        dropped_segments=int(n_seg - np.count_nonzero(kept)),
        excluded_segments=int(np.count_nonzero(out)),
        segments=np.stack([vehicles, starts], axis=1)[kept],
    )


def _segment_gauss_newton(
    evaluate, z: np.ndarray, r: np.ndarray, jac: np.ndarray, max_iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Batched Gauss–Newton of :func:`local_currents` with a stated failure rule.

    A segment whose residual or Jacobian is not finite after a step (the submerged twin model of
    eq 1 cannot explain it, e.g. the hull breached the surface during the segment and the replay
    diverged) is put back at its last finite iterate, no longer updated, and reported as not
    kept: its current is dropped instead of poisoning the pooled variance and the normal matrices.

    Parameters
    ----------
    evaluate : callable
        ``z (n_seg, 9) -> (r (n_seg, 3 (L+1)), jac (n_seg, 3 (L+1), 9))``, weighted residuals.
    z, r, jac : ndarray
        Start iterate and its residuals and Jacobian (modified in place).
    max_iterations : int
        Maximum batched iterations.

    Returns
    -------
    z, r, jac : ndarray
        Final iterate, weighted residuals and their Jacobian per segment (finite where kept).
    kept : ndarray of bool, shape (n_seg,)
        Segments with a finite fit at every step (and at the start).
    iterations : int
        Batched iterations (all segments linearised together count as one).
    """

    def finite(res: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
        return np.isfinite(res).all(axis=1) & np.isfinite(jacobian).all(axis=(1, 2))

    kept = finite(r, jac)
    iterations = 0
    while iterations < max_iterations and np.any(kept):
        iterations += 1
        normal = np.einsum("sri,srj->sij", jac[kept], jac[kept])
        grad = np.einsum("sri,sr->si", jac[kept], r[kept])
        # a relative ridge of 1e-10 guards against a (near) singular segment (e.g. at rest)
        ridge = 1e-10 * np.einsum("sii->si", normal)[..., None] * np.eye(9)
        delta = np.zeros_like(z)
        delta[kept] = -np.linalg.solve(normal + ridge, grad[..., None])[..., 0]
        trial = z + delta
        r_new, jac_new = evaluate(trial)
        ok = kept & finite(r_new, jac_new)
        z[ok], r[ok], jac[ok] = trial[ok], r_new[ok], jac_new[ok]
        kept = ok
        # 0.1 mm/s and 0.1 mm: ~1 % of a sample's standard error (~1 cm/s) with cm-class noise
        if not np.any(kept) or np.max(np.abs(delta[kept, 0:6])) < 1e-4:
            break
    return z, r, jac, kept, iterations
