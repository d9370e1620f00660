"""Fig 2(f)-(k) / 5(f)-(k) / 7(f)-(k) analogues: effectiveness of the DT-driven swarm controller.

Reads only the artifacts of one simulated variant (``sim/<variant>/trajectories.csv``,
``obstacles.csv``, ``metrics.json``) and the planned links (``topology/edges.csv``), and draws

- (f) AUV trajectories in 3-D (start/end markers, the target p_t, the cylinders),
- (g) the twins' trajectories p̂_i in 3-D,
- (h) the swarm-error norms E_ij = ‖(p_j − p_i) − (o_j − o_i)‖ over the planned links,
  with o_i the desired offset of AUV i from the leader in force at t (γ_ij = o_j − o_i),
- (i) the distance of every AUV to every cylinder's surface, with the safe distance ρ,
- (j) the distance of every AUV pair, with the paper's 0.25 m threshold (and R#),
- (k) the matching-error norms E_i = ‖p̂_i − p_i‖ (eq 18's e_i).

One combined figure and one file per panel are written into each variant folder that has twins.
This module also holds the loading and geometry helpers shared by the other closed-loop figures.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.collections import PolyCollection
from matplotlib.ticker import MaxNLocator

from dtrepro.figures.style import MAX_LINES, auv_colour, close, draw_band, fixed_layout, new_figure
from dtrepro.metrics import (
    cylinder_surface_distances,
    final_mean,
    nearest_neighbour_distances,
    pair_distances,
    pair_errors,
    position_errors,
)

EFFECTIVENESS_FIG = {"pool": "2", "lake": "5", "sea": "7"}
VARIANT_ORDER = (
    "dt", "dt-literal", "no-dt", "no-dt-model", "no-dt-rejection", "no-matching", "matching"
)
CHANGE_VARIANTS = ("no-matching", "matching")
VARIANT_TITLE = {
    "dt": "with DT (eq 9 windows, matching on)",
    "dt-literal": "with DT, every controller reading the paper's (thrust IRL, eq 10, twin p̂_i)",
    "no-dt": "without DT models (nominal model, exchange every step)",
    "no-dt-model": "no DT, the twin's model (exchange every step)",
    "no-dt-rejection": "without DT models, with disturbance rejection (exchange every step)",
    "no-matching": "changing scenario, DT without matching",
    "matching": "changing scenario, DT with matching",
}
PAIR_COLOURS = (
    "#1b9e77",
    "#d95f02",
    "#7570b3",
    "#e7298a",
    "#66a61e",
    "#e6ab02",
    "#a6761d",
    "#666666",
)
OBSTACLE_STYLES = ("-", "--", ":", "-.")
MAX_3D_POINTS = 600  # per line; the 3-D lines are thinned to this many samples
MOVED_TOL_M = 0.01  # an obstacle whose base moved more than this is drawn at start and end


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class ObstacleTrack:
    """Vertical cylinders over time: base centres (K_o, M, 3) at times t (K_o,), sizes (M,)."""

    t: np.ndarray
    base_m: np.ndarray
    height_m: np.ndarray
    radius_m: np.ndarray

    @property
    def count(self) -> int:
        return self.base_m.shape[1]

    def moved(self) -> np.ndarray:
        """(M,) bool: did the base centre move by more than ``MOVED_TOL_M``?"""
        shift = np.linalg.norm(self.base_m - self.base_m[:1], axis=-1).max(axis=0)
        return shift > MOVED_TOL_M

    def at(self, t: np.ndarray) -> np.ndarray:
        """Base centres (K, M, 3) linearly interpolated to the times ``t`` (s)."""
        out = np.empty((t.size, self.count, 3))
        for m in range(self.count):
            for c in range(3):
                out[:, m, c] = np.interp(t, self.t, self.base_m[:, m, c])
        return out


@dataclass(frozen=True)
class RunData:
    """One variant's closed-loop record, arrays over time samples K and AUVs N (0-based index)."""

    variant: str
    t: np.ndarray  # (K,) s
    p: np.ndarray  # (K, N, 3) AUV positions, m
    p_twin: np.ndarray | None  # (K, N, 3) twin positions, m (None without twins)
    offsets: np.ndarray  # (K, N, 3) desired offset of each AUV from the leader, m
    obstacles: ObstacleTrack | None
    metrics: dict

    @property
    def n_auv(self) -> int:
        return self.p.shape[1]

    @property
    def has_change(self) -> bool:
        """True if the desired formation changes during the run (the changing scenario)."""
        moved = np.abs(self.offsets - self.offsets[:1]).max() > 1e-9
        return bool(moved or self.variant in CHANGE_VARIANTS)

    @property
    def windowed(self) -> bool:
        """True if the run exchanges positions only in the sync part of each window (eq 9)."""
        return self.p_twin is not None


