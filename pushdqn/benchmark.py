"""The interactive-segmentation benchmark: Algorithm 1 over the fixed heaps, per policy and cell.

An episode: load a benchmark heap, score it, then push with the policy (epsilon 0, no training)
until M exceeds the condition's success threshold or 30 pushes are spent. Every finished episode
is written to its own JSON file (atomically, after its strip and recording), so an interrupted
evaluation resumes with the episodes it has and runs only the missing ones; the report is built
from those files. Episodes run in parallel worker processes, each with its own environments.

The parts, one job each:
    pushdqn.eval_policies  the policies by name (baselines, trained Q-networks)
    pushdqn.eval_env       the environment of an (object set, condition)
    pushdqn.eval_plan      the episodes to run, their heaps and seeds
    pushdqn.eval_episode   Algorithm 1 on one heap, and one job's record
    pushdqn.eval_records   the records and benchmark.json on disk (resume)
    pushdqn.eval_workers   the process pool
    pushdqn.metrics, pushdqn.report, pushdqn.play   statistics, table and figures, recordings

Run folder:
    benchmark.json     what the episodes depend on (resuming with other values is refused;
                       policies may be added)
    episodes/<policy>/<task>_cond<C>/ep<NNN>.json  one record per episode run
    episodes.jsonl     every episode counted (copies of a deterministic policy's episodes included)
    summary.json       pushdqn.metrics.summarize of them
    table1.md, table1.json, fig5_*.png, fig6_*.png, fig4_strip.png   (pushdqn.report)
    strips/<policy>.npz, recordings/<policy>_ep<N>.rrd
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from common.files import file_sha256, write_text_atomic
from datagen.layouts_stage import generation_settings
from pushdqn.errors import BenchmarkError
from pushdqn.eval_config import PushDQNEvalConfig, parse_cell
from pushdqn.eval_plan import plan
from pushdqn.eval_policies import NO_REPEAT_RULE, PolicySpec
from pushdqn.eval_records import POLICIES, check_identity, collect, write_json
from pushdqn.eval_workers import MakeEnv, run_jobs


def evaluate(
    cfg: PushDQNEvalConfig,
    policies: list[PolicySpec],
    make_env: MakeEnv,
    out_dir: Path,
    seed: int,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
    identity: Mapping[str, Any] | None = None,
    ceilings: Callable[[], Mapping[str, dict]] | None = None,
) -> dict:
    """Run (or resume) the benchmark into out_dir and write its report; returns the summary.
    `identity` (what the episodes depend on: scorer, checkpoints, heaps, settings) is kept in
    benchmark.json; resuming into a folder made with another identity is refused. `ceilings`
    measures cell -> pushdqn.eval_ceiling's entry, which go into the summary and beside each
    cell's table; it runs after the identity check, so a refused folder costs nothing."""
    from pushdqn import metrics

    out_dir = Path(out_dir)
    check_distinct(policies)
    check_identity(out_dir, {"seed": seed, **(identity or {})})
    cell_ceilings = ceilings() if ceilings else None
    jobs, copies = plan(cfg, policies, seed)
    log.info(
        "%d episodes to count (%d policies x %d cells x %d), %d to run",
        len(copies),
        len(policies),
        len(cfg.cells),
        cfg.episodes,
        len(jobs),
    )
    run_jobs(jobs, make_env, out_dir, cfg, log, progress)
    records = collect(jobs, copies, out_dir)
    write_text_atomic(out_dir / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in records))
    summary = metrics.summarize(records)
    if cell_ceilings:
        summary["ceilings"] = dict(cell_ceilings)
    write_json(out_dir / "summary.json", summary)
    write_report(summary, policies, cfg.figure_cell, out_dir)
    return summary


def check_distinct(policies: list[PolicySpec]) -> None:
    slugs = [p.slug for p in policies]
    if len(set(slugs)) != len(slugs):
        raise BenchmarkError(f"policies {[p.spec for p in policies]} name one policy twice")


