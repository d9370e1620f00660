"""Shared figure style: readable defaults, AUV colours in the paper's numbering."""

from __future__ import annotations

import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only, never a window; before pyplot is imported

import matplotlib.pyplot as plt  # noqa: E402

AUV_COLOURS = (
    "#1f77b4",
    "#d62728",
    "#2ca02c",
    "#9467bd",
    "#ff7f0e",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
)


def auv_colour(auv: int) -> str:
    """Colour of AUV ``auv`` (1-based, the paper's numbering)."""
    return AUV_COLOURS[(auv - 1) % len(AUV_COLOURS)]


def new_figure(width: float = 6.4, height: float = 4.2, **kw):
    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3})
    return plt.figure(figsize=(width, height), **kw)


def close(fig) -> None:
    plt.close(fig)


def fixed_layout(
    fig,
    left: float,
    right: float,
    bottom: float,
    top: float,
    wspace: float = 0.2,
    hspace: float = 0.2,
) -> None:
    """Place the subplots at fixed margins (figure fractions).

    For figures of fixed size and layout the margins are the ones ``tight_layout`` finds for
    the pool, lake and sea runs (the widest of the three): the same picture without its layout
    pass, which costs 0.1-0.5 s per figure (a third of drawing it).
    """
    fig.subplots_adjust(
        left=left, right=right, bottom=bottom, top=top, wspace=wspace, hspace=hspace
    )


MAX_LINES = 12
"""A panel draws one line per series up to this many series; beyond it, percentile bands
(:func:`draw_band`), so a swarm of 64 or 256 AUVs stays readable."""


def draw_band(ax, t, values, colour: str, label: str, extreme: str = "max") -> None:
    """Median, 5–95 % band and the extreme (``max`` or ``min``) over the series of ``values``
    (T, K) at each time ``t`` (T,): one panel line per statistic instead of K lines."""
    low, mid, high = np.percentile(values, [5.0, 50.0, 95.0], axis=1)
    worst = values.max(axis=1) if extreme == "max" else values.min(axis=1)
    k = values.shape[1]
    ax.fill_between(t, low, high, color=colour, alpha=0.25, lw=0, label=f"5–95 % of {k} {label}")
    ax.plot(t, mid, color=colour, lw=1.3, label=f"median of {k} {label}")
    ax.plot(t, worst, color=colour, lw=0.9, ls="--",
            label=f"{extreme} of {k} {label} (final {worst[-1]:.3f} m)")
