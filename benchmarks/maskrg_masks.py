"""How a trained Mask-RG's masks are made from its mask probabilities (maskrg.masks): the probability
threshold and what happens where several detections claim a pixel, on one checkpoint.

    .venv/bin/python benchmarks/maskrg_masks.py --checkpoint CKPT --dataset DIR
        [--splits val test] [--rule 0.5] [--rule 0.25:disjoint ...] [--max-images N]
        [--out benchmarks/results/maskrg_masks.json]

A rule is `THRESHOLD` (a pixel belongs to every detection whose mask probability exceeds it; 0.5
is Mask R-CNN's) or `THRESHOLD:disjoint` (the same, then each pixel claimed by several detections
with score >= 0.5 stays with the one of highest score times probability: ground-truth masks
never overlap). Every rule's masks are then cut at the table as the toolkit cuts them. The
toolkit's rule (maskrg.masks.MASK_PROBABILITY, disjoint) was chosen on val with this script;
report a rule on test.

Per split and rule: segm AP and AP75 (pycocotools), recall at IoU 0.85 overall and for objects
more than 80 % visible, mean M of Eq. 1 over the split's scenes at Condition 1 and 2 thresholds
(n = the scene's visible objects), and the rule's extra time per scene. Nothing is asserted.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# `maskrg` package: drop that entry before importing the toolkit.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import logging
import time

import numpy as np
import torch

from common.machine import machine
from common.torch_runtime import autocast, resolve_device, resolve_precision, set_threads
from maskrg.ceiling import label_image
from maskrg.checkpoint import load_model
from maskrg.data import DepthCocoDataset
from maskrg.eval_coco import REFERENCE_BACKEND
from maskrg.eval_config import CONDITIONS, MaskRGEvalConfig
from maskrg.evaluate import compute_metrics
from maskrg.inference import Prediction, coco_results, prepare_for_inference
from maskrg.masks import (
    DISJOINT_MIN_SCORE,
    FOREGROUND_MIN_HEIGHT_M,
    MaskRule,
    binarise,
    keep_above_table,
)
from maskrg.model import set_score_threshold
from maskrg.recall import iou_key, visible_bucket
from maskrg.scorer import segmentation_score
from pipelines.cache import write_json_atomic

LOG = logging.getLogger("maskrg_masks")


def parse_rule(text: str) -> MaskRule:
    """'0.25:disjoint' -> MaskRule(0.25, disjoint=True); '0.5' -> MaskRule(0.5, disjoint=False)."""
    value, _, mode = text.partition(":")
    if mode not in ("", "disjoint"):
        raise SystemExit(
            f"rule '{text}': write THRESHOLD or THRESHOLD:disjoint, e.g. 0.25:disjoint"
        )
    return MaskRule(float(value), mode == "disjoint", FOREGROUND_MIN_HEIGHT_M)


def rule_name(rule: MaskRule) -> str:
    return f"{rule.probability:g}{':disjoint' if rule.disjoint else ''}"


def measure_split(model, preprocessing, dataset, rules, args, device, precision) -> dict:
    names = [rule_name(r) for r in rules]
    results = {name: [] for name in names}
    scene_m = {name: {c: [] for c in (1, 2)} for name in names}
    rule_ms = {name: [] for name in names}
    for index in range(len(dataset)):
        depth = dataset.depth_m(index)
        with torch.inference_mode(), autocast(device, precision):
            (out,) = model([preprocessing.to_tensor(depth).to(device)])
        order = torch.argsort(out["scores"].float(), descending=True)
        scores = out["scores"][order].float()
        scores_np = scores.cpu().numpy()
        boxes = out["boxes"][order].float().cpu().numpy()
        probs = out["masks"][order, 0].float()
        gt = dataset.masks(index)
        ids = label_image(gt)
        for rule, name in zip(rules, names, strict=True):
            start = time.perf_counter()
            masks = binarise(probs, scores, rule).cpu().numpy()
            pred = Prediction(scores_np, boxes, masks)
            pred = keep_above_table(pred, depth, preprocessing.table_depth_m, rule.min_height_m)
            rule_ms[name].append((time.perf_counter() - start) * 1000.0)
            results[name].extend(coco_results(dataset.images[index]["id"], pred))
            for c in (1, 2):
                threshold = CONDITIONS[c][0]
                m = segmentation_score(pred, ids, len(gt), threshold, threshold).score
                scene_m[name][c].append(m)
        if (index + 1) % 20 == 0:
            LOG.info("%s: %d/%d scenes", dataset.split, index + 1, len(dataset))
    cfg = MaskRGEvalConfig(split=dataset.split)
    k85, top = iou_key(0.85), visible_bucket(0.8)
    rows = {}
    for name in names:
        metrics, _, _ = compute_metrics(dataset, results[name], cfg, LOG)
        segm = metrics["coco"]["segm"][REFERENCE_BACKEND]
        recall = metrics["recall"]
        visible = next(r for r in recall["by_visible_fraction"] if r["key"] == top)
        rows[name] = {
            "segm_AP": segm["AP"],
            "segm_AP75": segm["AP75"],
            "recall_at_85": recall["overall"]["recall"][k85],
            "recall_at_85_over_80pct_visible": visible["recall"][k85],
            "mean_M_condition_1": float(np.mean(scene_m[name][1])),
            "mean_M_condition_2": float(np.mean(scene_m[name][2])),
            "rule_ms_median": float(np.median(rule_ms[name])),
        }
        LOG.info("%s %s: %s", dataset.split, name, rows[name])
    return {"n_images": len(dataset), "rules": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--dataset", type=Path, required=True, help="a datagen dataset folder")
    parser.add_argument("--splits", nargs="+", default=["val", "test"])
    parser.add_argument("--rule", action="append", type=parse_rule, dest="rules")
    parser.add_argument(
        "--score-threshold",
        type=float,
        default=MaskRGEvalConfig().score_threshold,
        help="the model's own score threshold (default: the report's; the scorer uses its "
        "confidence threshold, e.g. 0.8, which leaves fewer detections for the rule)",
    )
    parser.add_argument("--max-images", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/maskrg_masks.json"))
    args = parser.parse_args()
    rules = args.rules or [parse_rule("0.5"), parse_rule("0.25:disjoint")]
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    device = resolve_device("auto")
    precision = resolve_precision("auto", device)
    set_threads(0)
    model, preprocessing, meta = load_model(args.checkpoint, device)
    model = prepare_for_inference(model, device)
    score_threshold = args.score_threshold
    set_score_threshold(model, score_threshold)
    report = {
        "what": "mask probability threshold and overlap rule on one checkpoint, masks cut at the "
        "table; M of Eq. 1 with n = visible objects",
        "checkpoint": str(args.checkpoint),
        "checkpoint_meta": {
            k: meta.get(k) for k in ("epoch", "iteration", "best", "precision", "dataset")
        },
        "dataset": str(args.dataset),
        "precision": precision,
        "score_threshold": score_threshold,
        "compete_min_score": DISJOINT_MIN_SCORE,
        "machine": machine(),
        "splits": {},
    }
    for split in args.splits:
        dataset = DepthCocoDataset(args.dataset, split, preprocessing, max_images=args.max_images)
        report["splits"][split] = measure_split(
            model, preprocessing, dataset, rules, args, device, precision
        )
        write_json_atomic(args.out, report)
    print(args.out)


if __name__ == "__main__":
    main()
