"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF).

This package module itself does not import matplotlib (the stages import it to start their
figure workers early); :mod:`dtrepro.figures.style`, which every figure module imports, selects
the Agg backend.

The closed-loop figures are independent jobs (:data:`SIMULATION_JOBS`), each reading the folders
of some variants. :class:`SimulationFigures` draws them in worker processes while the simulation
goes on: a job starts as soon as the variants it reads are on disk.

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
    """One figure module call: ``module.render(cfg, sim_dir, writer, **kwargs)``.

    ``reads`` are the variant folders it draws from; ``sets`` the figure sets it belongs to.
    """

    module: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    reads: tuple[str, ...] = ()
    sets: tuple[str, ...] = FIGURE_SETS


# heaviest first within each group of equal readiness
SIMULATION_JOBS = (
    FigureJob(
        "fig_effectiveness", {"variants": ("dt",), "panel_files": False}, ("dt",), ("paper",)
    ),
    FigureJob("fig_effectiveness", {"variants": ("dt",), "panel_files": True}, ("dt",), ("all",)),
    FigureJob("fig_matching", {"variants": ("dt",)}, ("dt",), ("all",)),
    FigureJob("fig_matching", {"variants": ("matching",)}, ("matching",)),
    FigureJob(
        "fig_comparison",
        {"panel_files": False, "parts": ("panels",)},
        ("no-dt", "no-matching", "matching"),
        ("paper",),
    ),
    FigureJob(
        "fig_comparison",
        {"panel_files": True, "parts": ("panels",)},
        ("no-dt", "no-matching", "matching"),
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


def _render_job(job: FigureJob, cfg, sim_dir, directory, base) -> dict[str, str]:
    """Run one figure module into its own writer; returns the files written with their hashes."""
    import importlib

    from dtrepro.runner import ArtifactWriter

    writer = ArtifactWriter(directory, base=base)
    importlib.import_module(f"dtrepro.figures.{job.module}").render(
        cfg, sim_dir, writer, **job.kwargs
    )
    return writer.written


def _can_fork() -> bool:
    import multiprocessing
    import threading

    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def _start_pool(workers: int):
    """A process pool of ``workers`` and whether it forks (only when this process runs no other
    thread; spawned workers re-import everything)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    forked = _can_fork()
    context = multiprocessing.get_context("fork" if forked else "spawn")
    return ProcessPoolExecutor(workers, mp_context=context), forked


def _render_stage_job(module: str, directory, base, scenario: str) -> dict[str, str]:
    import importlib

    from dtrepro.runner import ArtifactWriter

    writer = ArtifactWriter(directory, base=base)
    importlib.import_module(f"dtrepro.figures.{module}").render(directory, writer, scenario)
    return writer.written


class _Workers:
    """A context manager owning ``self._pool`` (a process pool or None): leaving the block
    waits for the workers, or cancels what has not started when an exception is raised."""

    _pool = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=exc_type is None, cancel_futures=exc_type is not None)
            self._pool = None


class BackgroundFigure(_Workers):
    """Draw one stage figure (``module.render(directory, writer, scenario)``) in a worker
    process that imports the plotting stack while the stage is still computing.

    With one worker allowed (``$DTREPRO_FIGURE_WORKERS=1``) the figure is drawn in this process
    when :meth:`render` is called. Use as a context manager.
    """

    def __init__(self, workers: int | None = None, module: str | None = None) -> None:
        workers = figure_workers() if workers is None else workers
        self._pool = None
        if workers > 1:
            self._pool, _ = _start_pool(1)
            # knowing the figure, warm up only its module on a flat (2-D) figure: done sooner
            # and taking less CPU from the stage it runs beside
            self._pool.submit(_warm_up, (module,) if module else _SIMULATION_MODULES,
                              module is None)

    def render(self, module: str, writer, scenario: str) -> None:
        """Draw ``module`` from ``writer.directory`` and record its files in ``writer``."""
        args = (module, writer.directory, writer.base, scenario)
        if self._pool is None:
            writer.written.update(_render_stage_job(*args))
        else:
            writer.written.update(self._pool.submit(_render_stage_job, *args).result())


_SIMULATION_MODULES = ("fig_comparison", "fig_effectiveness", "fig_matching")


def _warm_up(modules: tuple[str, ...] = _SIMULATION_MODULES, three_d: bool = True) -> None:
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


class SimulationFigures(_Workers):
    """Draw the closed-loop figures of ``sim_dir`` while its variants are being simulated.

    Parameters
    ----------
    cfg : dtrepro.config.Scenario
        The scenario (passed to every figure module).
    sim_dir : Path
        ``<out>/<scenario>/sim/``.
    writer : dtrepro.runner.ArtifactWriter
        Records the files the jobs write (with their hashes) as if it had written them.
    planned : tuple of str
        Variants this run will write; a job starts when those of them it reads are done
        (:meth:`variant_done`). Jobs reading only unplanned variants (drawn from what is on
        disk) start in :meth:`finish`.
    figure_set : {"paper", "all", "none"}
        Which figures (module docstring); "none" keeps the workers for :meth:`submit`.
    workers : int, optional
        Worker processes (default :func:`figure_workers`); 1 draws in this process, in order.
        Workers are forked when this process runs no other thread, spawned otherwise; they
        import the plotting stack while the simulation runs.

    Use as a context manager; :meth:`finish` waits for every job.
    """

    def __init__(
        self,
        cfg,
        sim_dir,
        writer,
        planned: tuple[str, ...] = (),
        figure_set: str = "paper",
        workers: int | None = None,
    ) -> None:
        if figure_set not in (*FIGURE_SETS, "none"):
            raise ValueError(
                f"figure_set must be one of {(*FIGURE_SETS, 'none')}, got {figure_set!r}"
            )
        self._args = (cfg, sim_dir, writer.directory, writer.base)
        self._writer = writer
        self._planned = set(planned)
        self._done: set[str] = set()
        self._pending = [job for job in SIMULATION_JOBS if figure_set in job.sets]
        self._results: list[tuple[int, Any]] = []
        self._pool = None
        self._forked = False
        workers = figure_workers() if workers is None else workers
        if workers > 1:
            self._pool, self._forked = _start_pool(workers)
            if self._pending:  # forked: one worker imports the plotting stack at once, the
                # other when it draws its first figure (it may first simulate a variant)
                for _ in range(1 if self._forked else workers):
                    self._pool.submit(_warm_up)


    def _ready(self, job: FigureJob, final: bool) -> bool:
        planned = [v for v in job.reads if v in self._planned]
        if not final and not planned:
            return False
        return all(v in self._done for v in planned)

    def _submit_ready(self, final: bool) -> None:
        for job in [j for j in self._pending if self._ready(j, final)]:
            self._pending.remove(job)
            order = SIMULATION_JOBS.index(job)
            if self._pool is None:
                self._results.append((order, _render_job(job, *self._args)))
            else:
                self._results.append((order, self._pool.submit(_render_job, job, *self._args)))

    @property
    def parallel(self) -> bool:
        """Whether there are worker processes (:meth:`submit` works)."""
        return self._pool is not None

    def submit(self, fn, *args):
        """Run ``fn(*args)`` in a worker (a :class:`concurrent.futures.Future`; the arguments
        are pickled); only with workers."""
        if self._pool is None:
            raise RuntimeError("no worker processes (workers=1)")
        return self._pool.submit(fn, *args)

    def variant_done(self, variant: str) -> None:
        """``sim/<variant>/`` is complete: start the jobs that were waiting for it."""
        self._done.add(variant)
        self._submit_ready(final=False)

    def finish(self) -> None:
        """Start the remaining jobs, wait for all, and record their files in the writer.

        Figure files under ``sim_dir`` that this run did not draw (another figure set, or a run
        without figures) are removed: they would show older artifacts than the ones on disk.
        """
        self._submit_ready(final=True)
        drawn: dict[str, str] = {}
        for _, result in sorted(self._results, key=lambda item: item[0]):
            drawn.update(result if isinstance(result, dict) else result.result())
        self._writer.written.update(drawn)
        self._results = []
        self.__exit__(None, None, None)
        remove_stale_figures(self._args[1], self._writer, drawn)


def remove_stale_figures(sim_dir, writer, drawn: dict[str, str]) -> list:
    """Delete ``fig_*.png`` / ``fig_*.pdf`` under ``sim_dir`` not in ``drawn`` (paths relative to
    the writer's base, as the writer records them); returns the removed paths."""
    from pathlib import Path

    base = Path(writer.base if writer.base is not None else writer.directory.parent)
    removed = []
    for path in sorted(Path(sim_dir).rglob("fig_*")):
        if path.suffix in (".png", ".pdf") and path.is_file():
            if path.relative_to(base).as_posix() not in drawn:
                path.unlink()
                removed.append(path)
    return removed


def render_simulation_figures(
    cfg, sim_dir, writer, workers: int | None = None, figure_set: str = "all"
) -> None:
    """Render every closed-loop figure of ``figure_set`` from the ``sim/<variant>/`` artifacts
    present (in ``workers`` processes, :class:`SimulationFigures`)."""
    with SimulationFigures(cfg, sim_dir, writer, (), figure_set, workers) as figures:
        figures.finish()


def render_all(cfg, scenario_dir, figure_set: str = "paper"):
    """Re-draw every figure of a scenario from the artifacts on disk; returns the files written."""
    from pathlib import Path

    from dtrepro.figures import energy_fig, flow_fields, topology_fig
    from dtrepro.runner import ArtifactWriter

    sdir = Path(scenario_dir)
    if not sdir.is_dir():
        raise FileNotFoundError(f"{sdir} does not exist: run `dtrepro run {cfg.name}` first")
    written = []
    for stage, module in (
        ("flow", flow_fields),
        ("topology", topology_fig),
        ("energy", energy_fig),
    ):
        if (sdir / stage).is_dir():
            writer = ArtifactWriter(sdir / stage, base=sdir)
            module.render(sdir / stage, writer, cfg.name)
            written += list(writer.written)
    if (sdir / "sim").is_dir():
        writer = ArtifactWriter(sdir / "sim", base=sdir)
        render_simulation_figures(cfg, sdir / "sim", writer, figure_set=figure_set)
        written += list(writer.written)
    return written
