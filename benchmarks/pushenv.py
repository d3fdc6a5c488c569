"""Push environment speed: seconds per push in physics, rendering (with the heightmaps) and the
scorer, for a policy on benchmark heaps, with the physics settings before the physics-speed work
(datagen.config.PHYSICS_BEFORE_SPEED_WORK) and today's defaults in one run.

    .venv/bin/python benchmarks/pushenv.py [--checkpoint CKPT] [--heaps data/benchmark/task1]
        [--policy heuristic] [--pushes 10] [--episodes 2] [--out benchmarks/results/pushenv.json]

Without --checkpoint the environment is scored by a stand-in that finds nothing (physics and
rendering are timed alone). Both settings push the same heaps with the same seeds; the physics
changes the trajectories, so their scores are reported too. Nothing is asserted; the figures go
into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402

import numpy as np  # noqa: E402

from common.gl_and_torch import import_triton_before_gl  # noqa: E402
from common.machine import machine  # noqa: E402
from datagen.config import PHYSICS_BEFORE_SPEED_WORK  # noqa: E402
from datagen.objects import load_assets  # noqa: E402
from maskrg.scorer import Scorer  # noqa: E402
from pipelines import config as config_mod  # noqa: E402
from pipelines import runner  # noqa: E402
from pipelines.cache import write_json_atomic  # noqa: E402
from pipelines.stages import STAGES, frozen_objects_config  # noqa: E402
from pushdqn.baselines import BASELINES  # noqa: E402
from pushdqn.env import EnvConfig, PushEnv  # noqa: E402


def _summary(values: list[float]) -> dict:
    return {
        "mean": statistics.mean(values),
        "median": statistics.median(values),
        "max": max(values),
        "n": len(values),
    }


class NothingFound:
    """A score function that finds no object (times physics and rendering alone)."""

    last_ms = 0.0

    def __call__(self, depth_m, instance_ids, n_objects):
        from types import SimpleNamespace

        score = SimpleNamespace(score=-0.02 * n_objects, n_true=0, n_false_neg=n_objects)
        return SimpleNamespace(score=score, prediction=None)


def run_episodes(env, score_fn, heaps, policy, pushes: int) -> dict:
    phases: dict[str, list[float]] = {"physics_s": [], "render_s": [], "score_s": []}
    scorer_ms, scores = [], []
    for episode, heap in enumerate(heaps):
        rng = np.random.default_rng(episode)
        obs, info = env.reset(options={"heap": heap})
        scores.append([info["score"]])
        for _ in range(pushes):
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, rng).as_array())
            for key in phases:
                phases[key].append(env.timings[key])
            scorer_ms.append(score_fn.last_ms)
            scores[-1].append(info["score"])
            if terminated or truncated:
                break
    per_push = [sum(v) for v in zip(*phases.values(), strict=True)]
    return {
        "seconds_per_push": {
            **{k: _summary(v) for k, v in phases.items()},
            "total": _summary(per_push),
        },
        "scorer_ms_per_scene": _summary(scorer_ms),
        "pushes_per_hour": 3600.0 / statistics.mean(per_push),
        "scores": scores,
    }


def main() -> None:
    import_triton_before_gl()  # renders and runs torch in one process
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--heaps", type=Path, default=Path("data/benchmark/task1"))
    parser.add_argument("--policy", default="heuristic", choices=sorted(BASELINES))
    parser.add_argument("--pushes", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--confidence", type=float, default=0.85)
    parser.add_argument("--iou", type=float, default=0.85)
    parser.add_argument(
        "--proposals", type=int, nargs=2, default=None, metavar=("PER_LEVEL", "KEPT")
    )
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    heaps = sorted(args.heaps.glob("heap_*.json"))[: args.episodes]
    set_name = json.loads(heaps[0].read_text())["object_set"]
    cfg = config_mod.load_config("paper", overrides=args.set)
    with_set = frozen_objects_config(cfg, set_name)  # the heaps' own frozen meshes
    objects_run = runner.run_stage(STAGES, with_set, "objects")[-1]
    objects_dir = objects_run.run_dir
    if args.checkpoint:
        score_fn = Scorer(args.checkpoint, args.confidence, args.iou, proposals=args.proposals)
        camera_px = int(score_fn.meta["native_size"])
    else:
        score_fn, camera_px = NothingFound(), cfg.datagen.image_size
    results = {}
    for name, physics in (("before", PHYSICS_BEFORE_SPEED_WORK), ("today", {})):
        datagen_cfg = dataclasses.replace(cfg.datagen, image_size=camera_px, **physics)
        env = PushEnv(
            load_assets(objects_dir), datagen_cfg, score_fn, EnvConfig(max_pushes=args.pushes)
        )
        try:
            results[name] = run_episodes(env, score_fn, heaps, BASELINES[args.policy], args.pushes)
        finally:
            env.close()
    before, today = results["before"], results["today"]
    report = {
        "benchmark": "pushenv",
        "machine": machine(),
        "checkpoint": str(args.checkpoint) if args.checkpoint else "none (nothing found)",
        "camera_px": camera_px,
        "proposals": args.proposals or "checkpoint's",
        "policy": args.policy,
        "heaps": [str(h) for h in heaps],
        "objects_fingerprint": objects_run.fingerprint,
        "physics_settings": {"before": PHYSICS_BEFORE_SPEED_WORK, "today": "defaults"},
        "before": before,
        "today": today,
        "physics_per_push_today_vs_before": (
            before["seconds_per_push"]["physics_s"]["mean"]
            / today["seconds_per_push"]["physics_s"]["mean"]
        ),
        "push_total_today_vs_before": (
            before["seconds_per_push"]["total"]["mean"] / today["seconds_per_push"]["total"]["mean"]
        ),
    }
    print(json.dumps(report, indent=2))
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
