"""Make the fixed benchmark heaps (design section 10), deterministically:

    Task 1: 28 objects of `parts` drawn from 15 of its 18 types (at most 4 of a type)
    Task 2: 30 objects of `blocks` drawn from its 8 types

    .venv/bin/python scripts/make_benchmark_heaps.py [--heaps 10] [--out data/benchmark] [--freeze]
    .venv/bin/python scripts/make_benchmark_heaps.py --preset smoke --heaps 2 --out data/benchmark/smoke

Heap i of a task is seeded by SeedSequence([task, i]) (a rejected attempt moves on to the next
derived seed), settled with datagen's drop-and-settle and saved as JSON with object names, asset
hashes and poses (pushdqn.heaps). The heaps are made of the frozen meshes of their object sets
(`--objects-dir`, default data/benchmark/objects/benchmark-<set>, what the benchmark loads);
`--freeze` first writes those frozen copies anew from the procedural sets as the installed
geometry libraries build them (a deliberate change of the benchmark: every heap must then be
remade). The frozen sets are decomposed through the `objects` stage with the preset's settings
(default: paper, which the cpu preset shares); the smoke preset's coarse decomposition has its
own two heaps per task under data/benchmark/smoke.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

import datagen  # noqa: E402, F401  (GL backend before mujoco)
from datagen.frozen import GEOMETRY_DISTRIBUTIONS, freeze_set  # noqa: E402
from datagen.object_sets import load_set  # noqa: E402
from datagen.objects import load_assets  # noqa: E402
from datagen.scene import CompiledScene  # noqa: E402
from datagen.sim import HeapSim  # noqa: E402
from pipelines import cache, runner  # noqa: E402
from pipelines import config as config_mod  # noqa: E402
from pipelines.stages import STAGES, frozen_objects_config  # noqa: E402
from pushdqn.heaps import frozen_set_name, heap_document, save_heap  # noqa: E402

TASKS = {
    # task: (object set, objects per heap, types per heap)
    1: ("parts", 28, 15),
    2: ("blocks", 30, 8),
}
MAX_ATTEMPTS = 20


def choose(
    scene: CompiledScene, n_objects: int, n_types: int, rng: np.random.Generator
) -> list[int]:
    """n_objects instances from n_types randomly chosen types, every chosen type at least once."""
    types = sorted(rng.choice(len(scene.assets), size=n_types, replace=False).tolist())
    free = {k: scene.instances_of(k) for k in types}
    chosen = [free[k].pop(0) for k in types]
    while len(chosen) < n_objects:
        left = [k for k in types if free[k]]
        chosen.append(free[left[int(rng.integers(len(left)))]].pop(0))
    rng.shuffle(chosen)
    return chosen


def make_task(
    task: int, heaps: int, out: Path, preset: str, overrides: list[str], freeze: bool
) -> None:
    set_name, n_objects, n_types = TASKS[task]
    cfg = config_mod.load_config(preset, overrides=overrides)
    objects_dir = Path(cfg.pushdqn_eval.objects_dir)
    if freeze:
        builtin = load_set(set_name, Path(cfg.objects.objects_root))
        versions = cache.package_versions(GEOMETRY_DISTRIBUTIONS)
        manifest = freeze_set(builtin, objects_dir, frozen_set_name(set_name), versions)
        print(f"froze {manifest}")
    plan = runner.run_stage(STAGES, frozen_objects_config(cfg, set_name), "objects")
    sim = HeapSim(load_assets(plan[-1].run_dir), cfg.datagen)
    try:
        for i in range(heaps):
            for attempt in range(MAX_ATTEMPTS):
                rng = np.random.default_rng(np.random.SeedSequence([task, i, attempt]))
                chosen = choose(sim.scene, n_objects, n_types, rng)
                if sim.drop(chosen, rng).ok:
                    break
            else:
                raise SystemExit(f"task {task} heap {i}: no stable heap in {MAX_ATTEMPTS} attempts")
            doc = heap_document(
                sim.scene,
                sim.data,
                sim.active,
                task=task,
                object_set=set_name,
                seed=[task, i, attempt],
                types=len({sim.scene.instances[k].asset_index for k in sim.active}),
            )
            path = out / f"task{task}" / f"heap_{i:02d}.json"
            save_heap(path, doc)
            print(f"{path}: {doc['n_objects']} objects of {doc['types']} types (attempt {attempt})")
    finally:
        sim.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--heaps", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("data/benchmark"))
    parser.add_argument("--tasks", type=int, nargs="+", default=sorted(TASKS))
    parser.add_argument("--preset", default="paper", help="config preset of the object sets")
    parser.add_argument(
        "--set", action="append", default=[], help="config override (e.g. cache_root=...)"
    )
    parser.add_argument(
        "--freeze",
        action="store_true",
        help="first write the frozen meshes anew from the procedural sets (pushdqn_eval.objects_dir)",
    )
    args = parser.parse_args()
    for task in args.tasks:
        make_task(task, args.heaps, args.out, args.preset, args.set, args.freeze)


if __name__ == "__main__":
    main()
