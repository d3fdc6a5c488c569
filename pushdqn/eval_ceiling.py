"""The M ceiling of each Table I cell: the cell's own benchmark heaps laid out apart, scored by
the benchmark's scorer at the cell's thresholds.

No push can leave a heap easier to segment than its objects lying alone on the table, so a
cell whose success threshold lies above this ceiling cannot be won by any policy with this
scorer; the table prints it beside the policies' rows. Each task's heaps are laid out once
(datagen.layouts, the same objects as the heap files, the eval environment's scene, camera and
physics) into ceiling/task<T>/ of the benchmark's run folder, a layouts dataset kept so that a
resumed benchmark reuses it, and scored at each of the task's conditions by maskrg.ceiling with
the scorer of the episodes (its proposals, the lowest condition's confidence).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pushdqn.config import CONDITIONS
from pushdqn.env import EnvConfig
from pushdqn.errors import BenchmarkError
from pushdqn.eval_config import PushDQNEvalConfig, parse_cell
from pushdqn.eval_plan import heap_object_set, task_heaps

CEILING_DIR = "ceiling"


def conditions_by_task(cfg: PushDQNEvalConfig) -> dict[int, list[int]]:
    """The conditions each task is evaluated under, in cell order."""
    by_task: dict[int, list[int]] = {}
    for cell in cfg.cells:
        task, condition = parse_cell(cell)
        by_task.setdefault(task, []).append(condition)
    return by_task


def lay_out_task(
    heaps: list[Path], objects_dir: Path, datagen_cfg: Any, seed: int, run_dir: Path, log
) -> Path:
    """Lay every heap file's objects out apart (one layouts dataset under run_dir) and return
    its dataset folder; an already finished one is reused."""
    from datagen.layouts import LayoutWorker
    from datagen.layouts_stage import write_layouts
    from datagen.objects import load_assets
    from datagen.writer import DATASET_DIR
    from pushdqn.heaps import load_heap

    worker = LayoutWorker(load_assets(objects_dir), datagen_cfg, seed)
    try:
        worker.plan_heaps([[pose.index for pose in load_heap(h, worker.scene)] for h in heaps])
        name = f"{datagen_cfg.objects}-benchmark-layouts-{len(heaps)}"
        write_layouts(worker, run_dir, name, Path(objects_dir).name, log)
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

    cfg: PushDQNEvalConfig = config.pushdqn_eval
    by_task = conditions_by_task(cfg)
    lowest = min(CONDITIONS[c][0] for conditions in by_task.values() for c in conditions)
    proposals = (cfg.scorer_proposals, cfg.scorer_proposals)
    scorer = Scorer(Path(scorer_checkpoint), lowest, lowest, device=cfg.device, proposals=proposals)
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
        # The eval environment's scene: its instance pool, camera and physics.
        datagen_cfg = dataclasses.replace(
            config.datagen,
            objects=object_set,
            image_size=camera_px,
            min_objects=EnvConfig.min_objects,
            max_objects=EnvConfig.max_objects,
        )
        task_dir = Path(out_dir) / CEILING_DIR / f"task{task}"
        dataset_dir = lay_out_task(
            heaps, Path(objects_dirs[object_set]), datagen_cfg, config.seed, task_dir, log
        )
        section = measure_ceiling(
            scorer.model,
            scorer.preprocessing,
            dataset_dir,
            [CONDITIONS[c] for c in conditions],
            scorer.device,
            scorer.precision,
            log,
        )
        for condition, entry in zip(conditions, section["conditions"], strict=True):
            ceilings[f"task{task}:{condition}"] = {
                **entry,
                "heaps": section["heaps"],
                "layouts": section["layouts"],
            }
    return ceilings
