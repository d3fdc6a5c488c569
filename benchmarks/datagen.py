"""Datagen speed and quality: scenes/hour, time per phase, worker scaling, penetration, rest.

    .venv/bin/python benchmarks/datagen.py [--scenes 40] [--image-size 1024] [--set parts]
        [--preset paper] [--vary KEY=VALUE ...] [--model-opt KEY=VALUE ...] [--ray]
        [--out benchmarks/results/datagen_2vcpu_1024.json]

Decomposes the object set through the `objects` stage (cached), then makes the same scenes
(24-32 objects, seeds 0..N-1) with one worker in this process under each physics setting of
PHYSICS (the generator before the physics-speed work, and today's defaults), then with a pool of
two workers under today's defaults, and prints one JSON document: speeds compare only within it.
`--vary` adds a row of today's defaults with one datagen key changed (one change at a time);
`--ray` makes the two-worker shards again on a local Ray (datagen.executor = "ray").
Every row after "today" also says how many of its heaps are exactly today's (same objects, same
poses): a change that only rejects doomed attempts sooner keeps them all.
For every heap it also measures rest: everything awake, one second more of simulation, the
largest move and turn of any object, under the rest proof's solver and without noslip.
Nothing here is asserted: the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# `datagen` package: drop that entry before importing the toolkit.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import hashlib
import json
import multiprocessing
import tempfile
import time
from collections import Counter
from dataclasses import replace

import numpy as np

import datagen  # noqa: F401  (GL backend before mujoco)
from common.files import write_json_atomic
from common.machine import machine
from datagen import coco, physics, writer
from datagen.config import PHYSICS_BEFORE_SPEED_WORK
from datagen.generate import HeapWorker
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES

# The generator before the physics-speed work and today's defaults, measured side by side.
PHYSICS = {
    "before": PHYSICS_BEFORE_SPEED_WORK,
    "today": {},
}
REST_CHECK_S = 1.0


def _rest_motion(worker: HeapWorker, noslip_iterations: int) -> tuple[float, float]:
    """Largest move (m) and turn (degrees) of any heap object in REST_CHECK_S of simulation of
    the finished heap (a copy of it) with every body awake throughout and `noslip_iterations`
    noslip iterations per step."""
    with physics.noslip(worker.scene.model, noslip_iterations):
        motion = physics.awake_motion(worker.scene, worker.data, worker.active, REST_CHECK_S)
    return motion.move_m, motion.turn_deg


def _rest_figures(motions: list[tuple[float, float]]) -> dict:
    moves, turns = zip(*motions, strict=True)
    return {
        "largest_move_mm": _quantiles(list(moves), 1000.0),
        "largest_turn_deg": _quantiles(list(turns)),
        "heaps_over_1mm_or_1deg": int(sum(m >= 1e-3 or t >= 1.0 for m, t in motions)),
    }


def _quantiles(values: list[float], scale: float = 1.0) -> dict:
    v = np.asarray(values) * scale
    return {
        "mean": round(float(v.mean()), 3),
        **{f"p{q}": round(float(np.quantile(v, q / 100)), 3) for q in (10, 50, 90)},
        "max": round(float(v.max()), 3),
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


def bench_one_worker(
    objects_dir: Path, cfg, shards, out: Path, model_opt: dict | None = None
) -> dict:
    """Make every shard's scenes in this process; rest is measured after each scene (outside
    the timed phases). `model_opt` sets MuJoCo options that have no datagen key (e.g.
    noslip_iterations) on the compiled model, to measure them before they become settings."""
    _prepare(out)
    t0 = time.perf_counter()
    worker = HeapWorker.from_objects_run(objects_dir, cfg, seed=0)
    for key, value in (model_opt or {}).items():
        setattr(worker.scene.model.opt, key, value)
    setup = time.perf_counter() - t0
    # Rest is checked under the solver that proved it (the proof's noslip iterations) and
    # under plain soft contacts (what the push environment simulates).
    solvers = {"proof_solver": cfg.rest_noslip_iterations, "no_noslip": 0}
    motions: dict[str, list] = {name: [] for name in solvers}
    stats, wall, reasons, heaps = [], 0.0, Counter(), []
    for shard in shards:
        for index in shard.scene_indices:
            t0 = time.perf_counter()
            record, frame = worker.make_scene(index)
            wall += time.perf_counter() - t0
            reasons.update(r["reason"] for r in record.rejected_attempts)
            heaps.append(_heap_digest(record.objects))
            for name, iterations in solvers.items():
                motions[name].append(_rest_motion(worker, iterations))
            names = {o["instance_id"]: o["name"] for o in record.objects}
            full = {o["instance_id"]: o["unoccluded_pixels"] for o in record.objects}
            annotations = coco.annotate_instances(frame.instance_ids, names, full)
            stats.append(
                {
                    "n_objects": len(record.objects),
                    "visible_fractions": writer.scene_stats(record, annotations)[
                        "visible_fractions"
                    ],
                    "heap_height_m": cfg.camera_height_m - float(np.nanmin(frame.depth_m)),
                }
            )
    worker.close()
    times = worker.times.as_dict()
    n = len(stats)  # make_scene (not run_shard) ran: count the scenes here
    return {
        "workers": 1,
        "setup_s": round(setup, 3),
        "wall_s": round(wall, 3),
        "scenes_per_hour": round(n / wall * 3600, 1),
        "per_scene_s": {
            k.removesuffix("_s"): round(times[k] / n, 4) for k in ("physics_s", "render_s")
        },
        "physics_steps_per_scene": round(times["steps"] / n, 1),
        "rejected_attempts": times["rejected"],
        "rejected_by_reason": dict(sorted(reasons.items())),
        "max_penetration_mm": round(times["max_penetration_m"] * 1000, 3),
        "mean_max_penetration_mm": round(times["mean_penetration_m"] * 1000, 3),
        f"rest_{REST_CHECK_S:g}s": {name: _rest_figures(m) for name, m in motions.items()},
        "objects_per_scene_mean": round(float(np.mean([r["n_objects"] for r in stats])), 2),
        "heap_height_m": _quantiles([r["heap_height_m"] for r in stats]),
        "visible_fraction": _quantiles([f for r in stats for f in r["visible_fractions"]]),
        "heaps": heaps,  # main() compares them with today's and drops them
    }


def _heap_digest(objects: list[dict]) -> str:
    """One heap's objects and their exact settled poses, as a digest."""
    poses = [(o["name"], o["position_m"], o["quaternion_wxyz"]) for o in objects]
    return hashlib.sha256(json.dumps(poses).encode()).hexdigest()


