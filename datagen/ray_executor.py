"""Datagen shards as Ray tasks (`datagen.executor = "ray"`), on a running cluster or a local one.

Each Ray actor is one scene worker (a HeapWorker, as in the local pool: one compiled scene and
one GL context per process), and the driver hands the unfinished shards round the actors. What
the local pool guarantees holds here because nothing depends on where a shard runs: scene i is
made from (seed, i) alone, a shard's files are written under temporary names and renamed, and a
shard is done when its shard file exists. So the dataset is byte-identical to a local run's, a
killed driver resumes at the unfinished shards (run the same command again), and a task whose
worker was lost is retried on another.

The run folder must be on storage every node sees at the same path (an NFS or other shared
mount): actors write the scenes straight into it. Ray is an optional dependency
(`pip install push-to-see[ray]`); nothing else imports it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

from datagen import shard_worker
from datagen.errors import DatasetError

# A lost worker's actor is restarted and its shard retried this many times before the run
# fails; the shard's partial files are overwritten with the same bytes.
MAX_RESTARTS = 3


class _ShardActor:
    """One scene worker in a Ray worker process (datagen.shard_worker)."""

    def __init__(self, objects_dir: str, cfg, seed: int) -> None:
        shard_worker.init_worker(objects_dir, cfg, seed, in_pool=False)

    def run(self, job) -> tuple[int, int, dict]:
        return shard_worker.run_shard(job)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise DatasetError(
            "datagen.executor = 'ray' needs Ray: pip install 'push-to-see[ray]' (or set "
            "datagen.executor=local)"
        ) from exc
    return ray


def connect(address: str, workers: int):
    """ray.init on `address` (else RAY_ADDRESS, else a local cluster of `workers` CPUs, 0: all
    cores), unless this process is connected already. Returns the ray module."""
    ray = _import_ray()
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS", "")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or None, include_dashboard=False, log_to_driver=False)
    return ray


def run_shards(
    jobs: Sequence[tuple],
    objects_dir: Path,
    cfg,
    seed: int,
    record: Callable[[int, dict], None],
) -> int:
    """Make every job's shard on Ray actors, calling record(scenes, times) as each finishes;
    returns the number of actors. A task's error is raised as the error the shard raised
    (a SimulationError names its scene)."""
    ray = connect(cfg.ray_address, cfg.workers)
    if not jobs:
        return 0
    cpus = int(ray.cluster_resources().get("CPU", 1))
    n_actors = max(1, min(cfg.workers or cpus, cpus, len(jobs)))
    actor_class = ray.remote(num_cpus=1, max_restarts=MAX_RESTARTS, max_task_retries=MAX_RESTARTS)(
        _ShardActor
    )
    actors = [
        actor_class.remote(str(Path(objects_dir).resolve()), cfg, seed) for _ in range(n_actors)
    ]
    pool = ray.util.ActorPool(actors)
    try:
        for _, n, times in pool.map_unordered(lambda actor, job: actor.run.remote(job), jobs):
            record(n, times)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause if isinstance(exc.cause, Exception) else None
        raise (cause or exc) from None
    finally:
        for actor in actors:
            ray.kill(actor)
    return n_actors
