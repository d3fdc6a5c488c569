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
"""

from __future__ import annotations

import json
import logging
import math
from collections import defaultdict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.patches import Patch
from pycocotools import mask as mask_utils

from common.files import write_text_atomic
from common.torch_runtime import resolve_device, resolve_precision, set_threads
from maskrg import cocoeval
from maskrg.checkpoint import load_model
from maskrg.config import MaskRGEvalConfig
from maskrg.data import DepthCocoDataset
from maskrg.inference import coco_results, prepare_for_inference, timed_predict
from maskrg.model import set_score_threshold
from maskrg.overlay import FALSE_POSITIVE_SCORE, MATCH_COLOURS, overlay_rgb
from maskrg.plots import save_figure

IOU_TYPES: tuple[cocoeval.IouType, ...] = ("segm", "bbox")
REFERENCE_BACKEND: cocoeval.Backend = "pycocotools"  # the numbers the summary quotes
MAX_DETS = 100  # COCO's maxDets: the recall tables see the detections AR100 sees
VISIBLE_BUCKETS = ((0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0))
UNKNOWN = "unknown"
OVERLAY_IOU = 0.5  # the paper's figures: an object is found when a detection covers it at IoU .5
PR_SEGM_IOUS = (0.5, 0.75, 0.85)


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


def assign(
    ious: np.ndarray, scores: np.ndarray, iou_threshold: float, min_score: float
) -> np.ndarray:
    """COCO's greedy one-to-one matching: per GT the index of the detection it is matched to, or
    -1. Detections with score >= min_score, in decreasing score order (ties: earlier first, as
    COCO's mergesort), each take the still-unmatched GT of highest IoU if it is >= iou_threshold.
    A duplicate detection therefore never recalls an object twice."""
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


def match(
    ious: np.ndarray, scores: np.ndarray, iou_threshold: float, min_score: float
) -> np.ndarray:
    """Per GT whether a detection recalls it (see `assign`)."""
    return assign(ious, scores, iou_threshold, min_score) >= 0


# ------------------------------------------------------------------------- per-image evaluation


def results_by_image(results: Sequence[dict]) -> dict[int, list[dict]]:
    """Result entries per image id, by decreasing score, cut to COCO's 100 (a stable sort, as
    COCO's, so equal scores keep their order)."""
    groups: dict[int, list[dict]] = defaultdict(list)
    for entry in results:
        groups[int(entry["image_id"])].append(entry)
    return {i: sorted(g, key=lambda e: -float(e["score"]))[:MAX_DETS] for i, g in groups.items()}


def iou_matrix(dt_rles: list[dict], gt_rles: list[dict]) -> np.ndarray:
    """(n_dt, n_gt) mask IoUs; pycocotools returns a bare list when either side is empty."""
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
                ious=iou_matrix(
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


# ------------------------------------------------------------------------------- recall tables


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
            [match(e.ious, e.scores, t, min_score) for e in evals] or [np.zeros(0, bool)]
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


# ------------------------------------------------------------------------ per-image ranking


def ranking_iou(recall_ious: Sequence[float]) -> float:
    """The IoU the scenes are ranked at: the middle of the recall IoUs (0.75 for .5/.75/.85),
    strict enough to separate good masks from merely overlapping ones."""
    ordered = sorted(recall_ious)
    return ordered[len(ordered) // 2]


def image_quality(e: ImageEval, iou: float, min_score: float) -> dict:
    """Recall of one image at `iou` and the mean IoU of its matched GTs (the ranking's tie-break);
    recall is None for an image without GT (it is left out of the ranking)."""
    owner = assign(e.ious, e.scores, iou, min_score)
    matched = np.flatnonzero(owner >= 0)
    mean_iou = float(e.ious[owner[matched], matched].mean()) if matched.size else 0.0
    recall = float(matched.size / e.n_gt) if e.n_gt else None
    return {"image_id": e.image_id, "n_gt": e.n_gt, "recall": recall, "mean_iou": mean_iou}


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


# ------------------------------------------------------------------------------------- COCO


def coco_gt(dataset: DepthCocoDataset) -> dict:
    """The split's COCO dict restricted to the dataset's (possibly max_images-cut) images."""
    gt = json.loads(dataset.annotation_file.read_text("utf-8"))
    keep = {im["id"] for im in dataset.images}
    gt["images"] = list(dataset.images)
    gt["annotations"] = [a for a in gt["annotations"] if a["image_id"] in keep]
    return gt


def coco_stats(gt: dict, results: list[dict]) -> dict[str, dict[str, cocoeval.CocoStats]]:
    """stats[iou_type][backend] for segm and bbox with both tools."""
    return {
        iou_type: {b: cocoeval.evaluate(gt, results, iou_type, b) for b in cocoeval.BACKENDS}
        for iou_type in IOU_TYPES
    }


def agreement(stats: dict[str, dict[str, cocoeval.CocoStats]]) -> dict[str, Any]:
    """Largest stat difference between the two tools per IoU type; they agree within the
    tolerance or the report says they do not."""
    a, b = cocoeval.BACKENDS
    out: dict[str, Any] = {t: cocoeval.max_difference(stats[t][a], stats[t][b]) for t in IOU_TYPES}
    out["tolerance"] = cocoeval.AGREEMENT_TOLERANCE
    out["agree"] = all(out[t] <= cocoeval.AGREEMENT_TOLERANCE for t in IOU_TYPES)
    return out


def coco_section(stats: dict[str, dict[str, cocoeval.CocoStats]]) -> dict[str, Any]:
    return {
        t: {
            **{b: dict(s.stats) for b, s in by_backend.items()},
            "seconds": {b: s.seconds for b, s in by_backend.items()},
        }
        for t, by_backend in stats.items()
    }


# ----------------------------------------------------------------------------------- timing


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
) -> tuple[list[dict], list[float]]:
    """COCO results of the model on every image, one image at a time (the latency a scorer sees),
    and each image's wall time in ms."""
    results: list[dict] = []
    times: list[float] = []
    step = max(1, len(dataset) // 10)
    for index in range(len(dataset)):
        image, _ = dataset[index]
        pred, ms = timed_predict(model, image, device, precision)
        results.extend(coco_results(dataset.images[index]["id"], pred))
        times.append(ms)
        if (index + 1) % step == 0 or index + 1 == len(dataset):
            log.info("predicted %d/%d images (last %.1f ms)", index + 1, len(dataset), ms)
    return results, times


# ---------------------------------------------------------------------------------- figures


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
    fig, ax = plt.subplots(figsize=(6, 5))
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
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(rows) + 2), 4))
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
    owner = assign(e.ious, e.scores, OVERLAY_IOU, min_score)
    rgb = overlay_rgb(dataset.depth_m(e.index), dataset.masks(e.index), dt_masks, owner, e.scores)
    n_tp = int((owner >= 0).sum())
    unmatched = np.setdiff1d(np.arange(len(dts)), owner[owner >= 0])
    n_fp = int((e.scores[unmatched] >= FALSE_POSITIVE_SCORE).sum())
    fig, ax = plt.subplots(figsize=(6, 6.4))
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


