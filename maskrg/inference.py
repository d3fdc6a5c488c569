"""Running a Mask-RG model: predictions as numpy arrays and as COCO result entries.

`predict` binarises masks at probability 0.5, as training validation scores them (it picks
best.pt). A scene scored or reported gets its masks from maskrg.masks instead (its threshold,
the disjoint rule, the cut at the table), which lies outside the training code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from pycocotools import mask as mask_utils

from common.torch_runtime import autocast

MASK_PROBABILITY_THRESHOLD = 0.5  # training validation: a pixel is in a mask above 0.5


@dataclass
class Prediction:
    """One image's detections, sorted by decreasing score."""

    scores: np.ndarray  # (N,) float32
    boxes: np.ndarray  # (N, 4) XYXY float32, in input pixels
    masks: np.ndarray  # (N, H, W) bool

    def __len__(self) -> int:
        return len(self.scores)

    def rles(self) -> list[dict]:
        if not len(self):
            return []
        rles = mask_utils.encode(
            np.asfortranarray(np.transpose(self.masks, (1, 2, 0)).astype(np.uint8))
        )
        for rle in rles:
            rle["counts"] = rle["counts"].decode("ascii")
        return rles


def prepare_for_inference(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """Eval mode on `device`; channels_last on CPU (the fastest layout for bf16 convolutions);
    the ROI heads pool from float32 copies of the feature maps made once (below)."""
    model.eval().to(device)
    if device.type == "cpu":
        model.to(memory_format=torch.channels_last)
    pool_from_float32_features(model, True)
    return model


def pool_from_float32_features(model: torch.nn.Module, enabled: bool) -> None:
    """Convert the feature maps to float32 contiguous once before the ROI heads (`enabled`), or
    let each RoIAlign call convert them itself (torchvision's way; the benchmark compares)."""
    handle = getattr(model, "_float32_features_hook", None)
    if enabled and handle is None:
        hook = model.roi_heads.register_forward_pre_hook(_float32_contiguous_features)
        model._float32_features_hook = hook
    elif not enabled and handle is not None:
        handle.remove()
        model._float32_features_hook = None


def _float32_contiguous_features(module: torch.nn.Module, args: tuple) -> tuple:
    # RoIAlign runs in float32 on contiguous maps whatever autocast and the layout say, so each
    # of its calls (box head, then mask head) copied the bf16 channels_last maps twice, a fifth
    # of a CPU scene's time. One conversion here gives both calls the same values, so the
    # predictions are bit-identical.
    features, *rest = args
    converted = type(features)(
        (name, f.to(torch.float32, memory_format=torch.contiguous_format))
        for name, f in features.items()
    )
    return (converted, *rest)


# (mask probabilities N x H x W, scores N, both sorted by decreasing score) -> bool masks
MasksOf = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def masks_above_one_half(probabilities: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    return probabilities > MASK_PROBABILITY_THRESHOLD


@torch.inference_mode()
def predict(
    model: torch.nn.Module,
    images: list[torch.Tensor],
    device: torch.device,
    precision: str,
    masks_of: MasksOf = masks_above_one_half,
) -> list[Prediction]:
    """Detections for a list of preprocessed images (C x H x W); the model must be in eval mode.
    `masks_of` makes the masks from the sorted detections (maskrg.masks passes its rule)."""
    with autocast(device, precision):
        outputs = model([im.to(device) for im in images])
    preds = []
    for out in outputs:
        order = torch.argsort(out["scores"].float(), descending=True)
        scores = out["scores"][order].float()
        masks = masks_of(out["masks"][order, 0].float(), scores)
        preds.append(
            Prediction(
                scores=scores.cpu().numpy(),
                boxes=out["boxes"][order].float().cpu().numpy(),
                masks=masks.cpu().numpy(),
            )
        )
    return preds


def coco_results(image_id: int, pred: Prediction) -> list[dict]:
    """COCO result entries (segm and bbox in one: each tool reads the field it needs)."""
    entries = []
    for rle, box, score in zip(pred.rles(), pred.boxes, pred.scores, strict=True):
        x1, y1, x2, y2 = (float(v) for v in box)
        entries.append(
            {
                "image_id": int(image_id),
                "category_id": 1,
                "segmentation": rle,
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "score": float(score),
            }
        )
    return entries
