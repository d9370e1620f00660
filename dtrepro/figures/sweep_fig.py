"""Sweep figures, drawn from a sweep directory's files only (points.csv, summary.csv, sweep.json).

- 1-D grid (one ``grid`` key, no ``cases`` or ``random``): per scenario, every thresholded metric
  against the swept value, median with the 5-95 % band over the seeds and the threshold's bound
  (read from a point's manifest) as a dashed line: ``fig_sweep_<scenario>.png|pdf``.
- 2-D grid (two ``grid`` keys, no ``cases`` or ``random``): per scenario, a heat map of the share
  of points on which every threshold passes: ``fig_pass_rate_<scenario>.png|pdf``.
- ``cases`` only (no grid, no random; e.g. the readings): the 1-D figure with one tick per case
  (``config`` = the unchanged scenario): ``fig_sweep_<scenario>.png|pdf``.

Other sweeps (seeds only, random draws, grid with cases) have their tables and no figure of these.
A sweep with acoustic-channel points also gets the channel figures
(:mod:`dtrepro.figures.channel_fig`).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import yaml


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _value(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _axis(texts: list[str]) -> tuple[list[float], list[str]]:
    """Positions and tick labels for the swept values (numeric values at their value)."""
    values = [_value(t) for t in texts]
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], texts
    return [float(k) for k in range(len(texts))], texts


def _metric_column(metric: str, columns: list[str]) -> str | None:
    """The ``m:`` column of a threshold's metric string (bare names must be unique)."""
    if ":" in metric:
        return f"m:{metric}" if f"m:{metric}" in columns else None
    hits = [c for c in columns if c.startswith("m:") and c.rsplit(":", 1)[1] == metric]
    return hits[0] if len(hits) == 1 else None


def _bounds(sweep_dir: Path, rows: list[dict[str, str]]) -> dict[str, tuple[str, float]]:
    """Threshold metric -> (op, bound) from the manifest of the first ok point."""
    for row in rows:
        if row["status"] != "ok":
            continue
        path = sweep_dir / row["dir"] / row["scenario"] / "manifest.json"
        try:
            config = json.loads(path.read_text()).get("config") or {}
        except (OSError, json.JSONDecodeError):
            continue
        return {t["metric"]: (t["op"], float(t["bound"])) for t in config.get("thresholds", [])}
    return {}


def _one_d(
    sweep_dir: Path,
    groups: list[str],
    axis: tuple[list[float], list[str]],
    xlabel: str,
    scenario: str,
    writer: Any,
) -> None:
    from dtrepro.figures.style import close, new_figure

    rows = [r for r in _read_csv(sweep_dir / "points.csv") if r["scenario"] == scenario]
    summary = [r for r in _read_csv(sweep_dir / "summary.csv") if r["scenario"] == scenario]
    columns = list(rows[0]) if rows else []
    metrics = [c[len("pass:") :] for c in columns if c.startswith("pass:")]
    pairs = [(m, _metric_column(m, columns)) for m in metrics]
    pairs = [(m, c) for m, c in pairs if c is not None]
    if not pairs:
        return
    bounds = _bounds(sweep_dir, rows)
    x, labels = axis
    ncols = min(3, len(pairs))
    nrows = math.ceil(len(pairs) / ncols)
    fig = new_figure(4.2 * ncols, 2.6 * nrows)
    for k, (metric, column) in enumerate(pairs):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        stats = {r["group"]: r for r in summary if r["column"] == column}
        got = [stats.get(group, {}) for group in groups]
        p5, p50, p95 = ([_float(s.get(q, "")) for s in got] for q in ("p5", "p50", "p95"))
        ax.fill_between(x, p5, p95, alpha=0.25, color="#1f77b4", label="5-95 %")
        ax.plot(x, p50, "o-", color="#1f77b4", label="median")
        if metric in bounds:
            op, bound = bounds[metric]
            ax.axhline(bound, color="#d62728", ls="--", lw=1, label=f"{op} {bound:g}")
        ax.set_title(metric, fontsize=8)
        ax.set_xticks(x, labels, fontsize=7, **({} if xlabel else {"rotation": 30, "ha": "right"}))
        ax.tick_params(axis="y", labelsize=7)
        if k == 0:
            ax.legend(fontsize=7)
    if xlabel:
        fig.supxlabel(xlabel)
    fig.tight_layout()
    writer.figure(f"fig_sweep_{scenario}", fig)
    close(fig)


