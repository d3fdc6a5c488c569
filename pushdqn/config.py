"""Typed config of the `train-pushdqn` stage (section [pushdqn]).

Defaults are the paper's setup (VPG's two DenseNet-121 trunks, SGD lr 1e-4 momentum 0.9,
gamma 0.5, epsilon 0.5 -> 0.1, 40k iterations, Condition 1 thresholds); the cpu and smoke presets
override some of them. Each field's `help` metadata is its documentation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.config_fields import documented
from maskrg.eval_config import CONDITIONS  # the paper's conditions (the scorer owns them)
from maskrg.masks import (  # how the scorer makes its masks
    FOREGROUND_MIN_HEIGHT_M,
    MASK_PROBABILITY,
    MaskRule,
    check_foreground_cut,
    check_mask_probability,
)


@dataclass(frozen=True)
class PushDQNConfig:
    iterations: int = documented(40_000, "pushes to train for (the paper: 40k)")
    trunk: Literal["light", "densenet121"] = documented(
        "densenet121", "Q-network trunks: densenet121 (VPG, untrained) or light (the CPU default)"
    )
    condition: int = documented(
        1, "thresholds of the paper's conditions: 1 (0.80 / 0.85), 2, 3 (0.85 / 0.90)"
    )
    objects: str = documented("parts", "object set of the training heaps")
    min_objects: int = documented(28, "fewest objects of a training heap")
    max_objects: int = documented(34, "most objects of a training heap")
    max_pushes: int = documented(30, "an episode fails after this many pushes")
    camera_px: int = documented(
        0,
        "camera image side (0: the scorer's native size, its dataset's images, not its training crops)",
    )
    optimizer: Literal["sgd", "adamw"] = documented("sgd", "sgd (the paper) or adamw")
    lr: float = documented(1e-4, "learning rate")
    momentum: float = documented(0.9, "SGD momentum")
    weight_decay: float = documented(2e-5, "weight decay (VPG's)")
    gamma: float = documented(0.5, "discount of Eq. 3")
    reward_scale: float = documented(10.0, "Eq. 2's scale: r = sign(dM) (reward_scale dM)^2")
    no_change_reward: float = documented(-0.5, "Eq. 2's reward of a push that changed nothing")
    change_pixels: int = documented(
        300, "a push changed the scene when more heightmap cells than this moved ..."
    )
    change_threshold_m: float = documented(0.01, "... by more than this")
    epsilon_start: float = documented(0.5, "exploration at iteration 0")
    epsilon_end: float = documented(0.1, "exploration floor")
    epsilon_decay: float = documented(0.9998, "epsilon = max(end, start * decay^iteration) (VPG's)")
    explore: Literal["random-beside", "random"] = documented(
        "random-beside",
        "an exploring push: random-beside (from free table, facing an object) or random (from a "
        "random occupied cell, the random baseline: it often passes over what it starts on)",
    )
    replay_capacity: int = documented(10_000, "transitions kept (states are spilled to disk)")
    replay_batch: int = documented(2, "transitions per update: the newest plus replayed ones")
    replay_alpha: float = documented(0.6, "prioritisation exponent (0: uniform)")
    replay_beta: float = documented(0.4, "importance-sampling exponent")
    target_network: bool = documented(
        False, "evaluate a' with a target network (copied every target_every)"
    )
    target_every: int = documented(500, "iterations between target-network copies")
    huber_delta: float = documented(1.0, "Huber loss transition point")
    grad_clip_norm: float = documented(10.0, "clip the gradient norm (0: off)")
    precision: Literal["auto", "bf16", "fp32"] = documented(
        "auto", "autocast precision of the Q-network"
    )
    scorer_precision: Literal["auto", "bf16", "fp32"] = documented(
        "auto", "autocast precision of the scorer that gives the reward"
    )
    channels_last: bool = documented(
        True,
        "the Q-network in channels_last layout on the CPU (its 16-direction maps about a third "
        "faster in bf16; the benchmark acts with the layout a network trained with)",
    )
    scorer_proposals: int = documented(
        300, "RPN proposals the scorer keeps (fewer: faster, see README)"
    )
    scorer_foreground_min_height_m: float = documented(
        FOREGROUND_MIN_HEIGHT_M,
        "the scorer cuts its masks to the pixels more than this above the table (0: not cut)",
    )
    scorer_mask_probability: float = documented(
        MASK_PROBABILITY,
        "a pixel belongs to a scorer detection whose mask probability exceeds this (Mask R-CNN: "
        "0.5)",
    )
    scorer_disjoint_masks: bool = documented(
        True,
        "a pixel several scorer detections claim stays with the one of highest score times "
        "probability (false: masks may overlap)",
    )
    scorer_checkpoint: str = documented(
        "",
        "a Mask-RG checkpoint (.pt) to score with instead of this config's train-maskrg run (one "
        "trained elsewhere, or kept from before a toolkit upgrade); its sha256 is fingerprinted",
    )
    checkpoint_every: int = documented(100, "iterations between checkpoints (resume starts there)")
    plot_every: int = documented(50, "iterations between updates of the failure-rate plot")
    threads: int = documented(0, "torch threads (0: one per CPU core)")
    device: str = documented("auto", "auto, cpu or cuda[:N]")

    def __post_init__(self) -> None:
        if self.condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {sorted(CONDITIONS)}, got {self.condition}")
        check_foreground_cut("scorer_foreground_min_height_m", self.scorer_foreground_min_height_m)
        check_mask_probability("scorer_mask_probability", self.scorer_mask_probability)
        if self.iterations < 1 or self.max_pushes < 1 or self.replay_batch < 1:
            raise ValueError("iterations, max_pushes and replay_batch must be >= 1")
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError("need 1 <= min_objects <= max_objects")
        if not 0 <= self.epsilon_end <= self.epsilon_start <= 1:
            raise ValueError("need 0 <= epsilon_end <= epsilon_start <= 1")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not self.reward_scale > 0 or self.no_change_reward > 0:
            raise ValueError(
                f"need reward_scale > 0 and no_change_reward <= 0, got {self.reward_scale} and "
                f"{self.no_change_reward}"
            )
        if self.change_pixels < 0 or not self.change_threshold_m > 0:
            raise ValueError("need change_pixels >= 0 and change_threshold_m > 0")

    @property
    def mask_threshold(self) -> float:
        return CONDITIONS[self.condition][0]

    @property
    def success_threshold(self) -> float:
        return CONDITIONS[self.condition][1]

    @property
    def scorer_mask_rule(self) -> MaskRule:
        """How the scorer makes its masks (maskrg.masks)."""
        return scorer_mask_rule(self)


def scorer_mask_rule(cfg) -> MaskRule:
    """The mask rule of a config with the three scorer_* mask keys ([pushdqn], [pushdqn_eval])."""
    return MaskRule(
        cfg.scorer_mask_probability, cfg.scorer_disjoint_masks, cfg.scorer_foreground_min_height_m
    )
