"""A scene's masks from a Mask-RG's outputs: the mask probability threshold, the disjoint rule and
the cut at the table. Every caller that scores or reports a scene makes its masks here: the
eval-maskrg report and its M ceiling, the Push-DQN scorer, the benchmarks.

The module sits outside the training code on purpose. train-maskrg's fingerprint covers the
modules its training imports, and these rules change no weight, so tuning them never retrains a
model. Training validation (which picks best.pt) keeps maskrg.inference's plain 0.5 threshold.

Why not 0.5 and overlapping masks: a depth-only model's mask probabilities fall off slowly at an
object's outline, and two neighbours' masks both claim the pixels between them, while ground
truth masks never overlap. A lower threshold alone grows every mask over its neighbour's pixels;
with the disjoint rule each contested pixel goes to one detection, so the outline is kept and
the overlap is not (README, "Masks from the mask probabilities", measures both).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from maskrg.inference import Prediction, predict

if TYPE_CHECKING:
    from maskrg.data import Preprocessing

# The cut at the table: masks keep only the pixels standing more than this above it (0: not cut).
# Ground truth has 0.05 % of its pixels at or below 0.5 mm (simulated depth has no noise; a real
# camera's wants more).
FOREGROUND_MIN_HEIGHT_M = 0.0005
# Chosen on the val split (benchmarks/maskrg_masks.py): flat between 0.2 and 0.3 with the
# disjoint rule.
MASK_PROBABILITY = 0.25
# Only confident detections take pixels from each other: a weak duplicate neither takes a
# neighbour's pixels nor loses its own (it rarely counts, and COCO AP integrates over it).
DISJOINT_MIN_SCORE = 0.5


def check_foreground_cut(key: str, height_m: float) -> None:
    """A mask cut is a height in metres, small against the objects (0: off)."""
    if not 0.0 <= height_m < 0.05:
        raise ValueError(f"{key} {height_m}: use metres in [0, 0.05) (0 turns the cut off)")


def check_mask_probability(key: str, probability: float) -> None:
    if not 0.0 < probability < 1.0:
        raise ValueError(f"{key} {probability}: a mask probability threshold lies in (0, 1)")


@dataclass(frozen=True)
class MaskRule:
    """How a detection's binary mask is made from its mask probabilities."""

    probability: float = MASK_PROBABILITY  # a pixel is in a mask whose probability exceeds this
    disjoint: bool = True  # a pixel several confident detections claim goes to one of them
    min_height_m: float = FOREGROUND_MIN_HEIGHT_M  # and only pixels above the table (0: all)

    def __post_init__(self) -> None:
        check_mask_probability("mask probability", self.probability)
        check_foreground_cut("mask cut", self.min_height_m)

    def for_checkpoint(self, preprocessing: Preprocessing) -> MaskRule:
        """The rule a checkpoint's masks actually get: no cut without a recorded table depth (0:
        a checkpoint whose preprocessing does not record it)."""
        if preprocessing.table_depth_m > 0:
            return self
        return replace(self, min_height_m=0.0)


DEFAULT_MASK_RULE = MaskRule()


def binarise(probs: torch.Tensor, scores: torch.Tensor, rule: MaskRule) -> torch.Tensor:
    """Binary masks (N x H x W bool) from mask probabilities (N x H x W) of detections sorted by
    decreasing score. With `rule.disjoint`, a pixel claimed by several detections scoring at
    least DISJOINT_MIN_SCORE stays with the one of highest score times probability."""
    masks = probs > rule.probability
    competing = int((scores >= DISJOINT_MIN_SCORE).sum())  # a prefix: scores are sorted
    if not rule.disjoint or competing < 2:
        return masks
    contested = masks[:competing].sum(0, dtype=torch.int16) > 1
    ys, xs = torch.nonzero(contested, as_tuple=True)
    if not len(ys):
        return masks
    # Only the contested pixels are compared: a handful of percent of the image.
    claimed = masks[:competing, ys, xs]
    claim = torch.where(claimed, probs[:competing, ys, xs] * scores[:competing, None], -1.0)
    winner = claim.argmax(0)
    masks[:competing, ys, xs] = (
        winner[None] == torch.arange(competing, device=probs.device)[:, None]
    )
    return masks


def keep_above_table(
    pred: Prediction, depth_m: np.ndarray, table_depth_m: float, min_height_m: float
) -> Prediction:
    """`pred` with every mask cut to the pixels more than `min_height_m` above the table (at
    planar depth `table_depth_m`; missing depth is not above it). A depth-only model's masks
    spill onto the table around an object's outline, and the table is where the camera says.
    Boxes and scores stay. Unchanged when `min_height_m` is 0 or the table depth is unknown."""
    if min_height_m <= 0 or table_depth_m <= 0 or not len(pred):
        return pred
    with np.errstate(invalid="ignore"):  # NaN: a missing return
        above = (depth_m > 0) & (table_depth_m - depth_m > min_height_m)
    return Prediction(pred.scores, pred.boxes, pred.masks & above[None])


@torch.inference_mode()
def predict_scene(
    model: torch.nn.Module,
    preprocessing: Preprocessing,
    depth_m: np.ndarray,
    device: torch.device,
    precision: str,
    rule: MaskRule,
) -> tuple[Prediction, float]:
    """One depth image in metres through the model (in eval mode), its masks made by `rule`, and
    the wall time in milliseconds of all of it (what a scorer costs per scene)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    (pred,) = predict(
        model,
        [preprocessing.to_tensor(depth_m)],
        device,
        precision,
        lambda probabilities, scores: binarise(probabilities, scores, rule),
    )
    pred = keep_above_table(pred, depth_m, preprocessing.table_depth_m, rule.min_height_m)
    return pred, (time.perf_counter() - start) * 1000.0
