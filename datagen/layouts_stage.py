"""The `layouts` stage, as the pipeline runner calls it: singulated layouts of the dataset's
object set, written as a dataset folder whose test split holds every layout.

A dataset folder like any other (`pipelines validate` and `pipelines view` read it), plus
`layout_heaps.json`: which heap each layout shows and how many objects that heap has, so that
eval-maskrg scores the scorer per heap (the M ceiling). Small (layouts.count heaps, 20 by
default, about 3 layouts each) and made in one shard, after which a rerun has nothing to do.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
from pathlib import Path

from common.files import write_json_atomic

SPLIT_FRACTIONS = (0.0, 0.0, 1.0)  # every layout in the test split
HEAPS_FILE = "layout_heaps.json"  # scene index -> heap, part, objects in the heap


def run_layouts(ctx) -> None:
    """`layouts`: make cfg.layouts.count layouts with the datagen settings (camera, physics,
    objects per scene), write them as one shard, merge and validate."""
    from datagen import writer
    from datagen.errors import DatasetError
    from datagen.layouts import LayoutWorker
    from datagen.objects import load_assets
    from datagen.sim import camera_of

    layouts = ctx.config.layouts
    seed = ctx.config.seed
    objects_dir = Path(ctx.upstream["objects"])
    dataset_dir = ctx.run_dir / writer.DATASET_DIR
    worker = LayoutWorker(load_assets(objects_dir), ctx.config.datagen, seed)
    worker.layouts = layouts
    try:
        planned = worker.plan(seed, layouts.count)
        cfg = dataclasses.replace(
            ctx.config.datagen, scenes=len(planned), split_fractions=SPLIT_FRACTIONS
        )
        worker.cfg = cfg
        for sub in ("depth", "scenes", "annotations") + (("rgb",) if cfg.write_rgb else ()):
            (dataset_dir / sub).mkdir(parents=True, exist_ok=True)
        (shard,) = writer.plan_shards(len(planned), len(planned))
        if writer.read_shard(ctx.run_dir, shard) is None:
            ctx.log.info(
                "laying out the objects of %d heaps of set '%s' apart: %d layouts of at most %d",
                layouts.count,
                cfg.objects,
                len(planned),
                worker.capacity(),
            )
            worker.run_shard(shard, ctx.run_dir)
    finally:
        worker.close()
    heaps = [
        {"scene_index": i, "heap": p.heap, "part": p.part, "heap_objects": p.heap_objects}
        for i, p in enumerate(planned)
    ]
    write_json_atomic(dataset_dir / HEAPS_FILE, {"heaps": layouts.count, "layouts": heaps})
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
