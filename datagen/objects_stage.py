"""The `objects` stage, as the pipeline runner calls it.

Its own module: a stage's fingerprint covers its whole entry module, and a decomposition takes
minutes to hours, so editing the dataset writer's stage must not make a new objects run.
"""

from __future__ import annotations

from pathlib import Path

from datagen import objects
from datagen.object_sets import load_set


def run_objects(ctx) -> None:
    """`objects`: decompose the configured set into convex hulls (cached by mesh and parameters)."""
    cfg = ctx.config.objects
    obj_set = load_set(cfg.set, Path(cfg.objects_root))
    ctx.log.info("decomposing %d objects of set '%s'", len(obj_set.objects), obj_set.name)

    def progress(done: int, total: int) -> None:
        ctx.report_progress(done, total, "objects", force=True)
        ctx.log.info("  decomposed %d/%d", done, total)

    index = objects.decompose_set(
        obj_set,
        objects.DecompositionParams.from_config(cfg),
        cache_dir=ctx.cache_dir,
        out_dir=ctx.run_dir,
        workers=cfg.workers,
        progress=progress,
    )
    for line in objects.summarise(index):
        ctx.log.info(line)
