"""The `datagen` stage, as the pipeline runner calls it (the `objects` stage: datagen.objects_stage)."""

from __future__ import annotations

from pathlib import Path

from datagen.shard_worker import close_worker, init_worker, run_shard

# Config keys that say where and on how many processes scenes are made, not what they are.
RUN_PLACE_KEYS = ("workers", "executor", "ray_address")


def run_datagen(ctx) -> None:
    """`datagen`: generate the dataset shard by shard (resuming at unfinished shards), merge the
    shard files once, validate, and record timings."""
    import importlib.metadata
    import multiprocessing
    import os
    import time

    from tqdm import tqdm

    from datagen import coco, writer
    from datagen.errors import DatasetError
    from datagen.objects import load_assets
    from datagen.sim import camera_of

    cfg = ctx.config.datagen
    seed = ctx.config.seed
    objects_dir = ctx.upstream["objects"]
    dataset_dir = ctx.run_dir / writer.DATASET_DIR
    for sub in ("depth", "scenes", "annotations") + (("rgb",) if cfg.write_rgb else ()):
        (dataset_dir / sub).mkdir(parents=True, exist_ok=True)

    shards = writer.plan_shards(cfg.scenes, cfg.shard_size)
    todo = [s for s in shards if not writer.shard_path(ctx.run_dir, s).is_file()]
    done_scenes = cfg.scenes - sum(len(s.scene_indices) for s in todo)
    if done_scenes:
        ctx.log.info(
            "resuming: %d of %d scenes already in finished shards", done_scenes, cfg.scenes
        )
    n_workers = max(1, min(cfg.workers or os.cpu_count() or 1, len(todo)))
    ctx.log.info(
        "%d scenes to make in %d shards %s",
        cfg.scenes - done_scenes,
        len(todo),
        "on Ray" if cfg.executor == "ray" else f"with {n_workers} worker(s)",
    )

    totals: dict[str, float] = {}
    started = time.monotonic()
    made = 0
    bar = tqdm(
        total=cfg.scenes, initial=done_scenes, unit="scene", dynamic_ncols=True, disable=None
    )

    def record(n: int, times: dict) -> None:
        nonlocal done_scenes, made
        done_scenes += n
        made += n
        for key, value in times.items():
            if key.startswith("max_"):
                totals[key] = max(totals.get(key, 0.0), value)
            elif not key.startswith("mean_"):
                totals[key] = totals.get(key, 0.0) + value
        rate = made / max(time.monotonic() - started, 1e-9) * 3600.0
        eta_s = (cfg.scenes - done_scenes) / rate * 3600.0 if rate > 0 else float("inf")
        bar.update(n)
        bar.set_postfix_str(f"{rate:,.0f} scenes/h")
        if bar.disable:  # not a terminal: a log line per shard instead of a bar
            ctx.log.info(
                "%d/%d scenes, %.0f scenes/h, ETA %s", done_scenes, cfg.scenes, rate, _hms(eta_s)
            )
        ctx.report_progress(done_scenes, cfg.scenes, "scenes", force=True)

    jobs = [(shard, str(Path(ctx.run_dir).resolve())) for shard in todo]
    try:
        if cfg.executor == "ray":
            from datagen import ray_executor

            n_workers = ray_executor.run_shards(jobs, Path(objects_dir), cfg, seed, record)
            ctx.log.info("made %d shards on %d Ray actors", len(jobs), n_workers)
        elif n_workers == 1:
            init_worker(str(objects_dir), cfg, seed, in_pool=False)
            try:
                for job in jobs:
                    _, n, times = run_shard(job)
                    record(n, times)
            finally:
                close_worker()
        elif jobs:
            # spawn, not fork: each worker owns its GL context and MuJoCo model.
            ctx_mp = multiprocessing.get_context("spawn")
            with ctx_mp.Pool(
                n_workers, initializer=init_worker, initargs=(str(objects_dir), cfg, seed)
            ) as pool:
                for _, n, times in pool.imap_unordered(run_shard, jobs):
                    record(n, times)
    finally:
        bar.close()
    wall = time.monotonic() - started

    assets = load_assets(objects_dir)
    metadata = {
        "name": f"{cfg.objects}-seed{seed}-{cfg.scenes}",
        "seed": seed,
        # Without where it ran: that changes how fast, never what (timings_*.json has it).
        "config": {k: v for k, v in _plain(cfg).items() if k not in RUN_PLACE_KEYS},
        "object_set": {
            "name": cfg.objects,
            "objects_run": str(objects_dir.name),
            "objects": [
                {"name": a.name, "asset_hash": a.asset_hash, "mass_kg": a.mass_kg} for a in assets
            ],
        },
        "camera": camera_of(cfg).to_json(),
        "depth_scale_m": cfg.depth_scale_m,
        "depth_encoding": "uint16 PNG, metres = value * depth_scale_m, 0 = no return",
        "toolkit_version": importlib.metadata.version("push-to-see"),
    }
    dataset = writer.finalize_dataset(dataset_dir, ctx.run_dir, shards, seed, metadata)
    report = writer.validate_dataset(dataset_dir)
    if not report.ok:
        raise DatasetError(report.summary())
    ctx.log.info(report.summary())
    if made:
        timings = {
            "scenes_made": made,
            "executor": cfg.executor,
            "workers": n_workers,
            "wall_s": round(wall, 3),
            "scenes_per_hour": round(made / wall * 3600.0, 1),
            **{k: round(v, 6) for k, v in totals.items()},
        }
        coco.write_json_atomic(ctx.run_dir / f"timings_{int(time.time())}.json", timings)
        ctx.log.info(
            "made %d scenes in %.1f s (%.0f scenes/h)", made, wall, timings["scenes_per_hour"]
        )
    ctx.log.info("dataset: %s (%s)", dataset_dir, dataset["counts"])


def _hms(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _plain(cfg) -> dict:
    from dataclasses import asdict

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}
