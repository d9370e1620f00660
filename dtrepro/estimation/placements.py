"""Centre placements of the data-driven start: where the family's neurons start (incremental
matching pursuit over a dictionary, uniform in a box, k-means), their static fits to the local
currents, and the choice of P̂ by the information criterion.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from dtrepro.estimation.segment_currents import LocalCurrents
from dtrepro.estimation.settings import EstimatorSettings, FamilySettings
from dtrepro.estimation.static_fit import (
    ProjectedLayoutResidual,
    _whitened_atoms,
    fit_rbf_to_currents,
    neuron_speed_ridge,
    static_fit_cost,
)


def kmeans_centres(points: np.ndarray, k: int, rng: np.random.Generator,
                   iterations: int = 50) -> np.ndarray:
    """k centres (m) of ``points`` (n, 3) by Lloyd's k-means from k distinct random points."""
    points = np.asarray(points, dtype=float)
    if not 1 <= k <= len(points):
        raise ValueError(f"need 1 <= k <= {len(points)} points, got k = {k}")
    centres = points[rng.choice(len(points), k, replace=False)]
    for _ in range(iterations):
        label = np.argmin(((points[:, None] - centres[None]) ** 2).sum(-1), axis=1)
        moved = np.array([points[label == j].mean(0) if np.any(label == j) else centres[j]
                          for j in range(k)])
        if np.allclose(moved, centres):
            break
        centres = moved
    return centres


def spacing_widths(centres: np.ndarray, factor: float, floor_m: float) -> np.ndarray:
    """σ^(0) (m): ``factor`` × the mean nearest-neighbour distance of the centres (≥ floor)."""
    c = np.asarray(centres, dtype=float)
    if len(c) < 2:
        return np.full(len(c), floor_m)
    d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return np.full(len(c), max(factor * float(d.min(axis=1).mean()), floor_m))


