"""Threshold checking: compare a scenario's metrics.json files with its ``thresholds`` section.

Metric names in a threshold are either a bare dotted key (``flow.e_c_mean_mps``), looked up in every
``metrics.json`` under the scenario directory (it must be unique), or ``<path>:<key>`` where
``<path>`` is the stage directory relative to the scenario (``sim/dt:swarm.final_error_max_m``).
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
    note: str = ""


def collect_metrics(scenario_dir: Path) -> dict[str, dict[str, float]]:
    """All metrics files of a scenario: ``{"flow": {...}, "sim/dt": {...}, ...}``."""
    out: dict[str, dict[str, float]] = {}
    for path in sorted(Path(scenario_dir).rglob("metrics.json")):
        rel = path.parent.relative_to(scenario_dir).as_posix()
        out[rel] = json.loads(path.read_text())
    return out


def lookup(metrics: dict[str, dict[str, float]], name: str) -> tuple[float | None, str]:
    if ":" in name:
        where, key = name.split(":", 1)
        value = metrics.get(where, {}).get(key)
        return (value, "") if value is not None else (None, f"missing in {where}/metrics.json")
    hits = [(where, vals[name]) for where, vals in metrics.items() if name in vals]
    if not hits:
        return None, "missing (stage not run?)"
    if len(hits) > 1:
        return None, f"ambiguous: in {', '.join(w for w, _ in hits)}; use <path>:{name}"
    return hits[0][1], ""


def evaluate(thresholds: list[Threshold], metrics: dict[str, dict[str, float]]) -> list[CheckRow]:
    rows = []
    for th in thresholds:
        value, note = lookup(metrics, th.metric)
        ok = (
            value is not None
            and not (isinstance(value, float) and math.isnan(value))
            and OPS[th.op](value, th.bound)
        )
        rows.append(CheckRow(th.metric, value, th.op, th.bound, th.paper, bool(ok), note))
    return rows


def check_scenario(cfg: Scenario, scenario_dir: Path) -> list[CheckRow]:
    return evaluate(cfg.thresholds, collect_metrics(scenario_dir))
