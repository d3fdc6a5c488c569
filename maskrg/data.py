"""Our COCO depth datasets as torch data, in torchvision's detection contract.

A sample is a depth image (uint16 PNG x depth_scale_m -> metres -> normalised with a fixed range
-> triplicated to 3 channels) and its target dict: boxes (XYXY, float32), labels (all 1: the
models are category-agnostic), masks (uint8, N x H x W), image_id, area (mask pixels) and iscrowd.

Augmentations are the ones valid for a top-view depth image: flips and 90-degree rotations of
image and masks together (boxes are recomputed from the masks, so they stay exact), and optional
Gaussian depth noise. A sample's randomness comes from SeedSequence([seed, epoch, index]) alone,
so an epoch is the same whatever the number of loader workers, and a resumed run sees the very
batches an uninterrupted one would have seen.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import cv2
import numpy as np
import torch
from pycocotools import mask as mask_utils

from maskrg.errors import DataError

SPLITS = ("train", "val", "test")
NORMALISED_MEAN = 0.5  # the [0, 1] depth is centred and scaled to about [-2, 2]
NORMALISED_STD = 0.25


Encoding = Literal["depth", "height", "height_slopes"]


@dataclass(frozen=True)
class Preprocessing:
    """Depth in metres -> network input. Stored in every checkpoint: the scorer reproduces it.

    Encodings (`maskrg.input_encoding`):
      depth          (clip((d - near) / (far - near), 0, 1) - mean) / std, in every channel;
      height         the height above the table, h = table_depth_m - d, over [0, height_range_m]
                     instead: the objects' own range gets the whole input scale;
      height_slopes  that height, then its slopes along x and y (dh/dx, dh/dy: the tangent of
                     the surface's tilt, from central differences over pixel_size_m), squashed
                     by tanh: edges and faces stand out whatever their height.
    """

    depth_near_m: float
    depth_far_m: float
    mean: float = NORMALISED_MEAN
    std: float = NORMALISED_STD
    channels: int = 3
    encoding: Encoding = "depth"
    table_depth_m: float = 0.0  # planar depth of the table: the camera height over it
    height_range_m: float = 0.1
    pixel_size_m: float = 0.0  # a pixel's footprint on the table (table_depth_m / focal length)

    def __post_init__(self) -> None:
        if self.encoding not in ("depth", "height", "height_slopes"):
            raise ValueError(
                f"unknown input encoding {self.encoding!r}: use depth, height or height_slopes"
            )
        if self.encoding != "depth" and (self.table_depth_m <= 0 or self.height_range_m <= 0):
            raise ValueError(f"the {self.encoding} encoding needs table_depth_m and height_range_m")
        if self.encoding == "height_slopes" and self.pixel_size_m <= 0:
            raise ValueError("the height_slopes encoding needs pixel_size_m (the dataset's camera)")

    def normalise(self, depth_m: np.ndarray) -> np.ndarray:
        """float32 HxW, the first channel. A missing return (depth 0) is treated as the far
        plane (depth) or the table (heights), not as the nearest possible surface."""
        if self.encoding == "depth":
            depth = np.where(depth_m > 0, depth_m, self.depth_far_m).astype(np.float32)
            span = self.depth_far_m - self.depth_near_m
            unit = np.clip((depth - self.depth_near_m) / span, 0, 1)
        else:
            unit = np.clip(self.height_m(depth_m) / self.height_range_m, 0, 1)
        return ((unit - self.mean) / self.std).astype(np.float32)

    def height_m(self, depth_m: np.ndarray) -> np.ndarray:
        """Height above the table (m, float32); missing returns are the table."""
        depth = np.where(depth_m > 0, depth_m, self.table_depth_m).astype(np.float32)
        return np.float32(self.table_depth_m) - depth

    def planes(self, depth_m: np.ndarray) -> list[np.ndarray]:
        """The input channels, each float32 HxW."""
        first = self.normalise(depth_m)
        if self.encoding != "height_slopes":
            return [first] * self.channels
        dh_drow, dh_dcol = np.gradient(self.height_m(depth_m) / np.float32(self.pixel_size_m))
        # tanh(slope) / std: a 45-degree face is 0.76 / std, a vertical edge saturates at 1 / std.
        return [first, np.tanh(dh_dcol) / self.std, np.tanh(-dh_drow) / self.std]

    def to_tensor(self, depth_m: np.ndarray) -> torch.Tensor:
        """The network input, channels x H x W float32."""
        return torch.from_numpy(np.stack(self.planes(depth_m)).astype(np.float32))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Preprocessing:
        return cls(**data)  # fields a checkpoint predates keep their defaults: depth encoding


def preprocessing_for(
    encoding: Encoding, depth_near_m: float, depth_far_m: float, height_range_m: float, camera: dict
) -> Preprocessing:
    """The Preprocessing of a dataset whose dataset.json `camera` is given (top view)."""
    table_depth_m = float(camera["height_m"])
    return Preprocessing(
        depth_near_m,
        depth_far_m,
        encoding=encoding,
        table_depth_m=table_depth_m,
        height_range_m=height_range_m,
        pixel_size_m=table_depth_m / float(camera["K"][0][0]),
    )


@dataclass(frozen=True)
class Augment:
    flips: bool = True
    rot90: bool = True
    depth_noise_m: float = 0.0

    @property
    def any(self) -> bool:
        return self.flips or self.rot90 or self.depth_noise_m > 0


class SampleKey(NamedTuple):
    """What the loader asks the dataset for: the epoch and index seed the augmentation."""

    epoch: int
    index: int


def load_depth_m(path: Path, depth_scale_m: float) -> np.ndarray:
    """A dataset depth PNG in metres. No return stays 0 here, where datagen.writer.decode_depth
    gives NaN: the network's normalisation clips it to the far plane either way, and 0 keeps
    NaN out of tensors."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"cannot read depth image {path}: the file is missing or not a PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(
            f"{path} is {raw.dtype} with shape {raw.shape}; expected a uint16 depth PNG"
        )
    return raw.astype(np.float32) * np.float32(depth_scale_m)


def masks_to_boxes(masks: np.ndarray) -> np.ndarray:
    """N x H x W masks -> N x 4 XYXY boxes enclosing every pixel (x2 = last column + 1)."""
    boxes = np.zeros((len(masks), 4), np.float32)
    for k, mask in enumerate(masks):
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        if rows.size:
            boxes[k] = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    return boxes


def augment_arrays(
    depth: np.ndarray, masks: np.ndarray, aug: Augment, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the same random flips / quarter turns to depth (H x W) and masks (N x H x W)."""
    if aug.flips:
        if rng.random() < 0.5:
            depth, masks = depth[:, ::-1], masks[:, :, ::-1]
        if rng.random() < 0.5:
            depth, masks = depth[::-1, :], masks[:, ::-1, :]
    if aug.rot90:
        turns = int(rng.integers(4))
        depth, masks = np.rot90(depth, turns), np.rot90(masks, turns, axes=(1, 2))
    if aug.depth_noise_m > 0:
        noise = rng.normal(0.0, aug.depth_noise_m, depth.shape).astype(np.float32)
        depth = np.where(depth > 0, depth + noise, 0).astype(np.float32)
    return np.ascontiguousarray(depth), np.ascontiguousarray(masks)


MIN_CROPPED_PIXELS = 16  # an object with fewer pixels left in a crop is dropped from its targets


def random_crop(
    depth: np.ndarray, masks: np.ndarray, size: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A `size` x `size` window of depth (H x W) and masks (N x H x W) at a uniformly random
    offset. An object cut by the window keeps the part inside (the detector learns objects cut
    by the image border, as a full image has them too); one with fewer than MIN_CROPPED_PIXELS
    pixels left is dropped, since a sliver's box and mask carry no shape to learn."""
    height, width = depth.shape
    rows, cols = min(size, height), min(size, width)
    top = int(rng.integers(height - rows + 1))
    left = int(rng.integers(width - cols + 1))
    depth = depth[top : top + rows, left : left + cols]
    masks = masks[:, top : top + rows, left : left + cols]
    keep = masks.reshape(len(masks), rows * cols).sum(axis=1) >= MIN_CROPPED_PIXELS
    return np.ascontiguousarray(depth), np.ascontiguousarray(masks[keep])


class DepthCocoDataset(torch.utils.data.Dataset):
    """One split of a datagen dataset folder (the folder holding dataset.json)."""

    def __init__(
        self,
        dataset_dir: Path,
        split: str,
        preprocessing: Preprocessing,
        augment: Augment | None = None,
        seed: int = 0,
        max_images: int = 0,
        crop_px: int = 0,
    ) -> None:
        self.root = Path(dataset_dir)
        self.crop_px = crop_px
        self.split = split
        self.preprocessing = preprocessing
        self.augment = augment if augment is not None and augment.any else None
        self.seed = seed
        meta = read_dataset_meta(self.root)
        self.camera: dict = meta["camera"]
        self.depth_scale_m = float(meta["depth_scale_m"])
        self.name = str(meta.get("name", self.root.name))
        self.annotation_file = self.root / "annotations" / f"{split}.json"
        coco = _read_json(self.annotation_file, "annotation file")
        self.images: list[dict] = sorted(coco["images"], key=lambda im: im["id"])
        if max_images:
            self.images = self.images[:max_images]
        if not self.images:
            raise DataError(
                f"split '{split}' of {self.root} has no images; generate more scenes "
                "(datagen.scenes) or change datagen.split_fractions"
            )
        keep = {im["id"] for im in self.images}
        self.annotations: dict[int, list[dict]] = {im["id"]: [] for im in self.images}
        for ann in coco["annotations"]:
            if ann["image_id"] in keep:
                self.annotations[ann["image_id"]].append(ann)

    def __len__(self) -> int:
        return len(self.images)

    def image_ids(self) -> list[int]:
        return [im["id"] for im in self.images]

    def depth_m(self, index: int) -> np.ndarray:
        return load_depth_m(self.root / self.images[index]["file_name"], self.depth_scale_m)

    def masks(self, index: int) -> np.ndarray:
        """The ground-truth masks of image `index`, N x H x W uint8, in annotation order."""
        image = self.images[index]
        anns = self.annotations[image["id"]]
        if not anns:
            return np.zeros((0, image["height"], image["width"]), np.uint8)
        rles = [
            {"size": a["segmentation"]["size"], "counts": a["segmentation"]["counts"].encode()}
            for a in anns
        ]
        return np.ascontiguousarray(np.transpose(mask_utils.decode(rles), (2, 0, 1)))

    def __getitem__(self, key: int | SampleKey) -> tuple[torch.Tensor, dict]:
        epoch, index = (key.epoch, key.index) if isinstance(key, tuple) else (0, int(key))
        depth, masks = self.depth_m(index), self.masks(index)
        if self.augment is not None or self.crop_px:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, index]))
            if self.augment is not None:
                depth, masks = augment_arrays(depth, masks, self.augment, rng)
            if self.crop_px:
                depth, masks = random_crop(depth, masks, self.crop_px, rng)
        return self.preprocessing.to_tensor(depth), self._target(index, masks)

    def _target(self, index: int, masks: np.ndarray) -> dict:
        n = len(masks)
        return {
            "boxes": torch.from_numpy(masks_to_boxes(masks)).reshape(n, 4),
            "labels": torch.ones(n, dtype=torch.int64),
            "masks": torch.from_numpy(masks),
            "image_id": torch.tensor(self.images[index]["id"], dtype=torch.int64),
            "area": torch.from_numpy(
                masks.reshape(n, masks.shape[1] * masks.shape[2]).sum(1).astype(np.float32)
            ),
            "iscrowd": torch.zeros(n, dtype=torch.int64),
        }


