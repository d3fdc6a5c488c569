"""`pipelines`: the command line of the toolkit.

Expected errors (a bad config, a missing input, a busy stage) print one paragraph and
exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from common.gl_and_torch import import_triton_before_gl
from pipelines import config as config_mod
from pipelines import runner, staleness
from pipelines.errors import PipelineError
from pipelines.stages import STAGES, frozen_objects_config

EXIT_EXPECTED_ERROR = 2
EXIT_INTERRUPTED = 130


def _expected_errors() -> tuple[type[BaseException], ...]:
    from datagen.errors import DatagenError
    from maskrg.errors import MaskRGError
    from pushdqn.errors import PushDQNError
    from pushdqn.heaps import HeapError

    return (PipelineError, DatagenError, MaskRGError, PushDQNError, HeapError)


def _add_config_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset",
        default=config_mod.DEFAULT_PRESET,
        help=f"config preset ({', '.join(config_mod.available_presets())}; default %(default)s)",
    )
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="TOML config file (repeatable)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        dest="overrides",
        metavar="KEY=VALUE",
        help="override one key, e.g. --set datagen.scenes=200 (repeatable)",
    )


def _load(args: argparse.Namespace):
    return config_mod.load_config(args.preset, args.config, args.overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    cfg = _load(args)
    runner.run_stage(STAGES, cfg, args.stage, force=args.force, dry_run=args.dry_run)
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    rows = runner.status(STAGES, _load(args))
    stale = {r.name: staleness.stale_reasons(r) for r in rows}
    if args.json:
        out = [staleness.status_record(r, stale[r.name]) for r in rows]
        print(json.dumps(out, indent=2))
        return 0
    for r in rows:
        print(runner.describe(r))
        if stale[r.name]:
            latest, reasons = stale[r.name]
            differs = "; ".join(reasons) if reasons else "nothing recorded (same inputs?)"
            print(f"{'':<14} stale: the latest complete run {latest} differs in: {differs}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    for stage in STAGES:
        up = ", ".join(stage.upstream) or "-"
        print(f"{stage.name:<14} {stage.description} (upstream: {up})")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    cfg = _load(args)
    if args.stage == "all":
        print(config_mod.to_toml(cfg), end="")
        return 0
    stage = STAGES[args.stage]
    print(f"# resolved config of stage '{stage.name}' (preset {args.preset})")
    print(config_mod.to_toml(cfg, stage.config_keys), end="")
    return 0


def _cmd_objects(args: argparse.Namespace) -> int:
    from datagen.mesh_import import import_folder
    from datagen.object_sets import list_sets

    cfg = _load(args).objects
    if args.objects_cmd == "import":
        report = import_folder(
            Path(args.dir),
            args.name,
            Path(cfg.objects_root),
            scale=args.scale,
            target_size_m=args.target_size,
            strict=args.strict,
            density_kg_m3=args.density,
        )
        for name in report.imported:
            fixed = report.repairs.get(name, {})
            steps = "; ".join(fixed.get("steps", ())) or "closed as it was"
            print(f"imported {name} ({fixed.get('rung', 'clean')}: {steps})")
        for path, reason in report.rejected:
            print(f"rejected {path}: {reason}")
        print(f"set '{args.name}': {len(report.imported)} objects -> {report.manifest_path}")
        return 0 if report.imported else EXIT_EXPECTED_ERROR
    if args.objects_cmd == "list":
        for name, count, source in list_sets(Path(cfg.objects_root)):
            print(f"{name:<16} {count:>3} objects  ({source})")
        return 0
    if args.objects_cmd == "show":
        from datagen.object_sheet import show_object_set

        # Through the runner, so the set is decomposed first (or taken from the cache).
        full = runner.replace_section(_load(args), "objects", set=args.name)
        plan = runner.run_stage(STAGES, full, "objects")
        out = Path(args.out or f"{args.name}_objects.png")
        paths = show_object_set(args.name, plan[-1].run_dir, out)
        for path in paths:
            print(f"wrote {path}")
        return 0
    raise AssertionError(args.objects_cmd)


def _cmd_validate(args: argparse.Namespace) -> int:
    from datagen.writer import validate_dataset

    report = validate_dataset(Path(args.dataset))
    print(report.summary())
    return 0 if report.ok else 1


def _cmd_view(args: argparse.Namespace) -> int:
    from datagen.scene_view import view_scene

    for path in view_scene(Path(args.dataset), args.scene, Path(args.out) if args.out else None):
        print(f"wrote {path}")
    return 0


def default_eval_dir(checkpoint: Path, dataset: Path) -> Path:
    """data/eval/<training run>-<best|last>_on_<datagen run>, from the run folders' names."""

    def run_name(path: Path, depth: int) -> str:
        parents = path.resolve().parents
        return parents[depth].name if len(parents) > depth else path.stem

    return (
        Path("data/eval") / f"{run_name(checkpoint, 1)}-{checkpoint.stem}_on_{run_name(dataset, 0)}"
    )


