"""The starts of eq (7): weights first, local currents, and the family's data-driven start
(local currents, centre placements, static fits, a screen by a few eq (7) iterations and the
continuation of the best under the identifiability rule).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from dtrepro.estimation.diagnostics import estimate_weight_t_values
from dtrepro.estimation.eq7 import estimate_flow
from dtrepro.estimation.placements import (
    centre_placement,
    select_n_neurons,
    static_start_candidates,
)
from dtrepro.estimation.results import EstimationError, FlowEstimate
from dtrepro.estimation.sampling import excluded_by_rule
from dtrepro.estimation.segment_currents import local_currents
from dtrepro.estimation.settings import EstimatorSettings, FamilySettings
from dtrepro.estimation.static_fit import fit_rbf_to_currents
from dtrepro.survey import SurveyLog


def estimate_flow_weights_first(
    log: SurveyLog,
    twin_theta: np.ndarray,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    weight_iterations: int,
) -> FlowEstimate:
    """Two-phase start of eq (7): the weights ω first (layout fixed), then the full 5P vector.

    From α^(0) with ω = 0 the centre and width columns of L vanish (the derivative of eq (3)
    with respect to c_p and σ_p is proportional to ω_p), so the first full steps are steered by
    the weights alone and, with currents of 0.1-0.3 m/s, LM then crawls along a long valley. The
    weights enter eq (3) linearly and the trajectories only weakly (the guidance holds the path),
    so a few LM iterations on ω alone (``free="weights"``) give a start whose ω is close to the
    best fit for the initial layout; the full estimate starts from there.

    Parameters
    ----------
    log, twin_theta, initial_alpha, settings
        As for :func:`estimate_flow` (``settings.free`` must be "all").
    weight_iterations : int
        Maximum iterations of the weights-only phase (it stops earlier on the stop rule; config
        ``flow.estimator.weight_phase_iterations``).

    Returns
    -------
    FlowEstimate
        The full phase's estimate with ``initial_alpha`` = the given α^(0), ``iterations``,
        ``seconds`` and ``history`` summed / concatenated over both phases (history rows carry
        ``phase`` = "weights" or "all"), ``initial_residual_norm`` at α^(0).
    """
    if settings.free != "all":
        raise ValueError("the two-phase start estimates all parameters in its second phase")
    if weight_iterations < 1:
        raise ValueError("weight_iterations must be >= 1")
    first = estimate_flow(log, twin_theta, initial_alpha,
                          replace(settings, free="weights", max_iterations=weight_iterations))
    # the second phase starts where the first stopped: its α and its start offsets
    second = estimate_flow(log, twin_theta, first.alpha, settings, first.start_offsets)
    history = ([{**h, "phase": "weights"} for h in first.history]
               + [{**h, "phase": "all"} for h in second.history])
    return replace(
        second,
        initial_alpha=first.initial_alpha,
        iterations=first.iterations + second.iterations,
        history=history,
        seconds=first.seconds + second.seconds,
        initial_residual_norm=first.initial_residual_norm,
    )


def estimate_flow_local_currents(
    log: SurveyLog,
    twin_theta: np.ndarray,
    initial_alpha: np.ndarray,
    settings: EstimatorSettings,
    segment_s: float,
) -> FlowEstimate:
    """Eq (7) from a data-driven start: local currents along the path, an RBF fitted to them.

    1. :func:`local_currents`: piecewise-constant currents on ``segment_s`` segments of every
       vehicle's log (short open-loop replays of the twin model, each segment's start state a
       nuisance parameter);
    2. :func:`fit_rbf_to_currents`: the RBF α (layout of ``initial_alpha`` as its start) that
       best fits those samples (static, cheap);
    3. :func:`estimate_flow` (all 5P parameters, the cumulative-window errors of eq 4-7) from
       that α, the start offsets initialised from the first segments' fitted starts.

    Uses the log only (never the truth).

    Returns
    -------
    FlowEstimate
        ``iterations`` = linearisations of eq (7) (step 3 only); ``init_iterations`` = batched
        segment GN iterations + static LM iterations (steps 1-2); ``init_seconds`` their wall
        time; ``seconds`` the total; ``initial_alpha`` the given α^(0).
    """
    if settings.free != "all":
        raise ValueError("the local-currents start estimates all parameters")
    start = time.perf_counter()
    samples = local_currents(log, twin_theta, segment_s, settings.axis_weights,
                             excluded=excluded_by_rule(log, twin_theta, settings))
    alpha1, static_iterations = fit_rbf_to_currents(samples, initial_alpha, settings)
    init_seconds = time.perf_counter() - start
    offsets = samples.start_offsets if settings.estimate_start else None
    fit = estimate_flow(log, twin_theta, alpha1, settings, offsets)
    return replace(
        fit,
        initial_alpha=np.asarray(initial_alpha, dtype=float).reshape(-1, 5).copy(),
        seconds=fit.seconds + init_seconds,
        init_iterations=samples.iterations + static_iterations,
        init_seconds=init_seconds,
    )


def _screen_start(log: SurveyLog, twin_theta: np.ndarray, alpha: np.ndarray,
                  screen: EstimatorSettings, offsets: np.ndarray | None) -> FlowEstimate | None:
    """The screen of one start, or None when eq (7)'s model is not finite at it (a static fit
    whose weights extrapolate to a current the twin replay cannot integrate): that start is
    discarded by the screen, the others compete (stated rule, not a crash)."""
    try:
        return estimate_flow(log, twin_theta, alpha, screen, offsets)
    except ValueError as error:
        if "not finite at the initial parameters" not in str(error):
            raise
        return None


def _least_residual(screened: list[FlowEstimate]) -> int:
    """"residual": the screened start of least residual reached."""
    return int(np.argmin([e.residual_norm for e in screened]))


def _least_gn_minimum(screened: list[FlowEstimate]) -> int:
    """"gn_minimum": of the starts whose Gauss–Newton model predicts a minimum cost ½‖r‖²
    within one residual variance σ̂²/2 of the least predicted one (a χ² difference under 1:
    basins the data cannot tell apart), the one of least residual reached (the nearest to its
    minimum, so the fewest eq 7 iterations left); σ̂² = ‖r‖² / (rows − unknowns) of the best
    predicted start, its own error scale."""
    residuals = np.array([e.residual_norm for e in screened])
    predicted = np.array([e.predicted_min_residual_norm for e in screened])
    best = int(np.argmin(predicted))
    variance = screened[best].residual_variance
    tied = 0.5 * predicted**2 <= 0.5 * predicted[best] ** 2 + 0.5 * variance
    return int(np.flatnonzero(tied)[np.argmin(residuals[tied])])


# ``family.screen_score``: screened estimates -> the index of the one continued
SCREEN_SCORES: dict[str, Callable[[list[FlowEstimate]], int]] = {
    "gn_minimum": _least_gn_minimum,
    "residual": _least_residual,
}


def _screen_choice(screened: list[FlowEstimate], score: str) -> int:
    """The screened start to continue (index), by the rule ``score`` of :data:`SCREEN_SCORES`."""
    return _registered(SCREEN_SCORES, score, "screen score")(screened)


def _registered(registry: dict[str, Any], name: str, what: str) -> Any:
    """``registry[name]``, or a one-line ValueError naming the known entries."""
    try:
        return registry[name]
    except KeyError:
        raise ValueError(f"{name!r} is not a {what}; known: {', '.join(registry)}") from None


def _screen_and_continue(log: SurveyLog, twin_theta: np.ndarray, starts: list[np.ndarray],
                         offsets: list[np.ndarray | None], settings: EstimatorSettings,
                         family: FamilySettings, prior_peak_speed_mps: float = 0.0
                         ) -> tuple[FlowEstimate, int, int, np.ndarray]:
    """Screen the starts by ``screen_iterations`` of eq (7) each; continue the one of least
    ``screen_score`` (the residual reached, or the residual at the minimum of the Gauss–Newton
    model at the screened iterate, :attr:`FlowEstimate.predicted_min_residual_norm`) to the
    stop rule, the layout of a neuron whose weight the screened estimate
    determines to fewer than ``freeze_below_t`` standard errors (eq 7's own covariance) fixed.
    With ``prior_peak_speed_mps`` = S > 0 the continuation (run even when the screen stopped)
    carries the prior on each neuron's peak speed of scale S, its rows in the units of the
    chosen screen's residual scale σ̂ = √(‖r‖² / (rows − unknowns)).

    Returns its estimate (iterations of its screen and continuation, histories concatenated),
    the chosen start's index, the other starts' screen iterations and the frozen neurons (bool).
    """
    screen = replace(settings, max_iterations=min(family.screen_iterations,
                                                  settings.max_iterations))
    screened = [_screen_start(log, twin_theta, alpha, screen, offset)
                for alpha, offset in zip(starts, offsets, strict=True)]
    kept = [k for k, e in enumerate(screened) if e is not None]
    if not kept:
        raise EstimationError("the model is not finite at any screened start")
    chosen = kept[_screen_choice([screened[k] for k in kept], family.screen_score)]
    best = screened[chosen]
    others = sum(e.iterations for e in screened if e is not None) - best.iterations
    left = settings.max_iterations - best.iterations
    frozen = np.zeros(len(best.alpha), dtype=bool)
    prior = prior_peak_speed_mps > 0
    if left < 1 or (not prior and (best.converged
                                   or best.status.startswith(("stalled", "diverged")))):
        return best, chosen, others, frozen
    if prior:  # the continuation minimises eq (7) with the prior, in the screen's own units
        settings = replace(settings, prior_peak_speed_mps=prior_peak_speed_mps,
                           prior_residual_scale=float(np.sqrt(best.residual_variance)))
    if settings.free == "all" and family.freeze_below_t > 0:
        frozen = estimate_weight_t_values(best) < family.freeze_below_t
    # the continuation goes on with the damping the screen ended with (not from the start's)
    damping = best.history[-1].get("damping", settings.lm_initial_damping) if best.history else (
        settings.lm_initial_damping)
    rest = estimate_flow(log, twin_theta, best.alpha,
                         replace(settings, max_iterations=left,
                                 lm_initial_damping=max(float(damping), 0.0)),
                         best.start_offsets, frozen_layout=frozen)
    fit = replace(rest, initial_alpha=best.initial_alpha,
                  iterations=best.iterations + rest.iterations,
                  history=list(best.history) + list(rest.history),
                  seconds=best.seconds + rest.seconds,
                  initial_residual_norm=best.initial_residual_norm)
    return fit, chosen, others, frozen


def estimate_flow_data_start(
    log: SurveyLog,
    twin_theta: np.ndarray,
    n_neurons: int | str,
    settings: EstimatorSettings,
    family: FamilySettings,
    segment_s: float | tuple[float, ...],
    rng: np.random.Generator,
) -> FlowEstimate:
    """Eq (7) from the family's own data-driven start (reads the log only, never the truth).

    1. :func:`local_currents` on segments of each length in ``segment_s`` (s) of the log;
    2. P̂ = ``n_neurons`` or, for "select", :func:`select_n_neurons` (BIC of the static fit to
       the samples of the first length);
    3. :func:`static_start_candidates`: per segment length, ``n_starts`` layouts placed from the
       surveyed positions, each fitted statically to that length's local currents; its
       ``n_screened`` best (static misfit) are screened, ``n_screened`` × lengths in all.
       Short segments give many noisy samples, long ones few samples that average the noise
       but blur the field; which serves a log best is not known in advance (lake config seed:
       3 s, lake seeds 1 and 2: 6 s), and neither the static misfit on one length's samples
       nor eq (7)'s residual at the start says it (ranking by it failed lake seeds 1, 2);
    4. :func:`_screen_and_continue`: ``screen_iterations`` of eq (7) from each, the best
       continued to the stop rule under the identifiability rule: a neuron whose weight the
       screened estimate determines to fewer than ``freeze_below_t`` standard errors
       (:func:`estimate_weight_t_values`, eq 7's own covariance) keeps its centre and width
       (its weight stays free), so eq (7) does not crawl along the valley of a neuron the data
       cannot place; with ``eq7_speed_prior_factor`` > 0 the continuation carries the prior on
       each neuron's peak speed of scale factor × the fastest local current of any length.

    Returns
    -------
    FlowEstimate
        ``iterations``: eq (7) iterations along the chosen start (its screen included);
        ``discarded_screen_iterations``: the other screened starts' eq (7) iterations;
        ``init_iterations``: segment GN iterations; ``selected_n_neurons`` the P̂
        used; ``frozen_neurons`` the neurons the rule froze.
    """
    start = time.perf_counter()
    lengths = (segment_s,) if np.isscalar(segment_s) else tuple(segment_s)
    if not lengths:
        raise ValueError("segment_s needs at least one segment length")
    criterion: dict[int, float] = {}
    starts: list[np.ndarray] = []
    offsets: list[np.ndarray | None] = []
    init_iterations = dropped = 0
    fastest_mps = 0.0
    samples_by_length = {}
    for length in lengths:
        samples = local_currents(log, twin_theta, float(length), settings.axis_weights,
                                 excluded=excluded_by_rule(log, twin_theta, settings))
        samples_by_length[float(length)] = samples
        init_iterations += samples.iterations
        dropped += samples.dropped_segments
        fastest_mps = max(fastest_mps, float(np.linalg.norm(samples.currents, axis=1).max()))
        if n_neurons == "select":
            n_neurons, criterion = select_n_neurons(samples, family, settings, rng)
        candidates = static_start_candidates(samples, int(n_neurons), family, settings, rng)
        kept = family.n_screened + centre_placement(family.centre_placement).deterministic_starts
        starts += [alpha for _, alpha in candidates[:kept]]
        offsets += [samples.start_offsets if settings.estimate_start else None] * min(
            kept, len(candidates))
    init_seconds = time.perf_counter() - start
    fit, chosen, others, frozen = _screen_and_continue(
        log, twin_theta, starts, offsets, settings, family,
        settings.eq7_speed_prior_factor * fastest_mps)
    return replace(
        fit,
        initial_alpha=starts[chosen].copy(),
        seconds=time.perf_counter() - start,
        init_iterations=init_iterations,
        init_seconds=init_seconds,
        discarded_screen_iterations=others,
        selected_n_neurons=int(n_neurons),
        selection_criterion=criterion,
        frozen_neurons=np.flatnonzero(frozen),
        dropped_segments=dropped,
        local_currents=samples_by_length,
    )


# --------------------------------------------------------------------------- one entry point


@dataclass(frozen=True)
class StartInputs:
    """What a start of :data:`START_STRATEGIES` may take besides the log, the twin's parameters
    and the settings (each start reads only its own fields).

    Parameters
    ----------
    family : FamilySettings
        The estimator's family ("data").
    n_neurons : int or "select"
        P̂ ("data").
    segment_s : tuple of float
        Local-current segment lengths (s) of the data start ("data").
    rng : numpy.random.Generator
        The start's random stream ("data": the box and k-means placements draw from it).
    init_segment_s : float
        Segment length (s) of the "local_currents" start.
    weight_phase_iterations : int
        Iterations of the weights phase of "weights_first".
    given_alpha : callable or None
        ``() -> α^(0)`` (P, 5) of the starts from a given layout ("direct", "weights_first",
        "local_currents"); called only by them.
    """

    family: FamilySettings
    n_neurons: int | str
    segment_s: tuple[float, ...]
    rng: np.random.Generator
    init_segment_s: float
    weight_phase_iterations: int
    given_alpha: Callable[[], np.ndarray] | None

    @classmethod
    def from_config(cls, section: Any, n_neurons: int | str, rng: np.random.Generator,
                    given_alpha: Callable[[], np.ndarray] | None) -> StartInputs:
        """The inputs of ``flow.estimator`` (:class:`dtrepro.config.EstimatorConfig`) with the
        resolved P̂, the start's random stream and the given layout's α^(0) (or None)."""
        return cls(FamilySettings.from_config(section.family), n_neurons,
                   tuple(float(s) for s in section.family.segment_s), rng,
                   float(section.init_segment_s), int(section.weight_phase_iterations),
                   given_alpha)

    def initial_alpha(self, start: str) -> np.ndarray:
        """α^(0) of a start from a given layout."""
        if self.given_alpha is None:
            raise ValueError(f"start {start!r} needs a given layout α^(0)")
        return np.asarray(self.given_alpha(), dtype=float).reshape(-1, 5)


def data_start(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
               inputs: StartInputs) -> FlowEstimate:
    """"data": :func:`estimate_flow_data_start` (reads the log only)."""
    return estimate_flow_data_start(log, twin_theta, inputs.n_neurons, settings, inputs.family,
                                    inputs.segment_s, inputs.rng)


def direct_start(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                 inputs: StartInputs) -> FlowEstimate:
    """"direct": :func:`estimate_flow` on all 5P parameters from the given α^(0)."""
    alpha0 = inputs.initial_alpha("direct")
    fit = estimate_flow(log, twin_theta, alpha0, settings)
    return replace(fit, selected_n_neurons=alpha0.shape[0])


def weights_first_start(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                        inputs: StartInputs) -> FlowEstimate:
    """"weights_first": :func:`estimate_flow_weights_first` from the given α^(0)."""
    alpha0 = inputs.initial_alpha("weights_first")
    fit = estimate_flow_weights_first(log, twin_theta, alpha0, settings,
                                      inputs.weight_phase_iterations)
    return replace(fit, selected_n_neurons=alpha0.shape[0])


def local_currents_start(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
                         inputs: StartInputs) -> FlowEstimate:
    """"local_currents": :func:`estimate_flow_local_currents` from the given α^(0)'s layout."""
    alpha0 = inputs.initial_alpha("local_currents")
    fit = estimate_flow_local_currents(log, twin_theta, alpha0, settings, inputs.init_segment_s)
    return replace(fit, selected_n_neurons=alpha0.shape[0])


# every start of eq (7), one signature: (log, twin_theta, settings, inputs) -> FlowEstimate
START_STRATEGIES: dict[str, Callable[[SurveyLog, np.ndarray, EstimatorSettings, StartInputs],
                                     FlowEstimate]] = {
    "data": data_start,
    "direct": direct_start,
    "weights_first": weights_first_start,
    "local_currents": local_currents_start,
}


def estimate(log: SurveyLog, twin_theta: np.ndarray, settings: EstimatorSettings,
             inputs: StartInputs, start: str) -> FlowEstimate:
    """Estimate the flow parameters α from a survey log (eq 4-7) from the start ``start``.

    Parameters
    ----------
    log : SurveyLog
        Sensor record (the only data).
    twin_theta : ndarray, shape (N, N_THETA) or (N_THETA,)
        The twin's vehicle parameters.
    settings : EstimatorSettings
        Solver settings.
    inputs : StartInputs
        What the starts take besides (each reads its own).
    start : str
        A name of :data:`START_STRATEGIES`: "data" (the family's data-driven start, reads the
        log only), or from a given layout α^(0): "direct", "weights_first", "local_currents".

    Returns
    -------
    FlowEstimate
        With ``selected_n_neurons`` the P̂ used.

    Raises
    ------
    ValueError
        ``start`` is not registered (one line naming the known starts).
    """
    strategy = _registered(START_STRATEGIES, start, "start strategy")
    return strategy(log, twin_theta, settings, inputs)