def collate(batch: Sequence[tuple[torch.Tensor, dict]]) -> tuple[list[torch.Tensor], list[dict]]:
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)


class EpochBatches(torch.utils.data.Sampler):
    """Batches of SampleKeys: epoch e's order is a permutation drawn from SeedSequence([seed,
    e]); the last incomplete batch is dropped (batch statistics stay comparable). Starting at
    (epoch, batch) skips what a checkpoint already trained on. In a data-parallel run of
    `world` processes, rank r takes images r, r + world, ... of every batch."""

    def __init__(
        self, n_images: int, batch_size: int, seed: int, epochs: int, rank: int = 0, world: int = 1
    ) -> None:
        if n_images < batch_size:
            raise DataError(
                f"the training split has {n_images} images, fewer than one batch of {batch_size}; "
                "lower maskrg.batch_size or generate more scenes"
            )
        self.n_images, self.batch_size, self.seed, self.epochs = n_images, batch_size, seed, epochs
        self.rank, self.world = rank, world
        self.start_epoch, self.start_batch = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        return self.n_images // self.batch_size

    def start_at(self, epoch: int, batch: int) -> None:
        self.start_epoch, self.start_batch = epoch, batch

    def order(self, epoch: int) -> np.ndarray:
        return np.random.default_rng(np.random.SeedSequence([self.seed, epoch])).permutation(
            self.n_images
        )

    def __iter__(self) -> Iterator[list[SampleKey]]:
        for epoch in range(self.start_epoch, self.epochs):
            order = self.order(epoch)
            first = self.start_batch if epoch == self.start_epoch else 0
            for b in range(first, self.batches_per_epoch):
                chunk = order[b * self.batch_size : (b + 1) * self.batch_size]
                yield [SampleKey(epoch, int(i)) for i in chunk[self.rank :: self.world]]

    def __len__(self) -> int:
        total = self.epochs * self.batches_per_epoch
        return total - (self.start_epoch * self.batches_per_epoch + self.start_batch)


def read_dataset_meta(dataset_dir: Path) -> dict:
    """dataset.json of a dataset folder, with an error that says what to pass instead."""
    path = Path(dataset_dir) / "dataset.json"
    if not path.is_file():
        hint = ""
        if (Path(dataset_dir) / "dataset" / "dataset.json").is_file():
            hint = f" (did you mean {Path(dataset_dir) / 'dataset'}?)"
        raise DataError(
            f"{dataset_dir} is not a dataset folder: it has no dataset.json{hint}. Pass the "
            "'dataset' folder of a datagen run (data/runs/datagen/<fingerprint>/dataset)."
        )
    return _read_json(path, "dataset description")


def _read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(Path(path).read_text("utf-8"))
    except FileNotFoundError:
        raise DataError(f"{what} {path} is missing; is the datagen run complete?") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{what} {path} is not valid JSON ({exc}); regenerate it") from None
