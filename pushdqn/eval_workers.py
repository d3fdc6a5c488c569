"""Running the benchmark's episodes: in this process, or in a pool of fresh worker processes,
each with its own environment and policies. Jobs already recorded on disk are skipped, so an
interrupted benchmark resumes with the missing episodes only.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from common.gl_and_torch import import_triton_before_gl
from pushdqn.actions import Policy
from pushdqn.eval_config import PushDQNEvalConfig
from pushdqn.eval_episode import execute
from pushdqn.eval_plan import Job, heap_object_set
from pushdqn.eval_policies import make_policy
from pushdqn.eval_records import pending

if TYPE_CHECKING:
    from pushdqn.env import PushEnv

MakeEnv = Callable[[str, int], "PushEnv"]  # (object set, condition) -> environment


class EpisodeWorker:
    """A process's environment (the latest one kept: jobs come grouped by cell) and policies."""

    def __init__(self, make_env: MakeEnv, device: str, threads: int) -> None:
        if threads:
            import torch

            torch.set_num_threads(threads)
        # A worker renders and runs torch: triton first (common/gl_and_torch.py).
        import_triton_before_gl()

        self.make_env, self.device = make_env, device
        self.env_key: tuple[str, int] | None = None
        self.env: PushEnv | None = None
        self.policies: dict[str, Policy] = {}

    def run(self, job: Job, out_dir: Path, max_pushes: int) -> dict:
        key = (heap_object_set(job.heap), job.task_condition[1])
        if key != self.env_key:
            if self.env is not None:
                self.env.close()
            self.env, self.env_key = self.make_env(*key), key
        if job.policy.slug not in self.policies:
            self.policies[job.policy.slug] = make_policy(job.policy, self.device)
        return execute(job, self.env, self.policies[job.policy.slug], out_dir, max_pushes)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


# A pool process's EpisodeWorker. multiprocessing's initializer can leave state for the tasks
# only in the process's globals; it is set in pool processes, never in the parent.
_POOL_WORKER: EpisodeWorker | None = None


def _start_pool_worker(make_env: MakeEnv, device: str, threads: int) -> None:
    global _POOL_WORKER
    _POOL_WORKER = EpisodeWorker(make_env, device, threads)


def _run_in_pool_worker(args: tuple[Job, Path, int]) -> dict:
    if _POOL_WORKER is None:
        raise RuntimeError("_run_in_pool_worker runs in a pool started by run_jobs only")
    return _POOL_WORKER.run(*args)


def _summary_line(record: dict) -> str:
    first, last = record["steps"][0], record["steps"][-1]
    verdict = "success" if record["success"] else "failure"
    return (
        f"{record['policy']} {record['cell']} episode {record['episode']} ({record['heap']}): "
        f"{verdict} after {record['pushes']} pushes, M {first['score']:.3f} -> {last['score']:.3f}"
    )


def run_jobs(
    jobs: list[Job],
    make_env: MakeEnv,
    out_dir: Path,
    cfg: PushDQNEvalConfig,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> None:
    """Run the jobs without a record on disk, in cfg.workers processes."""
    todo = pending(jobs, out_dir)
    done = len(jobs) - len(todo)
    if done:
        log.info("resuming: %d of %d episodes already done", done, len(jobs))
    progress(done, len(jobs))
    if not todo:
        return
    workers = min(cfg.workers, len(todo))
    threads = cfg.threads or max(1, (os.cpu_count() or 1) // workers)
    started = time.perf_counter()

    def finished(record: dict) -> None:
        nonlocal done
        done += 1
        rate = (done - (len(jobs) - len(todo))) / (time.perf_counter() - started) * 3600
        log.info("%s [%d/%d, %.0f episodes/h]", _summary_line(record), done, len(jobs), rate)
        progress(done, len(jobs))

    args = [(job, Path(out_dir), cfg.max_pushes) for job in todo]
    if workers == 1:
        worker = EpisodeWorker(make_env, cfg.device, threads)
        try:
            for a in args:
                finished(worker.run(*a))
        finally:
            worker.close()
        return
    context = multiprocessing.get_context("spawn")  # fresh processes: no inherited GL or torch
    with context.Pool(
        workers, initializer=_start_pool_worker, initargs=(make_env, cfg.device, threads)
    ) as pool:
        for record in pool.imap(_run_in_pool_worker, args):
            finished(record)