def bench_two_workers(objects_dir: Path, cfg, shards, out: Path) -> dict:
    _prepare(out)
    halves = [shards[0::2], shards[1::2]]
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        results = pool.map(_worker_run, [(str(objects_dir), cfg, h, str(out)) for h in halves])
    wall = time.perf_counter() - t0  # includes starting the two processes (~2-3 s)
    n = sum(r["scenes"] for r in results)
    return {"workers": 2, "wall_s": round(wall, 3), "scenes_per_hour": round(n / wall * 3600, 1)}


def _parse(value: str):
    """A --vary value: an int, a float, a bool or a comma-separated tuple of floats."""
    if "," in value:
        return tuple(float(v) for v in value.split(","))
    if value in ("true", "false"):
        return value == "true"
    return float(value) if "." in value or "e" in value else int(value)


def bench_two_workers_ray(objects_dir: Path, cfg, shards, out: Path) -> dict:
    """The same shards as bench_two_workers on two Ray actors of a local Ray (the datagen
    stage's executor), with the time to start Ray apart."""
    from datagen import ray_executor

    _prepare(out)
    t0 = time.perf_counter()
    ray = ray_executor.connect("", 2)
    start = time.perf_counter() - t0
    jobs = [(shard, str(out.resolve())) for shard in shards]
    made = []
    t0 = time.perf_counter()
    ray_executor.run_shards(
        jobs, objects_dir, replace(cfg, executor="ray", workers=2), 0, lambda n, _: made.append(n)
    )
    wall = time.perf_counter() - t0  # includes starting the two actors
    ray.shutdown()
    n = sum(made)
    return {
        "workers": 2,
        "ray_start_s": round(start, 3),
        "wall_s": round(wall, 3),
        "scenes_per_hour": round(n / wall * 3600, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--image-size", type=int, default=1024)
    parser.add_argument("--set", default="parts", help="object set")
    parser.add_argument(
        "--preset", default="paper", help="preset whose objects/datagen settings are used"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    parser.add_argument(
        "--model-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="also measure today's defaults with this MuJoCo option set (e.g. noslip_iterations=10)",
    )
    parser.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="also measure today's defaults with this one datagen key changed (a row each; "
        "tuples as 0.9,0.95)",
    )
    parser.add_argument(
        "--ray", action="store_true", help="also make the two-worker shards on a local Ray"
    )
    args = parser.parse_args()
    opt_name = "today+" + ",".join(args.model_opt)
    model_opt = {
        k: float(v) if "." in v else int(v) for k, v in (o.split("=", 1) for o in args.model_opt)
    }

    cfg = config_mod.load_config(args.preset, overrides=[f"datagen.objects={args.set}"])
    plan = runner.run_stage(STAGES, cfg, "objects", echo=lambda _: None)
    objects_dir = plan[-1].run_dir
    dcfg = replace(cfg.datagen, image_size=args.image_size, scenes=args.scenes, shard_size=5)
    shards = writer.plan_shards(args.scenes, dcfg.shard_size)

    with tempfile.TemporaryDirectory() as tmp:
        one = {
            name: bench_one_worker(objects_dir, replace(dcfg, **changes), shards, Path(tmp) / name)
            for name, changes in PHYSICS.items()
        }
        for change in args.vary:
            key, value = change.split("=", 1)
            one[f"today, {change}"] = bench_one_worker(
                objects_dir, replace(dcfg, **{key: _parse(value)}), shards, Path(tmp) / key
            )
        if model_opt:
            one[opt_name] = bench_one_worker(
                objects_dir, dcfg, shards, Path(tmp) / "opt", model_opt
            )
        two = bench_two_workers(objects_dir, dcfg, shards, Path(tmp) / "two")
        on_ray = (
            bench_two_workers_ray(objects_dir, dcfg, shards, Path(tmp) / "ray")
            if args.ray
            else None
        )
    before, today = one["before"], one["today"]
    heaps = {name: row.pop("heaps") for name, row in one.items()}
    for name, row in one.items():
        if name not in PHYSICS:
            row["same_heaps_as_today"] = sum(
                a == b for a, b in zip(heaps[name], heaps["today"], strict=True)
            )
    report = {
        "benchmark": "datagen",
        "machine": machine(),
        "preset": args.preset,
        "object_set": args.set,
        "objects_fingerprint": plan[-1].fingerprint,
        "image_size": args.image_size,
        "objects_per_scene": [dcfg.min_objects, dcfg.max_objects],
        "scenes": args.scenes,
        "physics_settings": {name: changes or "defaults" for name, changes in PHYSICS.items()}
        | {f"today, {change}": change for change in args.vary}
        | ({opt_name: {"model.opt": model_opt}} if model_opt else {}),
        "one_worker": one,
        "physics_speedup_today_vs_before": round(
            before["per_scene_s"]["physics"] / today["per_scene_s"]["physics"], 3
        ),
        "scenes_per_hour_today_vs_before": round(
            today["scenes_per_hour"] / before["scenes_per_hour"], 3
        ),
        "two_workers": two,
        "scaling_2_vs_1": round(two["scenes_per_hour"] / today["scenes_per_hour"], 3),
    }
    if on_ray:
        report["two_workers_ray"] = on_ray
        report["ray_overhead_s_per_scene"] = round(
            (on_ray["wall_s"] - two["wall_s"]) / args.scenes, 4
        )
    if args.out:
        write_json_atomic(args.out, report)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
