"""ROI pooling that uses every intra-op thread, at inference and in training's backward pass.

torchvision's RoIAlign runs on one thread on the CPU: at the scorer's 300 proposals on a 512x512
scene it was about a fifth of the scene's time while the second core waited. A box's pooled
features depend on that box alone, so pooling chunks of the boxes in parallel threads (the
kernel releases the GIL) and concatenating them in order gives exactly the single call's result.

In training the backward pass is the costly half (12 % of a cpu-preset iteration on a 2-vCPU
EPYC, one thread). A box's gradient lands in its own image's maps only, so each image's boxes
are scattered back in a thread of their own, in their original order: every gradient element
receives the same additions in the same order as in torchvision's single call.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import torch
from torch import Tensor
from torchvision.ops import MultiScaleRoIAlign

_EXECUTORS: dict[tuple[int, int], ThreadPoolExecutor] = {}


def _executor(threads: int) -> ThreadPoolExecutor:
    # Keyed by process: a forked benchmark worker has none of its parent's threads.
    key = (os.getpid(), threads)
    if key not in _EXECUTORS:
        # One intra-op thread each: a new thread would otherwise start OpenMP teams as wide as
        # the machine for its small ops, oversubscribing the cores the pool already fills.
        _EXECUTORS[key] = ThreadPoolExecutor(
            threads, thread_name_prefix="roi-pool", initializer=torch.set_num_threads, initargs=(1,)
        )
    return _EXECUTORS[key]


class _RoIAlignImageByImageBackward(torch.autograd.Function):
    """torchvision's RoIAlign on float32 maps, its backward pass run image by image in threads."""

    @staticmethod
    def forward(ctx, maps, rois, spatial_scale, output_size, sampling_ratio):
        ctx.save_for_backward(rois)
        ctx.pool = (spatial_scale, output_size, sampling_ratio, maps.shape)
        # aligned=False, as MultiScaleRoIAlign pools
        return torch.ops.torchvision.roi_align(
            maps, rois, spatial_scale, *output_size, sampling_ratio, False
        )

    @staticmethod
    def backward(ctx, grad):
        (rois,) = ctx.saved_tensors
        spatial_scale, (height, width), sampling_ratio, (images, channels, rows, cols) = ctx.pool
        image_of_roi = rois[:, 0].long()

        def one_image(image: int) -> Tensor:
            picked = torch.where(image_of_roi == image)[0]  # in their original order
            own_rois = rois[picked].clone()
            own_rois[:, 0] = 0
            return torch.ops.torchvision._roi_align_backward(
                grad[picked], own_rois, spatial_scale, height, width,
                1, channels, rows, cols, sampling_ratio, False,
            )  # fmt: skip

        threads = min(torch.get_num_threads(), images)
        grad_maps = torch.cat(list(_executor(threads).map(one_image, range(images))))
        return grad_maps, None, None, None, None


class ThreadedRoIAlign(MultiScaleRoIAlign):
    """MultiScaleRoIAlign that uses torch's intra-op threads on the CPU where it can do so
    exactly: at inference it splits one image's boxes over them (float32 maps:
    prepare_for_inference converts them; autocast is per thread, so bf16 maps take
    torchvision's path), in training it runs the backward pass image by image."""

    min_boxes_per_thread = 16

    def forward(
        self, x: dict[str, Tensor], boxes: list[Tensor], image_shapes: list[tuple[int, int]]
    ) -> Tensor:
        if self._backward_by_image(x, boxes):
            return self._pool_with_backward_by_image(x, boxes)
        threads = self._threads(x, boxes)
        if threads < 2:
            return super().forward(x, boxes, image_shapes)

        def pool(chunk: Tensor) -> Tensor:
            with torch.no_grad():
                return MultiScaleRoIAlign.forward(self, x, [chunk], image_shapes)

        chunks = torch.tensor_split(boxes[0], threads)
        return torch.cat(list(_executor(threads).map(pool, chunks)))

    def _backward_by_image(self, x: dict[str, Tensor], boxes: list[Tensor]) -> bool:
        # The first call sets the level scales (torchvision's path does it).
        if self.scales is None or len(boxes) < 2 or torch.get_num_threads() < 2:
            return False
        maps = [x[name] for name in self.featmap_names]
        if not torch.is_grad_enabled() or any(m.device.type != "cpu" for m in maps):
            return False
        # It pools in float32, as torchvision does for float32 maps and under CPU autocast (its
        # rule casts them); other dtypes without autocast keep torchvision's path.
        return torch.is_autocast_enabled("cpu") or all(m.dtype == torch.float32 for m in maps)

    def _pool_with_backward_by_image(self, x: dict[str, Tensor], boxes: list[Tensor]) -> Tensor:
        """What MultiScaleRoIAlign computes, level by level as it does (its level of each box,
        its scales, float32 pooling as torchvision's autocast rule runs it, the result in the
        maps' dtype), with each level's backward pass image by image."""
        maps = [x[name] for name in self.featmap_names]
        levels = self.map_levels(boxes)
        rois = torch.cat(
            [torch.cat([torch.full_like(b[:, :1], i), b], dim=1) for i, b in enumerate(boxes)]
        )
        pooled = maps[0].new_zeros((len(rois), maps[0].shape[1], *self.output_size))
        for level, (level_maps, scale) in enumerate(zip(maps, self.scales, strict=True)):
            picked = torch.where(levels == level)[0]
            level_pooled = _RoIAlignImageByImageBackward.apply(
                level_maps.float(), rois[picked].float(), scale, self.output_size,
                self.sampling_ratio,
            )  # fmt: skip
            pooled[picked] = level_pooled.to(pooled.dtype)
        return pooled

    def _threads(self, x: dict[str, Tensor], boxes: list[Tensor]) -> int:
        if self.scales is None or len(boxes) != 1 or torch.is_grad_enabled():
            return 1  # the first call sets the level scales; a batch keeps its image order
        if boxes[0].device.type != "cpu":
            return 1
        if any(x[name].dtype != torch.float32 for name in self.featmap_names):
            return 1
        return min(torch.get_num_threads(), len(boxes[0]) // self.min_boxes_per_thread)