def _pivot(frame: pd.DataFrame, columns: tuple[str, ...]) -> np.ndarray:
    stacked = [frame.pivot(index="t", columns="auv", values=c).to_numpy(float) for c in columns]
    return np.stack(stacked, axis=-1)


def load_run(folder: Path) -> RunData | None:
    """Read ``folder/trajectories.csv`` (+ obstacles, metrics); None if the folder has no run."""
    folder = Path(folder)
    path = folder / "trajectories.csv"
    if not path.is_file():
        return None
    traj = pd.read_csv(path).sort_values(["t", "auv"])
    t = np.sort(traj["t"].unique()).astype(float)
    p = _pivot(traj, ("x", "y", "z"))
    twin = None
    if {"x_twin", "y_twin", "z_twin"} <= set(traj.columns):
        twin = _pivot(traj, ("x_twin", "y_twin", "z_twin"))
    offset_cols = ("x_desired_offset", "y_desired_offset", "z_desired_offset")
    if set(offset_cols) <= set(traj.columns):
        offsets = _pivot(traj, offset_cols)
    else:
        offsets = np.zeros_like(p)
    obstacles = None
    obs_path = folder / "obstacles.csv"
    if obs_path.is_file():
        obs = pd.read_csv(obs_path)
        if len(obs):
            obs = obs.sort_values(["t", "obstacle"])
            first = obs.groupby("obstacle").first()
            obstacles = ObstacleTrack(
                t=np.sort(obs["t"].unique()).astype(float),
                base_m=np.stack(
                    [
                        obs.pivot(index="t", columns="obstacle", values=c).to_numpy(float)
                        for c in "xyz"
                    ],
                    axis=-1,
                ),
                height_m=first["height_m"].to_numpy(float),
                radius_m=first["radius_m"].to_numpy(float),
            )
    metrics: dict = {}
    metrics_path = folder / "metrics.json"
    if metrics_path.is_file():
        metrics = json.loads(metrics_path.read_text())
    return RunData(folder.name, t, p, twin, offsets, obstacles, metrics)


def load_edges(sim_dir: Path, n_auv: int) -> tuple[np.ndarray, str]:
    """Planned links (E, 2), 0-based, from ``<scenario>/topology/edges.csv`` next to ``sim_dir``.

    Without that file every pair is used; the second value says which source was used.
    """
    path = Path(sim_dir).parent / "topology" / "edges.csv"
    if path.is_file():
        edges = pd.read_csv(path)
        if len(edges):
            return edges[["i", "j"]].to_numpy(int), "planned links (eq 8)"
    iu = np.triu_indices(n_auv, 1)
    return np.stack(iu, axis=1), "all pairs (no topology/edges.csv)"


# --------------------------------------------------------------------------- derived series


# the definitions are dtrepro.metrics' (the figure draws what the metrics measure)
swarm_error_norms = pair_errors
inter_auv_distances = pair_distances
final_value = final_mean


def matching_error_norms(run: RunData) -> np.ndarray | None:
    """E_i = ‖p̂_i − p_i‖ (K, N), m (eq 18's e_i), or None without twins."""
    if run.p_twin is None:
        return None
    return position_errors(run.p_twin, run.p)


