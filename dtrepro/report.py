"""The paper-vs-reproduced report: ``OUT/report/index.html`` and ``report.md``.

The report reads files only; it computes no science. Its inputs:

- each scenario's thresholds (``metric``, ``op``, ``bound``, ``paper``) from its config: one row of
  the claims table per threshold, grouped by the paper's claim it tests (:data:`CLAIMS`);
- ``OUT/<scenario>/**/metrics.json`` and ``manifest.json`` of a normal ``dtrepro run`` (ours on the
  config seed, judged by :func:`dtrepro.check.check_scenario`; versions, seed, config hash, stage
  timings) and every PNG under ``OUT/<scenario>/``;
- with ``sweep_dir`` (``--sweep``), a seeds sweep of ``dtrepro sweep``: ``points.csv`` (one row per
  point; ``m:<stage>:<key>`` metric columns, ``pass:<threshold metric>`` flags 1 / 0 / empty) and
  ``summary.csv`` (long format ``scenario, group, n_points, n_ok, column, mean, std, p5, p50, p95,
  pass_rate``): the pass count over the seeds, the summary's pass rate and its 5-95 % band;
- with ``readings_dir`` (``--readings``), a readings sweep: one row per swept assignment (the
  summary's ``group``, ``k1=v1;k2=v2``), one column per claim, each cell the number of points on
  which every threshold of the claim passed and the median (p50) of the claim's first metric;
- with ``oceans_dir`` (``--oceans``), the random- and out-of-class-ocean benchmark of
  ``bench/flow_oceans.py``: its ``summary.md`` (tables and verdicts, the bars marked as not
  reproducing shown apart), included as it is;
- ``docs/paper-mapping.md``, split into its ``##`` sections; each claim links the sections of the
  equations it rests on, each reading switch the section that explains it. An installed wheel has
  no ``docs/``: the report then says so.

When ``summary.csv`` is absent its statistics are formed from ``points.csv`` by
:func:`column_statistics` as ``dtrepro sweep`` forms them (numpy's linear percentiles over the ok
points; pass rate = passes over the points with a flag).

The reading a claim rests on is every switch of the config sections the claim depends on (a field
typed ``Literal`` or ``bool`` in :mod:`dtrepro.config`, so a switch added later appears by itself)
plus the claim's named numeric readings (``energy.bit_rate_bps``, ``comm.sync_s``, ...), with the
value of the scenario's config.
"""

from __future__ import annotations

import base64
import csv
import html
import math
import os
import re
import types
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel

from dtrepro.check import CheckRow, check_scenario
from dtrepro.config import Scenario, config_hash, load_scenario

REPO_ROOT = Path(__file__).resolve().parent.parent
PAPER_MAPPING = REPO_ROOT / "docs" / "paper-mapping.md"
#: config switches that choose an implementation, not a reading of the paper
IMPLEMENTATION_SWITCHES = frozenset({"flow.estimator.backend"})


class ReportError(ValueError):
    """A report input that cannot be used (missing file, malformed table); one-line message."""


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, the config sections and readings it rests on, its equations.

    ``topics`` name ``docs/paper-mapping.md`` sections: ``"eq N"`` for a section whose heading
    covers equation N, or a heading's title (``"energy"``).
    """

    key: str
    title: str
    topics: tuple[str, ...]
    sections: tuple[str, ...]
    readings: tuple[str, ...] = ()


CLAIMS: tuple[Claim, ...] = (
    Claim("flow", "Flow field estimate e_c (eq 2-7, Fig 2(c)-(e))",
          ("eq 2", "eq 4"), ("flow",)),
    Claim("convergence", "Convergence of the swarm and leader errors (eq 9-17, Fig 2(h), Fig 4(a))",
          ("eq 8", "eq 9", "eq 10", "eq 11"), ("comm", "control", "topology"), ("comm.sync_s",)),
    Claim("safety", "Safety distances to AUVs (> ρ) and obstacles (eq 10, Fig 2(i)-(j))",
          ("eq 10",), ("control", "safety"), ("safety.safe_distance_rho_m",)),
    Claim("twin", "Twin tracking / matching error (eq 9, 18-20, Fig 2(k))",
          ("eq 9", "eq 18"), ("comm", "matching"), ("comm.sync_s", "matching.twin_sync_gain")),
    Claim("energy", "Communication energy, no twin over twin (E_total, Fig 4(b))",
          ("energy", "eq 9"), ("energy",), ("energy.bit_rate_bps", "comm.sync_s")),
    Claim("matching", "Changing environment with / without matching (eq 18-20, Fig 4(c)-(f))",
          ("eq 18",), ("matching", "change"), ("change.mass_drop_fraction",)),
    Claim("other", "Other thresholds", (), ()),
)
CLAIM_BY_KEY = {claim.key: claim for claim in CLAIMS}


def claim_of(metric: str) -> str:
    """The key of the claim a threshold metric (``[<stage>:]<dotted key>``) tests."""
    stage, _, key = metric.rpartition(":")
    if key.startswith("swarm.min_"):
        return "safety"
    if key.startswith("flow."):
        return "flow"
    if key.startswith("energy."):
        return "energy"
    if stage in ("sim/matching", "sim/no-matching") or key.startswith("matching."):
        return "matching"
    if key.startswith("twin."):
        return "twin"
    if key.startswith(("swarm.", "leader.", "irl.", "control.")):
        return "convergence"
    return "other"


def format_number(value: float | None) -> str:
    """A metric for display: 4 significant digits, ``—`` when missing."""
    if value is None:
        return "—"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return f"{value:.4g}"


# --------------------------------------------------------------------------- config readings
def _unwrap(annotation: Any) -> list[Any]:
    """The member types of an optional / union annotation (the annotation itself otherwise)."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [a for a in typing.get_args(annotation) if a is not type(None)]
    return [annotation]


