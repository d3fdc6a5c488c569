"""The pushdqn package's stages, as the pipeline runner calls them."""

from __future__ import annotations

from pathlib import Path


def make_env(config, objects_dir: Path, checkpoint: Path):
    """The training environment of a [pushdqn] config: the Mask-RG scorer at the condition's
    thresholds (the paper ties confidence and IoU to the mask threshold), heaps of the set."""
    from datagen.objects import load_assets
    from pushdqn.scoring import ScoredEnvSpec, make_scored_env

    cfg = config.pushdqn
    spec = ScoredEnvSpec(
        scorer_checkpoint=checkpoint,
        confidence=cfg.mask_threshold,
        iou=cfg.mask_threshold,
        success_threshold=cfg.success_threshold,
        max_pushes=cfg.max_pushes,
        scorer_proposals=cfg.scorer_proposals,
        camera_px=cfg.camera_px,
        device=cfg.device,
        min_objects=cfg.min_objects,
        max_objects=cfg.max_objects,
    )
    return make_scored_env(load_assets(objects_dir), config.datagen, spec)


def run_train(ctx) -> None:
    """`train-pushdqn`: train the Q-network with the frozen scorer; resumes at the last checkpoint."""
    from pushdqn.train import train

    checkpoint = Path(ctx.upstream["train-maskrg"]) / "checkpoints" / "best.pt"
    env = make_env(ctx.config, Path(ctx.upstream["objects"]), checkpoint)
    try:
        result = train(
            env,
            ctx.run_dir,
            ctx.config.pushdqn,
            ctx.config.seed,
            ctx.log,
            progress=lambda done, total: ctx.report_progress(done, total, "iterations"),
        )
    finally:
        env.close()
    ctx.log.info(
        "trained %d iterations: %d episodes, %d successes",
        result["iterations"],
        result["episodes"],
        result["successes"],
    )
