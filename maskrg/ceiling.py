"""The M ceiling: the scorer's Eq. 1 score on singulated layouts (the `layouts` stage).

A push can at best leave a heap's objects lying apart. On such layouts the scorer's M is the
highest score any policy can reach with it, so a condition whose success threshold lies above
it cannot be won by pushing. A heap's objects are spread over several layouts (they do not fit
the workspace apart); its M is Eq. 1 over all of them: the IoUs of its true detections summed
over its layouts, over its object count, minus 0.02 per object missed in any. Per condition
(confidence and IoU threshold, success threshold): mean and least M over the heaps, the share
of heaps above 0.85, 0.90 and the success threshold, and, per object type, how often an object
lying alone was not a true detection.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.layouts_format import HEAPS_FILE, LAYOUT_SPLIT
from maskrg.data import DepthCocoDataset, Preprocessing
from maskrg.inference import Prediction
from maskrg.masks import MaskRule, predict_scene
from maskrg.matching import scene_object_count
from maskrg.scorer import FALSE_NEGATIVE_PENALTY, segmentation_score

SHARE_THRESHOLDS = (0.85, 0.90)


def heap_of_layouts(dataset: DepthCocoDataset) -> list[tuple[int, int]]:
    """(heap, objects in the heap) per image; without a heaps file every image is a heap."""
    path = Path(dataset.root) / HEAPS_FILE
    if not path.is_file():
        return [
            (
                index,
                scene_object_count(dataset.root, image) or len(dataset.annotations[image["id"]]),
            )
            for index, image in enumerate(dataset.images)
        ]
    by_scene = {e["scene_index"]: e for e in json.loads(path.read_text("utf-8"))["layouts"]}
    return [
        (by_scene[im["scene_index"]]["heap"], by_scene[im["scene_index"]]["heap_objects"])
        for im in dataset.images
    ]


def label_image(masks: np.ndarray) -> np.ndarray:
    """Instance ids (k + 1 for mask k, 0 = background) from disjoint N x H x W masks."""
    labels = np.zeros(masks.shape[1:], np.int32)
    for k, mask in enumerate(masks):
        labels[mask.astype(bool)] = k + 1
    return labels


def condition_name(threshold: float, success: float) -> str:
    return f"mask/confidence {threshold:.2f}, success {success:.2f}"


def ceiling_of_predictions(
    dataset: DepthCocoDataset,
    predictions: Sequence[Prediction],
    conditions: Sequence[tuple[float, float]],
) -> dict[str, Any]:
    """The ceiling section from one prediction per layout (made at a confidence below every
    condition's threshold: segmentation_score applies each threshold itself)."""
    heap_of = heap_of_layouts(dataset)
    layouts = []
    for index, pred in enumerate(predictions):
        image = dataset.images[index]
        anns = dataset.annotations[image["id"]]
        n_here = scene_object_count(dataset.root, image) or len(anns)
        layouts.append((label_image(dataset.masks(index)), n_here, anns, pred))
    heap_sizes = dict(heap_of)
    section: dict[str, Any] = {
        "heaps": len(heap_sizes),
        "layouts": len(layouts),
        "objects": int(sum(heap_sizes.values())),
        "conditions": [],
    }
    for threshold, success in conditions:
        iou_sum = dict.fromkeys(heap_sizes, 0.0)
        found_in_heap = dict.fromkeys(heap_sizes, 0)
        missed: dict[str, int] = {}
        seen: dict[str, int] = {}
        for (heap, _), (labels, n_here, anns, pred) in zip(heap_of, layouts, strict=True):
            s = segmentation_score(pred, labels, n_here, threshold, threshold)
            iou_sum[heap] += float(sum(s.ious))
            found_in_heap[heap] += s.n_true
            found = {gt for gt, _ in s.matches}
            for k, ann in enumerate(anns):  # label k + 1 is annotation k
                name = ann.get("object_name", "object")
                seen[name] = seen.get(name, 0) + 1
                missed[name] = missed.get(name, 0) + int(k + 1 not in found)
        # Eq. 1 per heap: an object out of view or missed in its layout is a false negative.
        m = np.array(
            [
                iou_sum[h] / n - FALSE_NEGATIVE_PENALTY * (n - found_in_heap[h])
                for h, n in heap_sizes.items()
            ]
        )
        section["conditions"].append(
            {
                "name": condition_name(threshold, success),
                "threshold": threshold,
                "success": success,
                "mean_M": round(float(m.mean()), 4),
                "min_M": round(float(m.min()), 4),
                "share_above": {
                    f"{t:.2f}": round(float((m > t).mean()), 4) for t in SHARE_THRESHOLDS
                },
                "share_above_success": round(float((m > success).mean()), 4),
                "missed_by_type": {
                    name: {"missed": missed[name], "objects": seen[name]}
                    for name in sorted(seen, key=lambda k: (-missed[k] / seen[k], k))
                },
            }
        )
    return section


def measure_ceiling(
    model: torch.nn.Module,
    preprocessing: Preprocessing,
    layouts_dir: Path,
    conditions: Sequence[tuple[float, float]],
    device: torch.device,
    precision: str,
    log: logging.Logger,
    rule: MaskRule,
) -> dict[str, Any]:
    """Predict every layout of a layouts dataset folder (masks made by `rule`, as the scorer makes
    them), then score it per condition. The model's score threshold must be at or below the
    lowest condition threshold."""
    dataset = DepthCocoDataset(layouts_dir, LAYOUT_SPLIT, preprocessing)
    predictions = [
        predict_scene(model, preprocessing, dataset.depth_m(i), device, precision, rule)[0]
        for i in range(len(dataset))
    ]
    section = ceiling_of_predictions(dataset, predictions, conditions)
    section["dataset"] = {"path": str(Path(layouts_dir).resolve()), "name": dataset.name}
    for c in section["conditions"]:
        log.info(
            "M ceiling (%s): mean %.3f, %.0f%% of %d heaps above the success threshold",
            c["name"],
            c["mean_M"],
            100 * c["share_above_success"],
            section["heaps"],
        )
    return section
