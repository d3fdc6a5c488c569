"""The benchmark's plan: which episodes run, on which heap, with which seed, and where each
one's record lives.

Seeds: episode k of a cell gets SeedSequence([seed, EVAL_STREAM, task, condition, k]); the same
seed for every policy, so the stochastic baselines face the same heap order. A deterministic
policy (Push-DQN, greedy) runs once per heap; its other episodes on that heap are copies.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.files import file_sha256
from pushdqn.errors import BenchmarkError
from pushdqn.eval_config import PushDQNEvalConfig, parse_cell
from pushdqn.eval_policies import PolicySpec

EVAL_STREAM = 11  # SeedSequence stream of evaluation episodes (training uses 1 and 7)

# (policy slug, cell, episode) -> the episode whose record it counts (itself when it runs)
Copies = dict[tuple[str, str, int], int]


@dataclass(frozen=True)
class Job:
    policy: PolicySpec
    cell: str
    episode: int
    heap: Path
    seed: int
    record: bool  # write a rerun recording
    strip: tuple[int, ...]  # pushes kept for the Fig. 4 strip (empty: none)

    @property
    def task_condition(self) -> tuple[int, int]:
        return parse_cell(self.cell)

    def path(self, out_dir: Path) -> Path:
        task, condition = self.task_condition
        return episode_path(out_dir, self.policy.slug, task, condition, self.episode)


def episode_path(out_dir: Path, slug: str, task: int, condition: int, episode: int) -> Path:
    return (
        Path(out_dir) / "episodes" / slug / f"task{task}_cond{condition}" / f"ep{episode:03d}.json"
    )


def episode_seed(seed: int, task: int, condition: int, episode: int) -> int:
    state = np.random.SeedSequence([seed, EVAL_STREAM, task, condition, episode]).generate_state(1)
    return int(state[0])


def task_heaps(heaps_dir: Path, task: int, limit: int = 0) -> list[Path]:
    folder = Path(heaps_dir) / f"task{task}"
    heaps = sorted(folder.glob("heap_*.json"))
    if not heaps:
        raise BenchmarkError(
            f"no benchmark heaps in {folder}: make them with `python scripts/"
            "make_benchmark_heaps.py` or point pushdqn_eval.heaps_dir at a folder of taskT/heap_*.json"
        )
    return heaps[:limit] if limit else heaps


def heap_object_set(heap: Path) -> str:
    return json.loads(Path(heap).read_text("utf-8"))["object_set"]


def plan(cfg: PushDQNEvalConfig, policies: list[PolicySpec], seed: int) -> tuple[list[Job], Copies]:
    """The episodes to run and, for deterministic policies, which run episode each counted
    episode copies: copies[(slug, cell, episode)] = source episode."""
    jobs: list[Job] = []
    copies: Copies = {}
    # Cell by cell: a worker keeps one environment (a cell's object set and thresholds).
    for cell in cfg.cells:
        task, condition = parse_cell(cell)
        heaps = task_heaps(Path(cfg.heaps_dir), task, cfg.heaps)
        for policy in policies:
            for episode in range(cfg.episodes):
                source = episode
                if policy.deterministic and cfg.dedupe_deterministic:
                    source = episode % len(heaps)
                copies[(policy.slug, cell, episode)] = source
                if source != episode:
                    continue
                in_strip_cell = cell == cfg.figure_cell
                jobs.append(
                    Job(
                        policy,
                        cell,
                        episode,
                        heaps[episode % len(heaps)],
                        episode_seed(seed, task, condition, episode),
                        record=in_strip_cell and episode < cfg.recordings,
                        strip=cfg.strip_pushes if in_strip_cell and episode == 0 else (),
                    )
                )
    return jobs, copies


def heap_files(cfg: PushDQNEvalConfig) -> list[Path]:
    """The benchmark heaps the [pushdqn_eval] cells use."""
    tasks = sorted({parse_cell(cell)[0] for cell in cfg.cells})
    return [heap for task in tasks for heap in task_heaps(Path(cfg.heaps_dir), task, cfg.heaps)]


def heap_object_sets(cfg: PushDQNEvalConfig) -> list[str]:
    """The object sets the [pushdqn_eval] heaps are made of (none while the heaps are missing:
    `pipelines status` plans every stage; the run explains how to make them)."""
    try:
        return sorted({heap_object_set(heap) for heap in heap_files(cfg)})
    except BenchmarkError:
        return []


def heap_input_hashes(cfg: PushDQNEvalConfig) -> dict[str, str]:
    """Fingerprint inputs: the content of every heap evaluated (a regenerated heap reruns) and of
    every Q-network named as dqn:PATH (a retrained one reruns). The decomposition the heaps are
    simulated with is an upstream `objects` run, fingerprinted as such."""
    try:
        heaps = heap_files(cfg)
    except BenchmarkError:
        heaps = []  # say "missing heaps" in the fingerprint, leave the error to the run
    hashes = {f"{heap.parent.name}/{heap.name}": file_sha256(heap) for heap in heaps} or {
        "missing heaps": str(cfg.heaps_dir)
    }
    for spec in cfg.policies:
        named = spec.startswith(("dqn:", "dqn-no-repeat:"))
        path = Path(spec.split(":", 1)[1]).expanduser() if named else None
        if path is not None:
            hashes[spec] = file_sha256(path) if path.is_file() else "missing"
    return hashes
