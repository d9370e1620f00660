"""Pipeline stages: each maps (config, input artifacts) to output artifacts via the runner.

Every stage is declared once in :data:`SPECS` (:class:`StageSpec`): the config sections it reads
(their hash, with the seed if it draws random numbers, is its provenance), the artifacts it needs
and from which stage, and the artifacts it writes. The runner (:mod:`dtrepro.runner`) orders the
stages by these needs, refuses inputs computed from another config or seed, and draws the figures;
a stage never imports :mod:`dtrepro.figures`.

``STAGES`` maps a stage name to its function ``(cfg, ctx) -> None``; :func:`pipeline` is the order
of ``dtrepro run`` for a config. Stage modules are imported lazily so ``--help`` stays fast.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from typing import Any

SIM_VARIANTS = (
    "dt", "dt-literal", "no-dt", "no-dt-model", "no-dt-rejection", "no-matching", "matching"
)


def _swarm_survey(cfg: Any) -> bool:
    return cfg.flow.survey.source == "swarm"


def _always(cfg: Any) -> bool:
    return True


@dataclass(frozen=True)
class Need:
    """An artifact ``<stage>/<name>`` a stage reads (only when ``when(cfg)``)."""

    stage: str
    name: str
    when: Callable[[Any], bool] = _always

    @property
    def path(self) -> str:
        """Path relative to the scenario directory (as the manifest records it)."""
        return f"{self.stage}/{self.name}"


@dataclass(frozen=True)
class StageSpec:
    """What a stage reads and writes.

    Attributes
    ----------
    name : str
        Stage name, also its output folder ``<out>/<scenario>/<name>/``.
    module : str
        Module under :mod:`dtrepro.stages` holding ``run(cfg, ctx)``.
    sections : tuple of str
        Top-level config sections the stage reads (directly or through its libraries).
    seeded : bool
        Whether it draws random numbers (then the seed is part of its provenance).
    needs : tuple of Need
        Artifacts of other stages it reads.
    writes : tuple of str
        Artifacts it writes (relative to its folder; ``*`` for a variant folder of ``sim``).
    rng_namespace : str or None
        Name of its random streams if not its own (the survey keeps the flow stage's names, so
        ``flow.survey.source: swarm`` gives the numbers it gave inside the flow stage).
    active : callable
        ``active(cfg)``: whether ``dtrepro run`` runs the stage for this config.
    """

    name: str
    module: str
    sections: tuple[str, ...]
    seeded: bool
    needs: tuple[Need, ...] = ()
    writes: tuple[str, ...] = ()
    rng_namespace: str | None = None
    active: Callable[[Any], bool] = _always

    def needs_for(self, cfg: Any) -> tuple[Need, ...]:
        """The artifacts this stage reads under ``cfg``."""
        return tuple(need for need in self.needs if need.when(cfg))


_PLANT = ("flow", "swarm", "vehicle", "sensors")
_LOOP = (*_PLANT, "obstacles", "safety", "comm", "energy", "control", "matching",
         "change", "sim")

SPECS: dict[str, StageSpec] = {
    spec.name: spec
    for spec in (
        StageSpec(
            "flow",
            "flow",
            sections=_PLANT,
            seeded=True,
            needs=(Need("survey", "log.json", _swarm_survey),),
            writes=("alpha.json", "field.csv", "history.csv", "metrics.json", "timing.json"),
        ),
        StageSpec(
            "topology",
            "topology",
            sections=("swarm", "topology"),
            seeded=False,
            writes=("edges.csv", "summary.json", "metrics.json", "formation.csv", "timing.json"),
        ),
        StageSpec(
            "survey",
            "survey",
            sections=_LOOP,
            seeded=True,
            needs=(Need("topology", "edges.csv"),),
            writes=("log.json",),
            rng_namespace="flow",
            active=_swarm_survey,
        ),
        StageSpec(
            "sim",
            "simulate",
            sections=_LOOP,
            seeded=True,
            needs=(Need("flow", "alpha.json"), Need("topology", "edges.csv")),
            writes=("*/trajectories.csv", "*/ledger.csv", "*/metrics.json", "metrics.json"),
        ),
        StageSpec(
            "energy",
            "energy",
            sections=("energy", "sim"),
            seeded=False,
            needs=(
                Need("sim", "dt/ledger.csv"),
                Need("sim", "no-dt/ledger.csv"),
                Need("sim", "no-dt-model/ledger.csv"),
                Need("sim", "no-dt-rejection/ledger.csv"),
            ),
            writes=("ledger_dt.csv", "ledger_nodt.csv", "ledger_nodt_model.csv",
                    "cumulative.csv", "metrics.json", "sources.json",
                    "rejection/metrics.json"),
        ),
    )
}


def pipeline(cfg: Any) -> tuple[str, ...]:
    """The active stages of ``cfg`` in an order where every stage follows those it needs
    (declaration order among independent ones: flow, topology, sim, energy for a guidance
    survey; topology, survey, flow, sim, energy for the swarm's own windows)."""
    active = [name for name, spec in SPECS.items() if spec.active(cfg)]
    order: list[str] = []
    while active:
        for name in active:
            upstream = {n.stage for n in SPECS[name].needs_for(cfg)} & set(active)
            if upstream <= set(order):
                order.append(name)
                active.remove(name)
                break
        else:  # pragma: no cover - the declarations above have no cycle
            raise RuntimeError(f"stage dependency cycle among {active}")
    return tuple(order)


PIPELINE = ("flow", "topology", "sim", "energy")  # the order for a guidance survey


class _Lazy(dict):
    def __missing__(self, key: str) -> Callable[..., Any]:
        if key not in SPECS:
            raise KeyError(key)
        fn = import_module(f"dtrepro.stages.{SPECS[key].module}").run
        self[key] = fn
        return fn


STAGES: dict[str, Callable[..., Any]] = _Lazy()