def switch_paths(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Dotted paths of every reading switch (``Literal`` or ``bool`` field) of a config model."""
    paths: list[str] = []
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        for member in _unwrap(info.annotation):
            if isinstance(member, type) and issubclass(member, BaseModel):
                paths.extend(switch_paths(member, path + "."))
            elif (member is bool or typing.get_origin(member) is Literal) and (
                path not in IMPLEMENTATION_SWITCHES
            ):
                paths.append(path)
                break
    return paths


def config_value(cfg: BaseModel, path: str) -> Any:
    """The value at a dotted path of a config (``None`` when a section is absent)."""
    node: Any = cfg
    for part in path.split("."):
        node = getattr(node, part, None)
        if node is None:
            return None
    return node


def claim_readings(cfg: Scenario, claim: Claim) -> list[tuple[str, Any]]:
    """``(dotted path, config value)`` of every reading the claim rests on, in schema order."""
    paths = [
        p for p in switch_paths(Scenario) if p.split(".", 1)[0] in claim.sections
    ] + [p for p in claim.readings]
    seen: dict[str, Any] = {}
    for path in paths:
        value = config_value(cfg, path)
        if path not in seen and value is not None:
            seen[path] = value
    return list(seen.items())


# --------------------------------------------------------------------------- paper mapping
@dataclass(frozen=True)
class MappingSection:
    """One ``##`` section of docs/paper-mapping.md."""

    heading: str
    anchor: str
    body: str
    topics: frozenset[str]


def heading_title(heading: str) -> str:
    """A mapping heading without its module list: ``Eq (4)–(7)``, ``Energy``, ``Table 1``."""
    return re.split(r":| — ", heading, maxsplit=1)[0].strip()


def _slug(heading: str) -> str:
    return "map-" + (re.sub(r"[^a-z0-9]+", "-", heading_title(heading).lower()).strip("-") or "x")


def _topics(heading: str) -> frozenset[str]:
    """``eq N`` for each equation a heading covers (``Eq (4)–(7)`` covers 4-7), and its title."""
    title = heading_title(heading).lower()
    topics = {title}
    match = re.match(r"eq\s*\((\d+)\)(?:\s*[–-]\s*\((\d+)\))?", title)
    if match:
        first = int(match.group(1))
        last = int(match.group(2) or first)
        topics.update(f"eq {n}" for n in range(first, last + 1))
    return frozenset(topics)


def parse_paper_mapping(path: Path = PAPER_MAPPING) -> list[MappingSection] | None:
    """The ``##`` sections of the paper mapping, or ``None`` when the file is absent."""
    if not Path(path).is_file():
        return None
    sections: list[MappingSection] = []
    heading, lines = None, []
    for line in [*Path(path).read_text(encoding="utf-8").splitlines(), "## "]:
        if line.startswith("## "):
            if heading:
                body = "\n".join(lines).strip()
                sections.append(MappingSection(heading, _slug(heading), body, _topics(heading)))
            heading, lines = line[3:].strip(), []
        elif heading is not None:
            lines.append(line)
    return sections


def sections_for(mapping: Sequence[MappingSection] | None, topics: Iterable[str]):
    """The mapping sections that carry any of ``topics``, in document order."""
    wanted = set(topics)
    return [s for s in mapping or () if s.topics & wanted]


def section_for_reading(
    mapping: Sequence[MappingSection] | None, path: str, preferred: Sequence[MappingSection]
) -> MappingSection | None:
    """The section whose text names the reading (``path`` or its last part in backticks; for a
    section's ``kind``, the section's name)."""
    parts = path.split(".")
    leaf = parts[-2] if parts[-1] == "kind" and len(parts) > 1 else parts[-1]
    needles = (f"`{path}", f"`{leaf}", f"{leaf}:")
    for section in [*preferred, *(mapping or ())]:
        if any(n in section.body for n in needles):
            return section
    return None


# --------------------------------------------------------------------------- sweep tables
def point_group(row: dict[str, str], columns: Sequence[str], fixed: Iterable[str] = ()) -> str:
    """A point's swept assignment ``k1=v1;k2=v2`` from its ``set:`` columns, without the keys
    every point of the sweep sets (``fixed``: the sweep file's ``set``)."""
    skip = set(fixed)
    return ";".join(
        f"{c[4:]}={row[c]}"
        for c in columns
        if c.startswith("set:") and row.get(c) and c[4:] not in skip
    )


def _group_items(label: str) -> frozenset[str]:
    return frozenset(label.split(";")) if label else frozenset()


@dataclass
class SweepTables:
    """points.csv (and summary.csv when present) of one sweep directory.

    Each point's group is its swept assignment; where summary.csv names the same assignment (its
    ``k=v`` in any order) the summary's spelling is used, so the two tables join.
    """

    directory: Path
    points: list[dict[str, str]]
    columns: list[str]
    summary: dict[tuple[str, str, str], dict[str, str]] | None
    fixed_keys: frozenset[str] = frozenset()
    labels: list[str] = field(init=False)

    def __post_init__(self) -> None:
        spelled = {(sc, _group_items(g)): g for sc, g, _ in (self.summary or {})}
        self.labels = []
        for row in self.points:
            label = point_group(row, self.columns, self.fixed_keys)
            self.labels.append(spelled.get((row["scenario"], _group_items(label)), label))

    def rows(self, scenario: str, group: str | None = None) -> list[dict[str, str]]:
        """Points of ``scenario`` (and of one swept assignment ``group``)."""
        return [
            r for r, label in zip(self.points, self.labels, strict=True)
            if r["scenario"] == scenario and (group is None or label == group)
        ]

    def groups(self, scenario: str) -> list[str]:
        """The swept assignments of a scenario, in the order the points first show them."""
        seen = (lab for r, lab in zip(self.points, self.labels, strict=True)
                if r["scenario"] == scenario)
        return list(dict.fromkeys(seen))

    def metric_column(self, metric: str) -> str | None:
        """The ``m:`` column of a threshold metric (bare keys must name one column)."""
        if ":" in metric:
            name = f"m:{metric}"
            return name if name in self.columns else None
        hits = [c for c in self.columns if c.startswith("m:") and c.rsplit(":", 1)[-1] == metric]
        return hits[0] if len(hits) == 1 else None


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        return list(reader.fieldnames or []), list(reader)


def _fixed_keys(directory: Path) -> frozenset[str]:
    """Key paths of the sweep file's ``set`` (every point sets them; sweep.json)."""
    import json

    path = directory / "sweep.json"
    if not path.is_file():
        return frozenset()
    try:
        items = (json.loads(path.read_text(encoding="utf-8")).get("sweep") or {}).get("set") or []
    except (json.JSONDecodeError, AttributeError):
        raise ReportError(f"{path}: not a sweep.json of dtrepro sweep") from None
    return frozenset(str(item).split("=", 1)[0].strip() for item in items)


def load_sweep(directory: Path) -> SweepTables:
    """Read a sweep directory; :class:`ReportError` when points.csv is missing or malformed."""
    directory = Path(directory)
    points_path = directory / "points.csv"
    if not points_path.is_file():
        raise ReportError(f"{directory}: no points.csv (run `dtrepro sweep` first)")
    columns, points = _read_csv(points_path)
    missing = [c for c in ("point", "scenario", "seed", "status") if c not in columns]
    if missing:
        raise ReportError(f"{points_path}: missing column(s) {', '.join(missing)}")
    summary = None
    if (directory / "summary.csv").is_file():
        _, rows = _read_csv(directory / "summary.csv")
        summary = {(r["scenario"], r["group"], r["column"]): r for r in rows}
    return SweepTables(directory, points, columns, summary, _fixed_keys(directory))


def _float(text: str | None) -> float | None:
    if text is None or text.strip() == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise ReportError(f"sweep table: {text!r} is not a number") from None


def column_statistics(values: Sequence[float]) -> dict[str, float | None]:
    """mean, std (ddof 1, as the sweep), p5, p50, p95 (numpy linear percentiles) of a column."""
    import numpy as np

    if not values:
        return dict.fromkeys(("mean", "std", "p5", "p50", "p95"))
    arr = np.asarray(values, dtype=float)
    p5, p50, p95 = np.percentile(arr, [5.0, 50.0, 95.0])
    std = float(arr.std(ddof=1)) if arr.size > 1 else None
    return {"mean": float(arr.mean()), "std": std, "p5": float(p5),
            "p50": float(p50), "p95": float(p95)}


@dataclass(frozen=True)
class Band:
    """One threshold over a set of sweep points (one scenario, one group)."""

    n_points: int
    n_ok: int
    n_pass: int
    n_flagged: int
    pass_rate: float | None
    p5: float | None
    p50: float | None
    p95: float | None


def threshold_band(sweep: SweepTables, scenario: str, metric: str, group: str = "") -> Band:
    """Pass count (points.csv), pass rate and 5/50/95 % percentiles (summary.csv) of a metric."""
    rows = sweep.rows(scenario, group)
    flags = [r.get(f"pass:{metric}", "") for r in rows]
    n_pass = sum(f == "1" for f in flags)
    n_flagged = sum(f in ("0", "1") for f in flags)
    column = sweep.metric_column(metric)
    stats: dict[str, Any] = {}
    rate: float | None = None
    if sweep.summary is not None:
        stats = sweep.summary.get((scenario, group, column or ""), {})
        rate = _float(sweep.summary.get((scenario, group, f"pass:{metric}"), {}).get("pass_rate"))
        stats = {k: _float(stats.get(k)) for k in ("p5", "p50", "p95")}
    else:
        values = [_float(r.get(column, "")) for r in rows if column and r["status"] == "ok"]
        stats = column_statistics([v for v in values if v is not None and not math.isnan(v)])
        rate = n_pass / n_flagged if n_flagged else None
    n_ok = sum(r["status"] == "ok" for r in rows)
    return Band(len(rows), n_ok, n_pass, n_flagged, rate,
                stats.get("p5"), stats.get("p50"), stats.get("p95"))


def claim_joint_pass(sweep: SweepTables, scenario: str, group: str, metrics: Sequence[str]):
    """``(points on which every threshold of the claim passed, points)`` of one group."""
    rows = sweep.rows(scenario, group)
    passed = sum(all(r.get(f"pass:{m}", "") == "1" for m in metrics) for r in rows)
    return passed, len(rows)


# --------------------------------------------------------------------------- the report model
@dataclass(frozen=True)
class ClaimRow:
    """One threshold: ours on the config seed (``check``) and over the seeds sweep (``band``)."""

    metric: str
    op: str
    bound: float
    paper: str
    check: CheckRow | None
    band: Band | None


@dataclass
class ClaimGroup:
    """The thresholds of one claim, the readings it rests on (path, config value, the mapping
    section naming it) and the mapping sections of its equations."""

    claim: Claim
    rows: list[ClaimRow]
    readings: list[tuple[str, Any, MappingSection | None]]
    sections: list[MappingSection]


@dataclass
class ReadingRow:
    """One swept assignment of the readings sweep: per claim (passed, points, median)."""

    group: str
    is_config: bool
    cells: dict[str, tuple[int, int, float | None]]


@dataclass
class ScenarioReport:
    """Everything the report shows for one scenario; ``notes`` are missing inputs, said aloud."""

    cfg: Scenario
    scenario_dir: Path
    manifest: dict[str, Any] | None
    groups: list[ClaimGroup]
    figures: list[Path]
    readings: list[ReadingRow] | None
    notes: list[str] = field(default_factory=list)
    flow_uncertainty: list[tuple[str, str]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.cfg.name


def _manifest(scenario_dir: Path) -> dict[str, Any] | None:
    import json

    path = scenario_dir / "manifest.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}: not valid JSON ({exc.msg})") from None


#: the flow stage's uncertainty metrics the report shows, in order: metrics.json key -> label
FLOW_UNCERTAINTY_LINES: tuple[tuple[str, str], ...] = (
    ("flow.e_c_mean_mps", "e_c over the whole grid (m/s, the paper's metric)"),
    ("flow.e_c_identifiable_mean_mps", "e_c over the identifiable region (m/s)"),
    ("flow.identifiable_share", "identifiable share of the grid (σ̂ ≤ the stated fraction of "
                                "the estimated speed)"),
    ("flow.sigma_mean_mps", "mean predictive σ̂ (m/s)"),
    ("flow.calibration_within_2sigma_share", "share of the grid with |v̂ − v| ≤ 2σ̂"),
    ("flow.sigma_over_e_c", "mean σ̂ / mean e_c"),
)


def flow_uncertainty_lines(scenario_dir: Path) -> list[tuple[str, str]]:
    """(label, value) of :data:`FLOW_UNCERTAINTY_LINES` from ``flow/metrics.json`` (empty when
    the run has none, or its flow stage predates the predictive σ̂)."""
    import json

    path = Path(scenario_dir) / "flow" / "metrics.json"
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return []
    if "flow.sigma_mean_mps" not in metrics:
        return []
    return [(label, format_number(metrics.get(key))) for key, label in FLOW_UNCERTAINTY_LINES]


def _group_is_config(cfg: Scenario, group: str) -> bool:
    """Whether every ``k=v`` of a swept assignment equals the scenario config's value (the
    empty assignment, nothing switched, is the config's reading)."""
    for item in _group_items(group):
        key, _, text = item.partition("=")
        if not key or config_value(cfg, key) != yaml.safe_load(text):
            return False
    return True


def reading_label(row: ReadingRow) -> str:
    """The readings table's row label: the assignment, ``(config)`` on the config's reading."""
    return (row.group or "nothing switched") + (" (config)" if row.is_config else "")


def _reading_rows(cfg: Scenario, sweep: SweepTables, groups: list[ClaimGroup]) -> list[ReadingRow]:
    rows = []
    for group in sweep.groups(cfg.name):
        cells = {}
        for claim_group in groups:
            metrics = [r.metric for r in claim_group.rows]
            passed, total = claim_joint_pass(sweep, cfg.name, group, metrics)
            median = threshold_band(sweep, cfg.name, metrics[0], group).p50
            cells[claim_group.claim.key] = (passed, total, median)
        rows.append(ReadingRow(group, _group_is_config(cfg, group), cells))
    return rows


def build_scenario_report(
    cfg: Scenario,
    out: Path,
    sweep: SweepTables | None,
    readings: SweepTables | None,
    mapping: Sequence[MappingSection] | None,
) -> ScenarioReport:
    """Collect everything the report shows for one scenario (files only, nothing recomputed)."""
    scenario_dir = Path(out) / cfg.name
    notes: list[str] = []
    manifest = _manifest(scenario_dir)
    checks: dict[str, CheckRow] = {}
    if manifest is None:
        notes.append(f"no run of {cfg.name} under {out}: `dtrepro run {cfg.name} --out {out}`")
    else:
        checks = {row.metric: row for row in check_scenario(cfg, scenario_dir)}
        if manifest.get("config_hash") != config_hash(cfg):
            notes.append("the run's config hash differs from the config's: its rows are judged "
                         "against the current thresholds")
    if sweep is not None and not sweep.rows(cfg.name):
        notes.append(f"the sweep {sweep.directory} has no points of {cfg.name}")
    by_claim: dict[str, list[ClaimRow]] = {}
    has_points = sweep is not None and bool(sweep.rows(cfg.name))
    for th in cfg.thresholds:
        band = threshold_band(sweep, cfg.name, th.metric) if has_points else None
        row = ClaimRow(th.metric, th.op, th.bound, th.paper, checks.get(th.metric), band)
        by_claim.setdefault(claim_of(th.metric), []).append(row)
    groups = []
    for claim in CLAIMS:
        if claim.key not in by_claim:
            continue
        sections = sections_for(mapping, claim.topics)
        claim_readings_ = [
            (path, value, section_for_reading(mapping, path, sections))
            for path, value in claim_readings(cfg, claim)
        ]
        groups.append(ClaimGroup(claim, by_claim[claim.key], claim_readings_, sections))
    reading_rows = None
    if readings is not None and readings.rows(cfg.name):
        reading_rows = _reading_rows(cfg, readings, groups)
    figures = sorted(scenario_dir.rglob("*.png")) if scenario_dir.is_dir() else []
    return ScenarioReport(cfg, scenario_dir, manifest, groups, figures, reading_rows, notes,
                          flow_uncertainty_lines(scenario_dir))


def _yaml_text(value: Any) -> str:
    """A config value as in a YAML file (``true``, ``measured``, ``1000.0``)."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def _verdict(check: CheckRow | None) -> str:
    """The config seed's verdict: pass / FAIL, or for a claim marked ``expected: fail`` the
    status ``expected fail`` / ``unexpected pass`` with its reason."""
    if check is None:
        return "—"
    detail = check.note if check.gates else (check.note or check.reason)
    return check.status + (f": {detail}" if detail else "")


def paper_departures(group: ClaimGroup) -> list[tuple[str, Any, Any]]:
    """``(path, config value, the paper's value)`` of the claim's readings set away from the
    paper's reading (:data:`dtrepro.readings.READINGS`)."""
    from dtrepro.readings import READINGS

    paper = {r.path: r.paper for r in READINGS}
    return [(path, value, paper[path]) for path, value, _ in group.readings
            if path in paper and value != paper[path]]


#: the closed-loop variant run under every controller reading at the paper's value
LITERAL_STAGE = "sim/dt-literal"


def claim_verdict(group: ClaimGroup) -> str:
    """One line per claim: whether its bars hold on the config seed, and under which reading.

    ``holds`` (every gating bar passes, every reading the paper's), ``holds only under reading
    X`` (they pass, with readings set away from the paper's), ``does not hold`` (a gating bar
    fails); with readings away from the paper's, how many of the claim's ``sim/dt-literal`` bars
    (the paper's readings) pass; and the count of bars marked expected: fail.
    """
    checks = [row.check for row in group.rows if row.check is not None]
    if not checks:
        return "not run"
    gating = [c for c in checks if c.gates]
    marked = [c for c in checks if not c.gates]
    departures = paper_departures(group)
    if not all(c.passed for c in gating):
        text = "does not hold"
    elif departures:
        text = "holds only under reading " + ", ".join(
            f"{path}={_yaml_text(value)} (paper: {_yaml_text(paper)})"
            for path, value, paper in departures)
    else:
        text = "holds under the paper's reading"
    literal = [row.check for row in group.rows
               if row.check is not None and row.metric.startswith(f"{LITERAL_STAGE}:")]
    if literal and departures:
        text += (f"; under the paper's reading ({LITERAL_STAGE}): "
                 f"{sum(c.passed for c in literal)} of {len(literal)} bars pass")
    if marked:
        text += f"; {len(marked)} bar(s) expected to fail ({sum(c.passed for c in marked)} passed)"
    return text


def claim_holds(group: ClaimGroup) -> tuple[bool | None, bool | None]:
    """Whether a claim holds on the config seed ``(under the shipped readings, under the
    paper's)``; None where that is not measured.

    Under the shipped readings: every gating bar passes (None if none was run). Under the
    paper's: the same verdict where every reading the claim rests on is the paper's; where some
    are set away from it and all of those are controller or eq (9) readings, whether every bar of
    the ``sim/dt-literal`` variant (run with those at the paper's values) passes; otherwise None.
    """
    from dtrepro.readings import CONTROLLER_SECTIONS, READINGS

    checks = [row.check for row in group.rows if row.check is not None]
    if not checks:
        return None, None
    shipped = all(c.passed for c in checks if c.gates)
    departures = paper_departures(group)
    if not departures:
        return shipped, shipped
    section = {r.path: r.section for r in READINGS}
    literal = [row.check for row in group.rows
               if row.check is not None and row.metric.startswith(f"{LITERAL_STAGE}:")]
    if literal and all(section[path] in CONTROLLER_SECTIONS for path, _, _ in departures):
        return shipped, all(c.passed for c in literal)
    return shipped, None


@dataclass(frozen=True)
class ClaimSummary:
    """How many of a scenario's claims hold on the config seed (:func:`claim_holds`)."""

    scenario: str
    judged: int
    """claims with at least one bar run"""
    shipped: int
    """of them, holding under the shipped readings"""
    paper: int
    """holding under the paper's readings"""
    paper_unmeasured: int
    """claims whose paper-reading verdict no run measures"""

    def sentence(self) -> str:
        """``pool: 5 of 6 claims hold under the shipped readings, 4 under the paper's (1 not
        measured under the paper's)``."""
        text = (f"{self.scenario}: {self.shipped} of {self.judged} claims hold under the shipped "
                f"readings, {self.paper} under the paper's")
        if self.paper_unmeasured:
            text += f" ({self.paper_unmeasured} not measured under the paper's readings)"
        return text


def claim_summary(report: ScenarioReport) -> ClaimSummary:
    """The counts of :class:`ClaimSummary` over the claims of one scenario report."""
    verdicts = [claim_holds(group) for group in report.groups]
    judged = [(s, p) for s, p in verdicts if s is not None]
    return ClaimSummary(report.name, len(judged), sum(bool(s) for s, _ in judged),
                        sum(bool(p) for _, p in judged), sum(p is None for _, p in judged))


def summary_lines(reports: Sequence[ScenarioReport]) -> list[str]:
    """One sentence per scenario (:meth:`ClaimSummary.sentence`), then the total over them."""
    summaries = [claim_summary(r) for r in reports]
    lines = [s.sentence() for s in summaries]
    if len(summaries) > 1:
        total = ClaimSummary("all scenarios", *(sum(getattr(s, f) for s in summaries) for f in
                                                ("judged", "shipped", "paper",
                                                 "paper_unmeasured")))
        lines.append(total.sentence())
    return lines


def _band_cells(band: Band | None) -> list[str]:
    """pass count, pass rate, p5, p50, p95 of a threshold over the seeds sweep."""
    if band is None:
        return ["—"] * 5
    rate = "—" if band.pass_rate is None else f"{100 * band.pass_rate:.0f} %"
    return [f"{band.n_pass}/{band.n_flagged}", rate, format_number(band.p5),
            format_number(band.p50), format_number(band.p95)]


CLAIM_COLUMNS = ("claim", "metric", "bar", "paper", "ours (config seed)", "config seed",
                 "seeds passed", "pass rate", "p5", "p50", "p95", "reading")


CLAIM_COLUMN_WIDTHS = (9, 16, 5, 10, 7, 13, 6, 4, 4, 4, 4, 18)
"""Share (%) of the page width of each claims-table column in the HTML report: the table fits
its window and long cells (metric names, verdicts, readings) wrap."""


def claim_table_rows(report: ScenarioReport) -> list[tuple[ClaimGroup, ClaimRow, list[str]]]:
    """The claims table as text cells (the reading cell filled on a claim's first row only)."""
    out = []
    for group in report.groups:
        for k, row in enumerate(group.rows):
            ours = format_number(row.check.value) if row.check else "—"
            cells = [group.claim.key if k == 0 else "", row.metric, f"{row.op} {row.bound:g}",
                     row.paper, ours, _verdict(row.check), *_band_cells(row.band), ""]
            out.append((group, row, cells))
    return out


#: a bar met on the config seed but on fewer than this share of the sweep's seeds is named
FRAGILE_SHARE = 0.95


def fragile_metrics(report: ScenarioReport) -> list[str]:
    """Thresholds passed on the config seed but by fewer than 95 % of the flagged sweep points
    (19 of 20 seeds), in the claims table's order."""
    return [
        row.metric
        for group in report.groups
        for row in group.rows
        if row.check is not None and row.check.passed and row.band is not None
        and row.band.n_flagged and row.band.n_pass < FRAGILE_SHARE * row.band.n_flagged
    ]


def _fragile_text(report: ScenarioReport) -> str:
    names = fragile_metrics(report)
    head = (f"Passed on the config seed, but on fewer than {FRAGILE_SHARE:.0%} of the sweep's "
            "seeds: ")
    return head + (", ".join(names) if names else "none") + "."


def _reading_cell(cell: tuple[int, int, float | None]) -> str:
    passed, total, median = cell
    return f"{passed}/{total} · {format_number(median)}"


def _manifest_lines(manifest: dict[str, Any] | None) -> list[tuple[str, str]]:
    if manifest is None:
        return []
    git = manifest.get("git") or {}
    commit = str(git.get("commit") or "?")[:12] + (" (dirty)" if git.get("dirty") else "")
    versions = ", ".join(f"{k} {v}" for k, v in sorted((manifest.get("versions") or {}).items()))
    return [("seed", str(manifest.get("seed"))), ("config hash", str(manifest.get("config_hash"))),
            ("git commit", commit), ("versions", versions)]


def _stage_timings(manifest: dict[str, Any] | None) -> list[tuple[str, str, str]]:
    stages = (manifest or {}).get("stages") or {}
    return [(name, format_number(entry.get("seconds")), str(entry.get("finished_utc", "")))
            for name, entry in stages.items()]


# --------------------------------------------------------------------------- markdown
def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _md_section_link(section: MappingSection | None) -> str:
    return f"[{heading_title(section.heading)}](#{section.anchor})" if section else ""


def _md_readings_cell(group: ClaimGroup) -> str:
    parts = []
    for path, value, section in group.readings:
        link = _md_section_link(section)
        parts.append(f"`{path}` = {_yaml_text(value)}" + (f" ({link})" if link else ""))
    return "; ".join(parts) or "—"


def _md_scenario(report: ScenarioReport, report_dir: Path) -> list[str]:
    lines = [f"## {report.name}", "", report.cfg.description, ""]
    lines += [f"> {note}" for note in report.notes] + ([""] if report.notes else [])
    lines += ["### Claims", ""]
    rows = []
    for group, row, cells in claim_table_rows(report):
        if row is group.rows[0]:
            cells[-1] = _md_readings_cell(group)
        rows.append(cells)
    lines += _md_table(CLAIM_COLUMNS, rows)
    lines += ["Verdicts on the config seed (readings against the paper's, `dtrepro/readings.py`):",
              ""] + [f"- {g.claim.key}: {claim_verdict(g)}" for g in report.groups] + [""]
    if any(row.band is not None and row.check is not None for g in report.groups for row in g.rows):
        lines += [_fragile_text(report), ""]
    lines += ["Equations each claim rests on: " + "; ".join(
        f"{g.claim.key}: " + (", ".join(_md_section_link(s) for s in g.sections) or "—")
        for g in report.groups), ""]
    if report.flow_uncertainty:
        lines += ["### Flow estimate: what the data determine", ""]
        lines += [f"- {label}: {value}" for label, value in report.flow_uncertainty] + [""]
    if report.readings is not None:
        lines += ["### Readings", "",
                  "Cells: points on which every threshold of the claim passed / points · median "
                  "of the claim's first metric (marked rows: the config's own reading).", ""]
        header = ["reading", *(g.claim.key for g in report.groups)]
        lines += _md_table(header, [
            [reading_label(r),
             *(_reading_cell(r.cells[g.claim.key]) for g in report.groups)]
            for r in report.readings])
    lines += ["### Run", ""]
    if report.manifest is None:
        lines += ["No manifest.", ""]
    else:
        lines += [f"- {key}: {value}" for key, value in _manifest_lines(report.manifest)] + [""]
        lines += _md_table(("stage", "seconds", "finished (UTC)"), _stage_timings(report.manifest))
    lines += ["### Figures", ""]
    for png in report.figures:
        rel = os.path.relpath(png, report_dir).replace(os.sep, "/")
        lines += [f"![{png.relative_to(report.scenario_dir).as_posix()}]({rel})", ""]
    return lines


def _md_mapping(mapping: Sequence[MappingSection] | None) -> list[str]:
    lines = ["## Paper mapping (docs/paper-mapping.md)", ""]
    if mapping is None:
        return lines + [f"{PAPER_MAPPING} is not present (an installed package ships no docs/): "
                        "the equations' readings are not shown.", ""]
    for section in mapping:
        lines += [f'<a id="{section.anchor}"></a>', "", f"### {section.heading}", "",
                  section.body, ""]
    return lines


def render_markdown(reports: Sequence[ScenarioReport], context: ReportContext) -> str:
    """report.md: one section per scenario, then the paper mapping."""
    lines = ["# dtrepro: the paper's claims against the reproduction", ""]
    lines += ["## Summary", "", *(f"- {line}" for line in summary_lines(reports)), ""]
    lines += [f"- {label}: {value}" for label, value in context.sources()] + [""]
    for report in reports:
        lines += _md_scenario(report, context.report_dir)
    lines += _md_sweep_figures(context)
    lines += _md_oceans(context)
    lines += _md_channel(context)
    lines += _md_mapping(context.mapping)
    return "\n".join(lines).rstrip() + "\n"


def _md_sweep_figures(context: ReportContext) -> list[str]:
    pngs = context.sweep_figures()
    if not pngs:
        return []
    lines = ["## Sweep figures", ""]
    for png in pngs:
        rel = os.path.relpath(png, context.report_dir).replace(os.sep, "/")
        lines += [f"![{png.name}]({rel})", ""]
    return lines


OCEANS_TITLE = "Random and out-of-class oceans (flow estimator, `bench/flow_oceans.py`)"


def _channel_dir(directory: Path | None) -> Path | None:
    if directory is not None and not (Path(directory) / "points.csv").is_file():
        raise ReportError(f"--channel {directory}: no points.csv (run dtrepro sweep "
                          "sweeps/channel.yaml)")
    return None if directory is None else Path(directory)


def load_oceans(directory: Path) -> str:
    """The ocean benchmark's ``summary.md`` in ``directory``; ReportError when it is absent."""
    path = Path(directory) / "summary.md"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ReportError(f"--oceans {directory}: no summary.md (run bench/flow_oceans.py "
                          f"--out {directory})") from exc


def _md_oceans(context: ReportContext) -> list[str]:
    if context.oceans is None:
        return []
    return [f"## {OCEANS_TITLE}", "", context.oceans.rstrip(), ""]


CHANNEL_TITLE = "The energy claim on the acoustic channel (`--channel`)"


def _md_channel(context: ReportContext, figures: bool = True) -> list[str]:
    """The channel sweep's claim lines, tables (:mod:`dtrepro.channel_summary`) and figures."""
    if context.channel_dir is None:
        return []
    from dtrepro.channel_summary import claim_lines, summarise

    lines = [f"## {CHANNEL_TITLE}", "", "\"Conventional approaches accomplish swarm control, "
             "but they incur higher energy consumption\" (the conventional baseline with "
             "disturbance rejection, no-dt-rejection, against dt on the same channel):", ""]
    lines += [f"- {line}" for line in claim_lines(context.channel_dir)] + [""]
    lines += summarise(context.channel_dir).splitlines()[2:]
    for png in sorted(context.channel_dir.glob("fig_channel_*.png")) if figures else []:
        lines += [f"![{png.name}]({context.image_source(png)})", ""]
    return lines


@dataclass
class ReportContext:
    """Where the report's inputs are and where it goes."""

    out: Path
    report_dir: Path
    sweep: SweepTables | None
    readings: SweepTables | None
    mapping: list[MappingSection] | None
    embed: bool = False
    #: the ocean benchmark's summary.md (``--oceans``), or None
    oceans: str | None = None
    oceans_dir: Path | None = None
    #: a channel sweep directory (``--channel``), or None
    channel_dir: Path | None = None

    def sources(self) -> list[tuple[str, str]]:
        items = [("results", str(self.out))]
        for label, tables in (("seeds sweep", self.sweep), ("readings sweep", self.readings)):
            if tables is not None:
                n_ok = sum(r["status"] == "ok" for r in tables.points)
                items.append((label, f"{tables.directory} ({len(tables.points)} points, "
                                     f"{n_ok} ok)"))
            else:
                items.append((label, "none (`--sweep` / `--readings` not given)"))
        items.append(("ocean benchmark", str(self.oceans_dir) if self.oceans_dir is not None
                      else "none (`--oceans` not given)"))
        items.append(("channel sweep", str(self.channel_dir) if self.channel_dir is not None
                      else "none (`--channel` not given)"))
        return items

    def sweep_figures(self) -> list[Path]:
        dirs = [t.directory for t in (self.sweep, self.readings) if t is not None]
        return [png for d in dirs for png in sorted(d.glob("*.png"))]

    def image_source(self, png: Path) -> str:
        """A data URI (``embed``) or the PNG's path relative to the report."""
        if self.embed:
            return "data:image/png;base64," + base64.b64encode(png.read_bytes()).decode("ascii")
        return os.path.relpath(png, self.report_dir).replace(os.sep, "/")


# --------------------------------------------------------------------------- HTML
CSS = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1500px; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.5em; vertical-align: top; text-align: left; }
thead th { background: #e8eef5; }
tr.claim th { background: #f4f4f4; font-weight: 600; }
td.pass { color: #176617; } td.fail { color: #a01010; font-weight: 600; }
td.expected { color: #8a6d00; } td.unexpected { color: #7a1fa2; font-weight: 600; }
span.verdict { font-weight: normal; font-style: italic; }
tr.config td:first-child { font-weight: 600; }
.note { background: #fff6d6; border-left: 4px solid #e0b000; padding: 0.4em 0.8em; }
figure { display: inline-block; margin: 0.5em; max-width: 46%; vertical-align: top; }
figure img { max-width: 100%; border: 1px solid #ddd; }
code { background: #f3f3f3; padding: 0 0.2em; overflow-wrap: anywhere; }
td.reading { font-size: 0.95em; }
table.claims { width: 100%; table-layout: fixed; }
table.claims th, table.claims td { overflow-wrap: anywhere; }
section.summary { background: #eef5ee; border-left: 4px solid #4a9a4a; padding: 0.2em 1em; }
td.fragile { color: #a05a00; font-weight: 600; }
section.mapping { border-top: 1px solid #ddd; }
"""

IMAGE_CHECK_SCRIPT = """
window.addEventListener('load', function () {
  var images = document.images, loaded = 0, failed = [];
  for (var i = 0; i < images.length; i++) {
    var img = images[i], src = img.getAttribute('src') || '';
    if (src && img.complete && img.naturalWidth > 0) { loaded++; } else { failed.push(src); }
  }
  var marker = document.createElement('p');
  marker.id = 'image-check';
  marker.setAttribute('data-images', String(images.length));
  marker.setAttribute('data-loaded', String(loaded));
  marker.setAttribute('data-failed', failed.join(' '));
  marker.textContent = 'figures loaded: ' + loaded + ' of ' + images.length;
  document.body.appendChild(marker);
});
"""


def _e(text: Any) -> str:
    return html.escape(str(text))


def _markdown_to_html(text: str) -> str:
    try:
        from markdown_it import MarkdownIt
    except ImportError:  # pragma: no cover - markdown-it comes with rich
        return f"<pre>{_e(text)}</pre>"
    return MarkdownIt("commonmark").enable("table").render(text)


def _html_table(header: Sequence[str], rows: Iterable[str], css: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    cls = f' class="{css}"' if css else ""
    return f"<table{cls}><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _html_link(section: MappingSection | None) -> str:
    if section is None:
        return ""
    return f'<a href="#{section.anchor}">{_e(heading_title(section.heading))}</a>'


def _html_readings(group: ClaimGroup) -> str:
    items = []
    for path, value, section in group.readings:
        link = _html_link(section)
        items.append(f"<code>{_e(path)}</code> = {_e(_yaml_text(value))}"
                     + (f" ({link})" if link else ""))
    return "<br>".join(items) or "—"


def _html_claims(report: ScenarioReport) -> str:
    fragile = set(fragile_metrics(report))
    rows = []
    for group, row, cells in claim_table_rows(report):
        if row is group.rows[0]:
            links = ", ".join(_html_link(s) for s in group.sections)
            rows.append(f'<tr class="claim"><th colspan="{len(CLAIM_COLUMNS)}">'
                        f"{_e(group.claim.title)}{' — ' + links if links else ''}"
                        f'<br><span class="verdict">{_e(claim_verdict(group))}</span></th></tr>')
        verdict_css = "" if row.check is None else {
            "pass": "pass", "FAIL": "fail", "expected fail": "expected",
            "unexpected pass": "unexpected"}[row.check.status]
        tds = [f"<td>{_e(c)}</td>" for c in cells[:5]]
        tds.append(f'<td class="{verdict_css}">{_e(cells[5])}</td>')
        seeds_css = ' class="fragile"' if row.metric in fragile else ""
        tds.append(f"<td{seeds_css}>{_e(cells[6])}</td>")
        tds += [f"<td>{_e(c)}</td>" for c in cells[7:-1]]
        if row is group.rows[0]:
            tds.append(f'<td class="reading" rowspan="{len(group.rows)}">'
                       f"{_html_readings(group)}</td>")
        rows.append("<tr>" + "".join(tds) + "</tr>")
    columns = "".join(f'<col style="width: {w}%">' for w in CLAIM_COLUMN_WIDTHS)
    return _html_table(CLAIM_COLUMNS, rows, "claims").replace(
        "<thead>", f"<colgroup>{columns}</colgroup><thead>", 1)


def _html_reading_table(report: ScenarioReport) -> str:
    if report.readings is None:
        return ""
    header = ["reading", *(g.claim.key for g in report.groups)]
    rows = []
    for r in report.readings:
        label = reading_label(r)
        cells = "".join(f"<td>{_e(_reading_cell(r.cells[g.claim.key]))}</td>"
                        for g in report.groups)
        rows.append(f'<tr class="{"config" if r.is_config else ""}"><td>{_e(label)}</td>'
                    f"{cells}</tr>")
    return ("<h3>Readings</h3><p>Cells: points on which every threshold of the claim passed / "
            "points · median of the claim's first metric; bold: the config's own reading.</p>"
            + _html_table(header, rows, "readings"))


def _html_run(report: ScenarioReport) -> str:
    if report.manifest is None:
        return "<h3>Run</h3><p>No manifest.</p>"
    items = "".join(f"<li>{_e(k)}: {_e(v)}</li>" for k, v in _manifest_lines(report.manifest))
    rows = ["<tr>" + "".join(f"<td>{_e(c)}</td>" for c in t) + "</tr>"
            for t in _stage_timings(report.manifest)]
    return (f"<h3>Run</h3><ul>{items}</ul>"
            + _html_table(("stage", "seconds", "finished (UTC)"), rows, "stages"))


def _html_figures(pngs: Sequence[Path], base: Path, context: ReportContext) -> str:
    return "".join(
        f'<figure><img src="{_e(context.image_source(p))}" alt="{_e(p.name)}">'
        f"<figcaption>{_e(p.relative_to(base).as_posix())}</figcaption></figure>"
        for p in pngs
    )


def _html_scenario(report: ScenarioReport, context: ReportContext) -> str:
    notes = "".join(f'<p class="note">{_e(n)}</p>' for n in report.notes)
    figures = _html_figures(report.figures, report.scenario_dir, context)
    judged = any(r.band is not None and r.check is not None for g in report.groups for r in g.rows)
    fragile = f'<p class="note">{_e(_fragile_text(report))}</p>' if judged else ""
    uncertainty = ("<h3>Flow estimate: what the data determine</h3><ul>" + "".join(
        f"<li>{_e(label)}: {_e(value)}</li>" for label, value in report.flow_uncertainty)
        + "</ul>") if report.flow_uncertainty else ""
    return (f'<section id="scenario-{_e(report.name)}"><h2>{_e(report.name)}</h2>'
            f"<p>{_e(report.cfg.description)}</p>{notes}<h3>Claims</h3>{_html_claims(report)}"
            f"{fragile}{uncertainty}"
            f"{_html_reading_table(report)}{_html_run(report)}"
            f"<h3>Figures</h3>{figures or '<p>No figures.</p>'}</section>")


def _html_mapping(mapping: Sequence[MappingSection] | None) -> str:
    if mapping is None:
        return (f"<h2>Paper mapping</h2><p class=\"note\">{_e(PAPER_MAPPING)} is not present (an "
                "installed package ships no docs/): the equations' readings are not shown.</p>")
    return "<h2>Paper mapping (docs/paper-mapping.md)</h2>" + "".join(
        f'<section class="mapping" id="{s.anchor}"><h3>{_e(s.heading)}</h3>'
        f"{_markdown_to_html(s.body)}</section>"
        for s in mapping
    )


def _html_summary(reports: Sequence[ScenarioReport]) -> str:
    items = "".join(f"<li>{_e(line)}</li>" for line in summary_lines(reports))
    return (f'<section id="summary" class="summary"><h2>Summary</h2><ul>{items}</ul>'
            "<p>A claim holds when every bar of it that gates passes on the config seed; under "
            "the paper's readings, with every reading it rests on at the paper's value (the "
            f"<code>{LITERAL_STAGE}</code> variant for the controller readings).</p></section>")


def render_html(reports: Sequence[ScenarioReport], context: ReportContext) -> str:
    """index.html: self-contained (inline CSS, no network); figures relative or embedded."""
    sources = "".join(f"<li>{_e(k)}: {_e(v)}</li>" for k, v in context.sources())
    nav = " · ".join(f'<a href="#scenario-{_e(r.name)}">{_e(r.name)}</a>' for r in reports)
    sweep_pngs = context.sweep_figures()
    sweep_figs = ""
    if sweep_pngs:
        sweep_figs = "<h2>Sweep figures</h2>" + "".join(
            _html_figures([p], p.parent, context) for p in sweep_pngs)
    body = "".join(_html_scenario(r, context) for r in reports)
    oceans = _markdown_to_html("\n".join(_md_oceans(context)))
    channel = _markdown_to_html("\n".join(_md_channel(context, figures=False)))
    if context.channel_dir is not None:
        channel += "".join(_html_figures([p], p.parent, context)
                           for p in sorted(context.channel_dir.glob("fig_channel_*.png")))
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        "<title>dtrepro report</title>"
        f"<style>{CSS}</style></head><body>"
        "<h1>dtrepro: the paper's claims against the reproduction</h1>"
        f"{_html_summary(reports)}<ul>{sources}</ul><p>{nav}</p>{body}{sweep_figs}{oceans}{channel}"
        f"{_html_mapping(context.mapping)}"
        f"<script>{IMAGE_CHECK_SCRIPT}</script></body></html>\n"
    )


# --------------------------------------------------------------------------- entry point
def write_report(
    scenarios: Sequence[str],
    out: Path,
    sweep_dir: Path | None = None,
    readings_dir: Path | None = None,
    embed: bool = False,
    mapping_path: Path = PAPER_MAPPING,
    oceans_dir: Path | None = None,
    channel_dir: Path | None = None,
) -> tuple[Path, Path]:
    """Write ``OUT/report/index.html`` and ``OUT/report/report.md``; return their paths.

    Parameters
    ----------
    scenarios : names (``pool``, ``lake``, ``sea``) or YAML paths, loaded with their defaults.
    out : the results directory of ``dtrepro run`` (``OUT/<scenario>/``); the report goes to
        ``OUT/report/``.
    sweep_dir, readings_dir : sweep directories of ``dtrepro sweep`` (``DIR/sweeps/<name>``).
    embed : embed the figures as base64 PNG (one movable file) instead of relative links.
    mapping_path : the paper mapping (absent in an installed package).
    oceans_dir : the output directory of ``bench/flow_oceans.py`` (has summary.md).
    channel_dir : a channel sweep directory (``sweeps/channel.yaml``'s, has points.csv).

    Raises
    ------
    ConfigError : a scenario that cannot be loaded.
    ReportError : a sweep directory without points.csv, an ocean directory without
        summary.md, a malformed table or manifest.
    """
    out = Path(out)
    report_dir = out / "report"
    context = ReportContext(
        out, report_dir,
        load_sweep(sweep_dir) if sweep_dir is not None else None,
        load_sweep(readings_dir) if readings_dir is not None else None,
        parse_paper_mapping(mapping_path), embed,
        load_oceans(oceans_dir) if oceans_dir is not None else None, oceans_dir,
        _channel_dir(channel_dir),
    )
    configs = [load_scenario(name) for name in scenarios]
    reports = [build_scenario_report(cfg, out, context.sweep, context.readings, context.mapping)
               for cfg in configs]
    report_dir.mkdir(parents=True, exist_ok=True)
    html_path, md_path = report_dir / "index.html", report_dir / "report.md"
    html_path.write_text(render_html(reports, context), encoding="utf-8")
    md_path.write_text(render_markdown(reports, context), encoding="utf-8")
    return html_path, md_path
