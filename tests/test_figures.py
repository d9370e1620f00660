"""Closed-loop figures: synthetic artifacts in, PNG + PDF out; geometry helpers on known answers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dtrepro.config import load_scenario
from dtrepro.figures import fig_comparison, fig_effectiveness, fig_matching
from dtrepro.runner import ArtifactWriter

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
VARIANTS = ("dt", "no-dt", "no-matching", "matching")
N_AUV = 4
TIMES = np.linspace(0.0, 60.0, 13)  # spans the pool change time (42 s) and several windows
OFFSETS = np.array([[0.0, 0.0, 0.0], [1.8, 0.0, 0.0], [-0.6, -0.5, -0.7], [2.4, -0.5, -0.7]])
EDGES = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]


@pytest.fixture(scope="module")
def cfg():
    return load_scenario("pool")


def _trajectories(variant: str, twins: bool, cfg) -> pd.DataFrame:
    """AUVs converge on the formation at the target; the twins lag by a known 1 cm in x."""
    target = np.asarray(cfg.swarm.target_m)
    start = np.asarray(cfg.swarm.start_positions_m)
    rows = []
    for t in TIMES:
        s = t / TIMES[-1]
        offsets = OFFSETS.copy()
        if variant in ("matching", "no-matching") and t >= cfg.change.time_s:
            offsets[2:, 2] += 0.6  # AUVs 3, 4 rise
        for a in range(N_AUV):
            p = (1 - s) * start[a] + s * (target + offsets[a])
            row = {"t": t, "auv": a + 1, "x": p[0], "y": p[1], "z": p[2], "psi": 1.57}
            row.update({k: 0.0 for k in ("u", "v", "w", "r", "tau_u", "tau_v", "tau_w", "tau_r")})
            if twins:
                row.update(
                    {"x_twin": p[0] + 0.01, "y_twin": p[1], "z_twin": p[2], "psi_twin": 1.57}
                )
            row.update(
                {
                    "x_desired_offset": offsets[a, 0],
                    "y_desired_offset": offsets[a, 1],
                    "z_desired_offset": offsets[a, 2],
                }
            )
            rows.append(row)
    return pd.DataFrame(rows)


def _obstacles(moving: bool) -> pd.DataFrame:
    rows = []
    for t in TIMES:
        drift = 0.01 * t if moving else 0.0
        rows.append({"t": t, "obstacle": 1, "x": 1.5 + drift, "y": 4.0, "z": -1.0,
                     "height_m": 0.7, "radius_m": 0.15})  # fmt: skip
        if not moving:
            rows.append({"t": t, "obstacle": 2, "x": -1.5, "y": 4.0, "z": -1.0,
                         "height_m": 1.4, "radius_m": 0.15})  # fmt: skip
    return pd.DataFrame(rows)


def _matching_history(variant: str, cfg) -> pd.DataFrame:
    rows = []
    for t in np.arange(1.0, TIMES[-1], cfg.comm.window_T_w_s):
        for a in range(1, N_AUV + 1):
            true = 13.5 * (0.7 if (variant != "dt" and a >= 3 and t > cfg.change.time_s) else 1.0)
            est = true if variant != "no-matching" else 13.5
            rows.append({"t": t, "auv": a, "mass_kg": est * 1.001, "true_mass_kg": true,
                         "drag_factor": 1.0 + 0.01 * a, "iterations": 2, "converged": 1,
                         "change_detected": int(abs(t - 46.0) < 1e-9 and a >= 3)})  # fmt: skip
    return pd.DataFrame(rows)


def _irl_history() -> pd.DataFrame:
    rows = []
    for group in ("auv", "twin"):
        for a in range(1, N_AUV + 1):
            for n in range(6):
                change = 100.0 * 0.1**n * (1 + 0.2 * a)
                rows.append({"group": group, "auv": a, "iteration": n,
                             "value_weight_change": np.nan if n == 0 else change / 3,
                             "policy_weight_change": change, "relative_residual": 1e-6,
                             "rank": 68, "condition_number": 1e3,
                             "table1_met": int(change < 0.4)})  # fmt: skip
    return pd.DataFrame(rows)


def build_artifacts(root: Path, cfg, variants=VARIANTS) -> Path:
    """``root/sim/<variant>/`` with the simulate stage's files and ``root/topology/edges.csv``."""
    sim = root / "sim"
    for variant in variants:
        folder = sim / variant
        folder.mkdir(parents=True)
        twins = variant != "no-dt"
        _trajectories(variant, twins, cfg).to_csv(folder / "trajectories.csv", index=False)
        _obstacles(moving=variant == "matching").to_csv(folder / "obstacles.csv", index=False)
        _irl_history().to_csv(folder / "irl_history.csv", index=False)
        if twins:
            _matching_history(variant, cfg).to_csv(folder / "matching_history.csv", index=False)
        metrics = {"swarm.final_error_max_m": 0.01, "swarm.min_inter_auv_distance_m": 0.9}
        if twins:
            metrics["twin.final_matching_error_max_m"] = 0.01
        (folder / "metrics.json").write_text(json.dumps(metrics))
    topo = root / "topology"
    topo.mkdir(parents=True)
    pd.DataFrame(EDGES, columns=["i", "j"]).to_csv(topo / "edges.csv", index=False)
    return sim


