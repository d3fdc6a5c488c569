"""The `eval-pushdqn` stage and the `pipelines eval-pushdqn` command: the Table I benchmark.

It lives in pipelines, not pushdqn, because the benchmark's tasks use two object sets (Task 1
parts, Task 2 blocks): each set's `objects` run is resolved (and built when missing) through the
stage graph, which pushdqn does not know.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

from pipelines import runner


def heap_files(cfg: Any) -> list[Path]:
    """The benchmark heaps the [pushdqn_eval] cells use."""
    from pushdqn.benchmark import task_heaps
    from pushdqn.eval_config import parse_cell

    tasks = sorted({parse_cell(cell)[0] for cell in cfg.cells})
    return [heap for task in tasks for heap in task_heaps(Path(cfg.heaps_dir), task, cfg.heaps)]


def heap_input_hashes(config: Any) -> dict[str, str]:
    """Fingerprint inputs: the content of every heap evaluated (a regenerated heap reruns) and of
    every Q-network named as dqn:PATH (a retrained one reruns)."""
    from common.files import file_sha256
    from pipelines.stages import STAGES
    from pushdqn.benchmark import BenchmarkError, heap_object_set
    from pushdqn.heaps import HeapError

    cfg = config.pushdqn_eval
    try:
        heaps = heap_files(cfg)
    except BenchmarkError:
        # `pipelines status` plans every stage: say "missing heaps" in the fingerprint and
        # leave the error to the run, which explains how to make them.
        heaps = []
    hashes = {
        f"{heap.parent.name}/{heap.name}": hashlib.sha256(heap.read_bytes()).hexdigest()
        for heap in heaps
    } or {"missing heaps": str(cfg.heaps_dir)}
    # The decomposition the heaps are simulated with (frozen meshes, objects settings, coacd).
    for name in sorted({heap_object_set(heap) for heap in heaps}):
        try:
            objects = runner.plan_stage(STAGES, heap_objects_config(config, name), "objects")
            hashes[f"objects:{name}"] = objects[-1].fingerprint
        except HeapError:
            hashes[f"objects:{name}"] = "missing frozen meshes"
    for spec in cfg.policies:
        path = Path(spec[4:]).expanduser() if spec.startswith("dqn:") else None
        if path is not None:
            hashes[spec] = file_sha256(path) if path.is_file() else "missing"
    return hashes


def heap_objects_config(config: Any, object_set: str) -> Any:
    """`config` with its `objects` section set to the frozen meshes of a heap's object set
    (`pushdqn_eval.objects_dir`/benchmark-<set>), decomposed with the config's settings."""
    from datagen.objects import MANIFEST
    from pushdqn.heaps import HeapError, frozen_set_name

    objects_dir = Path(config.pushdqn_eval.objects_dir)
    name = frozen_set_name(object_set)
    if not (objects_dir / name / MANIFEST).is_file():
        raise HeapError(
            f"the heaps of object set '{object_set}' load from its frozen meshes in "
            f"{objects_dir / name}, which are missing: restore them with `git checkout -- "
            f"{objects_dir}`, point pushdqn_eval.objects_dir at them, or make new heaps (and "
            "their frozen meshes) with `python scripts/make_benchmark_heaps.py --freeze`"
        )
    return runner.replace_section(config, "objects", set=name, objects_root=str(objects_dir))


def object_runs(config: Any, heaps: list[Path]) -> dict[str, Path]:
    """The `objects` run folder of every object set the heaps are made of (built if missing)."""
    from pipelines.stages import STAGES
    from pushdqn.benchmark import heap_object_set

    runs = {}
    for name in sorted({heap_object_set(heap) for heap in heaps}):
        with_set = heap_objects_config(config, name)
        runs[name] = runner.run_stage(STAGES, with_set, "objects")[-1].run_dir
    return runs


def run_benchmark(
    config: Any,
    scorer_checkpoint: Path,
    dqn_checkpoint: Path | None,
    out_dir: Path,
    log: logging.Logger,
    progress=lambda done, total: None,
) -> dict:
    from common.files import file_sha256
    from pipelines.config import to_plain
    from pushdqn.benchmark import BenchmarkError, EnvFactory, evaluate, policy_spec

    cfg = config.pushdqn_eval
    policies = [policy_spec(p, dqn_checkpoint) for p in cfg.policies]  # bad names fail first
    if not Path(scorer_checkpoint).is_file():
        raise BenchmarkError(
            f"no Mask-RG checkpoint at {scorer_checkpoint}: pass a train-maskrg "
            "checkpoints/best.pt (`pipelines status` lists the runs)"
        )
    heaps = heap_files(cfg)
    factory = EnvFactory(
        scorer_checkpoint=Path(scorer_checkpoint),
        objects_dirs=object_runs(config, heaps),
        datagen=config.datagen,
        max_pushes=cfg.max_pushes,
        scorer_proposals=cfg.scorer_proposals,
        camera_px=config.pushdqn.camera_px,
        device=cfg.device,
    )
    # What the episodes depend on; resuming into a folder made with other values is refused.
    speed_only = {"workers", "threads", "recordings"}
    identity = {
        "pushdqn_eval": {k: v for k, v in to_plain(cfg).items() if k not in speed_only},
        "datagen": {k: v for k, v in to_plain(config.datagen).items() if k != "workers"},
        "camera_px": config.pushdqn.camera_px,
        "scorer_sha256": file_sha256(Path(scorer_checkpoint)),
        "policies": {p.slug: file_sha256(p.checkpoint) if p.checkpoint else None for p in policies},
        "heaps": heap_input_hashes(config),
    }
    return evaluate(cfg, policies, factory, out_dir, config.seed, log, progress, identity)


def run_eval_pushdqn(ctx) -> None:
    """`eval-pushdqn`: every policy on every cell, with the upstream Mask-RG as the scorer and the
    upstream Q-network as `dqn`; resumes with the episodes already on disk."""
    summary = run_benchmark(
        ctx.config,
        Path(ctx.upstream["train-maskrg"]) / "checkpoints" / "best.pt",
        Path(ctx.upstream["train-pushdqn"]) / "checkpoints" / "last.pt",
        ctx.run_dir,
        ctx.log,
        progress=lambda done, total: ctx.report_progress(done, total, "episodes"),
    )
    log_table(ctx.log, summary, ctx.run_dir)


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
