"""The M ceiling of each Table I cell: the cell's own benchmark heaps laid out apart, scored by
the benchmark's scorer at the cell's thresholds.

A push can at best leave a heap's objects lying apart, so the scorer's M on the heap's objects
lying alone estimates the best a policy can hope for with this scorer (an estimate, not a bound:
a layout shows fewer objects than the heap, in other resting poses); the table prints it beside
the policies' rows. Each task's heaps are laid out once (datagen.layouts with the [layouts]
settings: the same objects as the heap files, the eval environment's camera and physics) into
ceiling/task<T>-<px>px-<key>/ under the output folder, a layouts dataset whose name changes with
everything its images depend on, so that a resume or a second scorer of the same camera size
reuses it. It is scored at each of the task's conditions by maskrg.ceiling with the scorer of the
episodes (its proposals, the lowest condition's confidence).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.files import file_sha256
from datagen.layouts_stage import generation_settings, write_layouts
from pushdqn.config import CONDITIONS
from pushdqn.errors import BenchmarkError
from pushdqn.eval_config import PushDQNEvalConfig, parse_cell
from pushdqn.eval_plan import heap_object_set, task_heaps

CEILING_DIR = "ceiling"
KIND = "singulated layouts of benchmark heaps (pushdqn.eval_ceiling): a Table I cell's M ceiling"


def conditions_by_task(cfg: PushDQNEvalConfig) -> dict[int, list[int]]:
    """The conditions each task is evaluated under, in cell order."""
    by_task: dict[int, list[int]] = {}
    for cell in cfg.cells:
        task, condition = parse_cell(cell)
        by_task.setdefault(task, []).append(condition)
    return by_task


def layouts_key(heaps: list[Path], objects_dir: Path, datagen_cfg: Any, layouts_cfg: Any) -> str:
    """A short hash of what a task's layouts depend on (heap files, decomposition run, datagen
    and layouts settings; the seed is in datagen's layouts stream), for its folder name."""
    identity = {
        "heaps": [file_sha256(h) for h in heaps],
        "objects_run": Path(objects_dir).name,
        "datagen": generation_settings(datagen_cfg),
        "layouts": generation_settings(layouts_cfg),
    }
    text = json.dumps(identity, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def lay_out_task(
    heaps: list[Path],
    objects_dir: Path,
    datagen_cfg: Any,
    layouts_cfg: Any,
    seed: int,
    run_dir: Path,
    log,
) -> Path:
    """Lay every heap file's objects out apart (one layouts dataset under run_dir) and return
    its dataset folder; an already finished one is reused."""
    from datagen.layouts import LayoutWorker
    from datagen.objects import load_assets
    from datagen.writer import DATASET_DIR
    from pushdqn.heaps import load_heap

    worker = LayoutWorker(load_assets(objects_dir), datagen_cfg, seed)
    worker.layouts = layouts_cfg
    try:
        worker.plan_heaps([[pose.index for pose in load_heap(h, worker.scene)] for h in heaps])
        name = f"{datagen_cfg.objects}-benchmark-layouts-{len(heaps)}"
        write_layouts(worker, run_dir, name, Path(objects_dir).name, log, KIND)
    finally:
        worker.close()
    return Path(run_dir) / DATASET_DIR


def measure_cell_ceilings(
    config: Any,
    objects_dirs: Mapping[str, Path],
    scorer_checkpoint: Path,
    out_dir: Path,
    log: logging.Logger,
) -> dict[str, dict]:
    """cell -> its ceiling (maskrg.ceiling's condition entry plus the heap and layout counts)."""
    from common.gl_and_torch import import_triton_before_gl

    import_triton_before_gl()  # the layouts render; the scorer runs torch
    from maskrg.ceiling import measure_ceiling
    from maskrg.scorer import Scorer
    from pushdqn.scoring import check_scorer_camera

    cfg: PushDQNEvalConfig = config.pushdqn_eval
    by_task = conditions_by_task(cfg)
    lowest = min(CONDITIONS[c][0] for conditions in by_task.values() for c in conditions)
    proposals = (cfg.scorer_proposals, cfg.scorer_proposals)
    scorer = Scorer(
        Path(scorer_checkpoint),
        lowest,
        lowest,
        device=cfg.device,
        proposals=proposals,
        mask_rule=cfg.scorer_mask_rule,
    )
    check_scorer_camera(scorer, config.datagen.camera_height_m)
    camera_px = config.pushdqn.camera_px or int(scorer.meta["native_size"])
    ceilings: dict[str, dict] = {}
    for task, conditions in by_task.items():
        heaps = task_heaps(Path(cfg.heaps_dir), task, cfg.heaps)
        sets = sorted({heap_object_set(h) for h in heaps})
        if len(sets) != 1:
            raise BenchmarkError(
                f"the task {task} heaps are made of several object sets ({sets}); a task's "
                "heaps must share one set (scripts/make_benchmark_heaps.py makes them so)"
            )
        (object_set,) = sets
        # The eval environment's camera and physics (its instance pool is each asset's
        # max_instances, as here: the heap files' bodies resolve the same).
        datagen_cfg = dataclasses.replace(config.datagen, objects=object_set, image_size=camera_px)
        objects_dir = Path(objects_dirs[object_set])
        key = layouts_key(heaps, objects_dir, datagen_cfg, config.layouts)
        task_dir = Path(out_dir) / CEILING_DIR / f"task{task}-{camera_px}px-{key}"
        dataset_dir = lay_out_task(
            heaps, objects_dir, datagen_cfg, config.layouts, config.seed, task_dir, log
        )
        section = measure_ceiling(
            scorer.model,
            scorer.preprocessing,
            dataset_dir,
            [CONDITIONS[c] for c in conditions],
            scorer.device,
            scorer.precision,
            log,
            scorer.mask_rule,
        )
        for condition, entry in zip(conditions, section["conditions"], strict=True):
            ceilings[f"task{task}:{condition}"] = {
                **entry,
                "heaps": section["heaps"],
                "layouts": section["layouts"],
            }
    return ceilings
