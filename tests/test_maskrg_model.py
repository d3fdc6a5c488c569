"""The Mask R-CNN builder: backbones from scratch, feature levels, transform size, settings."""

from __future__ import annotations

import threading
from dataclasses import replace

import pytest
import torch
from torchvision.models.detection.backbone_utils import resnet_fpn_backbone
from torchvision.ops import poolers, roi_align

from common.torch_runtime import autocast, resolve_precision
from maskrg import roi_pool
from maskrg.config import ModelConfig
from maskrg.inference import pool_from_float32_features, prepare_for_inference
from maskrg.model import build_backbone, build_model, set_score_threshold
from maskrg.roi_pool import ThreadedRoIAlign

SMALL = ModelConfig(
    rpn_pre_nms_top_n_test=50,
    rpn_post_nms_top_n_test=50,
    box_batch_size_per_image=16,
    mask_head_layers=1,
)


@pytest.mark.parametrize("backbone", ["resnet50_fpn", "resnet18_fpn", "mobilenet_v3_fpn"])
def test_every_backbone_gives_five_levels_at_strides_4_to_64(backbone):
    net = build_backbone(replace(SMALL, backbone=backbone, norm="group"))
    with torch.no_grad():
        features = net(torch.zeros(1, 3, 128, 128))
    assert list(features) == ["0", "1", "2", "3", "pool"]
    assert [f.shape[-1] for f in features.values()] == [32, 16, 8, 4, 2]
    assert all(f.shape[1] == 256 for f in features.values())


def test_norm_choice_reaches_the_backbone():
    def norms(kind):
        net = build_backbone(replace(SMALL, backbone="resnet18_fpn", norm=kind))
        return {type(m).__name__ for m in net.modules()} & {
            "BatchNorm2d",
            "GroupNorm",
            "FrozenBatchNorm2d",
        }

    assert norms("batch") == {"BatchNorm2d"}
    assert norms("group") == {"GroupNorm"}


def test_transform_keeps_the_native_size_unless_told():
    native = build_model(replace(SMALL, backbone="resnet18_fpn"), 320)
    assert native.transform.min_size == (320,) and native.transform.max_size == 320
    resized = build_model(replace(SMALL, backbone="resnet18_fpn", image_size=256), 512)
    assert resized.transform.min_size == (256,) and resized.transform.max_size == 256


def test_eval_mode_returns_detections_in_the_input_frame_and_respects_the_threshold():
    torch.manual_seed(0)
    model = build_model(replace(SMALL, backbone="resnet18_fpn", score_threshold=0.0), 96).eval()
    image = torch.randn(3, 96, 96)
    with torch.no_grad():
        (out,) = model([image])
    n = len(out["scores"])
    assert n > 0 and out["masks"].shape == (n, 1, 96, 96) and out["boxes"].shape == (n, 4)
    assert (out["boxes"] >= 0).all() and (out["boxes"] <= 96).all()
    # The same image at a threshold of the median score keeps exactly the detections above it.
    t = float(out["scores"].median())
    set_score_threshold(model, t)
    with torch.no_grad():
        (strict,) = model([image])
    assert (strict["scores"] > t).all()
    assert 0 < len(strict["scores"]) == int((out["scores"] > t).sum()) < n


def test_inference_pools_from_float32_maps_and_predicts_bit_identically(monkeypatch):
    """prepare_for_inference converts the feature maps once for both ROI heads; under bf16 on
    channels_last, every RoIAlign call then reads float32 contiguous maps, and the detections
    are exactly those of the same model without the conversion."""
    torch.manual_seed(0)
    cfg = replace(SMALL, backbone="resnet18_fpn", score_threshold=0.0, mask_head_layers=2)
    model = prepare_for_inference(build_model(cfg, 96), torch.device("cpu"))
    prepare_for_inference(model, torch.device("cpu"))  # a second call adds nothing
    assert len(model.roi_heads._forward_pre_hooks) == 1
    image = torch.randn(3, 96, 96)
    seen: list[tuple[torch.dtype, bool]] = []

    def spy(features, *args, **kwargs):
        seen.append((features.dtype, features.is_contiguous()))
        return roi_align(features, *args, **kwargs)

    def run(converted_once: bool) -> dict:
        pool_from_float32_features(model, converted_once)
        seen.clear()
        with torch.no_grad(), autocast(torch.device("cpu"), "bf16"):
            (out,) = model([image])
        return out

    monkeypatch.setattr(poolers, "roi_align", spy)
    expected = run(converted_once=False)
    assert seen and set(seen) == {(torch.bfloat16, False)}  # channels_last bf16 maps
    out = run(converted_once=True)
    assert seen and set(seen) == {(torch.float32, True)}
    assert len(out["scores"]) > 0
    for key in ("scores", "boxes", "masks", "labels"):
        assert torch.equal(out[key], expected[key]), key