def incremental_layouts(samples: LocalCurrents, max_neurons: int, family: FamilySettings,
                        weight_prior_m3ps: float) -> list[tuple[float, np.ndarray]]:
    """Deterministic static starts for P̂ = 1 … ``max_neurons``: neurons added one at a time.

    The dictionary is every centre of a lattice (spacing ``dictionary_spacing_m``) over the box
    of the sample positions grown by ``box_margin_m``, times every width of
    ``dictionary_widths_m``. Neuron k is the atom whose current, orthogonalised against the
    k − 1 neurons before, best explains what they leave of the local currents (in the samples'
    information metric: orthogonal matching pursuit); then the k centres and widths are refined
    together by :func:`scipy.optimize.least_squares` with the weights ω solved linearly at every
    layout (variable projection, :class:`ProjectedLayoutResidual` with its closed-form
    Jacobian: eq (3) is linear in ω, so only the layout is searched, and the ω–σ valley of
    the joint fit is gone), centres bounded by the box grown by a further
    ``box_margin_m``, widths by ``refine_width_range_m``. A zero-mean prior of scale
    ``weight_prior_m3ps`` (m³/s; 0: none) on ω is kept, as in :func:`fit_rbf_to_currents`, and
    (``neuron_speed_prior_factor`` > 0) a zero-mean prior on each neuron's peak speed of scale
    factor × the fastest local current of the samples (:func:`neuron_speed_ridge`), in the
    atom choice and the refinement: an atom the samples barely see (its peak far from the
    tracks) cannot take the weight that would make it faster than anything measured. With
    ``exchange_passes`` > 0 the P̂ layout then goes through exchange passes: each neuron in
    turn is replaced by the atom that best explains what the others leave, all are refined,
    and the swap is kept if the refinement's objective falls (a greedy order can leave a
    neuron in another basin; the earlier P̂ layouts are not exchanged).
    Reads the samples only, and no random draw.

    Returns
    -------
    list of (float, ndarray)
        Per P̂ = 1 … max_neurons: :func:`static_fit_cost` and α (P̂, 5).
    """
    chol = np.linalg.cholesky(samples.information)  # W_s = C_s C_sᵀ
    target = np.einsum("sji,sj->si", chol, samples.currents).reshape(-1)
    weight_ridge = 1.0 / weight_prior_m3ps**2 if weight_prior_m3ps > 0 else 0.0
    speed_scale = family.neuron_speed_prior_factor * float(
        np.linalg.norm(samples.currents, axis=1).max(initial=0.0))
    lower = samples.positions.min(axis=0) - family.box_margin_m
    upper = samples.positions.max(axis=0) + family.box_margin_m
    axes = [np.linspace(lo, hi, max(2, int(round((hi - lo) / family.dictionary_spacing_m)) + 1))
            for lo, hi in zip(lower, upper, strict=True)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    widths = np.asarray(family.dictionary_widths_m)
    atom_centres = np.repeat(lattice, len(widths), axis=0)
    atom_widths = np.tile(widths, len(lattice))
    atoms = _whitened_atoms(samples.positions, chol, atom_centres, atom_widths)
    atom_ridge = neuron_speed_ridge(atom_widths, speed_scale, weight_ridge)

    projected = ProjectedLayoutResidual(samples.positions, chol, target, speed_scale,
                                        weight_ridge)

    def next_atom(layout: np.ndarray) -> np.ndarray:
        """The atom that best explains what ``layout``'s neurons leave (its row [c, σ])."""
        left, orthogonal = target, atoms
        if len(layout):  # what the neurons leave, and the atoms orthogonal to them
            chosen = _whitened_atoms(samples.positions, chol, layout[:, :3], layout[:, 3])
            both = np.c_[target, atoms]
            both = both - chosen @ np.linalg.lstsq(chosen, both, rcond=None)[0]
            left, orthogonal = both[:, 0], both[:, 1:]
        gain = (orthogonal.T @ left) ** 2 / ((orthogonal**2).sum(axis=0) + atom_ridge + 1e-300)
        best = int(np.argmax(gain))
        return np.r_[atom_centres[best], atom_widths[best]]

    def refine(layout: np.ndarray) -> tuple[np.ndarray, float]:
        """All centres and widths refined (weights projected); the layout and its misfit with
        the priors (the refinement's own objective)."""
        k = len(layout)
        low = np.tile(np.r_[lower - family.box_margin_m, family.refine_width_range_m[0]], k)
        high = np.tile(np.r_[upper + family.box_margin_m, family.refine_width_range_m[1]], k)
        x0 = np.clip(layout.reshape(-1), low + 1e-9 * (high - low), high - 1e-9 * (high - low))
        fit = optimize.least_squares(projected.residual, x0, jac=projected.jacobian,
                                     bounds=(low, high), max_nfev=300)
        return fit.x.reshape(-1, 4), 2.0 * float(fit.cost)

    def with_weights(layout: np.ndarray) -> np.ndarray:
        return np.column_stack([projected.weights(layout), layout])

    layout = np.zeros((0, 4))
    out = []
    for _ in range(max_neurons):
        layout, objective = refine(np.vstack([layout, next_atom(layout)]))
        out.append(layout)
    for _ in range(family.exchange_passes):  # P̂'s layout: each neuron swapped for the best atom
        improved = False
        for j in range(len(layout)):
            others = np.delete(layout, j, axis=0)
            swapped, swapped_objective = refine(np.vstack([others, next_atom(others)]))
            if swapped_objective < objective * (1.0 - 1e-6):
                layout, objective, improved = swapped, swapped_objective, True
        out[-1] = layout
        if not improved:
            break
    return [(static_fit_cost(samples, alpha), alpha) for alpha in map(with_weights, out)]


def _fitted_layouts(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                    settings: EstimatorSettings, centres_and_widths: Callable[[], tuple],
                    max_fit_iterations: int) -> list[tuple[float, np.ndarray]]:
    """:func:`fit_rbf_to_currents` from ``n_starts`` layouts of ``centres_and_widths()`` (ω = 0),
    best (lowest :func:`static_fit_cost`) first."""
    out = []
    for _ in range(family.n_starts):
        centres, widths = centres_and_widths()
        alpha0 = np.column_stack([np.zeros(n_neurons), centres, widths])
        alpha, _ = fit_rbf_to_currents(samples, alpha0, settings, max_fit_iterations,
                                       jacobian="numpy")
        out.append((static_fit_cost(samples, alpha), alpha))
    out.sort(key=lambda pair: pair[0])
    return out


def box_placement(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                  settings: EstimatorSettings, rng: np.random.Generator,
                  max_fit_iterations: int) -> list[tuple[float, np.ndarray]]:
    """"box": ``n_starts`` layouts with centres uniform in the box of the sample positions
    grown by ``box_margin_m`` (neurons beside the tracks, where a field's sources usually are),
    equal widths from their spacing, each fitted statically; best first."""
    lower = samples.positions.min(axis=0) - family.box_margin_m
    upper = samples.positions.max(axis=0) + family.box_margin_m

    def layout() -> tuple[np.ndarray, np.ndarray]:
        centres = rng.uniform(lower, upper, (n_neurons, 3))
        return centres, spacing_widths(centres, family.width_spacing_factor,
                                       family.min_start_width_m)

    return _fitted_layouts(samples, n_neurons, family, settings, layout, max_fit_iterations)


def kmeans_placement(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                     settings: EstimatorSettings, rng: np.random.Generator,
                     max_fit_iterations: int) -> list[tuple[float, np.ndarray]]:
    """"kmeans": ``n_starts`` layouts with k-means centres of the sample positions jittered by
    ``centre_jitter_m`` (on the tracks), equal widths from their spacing before the jitter, each
    fitted statically; best first."""

    def layout() -> tuple[np.ndarray, np.ndarray]:
        centres = kmeans_centres(samples.positions, n_neurons, rng)
        widths = spacing_widths(centres, family.width_spacing_factor, family.min_start_width_m)
        return centres + rng.normal(0.0, family.centre_jitter_m, centres.shape), widths

    return _fitted_layouts(samples, n_neurons, family, settings, layout, max_fit_iterations)


def incremental_placement(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                          settings: EstimatorSettings, rng: np.random.Generator,
                          max_fit_iterations: int) -> list[tuple[float, np.ndarray]]:
    """"incremental": the one start of :func:`incremental_layouts` for P̂ = ``n_neurons`` (no
    random draw, no static LM fit)."""
    return [incremental_layouts(samples, n_neurons, family, settings.start_weight_prior_m3ps)[-1]]


def incremental_and_box_placement(samples: LocalCurrents, n_neurons: int,
                                  family: FamilySettings, settings: EstimatorSettings,
                                  rng: np.random.Generator, max_fit_iterations: int
                                  ) -> list[tuple[float, np.ndarray]]:
    """"incremental_and_box": the incremental start first, then the "box" fits best first."""
    return (incremental_placement(samples, n_neurons, family, settings, rng, max_fit_iterations)
            + box_placement(samples, n_neurons, family, settings, rng, max_fit_iterations))


@dataclass(frozen=True)
class CentrePlacement:
    """One centre placement of the data start.

    Attributes
    ----------
    candidates : callable
        ``(samples, n_neurons, family, settings, rng, max_fit_iterations) -> [(cost, α), …]``:
        static starts fitted to the local currents, in the order they are screened.
    deterministic_starts : int
        Leading candidates screened besides the ``n_screened`` best random fits.
    nested_orders : bool
        One pass gives the starts of every P̂ up to the largest (:func:`incremental_layouts`:
        each neuron depends only on those before it), so :func:`select_n_neurons` runs one pass.
    """

    candidates: Callable[..., list[tuple[float, np.ndarray]]]
    deterministic_starts: int = 0
    nested_orders: bool = False


CENTRE_PLACEMENTS: dict[str, CentrePlacement] = {
    "incremental": CentrePlacement(incremental_placement, deterministic_starts=0,
                                   nested_orders=True),
    "box": CentrePlacement(box_placement),
    "kmeans": CentrePlacement(kmeans_placement),
    "incremental_and_box": CentrePlacement(incremental_and_box_placement,
                                           deterministic_starts=1),
}


def centre_placement(name: str) -> CentrePlacement:
    """The placement registered as ``name`` in :data:`CENTRE_PLACEMENTS`."""
    try:
        return CENTRE_PLACEMENTS[name]
    except KeyError:
        raise ValueError(f"{name!r} is not a centre placement; known: "
                         f"{', '.join(CENTRE_PLACEMENTS)}") from None


def static_start_candidates(samples: LocalCurrents, n_neurons: int, family: FamilySettings,
                            settings: EstimatorSettings, rng: np.random.Generator,
                            max_fit_iterations: int = 200) -> list[tuple[float, np.ndarray]]:
    """Static RBF fits to the local currents of ``family.centre_placement``
    (:data:`CENTRE_PLACEMENTS`): "incremental" the one start of :func:`incremental_layouts`;
    "box" / "kmeans" ``n_starts`` layouts fitted by :func:`fit_rbf_to_currents`, best (lowest
    :func:`static_fit_cost`) first; "incremental_and_box" the incremental start, then the box
    fits. Reads the samples only."""
    placement = centre_placement(family.centre_placement)
    return placement.candidates(samples, n_neurons, family, settings, rng, max_fit_iterations)


def select_n_neurons(samples: LocalCurrents, family: FamilySettings,
                     settings: EstimatorSettings, rng: np.random.Generator
                     ) -> tuple[int, dict[int, float]]:
    """P̂ by the Bayesian information criterion of the static fit to the local currents.

    BIC(P) = χ²(P) + 5P ln(3 n_s) (χ² = :func:`static_fit_cost` of the start's static fit: the
    incremental pass, or the best of ``n_starts`` random fits; n_s samples of 3 components): the
    stated rule that a neuron must lower the information-weighted misfit by more than
    5 ln(3 n_s) to be kept. Candidates above n_s are skipped.

    Returns
    -------
    n_neurons : int
        The P̂ of least BIC.
    criterion : dict
        BIC per candidate P̂.
    """
    n_s = samples.positions.shape[0]
    candidates = [p for p in family.select_candidates if p <= n_s]
    nested = []
    if centre_placement(family.centre_placement).nested_orders and candidates:
        # one incremental pass gives the fit of every P̂ up to the largest (the same fits as
        # a pass stopped at each P̂: each neuron depends only on those before it)
        nested = incremental_layouts(samples, max(candidates), family,
                                     settings.start_weight_prior_m3ps)
    criterion = {}
    for p in candidates:
        best = (nested[p - 1][0] if nested
                else min(cost for cost, _ in static_start_candidates(samples, p, family,
                                                                     settings, rng)))
        criterion[p] = best + 5 * p * np.log(3 * n_s)
    if not criterion:
        raise ValueError(f"no select_candidates <= {n_s} samples")
    return min(criterion, key=criterion.get), criterion
