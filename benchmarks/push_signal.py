"""The learning signal a scorer gives Push-DQN: dM and the Eq. 2 reward per push.

    .venv/bin/python benchmarks/push_signal.py --checkpoint RUN/checkpoints/best.pt
        [--preset cpu] [--episodes 6] [--pushes 15] [--policy random random-beside heuristic vpg-heuristic]
        [--out benchmarks/results/push_signal_cpu.json]

Runs short episodes of baseline pushes on the training heaps (the scored environment of the
preset's [pushdqn] section, the same heap seeds training draws) and records, per push, M before
and after, dM, whether the push changed the scene and the reward. The summary per policy says
whether Eq. 2 can tell good pushes from any push that moves something: among pushes that changed
the scene, the quantiles of dM, the share with |dM| above 0.01 and 0.05, and how much of the
reward's spread comes from dM against the fixed -0.5 of a push that changed nothing. Several
checkpoints compare scorers in one run. Nothing is asserted; the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import time

import numpy as np

import datagen  # noqa: F401  (GL backend before mujoco)
from common.files import write_json_atomic
from common.machine import machine
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES, replace_section
from pushdqn.baselines import BASELINES
from pushdqn.reward import push_reward
from pushdqn.stage import make_env
from pushdqn.train import heap_seed

POLICIES = BASELINES


def run_pushes(env, policy, episodes: int, pushes: int, seed: int) -> list[dict]:
    rng = np.random.default_rng([seed, 7])
    rows = []
    for episode in range(episodes):
        obs, info = env.reset(seed=heap_seed(seed, episode))
        for k in range(pushes):
            action = policy.act(obs, rng)
            obs, reward, terminated, truncated, info = env.step(action.as_array())
            rows.append(
                {
                    "episode": episode,
                    "push": k,
                    "m_before": round(info["score_before"], 5),
                    "m_after": round(info["score"], 5),
                    "changed": bool(info["change"]),
                    "reward": round(reward, 5),
                }
            )
            if terminated:
                break
    return rows


def summarise(rows: list[dict], reward_scale: float) -> dict:
    moved = [r for r in rows if r["changed"]]
    d_m = np.array([r["m_after"] - r["m_before"] for r in moved])
    rewards = np.array([r["reward"] for r in rows])
    summary = {
        "pushes": len(rows),
        "changed_share": round(len(moved) / max(1, len(rows)), 3),
        "mean_m": round(float(np.mean([r["m_after"] for r in rows])), 4),
        "reward_mean": round(float(rewards.mean()), 4),
        "reward_std": round(float(rewards.std()), 4),
    }
    if len(d_m):
        dm_rewards = np.array([push_reward(0.0, d, True, reward_scale) for d in d_m])
        summary |= {
            "changed_dm_quantiles": {
                f"p{q}": round(float(np.quantile(d_m, q / 100)), 4) for q in (5, 25, 50, 75, 95)
            },
            "changed_dm_abs_over_0.01": round(float(np.mean(np.abs(d_m) > 0.01)), 3),
            "changed_dm_abs_over_0.05": round(float(np.mean(np.abs(d_m) > 0.05)), 3),
            "changed_dm_positive": round(float(np.mean(d_m > 0)), 3),
            # Eq. 2 on the pushes that moved something: how far the dM term reaches, against
            # the 0.5 between "moved something" (about 0) and "moved nothing" (-0.5).
            "changed_reward_std": round(float(dm_rewards.std()), 4),
            "changed_reward_abs_mean": round(float(np.abs(dm_rewards).mean()), 4),
        }
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, nargs="+", required=True)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--pushes", type=int, default=15)
    parser.add_argument("--policy", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    cfg = config_mod.load_config(args.preset, overrides=args.set)
    objects_cfg = replace_section(cfg, "objects", set=cfg.pushdqn.objects)
    objects_dir = runner.run_stage(STAGES, objects_cfg, "objects", echo=lambda _: None)[-1].run_dir
    report = {
        "benchmark": "push_signal",
        "machine": machine(),
        "preset": args.preset,
        "overrides": args.set,
        "mask_threshold": cfg.pushdqn.mask_threshold,
        "episodes": args.episodes,
        "pushes_per_episode": args.pushes,
        "scorers": {},
    }
    for checkpoint in args.checkpoint:
        env = make_env(cfg, objects_dir, checkpoint)
        per_policy = {}
        try:
            for name in args.policy:
                t0 = time.perf_counter()
                rows = run_pushes(env, POLICIES[name], args.episodes, args.pushes, cfg.seed)
                per_policy[name] = summarise(rows, cfg.pushdqn.reward_scale) | {
                    "wall_s": round(time.perf_counter() - t0, 1),
                    "pushes_log": rows,
                }
        finally:
            env.close()
        report["scorers"][str(checkpoint)] = per_policy
        if args.out:
            write_json_atomic(args.out, report)
    printable = {
        ck: {p: {k: v for k, v in s.items() if k != "pushes_log"} for p, s in pol.items()}
        for ck, pol in report["scorers"].items()
    }
    print(json.dumps(printable, indent=1))


if __name__ == "__main__":
    main()
