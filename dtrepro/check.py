"""Threshold checking: compare a scenario's metrics.json files with its ``thresholds`` section.

Metric names in a threshold are either a bare dotted key (``flow.e_c_mean_mps``), looked up in every
``metrics.json`` under the scenario directory (it must be unique), or ``<path>:<key>`` where
``<path>`` is the stage directory relative to the scenario (``sim/dt:swarm.final_error_max_m``).

Every judged metric must belong to one consistent run of the config and seed being checked: its
stage recorded in the manifest, computed from the same config sections and seed, its files and
inputs unchanged since (:func:`dtrepro.runner.verify_results`). A metric of a stage that does not
fails, and the row names the stage and why (:func:`mixed_stages`).
"""

from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass
from pathlib import Path

from dtrepro.config import Scenario, Threshold

OPS = {"<=": operator.le, "<": operator.lt, ">=": operator.ge, ">": operator.gt}


@dataclass(frozen=True)
class CheckRow:
    metric: str
    value: float | None
    op: str
    bound: float
    paper: str
    passed: bool
    note: str
    stage: str
    provenance: str
    expected: str
    reason: str

    @property
    def gates(self) -> bool:
        """Whether this row decides ``check``'s exit code (not a claim marked expected: fail)."""
        return self.expected == "pass"

    @property
    def status(self) -> str:
        """``pass``, ``FAIL``, ``expected fail`` (marked and failing), ``unexpected pass``."""
        if self.gates:
            return "pass" if self.passed else "FAIL"
        return "unexpected pass" if self.passed else "expected fail"


def collect_metrics(scenario_dir: Path) -> dict[str, dict[str, float]]:
    """All metrics files of a scenario: ``{"flow": {...}, "sim/dt": {...}, ...}``."""
    out: dict[str, dict[str, float]] = {}
    for path in sorted(Path(scenario_dir).rglob("metrics.json")):
        rel = path.parent.relative_to(scenario_dir).as_posix()
        out[rel] = json.loads(path.read_text())
    return out


def lookup(metrics: dict[str, dict[str, float]], name: str) -> tuple[float | None, str]:
    value, note, _ = locate(metrics, name)
    return value, note


def locate(metrics: dict[str, dict[str, float]], name: str) -> tuple[float | None, str, str]:
    """The value of metric ``name``, a note if it is missing or ambiguous, and the folder
    (``flow``, ``sim/dt``, ...) it was read from."""
    if ":" in name:
        where, key = name.split(":", 1)
        folder = metrics.get(where, {})
        value = folder.get(key)
        if value is None:
            if folder.get("irl.admissible") == 0:  # a paper-reading variant whose learner refused
                return None, "not simulated: its learned policy was not admissible", where
            return None, f"missing in {where}/metrics.json", where
        return value, "", where
    hits = [(where, vals[name]) for where, vals in metrics.items() if name in vals]
    if not hits:
        return None, "missing (stage not run?)", ""
    if len(hits) > 1:
        return None, f"ambiguous: in {', '.join(w for w, _ in hits)}; use <path>:{name}", ""
    return hits[0][1], "", hits[0][0]


def evaluate(
    thresholds: list[Threshold],
    metrics: dict[str, dict[str, float]],
    provenance: dict[str, str] | None = None,
) -> list[CheckRow]:
    """One row per threshold; with ``provenance`` (stage -> why its results belong to another
    run) a metric of such a stage fails whatever its value."""
    rows = []
    for th in thresholds:
        value, note, where = locate(metrics, th.metric)
        stage = where.split("/", 1)[0]
        mixed = (provenance or {}).get(stage, "")
        ok = (
            value is not None
            and not mixed
            and not (isinstance(value, float) and math.isnan(value))
            and OPS[th.op](value, th.bound)
        )
        if mixed:
            note = f"stage {stage} is from another run: {mixed}"
        rows.append(
            CheckRow(th.metric, value, th.op, th.bound, th.paper, bool(ok), note, stage, mixed,
                     th.expected, th.reason)
        )
    return rows


def gate_passed(rows: list[CheckRow]) -> bool:
    """``check``'s verdict: every gating row passed (rows marked expected: fail are shown apart
    and do not gate; a mixed-run row gates whatever its mark)."""
    return all(row.passed for row in rows if row.gates or row.provenance)


def mixed_stages(rows: list[CheckRow]) -> dict[str, str]:
    """The stages whose judged metrics belong to another run, with the reason."""
    return {row.stage: row.provenance for row in rows if row.provenance}


def check_scenario(cfg: Scenario, scenario_dir: Path) -> list[CheckRow]:
    """The thresholds of ``cfg`` judged on the results in ``scenario_dir``, each metric also
    required to belong to one consistent run of ``cfg`` (manifest and hashes)."""
    from dtrepro.runner import verify_results

    provenance = verify_results(cfg, Path(scenario_dir))
    return evaluate(cfg.thresholds, collect_metrics(scenario_dir), provenance)
