"""The `eval-maskrg` report: COCO stats of a checkpoint on one split, with both COCO tools, recall
tables broken down the way the heaps vary, precision-recall curves, timing, and overlays of the
best and worst scenes.

Files written into the output folder:
    report.md           the human summary (every section links the figures it discusses)
    metrics.json        every number of the report, machine-readable (written atomically)
    predictions.json    the COCO result list (segm RLE and bbox in each entry)
    pr_curve.png        precision against recall, segm and bbox
    recall_by_type.png  recall per object type at each IoU of the recall tables
    overlays/           best_<rank>_img<id>.png and worst_<rank>_img<id>.png

The metrics are computed from the result list alone (`evaluate_predictions`), so the report of a
model and the report of hand-made predictions (the tests feed the ground truth) share one path.
Masks are never held for the whole split: per image only the IoU matrix between detections and
ground truth and the scores are kept; the overlays decode the few images they draw from the RLEs.

This module runs the model and puts the parts together; each part has its module:
    maskrg.matching      COCO's greedy matching and the per-image evaluation
    maskrg.recall        the recall tables
    maskrg.eval_coco     COCO stats with both tools and their agreement
    maskrg.eval_figures  the precision-recall and recall figures and the overlays
    maskrg.eval_report   report.md
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.files import write_text_atomic
from common.torch_runtime import resolve_device, resolve_precision, set_threads
from maskrg.ceiling import measure_ceiling
from maskrg.checkpoint import load_model
from maskrg.data import DepthCocoDataset
from maskrg.eval_coco import (
    REFERENCE_BACKEND,
    StatsByTool,
    agreement,
    coco_gt,
    coco_section,
    coco_stats,
)
from maskrg.eval_config import MaskRGEvalConfig
from maskrg.eval_figures import draw_overlays, plot_pr_curves, plot_recall_by_type
from maskrg.eval_report import build_report, fmt_stat
from maskrg.inference import coco_results, prepare_for_inference
from maskrg.masks import MaskRule, predict_scene
from maskrg.matching import ImageEval, image_evals, image_quality, ranking_iou
from maskrg.model import set_score_threshold
from maskrg.recall import iou_key, recall_tables

# ------------------------------------------------------------------------ inference, timing


def timing_summary(times_ms: Sequence[float]) -> dict[str, Any]:
    """Mean, median, p95 and max per image. The first image is a warm-up (lazy allocations, kernel
    selection) and is left out whenever there is another one to measure."""
    kept = list(times_ms[1:]) if len(times_ms) > 1 else list(times_ms)
    summary: dict[str, Any] = {
        "n": len(kept),
        "warmup_ms": float(times_ms[0]) if len(times_ms) > 1 else None,
    }
    if not kept:
        return {**summary, "mean": None, "median": None, "p95": None, "max": None}
    a = np.asarray(kept, dtype=float)
    return {
        **summary,
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def run_inference(
    model: torch.nn.Module,
    dataset: DepthCocoDataset,
    device: torch.device,
    precision: str,
    log: logging.Logger,
    rule: MaskRule,
) -> tuple[list[dict], list[float]]:
    """COCO results of the model on every image, one image at a time (the latency a scorer sees),
    masks made by `rule` as the scorer makes them (maskrg.masks), and each image's wall time in
    ms."""
    results: list[dict] = []
    times: list[float] = []
    step = max(1, len(dataset) // 10)
    for index in range(len(dataset)):
        depth = dataset.depth_m(index)
        pred, ms = predict_scene(model, dataset.preprocessing, depth, device, precision, rule)
        results.extend(coco_results(dataset.images[index]["id"], pred))
        times.append(ms)
        if (index + 1) % step == 0 or index + 1 == len(dataset):
            log.info("predicted %d/%d images (last %.1f ms)", index + 1, len(dataset), ms)
    return results, times


# ------------------------------------------------------------------------------- the report


def _checkpoint_meta(meta: dict | None) -> dict | None:
    if meta is None:
        return None
    keys = ("epoch", "iteration", "best", "model_config")
    return {**{k: meta.get(k) for k in keys}, "trained_on": meta.get("dataset")}


def compute_metrics(
    dataset: DepthCocoDataset,
    results: list[dict],
    cfg: MaskRGEvalConfig,
    log: logging.Logger,
    inference: dict | None = None,
    checkpoint: Path | None = None,
    checkpoint_meta: dict | None = None,
) -> tuple[dict, StatsByTool, list[ImageEval]]:
    """The metrics dict, plus the raw COCO stats (their precision arrays feed the PR curve) and the
    per-image evaluations (the overlays need them)."""
    stats = coco_stats(coco_gt(dataset), results)
    agree = agreement(stats)
    if not agree["agree"]:
        log.warning(
            "pycocotools and faster-coco-eval disagree: max stat difference segm %.2e, bbox %.2e "
            "(tolerance %g); the report says so",
            agree["segm"],
            agree["bbox"],
            agree["tolerance"],
        )
    evals = image_evals(dataset, results, log)
    t = ranking_iou(cfg.recall_ious)
    metrics = {
        "checkpoint": str(checkpoint) if checkpoint is not None else None,
        "dataset": {"path": str(Path(dataset.root).resolve()), "name": dataset.name},
        "split": dataset.split,
        "n_images": len(dataset),
        "n_gt": sum(e.n_gt for e in evals),
        "settings": asdict(cfg),
        "coco": coco_section(stats),
        "agreement": agree,
        "recall": recall_tables(evals, cfg.recall_ious, cfg.recall_confidence),
        "inference_ms": inference,
        "ranking_iou": t,
        "per_image": [image_quality(e, t, cfg.recall_confidence) for e in evals],
        "checkpoint_meta": _checkpoint_meta(checkpoint_meta),
    }
    return metrics, stats, evals


def evaluate_predictions(
    dataset: DepthCocoDataset,
    results: list[dict],
    out_dir: Path,
    cfg: MaskRGEvalConfig,
    log: logging.Logger,
    inference: dict | None = None,
    checkpoint: Path | None = None,
    checkpoint_meta: dict | None = None,
    ceiling: dict | None = None,
) -> dict:
    """Every output file from already-made COCO results on `dataset` (entries as
    maskrg.inference.coco_results makes them); returns the metrics dict. `inference` is the
    timing block (None: not measured), `checkpoint_meta` load_model's meta (None: no model),
    `ceiling` the M ceiling section (maskrg.ceiling; None: no layouts)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics, stats, evals = compute_metrics(
        dataset, results, cfg, log, inference, checkpoint, checkpoint_meta
    )
    metrics["m_ceiling"] = ceiling
    write_text_atomic(out_dir / "predictions.json", json.dumps(results))
    ref = REFERENCE_BACKEND
    plot_pr_curves(stats["segm"][ref], stats["bbox"][ref], out_dir / "pr_curve.png")
    plot_recall_by_type(
        metrics["recall"]["by_type"], cfg.recall_ious, out_dir / "recall_by_type.png"
    )
    overlays = draw_overlays(dataset, evals, results, metrics["per_image"], cfg, out_dir)
    write_text_atomic(out_dir / "metrics.json", json.dumps(metrics, indent=2))
    write_text_atomic(out_dir / "report.md", build_report(metrics, overlays))
    log.info(
        "%s %s: segm AP %.3f, bbox AP %.3f, recall@%s %s -> %s",
        dataset.name,
        dataset.split,
        metrics["coco"]["segm"][ref]["AP"],
        metrics["coco"]["bbox"][ref]["AP"],
        iou_key(metrics["ranking_iou"]),
        fmt_stat(metrics["recall"]["overall"]["recall"][iou_key(metrics["ranking_iou"])]),
        out_dir,
    )
    return metrics


