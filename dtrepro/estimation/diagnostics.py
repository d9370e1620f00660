"""What an estimate says of itself: the standard error of the estimated current and the
t-values of its weights, both from the estimate's own covariance.
"""

from __future__ import annotations

import numpy as np

from dtrepro.estimation.results import FlowEstimate
from dtrepro.flow import alpha_from_vector, rbf_velocity


def field_parameter_jacobian(alpha: np.ndarray, free: np.ndarray, points: np.ndarray,
                             step: float = 1e-6) -> np.ndarray:
    """G = ∂v/∂α_free of eq (3) at ``points`` (n, 3), shape (n, 3, n_free), by central
    differences (relative step ``step``)."""
    params = np.asarray(alpha, dtype=float).reshape(-1)
    idx = np.flatnonzero(np.asarray(free, dtype=bool))
    grads = np.empty((len(points), 3, idx.size))
    for col, k in enumerate(idx):
        h = step * max(1.0, abs(params[k]))
        up, down = params.copy(), params.copy()
        up[k] += h
        down[k] -= h
        grads[:, :, col] = (rbf_velocity(points, alpha_from_vector(up))
                            - rbf_velocity(points, alpha_from_vector(down))) / (2 * h)
    return grads


def field_standard_error(alpha: np.ndarray, covariance: np.ndarray, free: np.ndarray,
                         points: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Standard error (m/s) of the estimated current at ``points`` (n, 3): √tr(G C Gᵀ) per point,
    G = ∂v/∂α_free of eq (3) (:func:`field_parameter_jacobian`), C the estimate's covariance of
    the free flow parameters (:attr:`FlowEstimate.covariance`)."""
    n_free = int(np.sum(np.asarray(free, dtype=bool)))
    if covariance.shape != (n_free, n_free):
        raise ValueError("covariance must match the free parameters")
    grads = field_parameter_jacobian(alpha, free, points, step)
    var = np.einsum("nij,jk,nik->n", grads, covariance, grads)
    return np.sqrt(np.maximum(var, 0.0))


def estimate_weight_t_values(estimate: FlowEstimate) -> np.ndarray:
    """|ω_p| / se(ω_p) of an eq (7) estimate (P,), se from its own covariance
    (:attr:`FlowEstimate.covariance`); 0 for a weight that was not free."""
    alpha = np.asarray(estimate.alpha, dtype=float).reshape(-1)
    free_index = np.flatnonzero(estimate.free_mask)
    t = np.zeros(alpha.size // 5)
    variances = np.diag(estimate.covariance)
    for col, k in enumerate(free_index):
        if k % 5 == 0 and np.isfinite(variances[col]):
            t[k // 5] = abs(alpha[k]) / np.sqrt(max(variances[col], 1e-300))
    return t
