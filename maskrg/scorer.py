"""The segmentation score of Eq. 1: how well a frozen Mask-RG segments a scene.

    M = (sum of J_i over true detections) / n - 0.02 * n_f,    n_f = n - n_true

n is the number of objects dropped into the scene, fixed for an episode: an object pushed out of
view is a false negative, so pushing things away cannot raise the score. A true detection is a
prediction with confidence above the confidence threshold whose mask (made by maskrg.masks)
matches a ground-truth object one-to-one with IoU J above the IoU threshold. The paper ties both
thresholds to one number per condition (0.80 or 0.85); here they are separate settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from common.torch_runtime import resolve_device, resolve_precision
from maskrg.checkpoint import load_model
from maskrg.inference import Prediction, prepare_for_inference
from maskrg.masks import DEFAULT_MASK_RULE, MaskRule, predict_scene
from maskrg.model import set_score_threshold

FALSE_NEGATIVE_PENALTY = 0.02  # Eq. 1


@dataclass(frozen=True)
class SegScore:
    score: float  # M of Eq. 1
    n_objects: int  # n: objects dropped into the scene
    n_true: int  # true detections
    n_false_neg: int  # n - n_true (objects out of view included)
    gt_ids: tuple[int, ...]  # the visible ground-truth instance ids, ascending
    ious: tuple[float, ...]  # per gt_ids entry: IoU of its match, 0.0 when unmatched
    matches: tuple[tuple[int, int], ...]  # (gt instance id, prediction index), one-to-one

    def recall(self) -> float:
        """True detections over all objects (the benchmark's mean recall at the IoU threshold)."""
        return self.n_true / self.n_objects if self.n_objects else 1.0


class ScoredScene(NamedTuple):
    """A scene's score with the prediction it was computed from (the push environment passes
    the prediction on in its `info`, so the masks can be drawn)."""

    score: SegScore
    prediction: Prediction


def mask_iou_matrix(
    masks: np.ndarray, gt_instance_ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """IoU between each predicted mask (N x H x W bool) and each visible ground-truth object of
    an instance-id image (H x W int, 0 = background). Returns (ious N x G, gt ids G).

    On dense masks and an id image, as the push environment renders them; the COCO report's
    `maskrg.matching.rle_iou_matrix` works on the RLEs of a result list instead."""
    gt_ids, labels = np.unique(gt_instance_ids, return_inverse=True)
    labels = labels.reshape(gt_instance_ids.shape)
    if gt_ids.size and gt_ids[0] == 0:
        gt_ids, offset = gt_ids[1:], 1
    else:
        offset = 0
    n_labels = len(gt_ids) + offset
    gt_area = np.bincount(labels.ravel(), minlength=n_labels)[offset:]
    ious = np.zeros((len(masks), len(gt_ids)))
    for k, mask in enumerate(masks):
        inter = np.bincount(labels[mask], minlength=n_labels)[offset:]
        union = mask.sum() + gt_area - inter
        ious[k] = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return ious, gt_ids.astype(np.int64)


def eq1_match(ious: np.ndarray, iou_threshold: float) -> list[tuple[int, int]]:
    """Eq. 1's true detections: (prediction, gt) pairs with IoU > threshold, best pairs first,
    each side used at most once. For thresholds >= 0.5 this is the unique best matching:
    ground-truth masks are disjoint, so a prediction can exceed IoU 0.5 with one object at most.

    By IoU, not by score, on purpose: Eq. 1 scores how well the scene is segmented, whatever the
    confidences above the threshold; the COCO report (maskrg.matching.coco_greedy_assign) ranks
    detections by score, as COCO's AP and AR do."""
    candidates = np.argwhere(ious > iou_threshold)
    order = np.argsort(-ious[candidates[:, 0], candidates[:, 1]], kind="stable")
    used_pred, used_gt, pairs = set(), set(), []
    for p, g in candidates[order]:
        if p not in used_pred and g not in used_gt:
            used_pred.add(int(p))
            used_gt.add(int(g))
            pairs.append((int(p), int(g)))
    return pairs


def segmentation_score(
    pred: Prediction,
    gt_instance_ids: np.ndarray,
    n_objects: int,
    confidence_threshold: float,
    iou_threshold: float,
) -> SegScore:
    """Eq. 1 for one scene. `pred.masks` are already binarised at probability 0.5."""
    keep = pred.scores > confidence_threshold
    masks = pred.masks[keep]
    kept_index = np.flatnonzero(keep)
    ious, gt_ids = mask_iou_matrix(masks, gt_instance_ids)
    if len(gt_ids) > n_objects:
        raise ValueError(
            f"{len(gt_ids)} objects are visible but n_objects is {n_objects}: pass the number of "
            "objects dropped into the scene"
        )
    pairs = eq1_match(ious, iou_threshold)
    per_gt = np.zeros(len(gt_ids))
    for p, g in pairs:
        per_gt[g] = ious[p, g]
    n_true = len(pairs)
    n_false_neg = n_objects - n_true
    score = (
        float(per_gt.sum() / n_objects - FALSE_NEGATIVE_PENALTY * n_false_neg) if n_objects else 0.0
    )
    return SegScore(
        score=score,
        n_objects=n_objects,
        n_true=n_true,
        n_false_neg=n_false_neg,
        gt_ids=tuple(int(i) for i in gt_ids),
        ious=tuple(float(v) for v in per_gt),
        matches=tuple(sorted((int(gt_ids[g]), int(kept_index[p])) for p, g in pairs)),
    )


def set_test_proposals(model: torch.nn.Module, per_level: int, kept: int) -> None:
    """Cut the RPN's inference proposals (per FPN level before NMS, and kept after NMS): with a
    high confidence threshold few survive anyway, and the box head's cost scales with them."""
    model.rpn._pre_nms_top_n["testing"] = int(per_level)
    model.rpn._post_nms_top_n["testing"] = int(kept)


class Scorer:
    """A frozen Mask-RG checkpoint as the reward generator: depth in metres -> SegScore.

    The model's own score threshold is set to the confidence threshold, so detections that could
    never count are dropped before the mask head runs (the main saving on a CPU). Masks are made
    by `mask_rule` (maskrg.masks: probability threshold, disjoint pixels, the cut at the table)."""

    def __init__(
        self,
        checkpoint: Path,
        confidence_threshold: float,
        iou_threshold: float,
        device: str = "auto",
        precision: str = "auto",
        proposals: tuple[int, int] | None = None,
        mask_rule: MaskRule = DEFAULT_MASK_RULE,
    ) -> None:
        self.device = resolve_device(device)
        self.precision = resolve_precision(precision, self.device)
        model, self.preprocessing, self.meta = load_model(Path(checkpoint), self.device)
        self.model = prepare_for_inference(model, self.device)
        set_score_threshold(self.model, confidence_threshold)
        if proposals is not None:
            set_test_proposals(self.model, *proposals)
        self.confidence_threshold = confidence_threshold
        self.iou_threshold = iou_threshold
        # The rule applied: no cut for a checkpoint that records no table depth.
        self.mask_rule = mask_rule.for_checkpoint(self.preprocessing)
        self.last_ms = 0.0

    def predict(self, depth_m: np.ndarray) -> Prediction:
        pred, self.last_ms = predict_scene(
            self.model, self.preprocessing, depth_m, self.device, self.precision, self.mask_rule
        )
        return pred

    def __call__(
        self, depth_m: np.ndarray, gt_instance_ids: np.ndarray, n_objects: int
    ) -> ScoredScene:
        """The push environment's score function: the score and the prediction it came from."""
        return self.score(depth_m, gt_instance_ids, n_objects)

    def score(
        self, depth_m: np.ndarray, gt_instance_ids: np.ndarray, n_objects: int
    ) -> ScoredScene:
        pred = self.predict(depth_m)
        return ScoredScene(
            segmentation_score(
                pred, gt_instance_ids, n_objects, self.confidence_threshold, self.iou_threshold
            ),
            pred,
        )