def assert_figure(path_stem: Path) -> None:
    png, pdf = path_stem.with_suffix(".png"), path_stem.with_suffix(".pdf")
    assert png.is_file() and png.stat().st_size > 1000, png
    assert pdf.is_file() and pdf.stat().st_size > 1000, pdf
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    assert pdf.read_bytes()[:5] == b"%PDF-"


def render_all(cfg, sim: Path, root: Path) -> ArtifactWriter:
    writer = ArtifactWriter(directory=sim, base=root)
    for module in (fig_effectiveness, fig_comparison, fig_matching):
        module.render(cfg, sim, writer)
        assert writer.directory == sim  # restored after writing into variant folders
    return writer


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, cfg):
    root = tmp_path_factory.mktemp("scenario")
    sim = build_artifacts(root, cfg)
    writer = render_all(cfg, sim, root)
    return sim, writer


EFFECTIVENESS_PANELS = (
    "fig_2f_trajectories",
    "fig_2g_twin_trajectories",
    "fig_2h_swarm_errors",
    "fig_2i_obstacle_distances",
    "fig_2j_inter_auv_distances",
    "fig_2k_matching_errors",
)
COMPARISON_PANELS = (
    "fig_4a_no_dt_trajectories",
    "fig_4c_no_matching_auv_trajectories",
    "fig_4d_no_matching_twin_trajectories",
    "fig_4e_matching_auv_trajectories",
    "fig_4f_matching_twin_trajectories",
)


@pytest.mark.xdist_group("rendered")  # one worker computes rendered once
def test_effectiveness_files(rendered):
    sim, _ = rendered
    for stem in ("fig_effectiveness", *EFFECTIVENESS_PANELS):
        assert_figure(sim / "dt" / stem)
    for variant in ("matching", "no-matching"):  # twins present: combined figure only
        assert_figure(sim / variant / "fig_effectiveness")
        assert not (sim / variant / "fig_2f_trajectories.png").exists()
    assert not (sim / "no-dt" / "fig_effectiveness.png").exists()  # no twins, nothing to show


@pytest.mark.xdist_group("rendered")  # one worker computes rendered once
def test_comparison_and_change_files(rendered):
    sim, _ = rendered
    for stem in ("fig_comparison", "fig_change_errors", *COMPARISON_PANELS):
        assert_figure(sim / stem)


@pytest.mark.xdist_group("rendered")  # one worker computes rendered once
def test_matching_files(rendered):
    sim, _ = rendered
    assert_figure(sim / "matching" / "fig_matching_parameters")
    assert_figure(sim / "dt" / "fig_matching_parameters")
    assert not (sim / "no-dt" / "fig_matching_parameters.png").exists()


@pytest.mark.xdist_group("rendered")  # one worker computes rendered once
def test_writer_records_every_figure(rendered):
    sim, writer = rendered
    written = set(writer.written)
    assert "sim/dt/fig_2h_swarm_errors.png" in written
    assert "sim/fig_comparison.pdf" in written
    assert "sim/matching/fig_matching_parameters.png" in written
    for name in written:
        assert (sim.parent / name).is_file()


