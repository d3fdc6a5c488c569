"""What a Push-DQN run learned, from its logs: greedy pushes against exploratory ones over time.

The failure-rate curve (Fig. 3) is slow to move: an episode needs M above the threshold, and
that takes many good pushes. The per-push logs show learning earlier: a network that has learned
anything pushes where objects are (a push that changes nothing costs -0.5) and raises M more than
a random push on an occupied cell does. `learning_summary` cuts iterations.jsonl and
episodes.jsonl into windows of iterations and compares the greedy pushes with the exploratory
(random, on an occupied cell) ones of the same window.

With a weak scorer no episode reaches the paper's threshold and Fig. 3 is flat at 1 whatever is
learned. `lower_threshold_failures` therefore also gives, per lower threshold t, which of this
run's episodes pushed M above t. It is not the curve a run at threshold t would draw: stopping
episodes earlier would change the replay and every later episode. Episodes whose heap started
above t are left out, as such a run would have skipped them.
"""

from __future__ import annotations

import re
from datetime import datetime
from itertools import pairwise
from pathlib import Path

import numpy as np

from pushdqn.metrics import wilson_interval
from pushdqn.reward import NO_CHANGE_REWARD


def _changed(row: dict) -> bool:
    # Logs before the "change" field: a push that changed nothing earned Eq. 2's -0.5.
    return row["change"] if "change" in row else row["reward"] != NO_CHANGE_REWARD


def _push_stats(rows: list[dict]) -> dict:
    if not rows:
        return {"pushes": 0, "no_change_rate": None, "mean_reward": None, "mean_delta_m": None}
    rewards = np.array([r["reward"] for r in rows], float)
    delta = np.array([r["score_after"] - r["score_before"] for r in rows], float)
    unchanged = [not _changed(r) for r in rows]
    return {
        "pushes": len(rows),
        "no_change_rate": float(np.mean(unchanged)),
        "mean_reward": float(rewards.mean()),
        "mean_delta_m": float(delta.mean()),
    }


def changing_push_delta_m(rows: list[dict]) -> dict:
    """dM of the pushes that changed the scene, greedy against exploratory, over all `rows`:
    count, mean, its standard error and the share above 0 (does the network raise M more than
    its exploration does?), and the spread (standard deviation, quartiles): against Eq. 2's
    -0.5 for a push that changes nothing, it says whether the reward is more than the change
    signal."""
    out = {}
    for kind, explored in (("greedy", False), ("explored", True)):
        d = np.array(
            [
                r["score_after"] - r["score_before"]
                for r in rows
                if r["explored"] == explored and _changed(r)
            ],
            float,
        )
        std = float(d.std(ddof=1)) if len(d) > 1 else None
        out[kind] = {
            "pushes": len(d),
            "mean": float(d.mean()) if len(d) else None,
            "standard_error": std / len(d) ** 0.5 if std is not None else None,
            "share_positive": float((d > 0).mean()) if len(d) else None,
            "std": std,
            "quartiles": [float(q) for q in np.percentile(d, [25, 50, 75])] if len(d) else None,
        }
    return out


CHANGED_CELLS_BINS = (300, 1000, 2000, 4000)


def delta_m_sources(iterations: list[dict]) -> dict:
    """Where the spread of dM comes from. Pushes that changed nothing (Eq. 2's test) still move
    M: the scorer answers small moves and re-renders (`unchanged_std`). Consecutive pushes of an
    episode: if M is a true value plus an error of its own per frame, dM_k and dM_k+1 share that
    frame's error with opposite signs and their correlation is -noise / var(dM), so -2 times it
    estimates the share of var(dM) that is frame error rather than a change of the true M
    (`frame_error_share`, clipped to [0, 1]; it assumes the true changes of consecutive pushes
    are uncorrelated). And dM of the changing pushes by how many heightmap cells moved."""
    delta = {r["iteration"]: r["score_after"] - r["score_before"] for r in iterations}
    by_episode: dict[int, list[dict]] = {}
    for r in sorted(iterations, key=lambda r: r["iteration"]):
        by_episode.setdefault(r["episode"], []).append(r)
    pairs = np.array(
        [
            (delta[a["iteration"]], delta[b["iteration"]])
            for rows in by_episode.values()
            for a, b in pairwise(rows)
        ],
        float,
    ).reshape(-1, 2)
    rho = float(np.corrcoef(pairs.T)[0, 1]) if len(pairs) > 2 else None
    unchanged = np.array([delta[r["iteration"]] for r in iterations if not _changed(r)], float)
    changing = [r for r in iterations if _changed(r) and "changed_pixels" in r]
    edges = (*CHANGED_CELLS_BINS, None)
    bins = []
    for lo, hi in pairwise(edges):
        d = np.array(
            [
                delta[r["iteration"]]
                for r in changing
                if r["changed_pixels"] > lo and (hi is None or r["changed_pixels"] <= hi)
            ],
            float,
        )
        bins.append(
            {
                "changed_cells": [lo, hi],
                "pushes": len(d),
                "mean": float(d.mean()) if len(d) else None,
                "std": float(d.std(ddof=1)) if len(d) > 1 else None,
                "share_positive": float((d > 0).mean()) if len(d) else None,
            }
        )
    return {
        "unchanged_pushes": len(unchanged),
        "unchanged_std": float(unchanged.std(ddof=1)) if len(unchanged) > 1 else None,
        "consecutive_pairs": len(pairs),
        "consecutive_correlation": rho,
        "frame_error_share": min(1.0, max(0.0, -2 * rho)) if rho is not None else None,
        "by_changed_cells": bins,
    }


