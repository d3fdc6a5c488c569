"""Typed config of the `train-pushdqn` stage (section [pushdqn]).

Defaults are the paper's setup (VPG's two DenseNet-121 trunks, SGD lr 1e-4 momentum 0.9,
gamma 0.5, epsilon 0.5 -> 0.1, 40k iterations, Condition 1 thresholds); the cpu and smoke presets
override some of them. Each field's `help` metadata is its documentation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

# Design section 10: (mask / confidence threshold, success threshold) per condition.
CONDITIONS = {1: (0.80, 0.85), 2: (0.85, 0.85), 3: (0.85, 0.90)}


def _help(default, text: str):
    return field(default=default, metadata={"help": text})


@dataclass(frozen=True)
class PushDQNConfig:
    iterations: int = _help(40_000, "pushes to train for (the paper: 40k)")
    trunk: Literal["light", "densenet121"] = _help(
        "densenet121", "Q-network trunks: densenet121 (VPG, untrained) or light (the CPU default)"
    )
    condition: int = _help(
        1, "thresholds of the paper's conditions: 1 (0.80 / 0.85), 2, 3 (0.85 / 0.90)"
    )
    objects: str = _help("parts", "object set of the training heaps")
    min_objects: int = _help(28, "fewest objects of a training heap")
    max_objects: int = _help(34, "most objects of a training heap")
    max_pushes: int = _help(30, "an episode fails after this many pushes")
    camera_px: int = _help(0, "camera image side (0: the size the Mask-RG scorer was trained on)")
    optimizer: Literal["sgd", "adamw"] = _help("sgd", "sgd (the paper) or adamw")
    lr: float = _help(1e-4, "learning rate")
    momentum: float = _help(0.9, "SGD momentum")
    weight_decay: float = _help(2e-5, "weight decay (VPG's)")
    gamma: float = _help(0.5, "discount of Eq. 3")
    epsilon_start: float = _help(0.5, "exploration at iteration 0")
    epsilon_end: float = _help(0.1, "exploration floor")
    epsilon_decay: float = _help(0.9998, "epsilon = max(end, start * decay^iteration) (VPG's)")
    replay_capacity: int = _help(10_000, "transitions kept (states are spilled to disk)")
    replay_batch: int = _help(2, "transitions per update: the newest plus replayed ones")
    replay_alpha: float = _help(0.6, "prioritisation exponent (0: uniform)")
    replay_beta: float = _help(0.4, "importance-sampling exponent")
    target_network: bool = _help(
        False, "evaluate a' with a target network (copied every target_every)"
    )
    target_every: int = _help(500, "iterations between target-network copies")
    huber_delta: float = _help(1.0, "Huber loss transition point")
    grad_clip_norm: float = _help(10.0, "clip the gradient norm (0: off)")
    precision: Literal["auto", "bf16", "fp32"] = _help(
        "auto", "autocast precision of the Q-network"
    )
    scorer_proposals: int = _help(300, "RPN proposals the scorer keeps (fewer: faster, see README)")
    checkpoint_every: int = _help(100, "iterations between checkpoints (resume starts there)")
    plot_every: int = _help(50, "iterations between updates of the failure-rate plot")
    threads: int = _help(0, "torch threads (0: one per CPU core)")
    device: str = _help("auto", "auto, cpu or cuda[:N]")

    def __post_init__(self) -> None:
        if self.condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {sorted(CONDITIONS)}, got {self.condition}")
        if self.iterations < 1 or self.max_pushes < 1 or self.replay_batch < 1:
            raise ValueError("iterations, max_pushes and replay_batch must be >= 1")
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError("need 1 <= min_objects <= max_objects")
        if not 0 <= self.epsilon_end <= self.epsilon_start <= 1:
            raise ValueError("need 0 <= epsilon_end <= epsilon_start <= 1")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")

    @property
    def mask_threshold(self) -> float:
        return CONDITIONS[self.condition][0]

    @property
    def success_threshold(self) -> float:
        return CONDITIONS[self.condition][1]
