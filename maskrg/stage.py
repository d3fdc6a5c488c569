"""The `train-maskrg` stage, as the pipeline runner calls it (the evaluation's entry is in
maskrg.eval_stage, so that editing it leaves the training fingerprint alone)."""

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
