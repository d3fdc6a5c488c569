"""Mask-RG training-step speed of a preset, and where a step's time goes.

    .venv/bin/python benchmarks/maskrg_train_step.py --dataset DIR [--preset cpu]
        [--iterations 12] [--profile] [--model-set KEY=VALUE ...] [--precisions fp32 bf16]
        [--out benchmarks/results/maskrg_train_step.json]

Times the preset's training step (its model, crops, input encoding, batch, and the precision
`auto` resolves to on this machine) on real batches of the dataset, two ways at once:

    torchvision   RoIAlign's backward pass in torchvision's single call (one thread on a CPU)
    by image      ThreadedRoIAlign's: each image's boxes scattered back on a thread of their own

Both models start from the same weights and see the same batches, and their gradients are
bit-identical (tests/test_maskrg_model.py), so they do exactly the same work; they alternate
step by step, in turn first, so a machine's drift falls on both. `--model-set` (maskrg.model
keys, e.g. fpn_channels=128) adds a third network, the preset's with those keys changed and the
by-image backward, timed in the same rotation: another network, so only its speed compares.
`--precisions` times every network in each precision given instead (`auto`'s choice is
bf16 wherever oneDNN supports it: whether that is the faster one differs between CPUs), each
network and precision from the same weights, in the same rotation. `--profile` adds, for each
network, the operators that take most of one step and the convolutions by input shape.
Nothing is asserted; the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

from common.machine import machine  # noqa: E402
from common.torch_runtime import autocast, resolve_precision  # noqa: E402
from maskrg.data import (  # noqa: E402
    Augment,
    DepthCocoDataset,
    collate,
    preprocessing_for,
    read_dataset_meta,
)
from maskrg.model import build_model  # noqa: E402
from maskrg.roi_pool import ThreadedRoIAlign  # noqa: E402
from pipelines.cache import write_json_atomic  # noqa: E402
from pipelines.config import load_config  # noqa: E402

BY_IMAGE = ThreadedRoIAlign._backward_by_image


def _one_call(self, x, boxes) -> bool:
    return False


VARIANTS = {"torchvision": _one_call, "by image": BY_IMAGE}


def step(net, optimizer, batch, precision: str) -> float:
    images, targets = batch
    start = time.perf_counter()
    with autocast(torch.device("cpu"), precision):
        losses = net(images, targets)
    optimizer.zero_grad()
    sum(v.float() for v in losses.values()).backward()
    optimizer.step()
    return time.perf_counter() - start


def profile_step(net, optimizer, batch, precision: str) -> dict:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        step(net, optimizer, batch, precision)
    total = sum(e.self_cpu_time_total for e in prof.key_averages())
    ops = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:12]
    convs = [
        e
        for e in prof.key_averages(group_by_input_shape=True)
        if e.key in ("aten::mkldnn_convolution", "aten::convolution_backward")
    ]
    convs.sort(key=lambda e: -e.self_cpu_time_total)
    return {
        "self_ms_total": total / 1e3,
        "operators": [
            {"op": e.key, "self_ms": e.self_cpu_time_total / 1e3, "calls": e.count} for e in ops
        ],
        "convolutions_by_shape": [
            {
                "op": e.key,
                "self_ms": e.self_cpu_time_total / 1e3,
                "calls": e.count,
                "input_shapes": e.input_shapes[:2],
            }
            for e in convs[:10]
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, type=Path, help="a datagen dataset folder")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--iterations", type=int, default=12, help="timed steps of each variant")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument(
        "--model-set", action="append", default=[], metavar="KEY=VALUE",
        help="a maskrg.model key of a third network (JSON value), e.g. fpn_channels=128",
    )  # fmt: skip
    parser.add_argument(
        "--precisions", nargs="+", choices=("fp32", "bf16"), default=None,
        help="precisions to time each network in (default: the one the preset resolves to)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()

    cfg = load_config(args.preset).maskrg
    camera = read_dataset_meta(args.dataset)["camera"]
    prep = preprocessing_for(
        cfg.input_encoding, cfg.depth_near_m, cfg.depth_far_m, cfg.height_range_m, camera
    )
    augment = Augment(cfg.augment_flips, cfg.augment_rot90, cfg.depth_noise_m)
    data = DepthCocoDataset(args.dataset, "train", prep, augment, 0, 64, cfg.train_crop_px)
    native = max(data.images[0]["height"], data.images[0]["width"])
    torch.set_num_threads(cfg.threads or torch.get_num_threads())
    resolved = resolve_precision(cfg.precision, torch.device("cpu"))
    precisions = args.precisions or [resolved]
    overrides = {k: json.loads(v) for k, _, v in (item.partition("=") for item in args.model_set)}
    rules = dict(VARIANTS)
    models = {name: cfg.model for name in VARIANTS}
    if overrides:
        name = ", ".join(args.model_set)
        rules[name], models[name] = BY_IMAGE, dataclasses.replace(cfg.model, **overrides)
    # One network per (variant, precision), named "<variant>" when one precision is timed.
    variants, variant_precision, nets, optimizers = {}, {}, {}, {}
    for base, model_cfg in models.items():
        for precision in precisions:
            name = base if len(precisions) == 1 else f"{base} {precision}"
            variants[name], variant_precision[name] = rules[base], precision
            torch.manual_seed(0)
            nets[name] = build_model(model_cfg, native).train()
            optimizers[name] = torch.optim.SGD(nets[name].parameters(), lr=1e-3, momentum=0.9)

    def batch(i: int):
        n = cfg.batch_size
        return collate([data[(i * n + k) % len(data)] for k in range(n)])

    times: dict[str, list[float]] = {name: [] for name in variants}
    for i in range(args.iterations + 1):  # step 0 warms up (and sets the level scales)
        k = i % len(variants)
        names = list(variants)[k:] + list(variants)[:k]  # each first in turn
        b = batch(i)
        for name in names:
            ThreadedRoIAlign._backward_by_image = variants[name]
            seconds = step(nets[name], optimizers[name], b, variant_precision[name])
            if i:
                times[name].append(seconds)
    report = {
        "machine": machine(),
        "torch_threads": torch.get_num_threads(),
        "preset": args.preset,
        "precision": resolved,
        "precisions": variant_precision,
        "batch": cfg.batch_size,
        "train_crop_px": cfg.train_crop_px,
        "dataset": str(args.dataset),
        "model_overrides": overrides,
        "iterations_each": args.iterations,
        "s_per_iter_median": {k: statistics.median(v) for k, v in times.items()},
        "images_per_s": {k: cfg.batch_size / statistics.median(v) for k, v in times.items()},
        "s_per_iter": times,
    }
    if args.profile:
        report["profiles"] = {}
        for name, rule in variants.items():
            ThreadedRoIAlign._backward_by_image = rule
            report["profiles"][name] = profile_step(
                nets[name], optimizers[name], batch(0), variant_precision[name]
            )
    ThreadedRoIAlign._backward_by_image = BY_IMAGE
    for name, seconds in report["s_per_iter_median"].items():
        print(f"{name:12s} {seconds:.3f} s/step  {report['images_per_s'][name]:.2f} images/s")
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
