"""One scene-making worker per process (a local pool process or a Ray actor): the datagen stage
hands it shards; it keeps one HeapWorker (a compiled scene and a GL context) for all of them."""

from __future__ import annotations

from pathlib import Path

_WORKER = None  # one HeapWorker per pool process


def init_worker(objects_dir: str, cfg, seed: int, in_pool: bool = True) -> None:
    global _WORKER
    import signal

    from datagen.generate import HeapWorker

    if in_pool:
        # Ctrl-C is the parent's to handle: it stops the pool; a worker dying mid-task of a
        # KeyboardInterrupt would just be replaced by a fresh one.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER = HeapWorker.from_objects_run(Path(objects_dir), cfg, seed)


def run_shard(job) -> tuple[int, int, dict]:
    shard, run_dir = job
    _WORKER.times = type(_WORKER.times)()
    _WORKER.run_shard(shard, Path(run_dir))
    return shard.index, len(shard.scene_indices), _WORKER.times.as_dict()


def close_worker() -> None:
    if _WORKER is not None:
        _WORKER.close()
