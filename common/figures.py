"""Figures drawn without pyplot, saved atomically: the one figure maker and saver of the toolkit.

`subplots` makes a figure on an Agg canvas directly, so no backend is chosen or switched at
import or at run time: figures render the same with or without a display, and a caller's own
pyplot session is left alone. `save_figure` writes to a temporary name and renames, so an
interrupted run never leaves half a PNG where a report expects one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from common.files import atomic_path

DPI = 110


def subplots(
    nrows: int = 1, ncols: int = 1, figsize: tuple[float, float] | None = None, **kwargs: Any
) -> tuple[Figure, Any]:
    """A figure and its axes, as pyplot.subplots returns them (one Axes, or an array of them;
    keyword arguments such as squeeze=False go to Figure.subplots)."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)  # attaches itself to fig: savefig renders with Agg
    return fig, fig.subplots(nrows, ncols, **kwargs)


def save_figure(fig: Figure, path: Path, dpi: int = DPI, tight: bool = True) -> Path:
    """Write `fig` to `path` atomically (the format from the suffix); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight" if tight else None)
    return path
