"""One module per paper figure. Each reads artifacts only (Agg backend, PNG + PDF)."""

import matplotlib

matplotlib.use("Agg")


def render_simulation_figures(cfg, sim_dir, writer) -> None:
    """Render every closed-loop figure from the ``sim/<variant>/`` artifacts present."""
    from dtrepro.figures import fig_comparison, fig_effectiveness, fig_matching

    fig_effectiveness.render(cfg, sim_dir, writer)
    fig_comparison.render(cfg, sim_dir, writer)
    fig_matching.render(cfg, sim_dir, writer)
