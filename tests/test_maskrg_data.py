"""The depth COCO dataset in torchvision's detection contract, its augmentations and batches."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils

from maskrg.data import (
    Augment,
    DepthCocoDataset,
    EpochBatches,
    Preprocessing,
    SampleKey,
    augment_arrays,
    masks_to_boxes,
    preprocessing_for,
    random_crop,
    read_dataset_meta,
)
from maskrg.errors import DataError

PREP = Preprocessing(depth_near_m=0.45, depth_far_m=0.80)


def test_preprocessing_maps_the_range_and_missing_depth_to_the_far_plane():
    depth = np.array([[0.45, 0.625, 0.80], [0.30, 0.95, 0.0]], np.float32)
    out = PREP.normalise(depth)
    unit = out * PREP.std + PREP.mean
    np.testing.assert_allclose(unit, [[0.0, 0.5, 1.0], [0.0, 1.0, 1.0]], atol=1e-6)
    tensor = PREP.to_tensor(depth)
    assert tensor.shape == (3, 2, 3) and tensor.dtype == torch.float32
    assert torch.equal(tensor[0], tensor[2])
    assert Preprocessing.from_dict(PREP.to_dict()) == PREP


# A camera 0.75 m over the table with a focal length of 750 pixels: a pixel is 1 mm on the table.
CAMERA = {"height_m": 0.75, "K": [[750.0, 0.0, 2.0], [0.0, 750.0, 2.0], [0.0, 0.0, 1.0]]}


def test_the_height_encoding_spans_the_objects_range_and_missing_depth_is_the_table():
    prep = preprocessing_for("height", 0.45, 0.80, 0.1, CAMERA)
    assert prep.table_depth_m == 0.75 and prep.pixel_size_m == pytest.approx(1e-3)
    depth = np.array([[0.75, 0.70, 0.65], [0.60, 0.80, 0.0]], np.float32)
    unit = prep.normalise(depth) * prep.std + prep.mean
    # 0, 5 and 10 cm above the table, 15 cm clipped to the range, below the table clipped to 0.
    np.testing.assert_allclose(unit, [[0.0, 0.5, 1.0], [1.0, 0.0, 0.0]], atol=1e-5)
    assert Preprocessing.from_dict(prep.to_dict()) == prep


def test_the_slope_channels_are_the_tangent_of_the_surface_tilt():
    prep = preprocessing_for("height_slopes", 0.45, 0.80, 0.1, CAMERA)
    # A ramp rising 1 mm per pixel to the right (x) and flat along y: a 45-degree face.
    height = np.tile(np.arange(8, dtype=np.float32) * 1e-3, (6, 1))
    planes = prep.to_tensor(0.75 - height).numpy() * prep.std
    assert planes.shape == (3, 6, 8)
    np.testing.assert_allclose(planes[1], np.tanh(1.0), atol=1e-4)  # dh/dx = 1
    np.testing.assert_allclose(planes[2], 0.0, atol=1e-6)  # dh/dy = 0
    # Image rows run down = -y: a surface rising up the image has a positive y slope.
    planes = prep.to_tensor(0.75 - height.T[::-1].copy()).numpy() * prep.std
    np.testing.assert_allclose(planes[2], np.tanh(1.0), atol=1e-4)
    with pytest.raises(ValueError, match="pixel_size_m"):
        Preprocessing(0.45, 0.8, encoding="height_slopes", table_depth_m=0.75)


def test_old_checkpoints_preprocessing_reads_as_the_depth_encoding():
    old = {"depth_near_m": 0.45, "depth_far_m": 0.8, "mean": 0.5, "std": 0.25, "channels": 3}
    assert Preprocessing.from_dict(old) == PREP and PREP.encoding == "depth"


def test_a_random_crop_keeps_objects_cut_by_its_border_and_drops_slivers():
    depth = np.arange(100 * 120, dtype=np.float32).reshape(100, 120)
    masks = np.zeros((3, 100, 120), np.uint8)
    masks[0, 0:100, 0:120] = 1  # everywhere: always in the crop, cut to its window
    masks[1, 0:2, 0:2] = 1  # 4 pixels in a corner: at most a sliver in any crop
    masks[2, 40:60, 50:70] = 1
    for seed in range(20):
        crop, kept = random_crop(depth, masks, 64, np.random.default_rng(seed))
        assert crop.shape == (64, 64) and kept.shape[1:] == (64, 64)
        top, left = divmod(int(crop[0, 0]), 120)  # the window's offset, read back from depth
        np.testing.assert_array_equal(crop, depth[top : top + 64, left : left + 64])
        inside = masks[:, top : top + 64, left : left + 64].reshape(3, -1).sum(1)
        expected = [m for m, n in zip(masks, inside, strict=True) if n >= 16]
        np.testing.assert_array_equal(kept, [m[top : top + 64, left : left + 64] for m in expected])
        assert int(kept[0].sum()) == 64 * 64


def test_crops_are_reproducible_and_follow_the_epoch(maskrg_dataset):
    ds = DepthCocoDataset(maskrg_dataset, "train", PREP, seed=3, crop_px=32)
    a, ta = ds[SampleKey(0, 1)]
    b, tb = ds[SampleKey(0, 1)]
    assert a.shape[1:] == (32, 32) and torch.equal(a, b) and torch.equal(ta["masks"], tb["masks"])
    others = [ds[SampleKey(e, 1)][0] for e in range(1, 6)]
    assert any(not torch.equal(a, o) for o in others)


def test_masks_to_boxes_encloses_every_pixel():
    masks = np.zeros((2, 10, 12), np.uint8)
    masks[0, 2:5, 3:9] = 1  # rows 2..4, cols 3..8
    masks[1, 9, 11] = 1  # a single corner pixel
    np.testing.assert_array_equal(masks_to_boxes(masks), [[3, 2, 9, 5], [11, 9, 12, 10]])


def test_target_follows_the_torchvision_contract_and_matches_the_annotations(maskrg_dataset):
    ds = DepthCocoDataset(maskrg_dataset, "train", PREP)
    image, target = ds[0]
    n = len(ds.annotations[ds.images[0]["id"]])
    h, w = ds.images[0]["height"], ds.images[0]["width"]
    assert image.shape == (3, h, w) and image.dtype == torch.float32
    assert target["boxes"].shape == (n, 4) and target["boxes"].dtype == torch.float32
    assert target["labels"].dtype == torch.int64 and bool((target["labels"] == 1).all())
    assert target["masks"].shape == (n, h, w) and target["masks"].dtype == torch.uint8
    assert int(target["image_id"]) == ds.images[0]["id"]
    assert bool((target["iscrowd"] == 0).all())
    anns = ds.annotations[ds.images[0]["id"]]
    # Areas and boxes agree with the COCO annotations datagen wrote (bbox is XYWH there).
    np.testing.assert_array_equal(target["area"].numpy(), [a["area"] for a in anns])
    xywh = np.array([a["bbox"] for a in anns])
    np.testing.assert_allclose(
        target["boxes"].numpy(), np.c_[xywh[:, :2], xywh[:, :2] + xywh[:, 2:]]
    )
    # Positive width and height: torchvision rejects degenerate boxes.
    boxes = target["boxes"]
    assert bool((boxes[:, 2] > boxes[:, 0]).all() and (boxes[:, 3] > boxes[:, 1]).all())
    # The image is the depth PNG, preprocessed.
    np.testing.assert_allclose(image[0].numpy(), PREP.normalise(ds.depth_m(0)))


@pytest.mark.parametrize("seed", range(6))
def test_augmentation_moves_image_and_masks_together(seed):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 0.75, (16, 20)).astype(np.float32)
    masks = np.zeros((2, 16, 20), np.uint8)
    masks[0, 1:4, 2:9] = 1
    masks[1, 10:15, 12:13] = 1
    aug_depth, aug_masks = augment_arrays(
        depth, masks, Augment(), np.random.default_rng(seed + 100)
    )
    for k in range(2):
        # The depth under each mask is carried along, and the mask keeps its size.
        np.testing.assert_array_equal(
            np.sort(aug_depth[aug_masks[k] > 0]), np.sort(depth[masks[k] > 0])
        )
    assert aug_masks.sum() == masks.sum()
    assert aug_depth.flags.c_contiguous and aug_masks.flags.c_contiguous


def test_all_eight_symmetries_of_the_square_occur():
    depth = np.arange(16, dtype=np.float32).reshape(4, 4)
    seen = {
        augment_arrays(depth, np.zeros((0, 4, 4), np.uint8), Augment(), np.random.default_rng(s))[
            0
        ].tobytes()
        for s in range(200)
    }
    assert len(seen) == 8


def test_depth_noise_spares_missing_returns():
    depth = np.full((32, 32), 0.7, np.float32)
    depth[0, 0] = 0.0
    noisy, _ = augment_arrays(
        depth,
        np.zeros((0, 32, 32), np.uint8),
        Augment(False, False, 0.002),
        np.random.default_rng(0),
    )
    assert noisy[0, 0] == 0.0
    assert 0.001 < float(np.std(noisy[1:])) < 0.003


def test_a_sample_depends_only_on_seed_epoch_and_index(maskrg_dataset):
    ds = DepthCocoDataset(maskrg_dataset, "train", PREP, Augment(), seed=3)
    a, b = ds[SampleKey(2, 1)], ds[SampleKey(2, 1)]
    assert torch.equal(a[0], b[0]) and torch.equal(a[1]["masks"], b[1]["masks"])
    others = [ds[SampleKey(e, 1)][0] for e in range(8)]
    assert any(not torch.equal(others[0], o) for o in others[1:])


def test_batches_resume_where_they_stopped():
    full = list(EpochBatches(10, 3, seed=1, epochs=3))
    assert len(full) == 9  # 3 per epoch, the incomplete last batch dropped
    assert all(len({k.index for k in b}) == 3 for b in full)
    for epoch in range(3):  # no image twice within an epoch
        indices = [k.index for b in full[3 * epoch : 3 * epoch + 3] for k in b]
        assert len(set(indices)) == 9 and {
            k.epoch for b in full[3 * epoch : 3 * epoch + 3] for k in b
        } == {epoch}
    resumed = EpochBatches(10, 3, seed=1, epochs=3)
    resumed.start_at(1, 2)
    assert list(resumed) == full[5:]
    assert len(resumed) == 4
    # Each epoch is its own permutation.
    assert [k.index for k in full[0]] != [k.index for k in full[3]]


def test_too_few_images_for_a_batch_is_a_clear_error():
    with pytest.raises(DataError, match="lower maskrg.batch_size"):
        EpochBatches(3, 5, seed=0, epochs=1)


def test_missing_dataset_names_the_folder_to_pass(tmp_path):
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "dataset.json").write_text("{}")
    with pytest.raises(DataError, match="did you mean .*dataset"):
        read_dataset_meta(tmp_path)


def test_empty_split_is_a_clear_error(maskrg_dataset, tmp_path):
    root = tmp_path / "ds"
    (root / "annotations").mkdir(parents=True)
    (root / "dataset.json").write_text((maskrg_dataset / "dataset.json").read_text())
    coco = json.loads((maskrg_dataset / "annotations" / "val.json").read_text())
    (root / "annotations" / "val.json").write_text(
        json.dumps({**coco, "images": [], "annotations": []})
    )
    with pytest.raises(DataError, match="has no images"):
        DepthCocoDataset(root, "val", PREP)


def test_masks_decode_to_the_annotation_rles(maskrg_dataset):
    ds = DepthCocoDataset(maskrg_dataset, "val", PREP)
    masks = ds.masks(1)
    anns = ds.annotations[ds.images[1]["id"]]
    for mask, ann in zip(masks, anns, strict=True):
        rle = mask_utils.encode(np.asfortranarray(mask))
        assert rle["counts"].decode() == ann["segmentation"]["counts"]