LOWER_THRESHOLDS = (0.3, 0.4, 0.5, 0.6)


def episode_scores(iterations: list[dict]) -> dict[int, dict]:
    """Per episode: M of the heap before its first push, after its last push, and the highest M
    after any of its pushes."""
    out: dict[int, dict] = {}
    for r in sorted(iterations, key=lambda r: r["iteration"]):
        e = out.setdefault(
            r["episode"],
            {"initial_m": r["score_before"], "peak_m": r["score_after"], "final_m": None},
        )
        e["peak_m"] = max(e["peak_m"], r["score_after"])
        e["final_m"] = r["score_after"]
    return out


def lower_threshold_failures(
    iterations: list[dict], episodes: list[dict], thresholds: tuple[float, ...] = LOWER_THRESHOLDS
) -> dict[float, list[tuple[int, float]]]:
    """Per threshold t, per ended episode (in order) whose heap started at M <= t: the iteration
    it ended at and 1.0 if no push lifted M above t, else 0.0."""
    scores = episode_scores(iterations)
    return {
        t: [
            (e["iteration"], 0.0 if scores[e["episode"]]["peak_m"] > t else 1.0)
            for e in episodes
            if scores[e["episode"]]["initial_m"] <= t
        ]
        for t in thresholds
    }


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


# Issue 18's test of Fig. 3: the failure rate of the episodes that ended in the last 2,000
# iterations against those of the first 2,000.
FIG3_SPAN = 2000


def _failure_window(failures: list[tuple[int, float]], start: int, end: int) -> dict:
    ended = [f for i, f in failures if start < i <= end]
    rate = _mean(ended)
    return {
        "iterations": [start + 1, end],
        "episodes": len(ended),
        "rate": rate,
        "ci95": list(wilson_interval(rate, len(ended))) if rate is not None else [0.0, 1.0],
    }


def failure_rate_change(
    failures: list[tuple[int, float]], last_iteration: int, span: int = FIG3_SPAN
) -> dict:
    """The failure rate (with its 95 % Wilson interval over the episodes) of the episodes that
    ended in the first `span` iterations and of those that ended in the last `span`; `falls` is
    True when the last window's interval lies wholly below the first's, None while the two
    windows overlap (fewer than 2 * span iterations) or one has no episodes.

    `failures` is (iteration an episode ended at, 1.0 if it failed else 0.0) per episode."""
    if span < 1:
        raise ValueError(f"span must be >= 1, got {span}")
    first = _failure_window(failures, 0, min(span, last_iteration))
    last = _failure_window(failures, max(last_iteration - span, 0), last_iteration)
    comparable = last_iteration >= 2 * span and first["episodes"] and last["episodes"]
    return {
        "span": span,
        "first": first,
        "last": last,
        "falls": bool(last["ci95"][1] < first["ci95"][0]) if comparable else None,
    }


