"""Training Mask-RG from scratch: one loop, top to bottom, resumable at any checkpoint.

A run folder holds
    checkpoints/last.pt   every `checkpoint_every_iters` iterations and at every epoch end
    checkpoints/best.pt   the checkpoint with the best validation segm AP so far
    train_log.jsonl       one line per iteration: losses, lr, images/s
    val_log.jsonl         one line per validation: the 12 COCO segm and bbox stats
    curves.png            loss and validation AP curves (redrawn after each validation)

Resume: the last checkpoint restores model, optimizer, scheduler and iteration; the data order,
augmentations and ROI samples depend only on (seed, epoch, image) (maskrg.sampling), and the logs
are cut back to the checkpoint's iteration. So a killed run, resumed, continues with exactly the
losses an uninterrupted run would have had.

With maskrg.processes = N > 1 the same loop runs on N data-parallel ranks (maskrg.distributed,
torch DDP): each takes its share of every batch, gradients are averaged, logged losses are the
mean over ranks, and rank 0 alone validates and writes checkpoints and logs.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from common.runlog import append_jsonl, cut_jsonl
from common.torch_runtime import (
    autocast,
    precision_change,
    resolve_device,
    resolve_precision,
    set_threads,
)
from maskrg import cocoeval
from maskrg.checkpoint import load_checkpoint, model_meta, save_checkpoint
from maskrg.config import MaskRGConfig
from maskrg.data import (
    Augment,
    DepthCocoDataset,
    EpochBatches,
    collate,
    preprocessing_for,
    read_dataset_meta,
)
from maskrg.distributed import (
    Ranks,
    barrier,
    mean_over_ranks,
    rank_device,
    rank_threads,
    run_ranks,
)
from maskrg.errors import TrainingError
from maskrg.inference import coco_results, predict
from maskrg.model import build_model
from maskrg.plots import plot_training_curves
from maskrg.sampling import KeyedSamplers

CHECKPOINT_DIR = "checkpoints"
TRAIN_LOG = "train_log.jsonl"
VAL_LOG = "val_log.jsonl"
VAL_BACKEND: cocoeval.Backend = "faster-coco-eval"  # identical AP to pycocotools, ~7x faster
VAL_BATCH = 2


@dataclass(frozen=True)
class TrainResult:
    iterations: int
    best_segm_ap: float
    best_iteration: int
    last_checkpoint: Path
    best_checkpoint: Path


def lr_factor(iteration: int, cfg: MaskRGConfig, total_iters: int) -> float:
    """The learning-rate multiplier at `iteration` (0-based): linear warm-up from 1/1000, then
    constant or cosine decay."""
    if iteration < cfg.warmup_iters:
        alpha = iteration / cfg.warmup_iters
        return 1e-3 * (1 - alpha) + alpha
    if cfg.lr_schedule == "cosine":
        span = max(1, total_iters - cfg.warmup_iters)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (iteration - cfg.warmup_iters) / span)))
    return 1.0


def make_optimizer(model: torch.nn.Module, cfg: MaskRGConfig) -> torch.optim.Optimizer:
    params = [p for p in model.parameters() if p.requires_grad]
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def _worker_init(_: int) -> None:
    # Loader workers decode PNGs and RLEs; one thread each leaves the cores to the training.
    torch.set_num_threads(1)


def _check_finite(values: dict[str, float], iteration: int, epoch: int) -> None:
    if not all(math.isfinite(v) for v in values.values()):
        raise TrainingError(
            f"non-finite loss at iteration {iteration} (epoch {epoch}): {values}. Lower "
            "maskrg.lr, lengthen maskrg.warmup_iters or set maskrg.grad_clip_norm (e.g. 10). "
            "The checkpoints written so far are kept; a changed config is a new run (new "
            "fingerprint) that starts from scratch"
        )


def validate(
    model: torch.nn.Module,
    dataset: DepthCocoDataset,
    device: torch.device,
    precision: str,
) -> dict[str, dict[str, float]]:
    """COCO segm and bbox stats of the model on `dataset` (no augmentation)."""
    was_training = model.training
    model.eval()
    results: list[dict] = []
    for start in range(0, len(dataset), VAL_BATCH):
        indices = range(start, min(start + VAL_BATCH, len(dataset)))
        images = [dataset[i][0] for i in indices]
        for i, pred in zip(indices, predict(model, images, device, precision), strict=True):
            results.extend(coco_results(dataset.images[i]["id"], pred))
    model.train(was_training)
    gt = json.loads(dataset.annotation_file.read_text("utf-8"))
    gt["images"] = dataset.images
    return {
        iou_type: cocoeval.evaluate(gt, results, iou_type, VAL_BACKEND).stats
        for iou_type in ("segm", "bbox")
    }


def train(
    dataset_dir: Path,
    run_dir: Path,
    cfg: MaskRGConfig,
    seed: int,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
    stop_after_iters: int = 0,
) -> TrainResult:
    """Train on the dataset folder's train split, validating on its val split; resume from
    run_dir's last checkpoint when there is one. `stop_after_iters` > 0 returns early after that
    iteration (tests use it to stand in for a kill). cfg.processes > 1 trains data-parallel."""
    args = (Path(dataset_dir), Path(run_dir), cfg, seed, stop_after_iters)
    if cfg.processes == 1:
        return _train(*args, log=log, ranks=Ranks(), progress=progress)
    backend = "nccl" if resolve_device(cfg.device).type == "cuda" else "gloo"
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return run_ranks(cfg.processes, backend, Path(run_dir), _train, args, log, progress=progress)


def _train(
    dataset_dir: Path,
    run_dir: Path,
    cfg: MaskRGConfig,
    seed: int,
    stop_after_iters: int,
    *,
    log: logging.Logger,
    ranks: Ranks,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> TrainResult:
    """The training loop on one rank (the only one when not distributed)."""
    ckpt_dir = run_dir / CHECKPOINT_DIR
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    last_path, best_path = ckpt_dir / "last.pt", ckpt_dir / "best.pt"
    device = rank_device(resolve_device(cfg.device), ranks)
    precision = resolve_precision(cfg.precision, device)
    set_threads(rank_threads(cfg.threads, ranks))

    camera = read_dataset_meta(dataset_dir)["camera"]
    prep = preprocessing_for(
        cfg.input_encoding, cfg.depth_near_m, cfg.depth_far_m, cfg.height_range_m, camera
    )
    augment = Augment(cfg.augment_flips, cfg.augment_rot90, cfg.depth_noise_m)
    train_set = DepthCocoDataset(
        dataset_dir, "train", prep, augment, seed, cfg.max_train_images, cfg.train_crop_px
    )
    val_set = DepthCocoDataset(dataset_dir, "val", prep, None, seed, cfg.val_max_images)
    native_size = max(train_set.images[0]["height"], train_set.images[0]["width"])
    sampler = EpochBatches(
        len(train_set), cfg.batch_size, seed, cfg.epochs, ranks.rank, ranks.world
    )
    per_epoch = sampler.batches_per_epoch
    total_iters = cfg.epochs * per_epoch

    torch.manual_seed(seed)  # the initial weights: the same on every rank
    net = build_model(cfg.model, native_size).to(device)
    samplers = KeyedSamplers(net, seed)
    optimizer = make_optimizer(net, cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda it: lr_factor(it, cfg, total_iters)
    )
    meta = model_meta(cfg.model, native_size, prep)
    iteration, best = 0, {"metric": "segm AP", "value": -1.0, "iteration": 0}
    if last_path.is_file():
        # Read on the CPU: set_rng_state takes only CPU tensors (a CUDA-mapped RNG state is
        # refused), and load_state_dict moves weights and optimizer state to the model's device.
        state = load_checkpoint(last_path, map_location="cpu")
        saved = state.get("precision")
        if why := precision_change(saved, precision, "maskrg.precision", "train-maskrg"):
            raise TrainingError(f"{last_path}: {why}")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        iteration, best = state["iteration"], state["best"]
        torch.set_rng_state(state["rng"]["torch"])
        if device.type == "cuda" and state["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state(state["rng"]["cuda"], device)
        log.info("resuming from %s at iteration %d/%d", last_path, iteration, total_iters)
    if ranks.main:
        for name in (TRAIN_LOG, VAL_LOG):
            cut_jsonl(run_dir / name, iteration)
    if iteration >= total_iters:
        log.info("training already finished (%d iterations)", iteration)
        return TrainResult(iteration, best["value"], best["iteration"], last_path, best_path)

    def checkpoint(path: Path) -> None:
        save_checkpoint(
            path,
            {
                **meta,
                "model": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "epoch": iteration // per_epoch,
                "iteration": iteration,
                "rng": {
                    "torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
                },
                "best": best,
                "config": asdict(cfg),
                "precision": precision,
                "dataset": {"name": train_set.name, "path": str(Path(dataset_dir).resolve())},
            },
        )

    sampler.start_at(*divmod(iteration, per_epoch))
    loader = torch.utils.data.DataLoader(
        train_set,
        batch_sampler=sampler,
        collate_fn=collate,
        num_workers=cfg.loader_workers,
        worker_init_fn=_worker_init if cfg.loader_workers else None,
        # Its own generator: creating the loader must not draw from the global torch RNG,
        # which a resumed run restores from the checkpoint.
        generator=torch.Generator().manual_seed(seed),
        prefetch_factor=4 if cfg.loader_workers else None,
        persistent_workers=False,
    )
    log.info(
        "training %s (%s, %s, rank %d of %d) on %d images (%d val), %d iterations of batch %d, "
        "from %d",
        cfg.model.backbone,
        device,
        precision,
        ranks.rank,
        ranks.world,
        len(train_set),
        len(val_set),
        total_iters,
        cfg.batch_size,
        iteration,
    )
    model = net
    if ranks.distributed:
        ids = [device.index] if device.type == "cuda" else None
        model = torch.nn.parallel.DistributedDataParallel(net, device_ids=ids)
    model.train()
    window_start, window_images = time.perf_counter(), 0
    for images, targets in loader:
        epoch = iteration // per_epoch
        images = [im.to(device, non_blocking=True) for im in images]
        targets = [{k: v.to(device) for k, v in t.items()} for t in targets]
        samplers.set_batch(epoch, targets)
        with autocast(device, precision):
            losses = model(images, targets)
        losses = {k: v.float() for k, v in losses.items()}
        total = sum(losses.values())
        # Every rank checks the same (mean) losses, so a non-finite one stops all of them.
        mean = mean_over_ranks(torch.stack([v.detach() for v in losses.values()]), ranks)
        logged = dict(zip(losses, mean.tolist(), strict=True))
        _check_finite(logged, iteration + 1, epoch)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if cfg.grad_clip_norm > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip_norm)
        optimizer.step()
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        iteration += 1
        window_images += len(images) * ranks.world

        record = {
            "iteration": iteration,
            "epoch": epoch,
            "loss": sum(logged.values()),
            **logged,
            "lr": lr,
        }
        if ranks.main:
            if iteration % cfg.log_every_iters == 0 or iteration == total_iters:
                elapsed = time.perf_counter() - window_start
                rate = window_images / max(elapsed, 1e-9)
                eta_s = (total_iters - iteration) * cfg.batch_size / max(rate, 1e-9)
                record["images_per_s"] = rate
                log.info(
                    "iter %d/%d  epoch %d  loss %.4f  lr %.2e  %.2f images/s  ETA %s",
                    iteration,
                    total_iters,
                    epoch,
                    record["loss"],
                    lr,
                    rate,
                    _hms(eta_s),
                )
                window_start, window_images = time.perf_counter(), 0
            append_jsonl(run_dir / TRAIN_LOG, record)
            progress(iteration, total_iters)

        epoch_end = iteration % per_epoch == 0
        if epoch_end and ((epoch + 1) % cfg.val_every_epochs == 0 or iteration == total_iters):
            if ranks.main:
                ap = _validate(net, val_set, device, precision, run_dir, epoch, iteration, log)
                if ap > best["value"]:
                    best = {"metric": "segm AP", "value": ap, "iteration": iteration}
                    checkpoint(best_path)  # it records the new best
            barrier(ranks)  # the other ranks wait for rank 0's validation
            window_start = time.perf_counter()  # validation time is not training speed
        if ranks.main and (epoch_end or iteration % cfg.checkpoint_every_iters == 0):
            checkpoint(last_path)
        if stop_after_iters and iteration >= stop_after_iters:
            break
    if ranks.main and not best_path.is_file():  # no validation ran (stopped early): the last
        checkpoint(best_path)
    barrier(ranks)
    return TrainResult(iteration, best["value"], best["iteration"], last_path, best_path)


def _validate(
    net: torch.nn.Module,
    val_set: DepthCocoDataset,
    device: torch.device,
    precision: str,
    run_dir: Path,
    epoch: int,
    iteration: int,
    log: logging.Logger,
) -> float:
    """Validate, log the stats and redraw the curves; returns the segm AP."""
    stats = validate(net, val_set, device, precision)
    append_jsonl(run_dir / VAL_LOG, {"iteration": iteration, "epoch": epoch, **stats})
    log.info(
        "validation after epoch %d: segm AP %.3f AR %.3f, bbox AP %.3f",
        epoch,
        stats["segm"]["AP"],
        stats["segm"]["AR100"],
        stats["bbox"]["AP"],
    )
    plot_training_curves(run_dir / TRAIN_LOG, run_dir / VAL_LOG, run_dir / "curves.png")
    return stats["segm"]["AP"]


def _hms(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"
