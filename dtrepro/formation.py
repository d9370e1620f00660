"""Formation geometry from the paper's offsets γ_ij (READING-NOTES: γ_ij = p_j − p_i)."""

from __future__ import annotations

import numpy as np


def formation_offsets(ring_offsets_m: np.ndarray | list) -> np.ndarray:
    """Desired position of every AUV relative to the leader (AUV 1), shape (N, 3).

    ``ring_offsets_m`` are γ_12, γ_23, …, γ_N1 (each γ_ij = p_j − p_i); the last one closes the ring
    and is only checked (the config validator rejects rings that do not close).
    """
    g = np.asarray(ring_offsets_m, dtype=float)
    rel = np.zeros((g.shape[0], 3))
    rel[1:] = np.cumsum(g[:-1], axis=0)
    return rel


def desired_positions(target_m: np.ndarray | list, ring_offsets_m: np.ndarray | list) -> np.ndarray:
    """Desired final positions (N, 3) when the leader sits at the target p_t."""
    return np.asarray(target_m, dtype=float)[None, :] + formation_offsets(ring_offsets_m)


def ring_edges(n: int) -> list[tuple[int, int]]:
    """The paper's ring 1-2-…-N-1 as 0-based undirected edges (i < j)."""
    return sorted({tuple(sorted((k, (k + 1) % n))) for k in range(n)})


def distance_matrix(points: np.ndarray) -> np.ndarray:
    diff = points[:, None, :] - points[None, :, :]
    return np.linalg.norm(diff, axis=-1)