def learning_summary(iterations: list[dict], episodes: list[dict], window: int = 500) -> dict:
    """Per window of `window` iterations: greedy and exploratory pushes (count, share that
    changed nothing, mean reward, mean change of M), mean loss, and the episodes that ended in
    the window (count, success rate, mean pushes, mean M before the first push, after the last
    and at its highest); and Fig. 3's first against last 2,000 iterations (`failure_rate_change`)
    at the run's threshold and at each lower one."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    last = max((r["iteration"] for r in iterations), default=0)
    scores = episode_scores(iterations)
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
                "mean_initial_m": _mean([scores[e["episode"]]["initial_m"] for e in ended]),
                "mean_final_m": _mean([scores[e["episode"]]["final_m"] for e in ended]),
                "mean_peak_m": _mean([scores[e["episode"]]["peak_m"] for e in ended]),
            }
        )
    lower = lower_threshold_failures(iterations, episodes)
    failures = [(e["iteration"], 0.0 if e["success"] else 1.0) for e in episodes]
    return {
        "window": window,
        "iterations": last,
        "episodes": len(episodes),
        "windows": windows,
        "lower_threshold_failure_rate": {
            f"{t:g}": {"episodes": len(v), "rate": _mean([f for _, f in v])}
            for t, v in lower.items()
        },
        "changing_push_delta_m": changing_push_delta_m(iterations),
        "delta_m_sources": delta_m_sources(iterations),
        "fig3_change": failure_rate_change(failures, last),
        "lower_threshold_fig3_change": {
            f"{t:g}": failure_rate_change(v, last) for t, v in lower.items()
        },
    }


def short_run_digest(iterations: list[dict], episodes: list[dict]) -> dict:
    """What a short training run says about its settings, comparable across reward variants
    (nothing here depends on the reward's scale): the greedy pushes that changed the scene (dM:
    count, mean, standard error, share above 0), the share of greedy pushes that changed nothing,
    the successes, and for the episodes that ended in the second half of the span their gain of
    M (after the last push minus before the first; mean and standard error) and final M."""
    last = max((r["iteration"] for r in iterations), default=0)
    greedy = [r for r in iterations if not r["explored"]]
    scores = episode_scores(iterations)
    late = [scores[e["episode"]] for e in episodes if e["iteration"] > last / 2]
    gains = np.array([s["final_m"] - s["initial_m"] for s in late], float)
    dm = changing_push_delta_m(iterations)["greedy"]
    return {
        "iterations": last,
        "episodes": len(episodes),
        "successes": sum(bool(e["success"]) for e in episodes),
        "greedy_no_change_rate": _mean([0.0 if _changed(r) else 1.0 for r in greedy]),
        "greedy_changing_delta_m": {
            k: dm[k] for k in ("pushes", "mean", "standard_error", "share_positive")
        },
        "second_half_episodes": len(late),
        "second_half_gain_m": _mean(list(gains)),
        "second_half_gain_m_standard_error": (
            float(gains.std(ddof=1) / len(gains) ** 0.5) if len(gains) > 1 else None
        ),
        "second_half_final_m": _mean([s["final_m"] for s in late]),
    }


def digest_difference(base: dict, other: dict) -> dict:
    """`other` minus `base` for the two means of `short_run_digest` that carry a standard error,
    with the standard error of the difference (independent runs): a difference within about two
    of them is not one these runs can tell."""

    def diff(mean_of, se_of) -> dict:
        m0, m1, s0, s1 = mean_of(base), mean_of(other), se_of(base), se_of(other)
        if None in (m0, m1, s0, s1):
            return {"difference": None, "standard_error": None}
        return {"difference": m1 - m0, "standard_error": (s0**2 + s1**2) ** 0.5}

    return {
        "greedy_changing_delta_m": diff(
            lambda d: d["greedy_changing_delta_m"]["mean"],
            lambda d: d["greedy_changing_delta_m"]["standard_error"],
        ),
        "second_half_gain_m": diff(
            lambda d: d["second_half_gain_m"], lambda d: d["second_half_gain_m_standard_error"]
        ),
    }


# A stage log line: "<asctime> INFO <logger>: iteration N/T, ..." or "...: resuming ...".
_LOG_TIME = "%Y-%m-%d %H:%M:%S,%f"
_PROGRESS = re.compile(r": iteration (\d+)/\d+,")


def training_time(log_lines: list[str]) -> dict:
    """Wall time a run trained, from its stage log: per attempt (a start or a resume), the time
    between its first and last progress line and the iterations between them. Pauses inside an
    attempt count (a process stopped for a benchmark); the gaps between attempts do not, nor do
    the iterations before an attempt's first progress line (up to one log interval each)."""
    attempts: list[list[tuple[float, int]]] = [[]]
    for line in log_lines:
        if ": resuming train-pushdqn" in line and attempts[-1]:
            attempts.append([])
        match = _PROGRESS.search(line)
        if match:
            stamp = datetime.strptime(line[:23], _LOG_TIME).timestamp()
            attempts[-1].append((stamp, int(match.group(1))))
    spans = [
        {"hours": (a[-1][0] - a[0][0]) / 3600, "iterations": a[-1][1] - a[0][1]}
        for a in attempts
        if len(a) >= 2
    ]
    hours = sum(s["hours"] for s in spans)
    timed = sum(s["iterations"] for s in spans)
    return {
        "attempts": len([a for a in attempts if a]),
        "hours": hours,
        "iterations_timed": timed,
        "iterations_per_h": timed / hours if hours > 0 else None,
        "per_attempt": spans,
    }


def plot_learning(summary: dict, path: Path) -> None:
    """Two panels over training: the share of pushes that changed nothing and the mean change
    of M per push, greedy against exploratory."""
    from common.figures import save_figure, subplots

    fig, axes = subplots(1, 2, figsize=(11, 4))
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


def plot_lower_threshold_failures(
    iterations: list[dict], episodes: list[dict], window: int, path: Path
) -> None:
    """Fig. 3 at lower thresholds: the moving average (over `window` episodes) of the share of
    episodes that never pushed M above each threshold, against the iteration each ended at."""
    from pushdqn.plots import plot_failure_curves

    curves = {
        f"M > {t:g}": ([i for i, _ in rows], [f for _, f in rows])
        for t, rows in lower_threshold_failures(iterations, episodes).items()
    }
    title = "Push-DQN training: episodes that never pushed M above a lower threshold"
    plot_failure_curves(curves, window, title, path, legend_title="success when")
