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
from common.layouts_format import HEAPS_FILE
from datagen.stage import RUN_PLACE_KEYS

SPLIT_FRACTIONS = (0.0, 0.0, 1.0)  # train, val, test: all in common.layouts_format.LAYOUT_SPLIT


def run_layouts(ctx) -> None:
    """`layouts`: make cfg.layouts.count layouts with the datagen settings (camera, physics,
    objects per scene), write them as one shard, merge and validate."""
    from datagen.layouts import LayoutWorker
    from datagen.objects import load_assets

    layouts = ctx.config.layouts
    objects_dir = Path(ctx.upstream["objects"])
    worker = LayoutWorker(load_assets(objects_dir), ctx.config.datagen, ctx.config.seed)
    worker.layouts = layouts
    try:
        worker.plan(ctx.config.seed, layouts.count)
        name = f"{ctx.config.datagen.objects}-layouts-seed{ctx.config.seed}-{layouts.count}"
        write_layouts(worker, ctx.run_dir, name, objects_dir.name, ctx.log)
    finally:
        worker.close()


EVAL_MASKRG_KIND = "singulated layouts (datagen.layouts): the M ceiling of eval-maskrg"


def write_layouts(
    worker, run_dir: Path, name: str, objects_run: str, log, kind: str = EVAL_MASKRG_KIND
) -> dict:
    """Make the layouts `worker` planned (LayoutWorker.plan or plan_heaps) into the dataset
    folder run_dir/dataset, as one shard (kept: a rerun only merges), with layout_heaps.json;
    merge and validate it. Returns dataset.json's content."""
    from datagen import writer
    from datagen.errors import DatasetError
    from datagen.sim import camera_of

    planned, seed = worker.planned, worker.seed
    cfg = dataclasses.replace(worker.cfg, scenes=len(planned), split_fractions=SPLIT_FRACTIONS)
    worker.cfg = cfg
    dataset_dir = Path(run_dir) / writer.DATASET_DIR
    for sub in ("depth", "scenes", "annotations") + (("rgb",) if cfg.write_rgb else ()):
        (dataset_dir / sub).mkdir(parents=True, exist_ok=True)
    (shard,) = writer.plan_shards(len(planned), len(planned))
    if writer.read_shard(run_dir, shard) is None:
        log.info(
            "laying out the objects of %d heaps of set '%s' apart: %d layouts of at most %d",
            len({p.heap for p in planned}),
            cfg.objects,
            len(planned),
            worker.capacity(),
        )
        worker.run_shard(shard, run_dir)
    heaps = [
        {"scene_index": i, "heap": p.heap, "part": p.part, "heap_objects": p.heap_objects}
        for i, p in enumerate(planned)
    ]
    n_heaps = len({p.heap for p in planned})
    write_json_atomic(dataset_dir / HEAPS_FILE, {"heaps": n_heaps, "layouts": heaps})
    metadata = {
        "name": name,
        "seed": seed,
        "kind": kind,
        "config": generation_settings(cfg),
        "layouts": generation_settings(worker.layouts),
        "object_set": {"name": cfg.objects, "objects_run": objects_run},
        "camera": camera_of(cfg).to_json(),
        "depth_scale_m": cfg.depth_scale_m,
        "depth_encoding": "uint16 PNG, metres = value * depth_scale_m, 0 = no return",
        "toolkit_version": importlib.metadata.version("push-to-see"),
    }
    dataset = writer.finalize_dataset(dataset_dir, run_dir, [shard], seed, metadata)
    report = writer.validate_dataset(dataset_dir)
    if not report.ok:
        raise DatasetError(report.summary())
    log.info("layouts: %s (%s)", dataset_dir, dataset["counts"])
    return dataset


def generation_settings(cfg) -> dict:
    """A config's settings as plain values, less where it runs (datagen.stage.RUN_PLACE_KEYS:
    workers and executor change how fast, never what is made). What a folder of generated
    scenes is named and checked by."""
    return {
        k: list(v) if isinstance(v, tuple) else v
        for k, v in dataclasses.asdict(cfg).items()
        if k not in RUN_PLACE_KEYS
    }
