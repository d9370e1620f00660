"""Fig 4(b) / 6(b) / 8(b) analogue: cumulative communication energy, twin vs the two no-twin
baselines (the paper's ``no-dt`` and ``no-dt-model``, which exchange the same messages over
slightly different link lengths)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from dtrepro.figures.style import close, new_figure

FIG_LABEL = {"pool": "Fig 4(b)", "lake": "Fig 6(b)", "sea": "Fig 8(b)"}


def render(energy_dir: Path, writer, scenario: str) -> None:
    cum = pd.read_csv(Path(energy_dir) / "cumulative.csv")
    fig = new_figure()
    ax = fig.add_subplot(111)
    ax.plot(
        cum["t"],
        cum["nodt_J"] * 1e3,
        label="without DT models (nominal model, exchange every step)",
        color="#d62728",
    )
    if "nodt_model_J" in cum:
        ax.plot(
            cum["t"],
            cum["nodt_model_J"] * 1e3,
            label="no DT, twin's model (exchange every step)",
            color="#ff7f0e",
            linestyle="--",
        )
    ax.plot(cum["t"], cum["dt_J"] * 1e3, label="with DT (eq 9 windows)", color="#1f77b4")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cumulative communication energy (mJ)")
    ax.set_title(
        f"{scenario}: communication energy ({FIG_LABEL.get(scenario, 'Fig (b)')} analogue)"
    )
    ax.legend()
    fig.tight_layout()
    writer.figure("fig_energy", fig)
    close(fig)
