"""The reading switches: every place where the project reads the paper one way and offers another.

Each :class:`ReadingSwitch` names a config key path, the value that is the paper's own reading, and
what the key means. The registry is the one list the runner records in every stage's
``metrics.json`` (under ``"readings"``, only the keys of the sections that stage reads), the report
tables, and ``sweeps/readings.yaml`` sweeps. A scenario that sets a key away from the paper's value
runs under an *easier* (or simply different) reading, and :func:`departures` says so.

To add a switch: a ``Literal`` config field whose default is the paper's reading, one entry here,
a row in ``docs/paper-mapping.md`` and a case in ``sweeps/readings.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ReadingSwitch:
    """One reading switch.

    Attributes
    ----------
    path : str
        Dotted config key path (``"comm.own_position.kind"``).
    paper : Any
        The value that is the paper's reading.
    meaning : str
        One line: what the switch chooses between.
    """

    path: str
    paper: Any
    meaning: str

    @property
    def section(self) -> str:
        """The top-level config section the key lives in."""
        return self.path.split(".", 1)[0]


READINGS: tuple[ReadingSwitch, ...] = (
    ReadingSwitch(
        "flow.survey.source",
        "swarm",
        "eq (4)'s data: the swarm's own windows (paper) or a separate guidance survey",
    ),
    ReadingSwitch(
        "flow.survey.swarm_depth",
        "mission",
        "source 'swarm': the swarm flies its own mission (paper) or the same mission with the "
        "target lowered below the surface band (the submerged twin explains its data)",
    ),
    ReadingSwitch(
        "flow.survey.swarm_pace",
        "mission",
        "source 'swarm': the leader heads for p_t at once (paper) or the same mission flown in "
        "legs whose leader target advances at swarm_pace_mps",
    ),
    ReadingSwitch(
        "flow.estimator.current_at",
        "measured",
        "eq (4) integrates v^c at the AUV's measured position (paper) or along the model's path",
    ),
    ReadingSwitch(
        "flow.estimator.surface_band_samples",
        "exclude",
        "eq (4)-(7)'s data: samples the submerged eq (1) can explain (paper's model; a vehicle's "
        "errors left out from its first measured depth in the twin's hull band on) or every one",
    ),
    ReadingSwitch(
        "flow.estimator.family.start",
        "data",
        "the estimator's start: k-means along the tracks + local currents (paper: reads no truth) "
        "or the truth's own layout, shifted and widened",
    ),
    ReadingSwitch(
        "flow.estimator.family.n_neurons",
        "known",
        "P̂: the truth's neuron count ('known', the model order known), an int, or 'select' (BIC)",
    ),
    ReadingSwitch(
        "comm.own_position.kind",
        "twin",
        "eq (9) outside the sync part: the twins' positions p̂_i (paper) or the AUV's own position",
    ),
    ReadingSwitch(
        "comm.own_position.twin_input",
        "twin_policy",
        "p̂_i of eq (9) (own_position twin): the virtual twin driven by τ̂* (paper) or an on-board "
        "copy integrating the AUV's measured velocity / applied thrust",
    ),
    ReadingSwitch(
        "energy.T_b_reading",
        "bit_duration",
        "Table 1's 'T_b 10^3 bps': T_b = the bit duration 1/bit_rate (paper) or the number 1e3",
    ),
    ReadingSwitch(
        "control.barrier.kind",
        "eq10",
        "eq (10)'s barriers: the term k/g² switched off smoothly, gain T²/(4r) (paper), the "
        "earlier potential field (hard cut, capped gradient, gain 1e-3), or none (no barrier term "
        "at all: a test of what they carry)",
    ),
    ReadingSwitch(
        "control.barrier.pair.kind",
        "filtered",
        "eq (10)'s ‖p_i − p_j‖ in the pair term: the filtered relative position of each sensed "
        "neighbour (what a vehicle can know of it) or the raw sensed positions (noise-kicked)",
    ),
    ReadingSwitch(
        "control.policy.kind",
        "thrust",
        "eq (11)/(17): the IRL learns the thrust τ_i on the twin's 4-DOF model (paper) or an "
        "acceleration turned into thrust by the twin's inverse dynamics",
    ),
    ReadingSwitch(
        "control.policy.table1_norm",
        "function_rms",
        "Table 1's rule ‖V^n − V^(n−1)‖ ≤ δ_V, ‖τ^n − τ^(n−1)‖ ≤ δ_τ on the functions (RMS over "
        "the twin data, paper) or on the Euclidean norms of their basis weights (thrust policy)",
    ),
    ReadingSwitch(
        "control.policy.stop_rule",
        "table1",
        "the thrust policy iteration stops at Table 1's rule (paper) or runs on until a relative "
        "tolerance also holds (in practice the iteration cap)",
    ),
    ReadingSwitch(
        "flow.estimator.twin_parameters",
        "prior",
        "eq (7) with the twin's prior parameters (paper) or the twin's mass, added mass and "
        "damping estimated with the flow from the same survey (model error kept out of the field)",
    ),
    ReadingSwitch(
        "energy.model",
        "paper",
        "E_total as printed (paper) or with Thorp absorption",
    ),
)


@dataclass(frozen=True)
class EngineeringOption:
    """A ``Literal`` config switch that is not a reading of the paper: an engineering choice.

    The paper says nothing either way (a solver, a cache, a medium-access scheme); no claim
    depends on which value a scenario takes, so the runner does not record it as a reading.

    Attributes
    ----------
    path : str
        Dotted config key path.
    meaning : str
        One line: what the option chooses between.
    """

    path: str
    meaning: str


#: every ``Literal`` switch of the schema that is not in :data:`READINGS` is listed here
#: (``tests/test_structure.py`` holds both lists against the schema)
ENGINEERING_OPTIONS: tuple[EngineeringOption, ...] = (
    EngineeringOption(
        "control.policy.initial_policy",
        "the thrust policy iteration's admissible start W_τ⁰: the LQR gain of the twin's "
        "linearisation at the formation point (twin_lqr) or the hand PD gains (hand_pd)",
    ),
    EngineeringOption(
        "control.policy.drag_feature_speed",
        "the body velocities the thrust policy's drag features are evaluated at: clipped to the "
        "range of the vehicle's twin IRL data (data_range) or the raw ones (unbounded)",
    ),
    EngineeringOption(
        "flow.truth",
        "the ground truth the estimate is judged against (an experiment, not a reading of the "
        "method): the paper's RBF class, out-of-class vortex or tidal fields, or a random ocean",
    ),
    EngineeringOption(
        "flow.survey.plan",
        "source 'guidance': where the stand-in survey's AUVs go (an experiment design, not a "
        "reading: the paper's data are the swarm's own mission): to the formation, or coverage "
        "legs over the operating region",
    ),
    EngineeringOption(
        "flow.estimator.backend",
        "how eq (7)'s replay is evaluated: CasADi's virtual machine or C compiled once per "
        "machine and cached (the same expression, equal to rounding)",
    ),
    EngineeringOption(
        "flow.estimator.method",
        "eq (7)'s step: Gauss-Newton safeguarded by Levenberg-Marquardt damping and a line "
        "search, or the literal undamped step (which diverges from poor starts)",
    ),
    EngineeringOption(
        "flow.estimator.lm_acceleration",
        "the LM step alone or with the geodesic acceleration of Transtrum & Sethna (2012)",
    ),
    EngineeringOption(
        "flow.estimator.free",
        "eq (7) estimates all 5P parameters of alpha or the weights only (layout held)",
    ),
    EngineeringOption(
        "flow.estimator.start_strategy",
        "with family.start 'truth_layout': eq (7) from the given layout directly, weights "
        "first, or from local currents (the paper gives no start)",
    ),
    EngineeringOption(
        "flow.estimator.family.centre_placement",
        "data start: where the family's neurons start (dictionary pursuit, a box, k-means, or "
        "the pursuit and the box together; the paper gives no start)",
    ),
    EngineeringOption(
        "control.rejection.kind",
        "the no-dt-rejection baseline's disturbance rejection (not a reading: the paper's no-dt "
        "has none): a disturbance observer on the measured velocities, or integral action on "
        "the measured formation and target error",
    ),
    EngineeringOption(
        "comm.channel.kind",
        "the medium eq (9)'s messages cross (an experiment, not a reading: the paper's channel is "
        "ideal): every message at once, or one shared acoustic medium with TDMA, delay and loss",
    ),
    EngineeringOption(
        "comm.channel.medium_access",
        "acoustic channel: how the AUVs share the medium (TDMA, one slot per AUV per round)",
    ),
    EngineeringOption(
        "comm.channel.energy_per",
        "acoustic channel: one broadcast per slot (amplifier term at the farthest planned "
        "neighbour, electronics term at each receiver) or one E_total message per planned link",
    ),
    EngineeringOption(
        "comm.channel.loss.kind",
        "acoustic channel: per-receiver loss (none, Bernoulli, Gilbert-Elliott bursts, or a "
        "delivery-ratio-vs-distance table)",
    ),
    EngineeringOption(
        "comm.channel.payload",
        "acoustic channel: what an AUV with a twin sends of itself, its twin's state (its "
        "filtered estimate) or its latest raw measurement",
    ),
    EngineeringOption(
        "comm.channel.periodic_sync_part",
        "acoustic channel, periodic sync: the sync part lasts at least one full TDMA round "
        "(full_rounds) or holds only the slots that start within comm.sync_s (slot_starts)",
    ),
    EngineeringOption(
        "swarm.formation.kind",
        "the shape of a generated formation (ring, lattice, wedge, ellipse; an extension for "
        "swarms of any size: the paper's four AUVs are written by hand)",
    ),
    EngineeringOption(
        "swarm.formation.start.kind",
        "how a generated formation's start positions are laid out (a seeded jittered lattice)",
    ),
    EngineeringOption(
        "comm.sync.kind",
        "when the AUVs transmit (an extension, not a reading: eq 9 is periodic): the sync part "
        "of every window T_w, or event-triggered by the sender's own prediction error",
    ),
    EngineeringOption(
        "flow.estimator.family.screen_score",
        "data start: which screened start eq (7) continues (least residual at its Gauss-Newton "
        "model's minimum, or least residual reached)",
    ),
)


_ABSENT = object()


def _get(cfg_dump: dict, path: str) -> Any:
    """The value at ``path``, or ``_ABSENT`` where a section on the way does not hold the key (a
    switch inside an alternative that is not chosen: ``control.policy.stop_rule`` under
    ``policy.kind: acceleration``)."""
    node: Any = cfg_dump
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return _ABSENT
        node = node[part]
    return node


def reading_values(cfg_dump: dict, sections: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The value of every reading switch in a resolved config (``Scenario.model_dump()``).

    A switch inside an alternative the config does not choose is left out (the alternative's
    ``kind`` is itself a switch and says which was chosen).

    Parameters
    ----------
    cfg_dump : dict
        The resolved config as a plain dict.
    sections : tuple of str, optional
        Only switches of these top-level sections (a stage's declared sections); all if None.
    """
    out = {}
    for r in READINGS:
        if sections is None or r.section in sections:
            value = _get(cfg_dump, r.path)
            if value is not _ABSENT:
                out[r.path] = value
    return out


