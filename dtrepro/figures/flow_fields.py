"""Fig 2(c)-(e) / 5(c)-(e) / 7(c)-(e) analogues: true field, predicted field, prediction error,
and beside e_c the estimate's own predictive uncertainty σ̂ on the same colour scale.

Reads ``flow/field.csv`` (and ``flow/metrics.json`` for the identifiable share) only. Each panel
is a horizontal slice (the grid level nearest the middle depth) with arrows for the horizontal
components and colour for the speed (or e_c, σ̂).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import LogNorm

from dtrepro.figures.style import close, fixed_layout, new_figure

FIGS = {"pool": "Fig 2", "lake": "Fig 5", "sea": "Fig 7"}


def _slice(field: pd.DataFrame) -> pd.DataFrame:
    levels = np.sort(field["z"].unique())
    z = levels[len(levels) // 2]
    return field[np.isclose(field["z"], z)], z


def _identifiable_share(flow_dir: Path) -> str:
    """The share of the grid where σ̂ is below the stated fraction of the estimated speed, from
    ``metrics.json`` ("n/a" when it has none)."""
    try:
        value = json.loads((flow_dir / "metrics.json").read_text())["flow.identifiable_share"]
    except (OSError, ValueError, KeyError):
        return "n/a"
    return f"{100 * float(value):.0f} % of the grid"


def render(flow_dir: Path, writer, scenario: str) -> None:
    field = pd.read_csv(Path(flow_dir) / "field.csv")
    sl, z = _slice(field)
    xs, ys = np.sort(sl["x"].unique()), np.sort(sl["y"].unique())
    shape = (xs.size, ys.size)
    sl = sl.sort_values(["x", "y"])
    X = sl["x"].to_numpy().reshape(shape)
    Y = sl["y"].to_numpy().reshape(shape)
    label = FIGS.get(scenario, "Fig")
    panels = [
        ("true", "c", "real flow field"),
        ("pred", "d", "predicted flow field"),
    ]
    speed_max = max(
        np.sqrt(sl[f"vx_{k}"] ** 2 + sl[f"vy_{k}"] ** 2 + sl[f"vz_{k}"] ** 2).max()
        for k, _, _ in panels
    )
    has_sigma = "sigma_mps" in field.columns
    n_panels = 4 if has_sigma else 3
    fig = new_figure(5 * n_panels, 4.4)
    for idx, (key, letter, title) in enumerate(panels):
        ax = fig.add_subplot(1, n_panels, idx + 1)
        vx = sl[f"vx_{key}"].to_numpy().reshape(shape)
        vy = sl[f"vy_{key}"].to_numpy().reshape(shape)
        vz = sl[f"vz_{key}"].to_numpy().reshape(shape)
        speed = np.sqrt(vx**2 + vy**2 + vz**2)
        im = ax.pcolormesh(X, Y, speed, shading="auto", cmap="viridis", vmin=0, vmax=speed_max)
        # arrows in data units: the fastest horizontal current spans one grid spacing
        spacing = min(np.diff(xs).min(), np.diff(ys).min())
        h_max = max(float(np.hypot(vx, vy).max()), 1e-12)
        ax.quiver(
            X,
            Y,
            vx,
            vy,
            color="white",
            angles="xy",
            scale_units="xy",
            scale=h_max / spacing,
            width=0.006,
        )
        ax.set_title(f"({letter}) {title}, z = {z:.2f} m")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, label="speed (m/s)", shrink=0.8)
    err = sl["e_c"].to_numpy().reshape(shape)
    sigma = sl["sigma_mps"].to_numpy().reshape(shape) if has_sigma else None
    # e_c and σ̂ share one logarithmic colour scale, so where σ̂ is darker than e_c the estimate
    # is sure of more than it knows (three decades below the largest value)
    top = max(float(err.max()), float(sigma.max()) if has_sigma else 0.0, 1e-15)
    norm = LogNorm(vmin=top * 1e-3, vmax=top) if has_sigma else None
    ax = fig.add_subplot(1, n_panels, 3)
    im = ax.pcolormesh(X, Y, np.maximum(err, top * 1e-3) if has_sigma else err, shading="auto",
                       cmap="magma", norm=norm)
    ax.set_title(f"(e) prediction error e_c\n(mean {field['e_c'].mean():.2e} m/s over the grid)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    fig.colorbar(im, ax=ax, label="e_c (m/s)", shrink=0.8)
    if has_sigma:
        ax = fig.add_subplot(1, n_panels, 4)
        im = ax.pcolormesh(X, Y, np.maximum(sigma, top * 1e-3), shading="auto", cmap="magma",
                           norm=norm)
        share = _identifiable_share(Path(flow_dir))
        ax.set_title(f"(e\u2032) predictive uncertainty \u03c3\u0302\n(mean "
                     f"{field['sigma_mps'].mean():.2e} m/s; identifiable {share})")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, label="\u03c3\u0302 (m/s)", shrink=0.8)
    fig.suptitle(f"{scenario}: flow field ({label}(c)-(e) analogue)")
    fixed_layout(fig, 0.01, 0.97, 0.133, 0.795, wspace=0.0 if n_panels == 3 else 0.15)
    writer.figure("fig_flow", fig)
    close(fig)