def obstacle_surface_distances(run: RunData) -> np.ndarray:
    """Distance of each AUV to each cylinder's surface (K, N, M), m (negative inside), with the
    cylinders where they were at each sample of the trajectory."""
    obs = run.obstacles
    k, n = run.p.shape[:2]
    if obs is None:
        return np.empty((k, n, 0))
    base = obs.at(run.t) if obs.moved().any() else np.broadcast_to(obs.base_m[0], (k, obs.count, 3))
    return cylinder_surface_distances(run.p, base, obs.height_m, obs.radius_m)


def pair_label(i: int, j: int) -> str:
    """Paper-style label of a 0-based pair: (0, 1) -> 'E12'."""
    return f"E{i + 1}{j + 1}"


# --------------------------------------------------------------------------- drawing helpers


@contextmanager
def in_subfolder(writer, name: str) -> Iterator[None]:
    """Point ``writer`` at ``<its directory>/<name>`` for the block, then restore it."""
    original = writer.directory
    writer.directory = Path(original) / name
    try:
        yield
    finally:
        writer.directory = original


def shade_sync_parts(ax, cfg, t_end: float, label: bool = True) -> None:
    """Faint bands over the sync part [k T_w, k T_w + sync) of every window (eq 9).

    Drawn as one collection spanning the full axis height (cheap even for many windows).
    """
    period, sync = cfg.comm.window_T_w_s, cfg.comm.sync_s
    starts = np.arange(0.0, t_end, period)
    if starts.size == 0:
        return
    ends = np.minimum(starts + sync, t_end)
    # closed polygons: for each band the x sequence s, s, e, e at heights 0, 1, 1, 0 (axes units)
    verts = [
        np.array([[s, 0.0], [s, 1.0], [e, 1.0], [e, 0.0]])
        for s, e in zip(starts, ends, strict=True)
    ]
    bands = PolyCollection(
        verts,
        facecolors="#1f77b4",
        alpha=0.07,
        linewidths=0,
        transform=ax.get_xaxis_transform(),
        label=f"sync part ({sync:g} s of each T_w = {period:g} s)" if label else None,
    )
    ax.add_collection(bands, autolim=False)


def mark_change(ax, cfg, run: RunData) -> None:
    """Vertical line at the change time on the changing-scenario runs."""
    if run.has_change:
        ax.axvline(
            cfg.change.time_s,
            color="k",
            ls="--",
            lw=1.0,
            label=f"change at {cfg.change.time_s:g} s",
        )


def annotate_minimum(ax, run: RunData, t: float, value: float, text: str, above: bool) -> None:
    """Arrow to a minimum, the text placed towards the middle of the time axis."""
    right_half = t > 0.5 * (run.t[0] + run.t[-1])
    ax.annotate(
        text,
        xy=(t, value),
        xytext=(-25 if right_half else 25, 30 if above else -25),
        textcoords="offset points",
        ha="right" if right_half else "left",
        fontsize=7,
        arrowprops={"arrowstyle": "->", "lw": 0.7},
    )


def _thin(n: int) -> np.ndarray:
    idx = np.arange(0, n, max(1, int(np.ceil(n / MAX_3D_POINTS))))
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def draw_cylinder(
    ax, base: np.ndarray, height: float, radius: float, *, alpha: float, ls: str
) -> None:
    """A vertical cylinder (base centre ``base``) as a translucent surface with rim circles."""
    theta = np.linspace(0.0, 2.0 * np.pi, 33)
    zs = np.array([base[2], base[2] + height])
    th, zz = np.meshgrid(theta, zs)
    xx = base[0] + radius * np.cos(th)
    yy = base[1] + radius * np.sin(th)
    ax.plot_surface(xx, yy, zz, color="0.45", alpha=alpha, linewidth=0, shade=False)
    for z in zs:
        ax.plot(
            base[0] + radius * np.cos(theta),
            base[1] + radius * np.sin(theta),
            z,
            color="0.3",
            lw=0.8,
            ls=ls,
        )


