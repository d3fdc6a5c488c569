"""Mask-RG speed and quality: train images/s and inference ms/image per backbone, image size and
precision; data-loader throughput; the quality of a trained run.

    .venv/bin/python benchmarks/maskrg.py --dataset DIR [--backbones ...] [--sizes 256 512 1024]
        [--precisions fp32 bf16] [--train-iters 3] [--checkpoint CKPT] [--eval-dir DIR]
        [--out benchmarks/results/maskrg.json]

Training speed is timed on real batches of the dataset (batch 2 unless --batch), resized by the
model's transform to each size, after warm-up iterations. Untrained models are timed in the
worst case for inference (score threshold 0: 100 detections through the mask head and pasted);
a trained --checkpoint is also timed at the scorer's confidence threshold (0.8), where most of
the work is skipped. Nothing is asserted; the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# `maskrg` package: drop that entry before importing the toolkit.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from common.machine import machine  # noqa: E402
from common.torch_runtime import autocast
from maskrg.checkpoint import load_model
from maskrg.config import MaskRGConfig, ModelConfig
from maskrg.data import Augment, DepthCocoDataset, EpochBatches, Preprocessing, collate
from maskrg.inference import pool_from_float32_features, prepare_for_inference
from maskrg.masks import DEFAULT_MASK_RULE, MaskRule, predict_scene
from maskrg.model import build_model, set_score_threshold
from maskrg.roi_pool import ThreadedRoIAlign
from maskrg.scorer import set_test_proposals
from pipelines.cache import write_json_atomic


def _machine() -> dict:
    return {
        **machine(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "bf16_cpu": bool(torch.ops.mkldnn._is_mkldnn_bf16_supported()),
    }


def time_training(
    model_cfg: ModelConfig,
    dataset: DepthCocoDataset,
    size: int,
    precision: str,
    batch: int,
    iters: int,
    warmup: int,
) -> dict:
    torch.manual_seed(0)
    model = build_model(replace(model_cfg, image_size=size), dataset.images[0]["height"])
    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    device = torch.device("cpu")
    times = []
    for it in range(warmup + iters):
        images, targets = collate([dataset[(it * batch + k) % len(dataset)] for k in range(batch)])
        start = time.perf_counter()
        with autocast(device, precision):
            losses = model(images, targets)
        loss = sum(v.float() for v in losses.values())
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimizer.step()
        if it >= warmup:
            times.append(time.perf_counter() - start)
    s_per_iter = statistics.median(times)
    return {"s_per_iter": s_per_iter, "images_per_s": batch / s_per_iter, "iters": iters}


# The model's own masks: probability 0.5, overlapping, not cut.
RAW_MASKS = MaskRule(0.5, disjoint=False, min_height_m=0.0)


def time_inference(
    model, dataset: DepthCocoDataset, precision: str, images: int, rule: MaskRule = RAW_MASKS
) -> dict:
    """Per image: depth in metres through the model, masks made by `rule` (DEFAULT_MASK_RULE:
    the scorer's path)."""
    device = torch.device("cpu")
    prepare_for_inference(model, device)
    times, counts = [], []
    prep = dataset.preprocessing
    for i in range(images + 1):
        depth = dataset.depth_m(i % len(dataset))
        pred, ms = predict_scene(model, prep, depth, device, precision, rule)
        if i:  # the first call is a warm-up
            times.append(ms)
            counts.append(len(pred))
    return {
        "ms_mean": statistics.mean(times),
        "ms_median": statistics.median(times),
        "ms_max": max(times),
        "detections_mean": statistics.mean(counts),
        "images": images,
    }


# Variants of the scorer's path, timed image by image in a rotated order (drift on a shared
# machine cancels), each a function that sets the model up. ROI pooling step by step:
# torchvision's (RoIAlign converting the maps itself, one thread), the maps converted once, and
# that with the boxes split over threads.
def _pooling(converted: bool, threaded: bool) -> Callable[[torch.nn.Module], None]:
    def setup(model: torch.nn.Module) -> None:
        pool_from_float32_features(model, converted)
        ThreadedRoIAlign.min_boxes_per_thread = _THREADED_MIN if threaded else 10**9

    return setup


_THREADED_MIN = ThreadedRoIAlign.min_boxes_per_thread
POOLING_VARIANTS = {
    "torchvision": _pooling(False, False),
    "converted once": _pooling(True, False),
    "today": _pooling(True, True),
}


# The weights' and activations' memory layout: channels_last is oneDNN's fastest for bf16
# convolutions (maskrg.inference); whether it is also the faster one in float32 depends on the
# CPU (AVX2 only or AVX-512).
def _layout(memory_format: torch.memory_format) -> Callable[[torch.nn.Module], None]:
    def setup(model: torch.nn.Module) -> None:
        model.to(memory_format=memory_format)

    return setup


LAYOUT_VARIANTS = {
    "channels_last": _layout(torch.channels_last),
    "contiguous": _layout(torch.contiguous_format),
}


def time_variants(
    model,
    dataset: DepthCocoDataset,
    precision: str,
    images: int,
    variants: dict[str, Callable[[torch.nn.Module], None]],
) -> dict:
    """ms per image at the scorer's settings (masks cut at the table) for each variant, their
    order rotated image by image; whether every variant's masks are identical."""
    device = torch.device("cpu")
    prepare_for_inference(model, device)
    names = list(variants)
    times: dict[str, list[float]] = {name: [] for name in names}
    identical = True
    try:
        for i in range(images + 1):
            depth = dataset.depth_m(i % len(dataset))
            masks = {}
            shift = i % len(names)
            for name in names[shift:] + names[:shift]:
                variants[name](model)
                pred, ms = predict_scene(
                    model, dataset.preprocessing, depth, device, precision, DEFAULT_MASK_RULE
                )
                masks[name] = pred.masks
                if i:  # the first image is a warm-up
                    times[name].append(ms)
            identical &= all(np.array_equal(masks[names[0]], m) for m in masks.values())
    finally:
        ThreadedRoIAlign.min_boxes_per_thread = _THREADED_MIN
        prepare_for_inference(model, device)
    return {
        "ms_median": {name: statistics.median(t) for name, t in times.items()},
        "ms_mean": {name: statistics.mean(t) for name, t in times.items()},
        "identical_masks": identical,
        "images": images,
        "precision": precision,
        "torch_threads": torch.get_num_threads(),
    }


def loader_throughput(dataset: DepthCocoDataset, workers: int, batches: int, batch: int) -> dict:
    sampler = EpochBatches(len(dataset), batch, seed=0, epochs=100)
    loader = torch.utils.data.DataLoader(
        dataset, batch_sampler=sampler, collate_fn=collate, num_workers=workers
    )
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    start = time.perf_counter()
    for _ in range(batches):
        next(it)
    seconds = time.perf_counter() - start
    return {"workers": workers, "images_per_s": batches * batch / seconds}


def trained_quality(eval_dir: Path) -> dict | None:
    path = eval_dir / "metrics.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
    return {
        "eval_dir": str(eval_dir),
        "split": m["split"],
        "n_images": m["n_images"],
        "segm": m["coco"]["segm"]["pycocotools"],
        "bbox": m["coco"]["bbox"]["pycocotools"],
        "recall_overall": m["recall"]["overall"],
        "inference_ms": m["inference_ms"],
        "checkpoint": m.get("checkpoint_meta"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, type=Path, help="dataset folder")
    parser.add_argument(
        "--backbones",
        nargs="*",
        default=["resnet18_fpn", "mobilenet_v3_fpn", "resnet50_fpn"],
        help="untrained models to time (none: only --checkpoint and the loader)",
    )
    parser.add_argument("--sizes", nargs="+", type=int, default=[256, 512, 1024])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--train-iters", type=int, default=3)
    parser.add_argument("--warmup-iters", type=int, default=2)
    parser.add_argument("--infer-images", type=int, default=4)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="ModelConfig field for every model, e.g. box_batch_size_per_image=128",
    )
    parser.add_argument(
        "--checkpoint", type=Path, default=None, help="a trained checkpoint to time"
    )
    parser.add_argument("--eval-dir", type=Path, default=None, help="an eval-maskrg report folder")
    parser.add_argument("--loader-workers", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()

    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value)
    base = replace(MaskRGConfig().model, **overrides)
    prep = Preprocessing(MaskRGConfig.depth_near_m, MaskRGConfig.depth_far_m)
    train_set = DepthCocoDataset(args.dataset, "train", prep, Augment(), seed=0, max_images=64)
    val_set = DepthCocoDataset(args.dataset, "val", prep, max_images=16)

    report: dict = {
        "machine": _machine(),
        "dataset": str(args.dataset),
        "model_overrides": overrides,
        "batch": args.batch,
        "speed": [],
    }
    for backbone in args.backbones:
        for size in args.sizes:
            for precision in args.precisions:
                cfg = replace(base, backbone=backbone)
                row = {"backbone": backbone, "size": size, "precision": precision}
                row["train"] = time_training(
                    cfg, train_set, size, precision, args.batch, args.train_iters, args.warmup_iters
                )
                model = build_model(
                    replace(cfg, image_size=size, score_threshold=0.0), val_set.images[0]["height"]
                )
                row["inference_worst_case"] = time_inference(
                    model, val_set, precision, args.infer_images
                )
                report["speed"].append(row)
                print(json.dumps(row), flush=True)
    report["loader"] = [
        loader_throughput(train_set, w, 10, args.batch) for w in args.loader_workers
    ]
    if args.checkpoint:
        model, ckpt_prep, meta = load_model(args.checkpoint)
        ckpt_set = DepthCocoDataset(args.dataset, "val", ckpt_prep, max_images=16)
        rows = {}
        for threshold, proposals in ((0.05, (1000, 1000)), (0.8, (1000, 1000)), (0.8, (300, 300))):
            for precision in args.precisions:
                set_score_threshold(model, threshold)
                set_test_proposals(model, *proposals)
                rows[f"score>{threshold} proposals {proposals[1]} {precision}"] = time_inference(
                    model, ckpt_set, precision, args.infer_images * 2
                )
        # The scorer's settings with its masks made as the scorer makes them (maskrg.masks).
        for precision in args.precisions:
            rows[f"score>0.8 proposals 300 {precision} scorer masks"] = time_inference(
                model, ckpt_set, precision, args.infer_images * 2, DEFAULT_MASK_RULE
            )
        set_score_threshold(model, 0.8)
        set_test_proposals(model, 300, 300)
        rows["scorer settings, ROI pooling step by step"] = time_variants(
            model, ckpt_set, args.precisions[-1], args.infer_images * 2, POOLING_VARIANTS
        )
        for precision in args.precisions:
            rows[f"scorer settings, memory layout {precision}"] = time_variants(
                model, ckpt_set, precision, args.infer_images * 2, LAYOUT_VARIANTS
            )
        report["trained_inference"] = {
            "checkpoint": str(args.checkpoint),
            "model_config": meta["model_config"],
            "rows": rows,
        }
    if args.eval_dir:
        report["quality"] = trained_quality(args.eval_dir)
    print(json.dumps(report, indent=2))
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