def _all_pass_rate(rows: list[dict[str, str]]) -> float:
    """Share of ok points on which every threshold with a verdict passed (NaN: no ok point)."""
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return math.nan
    verdicts = [[v for c, v in r.items() if c.startswith("pass:") and v != ""] for r in ok]
    return sum(all(v == "1" for v in vs) for vs in verdicts) / len(ok)


def _two_d(sweep_dir: Path, keys: list[str], grid: dict[str, list[str]], scenario: str,
           writer: Any) -> None:  # fmt: skip
    import numpy as np

    from dtrepro.figures.style import close, new_figure

    rows = [r for r in _read_csv(sweep_dir / "points.csv") if r["scenario"] == scenario]
    first, second = keys
    rates = np.full((len(grid[second]), len(grid[first])), np.nan)
    for i, v2 in enumerate(grid[second]):
        for j, v1 in enumerate(grid[first]):
            cell = [r for r in rows if r[f"set:{first}"] == v1 and r[f"set:{second}"] == v2]
            rates[i, j] = _all_pass_rate(cell)
    fig = new_figure(1.2 * len(grid[first]) + 3.0, 0.8 * len(grid[second]) + 2.0)
    ax = fig.add_subplot(1, 1, 1)
    image = ax.imshow(rates, vmin=0.0, vmax=1.0, cmap="RdYlGn", origin="lower", aspect="auto")
    for i in range(rates.shape[0]):
        for j in range(rates.shape[1]):
            text = "—" if np.isnan(rates[i, j]) else f"{rates[i, j]:.2f}"
            ax.text(j, i, text, ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(grid[first])), grid[first])
    ax.set_yticks(range(len(grid[second])), grid[second])
    ax.set_xlabel(first)
    ax.set_ylabel(second)
    ax.grid(False)
    ax.set_title(f"{scenario}: share of points passing every threshold", fontsize=9)
    fig.colorbar(image, ax=ax, label="pass rate")
    fig.tight_layout()
    writer.figure(f"fig_pass_rate_{scenario}", fig)
    close(fig)


def draw_sweep_figures(sweep_dir: Path) -> list[Path]:
    """Draw the figures a sweep's shape calls for into ``sweep_dir``; return the files written."""
    from dtrepro.context import ArtifactWriter, yaml_text
    from dtrepro.figures.channel_fig import draw_channel_figures

    sweep_dir = Path(sweep_dir)
    info = json.loads((sweep_dir / "sweep.json").read_text())
    spec = info["sweep"]
    grid = {key: [yaml_text(v) for v in values] for key, values in spec.get("grid", {}).items()}
    cases = spec.get("cases", [[]])
    random = spec.get("random") is not None
    writer = ArtifactWriter(sweep_dir, base=sweep_dir)
    scenarios = list(dict.fromkeys(r["scenario"] for r in _read_csv(sweep_dir / "points.csv")))
    draw_channel_figures(sweep_dir, writer)
    if random or (grid and cases != [[]]) or len(grid) > 2:
        return [sweep_dir / name for name in writer.written]
    for scenario in scenarios:
        if len(grid) == 1:
            ((key, values),) = grid.items()
            groups = [f"{key}={v}" for v in values]
            _one_d(sweep_dir, groups, _axis(values), key, scenario, writer)
        elif len(grid) == 2:
            _two_d(sweep_dir, list(grid), grid, scenario, writer)
        elif len(cases) > 1:
            groups = list(dict.fromkeys(r["group"] for r in _read_csv(sweep_dir / "summary.csv")))
            labels = [g.replace(";", "\n") or "config" for g in groups]
            positions = [float(k) for k in range(len(groups))]
            _one_d(sweep_dir, groups, (positions, labels), "", scenario, writer)
    return [sweep_dir / name for name in writer.written]