def draw_trajectories_3d(
    ax,
    run: RunData,
    cfg,
    *,
    twins: bool = False,
    mark_time: float | None = None,
    legend: bool = True,
) -> None:
    """3-D paths of the AUVs (or their twins) with start/end markers, target, obstacles."""
    p = run.p_twin if twins else run.p
    assert p is not None
    idx = _thin(run.t.size)
    who = "DT" if twins else "AUV"
    colours = [auv_colour(a + 1) for a in range(run.n_auv)]
    for a in range(run.n_auv):
        ax.plot(
            p[idx, a, 0],
            p[idx, a, 1],
            p[idx, a, 2],
            color=colours[a],
            lw=1.4,
            label=f"{who} {a + 1}",
        )
    for k, marker in ((0, "o"), (-1, "s")):  # start and end of every vehicle: one artist each
        ax.scatter(
            p[k, :, 0],
            p[k, :, 1],
            p[k, :, 2],
            c=colours,
            marker=marker,
            s=28,
            edgecolors="k",
            linewidths=0.5,
            depthshade=False,
        )
    target = np.asarray(cfg.swarm.target_m, float)
    desired = target + run.offsets[-1]
    ax.scatter(
        *target,
        facecolors="none",
        marker="*",
        s=260,
        edgecolors="darkgoldenrod",
        linewidths=1.3,
        depthshade=False,
        label="target p_t",
        zorder=5,
    )
    ax.scatter(
        desired[1:, 0],
        desired[1:, 1],
        desired[1:, 2],
        facecolors="none",
        edgecolors="k",
        marker="D",
        s=34,
        linewidths=0.8,
        depthshade=False,
        label="desired formation at p_t",
    )
    if mark_time is not None and run.t[0] <= mark_time <= run.t[-1]:
        k = int(np.argmin(np.abs(run.t - mark_time)))
        ax.scatter(
            p[k, :, 0],
            p[k, :, 1],
            p[k, :, 2],
            c=[auv_colour(a + 1) for a in range(run.n_auv)],
            marker="^",
            s=60,
            edgecolors="k",
            linewidths=0.9,
            depthshade=False,
            label=f"at change, t = {run.t[k]:g} s",
        )
    if run.obstacles is not None:
        obs = run.obstacles
        moved = obs.moved()
        for m in range(obs.count):
            draw_cylinder(
                ax, obs.base_m[0, m], obs.height_m[m], obs.radius_m[m], alpha=0.35, ls="-"
            )
            if moved[m]:
                draw_cylinder(
                    ax, obs.base_m[-1, m], obs.height_m[m], obs.radius_m[m], alpha=0.15, ls="--"
                )
                top = obs.base_m[:, m].copy()
                top[:, 2] += obs.height_m[m]
                ax.plot(top[:, 0], top[:, 1], top[:, 2], color="0.3", lw=0.8, ls=":")
        kind = "obstacles (start solid, end dashed)" if moved.any() else "obstacles"
        ax.plot([], [], color="0.45", lw=6, alpha=0.5, label=kind)
    ax.plot([], [], ls="", marker="o", color="0.6", mec="k", label="start")
    ax.plot([], [], ls="", marker="s", color="0.6", mec="k", label="end")
    ax.set_xlabel("x, sway (m)")
    ax.set_ylabel("y, surge (m)")
    ax.set_zlabel("z, heave up (m)")
    pts = [p.reshape(-1, 3), target[None], desired]
    if run.obstacles is not None:
        base = run.obstacles.base_m.reshape(-1, 3)
        top = (
            base
            + np.c_[
                np.zeros((base.shape[0], 2)), np.tile(run.obstacles.height_m, run.obstacles.t.size)
            ]
        )
        pts += [base, top]
    allp = np.concatenate(pts)
    span = np.maximum(allp.max(axis=0) - allp.min(axis=0), 1e-3)
    ax.set_box_aspect((span[0], span[1], max(span[2], 0.3 * span.max())), zoom=1.1)
    ax.view_init(elev=22, azim=-62)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(nbins=5))
    ax.tick_params(labelsize=8)
    if legend:
        ax.legend(loc="upper left", fontsize=7, ncol=2, framealpha=0.8)


