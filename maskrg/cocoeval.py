"""COCO evaluation through pycocotools and faster-coco-eval, behind one function.

Both tools mutate what they are given (loadRes adds ids and areas), so every call works on its
own copies. Result entries are split per IoU type first: a segm entry must not carry a bbox,
because loadRes would then take the detection's area from its box, which shifts detections
between the small / medium / large ranges (detectron2 strips it for the same reason).
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

IouType = Literal["segm", "bbox"]
Backend = Literal["pycocotools", "faster-coco-eval"]
BACKENDS: tuple[Backend, ...] = ("pycocotools", "faster-coco-eval")
STAT_NAMES = (
    "AP",
    "AP50",
    "AP75",
    "AP_small",
    "AP_medium",
    "AP_large",
    "AR1",
    "AR10",
    "AR100",
    "AR_small",
    "AR_medium",
    "AR_large",
)
AGREEMENT_TOLERANCE = 1e-3
# faster-coco-eval logs every summary line at INFO; our reports print the numbers themselves.
logging.getLogger("faster_coco_eval").setLevel(logging.WARNING)


@dataclass
class CocoStats:
    iou_type: IouType
    backend: Backend
    stats: dict[str, float]  # the 12 numbers COCOeval.summarize prints (maxDets 100 for AP)
    seconds: float
    # precision[t, r]: interpolated precision at IoU threshold t and recall r (area all, 100 dets)
    precision: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    iou_thresholds: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    recall_thresholds: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))


def results_for(results: list[dict], iou_type: IouType) -> list[dict]:
    """Fresh copies of the entries holding only the field `iou_type` is evaluated on."""
    drop = "bbox" if iou_type == "segm" else "segmentation"
    return [{k: copy.deepcopy(v) for k, v in r.items() if k != drop} for r in results]


def _load(backend: Backend, gt: dict, results: list[dict]):
    if backend == "pycocotools":
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval

        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        return coco_gt, coco_gt.loadRes(results), COCOeval
    from faster_coco_eval import COCO, COCOeval_faster

    coco_gt = COCO(copy.deepcopy(gt))
    return coco_gt, coco_gt.loadRes(results), COCOeval_faster


def evaluate(
    gt: dict, results: list[dict], iou_type: IouType, backend: Backend = "pycocotools"
) -> CocoStats:
    """COCO stats of `results` (entries as maskrg.inference.coco_results makes them) against the
    ground-truth COCO dict `gt`, restricted to gt's images."""
    start = time.perf_counter()
    image_ids = {im["id"] for im in gt["images"]}
    entries = results_for([r for r in results if r["image_id"] in image_ids], iou_type)
    if not entries:
        # No detection at all: both tools refuse an empty result list; every AP and AR is 0.
        return CocoStats(
            iou_type, backend, dict.fromkeys(STAT_NAMES, 0.0), time.perf_counter() - start
        )
    with contextlib.redirect_stdout(io.StringIO()):  # both tools print their progress
        coco_gt, coco_dt, evaluator_cls = _load(backend, gt, entries)
        evaluator = evaluator_cls(coco_gt, coco_dt, iou_type)
        evaluator.params.imgIds = sorted(image_ids)
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    stats = {name: float(v) for name, v in zip(STAT_NAMES, evaluator.stats[:12], strict=True)}
    area_all, max_dets_100 = 0, len(evaluator.params.maxDets) - 1
    precision = np.asarray(evaluator.eval["precision"])[:, :, 0, area_all, max_dets_100]
    return CocoStats(
        iou_type,
        backend,
        stats,
        time.perf_counter() - start,
        precision=precision,
        iou_thresholds=np.asarray(evaluator.params.iouThrs),
        recall_thresholds=np.asarray(evaluator.params.recThrs),
    )


def max_difference(a: CocoStats, b: CocoStats) -> float:
    return max(abs(a.stats[k] - b.stats[k]) for k in STAT_NAMES)
