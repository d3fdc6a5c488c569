"""The pushdqn package's stages, as the pipeline runner calls them."""

from __future__ import annotations

from pathlib import Path


def make_env(config, objects_dir: Path, checkpoint: Path):
    """The training environment of a [pushdqn] config over the object set in `objects_dir`."""
    from datagen.objects import load_assets
    from pushdqn.scoring import make_scored_env, training_env_spec

    spec = training_env_spec(config.pushdqn, checkpoint)
    return make_scored_env(load_assets(objects_dir), config.datagen, spec)


def run_train(ctx) -> None:
    """`train-pushdqn`: train the Q-network with the frozen scorer; resumes at the last checkpoint."""
    from pushdqn.scoring import scorer_checkpoint
    from pushdqn.train import train

    checkpoint = scorer_checkpoint(ctx.config.pushdqn, ctx.upstream)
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
