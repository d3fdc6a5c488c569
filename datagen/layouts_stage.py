"""The `layouts` stage, as the pipeline runner calls it: singulated layouts of the dataset's
object set, written as a dataset folder whose test split holds every layout.

A dataset folder like any other (`pipelines validate` and `pipelines view` read it): eval-maskrg
scores the scorer on it (the M ceiling). Small (layouts.count, 40 by default) and made in one
shard, after which a rerun has nothing left to do.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
from pathlib import Path

SPLIT_FRACTIONS = (0.0, 0.0, 1.0)  # every layout in the test split


def run_layouts(ctx) -> None:
    """`layouts`: make cfg.layouts.count layouts with the datagen settings (camera, physics,
    objects per scene), write them as one shard, merge and validate."""
    from datagen import writer
    from datagen.errors import DatasetError
    from datagen.layouts import LayoutWorker
    from datagen.objects import load_assets
    from datagen.sim import camera_of

    layouts = ctx.config.layouts
    cfg = dataclasses.replace(
        ctx.config.datagen, scenes=layouts.count, split_fractions=SPLIT_FRACTIONS
    )
    seed = ctx.config.seed
    objects_dir = Path(ctx.upstream["objects"])
    dataset_dir = ctx.run_dir / writer.DATASET_DIR
    for sub in ("depth", "scenes", "annotations") + (("rgb",) if cfg.write_rgb else ()):
        (dataset_dir / sub).mkdir(parents=True, exist_ok=True)

    (shard,) = writer.plan_shards(layouts.count, layouts.count)
    worker = LayoutWorker(load_assets(objects_dir), cfg, seed)
    worker.layouts = layouts
    try:
        if writer.read_shard(ctx.run_dir, shard) is None:
            ctx.log.info(
                "laying out %d singulated layouts of set '%s' (at most %d objects each)",
                layouts.count,
                cfg.objects,
                worker.capacity(),
            )
            worker.run_shard(shard, ctx.run_dir)
    finally:
        worker.close()
    metadata = {
        "name": f"{cfg.objects}-layouts-seed{seed}-{layouts.count}",
        "seed": seed,
        "kind": "singulated layouts (datagen.layouts): the M ceiling of eval-maskrg",
        "config": _plain(cfg),
        "layouts": _plain(layouts),
        "object_set": {"name": cfg.objects, "objects_run": objects_dir.name},
        "camera": camera_of(cfg).to_json(),
        "depth_scale_m": cfg.depth_scale_m,
        "depth_encoding": "uint16 PNG, metres = value * depth_scale_m, 0 = no return",
        "toolkit_version": importlib.metadata.version("push-to-see"),
    }
    dataset = writer.finalize_dataset(dataset_dir, ctx.run_dir, [shard], seed, metadata)
    report = writer.validate_dataset(dataset_dir)
    if not report.ok:
        raise DatasetError(report.summary())
    ctx.log.info("layouts: %s (%s)", dataset_dir, dataset["counts"])


def _plain(cfg) -> dict:
    return {
        k: list(v) if isinstance(v, tuple) else v
        for k, v in dataclasses.asdict(cfg).items()
        if k != "workers"
    }
