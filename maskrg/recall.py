"""The recall tables of the `eval-maskrg` report: recall overall, by object type, by visible
fraction and by objects per scene, each at the configured IoUs (COCO's greedy matching)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from typing import Any

import numpy as np

from maskrg.matching import UNKNOWN, ImageEval, coco_greedy_match

VISIBLE_BUCKETS = ((0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0))


def iou_key(iou: float) -> str:
    """'0.5', '0.75', ...: the IoU as the recall dicts and report columns name it."""
    return f"{iou:g}"


def visible_bucket(fraction: float | None) -> str:
    """The visible-fraction bucket label; None or NaN is 'unknown' (the object's unoccluded area
    was not known to datagen). Fractions outside [0, 1] are clipped into the end buckets."""
    if fraction is None or math.isnan(fraction):
        return UNKNOWN
    for lo, hi in VISIBLE_BUCKETS[:-1]:
        if fraction < hi:
            return f"[{lo:.1f}, {hi:.1f})"
    lo, hi = VISIBLE_BUCKETS[-1]
    return f"[{lo:.1f}, {hi:.1f}]"


def gt_hits(evals: Sequence[ImageEval], ious: Sequence[float], min_score: float) -> np.ndarray:
    """(total GT, len(ious)) bool: whether each GT of the split is recalled at each IoU."""
    columns = [
        np.concatenate(
            [coco_greedy_match(e.ious, e.scores, t, min_score) for e in evals]
            or [np.zeros(0, bool)]
        )
        for t in ious
    ]
    return np.stack(columns, axis=1)


def recall_row(key: Hashable, hits: np.ndarray, ious: Sequence[float]) -> dict:
    """One table row; recall is None (n/a) where the row has no GT."""
    n = int(hits.shape[0])
    recall = {iou_key(t): (float(hits[:, k].mean()) if n else None) for k, t in enumerate(ious)}
    return {"key": key, "n_gt": n, "recall": recall}


def grouped_rows(
    keys: Sequence[Hashable],
    hits: np.ndarray,
    ious: Sequence[float],
    always: Sequence[Hashable] = (),
    order: Callable[[Hashable], Any] | None = None,
) -> list[dict]:
    """Rows per distinct key (plus the `always` keys, empty or not), sorted by `order`."""
    members: dict[Hashable, list[int]] = {k: [] for k in always}
    for i, key in enumerate(keys):
        members.setdefault(key, []).append(i)
    ordered = sorted(members, key=order) if order else sorted(members)
    return [recall_row(k, hits[members[k]], ious) for k in ordered]


def recall_tables(
    evals: Sequence[ImageEval], ious: Sequence[float], min_score: float
) -> dict[str, Any]:
    """Recall overall, by object type, by visible fraction and by objects per scene."""
    hits = gt_hits(evals, ious, min_score)
    types = [name for e in evals for name in e.object_names]
    buckets = [visible_bucket(v) for e in evals for v in e.visible_fractions]
    counts = [e.n_objects for e in evals for _ in range(e.n_gt)]
    bucket_labels = [visible_bucket(lo) for lo, _ in VISIBLE_BUCKETS]
    bucket_rank = {label: k for k, label in enumerate([*bucket_labels, UNKNOWN])}
    return {
        "overall": recall_row("all", hits, ious),
        "by_type": grouped_rows(types, hits, ious),
        "by_visible_fraction": grouped_rows(
            buckets, hits, ious, bucket_labels, bucket_rank.__getitem__
        ),
        "by_objects_per_scene": grouped_rows(counts, hits, ious),
    }
