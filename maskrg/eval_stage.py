"""The `eval-maskrg` stage, as the pipeline runner calls it: the COCO evaluation report."""

from __future__ import annotations

from pathlib import Path

from maskrg.stage import DATASET_DIR


def run_eval(ctx) -> None:
    """`eval-maskrg`: the COCO evaluation report of the upstream run's best (or last) checkpoint,
    or of `maskrg_eval.checkpoint_file`, on the upstream dataset's configured split, with the M
    ceiling on the upstream layouts."""
    from maskrg.evaluate import evaluate_checkpoint

    cfg = ctx.config.maskrg_eval
    if cfg.checkpoint_file:
        checkpoint = Path(cfg.checkpoint_file)
    else:
        checkpoint = Path(ctx.upstream["train-maskrg"]) / "checkpoints" / f"{cfg.checkpoint}.pt"
    dataset_dir = Path(ctx.upstream["datagen"]) / DATASET_DIR
    layouts_dir = Path(ctx.upstream["layouts"]) / DATASET_DIR
    metrics = evaluate_checkpoint(checkpoint, dataset_dir, ctx.run_dir, cfg, ctx.log, layouts_dir)
    log_summary(ctx.log, metrics, ctx.run_dir)


def log_summary(log, metrics: dict, out_dir: Path) -> None:
    segm = metrics["coco"]["segm"]["pycocotools"]
    log.info(
        "segm AR100 %.3f, %.0f ms/image; report: %s",
        segm["AR100"],
        metrics["inference_ms"]["mean"],
        Path(out_dir) / "report.md",
    )