def write_report(
    summary: dict, policies: list[PolicySpec], figure_cell: str, out_dir: Path
) -> None:
    """Table I, the curves of Figs. 5 and 6, and the Fig. 4 strip of the policies that have one."""
    from pushdqn import report
    from pushdqn.play import load_strip

    report.write_table(summary, out_dir)
    report.plot_curves(summary, out_dir)
    strips = []
    for policy in policies:
        path = out_dir / "strips" / f"{policy.slug}.npz"
        if path.is_file():
            strips.append((policy.label, load_strip(path)))
    if strips:
        task, condition = parse_cell(figure_cell)
        report.plot_strip(
            strips,
            out_dir / "fig4_strip.png",
            f"Task {task}, Condition {condition}: episode 0 of each policy (misses in red)",
        )


def run_benchmark(
    config: Any,
    objects_dirs: dict[str, Path],
    scorer_checkpoint: Path,
    dqn_checkpoint: Path | None,
    out_dir: Path,
    log: logging.Logger,
    progress=lambda done, total: None,
) -> dict:
    """The benchmark of `config` ([pushdqn_eval], with the physics of [datagen] and the camera of
    [pushdqn]): its heaps' object sets decomposed in `objects_dirs`, scored by the Mask-RG of
    `scorer_checkpoint`, `dqn` being `dqn_checkpoint`. Resumes in `out_dir`."""
    from pushdqn.eval_env import EnvFactory
    from pushdqn.eval_plan import heap_files, heap_input_hashes
    from pushdqn.eval_policies import policy_spec

    cfg = config.pushdqn_eval
    policies = [policy_spec(p, dqn_checkpoint) for p in cfg.policies]  # bad names fail first
    if not Path(scorer_checkpoint).is_file():
        raise BenchmarkError(
            f"no Mask-RG checkpoint at {scorer_checkpoint}: pass a train-maskrg "
            "checkpoints/best.pt (`pipelines status` lists the runs)"
        )
    heap_files(cfg)  # missing heaps fail here, saying how to make them
    factory = EnvFactory(
        scorer_checkpoint=Path(scorer_checkpoint),
        objects_dirs=objects_dirs,
        datagen=config.datagen,
        max_pushes=cfg.max_pushes,
        scorer_proposals=cfg.scorer_proposals,
        scorer_mask_rule=cfg.scorer_mask_rule,
        camera_px=config.pushdqn.camera_px,
        device=cfg.device,
    )
    # What the episodes depend on; resuming into a folder made with other values is refused.
    # The policies are checked one by one (a folder may gain policies), so not as a list.
    not_shared = {"workers", "threads", "recordings", "ceiling", "policies"}
    identity = {
        "pushdqn_eval": {k: v for k, v in dataclasses.asdict(cfg).items() if k not in not_shared},
        "datagen": generation_settings(config.datagen),
        "camera_px": config.pushdqn.camera_px,
        "scorer_sha256": file_sha256(Path(scorer_checkpoint)),
        POLICIES: {p.slug: file_sha256(p.checkpoint) if p.checkpoint else None for p in policies},
        "no_repeat_rule": NO_REPEAT_RULE,
        # The heaps alone: each dqn:PATH checkpoint is under POLICIES, so a new one can join.
        "heaps": {k: v for k, v in heap_input_hashes(cfg).items() if k not in cfg.policies},
        "objects": {name: Path(d).name for name, d in sorted(objects_dirs.items())},
    }

    def ceilings() -> dict[str, dict]:
        from pushdqn.eval_ceiling import measure_cell_ceilings

        return measure_cell_ceilings(config, objects_dirs, scorer_checkpoint, out_dir, log)

    measure = ceilings if cfg.ceiling else None
    return evaluate(cfg, policies, factory, out_dir, config.seed, log, progress, identity, measure)