def test_missing_variants_are_skipped(tmp_path, cfg):
    sim = build_artifacts(tmp_path, cfg, variants=("no-dt",))
    writer = render_all(cfg, sim, tmp_path)
    assert_figure(sim / "fig_comparison")
    assert_figure(sim / "fig_4a_no_dt_trajectories")
    assert sorted(writer.written) == [
        f"sim/{stem}.{ext}"
        for stem in ("fig_4a_no_dt_trajectories", "fig_comparison")
        for ext in ("pdf", "png")
    ]  # no twins: no effectiveness or matching figure; no change runs: no fig_change_errors
    assert not (sim / "dt").exists() and not (sim / "matching").exists()


def test_empty_sim_dir_writes_nothing(tmp_path, cfg):
    sim = tmp_path / "sim"
    sim.mkdir()
    writer = render_all(cfg, sim, tmp_path)
    assert writer.written == {}
    assert list(sim.iterdir()) == []


def test_generic_scenario_name_and_missing_topology(tmp_path, cfg):
    sim = build_artifacts(tmp_path, cfg, variants=("dt",))
    run = fig_effectiveness.load_run(sim / "dt")
    custom = cfg.model_copy(update={"name": "custom"})
    assert fig_effectiveness._labels(custom, run) == ("Fig 2/5/7-style", "fig_eff_")
    assert fig_effectiveness._labels(load_scenario("sea"), run) == ("Fig 7", "fig_7")
    edges, note = fig_effectiveness.load_edges(sim, N_AUV)
    assert edges.tolist() == [list(e) for e in EDGES] and "planned" in note
    shutil.rmtree(tmp_path / "topology")  # falls back to every pair
    edges, note = fig_effectiveness.load_edges(sim, N_AUV)
    assert len(edges) == 6 and "all pairs" in note


# --------------------------------------------------------------------------- helpers, known answers


def test_load_run_shapes_and_values(tmp_path, cfg):
    sim = build_artifacts(tmp_path, cfg, variants=("matching",))
    run = fig_effectiveness.load_run(sim / "matching")
    assert run.p.shape == (TIMES.size, N_AUV, 3)
    assert run.p_twin is not None and np.allclose(run.p_twin[..., 0] - run.p[..., 0], 0.01)
    assert run.has_change and run.windowed
    assert run.obstacles is not None and run.obstacles.moved().tolist() == [True]
    assert fig_effectiveness.load_run(sim / "absent") is None


def test_swarm_errors_zero_on_formation_and_known_pair_error():
    offsets = np.broadcast_to(OFFSETS, (3, N_AUV, 3)).copy()
    p = offsets + np.array([1.0, 2.0, -0.5])  # formation translated: every e_ij = 0
    edges = np.array(EDGES)
    assert np.allclose(fig_effectiveness.swarm_error_norms(p, offsets, edges), 0.0)
    p[:, 3] += [0.3, 0.4, 0.0]  # AUV 4 displaced by 0.5 m: pairs with 3 (0-based) see 0.5 m
    err = fig_effectiveness.swarm_error_norms(p, offsets, edges)
    involved = np.array([3 in e for e in EDGES])
    assert np.allclose(err[:, involved], 0.5) and np.allclose(err[:, ~involved], 0.0)
    assert fig_effectiveness.pair_label(0, 3) == "E14"


def test_obstacle_surface_distance_known_answers():
    track = fig_effectiveness.ObstacleTrack(
        t=np.array([0.0, 10.0]),
        base_m=np.array([[[0.0, 0.0, -1.0]], [[1.0, 0.0, -1.0]]]),  # moves 1 m in x in 10 s
        height_m=np.array([1.0]),
        radius_m=np.array([0.2]),
    )
    p = np.zeros((2, 1, 3))
    p[:, 0] = [[1.0, 0.0, -0.5], [1.0, 0.0, 0.5]]  # side wall at t=0; above the top cap at t=10
    run = fig_effectiveness.RunData(
        "dt", np.array([0.0, 10.0]), p, None, np.zeros_like(p), track, {}
    )
    dist = fig_effectiveness.obstacle_surface_distances(run)
    assert dist.shape == (2, 1, 1)
    assert dist[0, 0, 0] == pytest.approx(0.8)  # 1 m from the axis, radius 0.2
    assert dist[1, 0, 0] == pytest.approx(0.5)  # on the axis, 0.5 m above the top (z = 0)
    assert np.allclose(track.at(np.array([5.0]))[0, 0], [0.5, 0.0, -1.0])