def _cmd_eval_maskrg(args: argparse.Namespace) -> int:
    from maskrg.data import read_dataset_meta
    from maskrg.eval_stage import log_summary
    from maskrg.evaluate import evaluate_checkpoint

    cfg = _load(args).maskrg_eval
    checkpoint, dataset = Path(args.checkpoint), Path(args.dataset)
    read_dataset_meta(dataset)  # a wrong folder fails here, before the model is loaded
    out = Path(args.out) if args.out else default_eval_dir(checkpoint, dataset)
    out.mkdir(parents=True, exist_ok=True)
    layouts = Path(args.layouts) if args.layouts else None
    if layouts is not None:
        read_dataset_meta(layouts)
    log = logging.getLogger("eval-maskrg")
    metrics = evaluate_checkpoint(checkpoint, dataset, out, cfg, log, layouts)
    log_summary(logging.getLogger("eval-maskrg"), metrics, out)
    return 0


def _cmd_play(args: argparse.Namespace) -> int:
    from datagen.objects import load_assets
    from pushdqn.eval_policies import make_policy, policy_spec
    from pushdqn.heaps import HeapError
    from pushdqn.play import play
    from pushdqn.scoring import ScoredEnvSpec, make_scored_env

    spec = policy_spec(args.policy)  # a bad policy fails before anything is built
    heap = Path(args.heap) if args.heap else None
    if heap is not None and not heap.is_file():
        raise HeapError(f"no heap file {heap}: see data/benchmark/task1/ for the benchmark heaps")
    config = _load(args)
    if heap is not None:  # a benchmark heap loads with the frozen meshes it was made with
        set_name = json.loads(heap.read_text("utf-8")).get("object_set", args.objects)
        full = frozen_objects_config(config, set_name)
    else:
        full = runner.replace_section(config, "objects", set=args.objects)
    objects_dir = runner.run_stage(STAGES, full, "objects")[-1].run_dir
    # Scored as the benchmark scores (its proposals and device), at the thresholds asked for.
    env_spec = ScoredEnvSpec(
        scorer_checkpoint=Path(args.checkpoint),
        confidence=args.confidence,
        iou=args.iou,
        success_threshold=args.success,
        max_pushes=args.pushes,
        scorer_proposals=config.pushdqn_eval.scorer_proposals,
        scorer_mask_rule=config.pushdqn_eval.scorer_mask_rule,
        camera_px=config.pushdqn.camera_px,
        device=config.pushdqn_eval.device,
        min_objects=config.pushdqn.min_objects,
        max_objects=config.pushdqn.max_objects,
    )
    env = make_scored_env(load_assets(objects_dir), config.datagen, env_spec)
    try:
        out = Path(args.out or f"data/play/{spec.slug}_{heap.stem if heap else args.seed}")
        policy = make_policy(spec, config.pushdqn_eval.device)
        records = play(env, policy, out, heap, args.seed, args.pushes)
    finally:
        env.close()
    last = records[-1]
    print(
        f"{len(records) - 1} pushes: M {records[0]['score']:.3f} -> {last['score']:.3f}, "
        f"false negatives {records[0]['n_false_neg']} -> {last['n_false_neg']}"
        + (" (success)" if last.get("success") else "")
    )
    print(f"wrote {out / 'recording.rrd'} (open with `rerun`), {out / 'before_after.png'}")
    return 0


