"""ROI pooling whose inference uses every intra-op thread.

torchvision's RoIAlign runs on one thread on the CPU: at the scorer's 300 proposals on a 512x512
scene it was about a fifth of the scene's time while the second core waited. A box's pooled
features depend on that box alone, so pooling chunks of the boxes in parallel threads (the
kernel releases the GIL) and concatenating them in order gives exactly the single call's result.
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


class ThreadedRoIAlign(MultiScaleRoIAlign):
    """MultiScaleRoIAlign that splits one image's boxes over torch's intra-op threads when it
    can do so exactly: no gradients, CPU, float32 maps (prepare_for_inference converts them;
    autocast and grad mode are per thread, so bf16 maps or training take torchvision's path)."""

    min_boxes_per_thread = 16

    def forward(
        self, x: dict[str, Tensor], boxes: list[Tensor], image_shapes: list[tuple[int, int]]
    ) -> Tensor:
        threads = self._threads(x, boxes)
        if threads < 2:
            return super().forward(x, boxes, image_shapes)

        def pool(chunk: Tensor) -> Tensor:
            with torch.no_grad():
                return MultiScaleRoIAlign.forward(self, x, [chunk], image_shapes)

        chunks = torch.tensor_split(boxes[0], threads)
        return torch.cat(list(_executor(threads).map(pool, chunks)))

    def _threads(self, x: dict[str, Tensor], boxes: list[Tensor]) -> int:
        if self.scales is None or len(boxes) != 1 or torch.is_grad_enabled():
            return 1  # the first call sets the level scales; a batch keeps its image order
        if boxes[0].device.type != "cpu":
            return 1
        if any(x[name].dtype != torch.float32 for name in self.featmap_names):
            return 1
        return min(torch.get_num_threads(), len(boxes[0]) // self.min_boxes_per_thread)
