"""The planned topology of eq (8) on the desired formation, beside the paper's ring (3-D)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from dtrepro.figures.style import auv_colour, close, new_figure


def render(topology_dir: Path, writer, scenario: str) -> None:
    d = Path(topology_dir)
    form = pd.read_csv(d / "formation.csv")
    edges = pd.read_csv(d / "edges.csv")
    summ = json.loads((d / "summary.json").read_text())
    fig = new_figure(11, 5)
    pos = {int(r.auv) - 1: (r.x, r.y, r.z) for r in form.itertuples()}
    panels = [
        (
            "planned (eq 8)",
            [(int(a), int(b)) for a, b in zip(edges["i"], edges["j"], strict=False)],
            summ["cost"],
        ),
        (
            "paper's ring 1-2-3-4-1",
            [tuple(e) for e in summ["paper_ring_edges"]],
            summ["paper_ring_cost"],
        ),
    ]
    for k, (title, links, cost) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        for i, j in links:
            xs, ys, zs = zip(pos[i], pos[j], strict=False)
            ax.plot(xs, ys, zs, color="0.4", lw=1.5)
        for i, (x, y, z) in pos.items():
            ax.scatter([x], [y], [z], color=auv_colour(i + 1), s=60)
            ax.text(x, y, z, f"  AUV {i + 1}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        opt = " (optimal)" if (k == 0 and summ["optimal"]) else ""
        ax.set_title(f"{title}\ncost C_t = {cost:.4g} bit·m{opt}")
    fig.suptitle(
        f"{scenario}: communication topology, cap d = {summ['cap']}, maximal = {summ['maximal']}"
    )
    fig.tight_layout()
    writer.figure("fig_topology", fig)
    close(fig)
