"""The `eval-pushdqn` stage, as the pipeline runner calls it: the Table I benchmark.

The benchmark's tasks use two object sets (Task 1 parts, Task 2 blocks), each decomposed from its
frozen meshes by an `objects` run that the stage graph declares (pipelines.stages) and the runner
builds: the stage finds them as ctx.upstream["objects:<set>"]. Its own module, apart from
pushdqn.stage, so that editing it leaves the training fingerprint alone.
"""

from __future__ import annotations

import logging
from pathlib import Path

from pushdqn.eval_config import PushDQNEvalConfig


def run_eval(ctx) -> None:
    """`eval-pushdqn`: every policy on every cell, with the upstream Mask-RG as the scorer and the
    upstream Q-network as `dqn`; resumes with the episodes already on disk."""
    from pushdqn.benchmark import run_benchmark
    from pushdqn.scoring import scorer_checkpoint

    summary = run_benchmark(
        ctx.config,
        heap_objects_dirs(ctx.config.pushdqn_eval, ctx.upstream),
        scorer_checkpoint(ctx.config.pushdqn, ctx.upstream),
        Path(ctx.upstream["train-pushdqn"]) / "checkpoints" / "last.pt",
        ctx.run_dir,
        ctx.log,
        progress=lambda done, total: ctx.report_progress(done, total, "episodes"),
    )
    log_table(ctx.log, summary, ctx.run_dir)


def heap_objects_dirs(cfg: PushDQNEvalConfig, upstream: dict[str, Path]) -> dict[str, Path]:
    """The `objects` run of every object set the heaps are made of, from the runner's upstream."""
    from pushdqn.eval_plan import heap_object_sets
    from pushdqn.heaps import HeapError

    dirs = {}
    for name in heap_object_sets(cfg):
        if f"objects:{name}" not in upstream:  # the stage graph planned none: no frozen meshes
            raise HeapError(
                f"the heaps of object set '{name}' load from its frozen meshes, which are missing "
                f"under {cfg.objects_dir}: restore them with `git checkout -- {cfg.objects_dir}` "
                "or make new heaps with `python scripts/make_benchmark_heaps.py --freeze`"
            )
        dirs[name] = Path(upstream[f"objects:{name}"])
    return dirs


def log_table(log: logging.Logger, summary: dict, out_dir: Path) -> None:
    for cell, policies in summary["cells"].items():
        for slug, s in policies.items():
            lo, hi = s["success_ci95"]
            log.info(
                "%s %s: success %.1f%% (95%% CI %.1f-%.1f, %d distinct episodes), %.1f pushes",
                cell,
                slug,
                100 * s["success_rate"],
                100 * lo,
                100 * hi,
                s["n_distinct"],
                s["avg_pushes"],
            )
    log.info("report: %s", Path(out_dir) / "table1.md")