def evaluate_checkpoint(
    checkpoint: Path,
    dataset_dir: Path,
    out_dir: Path,
    cfg: MaskRGEvalConfig,
    log: logging.Logger,
    layouts_dir: Path | None = None,
) -> dict:
    """Predict cfg.split of the dataset folder with the checkpoint's model, then write the report
    (see evaluate_predictions); with a `layouts_dir` (a layouts stage's dataset folder) the
    report adds the M ceiling. Returns the metrics dict."""
    device = resolve_device(cfg.device)
    precision = resolve_precision(cfg.precision, device)
    set_threads(cfg.threads)
    model, preprocessing, meta = load_model(Path(checkpoint), device)
    model = prepare_for_inference(model, device)
    set_score_threshold(model, cfg.score_threshold)
    dataset = DepthCocoDataset(dataset_dir, cfg.split, preprocessing, max_images=cfg.max_images)
    log.info(
        "evaluating %s on %s (%s, %d images) on %s, %s",
        checkpoint,
        dataset.name,
        cfg.split,
        len(dataset),
        device,
        precision,
    )
    rule = cfg.mask_rule.for_checkpoint(preprocessing)
    if rule.min_height_m != cfg.foreground_min_height_m:
        log.warning(
            "%s records no table depth: its masks are not cut (maskrg_eval.foreground_min_height_m"
            " is ignored)",
            checkpoint,
        )
    results, times = run_inference(model, dataset, device, precision, log, rule)
    ceiling = None
    if layouts_dir is not None:
        conditions = cfg.ceiling_conditions
        ceiling = measure_ceiling(
            model, preprocessing, layouts_dir, conditions, device, precision, log, rule
        )
    del model
    inference = {
        **timing_summary(times),
        "device": str(device),
        "precision": precision,
        "threads": torch.get_num_threads(),
        "score_threshold": cfg.score_threshold,
        "foreground_min_height_m": rule.min_height_m,
        "mask_probability": rule.probability,
        "disjoint_masks": rule.disjoint,
    }
    return evaluate_predictions(
        dataset, results, out_dir, cfg, log, inference, Path(checkpoint), meta, ceiling
    )
