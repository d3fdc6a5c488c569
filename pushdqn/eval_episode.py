"""Algorithm 1, one benchmark episode: load a heap, score it, then push with the policy (epsilon
0, no training) until M exceeds the condition's success threshold or the pushes are spent.

`execute` runs one planned job and writes its record, last, so a record on disk means a
finished episode (pushdqn.eval_records).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pushdqn.actions import Policy, Push
from pushdqn.config import CONDITIONS
from pushdqn.eval_plan import Job
from pushdqn.eval_records import write_json
from pushdqn.metrics import recall_at

if TYPE_CHECKING:  # annotations only: MuJoCo and torch load where an environment is built
    from maskrg.scorer import SegScore
    from pushdqn.env import PushEnv
    from pushdqn.play import EpisodeRecorder

# on_step(push, observation, info, action): every state, the initial one (push 0, no action) too
OnStep = Callable[[int, dict, dict, Push | None], None]


def _step_record(push: int, score: SegScore) -> dict:
    # The benchmark scores with Mask-RG: SegScore's per-object IoUs give the recall at 0.85.
    return {
        "push": push,
        "score": float(score.score),
        "n_objects": int(score.n_objects),
        "n_true": int(score.n_true),
        "n_false_neg": int(score.n_false_neg),
        "recall_85": recall_at(score),
    }


def run_episode(
    env: PushEnv,
    policy: Policy,
    heap: Path,
    seed: int,
    max_pushes: int,
    on_step: OnStep = lambda *a: None,
    steps: list[dict] | None = None,
) -> tuple[list[dict], bool]:
    """Algorithm 1 on one heap: (per-push records, success). on_step(push, obs, info, action)
    sees every state, the initial one (push 0, action None) included. The records are appended
    to `steps` as they happen, so a caller keeps them when a push raises."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed, options={"heap": heap})
    steps = [] if steps is None else steps
    steps.append(_step_record(0, env.last_score))
    on_step(0, obs, info, None)
    success = bool(info["already_solved"])
    policy.start_episode()
    while not success and len(steps) <= max_pushes:
        push = policy.act(obs, rng)
        obs, reward, terminated, truncated, info = env.step(push.as_array())
        steps.append(
            _step_record(len(steps), env.last_score)
            | {
                "action": push.as_array().tolist(),
                "reward": float(reward),
                "changed_pixels": int(info["changed_pixels"]),
            }
        )
        on_step(len(steps) - 1, obs, info, push)
        success = bool(terminated)
        if truncated:
            break
    return steps, success


def recorder_of(env: PushEnv, job: Job, out_dir: Path) -> EpisodeRecorder:
    """The job's rerun recording and strip frames (pushdqn.play.EpisodeRecorder)."""
    from pushdqn.play import EpisodeRecorder

    slug, out_dir = job.policy.slug, Path(out_dir)
    recording = out_dir / "recordings" / f"{slug}_ep{job.episode:03d}.rrd" if job.record else None
    strip = out_dir / "strips" / f"{slug}.npz" if job.strip else None
    return EpisodeRecorder(env, recording, strip, job.strip)


def execute(job: Job, env: PushEnv, policy: Policy, out_dir: Path, max_pushes: int) -> dict:
    """Run one job and write its record (last, so a record on disk means a finished episode)."""
    from datagen.errors import SimulationError

    task, condition = job.task_condition
    recorder = recorder_of(env, job, out_dir)
    started = time.perf_counter()
    steps: list[dict] = []
    error = None
    try:
        steps, success = run_episode(env, policy, job.heap, job.seed, max_pushes, recorder, steps)
    except SimulationError as exc:
        if not steps:  # the heap itself did not load stably: nothing to blame a policy for
            raise
        # An unstable push is the policy's failure, recorded as such: raising would stop the
        # whole benchmark, and on resume the same seeded episode would fail the same way.
        success, error = False, str(exc)
    recorder.close()
    record = {
        "policy": job.policy.slug,
        "policy_label": job.policy.label,
        "cell": job.cell,
        "task": task,
        "condition": condition,
        "episode": job.episode,
        "source_episode": job.episode,
        "heap": job.heap.stem,
        "seed": job.seed,
        "success": success,
        "pushes": len(steps) - 1,
        "max_pushes": max_pushes,
        "success_threshold": CONDITIONS[condition][1],
        "deterministic": job.policy.deterministic,
        "error": error,
        "seconds": round(time.perf_counter() - started, 2),
        "steps": steps,
    }
    write_json(job.path(out_dir), record)
    return record
