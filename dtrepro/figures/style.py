"""Shared figure style: readable defaults, AUV colours in the paper's numbering."""

from __future__ import annotations

import matplotlib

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