def test_inference_pools_boxes_on_every_thread_with_the_same_result(monkeypatch):
    """ThreadedRoIAlign splits the boxes over the intra-op threads at inference; the detections
    are exactly those of pooling them in one call, and a one-image training batch keeps
    torchvision's path."""
    torch.manual_seed(0)
    cfg = replace(SMALL, backbone="resnet18_fpn", score_threshold=0.0, mask_head_layers=2)
    model = prepare_for_inference(build_model(cfg, 96), torch.device("cpu"))
    image = torch.randn(3, 96, 96)
    pooled_on: list[int] = []
    # A pool thread waits here for a second one: it passes only if two pool at once (the
    # executor may otherwise hand both chunks to whichever of its threads is free first).
    together = threading.Barrier(2, timeout=30)

    def spy(*args, **kwargs):
        pooled_on.append(threading.get_ident())
        if threading.current_thread() is not threading.main_thread():
            together.wait()
        return roi_align(*args, **kwargs)

    def run() -> dict:
        pooled_on.clear()
        with torch.no_grad(), autocast(torch.device("cpu"), "bf16"):
            (out,) = model([image])
        return out

    monkeypatch.setattr(poolers, "roi_align", spy)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run()  # the first call sets the level scales, in one thread
        monkeypatch.setattr(ThreadedRoIAlign, "min_boxes_per_thread", 10**9)
        expected = run()
        assert set(pooled_on) == {threading.get_ident()}
        monkeypatch.setattr(ThreadedRoIAlign, "min_boxes_per_thread", 16)
        out = run()
        # The box head's 50 proposals on two pool threads at once (the barrier); the mask
        # head's few may stay here.
        assert len(set(pooled_on) - {threading.get_ident()}) == 2
        model.train()
        with autocast(torch.device("cpu"), "bf16"):
            model(
                [image],
                [
                    {
                        "boxes": torch.tensor([[10.0, 10.0, 40.0, 40.0]]),
                        "labels": torch.tensor([1]),
                        "masks": torch.zeros(1, 96, 96, dtype=torch.uint8),
                    }
                ],
            )
    finally:
        torch.set_num_threads(threads)
    assert set(pooled_on[-4:]) == {threading.get_ident()}  # training: one call per level
    assert len(out["scores"]) > 0
    for key in ("scores", "boxes", "masks", "labels"):
        assert torch.equal(out[key], expected[key]), key


def _two_scene_batch() -> tuple[list[torch.Tensor], list[dict]]:
    gen = torch.Generator().manual_seed(1)
    images, targets = [], []
    for boxes in ([[10, 10, 40, 40], [50, 20, 90, 60], [5, 60, 30, 92]], [[20, 30, 70, 80]]):
        masks = torch.zeros(len(boxes), 96, 96, dtype=torch.uint8)
        for m, (x1, y1, x2, y2) in zip(masks, boxes, strict=True):
            m[y1:y2, x1:x2] = 1
        images.append(torch.randn(3, 96, 96, generator=gen))
        targets.append(
            {
                "boxes": torch.tensor(boxes, dtype=torch.float32),
                "labels": torch.ones(len(boxes), dtype=torch.int64),
                "masks": masks,
            }
        )
    return images, targets


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_scatters_each_images_gradients_on_its_own_thread_exactly(precision, monkeypatch):
    """In training, ThreadedRoIAlign's backward pass runs image by image on pool threads; the
    losses and every parameter's gradient are bit-identical to torchvision's single-threaded
    pooling, in float32 and under bf16 autocast."""
    cfg = replace(SMALL, backbone="resnet18_fpn", mask_head_layers=2)
    images, targets = _two_scene_batch()
    scattered_on: list[int] = []
    executor, by_image_rule = roi_pool._executor, ThreadedRoIAlign._backward_by_image

    def spying_executor(threads: int):
        pool = executor(threads)

        def spied(fn):
            def run(image: int):
                scattered_on.append(threading.get_ident())
                return fn(image)

            return run

        return type("Spy", (), {"map": lambda self, fn, items: pool.map(spied(fn), items)})()

    def step(by_image: bool) -> tuple[dict, list[torch.Tensor]]:
        monkeypatch.setattr(
            ThreadedRoIAlign,
            "_backward_by_image",
            by_image_rule if by_image else lambda self, x, boxes: False,
        )
        torch.manual_seed(0)
        model = build_model(cfg, 96).train()
        with autocast(torch.device("cpu"), precision):
            model(images, targets)  # the first call sets the level scales
            losses = model(images, targets)
        sum(v.float() for v in losses.values()).backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        return {k: v.detach() for k, v in losses.items()}, grads

    monkeypatch.setattr(roi_pool, "_executor", spying_executor)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        expected_losses, expected_grads = step(by_image=False)
        assert not scattered_on
        losses, grads = step(by_image=True)
    finally:
        torch.set_num_threads(threads)
    # Box head and mask head, 4 levels each, 2 images: every scatter on a pool thread.
    assert len(scattered_on) == 2 * 4 * 2
    assert threading.get_ident() not in scattered_on
    for key, value in expected_losses.items():
        assert torch.equal(losses[key], value), key
    assert len(grads) == len(expected_grads) > 0
    assert all(torch.equal(g, e) for g, e in zip(grads, expected_grads, strict=True))


