"""The benchmark's environments: one per (object set, condition), built in whatever process runs
the episodes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from maskrg.masks import DEFAULT_MASK_RULE, MaskRule
from pushdqn.config import CONDITIONS
from pushdqn.errors import BenchmarkError

if TYPE_CHECKING:  # imported where an environment is built: MuJoCo loads only in the workers
    from pushdqn.env import PushEnv


@dataclass(frozen=True)
class EnvFactory:
    """Builds the environment of an (object set, condition) in any process (it pickles): the
    Mask-RG scorer at the condition's thresholds, the camera at the scorer's training size."""

    scorer_checkpoint: Path
    objects_dirs: Mapping[str, Path]  # object set name -> its `objects` run folder
    datagen: Any  # DatagenConfig (physics, workspace, renderer)
    max_pushes: int
    scorer_proposals: int = 300
    scorer_mask_rule: MaskRule = DEFAULT_MASK_RULE
    camera_px: int = 0  # 0: the scorer's training size (as in training, pushdqn.camera_px)
    device: str = "auto"

    def __call__(self, object_set: str, condition: int) -> PushEnv:
        from datagen.objects import load_assets
        from pushdqn.scoring import ScoredEnvSpec, make_scored_env

        if object_set not in self.objects_dirs:
            raise BenchmarkError(
                f"no object set {object_set!r} for the heaps: have {sorted(self.objects_dirs)}"
            )
        mask, success = CONDITIONS[condition]
        spec = ScoredEnvSpec(
            scorer_checkpoint=self.scorer_checkpoint,
            confidence=mask,
            iou=mask,
            success_threshold=success,
            max_pushes=self.max_pushes,
            scorer_proposals=self.scorer_proposals,
            scorer_mask_rule=self.scorer_mask_rule,
            camera_px=self.camera_px,
            device=self.device,
        )
        return make_scored_env(load_assets(Path(self.objects_dirs[object_set])), self.datagen, spec)