# ----------------------------------------------------------------------------------- report


def fmt_stat(value: float | None) -> str:
    """A COCO stat as the report prints it: -1 (no GT in that area range) and None are n/a."""
    if value is None or value < 0:
        return "n/a"
    return f"{value:.3f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def _coco_table(coco: dict, iou_type: str) -> list[str]:
    a, b = cocoeval.BACKENDS
    section = coco[iou_type]
    rows = [
        (
            name,
            fmt_stat(section[a][name]),
            fmt_stat(section[b][name]),
            f"{abs(section[a][name] - section[b][name]):.1e}",
        )
        for name in cocoeval.STAT_NAMES
    ]
    seconds = f"{a} {section['seconds'][a]:.3f} s, {b} {section['seconds'][b]:.3f} s"
    return [*_table(("stat", a, b, "diff"), rows), "", f"Evaluation time: {seconds}."]


def _recall_table(rows: Sequence[dict], key_name: str, ious: Sequence[float]) -> list[str]:
    header = (key_name, "GT", *(f"recall@{iou_key(t)}" for t in ious))
    body = [(r["key"], r["n_gt"], *(fmt_stat(r["recall"][iou_key(t)]) for t in ious)) for r in rows]
    return _table(header, body)


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def _summary(m: dict) -> list[str]:
    ref = REFERENCE_BACKEND
    segm, bbox = m["coco"]["segm"][ref], m["coco"]["bbox"][ref]
    inf = m["inference_ms"]
    speed = (
        f"{_ms(inf['mean'])} ms per image (median {_ms(inf['median'])}, p95 {_ms(inf['p95'])}; "
        f"{inf['device']}, {inf['precision']})"
        if inf
        else "not measured (predictions were given, not made here)"
    )
    overall = m["recall"]["overall"]
    recall = ", ".join(f"{fmt_stat(v)} at IoU {k}" for k, v in overall["recall"].items())
    return [
        f"- dataset: {m['dataset']['name']} ({m['split']} split), {m['n_images']} images, "
        f"{m['n_gt']} objects",
        f"- segm: AP {fmt_stat(segm['AP'])}, AR {fmt_stat(segm['AR100'])} ({ref})",
        f"- bbox: AP {fmt_stat(bbox['AP'])}, AR {fmt_stat(bbox['AR100'])} ({ref})",
        f"- recall: {recall}",
        f"- speed: {speed}",
    ]


def _agreement_lines(agree: dict) -> list[str]:
    a, b = cocoeval.BACKENDS
    diffs = ", ".join(f"{t} {agree[t]:.1e}" for t in IOU_TYPES)
    if agree["agree"]:
        return [
            f"**yes**: {a} and {b} agree within {agree['tolerance']:g} (max difference: {diffs})."
        ]
    return [
        f"**no**: {a} and {b} differ by more than {agree['tolerance']:g} (max difference: {diffs}). "
        "The summary quotes pycocotools; compare the tables above before trusting either."
    ]


