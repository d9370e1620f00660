"""Fig 4 / 6 / 8 analogues: comparison with other swarm set-ups, and the change-time errors.

Reads ``sim/<variant>/trajectories.csv`` (+ obstacles, metrics) and ``topology/edges.csv``:

- (a) AUV trajectories without DT models (``no-dt``, the paper's baseline: nominal model, no flow
  estimate, positions exchanged every step),
- (a2) the other no-twin baseline (``no-dt-model``: the twin's model and flow estimate, real-time
  exchange), in the grid slot of (b),
- (b) communication energy — drawn by the energy stage (``energy/fig_energy``), not here,
- (c)/(d) AUV / twin trajectories without the matching algorithm (``no-matching``),
- (e)/(f) AUV / twin trajectories with the matching algorithm (``matching``).

On the changing-scenario runs (mass of AUVs 3, 4 drops and their desired depth rises at
``cfg.change.time_s``) the positions at the change time are marked. ``fig_change_errors`` plots the
largest swarm error max_ij E_ij and the largest matching error max_i ‖p̂_i − p_i‖ over time, with
and without matching, with the change time marked and the final values in the legend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dtrepro.figures.fig_effectiveness import (
    RunData,
    draw_trajectories_3d,
    final_value,
    load_edges,
    load_run,
    matching_error_norms,
    shade_sync_parts,
    swarm_error_norms,
)
from dtrepro.figures.style import close, fixed_layout, new_figure

COMPARISON_FIG = {"pool": "4", "lake": "6", "sea": "8"}
ENERGY_PANEL = "(b) communication energy: see energy/fig_energy (drawn by the energy stage)"

# letter, variant folder, twins?, title, stem
PANELS = (
    ("a", "no-dt", False, "trajectories without DT models", "no_dt_trajectories"),
    (
        "a2",
        "no-dt-model",
        False,
        "no DT, the twin's model, real-time exchange",
        "no_dt_model_trajectories",
    ),
    (
        "c",
        "no-matching",
        False,
        "AUV trajectories without matching",
        "no_matching_auv_trajectories",
    ),
    ("d", "no-matching", True, "DT trajectories without matching", "no_matching_twin_trajectories"),
    ("e", "matching", False, "AUV trajectories with matching", "matching_auv_trajectories"),
    ("f", "matching", True, "DT trajectories with matching", "matching_twin_trajectories"),
)
GRID_SLOT = {"a": 1, "a2": 2, "c": 3, "d": 4, "e": 5, "f": 6}  # 2 x 3; (b) is drawn elsewhere
CHANGE_STYLE = {
    "no-matching": ("#d62728", "without matching"),
    "matching": ("#1f77b4", "with matching"),
}


def _paper(cfg) -> tuple[str, str]:
    number = COMPARISON_FIG.get(cfg.name)
    return (f"Fig {number}", f"fig_{number}") if number else ("Fig 4/6/8-style", "fig_cmp_")


def _summary(run: RunData) -> str:
    m = run.metrics
    parts = []
    for key, label in (
        ("swarm.final_error_max_m", "final swarm err max"),
        ("twin.final_matching_error_max_m", "matching err max"),
    ):
        value = m.get(key)
        if isinstance(value, int | float):
            parts.append(f"{label} {value:.3f} m")
    return ", ".join(parts)


def _draw(ax, run: RunData, cfg, twins: bool, legend: bool = True) -> None:
    mark = cfg.change.time_s if run.has_change else None
    draw_trajectories_3d(ax, run, cfg, twins=twins, mark_time=mark, legend=legend)


def render_panels(cfg, runs: dict[str, RunData], writer, panel_files: bool = True) -> None:
    """``fig_comparison`` (2 x 3 grid; panel (b) is the energy stage's, its slot shows (a2))
    [and one file per panel]."""
    paper, prefix = _paper(cfg)
    present = [p for p in PANELS if p[1] in runs and (not p[2] or runs[p[1]].p_twin is not None)]
    if not present:
        return
    fig = new_figure(19, 11.5)
    for letter, variant, twins, title, _ in present:
        run = runs[variant]
        ax = fig.add_subplot(2, 3, GRID_SLOT[letter], projection="3d")
        _draw(ax, run, cfg, twins, legend=letter in ("a", "d"))  # one legend per row
        summary = _summary(run)
        ax.set_title(f"({letter}) {title}" + (f"\n{summary}" if summary else ""), fontsize=10)
    change = cfg.change
    missing = [f"({p[0]})" for p in PANELS if p not in present]
    fig.suptitle(
        f"{cfg.name}: comparison with other swarm set-ups ({paper}(a), (c)-(f) analogue, (a2) "
        "the no-twin baseline with the twin's model; "
        f"{ENERGY_PANEL})"
        + (f"\nmissing runs, panels skipped: {' '.join(missing)}" if missing else "")
        + f"\nchanging scenario in (c)-(f): at t = {change.time_s:g} s the mass of AUVs "
        f"{', '.join(str(a) for a in change.auvs)} drops by {change.mass_drop_fraction:.0%} "
        f"and their desired depth becomes {change.new_depth_m:g} m",
        fontsize=11,
    )
    fixed_layout(fig, 0.008, 0.992, 0.013, 0.909, wspace=0.041, hspace=0.108)
    writer.figure("fig_comparison", fig)
    close(fig)
    if not panel_files:
        return
    for letter, variant, twins, title, stem in present:
        run = runs[variant]
        fig = new_figure(7.5, 6.0)
        ax = fig.add_subplot(111, projection="3d")
        _draw(ax, run, cfg, twins)
        summary = _summary(run)
        ax.set_title(
            f"{cfg.name}: ({letter}) {title} ({paper}({letter}) analogue)"
            + (f"\n{summary}" if summary else ""),
            fontsize=9,
        )
        writer.figure(f"{prefix}{letter}_{stem}", fig)
        close(fig)


def render_change_errors(
    cfg, runs: dict[str, RunData], edges: np.ndarray, edge_note: str, writer
) -> None:
    """``fig_change_errors``: max swarm and matching errors vs time, with/without matching."""
    present = [v for v in ("no-matching", "matching") if v in runs]
    if not present:
        return
    paper, _ = _paper(cfg)
    fig = new_figure(13, 4.6)
    ax_s = fig.add_subplot(1, 2, 1)
    ax_m = fig.add_subplot(1, 2, 2)
    t_end = max(runs[v].t[-1] for v in present)
    for ax in (ax_s, ax_m):
        shade_sync_parts(ax, cfg, t_end, label=ax is ax_s)
    for variant in present:
        run = runs[variant]
        colour, label = CHANGE_STYLE[variant]
        swarm = swarm_error_norms(run.p, run.offsets, edges).max(axis=1)
        ax_s.plot(
            run.t, swarm, color=colour, lw=1.3, label=f"{label} (final {final_value(swarm):.3f} m)"
        )
        match = matching_error_norms(run)
        if match is not None:
            worst = match.max(axis=1)
            ax_m.plot(
                run.t,
                worst,
                color=colour,
                lw=1.3,
                label=f"{label} (final {final_value(worst):.3f} m)",
            )
    for ax in (ax_s, ax_m):
        ax.axvline(
            cfg.change.time_s,
            color="k",
            ls="--",
            lw=1.0,
            label=f"change at {cfg.change.time_s:g} s",
        )
        ax.set_xlabel("time (s)")
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8, loc="upper right")
    ax_s.set_ylabel("max over pairs of E_ij (m)")
    ax_s.set_title(f"swarm error, {edge_note}", fontsize=10)
    ax_m.set_ylabel("max over AUVs of ‖p̂_i − p_i‖ (m)")
    ax_m.set_title("virtual-real matching error", fontsize=10)
    fig.suptitle(
        f"{cfg.name}: errors in the changing scenario, with vs without matching "
        f"(quantities the text quotes for {paper}(c)-(f); final = mean over the last 10 %)",
        fontsize=11,
    )
    fixed_layout(fig, 0.052, 0.989, 0.128, 0.86, wspace=0.133)
    writer.figure("fig_change_errors", fig)
    close(fig)


def render(
    cfg,
    sim_dir: Path,
    writer,
    panel_files: bool = True,
    parts: tuple[str, ...] = ("panels", "errors"),
) -> None:
    """Draw ``fig_comparison`` (+ per-panel files) and ``fig_change_errors`` into the writer.

    Parameters
    ----------
    cfg : dtrepro.config.Scenario
        Scenario (name, target, change time and description, windows T_w and sync).
    sim_dir : Path
        ``<out>/<scenario>/sim/``; panels whose variant folder is absent are skipped.
    writer : dtrepro.context.ArtifactWriter
        Writes into its current directory (``sim/`` in the simulate stage).
    panel_files : bool
        Also write one file per panel (``fig_4a_no_dt_trajectories`` ...).
    parts : tuple of str
        ``"panels"``: ``fig_comparison`` (and the panel files); ``"errors"``:
        ``fig_change_errors`` (separate jobs of the simulate stage).
    """
    sim_dir = Path(sim_dir)
    runs = {}
    wanted = ("no-dt", "no-dt-model", "no-matching", "matching") if "panels" in parts else (
        CHANGE_STYLE
    )
    for variant in wanted:
        run = load_run(sim_dir / variant)
        if run is not None:
            runs[variant] = run
    if not runs:
        return
    if "panels" in parts:
        render_panels(cfg, runs, writer, panel_files)
    if "errors" in parts:
        n_auv = next(iter(runs.values())).n_auv
        edges, note = load_edges(sim_dir, n_auv)
        render_change_errors(cfg, runs, edges, note, writer)
