"""The figures of the `eval-maskrg` report: precision-recall curves, recall by object type, and
the overlays of the best and worst scenes (drawn with `maskrg.overlay`, which the push benchmark
shares)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.patches import Patch
from pycocotools import mask as mask_utils

from common.figures import save_figure, subplots
from maskrg import cocoeval
from maskrg.data import DepthCocoDataset
from maskrg.eval_config import MaskRGEvalConfig
from maskrg.matching import ImageEval, coco_greedy_assign, ranking_iou, results_by_image
from maskrg.overlay import FALSE_POSITIVE_SCORE, MATCH_COLOURS, overlay_rgb
from maskrg.recall import iou_key

OVERLAY_IOU = 0.5  # the paper's figures: an object is found when a detection covers it at IoU .5
PR_SEGM_IOUS = (0.5, 0.75, 0.85)

# ------------------------------------------------------------------------------------- curves


def _pr_line(s: cocoeval.CocoStats, iou: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(recall, precision) at one IoU threshold, or averaged over all of them (iou None); points
    where COCO leaves precision undefined (-1) are skipped."""
    if s.precision.size == 0:
        return None
    if iou is None:
        valid = s.precision >= 0
        count = valid.sum(axis=0)
        precision = np.where(valid, s.precision, 0.0).sum(axis=0) / np.maximum(count, 1)
        keep = count > 0
    else:
        rows = np.flatnonzero(np.isclose(s.iou_thresholds, iou))
        if not rows.size:
            return None
        precision = s.precision[rows[0]]
        keep = precision >= 0
    if not keep.any():
        return None
    return s.recall_thresholds[keep], precision[keep]


def plot_pr_curves(segm: cocoeval.CocoStats, bbox: cocoeval.CocoStats, path: Path) -> None:
    """pr_curve.png: segm at the PR_SEGM_IOUS and averaged over IoU .5:.95, bbox averaged."""
    fig, ax = subplots(figsize=(6, 5))
    lines = [(segm, t, f"segm IoU {t:g}", "-") for t in PR_SEGM_IOUS]
    lines += [(segm, None, "segm IoU .5:.95", "-"), (bbox, None, "bbox IoU .5:.95", "--")]
    drawn = 0
    for stats, iou, label, style in lines:
        line = _pr_line(stats, iou)
        if line is not None:
            ax.plot(*line, style, lw=2 if iou is None else 1.2, label=label)
            drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, "no detections: precision undefined", ha="center", va="center")
    ax.set(
        xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title="precision-recall"
    )
    if drawn:
        ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_recall_by_type(rows: Sequence[dict], ious: Sequence[float], path: Path) -> None:
    """recall_by_type.png: one bar per object type and IoU (rows as recall_tables' by_type)."""
    fig, ax = subplots(figsize=(max(5.0, 0.9 * len(rows) + 2), 4))
    x = np.arange(len(rows))
    width = 0.8 / len(ious)
    for k, t in enumerate(ious):
        heights = [r["recall"][iou_key(t)] or 0.0 for r in rows]
        ax.bar(x + (k - (len(ious) - 1) / 2) * width, heights, width, label=f"IoU {t:g}")
    ax.set_xticks(x, [f"{r['key']}\n(n={r['n_gt']})" for r in rows], fontsize=8)
    if not rows:
        ax.text(0.5, 0.5, "no ground truth", ha="center", va="center", transform=ax.transAxes)
    ax.set(ylabel="recall", ylim=(0, 1.05), title="recall by object type")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    save_figure(fig, path)


# ----------------------------------------------------------------------------------- overlays


def pick_overlays(per_image: Sequence[dict], k: int) -> tuple[list[int], list[int]]:
    """Positions (in per_image) of the k best and k worst images by (recall, mean IoU). The worst
    are taken from the images not already among the best, so a small split draws no scene twice."""
    ranked = sorted(
        (i for i, q in enumerate(per_image) if q["recall"] is not None),
        key=lambda i: (per_image[i]["recall"], per_image[i]["mean_iou"]),
        reverse=True,
    )
    best = ranked[:k]
    worst = [i for i in reversed(ranked) if i not in best][:k]
    return best, worst


def draw_overlay(
    dataset: DepthCocoDataset,
    e: ImageEval,
    dts: list[dict],
    quality: dict,
    title: str,
    min_score: float,
    path: Path,
) -> None:
    """One overlay PNG; the masks are decoded from this image's RLEs only."""
    image = dataset.images[e.index]
    shape = (len(dts), image["height"], image["width"])
    dt_masks = (
        np.transpose(mask_utils.decode([d["segmentation"] for d in dts]), (2, 0, 1)).astype(bool)
        if dts
        else np.zeros(shape, bool)
    )
    owner = coco_greedy_assign(e.ious, e.scores, OVERLAY_IOU, min_score)
    rgb = overlay_rgb(dataset.depth_m(e.index), dataset.masks(e.index), dt_masks, owner, e.scores)
    n_tp = int((owner >= 0).sum())
    unmatched = np.setdiff1d(np.arange(len(dts)), owner[owner >= 0])
    n_fp = int((e.scores[unmatched] >= FALSE_POSITIVE_SCORE).sum())
    fig, ax = subplots(figsize=(6, 6.4))
    ax.imshow(rgb, interpolation="nearest")
    ax.set_axis_off()
    ax.set_title(
        f"{title}: image {e.image_id}, recall {quality['recall']:.2f} (mean IoU {quality['mean_iou']:.2f})\n"
        f"at IoU {OVERLAY_IOU:g}: {e.n_gt} objects, {n_tp} found, {e.n_gt - n_tp} missed, "
        f"{n_fp} false positives",
        fontsize=9,
    )
    ax.legend(
        handles=[
            Patch(color=MATCH_COLOURS[0], alpha=0.7, label="matched detection"),
            Patch(color=(0.9, 0.05, 0.05), label="missed object"),
            Patch(
                edgecolor=(1.0, 0.9, 0.0),
                facecolor="none",
                label=f"false positive (score >= {FALSE_POSITIVE_SCORE:g})",
            ),
        ],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.01),
        ncol=3,
        fontsize=7,
        frameon=False,
    )
    save_figure(fig, path)


def draw_overlays(
    dataset: DepthCocoDataset,
    evals: Sequence[ImageEval],
    results: Sequence[dict],
    per_image: Sequence[dict],
    cfg: MaskRGEvalConfig,
    out_dir: Path,
) -> dict[str, list[dict]]:
    """best_* and worst_* overlays (stale ones from an earlier run are removed first); returns
    per kind the drawn images with their file names, relative to out_dir."""
    folder = out_dir / "overlays"
    folder.mkdir(parents=True, exist_ok=True)
    for old in [*folder.glob("best_*.png"), *folder.glob("worst_*.png")]:
        old.unlink()
    groups = results_by_image(results)
    t = ranking_iou(cfg.recall_ious)
    drawn: dict[str, list[dict]] = {"best": [], "worst": []}
    for kind, picks in zip(("best", "worst"), pick_overlays(per_image, cfg.overlays), strict=True):
        for rank, i in enumerate(picks, start=1):
            e, q = evals[i], per_image[i]
            name = f"overlays/{kind}_{rank}_img{e.image_id}.png"
            title = f"{kind} {rank} (recall at IoU {t:g})"
            dts = groups.get(e.image_id, [])
            draw_overlay(dataset, e, dts, q, title, cfg.recall_confidence, out_dir / name)
            drawn[kind].append({**q, "rank": rank, "file": name})
    return drawn
