"""The channel figures of a sweep (dtrepro/figures/channel_fig.py) from a synthetic points.csv."""

import csv

import numpy as np

from dtrepro.channel_summary import by_case, case_label, read_points
from dtrepro.context import ArtifactWriter
from dtrepro.figures.channel_fig import _loss_cases, draw_channel_figures

CASES = [
    {},
    {"comm.channel.kind": "acoustic"},
    {"comm.channel.kind": "acoustic", "comm.channel.loss.kind": "bernoulli",
     "comm.channel.loss.p": "0.3"},
    {"comm.channel.kind": "acoustic", "comm.channel.loss.kind": "bernoulli",
     "comm.channel.loss.p": "0.5"},
    {"comm.channel.kind": "acoustic", "comm.sync.kind": "event"},
]


def _points(path, rng):
    keys = sorted({k for case in CASES for k in case})
    metrics = ["energy.total_J", "swarm.final_error_max_m", "swarm.min_inter_auv_distance_m",
               "swarm.min_obstacle_clearance_m"]
    variants = ["dt", "no-dt", "no-dt-rejection"]
    columns = ["point", "scenario", "seed", "status", *[f"set:{k}" for k in keys],
               *[f"m:sim/{v}:{m}" for v in variants for m in metrics]]
    rows = []
    for c, case in enumerate(CASES):
        for seed in range(1, 6):
            row = {"point": f"p{c}{seed}", "scenario": "pool", "seed": seed, "status": "ok"}
            row.update({f"set:{k}": case.get(k, "") for k in keys})
            for v in variants:
                for m in metrics:
                    row[f"m:sim/{v}:{m}"] = repr(float(rng.uniform(0.01, 1.0)))
            rows.append(row)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def test_channel_figures_are_drawn_for_a_sweep_with_acoustic_points(tmp_path):
    _points(tmp_path / "points.csv", np.random.default_rng(0))
    writer = ArtifactWriter(tmp_path, base=tmp_path)
    draw_channel_figures(tmp_path, writer)
    for stem in ("fig_channel_energy_pool", "fig_channel_loss_pool"):
        for ext in ("png", "pdf"):
            assert (tmp_path / f"{stem}.{ext}").stat().st_size > 1000
    groups = by_case(read_points(tmp_path), "pool")
    rates = [rate for rate, _ in _loss_cases(groups)]
    assert rates == [0.0, 0.3, 0.5]  # the event case differs in more than its loss
    assert sorted(case_label(case) for case in groups) == sorted(
        ["ideal", "acoustic", "acoustic, loss 0.3", "acoustic, loss 0.5", "acoustic, event"]
    )


def test_no_channel_figure_without_acoustic_points(tmp_path):
    with open(tmp_path / "points.csv", "w") as fh:
        fh.write("point,scenario,seed,status,m:sim/dt:energy.total_J\np1,pool,1,ok,0.1\n")
    writer = ArtifactWriter(tmp_path, base=tmp_path)
    draw_channel_figures(tmp_path, writer)
    assert not list(tmp_path.glob("fig_channel_*"))