def test_final_value_is_mean_of_last_tenth():
    series = np.concatenate([np.zeros(90), np.ones(11)])
    assert fig_effectiveness.final_value(series) == pytest.approx(1.0)


def draw_sim_figures(cfg, root: Path, figure_set: str = "all", workers: int = 1,
                     planned=()) -> dict[str, str]:
    """The runner's figure schedule for the closed-loop figures of ``root/sim``."""
    from dtrepro.figures import select_jobs
    from dtrepro.runner import FigureScheduler

    with FigureScheduler(cfg, root, select_jobs(["sim"], figure_set), planned, workers) as jobs:
        return jobs.finish(["sim"]).get("sim", {})


def test_parallel_figure_jobs_write_the_same_files(tmp_path, cfg):
    """Figures drawn by worker processes are byte-identical to the in-process ones, and the
    scheduler reports every file with its hash."""
    written = []
    for workers in (1, 2):
        root = tmp_path / f"w{workers}"
        build_artifacts(root, cfg, variants=("no-dt", "matching"))
        written.append(draw_sim_figures(cfg, root, "all", workers))
    assert written[0] == written[1]
    assert "sim/matching/fig_effectiveness.png" in written[1]
    assert "sim/fig_comparison.pdf" in written[1]


PAPER_SET = {
    "sim/dt/fig_effectiveness",
    "sim/matching/fig_matching_parameters",
    "sim/fig_comparison",
    "sim/fig_change_errors",
}


@pytest.mark.parametrize("workers", [1, 2])
def test_paper_set_streams_jobs_as_variants_finish(tmp_path, cfg, workers):
    """The default set: the paper analogues only; a job runs once the units it reads are done,
    and jobs reading none of the planned units wait for finish()."""
    from dtrepro.figures import select_jobs
    from dtrepro.runner import FigureScheduler

    sim = build_artifacts(tmp_path, cfg)
    jobs = select_jobs(["sim"], "paper")
    with FigureScheduler(cfg, tmp_path, jobs, ("sim/dt",), workers) as figures:
        figures.done("sim/dt")
        if workers == 1:  # drawn at once, in this process
            assert_figure(sim / "dt" / "fig_effectiveness")
            assert not (sim / "fig_comparison.png").exists()
        drawn = figures.finish(["sim"])
    stems = {name.rsplit(".", 1)[0] for name in drawn["sim"]}
    assert stems == PAPER_SET
    for stem in PAPER_SET:
        assert_figure(tmp_path / stem)
    assert not (sim / "dt" / "fig_2f_trajectories.png").exists()
    assert not (sim / "matching" / "fig_effectiveness.png").exists()


def test_unknown_figure_set_is_refused():
    from dtrepro.figures import select_jobs

    with pytest.raises(ValueError, match="figure_set"):
        select_jobs(["sim"], "some")


def test_every_figure_declares_what_it_reads():
    """Each job names the artifact units it reads; a closed-loop job reads variant folders."""
    from dtrepro.figures import FIGURE_JOBS
    from dtrepro.stages import SIM_VARIANTS, SPECS

    for job in FIGURE_JOBS:
        assert job.stage in SPECS and job.units
        if job.stage == "sim":
            assert set(job.reads) <= set(SIM_VARIANTS) and job.reads
        else:
            assert job.units == (job.stage,)


def test_writer_draws_a_tight_layout_figure_once_per_file(tmp_path, monkeypatch):
    """tight_layout leaves a placeholder layout engine that makes savefig draw twice; the writer
    drops it (one draw per PNG and per PDF)."""
    import matplotlib.figure
    import matplotlib.pyplot as plt

    draws = []
    original = matplotlib.figure.Figure.draw

    def counting_draw(self, renderer):
        draws.append(type(renderer).__name__)
        return original(self, renderer)

    monkeypatch.setattr(matplotlib.figure.Figure, "draw", counting_draw)
    fig = plt.figure()
    image = fig.add_subplot(111).imshow(np.eye(3))
    fig.colorbar(image)
    fig.tight_layout()
    draws.clear()
    ArtifactWriter(directory=tmp_path).figure("one", fig)
    plt.close(fig)
    assert len(draws) == 2  # PNG and PDF, once each
    assert_figure(tmp_path / "one")


