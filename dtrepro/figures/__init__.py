"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF).

This package module itself does not import matplotlib (the runner imports it to plan the figure
jobs); :mod:`dtrepro.figures.style`, which every figure module imports, selects the Agg backend.

Every figure is a job (:class:`FigureJob`, all in :data:`FIGURE_JOBS`) that declares the artifact
units it reads (a stage's folder, or one ``sim/<variant>`` folder) and the stage folder it draws
into. The runner (:class:`dtrepro.runner.FigureScheduler`) starts a job in a worker process as
soon as the units it reads are written, and gives it the resolved config the artifacts were
computed from (the manifest's, never a live ``--set``). No stage imports this package.

Two sets: ``"paper"`` (the default of the stages) holds the analogues of the paper's figures —
``dt/fig_effectiveness`` (Fig 2(f)-(k)), ``fig_comparison`` (Fig 4(a), (c)-(f)),
``fig_change_errors`` and ``matching/fig_matching_parameters`` (φ_i converging to the true
values, before and after the change); ``"all"`` adds one file per panel of the first two, the
Fig 2 layout applied to the ``no-matching`` and ``matching`` runs and ``dt/fig_matching_parameters``
(``dtrepro simulate --all-figures``, ``dtrepro figures --all``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

FIGURE_SETS = ("paper", "all")


@dataclass(frozen=True)
class FigureJob:
    """One figure module call into the folder of ``stage``.

    A closed-loop job (``stage == "sim"``) calls ``module.render(cfg, sim_dir, writer, **kwargs)``
    and ``reads`` are the variant folders it draws from; a stage figure calls
    ``module.render(directory, writer, cfg.name)`` on its stage's own folder. ``sets`` are the
    figure sets it belongs to.
    """

    module: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    reads: tuple[str, ...] = ()
    sets: tuple[str, ...] = FIGURE_SETS
    stage: str = "sim"

    @property
    def units(self) -> tuple[str, ...]:
        """The artifact units it reads: ``sim/<variant>`` folders or a stage's folder."""
        if self.stage == "sim":
            return tuple(f"sim/{variant}" for variant in self.reads)
        return (self.stage,)


# heaviest first within each group of equal readiness
SIMULATION_JOBS = (
    FigureJob(
        "fig_effectiveness", {"variants": ("dt",), "panel_files": False}, ("dt",), ("paper",)
    ),
    FigureJob("fig_effectiveness", {"variants": ("dt",), "panel_files": True}, ("dt",), ("all",)),
    FigureJob(
        "fig_effectiveness",
        {"variants": ("dt-literal",), "panel_files": False},
        ("dt-literal",),
    ),
    FigureJob("fig_matching", {"variants": ("dt",)}, ("dt",), ("all",)),
    FigureJob("fig_matching", {"variants": ("matching",)}, ("matching",)),
    FigureJob(
        "fig_comparison",
        {"panel_files": False, "parts": ("panels",)},
        ("no-dt", "no-dt-model", "no-matching", "matching"),
        ("paper",),
    ),
    FigureJob(
        "fig_comparison",
        {"panel_files": True, "parts": ("panels",)},
        ("no-dt", "no-dt-model", "no-matching", "matching"),
        ("all",),
    ),
    FigureJob("fig_comparison", {"parts": ("errors",)}, ("no-matching", "matching")),
    FigureJob(
        "fig_effectiveness",
        {"variants": ("no-matching", "matching")},
        ("no-matching", "matching"),
        ("all",),
    ),
)


STAGE_JOBS = (
    FigureJob("flow_fields", stage="flow"),
    FigureJob("topology_fig", stage="topology"),
    FigureJob("energy_fig", stage="energy"),
)
FIGURE_JOBS = STAGE_JOBS + SIMULATION_JOBS


def select_jobs(stages, figure_set: str = "paper") -> list[FigureJob]:
    """The jobs drawing into ``stages``: every stage figure, and the closed-loop figures of
    ``figure_set`` (``"paper"``, ``"all"`` or ``"none"``)."""
    if figure_set not in (*FIGURE_SETS, "none"):
        raise ValueError(f"figure_set must be one of {(*FIGURE_SETS, 'none')}, got {figure_set!r}")
    return [
        job
        for job in FIGURE_JOBS
        if job.stage in stages and (job.stage != "sim" or figure_set in job.sets)
    ]


def figure_workers() -> int:
    """Processes that draw figures in parallel: ``$DTREPRO_FIGURE_WORKERS`` or min(2, cores)."""
    import os

    value = os.environ.get("DTREPRO_FIGURE_WORKERS")
    if value:
        try:
            return max(1, int(value))
        except ValueError as exc:
            raise ValueError(f"DTREPRO_FIGURE_WORKERS must be an integer, got {value!r}") from exc
    return max(1, min(2, os.cpu_count() or 1))


def render_job(job: FigureJob, cfg, scenario_dir) -> dict[str, str]:
    """Draw one job from the artifacts under ``scenario_dir``; returns the files written (relative
    to ``scenario_dir``) with their SHA-256."""
    import importlib
    from pathlib import Path

    from dtrepro.context import ArtifactWriter

    directory = Path(scenario_dir) / job.stage
    writer = ArtifactWriter(directory, base=Path(scenario_dir))
    module = importlib.import_module(f"dtrepro.figures.{job.module}")
    if job.stage == "sim":
        module.render(cfg, directory, writer, **job.kwargs)
    else:
        module.render(directory, writer, cfg.name)
    return writer.written


def warm_up(modules: tuple[str, ...], three_d: bool = True) -> None:
    """Import the plotting stack and ``modules`` and draw a tiny figure once (fonts, both
    backends; a 3-D axes if ``three_d``), so the first real job of a worker does not pay for it."""
    import importlib
    import io

    from dtrepro.figures.style import plt

    for module in modules:
        importlib.import_module(f"dtrepro.figures.{module}")
    fig = plt.figure(figsize=(1, 1))
    if three_d:
        fig.add_subplot(111, projection="3d").set_title("x")
    else:
        fig.add_subplot(111).set_title("x")
    for fmt in ("png", "pdf"):
        fig.savefig(io.BytesIO(), format=fmt)
    plt.close(fig)


def remove_stale_figures(stage_dir, base, drawn: dict[str, str]) -> list:
    """Delete ``fig_*.png`` / ``fig_*.pdf`` under ``stage_dir`` not in ``drawn`` (paths relative to
    ``base``, as the writer records them): they would show older artifacts than the ones on disk.
    Returns the removed paths."""
    from pathlib import Path

    removed = []
    for path in sorted(Path(stage_dir).rglob("fig_*")):
        if path.suffix in (".png", ".pdf") and path.is_file():
            if path.relative_to(base).as_posix() not in drawn:
                path.unlink()
                removed.append(path)
    return removed
