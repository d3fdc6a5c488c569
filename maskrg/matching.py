"""Per-image evaluation for the `eval-maskrg` report: COCO's greedy matching of detections to
ground truth, the IoU matrix of each image, and each image's recall (which ranks the overlays).

This is COCO's matching, not the one of the segmentation score: COCO evaluation ranks detections
by confidence, so a confident detection takes its object first (`coco_greedy_assign`). The
reward of Eq. 1 (`maskrg.scorer.eq1_match`) has no ranking to reproduce and pairs by IoU alone.
"""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from maskrg.data import DepthCocoDataset

MAX_DETS = 100  # COCO's maxDets: the recall tables see the detections AR100 sees
UNKNOWN = "unknown"  # the object type of an annotation without object_name


@dataclass
class ImageEval:
    """What the recall tables and the overlay ranking need of one image; no masks, so a whole
    split fits in memory."""

    index: int  # in the dataset
    image_id: int
    ious: np.ndarray  # (n_dt, n_gt): detections in decreasing score order, GT in annotation order
    scores: np.ndarray  # (n_dt,)
    object_names: list[str]
    visible_fractions: list[float | None]
    n_objects: int  # objects dropped into the scene (the scene file), occluded ones included

    @property
    def n_gt(self) -> int:
        return self.ious.shape[1]


# ------------------------------------------------------------------------------------ matching


def coco_greedy_assign(
    ious: np.ndarray, scores: np.ndarray, iou_threshold: float, min_score: float
) -> np.ndarray:
    """COCO's greedy one-to-one matching: per GT the index of the detection it is matched to, or
    -1. Detections with score >= min_score, in decreasing score order (ties: earlier first, as
    COCO's mergesort), each take the still-unmatched GT of highest IoU if it is >= iou_threshold.
    A duplicate detection therefore never recalls an object twice.

    Score order on purpose: this reproduces COCO's AR, which ranks detections by confidence;
    Eq. 1's reward (maskrg.scorer.eq1_match) pairs best IoU first instead."""
    ious = np.asarray(ious, dtype=float)
    scores = np.asarray(scores, dtype=float)
    if ious.ndim != 2 or ious.shape[0] != scores.shape[0]:
        raise ValueError(
            f"ious must be (n_dt, n_gt) with n_dt = len(scores); got {ious.shape} and {scores.shape}"
        )
    owner = np.full(ious.shape[1], -1, np.int64)
    if ious.shape[1] == 0:
        return owner
    for d in np.argsort(-scores, kind="mergesort"):
        if scores[d] < min_score:
            break  # sorted: every later detection is below too
        free = np.where(owner < 0, ious[d], -1.0)
        g = int(np.argmax(free))
        if free[g] >= iou_threshold:
            owner[g] = d
    return owner


def coco_greedy_match(
    ious: np.ndarray, scores: np.ndarray, iou_threshold: float, min_score: float
) -> np.ndarray:
    """Per GT whether a detection recalls it (see `coco_greedy_assign`)."""
    return coco_greedy_assign(ious, scores, iou_threshold, min_score) >= 0


# ------------------------------------------------------------------------- per-image evaluation


def results_by_image(results: Sequence[dict]) -> dict[int, list[dict]]:
    """Result entries per image id, by decreasing score, cut to COCO's 100 (a stable sort, as
    COCO's, so equal scores keep their order)."""
    groups: dict[int, list[dict]] = defaultdict(list)
    for entry in results:
        groups[int(entry["image_id"])].append(entry)
    return {i: sorted(g, key=lambda e: -float(e["score"]))[:MAX_DETS] for i, g in groups.items()}


def rle_iou_matrix(dt_rles: list[dict], gt_rles: list[dict]) -> np.ndarray:
    """(n_dt, n_gt) mask IoUs between COCO RLEs, as COCO computes them (the report never holds
    a split's masks). pycocotools returns a bare list when either side is empty."""
    if not dt_rles or not gt_rles:
        return np.zeros((len(dt_rles), len(gt_rles)))
    return np.asarray(mask_utils.iou(dt_rles, gt_rles, [0] * len(gt_rles)), dtype=float)


def scene_object_count(dataset_dir: Path, image: dict) -> int | None:
    """n_objects of the image's scene file; None (the caller falls back to the visible GT count)
    when the file is missing or unreadable."""
    name = image.get("scene_file")
    if not name:
        return None
    try:
        return int(json.loads((Path(dataset_dir) / name).read_text("utf-8"))["n_objects"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def image_evals(
    dataset: DepthCocoDataset, results: Sequence[dict], log: logging.Logger
) -> list[ImageEval]:
    """One ImageEval per dataset image, in dataset order (an image without detections has an
    empty IoU matrix)."""
    groups = results_by_image(results)
    evals, missing_scenes = [], 0
    for index, image in enumerate(dataset.images):
        anns = dataset.annotations[image["id"]]
        dts = groups.get(image["id"], [])
        n_objects = scene_object_count(dataset.root, image)
        if n_objects is None:
            missing_scenes += 1
            n_objects = len(anns)
        evals.append(
            ImageEval(
                index=index,
                image_id=int(image["id"]),
                ious=rle_iou_matrix(
                    [d["segmentation"] for d in dts], [a["segmentation"] for a in anns]
                ),
                scores=np.array([float(d["score"]) for d in dts]),
                object_names=[str(a.get("object_name", UNKNOWN)) for a in anns],
                visible_fractions=[a.get("visible_fraction") for a in anns],
                n_objects=n_objects,
            )
        )
    if missing_scenes:
        log.warning(
            "%d of %d images have no readable scene file: their objects-per-scene count is the "
            "number of visible ground-truth objects instead",
            missing_scenes,
            len(evals),
        )
    return evals


# ------------------------------------------------------------------------ per-image ranking


def ranking_iou(recall_ious: Sequence[float]) -> float:
    """The IoU the scenes are ranked at: the middle of the recall IoUs (0.75 for .5/.75/.85),
    strict enough to separate good masks from merely overlapping ones."""
    ordered = sorted(recall_ious)
    return ordered[len(ordered) // 2]


def image_quality(e: ImageEval, iou: float, min_score: float) -> dict:
    """Recall of one image at `iou` and the mean IoU of its matched GTs (the ranking's tie-break);
    recall is None for an image without GT (it is left out of the ranking)."""
    owner = coco_greedy_assign(e.ious, e.scores, iou, min_score)
    matched = np.flatnonzero(owner >= 0)
    mean_iou = float(e.ious[owner[matched], matched].mean()) if matched.size else 0.0
    recall = float(matched.size / e.n_gt) if e.n_gt else None
    return {"image_id": e.image_id, "n_gt": e.n_gt, "recall": recall, "mean_iou": mean_iou}