def departures(cfg_dump: dict) -> dict[str, tuple[Any, Any]]:
    """The switches set away from the paper's reading: ``{path: (value, paper value)}`` (a switch
    inside an alternative not chosen is not one: the alternative's ``kind`` is)."""
    out = {}
    for r in READINGS:
        value = _get(cfg_dump, r.path)
        if value is not _ABSENT and value != r.paper:
            out[r.path] = (value, r.paper)
    return out


#: the sections whose switches the ``dt-literal`` closed-loop variant sets to the paper's reading:
#: the controller's (policy input, barriers) and eq (9)'s (own position, the twin's input)
CONTROLLER_SECTIONS: tuple[str, ...] = ("control", "comm")


def at_paper_reading(cfg_dump: dict, sections: tuple[str, ...]) -> dict:
    """A copy of a resolved config (``Scenario.model_dump(mode="json")``) with every reading
    switch of ``sections`` set to the paper's value; the caller validates it.

    A ``kind`` switch that changes replaces its section with ``{"kind": paper}`` (the paper's
    alternative at its schema defaults: the other alternative's knobs do not belong to it); a
    switch whose section is missing (inside an alternative just chosen) creates it. The
    registry lists a ``kind`` before the switches inside its alternative.
    """
    import copy

    out = copy.deepcopy(cfg_dump)
    for r in READINGS:
        if r.section not in sections:
            continue
        *parents, leaf = r.path.split(".")
        node = out
        for part in parents[:-1]:
            node = node.setdefault(part, {})
        if leaf == "kind" and parents:
            section = node.get(parents[-1])
            if not isinstance(section, dict) or section.get("kind") != r.paper:
                node[parents[-1]] = {"kind": r.paper}
            continue
        if parents:
            node = node.setdefault(parents[-1], {})
        node[leaf] = r.paper
    return out