def test_figures_of_another_set_are_removed(tmp_path, cfg):
    """After a paper-set run no single-panel file of an earlier --all run is left (it would show
    older artifacts); after a run without figures none is left."""
    sim = build_artifacts(tmp_path, cfg)
    draw_sim_figures(cfg, tmp_path, "all")
    assert (sim / "dt" / "fig_2f_trajectories.png").is_file()
    written = draw_sim_figures(cfg, tmp_path, "paper")
    on_disk = {p.relative_to(tmp_path).as_posix() for p in sim.rglob("fig_*")}
    assert on_disk == set(written)
    assert {name.rsplit(".", 1)[0] for name in on_disk} == PAPER_SET
    draw_sim_figures(cfg, tmp_path, "none")
    assert not list(sim.rglob("fig_*"))
    assert (sim / "dt" / "trajectories.csv").is_file()  # only figures are removed


def test_nearest_neighbour_distances_equal_brute_force_in_chunks():
    from dtrepro.metrics import nearest_neighbour_distances, pair_distances

    rng = np.random.default_rng(4)
    p = rng.uniform(-5.0, 5.0, (37, 9, 3))
    nearest = nearest_neighbour_distances(p, chunk_bytes=9 * 9 * 3 * 8 * 5)  # 5 samples a chunk
    brute = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1) + np.where(np.eye(9), np.inf, 0)
    np.testing.assert_allclose(nearest, brute.min(axis=2))
    assert nearest.min() == pytest.approx(pair_distances(p)[0].min())


def test_a_large_swarm_is_drawn_as_bands_not_one_line_per_series(cfg):
    """40 AUVs: 780 pairs, 40 matching errors, 80 AUV-obstacle series; each panel draws the
    median, the 5-95 % band and the extreme, and the minimum annotated is the pairs' minimum."""
    import matplotlib.pyplot as plt

    from dtrepro.figures.fig_effectiveness import (
        ObstacleTrack,
        RunData,
        draw_inter_auv_distances,
        draw_matching_errors,
        draw_obstacle_distances,
        draw_swarm_errors,
    )
    from dtrepro.metrics import pair_distances

    rng = np.random.default_rng(5)
    n, t = 40, np.linspace(0.0, 20.0, 41)
    grid = np.stack(np.meshgrid(np.arange(8.0), np.arange(5.0), [-1.0]), -1).reshape(-1, 3)
    p = grid[None] + 0.05 * rng.standard_normal((t.size, n, 3))
    bases = np.broadcast_to(np.array([[2.5, 1.5, -2.0], [5.5, 2.5, -2.0]]), (t.size, 2, 3))
    obstacles = ObstacleTrack(t=t, base_m=bases, height_m=np.array([2.0, 2.0]),
                              radius_m=np.array([0.15, 0.15]))
    run = RunData(variant="dt", t=t, p=p, p_twin=p + 0.01,
                  offsets=np.broadcast_to(grid - grid[0], p.shape), obstacles=obstacles,
                  metrics={})
    edges = np.array([(i, i + 1) for i in range(n - 1)])
    panels = [
        lambda ax: draw_swarm_errors(ax, run, cfg, edges, "chain"),
        lambda ax: draw_inter_auv_distances(ax, run, cfg),
        lambda ax: draw_matching_errors(ax, run, cfg),
        lambda ax: draw_obstacle_distances(ax, run, cfg),
    ]
    for draw in panels:
        fig, ax = plt.subplots()
        draw(ax)
        labels = [text.get_text() for text in ax.get_legend().get_texts()]
        banded = [lab for lab in labels if lab.startswith(("median of", "5–95 % of", "max of",
                                                           "min of"))]
        assert len(banded) == 3, labels
        assert len(labels) <= 6, labels  # no line per series
        plt.close(fig)
    fig, ax = plt.subplots()
    draw_inter_auv_distances(ax, run, cfg)
    text = " ".join(a.get_text() for a in ax.texts)
    assert f"min {pair_distances(p)[0].min():.3f} m" in text
    plt.close(fig)
