"""Typed config of the `eval-maskrg` stage (section [maskrg_eval]): the COCO report of a trained
Mask-RG and its M ceiling. Each field's `help` metadata is its documentation.

It is apart from maskrg.config (the model and its training) so that train-maskrg's fingerprint,
which covers the modules its training imports, does not change when the evaluation does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.config_fields import documented
from maskrg.config import Precision
from maskrg.masks import (
    FOREGROUND_MIN_HEIGHT_M,
    MASK_PROBABILITY,
    MaskRule,
    check_foreground_cut,
    check_mask_probability,
)

# Design section 10: (mask / confidence threshold, success threshold) per condition of the
# paper's benchmark. The scorer's thresholds; the M ceiling of eval-maskrg reports each.
CONDITIONS = {1: (0.80, 0.85), 2: (0.85, 0.85), 3: (0.85, 0.90)}


@dataclass(frozen=True)
class MaskRGEvalConfig:
    """COCO evaluation report of a trained Mask-RG."""

    split: Literal["train", "val", "test"] = documented("test", "dataset split evaluated")
    max_images: int = documented(0, "evaluate only the first N images of the split (0: all)")
    checkpoint: Literal["best", "last"] = documented(
        "best", "which checkpoint of the train-maskrg run: best (validation AP) or last"
    )
    checkpoint_file: str = documented(
        "",
        "a Mask-RG checkpoint (.pt) to evaluate instead of this config's train-maskrg run (one "
        "trained elsewhere, or kept from before a toolkit upgrade); its sha256 is fingerprinted",
    )
    score_threshold: float = documented(
        0.05, "keep detections above this confidence (COCO practice: low, AP integrates over it)"
    )
    recall_ious: tuple[float, ...] = documented(
        (0.5, 0.75, 0.85), "IoU thresholds of the recall tables (0.85: the benchmark's mAR@.85)"
    )
    recall_confidence: float = documented(
        0.0, "only detections above this confidence count for the recall tables (0: COCO-style)"
    )
    overlays: int = documented(3, "best and worst scenes drawn as overlays (each)")
    foreground_min_height_m: float = documented(
        FOREGROUND_MIN_HEIGHT_M,
        "cut predicted masks to the pixels more than this above the table, as the scorer does "
        "(0: the model's masks as they are)",
    )
    mask_probability: float = documented(
        MASK_PROBABILITY,
        "a pixel belongs to a detection whose mask probability exceeds this (Mask R-CNN: 0.5)",
    )
    disjoint_masks: bool = documented(
        True,
        "a pixel several detections (score >= 0.5) claim stays with the one of highest score "
        "times probability: ground-truth masks never overlap (false: masks may overlap)",
    )
    ceiling_conditions: tuple[tuple[float, float], ...] = documented(
        tuple(CONDITIONS.values()),
        "(mask/confidence threshold, success threshold) pairs the M ceiling is measured at on "
        "the layouts stage's singulated layouts (default: the paper's Conditions 1-3)",
    )
    precision: Precision = documented(
        "auto", "inference precision: auto (bf16 where faster), bf16, fp32"
    )
    threads: int = documented(0, "torch intra-op threads (0: one per CPU core)")
    device: str = documented("auto", "auto (cuda when available, else cpu), cpu, or cuda[:N]")

    def __post_init__(self) -> None:
        if self.max_images < 0 or self.overlays < 0 or self.threads < 0:
            raise ValueError("max_images, overlays and threads must be >= 0")
        check_foreground_cut("foreground_min_height_m", self.foreground_min_height_m)
        check_mask_probability("mask_probability", self.mask_probability)
        if not self.recall_ious or not all(0.0 < t < 1.0 for t in self.recall_ious):
            raise ValueError(f"recall_ious must be IoUs in (0, 1), got {self.recall_ious}")
        if not 0.0 <= self.score_threshold < 1.0 or not 0.0 <= self.recall_confidence < 1.0:
            raise ValueError("score_threshold and recall_confidence must be in [0, 1)")
        if any(t < self.score_threshold or not 0 < s < 1 for t, s in self.ceiling_conditions):
            raise ValueError(
                f"ceiling_conditions {self.ceiling_conditions}: each (threshold, success) needs a "
                f"threshold >= score_threshold ({self.score_threshold}) and a success in (0, 1)"
            )

    @property
    def mask_rule(self) -> MaskRule:
        """How the report's masks are made (maskrg.masks), as the scorer makes its own."""
        return MaskRule(self.mask_probability, self.disjoint_masks, self.foreground_min_height_m)
