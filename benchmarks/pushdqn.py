"""Push-DQN training speed: iterations per hour and where an iteration's time goes.

    .venv/bin/python benchmarks/pushdqn.py --checkpoint MASKRG_CKPT [--preset cpu]
        [--iterations 30] [--warmup 3] [--out benchmarks/results/pushdqn_2vcpu.json]

Runs the real training loop (pushdqn.train.train) of the preset for a few iterations in a
temporary folder, with timers wrapped around the functions it calls, each timer counting its own
time without the timed calls inside it:

    physics, render, scorer   the environment step's phases (PushEnv.timings)
    act_forward               the 16-rotation Q-map that picks the push at an episode's start
                              (later greedy pushes are read from the newest label's map)
    label_forward             the Q-map passes of Eq. 3's labels (s' of each replayed transition)
    update                    the forward and backward pass on the executed pixels, the step
    replay                    storing states, sampling, loading states, updating priorities
    other                     the rest (logging, bookkeeping)

The checkpoint the loop writes at its last iteration is left out. Nothing is asserted; the
figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402

from common.gl_and_torch import import_triton_before_gl  # noqa: E402
from common.machine import machine  # noqa: E402
from pipelines import config as config_mod  # noqa: E402
from pipelines import runner  # noqa: E402
from pipelines.cache import write_json_atomic  # noqa: E402
from pipelines.stages import STAGES  # noqa: E402
from pushdqn import replay, train  # noqa: E402
from pushdqn.stage import make_env  # noqa: E402


class Timers:
    """Exclusive time per (function, caller) of the wrapped functions."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.stack: list[list] = []  # [name, start, time spent in timed children]

    def wrap(self, owner, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            parent = self.stack[-1][0] if self.stack else ""
            self.stack.append([name, time.perf_counter(), 0.0])
            try:
                return original(*args, **kwargs)
            finally:
                _, start, children = self.stack.pop()
                spent = time.perf_counter() - start
                self.seconds[f"{name}<{parent}"] += spent - children
                if self.stack:
                    self.stack[-1][2] += spent

        setattr(owner, attribute, timed)

    def total(self, prefix: str, parent: str | None = None) -> float:
        return sum(
            s
            for key, s in self.seconds.items()
            if key.split("<")[0] == prefix and (parent is None or key.split("<")[1] == parent)
        )


def main() -> None:
    import_triton_before_gl()  # renders and runs torch in one process
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="Mask-RG checkpoint")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3, help="iterations left out of the rates")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    config = config_mod.load_config(args.preset, overrides=args.set)
    total_iterations = args.warmup + args.iterations
    cfg = dataclasses.replace(
        config.pushdqn,
        iterations=total_iterations,
        checkpoint_every=10**9,
        plot_every=10**9,
    )
    with_set = runner.replace_section(config, "objects", set=cfg.objects)
    objects_dir = runner.run_stage(STAGES, with_set, "objects")[-1].run_dir
    env = make_env(dataclasses.replace(config, pushdqn=cfg), objects_dir, args.checkpoint)

    timers = Timers()
    timers.wrap(train.Learner, "q_map", "q_map")
    timers.wrap(train.Learner, "label_and_choice", "label")
    timers.wrap(train.Learner, "update", "update")
    timers.wrap(train, "save_checkpoint", "checkpoint")
    for attribute in ("add_state", "add", "sample", "update_priorities", "collect_garbage"):
        timers.wrap(replay.PrioritizedReplay, attribute, "replay")
    timers.wrap(replay.StateStore, "load", "replay")
    env_step = env.step
    phases: dict[str, list[float]] = defaultdict(list)
    marks: list[float] = []

    def step(action):
        result = env_step(action)
        for key, value in env.timings.items():
            phases[key].append(value)
        marks.append(time.perf_counter())
        return result

    env.step = step

    log = logging.getLogger("benchmark")
    with tempfile.TemporaryDirectory() as run_dir:
        started = time.perf_counter()
        try:
            train.train(env, Path(run_dir), cfg, config.seed, log)
        finally:
            env.close()
        wall_s = time.perf_counter() - started
    # Steady state: from the end of the warm-up iterations' steps to the last step (the loop's
    # final update and checkpoint after it are not counted, which is within one iteration).
    measured = len(marks) - args.warmup
    span_s = marks[-1] - marks[args.warmup - 1] if args.warmup else marks[-1] - started
    per_iteration = {
        "physics": sum(phases["physics_s"]) / len(marks),
        "render": sum(phases["render_s"]) / len(marks),
        "scorer": sum(phases["score_s"]) / len(marks),
        "act_forward": timers.total("q_map", "") / len(marks),
        "label_forward": timers.total("q_map", "label") / len(marks),
        "update": timers.total("update") / len(marks),
        "replay": timers.total("replay") / len(marks),
    }
    per_iteration["label_forward"] += timers.total("label") / len(marks)
    checkpoint_s = timers.total("checkpoint")
    per_iteration["other"] = max(
        0.0, (wall_s - checkpoint_s) / len(marks) - sum(per_iteration.values())
    )
    report = {
        "machine": machine(),
        "preset": args.preset,
        "overrides": args.set,
        "checkpoint": str(args.checkpoint),
        "trunk": cfg.trunk,
        "replay_batch": cfg.replay_batch,
        "objects": [cfg.min_objects, cfg.max_objects],
        "iterations_measured": measured,
        "iterations_per_hour": 3600.0 * measured / span_s,
        "seconds_per_iteration": {k: round(v, 4) for k, v in per_iteration.items()},
        "seconds_per_iteration_total": round(sum(per_iteration.values()), 4),
        "note": "per-iteration phases are averages over all iterations, warm-up included",
    }
    print(json.dumps(report, indent=2))
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
