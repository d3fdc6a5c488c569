"""Push-DQN figures: the failure-rate curve of the paper's Fig. 3."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from common.figures import save_figure, subplots
from maskrg.plots import moving_average


def plot_failure_curves(
    curves: Mapping[str, tuple[Sequence[int], Sequence[float]]],
    window: int,
    title: str,
    path: Path,
    legend_title: str | None = None,
) -> None:
    """Moving averages (over `window` episodes) of per-episode failures (1.0 or 0.0) against the
    training iteration each episode ended at; one curve per entry, labelled by its key."""
    fig, ax = subplots(figsize=(7, 4))
    for label, (iterations, failures) in curves.items():
        if len(iterations):
            ax.plot(iterations, moving_average(np.asarray(failures), window), lw=2, label=label)
    ax.set(
        xlabel="training iteration",
        ylabel=f"failure rate (moving average, {window} episodes)",
        ylim=(0, 1.05),
        title=title,
    )
    ax.grid(alpha=0.3)
    if legend_title is not None:
        ax.legend(title=legend_title, fontsize=8)
    save_figure(fig, path)


def plot_failure_rate(episodes: list[dict], window: int, path: Path) -> None:
    """Fig. 3: the moving average of the episode failure rate over training."""
    iterations = [e["iteration"] for e in episodes]
    failures = [0.0 if e["success"] else 1.0 for e in episodes]
    plot_failure_curves(
        {"failure rate": (iterations, failures)}, window, "Push-DQN training (Fig. 3)", path
    )
