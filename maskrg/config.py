"""Typed configs of Mask-RG's model and its training (`train-maskrg`). The evaluation's config is
in maskrg.eval_config, outside the training code: editing it must not retrain a model.

Defaults are the paper's recipe (R50-FPN, SGD lr 1e-4, momentum 0.9, weight decay 5e-5, batch 5,
40 epochs, linear warm-up); the `cpu` and `smoke` presets override some of them. Each field's
`help` metadata is its documentation (printed by `pipelines config train-maskrg`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.config_fields import documented, documented_factory

Backbone = Literal["resnet50_fpn", "resnet18_fpn", "mobilenet_v3_fpn"]
Norm = Literal["batch", "group"]
Precision = Literal["auto", "bf16", "fp32"]


@dataclass(frozen=True)
class ModelConfig:
    """The category-agnostic Mask R-CNN (torchvision), built with weights=None: nothing is
    downloaded, everything trains from scratch."""

    backbone: Backbone = documented(
        "resnet50_fpn", "resnet50_fpn (the paper), resnet18_fpn, mobilenet_v3_fpn"
    )
    norm: Norm = documented(
        "batch",
        "backbone normalisation: batch or group (FrozenBatchNorm is the identity from scratch)",
    )
    image_size: int = documented(
        0, "side the network sees (images are resized to it); 0: the dataset's native size"
    )
    anchor_sizes: tuple[int, ...] = documented(
        (16, 32, 64, 128, 256), "anchor side in pixels per FPN level (at the network's image size)"
    )
    anchor_aspect_ratios: tuple[float, ...] = documented((0.5, 1.0, 2.0), "anchor aspect ratios")
    rpn_pre_nms_top_n_train: int = documented(2000, "RPN proposals per level before NMS (training)")
    rpn_post_nms_top_n_train: int = documented(2000, "RPN proposals kept after NMS (training)")
    rpn_pre_nms_top_n_test: int = documented(1000, "RPN proposals per level before NMS (inference)")
    rpn_post_nms_top_n_test: int = documented(1000, "RPN proposals kept after NMS (inference)")
    rpn_batch_size_per_image: int = documented(256, "anchors sampled per image for the RPN loss")
    box_batch_size_per_image: int = documented(
        512,
        "ROIs sampled per image for the box/mask heads (the mask head's CPU cost grows with it)",
    )
    box_positive_fraction: float = documented(0.25, "positive fraction of the sampled ROIs")
    detections_per_image: int = documented(100, "most detections per image (COCO's maxDets is 100)")
    score_threshold: float = documented(0.05, "detections below this confidence are dropped")
    mask_head_layers: int = documented(4, "3x3 conv layers of the mask head (torchvision: 4)")
    mask_roi_size: int = documented(
        14,
        "side of the feature window the mask head reads per detection; it predicts masks of "
        "twice this side (torchvision: 14, 28x28 masks). A 28x28 mask stretched over a 150-pixel "
        "part is 5 pixels per cell at the boundary",
    )
    mask_head_channels: int = documented(256, "channels of the mask head's conv layers")
    fpn_channels: int = documented(
        256,
        "channels of the FPN's levels (ResNet backbones; torchvision: 256): what the RPN and "
        "ROI heads read, so the stride-4 level's convolutions cost its square",
    )
    first_conv_fp32: bool = documented(
        False, "run the backbone's first convolution in float32 under bf16 autocast"
    )

    def __post_init__(self) -> None:
        if self.image_size != 0 and not 64 <= self.image_size <= 4096:
            raise ValueError(
                f"image_size must be 0 (native) or in [64, 4096], got {self.image_size}"
            )
        if self.detections_per_image < 100:
            raise ValueError(
                f"detections_per_image must be >= 100 (COCO evaluates 100), got {self.detections_per_image}"
            )
        if not 0.0 <= self.score_threshold < 1.0:
            raise ValueError(f"score_threshold must be in [0, 1), got {self.score_threshold}")
        if not self.anchor_sizes or min(self.anchor_sizes) < 2:
            raise ValueError(f"anchor_sizes must be positive pixel sizes, got {self.anchor_sizes}")
        if self.box_batch_size_per_image < 8 or self.rpn_batch_size_per_image < 8:
            raise ValueError("box_batch_size_per_image and rpn_batch_size_per_image must be >= 8")
        if not 1 <= self.mask_head_layers <= 8:
            raise ValueError(f"mask_head_layers must be in [1, 8], got {self.mask_head_layers}")
        if not 7 <= self.mask_roi_size <= 64:
            raise ValueError(f"mask_roi_size must be in [7, 64], got {self.mask_roi_size}")
        if not 16 <= self.mask_head_channels <= 512:
            raise ValueError(
                f"mask_head_channels must be in [16, 512], got {self.mask_head_channels}"
            )
        if not 32 <= self.fpn_channels <= 512:
            raise ValueError(f"fpn_channels must be in [32, 512], got {self.fpn_channels}")


@dataclass(frozen=True)
class MaskRGConfig:
    """Training of the depth-only Mask R-CNN on the upstream datagen dataset."""

    model: ModelConfig = documented_factory(ModelConfig, "the network")
    epochs: int = documented(40, "passes over the training split")
    batch_size: int = documented(5, "images per SGD step")
    optimizer: Literal["sgd", "adamw"] = documented("sgd", "sgd (the paper) or adamw")
    lr: float = documented(1e-4, "peak learning rate")
    momentum: float = documented(0.9, "SGD momentum")
    weight_decay: float = documented(5e-5, "weight decay")
    warmup_iters: int = documented(
        500, "linear warm-up from lr/1000 to lr over this many iterations"
    )
    lr_schedule: Literal["constant", "cosine"] = documented(
        "constant", "after warm-up: constant (the paper) or cosine decay to 0 at the last iteration"
    )
    grad_clip_norm: float = documented(10.0, "clip the gradient's global L2 norm (0: off)")
    precision: Precision = documented(
        "auto", "auto (bf16 autocast on CPU and CUDA where supported), bf16, or fp32"
    )
    depth_near_m: float = documented(
        0.45, "depth mapped to 0 by the normalisation (closer is clipped); recorded in checkpoints"
    )
    depth_far_m: float = documented(
        0.80, "depth mapped to 1 (farther, and missing returns, are clipped to 1)"
    )
    input_encoding: Literal["depth", "height", "height_slopes"] = documented(
        "depth",
        "network input: depth (over depth_near_m..depth_far_m, in 3 channels), height (above the "
        "table, over 0..height_range_m), or height_slopes (that height, then its x and y slopes)",
    )
    height_range_m: float = documented(
        0.1, "heights mapped over 0..this by the height encodings (taller is clipped)"
    )
    train_crop_px: int = documented(
        0,
        "train on random crops of this side at the native scale (needs model.image_size 0); "
        "inference sees whole images (0: train on whole images)",
    )
    augment_flips: bool = documented(True, "random horizontal and vertical flips")
    augment_rot90: bool = documented(True, "random 90-degree rotations (top view: any is valid)")
    depth_noise_m: float = documented(
        0.0, "std of Gaussian depth noise added in training (0: none)"
    )
    max_train_images: int = documented(0, "use only the first N training images (0: all)")
    val_max_images: int = documented(0, "validate on the first N validation images (0: all)")
    val_every_epochs: int = documented(1, "validation AP every N epochs (and after the last)")
    checkpoint_every_iters: int = documented(
        500, "save last.pt every N iterations (and at every epoch end); resume starts there"
    )
    log_every_iters: int = documented(20, "progress line (loss, images/s, ETA) every N iterations")
    loader_workers: int = documented(
        2, "data-loading processes (0: load in the training process); ~80 images/s with 2 here"
    )
    threads: int = documented(0, "torch intra-op threads (0: one per CPU core)")
    device: str = documented("auto", "auto (cuda when available, else cpu), cpu, or cuda[:N]")
    processes: int = documented(
        1,
        "data-parallel training processes on this machine (torch DDP: gloo on CPU, NCCL with one "
        "GPU each on CUDA); each takes batch_size / processes images of every batch",
    )

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch_size must be >= 1")
        if self.processes < 1 or self.batch_size % self.processes:
            raise ValueError(
                f"processes must be >= 1 and divide batch_size, got {self.processes} and "
                f"{self.batch_size}: every process takes an equal share of each batch"
            )
        if self.lr <= 0 or self.weight_decay < 0 or not 0 <= self.momentum < 1:
            raise ValueError("need lr > 0, weight_decay >= 0 and momentum in [0, 1)")
        if self.warmup_iters < 0 or self.grad_clip_norm < 0 or self.depth_noise_m < 0:
            raise ValueError("warmup_iters, grad_clip_norm and depth_noise_m must be >= 0")
        if not 0 < self.depth_near_m < self.depth_far_m:
            raise ValueError(
                f"need 0 < depth_near_m < depth_far_m, got {self.depth_near_m} and {self.depth_far_m}"
            )
        if self.checkpoint_every_iters < 1 or self.log_every_iters < 1 or self.val_every_epochs < 1:
            raise ValueError(
                "checkpoint_every_iters, log_every_iters and val_every_epochs must be >= 1"
            )
        if self.train_crop_px and (self.train_crop_px < 64 or self.model.image_size):
            raise ValueError(
                f"train_crop_px {self.train_crop_px}: crops must be >= 64 pixels and train at the "
                "native scale: set maskrg.model.image_size=0 with them"
            )
        if self.height_range_m <= 0:
            raise ValueError(f"height_range_m must be > 0, got {self.height_range_m}")
        if self.loader_workers < 0 or self.threads < 0 or self.max_train_images < 0:
            raise ValueError("loader_workers, threads and max_train_images must be >= 0")
