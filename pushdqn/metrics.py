"""Table I benchmark statistics: success rate, average pushes and per-push curves per
(policy, cell), with 95 % confidence intervals.

Input is one record per finished episode (one JSON line of the benchmark run): policy,
policy_label, cell, task, condition, episode, source_episode, heap, seed, success, pushes,
max_pushes and `steps` (steps[0] is the state before any push, so len(steps) == pushes + 1).

The confidence intervals use the number of *distinct* samples as the sample size, not the number
of records: a stochastic policy's episodes are each a sample (distinct source_episode values), a
deterministic policy's (record "deterministic": true) are one sample per heap, whether its
episode on a heap was run once and copied or run again: repeating a deterministic episode adds
no evidence. Means weigh every record; spreads are taken over the distinct samples' means with
n_distinct - 1 degrees of freedom. The baselines' intervals therefore treat their episodes as
independent given the fixed heaps, Push-DQN's treat the heaps as the samples.

numpy only (no torch, no matplotlib), so the statistics can be recomputed anywhere.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # for the annotation only: the statistics need no torch
    from maskrg.scorer import SegScore

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
RECALL_IOU = 0.85  # Fig. 5 reports mean recall at IoU 0.85 whatever the condition

# summary curve name -> step key it is read from
CURVES = {"mar85": "recall_85", "false_negatives": "n_false_neg", "score": "score"}
# Lower success thresholds evaluated from the same episodes (see threshold_sweep).
SWEEP_THRESHOLDS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
# interval bounds a curve cannot leave (the normal approximation would)
CURVE_BOUNDS = {"mar85": (0.0, 1.0), "false_negatives": (0.0, math.inf), "score": (-math.inf, 1.0)}


def recall_at(score: SegScore, iou: float = RECALL_IOU) -> float:
    """Objects matched with IoU above `iou`, over all objects dropped (the benchmark's mAR), from
    a maskrg.scorer.SegScore (its n_objects and per-object match IoUs): a step's recall_85."""
    n = int(score.n_objects)
    return sum(v > iou for v in score.ious) / n if n else 1.0


def wilson_interval(p_hat: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion.

    Takes the proportion rather than a count because p_hat may be a weighted proportion (the
    success rate over all records, copies included) while n is the number of distinct episodes.
    Wilson rather than the normal approximation because the rates of interest sit near 0 or 1
    (e.g. 6.5 % for the heuristic), where the normal interval leaves [0, 1] or collapses.
    """
    if n <= 0:
        return (0.0, 1.0)  # no evidence: any rate is possible
    if not 0.0 <= p_hat <= 1.0:
        raise ValueError(f"p_hat must be in [0, 1], got {p_hat}")
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p_hat + z2 / (2 * n)) / denom
    half = z * math.sqrt(p_hat * (1.0 - p_hat) / n + z2 / (4 * n * n)) / denom
    # At p_hat = 0 (1) the lower (upper) bound is exactly 0 (1); the float arithmetic only gets
    # within 1e-16 of it, which would print as a nonzero bound.
    lo = 0.0 if p_hat == 0.0 else max(0.0, centre - half)
    hi = 1.0 if p_hat == 1.0 else min(1.0, centre + half)
    return (lo, hi)


def carried_forward(values: Sequence[float], max_pushes: int) -> np.ndarray:
    """values[p] after push p for p = 0..max_pushes, the last value repeated after the episode
    ended: the paper carries recall and false negatives forward after a success, so every
    episode contributes to every push of the curve."""
    if len(values) == 0:
        raise ValueError("no values to carry forward (an episode has at least its initial state)")
    if len(values) > max_pushes + 1:
        raise ValueError(f"{len(values)} values for at most {max_pushes} pushes")
    out = np.empty(max_pushes + 1, dtype=float)
    out[: len(values)] = values
    out[len(values) :] = values[-1]
    return out


def sample_id(record: dict) -> tuple:
    """The independent sample a record belongs to (see the module docstring)."""
    if record.get("deterministic"):
        return ("heap", record["heap"])
    return ("episode", record["source_episode"])


def _mean_ci(
    samples: np.ndarray, ids: list[tuple], z: float = Z95
) -> tuple[np.ndarray, np.ndarray]:
    """Mean over axis 0 (every record) and the normal-approximation half-width, from the spread
    of the distinct samples' means (weighted by their record counts, n_distinct - 1 degrees of
    freedom). With fewer than two distinct samples there is no spread: the interval is the mean."""
    mean = samples.mean(axis=0)
    keys = list(dict.fromkeys(ids))
    if len(keys) < 2:
        return mean, np.zeros_like(mean)
    index = np.array([keys.index(i) for i in ids])
    weights = np.bincount(index, minlength=len(keys)).astype(float)
    per_sample = np.stack([samples[index == k].mean(axis=0) for k in range(len(keys))])
    n = len(keys)
    var = (weights[:, None] * (per_sample - mean) ** 2).sum(axis=0) / weights.sum() * n / (n - 1)
    return mean, z * np.sqrt(var) / math.sqrt(n)


def _curve(samples: np.ndarray, ids: list[tuple], bounds: tuple[float, float]) -> dict:
    mean, half = _mean_ci(samples, ids)
    lo, hi = bounds
    return {
        "mean": [float(m) for m in mean],
        "ci95": [
            [float(max(lo, m - h)), float(min(hi, m + h))] for m, h in zip(mean, half, strict=True)
        ],
    }


def _check_shared(records: list[dict], key: str) -> object:
    values = list(dict.fromkeys(r[key] for r in records))
    if len(values) != 1:
        raise ValueError(f"records of one summary must share {key!r}, got {values}")
    return values[0]


def summarize_cell(records: Iterable[dict]) -> dict:
    """Statistics of one (policy, cell): success rate, average pushes and per-push curves.

    A failed episode counts max_pushes pushes (as in the paper's Table I, where a failure used
    its whole budget) even if it ended early; a success counts the pushes it made.
    """
    records = list(records)
    if not records:
        raise ValueError("no records to summarize")
    _check_shared(records, "policy")
    _check_shared(records, "cell")
    max_pushes = int(_check_shared(records, "max_pushes"))
    for r in records:
        if len(r["steps"]) != r["pushes"] + 1:
            raise ValueError(
                f"episode {r['episode']}: {len(r['steps'])} steps for {r['pushes']} pushes "
                "(expected pushes + 1: the initial state and one per push)"
            )
    ids = [sample_id(r) for r in records]
    n_distinct = len(set(ids))
    success = np.array([bool(r["success"]) for r in records])
    success_rate = float(success.mean())
    pushes = np.array([r["pushes"] if r["success"] else max_pushes for r in records], dtype=float)
    avg, half = _mean_ci(pushes[:, None], ids)
    out = {
        "policy_label": records[0]["policy_label"],
        "max_pushes": max_pushes,
        "n_episodes": len(records),
        "n_distinct": n_distinct,
        "successes": int(success.sum()),
        "success_rate": success_rate,
        "success_ci95": list(wilson_interval(success_rate, n_distinct)),
        "avg_pushes": float(avg[0]),
        "avg_pushes_ci95": [
            float(max(0.0, avg[0] - half[0])),
            float(min(max_pushes, avg[0] + half[0])),
        ],
    }
    for name, key in CURVES.items():
        samples = np.stack(
            [carried_forward([s[key] for s in r["steps"]], max_pushes) for r in records]
        )
        out[name] = _curve(samples, ids, CURVE_BOUNDS[name])
    out["final_score_mean"] = out["score"]["mean"][-1]
    if "success_threshold" in records[0]:
        threshold = float(_check_shared(records, "success_threshold"))
        out["success_threshold"] = threshold
        out["sweep"] = threshold_sweep(records, ids, threshold, max_pushes)
    return out


def first_push_above(record: dict, threshold: float) -> int | None:
    """The first push after which M exceeds `threshold` (0: the heap already did), or None."""
    for step in record["steps"]:
        if step["score"] > threshold:
            return int(step["push"])
    return None


def threshold_sweep(
    records: list[dict], ids: list[tuple], success_threshold: float, max_pushes: int
) -> list[dict]:
    """Success rate and average pushes had the episodes stopped at a lower success threshold.

    Exact, not a model: no policy sees the threshold, so an episode's pushes up to the first
    one that lifts M above a lower threshold are the pushes it would have made had it stopped
    there. Thresholds above the run's own are not computable (a success stopped the episode)
    and are left out; the run's own threshold is the last entry and repeats the table's figures.
    """
    rows = []
    for threshold in (*[t for t in SWEEP_THRESHOLDS if t < success_threshold], success_threshold):
        firsts = [first_push_above(r, threshold) for r in records]
        success = np.array([f is not None for f in firsts])
        pushes = np.array([max_pushes if f is None else f for f in firsts], float)
        rate = float(success.mean())
        avg, half = _mean_ci(pushes[:, None], ids)
        rows.append(
            {
                "threshold": float(threshold),
                "success_rate": rate,
                "success_ci95": list(wilson_interval(rate, len(set(ids)))),
                "avg_pushes": float(avg[0]),
                "avg_pushes_ci95": [
                    float(max(0.0, avg[0] - half[0])),
                    float(min(max_pushes, avg[0] + half[0])),
                ],
            }
        )
    return rows


def summarize(records: Iterable[dict]) -> dict:
    """{"cells": {cell: {policy: summarize_cell(...)}}}, cells and policies in the order they
    are first seen (so the table follows the order the benchmark ran them in)."""
    groups: dict[str, dict[str, list[dict]]] = {}
    for r in records:
        groups.setdefault(r["cell"], {}).setdefault(r["policy"], []).append(r)
    return {
        "cells": {
            cell: {policy: summarize_cell(recs) for policy, recs in by_policy.items()}
            for cell, by_policy in groups.items()
        }
    }
