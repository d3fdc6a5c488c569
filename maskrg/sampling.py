"""ROI sampling that depends only on (seed, epoch, image): the same ROIs whichever process of a
data-parallel run, and whichever position in a batch, an image has.

torchvision's RPN and ROI heads draw their balanced positive/negative samples from the global
torch RNG, image after image: in a run split over two processes the second image of a batch
would see another stream than in one process. Each image's draw here comes from its own
generator, so one process and N processes train on the same samples.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torchvision.models.detection import MaskRCNN

RPN_STREAM, ROI_STREAM = 1, 2


class KeyedSampler:
    """Balanced sampling with torchvision's counts: up to batch_size_per_image * fraction
    positives (label >= 1), negatives (label 0) for the rest; labels -1 are ignored. `keys`
    names the images of the next batch: (epoch, image id) each."""

    def __init__(
        self, batch_size_per_image: int, positive_fraction: float, seed: int, stream: int
    ) -> None:
        self.batch_size_per_image = batch_size_per_image
        self.positive_fraction = positive_fraction
        self.seed, self.stream = seed, stream
        self.keys: Sequence[tuple[int, int]] = ()

    def _generator(self, epoch: int, image_id: int) -> torch.Generator:
        entropy = np.random.SeedSequence([self.seed, self.stream, epoch, image_id])
        return torch.Generator().manual_seed(int(entropy.generate_state(1, np.uint64)[0] >> 1))

    def __call__(
        self, matched: list[torch.Tensor]
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        if len(self.keys) != len(matched):
            raise RuntimeError(
                f"KeyedSampler got {len(matched)} images but keys for {len(self.keys)}: set "
                "keys (epoch, image id) for every batch before the training forward pass"
            )
        positives, negatives = [], []
        for labels, (epoch, image_id) in zip(matched, self.keys, strict=True):
            generator = self._generator(epoch, image_id)
            pos = torch.where(labels >= 1)[0]
            neg = torch.where(labels == 0)[0]
            n_pos = min(int(self.batch_size_per_image * self.positive_fraction), pos.numel())
            n_neg = min(self.batch_size_per_image - n_pos, neg.numel())
            positives.append(_mask_of(labels, _pick(pos, n_pos, generator)))
            negatives.append(_mask_of(labels, _pick(neg, n_neg, generator)))
        return positives, negatives


def _pick(indices: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    order = torch.randperm(indices.numel(), generator=generator)[:n]
    return indices[order.to(indices.device)]


def _mask_of(labels: torch.Tensor, chosen: torch.Tensor) -> torch.Tensor:
    mask = torch.zeros_like(labels, dtype=torch.uint8)
    mask[chosen] = 1
    return mask


class KeyedSamplers:
    """The RPN's and the ROI heads' samplers of one model, keyed together."""

    def __init__(self, model: MaskRCNN, seed: int) -> None:
        rpn, roi = model.rpn.fg_bg_sampler, model.roi_heads.fg_bg_sampler
        self.rpn = KeyedSampler(rpn.batch_size_per_image, rpn.positive_fraction, seed, RPN_STREAM)
        self.roi = KeyedSampler(roi.batch_size_per_image, roi.positive_fraction, seed, ROI_STREAM)
        model.rpn.fg_bg_sampler = self.rpn
        model.roi_heads.fg_bg_sampler = self.roi

    def set_batch(self, epoch: int, targets: Sequence[dict]) -> None:
        keys = [(epoch, int(t["image_id"])) for t in targets]
        self.rpn.keys = self.roi.keys = keys
