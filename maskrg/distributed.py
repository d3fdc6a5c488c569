"""Data-parallel training on one machine with torch.distributed: the calling process is rank
0, ranks 1..N-1 are spawned processes; gloo on CPU, NCCL with one GPU per rank on CUDA.

Rank 0 keeps the stage's log and progress and alone writes checkpoints and logs; every rank
reads the same checkpoint on resume. A spawned rank logs to `rank<R>.log` in the run folder.
"""

from __future__ import annotations

import logging
import os
import socket
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from maskrg.errors import TrainingError

# Validation runs on rank 0 while the others wait at a barrier: a long one must not time out.
COLLECTIVE_TIMEOUT = timedelta(hours=4)


@dataclass(frozen=True)
class Ranks:
    """This process's place in a data-parallel run (rank 0 of 1: not distributed)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def rank_device(device: torch.device, ranks: Ranks) -> torch.device:
    """Rank r trains on GPU r of a CUDA machine; on CPU every rank shares the cores."""
    if device.type != "cuda" or not ranks.distributed:
        return device
    if torch.cuda.device_count() < ranks.world:
        raise TrainingError(
            f"maskrg.processes={ranks.world} needs a GPU per process, this machine has "
            f"{torch.cuda.device_count()}: lower maskrg.processes"
        )
    torch.cuda.set_device(ranks.rank)
    return torch.device("cuda", ranks.rank)


def rank_threads(threads: int, ranks: Ranks) -> int:
    """Each rank's share of the intra-op threads (threads 0: every core)."""
    total = threads or os.cpu_count() or 1
    return max(1, total // ranks.world)


def mean_over_ranks(values: torch.Tensor, ranks: Ranks) -> torch.Tensor:
    """The mean of `values` over every rank (itself when not distributed)."""
    if not ranks.distributed:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / ranks.world


def barrier(ranks: Ranks) -> None:
    if ranks.distributed:
        dist.barrier()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _join(rank: int, world: int, address: str, backend: str) -> None:
    dist.init_process_group(
        backend, init_method=address, rank=rank, world_size=world, timeout=COLLECTIVE_TIMEOUT
    )


def _spawned_rank(
    rank: int, world: int, address: str, backend: str, log_dir: str, fn: Callable, args: tuple
) -> None:
    log = logging.getLogger(f"maskrg.rank{rank}")
    log.propagate = False
    handler = logging.FileHandler(Path(log_dir) / f"rank{rank}.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        _join(rank, world, address, backend)
        fn(*args, log=log, ranks=Ranks(rank, world))
    except BaseException:
        log.error("rank %d failed:\n%s", rank, traceback.format_exc())
        raise
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def run_ranks(
    world: int, backend: str, log_dir: Path, fn: Callable, args: tuple, log, **main_kwargs
):
    """fn(*args, log=..., ranks=...) on `world` ranks: rank 0 here with `log` and
    `main_kwargs`, the others in spawned processes (args must pickle). Returns rank 0's
    result. A rank that failed is an error naming its log; rank 0's own errors of training
    (TrainingError: every rank raises them together) come through as they are."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    context = mp.get_context("spawn")
    children = [
        context.Process(
            target=_spawned_rank, args=(rank, world, address, backend, str(log_dir), fn, args)
        )
        for rank in range(1, world)
    ]
    for child in children:
        child.start()
    error: BaseException | None = None
    result = None
    try:
        _join(0, world, address, backend)
        result = fn(*args, log=log, ranks=Ranks(0, world), **main_kwargs)
    except BaseException as exc:  # the children are joined before anything is raised
        error = exc
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
        for child in children:
            child.join(timeout=60)
            if child.is_alive():
                child.terminate()
                child.join()
    failed = [rank for rank, child in enumerate(children, 1) if child.exitcode != 0]
    if isinstance(error, TrainingError) or (error is not None and not failed):
        raise error
    if failed:
        raise TrainingError(
            f"training rank(s) {failed} failed: see rank<R>.log in {log_dir}. The checkpoints "
            "written so far are kept; run the stage again to resume"
        ) from error
    return result
