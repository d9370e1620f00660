"""Matching (eq 18-20) and IRL (eq 12-17) diagnostics: no paper panel, the paper shows only E_i.

Reads ``sim/<variant>/matching_history.csv`` (one row per window and AUV: ``t, auv, mass_kg,
true_mass_kg, drag_factor, iterations, converged, change_detected``) and ``irl_history.csv``
(``group, auv, iteration, value_weight_change, policy_weight_change, ...``) and draws

- (a) the twin's mass estimate φ_i,1 per sync window against the plant's true mass (dashed),
- (b) the twin's drag factor φ_i,2 (damping relative to the twin's prior Ξ^DT),
- (c) the off-policy IRL policy-weight change ‖W_τ^{n+1} − W_τ^n‖ per iteration (log scale) with
  Table 1's δ_τ, for the AUV and the twin policies,
- (d) the value-weight change ‖W_v^n − W_v^{n−1}‖ with Table 1's δ_V.

Written as ``fig_matching_parameters`` into ``sim/matching/`` and ``sim/dt/`` where present.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.ticker import FuncFormatter

from dtrepro.figures.fig_effectiveness import in_subfolder, shade_sync_parts
from dtrepro.figures.style import auv_colour, close, fixed_layout, new_figure

MATCHING_VARIANTS = ("matching", "dt")
OVERLAP_RTOL = 0.05  # IRL histories this close are listed as overlapping (hidden on a log scale)
GROUP_STYLE = {
    "auv": ("-", "o", "AUV policy τ*"),
    "twin": ("--", "s", r"DT policy $\hat{\tau}^*$"),
}
VARIANT_TITLE = {"matching": "changing scenario, DT with matching", "dt": "with DT (no change)"}


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _power_of_ten(value: float, _pos: int) -> str:
    """Log-axis tick label '10⁻⁴' in plain text (mathtext parsing is slow in bulk)."""
    if value <= 0:
        return ""
    exponent = np.log10(value)
    if abs(exponent - round(exponent)) > 1e-9:
        return ""
    return "10" + str(int(round(exponent))).translate(_SUPERSCRIPT)


def _mark_change(ax, cfg, changed: bool) -> None:
    if changed:
        t = cfg.change.time_s
        ax.axvline(t, color="k", ls="--", lw=1.0, label=f"change at {t:g} s")


def _style_entry(ax, label: str, **kw) -> None:
    """A legend-only entry (an empty line with the given style)."""
    ax.plot([], [], label=label, **kw)


def draw_mass(ax, hist: pd.DataFrame, cfg, changed: bool) -> None:
    """Estimated mass per window (solid, markers) against the true mass (dashed), kg."""
    shade_sync_parts(ax, cfg, float(hist["t"].max()) + cfg.comm.window_T_w_s)
    for auv, rows in hist.groupby("auv"):
        c = auv_colour(int(auv))
        final = rows.iloc[-1]
        label = f"AUV {auv}: final {final['mass_kg']:.2f} kg (true {final['true_mass_kg']:.2f} kg)"
        ax.plot(rows["t"], rows["mass_kg"], color=c, marker="o", ms=3.5, lw=1.3, label=label)
        ax.plot(rows["t"], rows["true_mass_kg"], color=c, ls="--", lw=1.0)
    _style_entry(ax, "estimate (solid, one point per window)", color="0.4", marker="o", ms=3.5)
    _style_entry(ax, "true plant mass (dashed)", color="0.4", ls="--")
    detected = hist[hist["change_detected"] > 0]
    if len(detected):
        ax.scatter(
            detected["t"], detected["mass_kg"], s=90, facecolors="none", edgecolors="k",
            linewidths=1.0, zorder=5, label="change detected in this window",
        )  # fmt: skip
    _mark_change(ax, cfg, changed)
    ax.set_xlabel("time at the end of the sync part (s)")
    ax.set_ylabel(r"mass $\varphi_{i,1}$ (kg)")
    ax.legend(fontsize=7, loc="center right")


def draw_drag(ax, hist: pd.DataFrame, cfg, changed: bool) -> None:
    """Drag factor per window (1 = the twin's prior damping, dimensionless)."""
    shade_sync_parts(ax, cfg, float(hist["t"].max()) + cfg.comm.window_T_w_s, label=False)
    for auv, rows in hist.groupby("auv"):
        final = rows["drag_factor"].iloc[-1]
        ax.plot(
            rows["t"], rows["drag_factor"], color=auv_colour(int(auv)), marker="o", ms=3.5, lw=1.3,
            label=f"AUV {auv} (final {final:.3f})",
        )  # fmt: skip
    ax.axhline(1.0, color="0.3", ls=":", lw=1.0, label="prior damping (factor 1)")
    _mark_change(ax, cfg, changed)
    ax.set_xlabel("time at the end of the sync part (s)")
    ax.set_ylabel(r"drag factor $\varphi_{i,2}$ (relative to prior)")
    ax.legend(fontsize=7, loc="best")  # ~30 points per line: "best" is cheap here


def draw_irl(ax, irl: pd.DataFrame, column: str, threshold: float, symbol: str) -> None:
    """Weight change per IRL iteration (log scale) with the Table 1 stop threshold."""
    groups = []
    drawn: list[tuple[str, np.ndarray]] = []
    hidden: list[str] = []
    for (group, auv), rows in irl.groupby(["group", "auv"], sort=True):
        rows = rows.dropna(subset=[column])
        rows = rows[rows[column] > 0]
        if rows.empty:
            continue
        ls, marker, _ = GROUP_STYLE.get(group, ("-.", "^", str(group)))
        name = (r"$\hat{\tau}^*_{%d}$" if group == "twin" else r"$\tau^*_{%d}$") % int(auv)
        values = rows[column].to_numpy(float)
        twin_of = next(
            (
                n
                for n, v in drawn
                if v.shape == values.shape and np.allclose(v, values, rtol=OVERLAP_RTOL, atol=0)
            ),
            None,
        )
        if twin_of is not None:
            hidden.append(f"{name} ≈ {twin_of}")
        else:
            drawn.append((name, values))
        c = auv_colour(int(auv))
        ax.semilogy(rows["iteration"], rows[column], color=c, ls=ls, marker=marker, ms=3.5, lw=1.1)
        if "table1_met" in rows:
            met = rows[rows["table1_met"] > 0]
            if len(met):
                first = met.iloc[0]
                ax.scatter(
                    [first["iteration"]], [first[column]], s=80, facecolors="none",
                    edgecolors="k", zorder=5,
                )  # fmt: skip
        if group not in groups:
            groups.append(group)
    for auv in sorted(irl["auv"].unique()):
        _style_entry(ax, f"AUV {auv}", color=auv_colour(int(auv)), lw=2)
    for group in groups:
        ls, marker, label = GROUP_STYLE.get(group, ("-.", "^", str(group)))
        _style_entry(ax, label, color="0.4", ls=ls, marker=marker, ms=3.5)
    ax.axhline(threshold, color="r", ls="--", lw=1.2, label=f"Table 1: {symbol} = {threshold:g}")
    ax.scatter(
        [], [], s=80, facecolors="none", edgecolors="k", label="first iteration meeting Table 1"
    )
    ax.set_xlabel("IRL iteration n")
    ax.yaxis.set_major_formatter(FuncFormatter(_power_of_ten))
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    if hidden:
        text = f"overlapping curves (within {OVERLAP_RTOL:.0%} at every iteration):\n" + "\n".join(
            ",  ".join(hidden[k : k + 4]) for k in range(0, len(hidden), 4)
        )
        ax.text(0.02, 0.03, text, transform=ax.transAxes, fontsize=7.5, va="bottom", color="0.25")


def render_variant(
    cfg, hist: pd.DataFrame | None, irl: pd.DataFrame | None, variant: str, writer
) -> None:
    """``fig_matching_parameters`` from one variant's histories into ``writer.directory``."""
    changed = hist is not None and bool(
        (hist.groupby("auv")["true_mass_kg"].agg(lambda s: s.max() - s.min()) > 0).any()
    )
    fig = new_figure(14, 9.5)
    if hist is not None and len(hist):
        draw_mass(fig.add_subplot(2, 2, 1), hist, cfg, changed)
        fig.axes[-1].set_title("(a) twin mass per sync window vs plant mass (eq 18-20)")
        draw_drag(fig.add_subplot(2, 2, 2), hist, cfg, changed)
        fig.axes[-1].set_title("(b) twin drag factor per sync window")
    if irl is not None and len(irl):
        ax = fig.add_subplot(2, 2, 3)
        draw_irl(ax, irl, "policy_weight_change", cfg.control.delta_tau, r"$\delta_\tau$")
        ax.set_ylabel(r"policy weight change $\|W_\tau^{n+1} - W_\tau^{n}\|$")
        ax.set_title("(c) IRL policy convergence (eq 12-17)")
        ax = fig.add_subplot(2, 2, 4)
        draw_irl(ax, irl, "value_weight_change", cfg.control.delta_V, r"$\delta_V$")
        ax.set_ylabel(r"value weight change $\|W_v^{n} - W_v^{n-1}\|$")
        ax.set_title("(d) IRL value convergence (eq 12-17)")
    note = ""
    if hist is not None and len(hist):
        windows = hist["t"].nunique()
        note = f"; {windows} matching windows, one per T_w = {cfg.comm.window_T_w_s:g} s"
    fig.suptitle(
        f"{cfg.name}, {VARIANT_TITLE.get(variant, variant)}: matching parameters φ_i and IRL "
        f"convergence (diagnostic, no paper panel{note})",
        fontsize=11,
    )
    fixed_layout(fig, 0.061, 0.989, 0.062, 0.93, wspace=0.13, hspace=0.214)
    writer.figure("fig_matching_parameters", fig)
    close(fig)


def _read(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    frame = pd.read_csv(path)
    return frame if len(frame) else None


def render(cfg, sim_dir: Path, writer, variants: tuple[str, ...] | None = None) -> None:
    """Draw ``fig_matching_parameters`` into ``sim/matching/`` and ``sim/dt/`` where present.

    Parameters
    ----------
    cfg : dtrepro.config.Scenario
        Scenario (change time, windows T_w and sync, Table 1's δ_τ and δ_V).
    sim_dir : Path
        ``<out>/<scenario>/sim/``; a variant without ``matching_history.csv`` and
        ``irl_history.csv`` is skipped.
    writer : dtrepro.context.ArtifactWriter
        Figures go to ``writer.directory / <variant>``; the directory is restored afterwards.
    variants : tuple of str, optional
        Only these variants (default: ``MATCHING_VARIANTS``).
    """
    sim_dir = Path(sim_dir)
    for variant in MATCHING_VARIANTS:
        if variants is not None and variant not in variants:
            continue
        folder = sim_dir / variant
        hist = _read(folder / "matching_history.csv")
        irl = _read(folder / "irl_history.csv")
        if hist is None and irl is None:
            continue
        if hist is not None:
            hist = hist.sort_values(["auv", "t"])
        with in_subfolder(writer, variant):
            render_variant(cfg, hist, irl, variant, writer)