@pytest.mark.parametrize("backbone", ["resnet18_fpn", "resnet50_fpn"])
def test_the_default_fpn_is_torchvisions_weights_included(backbone):
    cfg = replace(SMALL, backbone=backbone, norm="group")
    torch.manual_seed(0)
    ours = build_backbone(cfg).state_dict()
    torch.manual_seed(0)
    theirs = resnet_fpn_backbone(
        backbone_name=backbone.removesuffix("_fpn"),
        weights=None,
        norm_layer=lambda c: torch.nn.GroupNorm(32, c),
        trainable_layers=5,
    ).state_dict()
    assert list(ours) == list(theirs)
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)


def test_a_narrower_fpn_feeds_every_head_and_trains():
    cfg = replace(SMALL, backbone="resnet18_fpn", norm="group", fpn_channels=128)
    torch.manual_seed(0)
    model = build_model(cfg, 96).train()
    features = model.backbone(torch.randn(1, 3, 96, 96))
    assert [f.shape[1] for f in features.values()] == [128] * 5
    assert model.rpn.head.conv[0][0].in_channels == 128
    assert model.roi_heads.mask_head[0][0].in_channels == 128
    images, targets = _two_scene_batch()
    losses = model(images, targets)
    assert all(torch.isfinite(v) for v in losses.values())
    sum(losses.values()).backward()
    assert all(p.grad is not None for p in model.backbone.fpn.parameters())
    # Fewer parameters than the 256-wide FPN's network: the heads read 128 channels.
    wide = sum(p.numel() for p in build_model(replace(cfg, fpn_channels=256), 96).parameters())
    assert sum(p.numel() for p in model.parameters()) < wide


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="detections_per_image must be >= 100"):
        ModelConfig(detections_per_image=50)
    with pytest.raises(ValueError, match="one size per feature level"):
        build_model(replace(SMALL, anchor_sizes=(16, 32)), 128)
    with pytest.raises(ValueError, match="fpn_channels must be in"):
        ModelConfig(fpn_channels=16)
    with pytest.raises(ValueError, match="needs a ResNet backbone"):
        build_backbone(replace(SMALL, backbone="mobilenet_v3_fpn", fpn_channels=128))


def test_precision_resolution():
    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32"
    assert resolve_precision("bf16", cpu) == "bf16"
    with pytest.raises(ValueError, match="auto, bf16 or fp32"):
        resolve_precision("fp16", cpu)
    with autocast(cpu, "bf16"):
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16
    with autocast(cpu, "fp32"):
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.float32


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_follows_the_hardware(monkeypatch, native):
    import common.torch_runtime as runtime

    seen = []
    monkeypatch.setattr(runtime, "native_bf16", lambda device: seen.append(device) or native)
    for device in (torch.device("cpu"), torch.device("cuda")):
        assert resolve_precision("auto", device) == ("bf16" if native else "fp32")
    assert [d.type for d in seen] == ["cpu", "cuda"]


@pytest.mark.parametrize(("roi_size", "channels"), [(14, 256), (28, 64)])
def test_the_mask_head_predicts_masks_twice_its_window_and_trains_on_them(roi_size, channels):
    torch.manual_seed(0)
    cfg = replace(
        SMALL, backbone="resnet18_fpn", mask_roi_size=roi_size, mask_head_channels=channels
    )
    model = build_model(cfg, 96).train()
    sides = []
    model.roi_heads.mask_predictor.register_forward_hook(
        lambda module, args, out: sides.append(out.shape[-1])
    )
    masks = torch.zeros(1, 96, 96, dtype=torch.uint8)
    masks[0, 20:60, 30:50] = 1
    target = {
        "boxes": torch.tensor([[30.0, 20.0, 50.0, 60.0]]),
        "labels": torch.tensor([1]),
        "masks": masks,
    }
    losses = model([torch.randn(3, 96, 96)], [target])
    assert sides == [2 * roi_size]
    # Either window reads the same 28x28 bilinear samples of the features per detection.
    assert model.roi_heads.mask_roi_pool.sampling_ratio * roi_size == 28
    assert torch.isfinite(losses["loss_mask"]) and losses["loss_mask"] > 0
    losses["loss_mask"].backward()
    grads = [p.grad for p in model.roi_heads.mask_head.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_mask_head_settings_out_of_range_are_refused():
    with pytest.raises(ValueError, match="mask_roi_size"):
        ModelConfig(mask_roi_size=4)
    with pytest.raises(ValueError, match="mask_head_channels"):
        ModelConfig(mask_head_channels=8)
