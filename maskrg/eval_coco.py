"""The COCO part of the `eval-maskrg` report: segm and bbox stats with both COCO tools and
whether they agree.

Apart from `maskrg.cocoeval` (the one-tool core, which training's validation runs too) so that an
edit to the report does not change what train-maskrg is fingerprinted with.
"""

from __future__ import annotations

import json
from typing import Any

from maskrg import cocoeval
from maskrg.data import DepthCocoDataset

IOU_TYPES: tuple[cocoeval.IouType, ...] = ("segm", "bbox")
REFERENCE_BACKEND: cocoeval.Backend = "pycocotools"  # the numbers the summary quotes

StatsByTool = dict[str, dict[str, cocoeval.CocoStats]]  # stats[iou_type][backend]


def coco_gt(dataset: DepthCocoDataset) -> dict:
    """The split's COCO dict restricted to the dataset's (possibly max_images-cut) images."""
    gt = json.loads(dataset.annotation_file.read_text("utf-8"))
    keep = {im["id"] for im in dataset.images}
    gt["images"] = list(dataset.images)
    gt["annotations"] = [a for a in gt["annotations"] if a["image_id"] in keep]
    return gt


def coco_stats(gt: dict, results: list[dict]) -> StatsByTool:
    """stats[iou_type][backend] for segm and bbox with both tools."""
    return {
        iou_type: {b: cocoeval.evaluate(gt, results, iou_type, b) for b in cocoeval.BACKENDS}
        for iou_type in IOU_TYPES
    }


def agreement(stats: StatsByTool) -> dict[str, Any]:
    """Largest stat difference between the two tools per IoU type; they agree within the
    tolerance or the report says they do not."""
    a, b = cocoeval.BACKENDS
    out: dict[str, Any] = {t: cocoeval.max_difference(stats[t][a], stats[t][b]) for t in IOU_TYPES}
    out["tolerance"] = cocoeval.AGREEMENT_TOLERANCE
    out["agree"] = all(out[t] <= cocoeval.AGREEMENT_TOLERANCE for t in IOU_TYPES)
    return out


def coco_section(stats: StatsByTool) -> dict[str, Any]:
    """The metrics.json `coco` block: per IoU type each tool's 12 stats and its seconds."""
    return {
        t: {
            **{b: dict(s.stats) for b, s in by_backend.items()},
            "seconds": {b: s.seconds for b, s in by_backend.items()},
        }
        for t, by_backend in stats.items()
    }