def draw_swarm_errors(ax, run: RunData, cfg, edges: np.ndarray, edge_note: str) -> None:
    err = swarm_error_norms(run.p, run.offsets, edges)
    fin = final_value(err)
    if run.windowed:
        shade_sync_parts(ax, cfg, run.t[-1])
    if len(edges) > MAX_LINES:
        draw_band(ax, run.t, err, PAIR_COLOURS[0], "links")
    for e, (i, j) in enumerate(edges if len(edges) <= MAX_LINES else []):
        ax.plot(
            run.t,
            err[:, e],
            color=PAIR_COLOURS[e % len(PAIR_COLOURS)],
            lw=1.2,
            label=f"{pair_label(i, j)} (final {fin[e]:.3f} m)",
        )
    mark_change(ax, cfg, run)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("swarm error norm E_ij (m)")
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="upper right", title=f"pairs: {edge_note}", title_fontsize=7)


def draw_obstacle_distances(ax, run: RunData, cfg) -> None:
    dist = obstacle_surface_distances(run)
    rho = cfg.safety.safe_distance_rho_m
    if run.windowed:
        shade_sync_parts(ax, cfg, run.t[-1], label=False)
    banded = run.n_auv * dist.shape[2] > MAX_LINES
    if banded:
        draw_band(ax, run.t, dist.min(axis=2), auv_colour(1), "AUVs' nearest obstacle", "min")
    for a in range(0 if banded else run.n_auv):
        for m in range(dist.shape[2]):
            ax.plot(
                run.t,
                dist[:, a, m],
                color=auv_colour(a + 1),
                lw=1.1,
                ls=OBSTACLE_STYLES[m % len(OBSTACLE_STYLES)],
                label=f"AUV {a + 1} – obstacle {m + 1}",
            )
    ax.axhline(rho, color="r", ls="--", lw=1.2, label=f"safe distance ρ = {rho:g} m")
    mark_change(ax, cfg, run)
    if dist.size:
        k, a, m = np.unravel_index(np.argmin(dist), dist.shape)
        annotate_minimum(
            ax,
            run,
            float(run.t[k]),
            float(dist[k, a, m]),
            f"min {dist[k, a, m]:.3f} m (AUV {a + 1}, obstacle {m + 1}, t = {run.t[k]:.1f} s)",
            above=True,
        )
    else:
        ax.text(0.5, 0.5, "no obstacles in this scenario", transform=ax.transAxes, ha="center")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to obstacle surface (m)")
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=6.5, ncol=2, loc="center right")


def draw_inter_auv_distances(ax, run: RunData, cfg) -> None:
    if run.n_auv * (run.n_auv - 1) // 2 > MAX_LINES:
        _draw_nearest_neighbour_distances(ax, run, cfg)
        return
    dist, pairs = inter_auv_distances(run.p)
    threshold = cfg.safety.safe_distance_rho_m
    if run.windowed:
        shade_sync_parts(ax, cfg, run.t[-1], label=False)
    for q, (i, j) in enumerate(pairs):
        ax.plot(
            run.t,
            dist[:, q],
            color=PAIR_COLOURS[q % len(PAIR_COLOURS)],
            lw=1.2,
            label=f"AUVs {i + 1}–{j + 1}",
        )
    ax.axhline(threshold, color="r", ls="--", lw=1.2, label=f"safety threshold {threshold:g} m")
    r_sharp = cfg.safety.min_separation_R_m
    ax.axhline(r_sharp, color="r", ls=":", lw=1.0, label=f"R# = {r_sharp:g} m (barrier)")
    mark_change(ax, cfg, run)
    k, q = np.unravel_index(np.argmin(dist), dist.shape)
    i, j = pairs[q]
    annotate_minimum(
        ax,
        run,
        float(run.t[k]),
        float(dist[k, q]),
        f"min {dist[k, q]:.3f} m (AUVs {i + 1}–{j + 1}, t = {run.t[k]:.1f} s)",
        above=False,
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("inter-AUV distance (m)")
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2, loc="upper right")


