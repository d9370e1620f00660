"""Channel figures of a sweep (issue 25), drawn from its ``points.csv`` only.

- ``fig_channel_energy_<scenario>.png|pdf``: communication energy against final swarm error,
  one marker per swept case for ``dt`` (periodic sync at its window, event-triggered sync at its
  threshold; the ideal channel and the acoustic one told apart) and for the conventional
  baselines ``no-dt`` and ``no-dt-rejection`` — median over the seeds with the 5-95 % range as
  error bars on both axes.
- ``fig_channel_loss_<scenario>.png|pdf``: when the sweep holds acoustic cases that differ only
  in their Bernoulli loss rate (the plain acoustic case is 0 %), the final swarm error, the
  smallest inter-AUV distance, the smallest obstacle clearance and the energy against the loss
  rate, median and 5-95 % band over the seeds, per variant.

A sweep without acoustic points has neither figure.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dtrepro.channel_summary import by_case, case_label, read_points, values

VARIANTS = {  # variant: (label, colour, marker)
    "dt": ("dt (twin)", "tab:blue", "o"),
    "no-dt-rejection": ("no-dt + disturbance observer", "tab:green", "s"),
    "no-dt": ("no-dt (paper's baseline)", "tab:red", "^"),
}
FIXED = ("comm.channel.kind",)
LOSS_KEYS = {"comm.channel.loss.kind", "comm.channel.loss.p"}


def _stats(numbers: np.ndarray) -> tuple[float, float, float]:
    if not numbers.size:
        return math.nan, math.nan, math.nan
    p5, p50, p95 = np.percentile(numbers, [5, 50, 95])
    return float(p50), float(p5), float(p95)


def _energy_figure(groups, scenario: str, writer) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.5, 6.0), constrained_layout=True)
    dt_points: list[tuple[float, float, str]] = []
    for variant, (label, colour, marker) in VARIANTS.items():
        first = True
        for case, members in groups.items():
            energy = _stats(values(members, f"m:sim/{variant}:energy.total_J"))
            error = _stats(values(members, f"m:sim/{variant}:swarm.final_error_max_m"))
            if math.isnan(energy[0]) or math.isnan(error[0]):
                continue
            acoustic = dict(case).get("comm.channel.kind") == "acoustic"
            ax.errorbar(
                energy[0], error[0],
                xerr=[[energy[0] - energy[1]], [energy[2] - energy[0]]],
                yerr=[[error[0] - error[1]], [error[2] - error[0]]],
                fmt=marker, color=colour, mfc=colour if acoustic else "white", ms=7,
                capsize=2, alpha=0.9, label=label if first else None,
            )
            first = False
            if variant == "dt":
                dt_points.append((energy[0], error[0], case_label(case)))
    _label_clusters(ax, dt_points, VARIANTS["dt"][1])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(0.05, color="0.4", ls="--", lw=1)
    ax.text(ax.get_xlim()[0], 0.052, " swarm bar 0.05 m", fontsize=8, color="0.4", va="bottom")
    ax.set_xlabel("communication energy of the run, E_total summed over the ledger (J)")
    ax.set_ylabel("final swarm error, max over AUVs (m)")
    ax.set_title(f"{scenario}: energy against final swarm error (median, 5-95 % over seeds; "
                 "hollow = ideal channel)", fontsize=10)
    ax.legend(loc="best", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    writer.figure(f"fig_channel_energy_{scenario}", fig)
    plt.close(fig)


def _label_clusters(ax, points: list[tuple[float, float, str]], colour: str) -> None:
    """One label per cluster of points at the same energy (within 3 %): the cases at one energy
    (e.g. every loss rate: lost messages cost what delivered ones do) are listed together, by
    error, next to the cluster's highest (or, every other cluster, lowest) point, instead of
    labels drawn over each other."""
    clusters: list[list[tuple[float, float, str]]] = []
    for point in sorted(points):
        if clusters and point[0] <= 1.03 * clusters[-1][0][0]:
            clusters[-1].append(point)
        else:
            clusters.append([point])
    for k, cluster in enumerate(clusters):
        # neighbouring clusters alternate: the label above the highest point, or below the lowest
        above = k % 2 == 0
        cluster.sort(key=lambda p: -p[1] if above else p[1])
        energy, error, _ = cluster[0]
        ax.annotate("\n".join(p[2] for p in cluster), (energy, error), textcoords="offset points",
                    xytext=(6, 4 if above else -6), fontsize=8, color=colour,
                    va="bottom" if above else "top")


def _loss_cases(groups) -> list[tuple[float, list[dict[str, str]]]]:
    """(loss rate, points) of the acoustic cases that differ only in their Bernoulli loss."""
    out = []
    for case, members in groups.items():
        keys = dict(case)
        if keys.get("comm.channel.kind") != "acoustic":
            continue
        others = set(keys) - set(FIXED) - LOSS_KEYS
        if others:
            continue
        if "comm.channel.loss.kind" in keys and keys["comm.channel.loss.kind"] != "bernoulli":
            continue
        out.append((float(keys.get("comm.channel.loss.p", 0.0)), members))
    return sorted(out, key=lambda item: item[0])


def _loss_figure(cases, scenario: str, writer) -> None:
    import matplotlib.pyplot as plt

    panels = [
        ("swarm.final_error_max_m", "final swarm error (m)", 0.05),
        ("swarm.min_inter_auv_distance_m", "smallest inter-AUV distance (m)", 0.25),
        ("swarm.min_obstacle_clearance_m", "smallest obstacle clearance (m)", 0.0),
        ("energy.total_J", "communication energy (J)", None),
    ]
    rates = np.array([100 * rate for rate, _ in cases])
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    for ax, (key, title, bound) in zip(axes.ravel(), panels, strict=True):
        for variant, (label, colour, marker) in VARIANTS.items():
            stats = np.array([_stats(values(m, f"m:sim/{variant}:{key}")) for _, m in cases])
            if np.isnan(stats[:, 0]).all():
                continue
            ax.plot(rates, stats[:, 0], marker=marker, color=colour, label=label)
            ax.fill_between(rates, stats[:, 1], stats[:, 2], color=colour, alpha=0.15)
        if bound is not None:
            ax.axhline(bound, color="0.4", ls="--", lw=1)
        ax.set_xlabel("Bernoulli loss per receiver (%)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    seeds = min(len(m) for _, m in cases)
    fig.suptitle(f"{scenario}: the acoustic channel under loss (median, 5-95 % band over "
                 f"{seeds}+ seeds)", fontsize=11)
    writer.figure(f"fig_channel_loss_{scenario}", fig)
    plt.close(fig)


def draw_channel_figures(sweep_dir: Path, writer) -> None:
    """Draw the channel figures of ``sweep_dir`` with ``writer`` (none without acoustic points)."""
    rows = read_points(sweep_dir)
    if not any(r.get("set:comm.channel.kind") == "acoustic" for r in rows):
        return
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        groups = by_case(rows, scenario)
        _energy_figure(groups, scenario, writer)
        cases = _loss_cases(groups)
        if len(cases) >= 2:
            _loss_figure(cases, scenario, writer)
