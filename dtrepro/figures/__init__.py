"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF)."""

import matplotlib

matplotlib.use("Agg")


# Independent figure jobs of the simulate stage, heaviest first: (module, keyword arguments).
_SIMULATION_JOBS = (
    ("fig_effectiveness", {"variants": ("dt",)}),
    ("fig_comparison", {}),
    ("fig_effectiveness", {"variants": ("no-matching", "matching")}),
    ("fig_matching", {}),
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


def _render_job(module: str, kwargs: dict, cfg, sim_dir, directory, base) -> dict[str, str]:
    """Run one figure module into its own writer; returns the files written with their hashes."""
    import importlib

    from dtrepro.runner import ArtifactWriter

    writer = ArtifactWriter(directory, base=base)
    importlib.import_module(f"dtrepro.figures.{module}").render(cfg, sim_dir, writer, **kwargs)
    return writer.written


def render_simulation_figures(cfg, sim_dir, writer, workers: int | None = None) -> None:
    """Render every closed-loop figure from the ``sim/<variant>/`` artifacts present.

    The figure modules only read artifacts, so they run as independent jobs; with ``workers`` > 1
    (default :func:`figure_workers`) they are drawn in that many processes (forked when this
    process runs no other thread, spawned otherwise). The files and hashes each job wrote are
    recorded in ``writer`` as if it had written them.
    """
    import multiprocessing
    import threading
    from concurrent.futures import ProcessPoolExecutor

    workers = figure_workers() if workers is None else workers
    args = (cfg, sim_dir, writer.directory, writer.base)
    if workers <= 1:
        for module, kwargs in _SIMULATION_JOBS:
            writer.written.update(_render_job(module, kwargs, *args))
        return
    method = (
        "fork"
        if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
        else "spawn"
    )
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method)) as pool:
        futures = [pool.submit(_render_job, m, kw, *args) for m, kw in _SIMULATION_JOBS]
        for future in futures:
            writer.written.update(future.result())


def render_all(cfg, scenario_dir):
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
        render_simulation_figures(cfg, sdir / "sim", writer)
        written += list(writer.written)
    return written
