"""Fig 2(c)-(e) / 5(c)-(e) / 7(c)-(e) analogues: true field, predicted field, prediction error.

Reads ``flow/field.csv`` only. Each panel is a horizontal slice (the grid level nearest the
middle depth) with arrows for the horizontal components and colour for the speed (or e_c).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dtrepro.figures.style import close, fixed_layout, new_figure

FIGS = {"pool": "Fig 2", "lake": "Fig 5", "sea": "Fig 7"}


def _slice(field: pd.DataFrame) -> pd.DataFrame:
    levels = np.sort(field["z"].unique())
    z = levels[len(levels) // 2]
    return field[np.isclose(field["z"], z)], z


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
    fig = new_figure(15, 4.4)
    for idx, (key, letter, title) in enumerate(panels):
        ax = fig.add_subplot(1, 3, idx + 1)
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
    ax = fig.add_subplot(1, 3, 3)
    err = sl["e_c"].to_numpy().reshape(shape)
    im = ax.pcolormesh(X, Y, err, shading="auto", cmap="magma")
    ax.set_title(f"(e) prediction error e_c\n(mean {field['e_c'].mean():.2e} m/s over the grid)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    fig.colorbar(im, ax=ax, label="e_c (m/s)", shrink=0.8)
    fig.suptitle(f"{scenario}: flow field ({label}(c)-(e) analogue)")
    fixed_layout(fig, 0.01, 0.97, 0.133, 0.795, wspace=0.0)
    writer.figure("fig_flow", fig)
    close(fig)