def _draw_nearest_neighbour_distances(ax, run: RunData, cfg) -> None:
    """Panel (j) for a large swarm: each AUV's distance to its nearest other AUV as bands (the
    minimum over them is the minimum over every pair), with ρ and R#."""
    nearest = nearest_neighbour_distances(run.p)
    if run.windowed:
        shade_sync_parts(ax, cfg, run.t[-1], label=False)
    draw_band(ax, run.t, nearest, PAIR_COLOURS[0], "AUVs' nearest neighbour", "min")
    rho, r_sharp = cfg.safety.safe_distance_rho_m, cfg.safety.min_separation_R_m
    ax.axhline(rho, color="r", ls="--", lw=1.2, label=f"safety threshold {rho:g} m")
    ax.axhline(r_sharp, color="r", ls=":", lw=1.0, label=f"R# = {r_sharp:g} m (barrier)")
    mark_change(ax, cfg, run)
    k, a = np.unravel_index(np.argmin(nearest), nearest.shape)
    annotate_minimum(ax, run, float(run.t[k]), float(nearest[k, a]),
                     f"min {nearest[k, a]:.3f} m (AUV {a + 1}, t = {run.t[k]:.1f} s)", above=False)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance to the nearest AUV (m)")
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="upper right")


def draw_matching_errors(ax, run: RunData, cfg) -> None:
    err = matching_error_norms(run)
    assert err is not None
    fin = final_value(err)
    shade_sync_parts(ax, cfg, run.t[-1], label=False)
    if run.n_auv > MAX_LINES:
        draw_band(ax, run.t, err, auv_colour(1), "AUVs")
    for a in range(run.n_auv if run.n_auv <= MAX_LINES else 0):
        ax.plot(
            run.t,
            err[:, a],
            color=auv_colour(a + 1),
            lw=1.2,
            label=f"E_{a + 1} (final {fin[a]:.3f} m)",
        )
    mark_change(ax, cfg, run)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("matching error norm ‖p̂_i − p_i‖ (m)")
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, loc="upper right")


# --------------------------------------------------------------------------- figures

PANELS = (
    ("f", "trajectories", "trajectories of the AUVs"),
    ("g", "twin_trajectories", "trajectories of the DT models"),
    ("h", "swarm_errors", "norm of the swarm errors"),
    ("i", "obstacle_distances", "distances to the obstacles"),
    ("j", "inter_auv_distances", "distances among the AUVs"),
    ("k", "matching_errors", "norm of the matching errors"),
)


def _draw_panel(letter: str, ax, run: RunData, cfg, edges: np.ndarray, edge_note: str) -> None:
    mark = cfg.change.time_s if run.has_change else None
    if letter == "f":
        draw_trajectories_3d(ax, run, cfg, mark_time=mark)
    elif letter == "g":
        draw_trajectories_3d(ax, run, cfg, twins=True, mark_time=mark)
    elif letter == "h":
        draw_swarm_errors(ax, run, cfg, edges, edge_note)
    elif letter == "i":
        draw_obstacle_distances(ax, run, cfg)
    elif letter == "j":
        draw_inter_auv_distances(ax, run, cfg)
    else:
        draw_matching_errors(ax, run, cfg)


def _labels(cfg, run: RunData) -> tuple[str, str]:
    """(paper figure the layout mirrors, stem prefix for per-panel files)."""
    number = EFFECTIVENESS_FIG.get(cfg.name)
    paper = f"Fig {number}" if number else "Fig 2/5/7-style"
    return paper, (f"fig_{number}" if number else "fig_eff_")


