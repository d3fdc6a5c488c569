"""Push-DQN figures: the failure-rate curve of the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maskrg.plots import moving_average, plt, save_figure


def plot_failure_rate(episodes: list[dict], window: int, path: Path) -> None:
    """Moving average (over `window` episodes) of the episode failure rate against the training
    iteration at which each episode ended."""
    fig, ax = plt.subplots(figsize=(7, 4))
    if episodes:
        its = np.array([e["iteration"] for e in episodes])
        failures = np.array([0.0 if e["success"] else 1.0 for e in episodes])
        ax.plot(its, moving_average(failures, window), lw=2)
    ax.set(
        xlabel="training iteration",
        ylabel=f"failure rate (moving average, {window} episodes)",
        ylim=(0, 1.05),
        title="Push-DQN training (Fig. 3)",
    )
    ax.grid(alpha=0.3)
    save_figure(fig, path)
