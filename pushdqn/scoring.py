"""The scored push environment: a `PushEnv` with the frozen Mask-RG as its score function.

One builder for every caller (training, the benchmark, `pipelines play`), so they cannot drift
apart in how a heap is scored: thresholds, the RPN proposals the scorer keeps, the device and the
camera size (the scorer's training size unless set) all come from one `ScoredEnvSpec`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maskrg.masks import DEFAULT_MASK_RULE, MaskRule
from pushdqn.env import EnvConfig, PushEnv
from pushdqn.errors import PushDQNError


@dataclass(frozen=True)
class ScoredEnvSpec:
    scorer_checkpoint: Path  # a train-maskrg checkpoint (best.pt)
    confidence: float  # detections below it never count (the paper ties it to `iou`)
    iou: float  # a true detection's mask IoU with its object must exceed it
    success_threshold: float  # an episode succeeds when M exceeds it
    max_pushes: int
    scorer_proposals: int = 300  # RPN proposals per level and kept after NMS
    scorer_mask_rule: MaskRule = DEFAULT_MASK_RULE  # how the scorer makes its masks
    camera_px: int = 0  # 0: the size the scorer was trained on
    device: str = "auto"
    scorer_precision: str = "auto"  # bf16 where the machine runs it natively, else fp32
    min_objects: int = EnvConfig.min_objects  # of a random heap (reset without a heap file)
    max_objects: int = EnvConfig.max_objects
    # Eq. 2 and its change detection (the paper's values; Push-DQN's reward variants set them).
    reward_scale: float = EnvConfig.reward_scale
    no_change_reward: float = EnvConfig.no_change_reward
    change_pixels: int = EnvConfig.change_pixels
    change_threshold_m: float = EnvConfig.change_threshold_m


def make_scored_env(assets: list[Any], datagen_cfg: Any, spec: ScoredEnvSpec) -> PushEnv:
    """A push environment over `assets` (datagen's ObjectAssets) with physics and rendering from
    `datagen_cfg`, scored by the Mask-RG of `spec`."""
    from common.gl_and_torch import import_triton_before_gl
    from maskrg.scorer import Scorer

    import_triton_before_gl()  # the environment renders; the scorer runs torch
    proposals = (spec.scorer_proposals, spec.scorer_proposals)
    scorer = Scorer(
        Path(spec.scorer_checkpoint),
        spec.confidence,
        spec.iou,
        device=spec.device,
        precision=spec.scorer_precision,
        proposals=proposals,
        mask_rule=spec.scorer_mask_rule,
    )
    check_scorer_camera(scorer, datagen_cfg.camera_height_m)
    camera_px = spec.camera_px or int(scorer.meta["native_size"])
    datagen_cfg = dataclasses.replace(datagen_cfg, image_size=camera_px)
    return PushEnv(assets, datagen_cfg, scorer, env_config(spec))


def check_scorer_camera(scorer: Any, camera_height_m: float) -> None:
    """A scorer that cuts its masks at its training camera's table needs that camera height."""
    table_m = scorer.preprocessing.table_depth_m
    if scorer.mask_rule.min_height_m > 0 and abs(table_m - camera_height_m) > 1e-4:
        raise PushDQNError(
            f"the scorer cuts its masks at a table {table_m} m below its camera (the camera it "
            f"was trained with), but this camera is {camera_height_m} m above the table: set "
            f"datagen.camera_height_m={table_m}, or turn the cut off with "
            "pushdqn.scorer_foreground_min_height_m=0 (pushdqn_eval.* for the benchmark)"
        )


def env_config(spec: ScoredEnvSpec) -> EnvConfig:
    """The environment settings of a scored environment: heaps, episode and Eq. 2."""
    return EnvConfig(
        min_objects=spec.min_objects,
        max_objects=spec.max_objects,
        max_pushes=spec.max_pushes,
        success_threshold=spec.success_threshold,
        reward_scale=spec.reward_scale,
        no_change_reward=spec.no_change_reward,
        change_pixels=spec.change_pixels,
        change_threshold_m=spec.change_threshold_m,
    )


def scorer_checkpoint(cfg: Any, upstream: dict[str, Path]) -> Path:
    """The Mask-RG a [pushdqn] config scores with: its `scorer_checkpoint` when set, else the
    best checkpoint of the stage's upstream train-maskrg run."""
    if cfg.scorer_checkpoint:
        return Path(cfg.scorer_checkpoint)
    return Path(upstream["train-maskrg"]) / "checkpoints" / "best.pt"


def training_env_spec(cfg: Any, scorer_checkpoint: Path) -> ScoredEnvSpec:
    """The scored environment of a [pushdqn] config: heaps, pushes, proposals, device and camera
    from the keys of the same name; confidence and IoU at the condition's mask threshold (the
    paper ties them together)."""
    same_name = {
        f.name: getattr(cfg, f.name)
        for f in dataclasses.fields(ScoredEnvSpec)
        if f.name not in ("scorer_checkpoint", "confidence", "iou", "scorer_mask_rule")
    }
    return ScoredEnvSpec(
        scorer_checkpoint=Path(scorer_checkpoint),
        confidence=cfg.mask_threshold,
        iou=cfg.mask_threshold,
        scorer_mask_rule=cfg.scorer_mask_rule,
        **same_name,
    )