def _cmd_eval_pushdqn(args: argparse.Namespace) -> int:
    from pushdqn.benchmark import run_benchmark
    from pushdqn.errors import BenchmarkError
    from pushdqn.eval_policies import NO_REPEAT, policy_spec
    from pushdqn.eval_stage import heap_objects_dirs, log_table

    config = _load(args)
    # 'dqn' (and 'dqn-no-repeat') alone means the train-pushdqn run's network, which only the
    # stage knows.
    stage_own = ("dqn", NO_REPEAT)
    policies = tuple(args.policy) or tuple(
        p for p in config.pushdqn_eval.policies if p not in stage_own
    )
    if not policies:
        raise BenchmarkError(
            "no policy to evaluate: pass --policy heuristic, --policy random or "
            "--policy dqn:PATH/TO/last.pt ('dqn' and 'dqn-no-repeat' alone are the stage's own "
            "network)"
        )
    config = runner.replace_section(config, "pushdqn_eval", policies=policies)
    names = "+".join(policy_spec(p).slug for p in policies)
    out = Path(args.out or f"data/eval/pushdqn_{names}")
    out.mkdir(parents=True, exist_ok=True)
    log = logging.getLogger("eval-pushdqn")
    # The scorer is the checkpoint given, so the graph plans no train-maskrg run (nor its
    # dataset); the heaps' `objects` runs are built as `pipelines run` would build them.
    config = runner.replace_section(config, "pushdqn", scorer_checkpoint=str(args.checkpoint))
    upstream = {
        name: runner.run_stage(STAGES, with_set, stage)[-1].run_dir
        for name, (stage, with_set) in STAGES["eval-pushdqn"].config_upstream(config).items()
    }
    objects_dirs = heap_objects_dirs(config.pushdqn_eval, upstream)
    summary = run_benchmark(config, objects_dirs, Path(args.checkpoint), None, out, log)
    log_table(log, summary, out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pipelines",
        description="Push-to-See toolkit: cached, resumable stages (objects -> datagen -> ...).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run a stage and whatever upstream stage is missing")
    p.add_argument("stage", help="stage name (see `pipelines list`)")
    p.add_argument("--force", action="store_true", help="rerun the stage even if it is complete")
    p.add_argument("--dry-run", action="store_true", help="print the plan, run nothing")
    _add_config_args(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "status",
        help="every stage's state for a config: missing, partial, complete (shorter / longer: "
        "a run with fewer / more training iterations than asked)",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_config_args(p)
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser("list", help="the stages and their upstream stages")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("config", help="print a stage's resolved config as TOML")
    p.add_argument("stage", help="stage name, or 'all'")
    _add_config_args(p)
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser("objects", help="object sets: import, list, show")
    osub = p.add_subparsers(dest="objects_cmd", required=True)
    q = osub.add_parser("import", help="turn a folder of meshes into an object set")
    q.add_argument("dir", help="folder of meshes (obj, stl, ply, glb, gltf, off)")
    q.add_argument("--name", required=True, help="name of the new object set")
    size = q.add_mutually_exclusive_group()
    size.add_argument(
        "--scale", type=float, default=None, help="multiply coordinates by S (e.g. 0.001 for mm)"
    )
    size.add_argument(
        "--target-size",
        type=float,
        default=None,
        metavar="METRES",
        help="scale each object to this largest extent",
    )
    q.add_argument(
        "--density", type=float, default=1200.0, help="density in kg/m^3 (default %(default)s)"
    )
    q.add_argument("--strict", action="store_true", help="stop at the first unusable mesh")
    _add_config_args(q)
    q = osub.add_parser("list", help="the object sets with their object counts")
    _add_config_args(q)
    q = osub.add_parser("show", help="contact sheet PNG (hulls coloured) and a rerun recording")
    q.add_argument("name", help="object set name")
    q.add_argument(
        "--out", default=None, help="PNG path (default NAME_objects.png); the .rrd goes beside it"
    )
    _add_config_args(q)
    p.set_defaults(func=_cmd_objects)

    p = sub.add_parser(
        "eval-maskrg",
        help="COCO evaluation report of any Mask-RG checkpoint on any dataset",
        description="Evaluate CHECKPOINT on a dataset's split (maskrg_eval.split, default test): "
        "report.md, metrics.json, plots and overlays. Settings come from [maskrg_eval] "
        "(--set maskrg_eval.split=val, --set maskrg_eval.max_images=100, ...).",
    )
    p.add_argument("--checkpoint", required=True, help="a train-maskrg checkpoint (.pt)")
    p.add_argument("--dataset", required=True, help="dataset folder (holds dataset.json)")
    p.add_argument(
        "--layouts",
        default=None,
        help="a layouts run's dataset folder: adds the M ceiling (data/runs/layouts/<run>/dataset)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="report folder (default data/eval/<training run>-<checkpoint>_on_<datagen run>)",
    )
    _add_config_args(p)
    p.set_defaults(func=_cmd_eval_maskrg)

    p = sub.add_parser(
        "eval-pushdqn",
        help="the Table I benchmark of any pushing policy with any Mask-RG scorer",
        description="Run Algorithm 1 on the benchmark heaps for each --policy and write table1.md, "
        "the Fig. 4-6 PNGs and per-episode records. Settings come from [pushdqn_eval] (--set "
        'pushdqn_eval.cells=["task1:2"], --set pushdqn_eval.episodes=10, ...). An interrupted '
        "run resumes when started again with the same --out.",
    )
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        help="heuristic, random, random-beside, vpg-heuristic, dqn:CHECKPOINT or "
        "dqn-no-repeat:CHECKPOINT (repeatable; default: pushdqn_eval.policies without 'dqn' "
        "and 'dqn-no-repeat')",
    )
    p.add_argument("--checkpoint", required=True, help="Mask-RG checkpoint (the scorer)")
    p.add_argument(
        "--out", default=None, help="report folder (default data/eval/pushdqn_<policies>)"
    )
    _add_config_args(p)
    p.set_defaults(func=_cmd_eval_pushdqn)

    p = sub.add_parser(
        "play", help="run a pushing policy on a heap; rerun recording and before/after PNG"
    )
    p.add_argument(
        "--policy",
        default="heuristic",
        help="heuristic, random, random-beside, vpg-heuristic or dqn:CHECKPOINT (a train-pushdqn "
        "last.pt)",
    )
    p.add_argument("--checkpoint", required=True, help="Mask-RG checkpoint (the scorer)")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--heap", default=None, help="a heap file (e.g. data/benchmark/task1/heap_00.json)"
    )
    where.add_argument("--seed", type=int, default=0, help="a random heap from this seed")
    p.add_argument("--objects", default="parts", help="object set of a random heap (default parts)")
    p.add_argument("--pushes", type=int, default=30, help="most pushes (default 30)")
    p.add_argument("--confidence", type=float, default=0.85, help="scorer confidence threshold")
    p.add_argument("--iou", type=float, default=0.85, help="scorer IoU threshold")
    p.add_argument("--success", type=float, default=0.85, help="success when M exceeds this")
    p.add_argument("--out", default=None, help="output folder (default data/play/<policy>_<heap>)")
    _add_config_args(p)
    p.set_defaults(func=_cmd_play)

    p = sub.add_parser("validate", help="check a dataset: COCO rules, RLEs, files, split counts")
    p.add_argument("dataset", help="dataset folder (holds dataset.json)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("view", help="rerun recording and overlay PNG of one scene")
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--scene", type=int, required=True, help="scene index")
    p.add_argument("--out", default=None, help="recording path (FILE.rrd); the PNG goes beside it")
    p.set_defaults(func=_cmd_view)
    return parser


def _setup_logging() -> None:
    root = logging.getLogger()
    if any(getattr(h, "_pipelines_cli", False) for h in root.handlers):
        return  # main() called again in the same process (tests, notebooks)
    handler = logging.StreamHandler(sys.stderr)
    handler._pipelines_cli = True
    handler.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's import chatter


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging()
    import_triton_before_gl()  # a command may render and then run torch (common/gl_and_torch.py)
    try:
        return args.func(args)
    except _expected_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_EXPECTED_ERROR
    except KeyboardInterrupt:
        print("interrupted: run the same command again to resume.", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
