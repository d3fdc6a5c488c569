"""What a Push-DQN run learned, from its logs: greedy pushes against exploratory ones over time.

The failure-rate curve (Fig. 3) is slow to move: an episode needs M above the threshold, and
that takes many good pushes. The per-push logs show learning earlier: a network that has learned
anything pushes where objects are (a push that changes nothing costs -0.5) and raises M more than
a random push on an occupied cell does. `learning_summary` cuts iterations.jsonl and
episodes.jsonl into windows of iterations and compares the greedy pushes with the exploratory
(random, on an occupied cell) ones of the same window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pushdqn.reward import NO_CHANGE_REWARD


def _push_stats(rows: list[dict]) -> dict:
    if not rows:
        return {"pushes": 0, "no_change_rate": None, "mean_reward": None, "mean_delta_m": None}
    rewards = np.array([r["reward"] for r in rows], float)
    delta = np.array([r["score_after"] - r["score_before"] for r in rows], float)
    return {
        "pushes": len(rows),
        "no_change_rate": float(np.mean(rewards == NO_CHANGE_REWARD)),
        "mean_reward": float(rewards.mean()),
        "mean_delta_m": float(delta.mean()),
    }


def learning_summary(iterations: list[dict], episodes: list[dict], window: int = 500) -> dict:
    """Per window of `window` iterations: greedy and exploratory pushes (count, share that
    changed nothing, mean reward, mean change of M), mean loss, and the episodes that ended in
    the window (count, success rate, mean pushes)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    last = max((r["iteration"] for r in iterations), default=0)
    windows = []
    for start in range(0, last, window):
        end = start + window
        rows = [r for r in iterations if start < r["iteration"] <= end]
        ended = [e for e in episodes if start < e["iteration"] <= end]
        windows.append(
            {
                "iterations": [start + 1, min(end, last)],
                "epsilon": float(np.mean([r["epsilon"] for r in rows])) if rows else None,
                "mean_loss": float(np.mean([r["loss"] for r in rows])) if rows else None,
                "greedy": _push_stats([r for r in rows if not r["explored"]]),
                "explored": _push_stats([r for r in rows if r["explored"]]),
                "episodes": len(ended),
                "success_rate": float(np.mean([e["success"] for e in ended])) if ended else None,
                "mean_pushes": float(np.mean([e["pushes"] for e in ended])) if ended else None,
            }
        )
    return {"window": window, "iterations": last, "episodes": len(episodes), "windows": windows}


def plot_learning(summary: dict, path: Path) -> None:
    """Two panels over training: the share of pushes that changed nothing and the mean change
    of M per push, greedy against exploratory."""
    from maskrg.plots import plt, save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    mids = [np.mean(w["iterations"]) for w in summary["windows"]]
    for kind, style in (("greedy", "-o"), ("explored", "--s")):
        for ax, key in zip(axes, ("no_change_rate", "mean_delta_m"), strict=True):
            values = [w[kind][key] for w in summary["windows"]]
            xs = [x for x, v in zip(mids, values, strict=True) if v is not None]
            ax.plot(xs, [v for v in values if v is not None], style, label=kind, ms=4)
    axes[0].set(
        xlabel="training iteration",
        ylabel="pushes that changed nothing",
        ylim=(0, 1.02),
        title="pushes into empty space (reward -0.5)",
    )
    axes[1].set(xlabel="training iteration", ylabel="mean change of M per push", title="dM")
    axes[1].axhline(0.0, color="grey", lw=0.8)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"Push-DQN: greedy vs exploratory pushes, windows of {summary['window']}")
    save_figure(fig, path)