def _overlay_lines(overlays: dict[str, list[dict]], t: float) -> list[str]:
    lines = [
        f"Ranked by recall at IoU {t:g}, ties broken by the mean IoU of the matched objects. "
        f"Colours: matched detections; red: missed objects; yellow outline: false positives "
        f"(IoU {OVERLAY_IOU:g}, score >= {FALSE_POSITIVE_SCORE:g})."
    ]
    for kind in ("best", "worst"):
        lines += ["", f"### {kind.capitalize()}", ""]
        if not overlays[kind]:
            lines.append("none (too few images with ground truth)")
        for o in overlays[kind]:
            lines += [
                f"{kind} {o['rank']}: image {o['image_id']}, recall {fmt_stat(o['recall'])}, "
                f"mean IoU {o['mean_iou']:.3f}, {o['n_gt']} objects",
                "",
                f"![{kind} {o['rank']}]({o['file']})",
                "",
            ]
    return lines


def _inference_lines(inf: dict | None) -> list[str]:
    if not inf:
        return ["Not measured: the predictions were given, not made here."]
    rows = [(k, _ms(inf[k])) for k in ("mean", "median", "p95", "max")]
    rows += [("images timed", inf["n"]), ("warm-up (excluded)", _ms(inf.get("warmup_ms")))]
    rows += [(k, inf[k]) for k in ("device", "precision", "threads", "score_threshold")]
    return [
        "One image at a time, wall time in ms (CUDA synchronised).",
        "",
        *_table(("", "value"), rows),
    ]


def _model_lines(m: dict) -> list[str]:
    meta = m["checkpoint_meta"]
    if not meta:
        return ["No checkpoint: the predictions were given directly."]
    return [
        f"- checkpoint: `{m['checkpoint']}`",
        f"- epoch {meta.get('epoch')}, iteration {meta.get('iteration')}",
        f"- best: {json.dumps(meta.get('best'))}",
        f"- trained on: {json.dumps(meta.get('trained_on'))}",
        "",
        *_table(
            ("model config", "value"), [(k, v) for k, v in (meta.get("model_config") or {}).items()]
        ),
    ]


def build_report(m: dict, overlays: dict[str, list[dict]]) -> str:
    """report.md: one section per aspect, numbers from the metrics dict only."""
    ious = m["settings"]["recall_ious"]
    rec = m["recall"]
    sections: list[tuple[str, list[str]]] = [
        ("Summary", _summary(m)),
        ("COCO segm", _coco_table(m["coco"], "segm")),
        ("COCO bbox", _coco_table(m["coco"], "bbox")),
        ("Backends agree", _agreement_lines(m["agreement"])),
        (
            "Recall by object type",
            [
                *_recall_table([rec["overall"], *rec["by_type"]], "object type", ious),
                "",
                "![recall by object type](recall_by_type.png)",
            ],
        ),
        (
            "Recall by visible fraction",
            _recall_table(rec["by_visible_fraction"], "visible fraction", ious),
        ),
        (
            "Recall by objects per scene",
            _recall_table(rec["by_objects_per_scene"], "objects in scene", ious),
        ),
        (
            "Precision-recall",
            [
                "Interpolated COCO precision (area all, 100 detections).",
                "",
                "![precision-recall](pr_curve.png)",
            ],
        ),
        ("Best and worst scenes", _overlay_lines(overlays, m["ranking_iou"])),
        ("Inference time", _inference_lines(m["inference_ms"])),
        ("Model", _model_lines(m)),
    ]
    lines = [f"# Mask-RG evaluation: {m['dataset']['name']} ({m['split']})", ""]
    lines.append(
        f"Recall counts detections with score >= {m['settings']['recall_confidence']:g}, "
        f"at most {MAX_DETS} per image, matched one-to-one as COCO does."
    )
    for heading, body in sections:
        lines += ["", f"## {heading}", "", *body]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------- writing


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
) -> tuple[dict, dict[str, dict[str, cocoeval.CocoStats]], list[ImageEval]]:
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
) -> dict:
    """Every output file from already-made COCO results on `dataset` (entries as
    maskrg.inference.coco_results makes them); returns the metrics dict. `inference` is the
    timing block (None: not measured), `checkpoint_meta` load_model's meta (None: no model)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics, stats, evals = compute_metrics(
        dataset, results, cfg, log, inference, checkpoint, checkpoint_meta
    )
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
    checkpoint: Path, dataset_dir: Path, out_dir: Path, cfg: MaskRGEvalConfig, log: logging.Logger
) -> dict:
    """Predict cfg.split of the dataset folder with the checkpoint's model, then write the report
    (see evaluate_predictions); returns the metrics dict."""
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
    results, times = run_inference(model, dataset, device, precision, log)
    del model
    inference = {
        **timing_summary(times),
        "device": str(device),
        "precision": precision,
        "threads": torch.get_num_threads(),
        "score_threshold": cfg.score_threshold,
    }
    return evaluate_predictions(
        dataset, results, out_dir, cfg, log, inference, Path(checkpoint), meta
    )
