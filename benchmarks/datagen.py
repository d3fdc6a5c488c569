"""Datagen speed and quality: scenes/hour, time per phase, worker scaling, penetration.

    .venv/bin/python benchmarks/datagen.py [--scenes 40] [--image-size 1024] [--set parts]

Decomposes the object set through the `objects` stage (cached), then makes the same scenes
(24-32 objects, seeds 0..N-1) once with one worker in this process and once with a pool of two,
and prints one JSON document. Nothing here is asserted: the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# `datagen` package: drop that entry before importing the toolkit.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import multiprocessing
import os
import platform
import tempfile
import time
from dataclasses import replace

import datagen  # noqa: F401  (GL backend before mujoco)
from datagen import writer
from datagen.generate import HeapWorker
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES


def _machine() -> dict:
    return {
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
    }


def _worker_run(args: tuple) -> dict:
    objects_dir, cfg, shards, out = args
    worker = HeapWorker.from_objects_run(Path(objects_dir), cfg, seed=0)
    try:
        for shard in shards:
            worker.run_shard(shard, Path(out))
    finally:
        worker.close()
    return worker.times.as_dict()


def _prepare(out: Path) -> None:
    for sub in ("depth", "scenes", "annotations"):
        (out / writer.DATASET_DIR / sub).mkdir(parents=True, exist_ok=True)


def bench_one_worker(objects_dir: Path, cfg, shards, out: Path) -> dict:
    _prepare(out)
    t0 = time.perf_counter()
    worker = HeapWorker.from_objects_run(objects_dir, cfg, seed=0)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    for shard in shards:
        worker.run_shard(shard, out)
    wall = time.perf_counter() - t0
    worker.close()
    times = worker.times.as_dict()
    n = times["scenes"]
    return {
        "workers": 1,
        "setup_s": round(setup, 3),
        "wall_s": round(wall, 3),
        "scenes_per_hour": round(n / wall * 3600, 1),
        "per_scene_s": {
            k.removesuffix("_s"): round(times[k] / n, 4)
            for k in ("physics_s", "render_s", "encode_s", "write_s")
        },
        "physics_steps_per_scene": round(times["steps"] / n, 1),
        "rejected_attempts": times["rejected"],
        "max_penetration_mm": round(times["max_penetration_m"] * 1000, 3),
        "mean_max_penetration_mm": round(times["mean_penetration_m"] * 1000, 3),
    }


def bench_two_workers(objects_dir: Path, cfg, shards, out: Path) -> dict:
    _prepare(out)
    halves = [shards[0::2], shards[1::2]]
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        results = pool.map(_worker_run, [(str(objects_dir), cfg, h, str(out)) for h in halves])
    wall = time.perf_counter() - t0  # includes starting the two processes (~2-3 s)
    n = sum(r["scenes"] for r in results)
    return {"workers": 2, "wall_s": round(wall, 3), "scenes_per_hour": round(n / wall * 3600, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--image-size", type=int, default=1024)
    parser.add_argument("--set", default="parts", help="object set")
    parser.add_argument(
        "--preset", default="paper", help="preset whose objects/datagen settings are used"
    )
    args = parser.parse_args()

    cfg = config_mod.load_config(
        args.preset, overrides=[f"objects.set={args.set}", f"datagen.objects={args.set}"]
    )
    plan = runner.run_stage(STAGES, cfg, "objects", echo=lambda _: None)
    objects_dir = plan[-1].run_dir
    dcfg = replace(cfg.datagen, image_size=args.image_size, scenes=args.scenes, shard_size=5)
    shards = writer.plan_shards(args.scenes, dcfg.shard_size)

    with tempfile.TemporaryDirectory() as tmp:
        one = bench_one_worker(objects_dir, dcfg, shards, Path(tmp) / "one")
        two = bench_two_workers(objects_dir, dcfg, shards, Path(tmp) / "two")
    report = {
        "benchmark": "datagen",
        "machine": _machine(),
        "object_set": args.set,
        "image_size": args.image_size,
        "objects_per_scene": [dcfg.min_objects, dcfg.max_objects],
        "scenes": args.scenes,
        "one_worker": one,
        "two_workers": two,
        "scaling_2_vs_1": round(two["scenes_per_hour"] / one["scenes_per_hour"], 3),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
