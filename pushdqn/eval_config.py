"""Typed config of the `eval-pushdqn` stage (section [pushdqn_eval]): the Table I benchmark.

Defaults are the paper's protocol (design section 10): Push-DQN, the paper's heuristic and random
pushes; Task 1 under Conditions 1, 2 and 3 and Task 2 under Condition 2; 40 episodes per cell
cycling over the task's fixed heaps; at most 30 pushes; epsilon 0 and no training.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from common.config_fields import documented
from maskrg.masks import MaskRule
from pushdqn.config import (
    CONDITIONS,
    FOREGROUND_MIN_HEIGHT_M,
    MASK_PROBABILITY,
    check_foreground_cut,
    check_mask_probability,
    scorer_mask_rule,
)

CELL_PATTERN = re.compile(r"^task(\d+):(\d+)$")


def parse_cell(cell: str) -> tuple[int, int]:
    """'task1:2' -> (task 1, condition 2)."""
    match = CELL_PATTERN.match(cell)
    if not match or int(match.group(2)) not in CONDITIONS:
        raise ValueError(
            f"cell {cell!r} must be 'taskT:C' with C one of {sorted(CONDITIONS)}, e.g. 'task1:2'"
        )
    return int(match.group(1)), int(match.group(2))


@dataclass(frozen=True)
class PushDQNEvalConfig:
    policies: tuple[str, ...] = documented(
        ("dqn", "heuristic", "random"),
        "policies: dqn (the train-pushdqn run's network), dqn:CHECKPOINT, dqn-no-repeat and "
        "dqn-no-repeat:CHECKPOINT (the same, never repeating a push in a scene it did not "
        "change), heuristic, random, random-beside, vpg-heuristic",
    )
    cells: tuple[str, ...] = documented(
        ("task1:1", "task1:2", "task1:3", "task2:2"),
        "task:condition pairs evaluated (the paper's Table I: Task 1 under 1, 2, 3; Task 2 under 2)",
    )
    episodes: int = documented(40, "episodes per policy and cell, cycling over the task's heaps")
    heaps: int = documented(0, "use the first N heaps of each task (0: all)")
    heaps_dir: str = documented(
        "data/benchmark", "folder with taskT/heap_*.json (scripts/make_benchmark_heaps.py)"
    )
    objects_dir: str = documented(
        "data/benchmark/objects",
        "frozen meshes of the heaps' object sets (benchmark-<set>/, exact copies made with the "
        "heaps), so no geometry library upgrade can change the benchmark",
    )
    max_pushes: int = documented(30, "an episode fails after this many pushes")
    dedupe_deterministic: bool = documented(
        True,
        "run a deterministic policy (Push-DQN, epsilon 0) once per heap and count that episode for "
        "every episode on the heap (identical physics give identical episodes); confidence "
        "intervals then use the number of distinct episodes",
    )
    scorer_proposals: int = documented(
        300, "RPN proposals the scorer keeps (the training environment's setting by default)"
    )
    scorer_foreground_min_height_m: float = documented(
        FOREGROUND_MIN_HEIGHT_M,
        "the scorer cuts its masks to the pixels more than this above the table (0: not cut; "
        "the same default as pushdqn.scorer_foreground_min_height_m, set apart)",
    )
    scorer_mask_probability: float = documented(
        MASK_PROBABILITY,
        "a pixel belongs to a scorer detection whose mask probability exceeds this (the same "
        "default as pushdqn.scorer_mask_probability, set apart)",
    )
    scorer_disjoint_masks: bool = documented(
        True,
        "a pixel several scorer detections claim stays with the one of highest score times "
        "probability (the same default as pushdqn.scorer_disjoint_masks, set apart)",
    )
    recordings: int = documented(
        1, "rerun recordings per policy: its first N episodes of strip_cell"
    )
    strip_cell: str = documented(
        "",
        "cell of the Fig. 4 strip and of the recordings ('': task1:2 if evaluated, else the "
        "first cell)",
    )
    strip_pushes: tuple[int, ...] = documented(
        (0, 5, 10, 20, 30), "pushes shown in the Fig. 4 strip (episode 0 of each policy)"
    )
    ceiling: bool = documented(
        True,
        "measure each cell's M ceiling: its heaps' objects laid out apart, scored at its "
        "thresholds (pushdqn.eval_ceiling), printed beside its table",
    )
    workers: int = documented(2, "episodes run in parallel processes (1: in this process)")
    threads: int = documented(0, "torch threads per worker (0: the CPU cores shared among workers)")
    device: str = documented("auto", "auto, cpu or cuda[:N] (scorer and Q-network)")

    def __post_init__(self) -> None:
        if not self.policies:
            raise ValueError("policies must name at least one policy, e.g. ['heuristic']")
        check_foreground_cut("scorer_foreground_min_height_m", self.scorer_foreground_min_height_m)
        check_mask_probability("scorer_mask_probability", self.scorer_mask_probability)
        if not self.cells:
            raise ValueError("cells must name at least one 'taskT:C' cell, e.g. ['task1:2']")
        for cell in self.cells:
            parse_cell(cell)
        if self.strip_cell and self.strip_cell not in self.cells:
            raise ValueError(
                f"strip_cell {self.strip_cell!r} is not evaluated: pick one of {list(self.cells)}"
            )
        if len(set(self.policies)) != len(self.policies) or len(set(self.cells)) != len(self.cells):
            raise ValueError("policies and cells must not repeat")
        if self.episodes < 1 or self.max_pushes < 1 or self.workers < 1:
            raise ValueError("episodes, max_pushes and workers must be >= 1")
        if self.heaps < 0 or self.recordings < 0 or self.threads < 0:
            raise ValueError("heaps, recordings and threads must be >= 0")
        if not all(0 <= p <= self.max_pushes for p in self.strip_pushes):
            raise ValueError(f"strip_pushes must lie in [0, max_pushes={self.max_pushes}]")

    @property
    def figure_cell(self) -> str:
        """The cell of the strip and the recordings."""
        if self.strip_cell:
            return self.strip_cell
        return "task1:2" if "task1:2" in self.cells else self.cells[0]

    @property
    def scorer_mask_rule(self) -> MaskRule:
        """How the benchmark's scorer makes its masks (maskrg.masks)."""
        return scorer_mask_rule(self)