def _analogue(paper: str, letters: str, run: RunData) -> str:
    """'Fig 2(f) analogue' for the dt run, 'Fig 2(f) layout, <variant> run' for the others."""
    if run.variant == "dt":
        return f"{paper}({letters}) analogue"
    return f"{paper}({letters}) layout applied to the '{run.variant}' run"


def render_variant(
    cfg, run: RunData, edges: np.ndarray, edge_note: str, writer, panel_files: bool = True
) -> None:
    """Write ``fig_effectiveness`` (and, if ``panel_files``, one file per panel) into the writer."""
    paper, prefix = _labels(cfg, run)
    head = f"{cfg.name}, {VARIANT_TITLE.get(run.variant, run.variant)}"
    fig = new_figure(19, 11.5)
    for n, (letter, _, title) in enumerate(PANELS):
        ax = fig.add_subplot(2, 3, n + 1, projection="3d" if letter in "fg" else None)
        _draw_panel(letter, ax, run, cfg, edges, edge_note)
        ax.set_title(f"({letter}) {title}")
    m = run.metrics
    summary = ", ".join(
        f"{label} {m[key]:.3g} m"
        for key, label in (
            ("swarm.final_error_max_m", "final swarm error max"),
            ("twin.final_matching_error_max_m", "final matching error max"),
            ("swarm.min_inter_auv_distance_m", "min inter-AUV distance"),
        )
        if isinstance(m.get(key), int | float)
    )
    title = f"{head}: effectiveness ({_analogue(paper, 'f)-(k', run)})"
    fig.suptitle(title + (f"\n{summary}" if summary else ""))
    fixed_layout(fig, 0.036, 0.992, 0.051, 0.92, wspace=0.137, hspace=0.174)
    writer.figure("fig_effectiveness", fig)
    close(fig)
    if not panel_files:
        return
    for letter, stem, title in PANELS:
        three_d = letter in "fg"
        fig = new_figure(7.5 if three_d else 7.0, 6.0 if three_d else 4.4)
        ax = fig.add_subplot(111, projection="3d" if three_d else None)
        _draw_panel(letter, ax, run, cfg, edges, edge_note)
        ax.set_title(f"{head}\n({letter}) {title} ({_analogue(paper, letter, run)})", fontsize=9)
        writer.figure(f"{prefix}{letter}_{stem}", fig)
        close(fig)


def render(
    cfg,
    sim_dir: Path,
    writer,
    variants: tuple[str, ...] | None = None,
    panel_files: bool = True,
) -> None:
    """Draw the effectiveness figures into every ``sim/<variant>/`` that has twins.

    Parameters
    ----------
    cfg : dtrepro.config.Scenario
        Scenario (name, safety thresholds ρ and R#, windows T_w and sync, change time, target).
    sim_dir : Path
        ``<out>/<scenario>/sim/`` holding the variant folders; absent variants are skipped.
    writer : dtrepro.context.ArtifactWriter
        Figures go to ``writer.directory / <variant>``; the directory is restored afterwards.
    variants : tuple of str, optional
        Only these variants (default: all of ``VARIANT_ORDER``).
    panel_files : bool
        Also write one file per panel for the ``dt`` run.

    Notes
    -----
    The per-panel files (``fig_2f_trajectories`` ... ``fig_2k_matching_errors`` for the pool) are
    written for the ``dt`` run only, the paper's figure; the changing-scenario runs get the combined
    figure alone (their trajectories are also panels of the comparison figure).
    """
    sim_dir = Path(sim_dir)
    for variant in VARIANT_ORDER:
        if variants is not None and variant not in variants:
            continue
        run = load_run(sim_dir / variant)
        if run is None or run.p_twin is None:
            continue
        edges, note = load_edges(sim_dir, run.n_auv)
        with in_subfolder(writer, variant):
            render_variant(
                cfg, run, edges, note, writer, panel_files=panel_files and variant == "dt"
            )
