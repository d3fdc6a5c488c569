"""The maskrg package's stages, as the pipeline runner calls them."""

from __future__ import annotations

from pathlib import Path

DATASET_DIR = "dataset"  # a datagen run folder's dataset (datagen.writer.DATASET_DIR)


def run_train(ctx) -> None:
    """`train-maskrg`: train on the upstream dataset; resumes from the run's last checkpoint."""
    from maskrg.train import train

    cfg = ctx.config.maskrg
    dataset_dir = Path(ctx.upstream["datagen"]) / DATASET_DIR
    result = train(
        dataset_dir,
        ctx.run_dir,
        cfg,
        ctx.config.seed,
        ctx.log,
        progress=lambda done, total: ctx.report_progress(done, total, "iterations"),
    )
    ctx.log.info(
        "trained %d iterations; best validation segm AP %.3f at iteration %d -> %s",
        result.iterations,
        result.best_segm_ap,
        result.best_iteration,
        result.best_checkpoint,
    )


def run_eval(ctx) -> None:
    """`eval-maskrg`: the COCO evaluation report of the upstream run's best (or last) checkpoint
    on the upstream dataset's configured split."""
    from maskrg.evaluate import evaluate_checkpoint

    cfg = ctx.config.maskrg_eval
    checkpoint = Path(ctx.upstream["train-maskrg"]) / "checkpoints" / f"{cfg.checkpoint}.pt"
    dataset_dir = Path(ctx.upstream["datagen"]) / DATASET_DIR
    metrics = evaluate_checkpoint(checkpoint, dataset_dir, ctx.run_dir, cfg, ctx.log)
    log_summary(ctx.log, metrics, ctx.run_dir)


def log_summary(log, metrics: dict, out_dir: Path) -> None:
    segm = metrics["coco"]["segm"]["pycocotools"]
    log.info(
        "segm AR100 %.3f, %.0f ms/image; report: %s",
        segm["AR100"],
        metrics["inference_ms"]["mean"],
        Path(out_dir) / "report.md",
    )
