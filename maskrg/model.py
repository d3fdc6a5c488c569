"""The category-agnostic, depth-only Mask R-CNN (torchvision), built from scratch.

Every backbone is built with weights=None: nothing is downloaded anywhere we run. From scratch,
torchvision's FrozenBatchNorm2d would be the identity, so the backbone uses trainable BatchNorm
or GroupNorm. All three backbones give the same five feature levels (strides 4, 8, 16, 32 and a
max-pooled 64), so anchors and ROI pooling are configured the same way for each.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn
from torchvision.models import resnet
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN, mobilenet_backbone
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool

from maskrg.config import ModelConfig
from maskrg.roi_pool import ThreadedRoIAlign

FEATURE_MAPS = ("0", "1", "2", "3")  # pooled by the ROI heads; "pool" only feeds the RPN
N_LEVELS = 5
NUM_CLASSES = 2  # background and "object"
# MobileNetV3-Large stages 1, 2, 3 and 5 have strides 4, 8, 16 and 32 (stage 4 repeats 32).
_MOBILENET_RETURNED_LAYERS = [1, 2, 3, 5]


def norm_layer(kind: str) -> Callable[[int], nn.Module]:
    if kind == "batch":
        return nn.BatchNorm2d
    if kind == "group":
        # 32 groups where the width allows it (MobileNet has 16- and 24-channel layers).
        return lambda channels: nn.GroupNorm(math.gcd(32, channels), channels)
    raise ValueError(f"unknown norm '{kind}': use batch or group")


def build_backbone(cfg: ModelConfig) -> nn.Module:
    norm = norm_layer(cfg.norm)
    if cfg.backbone in ("resnet50_fpn", "resnet18_fpn"):
        return resnet_fpn(cfg.backbone.removesuffix("_fpn"), norm, cfg.fpn_channels)
    if cfg.fpn_channels != 256:
        raise ValueError(
            f"fpn_channels={cfg.fpn_channels} needs a ResNet backbone (torchvision's "
            f"{cfg.backbone} has a 256-channel FPN): set maskrg.model.fpn_channels=256 or "
            "maskrg.model.backbone=resnet18_fpn"
        )
    if cfg.backbone == "mobilenet_v3_fpn":
        return mobilenet_backbone(
            backbone_name="mobilenet_v3_large",
            weights=None,
            fpn=True,
            norm_layer=norm,
            trainable_layers=6,
            returned_layers=_MOBILENET_RETURNED_LAYERS,
        )
    raise ValueError(f"unknown backbone '{cfg.backbone}'")


def resnet_fpn(name: str, norm: Callable[[int], nn.Module], fpn_channels: int) -> BackboneWithFPN:
    """A ResNet from scratch, every layer trainable, under an FPN of `fpn_channels` on its four
    stages plus a max-pooled fifth level: torchvision's resnet_fpn_backbone, whose FPN is always
    256 wide (at 256 the two are the same network, weights included, tested). The FPN's width is
    what every later layer reads: the stride-4 level's 3x3 convolutions and the RPN head, the
    box head's first layer and the mask head's input."""
    body = getattr(resnet, name)(weights=None, norm_layer=norm)
    stage2 = body.inplanes // 8  # the first stage's output channels
    return BackboneWithFPN(
        body,
        return_layers={f"layer{k}": str(k - 1) for k in (1, 2, 3, 4)},
        in_channels_list=[stage2 * 2 ** (k - 1) for k in (1, 2, 3, 4)],
        out_channels=fpn_channels,
        extra_blocks=LastLevelMaxPool(),
    )


class NativeScaleTransform(GeneralizedRCNNTransform):
    """Batches images at their own size: nothing is resized, so crops of a scene train at the
    scale whole scenes are scored at (torchvision's transform would rescale each image to its
    min_size)."""

    def resize(self, image: torch.Tensor, target: dict | None = None):
        return image, target


class Float32Conv(nn.Module):
    """A convolution run in float32 under autocast: the network's input keeps its precision
    (bf16's 8 mantissa bits would step a depth image in ~0.7 mm levels before the first layer
    could see a 1 mm edge); every later layer runs in the autocast precision."""

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return self.conv(x.float())


def _first_conv_in_float32(backbone: nn.Module) -> None:
    body = backbone.body
    if hasattr(body, "conv1"):  # ResNets
        body.conv1 = Float32Conv(body.conv1)
    else:  # MobileNetV3: layer "0" is Conv2dNormActivation(conv, norm, activation)
        body["0"][0] = Float32Conv(body["0"][0])


def mask_sampling_ratio(mask_roi_size: int) -> int:
    """Bilinear samples per bin side of the mask head's RoIAlign.

    torchvision's 14x14 window takes 2x2 samples per bin, 28 feature samples per side. A finer
    window keeps about that density with fewer samples per bin: at 28 one sample per bin reads the
    same points' worth of features, and RoIAlign's backward pass (one thread per image on the
    CPU, the largest cost of a training step at 28) does a quarter of the work. The density is exactly 28
    per side only where 28 is a multiple of the window (7, 14, 28); other windows get the nearest
    whole ratio.
    """
    return max(1, round(28 / mask_roi_size))


def build_model(cfg: ModelConfig, native_size: int) -> MaskRCNN:
    """A Mask R-CNN for `cfg` whose transform resizes images to cfg.image_size (0: no resizing,
    images are seen at the dataset's `native_size`; torchvision's default would upscale
    everything to 800)."""
    if len(cfg.anchor_sizes) != N_LEVELS:
        raise ValueError(
            f"anchor_sizes needs one size per feature level ({N_LEVELS}), got {cfg.anchor_sizes}"
        )
    size = cfg.image_size or native_size
    anchors = AnchorGenerator(
        sizes=tuple((s,) for s in cfg.anchor_sizes),
        aspect_ratios=(tuple(cfg.anchor_aspect_ratios),) * N_LEVELS,
    )
    backbone = build_backbone(cfg)
    if cfg.first_conv_fp32:
        _first_conv_in_float32(backbone)
    model = MaskRCNN(
        backbone,
        num_classes=NUM_CLASSES,
        # Preprocessing normalises the depth already; the transform only resizes and batches.
        min_size=size,
        max_size=size,
        image_mean=[0.0, 0.0, 0.0],
        image_std=[1.0, 1.0, 1.0],
        rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train,
        rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=cfg.rpn_batch_size_per_image,
        box_roi_pool=ThreadedRoIAlign(list(FEATURE_MAPS), output_size=7, sampling_ratio=2),
        mask_roi_pool=ThreadedRoIAlign(
            list(FEATURE_MAPS),
            output_size=cfg.mask_roi_size,
            sampling_ratio=mask_sampling_ratio(cfg.mask_roi_size),
        ),
        mask_head=MaskRCNNHeads(
            backbone.out_channels, [cfg.mask_head_channels] * cfg.mask_head_layers, 1
        ),
        box_batch_size_per_image=cfg.box_batch_size_per_image,
        box_positive_fraction=cfg.box_positive_fraction,
        box_detections_per_img=cfg.detections_per_image,
        box_score_thresh=cfg.score_threshold,
    )
    if cfg.mask_head_channels != 256:  # torchvision's predictor assumes 256 input channels
        channels = cfg.mask_head_channels
        model.roi_heads.mask_predictor = MaskRCNNPredictor(channels, channels, NUM_CLASSES)
    if not cfg.image_size:
        t = model.transform
        model.transform = NativeScaleTransform(
            t.min_size, t.max_size, t.image_mean, t.image_std, size_divisible=t.size_divisible
        )
    return keep_box_math_in_float32(model)


def _float_outputs(module: nn.Module, inputs, outputs):
    if isinstance(outputs, torch.Tensor):
        return outputs.float()
    return type(outputs)(
        [o.float() for o in x] if isinstance(x, list) else x.float() for x in outputs
    )


def _float_anchor_grid(module: nn.Module, args):
    # The anchor generator takes its dtype from the feature maps; it only reads their sizes.
    image_list, feature_maps = args
    return image_list, [
        f.new_empty((0, 0, *f.shape[-2:]), dtype=torch.float32) for f in feature_maps
    ]


def keep_box_math_in_float32(model: MaskRCNN) -> MaskRCNN:
    """Under bf16 autocast, anchors, box deltas and hence every decoded box would be bf16: 8
    mantissa bits quantise a 256-pixel coordinate to 1-2 pixels, and a one-pixel ground-truth
    sliver became a zero-height box whose log-ratio target was infinite (a NaN box loss at
    iteration 24 of the cpu preset). The convolutions stay bf16; the heads' outputs, anchors and
    all box coding run in float32."""
    model.rpn.anchor_generator.register_forward_pre_hook(_float_anchor_grid)
    model.rpn.head.register_forward_hook(_float_outputs)
    model.roi_heads.box_predictor.register_forward_hook(_float_outputs)
    model.roi_heads.mask_predictor.register_forward_hook(_float_outputs)
    return model


def set_score_threshold(model: MaskRCNN, threshold: float) -> None:
    """Drop detections below `threshold` before the mask head runs (the scorer's speed-up)."""
    model.roi_heads.score_thresh = float(threshold)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
