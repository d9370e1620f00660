"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF)."""

import matplotlib

matplotlib.use("Agg")


def render_simulation_figures(cfg, sim_dir, writer) -> None:
    """Render every closed-loop figure from the ``sim/<variant>/`` artifacts present."""
    from dtrepro.figures import fig_comparison, fig_effectiveness, fig_matching

    fig_effectiveness.render(cfg, sim_dir, writer)
    fig_comparison.render(cfg, sim_dir, writer)
    fig_matching.render(cfg, sim_dir, writer)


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
