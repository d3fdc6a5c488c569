"""COCO instance segmentation output: per-object RLE annotations, entries, shard merging.

Writers encode a label image's objects with `annotate_instances`, build one COCO dict per shard
with `build_coco`, write it with `write_json_atomic`, and merge the shards once at the end with
`merge_coco`. The rules every document keeps, and `validate_coco` that checks them, are in
`datagen.coco_rules`; they are importable from here too, as the package's one COCO entry point.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from common import files as common_files
from datagen.coco_rules import (
    CATEGORY,
    REQUIRED_IMAGE_KEYS,
    CocoError,
    ValidationReport,
    validate_coco,
)

__all__ = [
    "CATEGORY",
    "CocoError",
    "InstanceAnnotation",
    "ValidationReport",
    "annotate_instances",
    "annotation_entry",
    "build_coco",
    "decode_mask",
    "image_entry",
    "merge_coco",
    "validate_coco",
    "write_json_atomic",
]


@dataclass(frozen=True)
class InstanceAnnotation:
    """One visible object in one image, before image and annotation ids are assigned."""

    instance_id: int
    """The object's id in the label image (>= 1; 0 is background)."""
    object_name: str
    """The object's type, e.g. ``"l_bracket"``."""
    rle: dict
    """Compressed RLE ``{"size": [h, w], "counts": str}``, encoded column-major as COCO wants."""
    area: int
    """Visible pixel count."""
    bbox: tuple[float, float, float, float]
    """``x, y, w, h`` in pixels (COCO convention: ``x + w`` is one past the last column)."""
    visible_fraction: float
    """Visible pixels / pixels the object covers when rendered alone; NaN when unknown."""


# --------------------------------------------------------------------------- annotating


def annotate_instances(
    label_image: np.ndarray,
    object_names: Mapping[int, str],
    full_areas: Mapping[int, int] | None = None,
) -> list[InstanceAnnotation]:
    """Encode one RLE annotation per visible object of a label image.

    Args:
        label_image: (H, W) integer array, 0 = background, k >= 1 = instance k.
        object_names: instance id -> object type name, for every object in the scene. Objects
            listed here without a visible pixel get no annotation.
        full_areas: instance id -> pixel count of the object rendered unoccluded, for the
            visible fraction; an id missing here (or a zero count) gives NaN.

    Returns:
        Annotations sorted by instance id.

    Raises:
        CocoError: the image is not a 2-D integer array, holds negative ids, or holds ids
            that `object_names` does not list.
    """
    if label_image.ndim != 2 or not np.issubdtype(label_image.dtype, np.integer):
        raise CocoError(
            f"label_image must be a 2-D integer array (H, W), got shape {label_image.shape} "
            f"dtype {label_image.dtype}; pass the renderer's int32 instance-id image."
        )
    bad_keys = sorted(k for k in object_names if not (isinstance(k, (int, np.integer)) and k >= 1))
    if bad_keys:
        raise CocoError(
            f"object_names keys must be instance ids >= 1 (0 is background): {bad_keys}"
        )
    # pycocotools reads masks column-major; encoding every mask from one Fortran-order copy of
    # the labels avoids a transposing copy per mask (about 3x faster than converting each mask).
    labels_f = np.asfortranarray(label_image)
    try:
        pixel_counts = np.bincount(labels_f.ravel(order="K"))
    except ValueError as exc:  # bincount refuses negative values
        raise CocoError(
            f"label_image holds negative ids (min {int(labels_f.min())}); use 0 for background "
            "and k >= 1 for instance k."
        ) from exc
    present = np.flatnonzero(pixel_counts)
    unknown = [int(k) for k in present if k != 0 and k not in object_names]
    if unknown:
        raise CocoError(
            f"label_image holds instance ids {unknown} that object_names does not list; add them "
            "to object_names or set their pixels to 0 (background) before annotating."
        )

    annotations = []
    mask = np.empty(label_image.shape, dtype=bool, order="F")
    for instance_id in sorted(int(k) for k in object_names):
        if instance_id >= pixel_counts.size or pixel_counts[instance_id] == 0:
            continue  # hidden: stays in the scene file, gets no annotation
        np.equal(labels_f, instance_id, out=mask)
        rle = mask_utils.encode(mask.view(np.uint8))
        rle = {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}
        area = int(mask_utils.area(rle))
        full = None if full_areas is None else full_areas.get(instance_id)
        annotations.append(
            InstanceAnnotation(
                instance_id=instance_id,
                object_name=str(object_names[instance_id]),
                rle=rle,
                area=area,
                bbox=tuple(float(v) for v in mask_utils.toBbox(rle)),
                visible_fraction=area / full if full else math.nan,
            )
        )
    return annotations


def decode_mask(rle: dict) -> np.ndarray:
    """The (H, W) bool mask of a compressed RLE ``{"size": [h, w], "counts": str}``, as
    `annotate_instances` and the dataset's annotation entries hold it.

    The RLE is trusted: check a document read from disk with `validate_coco` first.
    """
    with warnings.catch_warnings():
        # pycocotools' decode trips a harmless numpy 2 "copy keyword" DeprecationWarning.
        warnings.simplefilter("ignore", DeprecationWarning)
        return mask_utils.decode(rle).astype(bool)


# --------------------------------------------------------------------------- building


def image_entry(image_id: int, file_name: str, height: int, width: int, **extra: Any) -> dict:
    """A COCO image entry; `file_name` is the depth file relative to the dataset root.

    Extra keyword arguments become additional keys (COCO tools ignore them).

    Raises:
        CocoError: the id is below 1, the size is not positive, or an extra key would
            overwrite a required one.
    """
    if image_id < 1:
        raise CocoError(f"image id must be >= 1 (COCO ids start at 1), got {image_id}")
    if height < 1 or width < 1:
        raise CocoError(
            f"image {image_id} ({file_name}): size must be positive, got {height}x{width}"
        )
    clash = sorted(set(extra) & set(REQUIRED_IMAGE_KEYS))
    if clash:
        raise CocoError(f"image {image_id}: extra keys {clash} would overwrite required keys")
    entry = {
        "id": int(image_id),
        "file_name": str(file_name),
        "height": int(height),
        "width": int(width),
    }
    return {**entry, **extra}


def annotation_entry(ann: InstanceAnnotation, annotation_id: int, image_id: int) -> dict:
    """A COCO annotation dict for `ann`, with its object name, instance id and visible fraction.

    A NaN visible fraction is written as null, since NaN is not valid JSON.

    Raises:
        CocoError: an id is below 1.
    """
    if annotation_id < 1 or image_id < 1:
        raise CocoError(
            f"annotation id and image id must be >= 1 (COCO ids start at 1), "
            f"got annotation {annotation_id}, image {image_id}"
        )
    fraction = None if math.isnan(ann.visible_fraction) else float(ann.visible_fraction)
    return {
        "id": int(annotation_id),
        "image_id": int(image_id),
        "category_id": CATEGORY["id"],
        "iscrowd": 0,
        "segmentation": {"size": list(ann.rle["size"]), "counts": ann.rle["counts"]},
        "area": int(ann.area),
        "bbox": [float(v) for v in ann.bbox],
        "object_name": ann.object_name,
        "instance_id": int(ann.instance_id),
        "visible_fraction": fraction,
    }


def build_coco(
    images: Sequence[dict], annotations: Sequence[dict], info: dict | None = None
) -> dict:
    """A complete COCO dict: info, licenses, the single category, images and annotations."""
    return {
        "info": dict(info or {}),
        "licenses": [],
        "categories": [dict(CATEGORY)],
        "images": list(images),
        "annotations": list(annotations),
    }


def merge_coco(parts: Sequence[dict], info: dict | None = None) -> dict:
    """Merge COCO dicts (one per shard, each numbered from 1) into one.

    Images and annotations keep their order (parts in the given order, entries in file order)
    and are renumbered 1, 2, 3, ...; each annotation follows its image. The inputs are not
    modified. `info` becomes the merged info (default: empty; a shard's info describes only
    the shard).

    Raises:
        CocoError: a part has a category other than `CATEGORY`, a duplicate image id, an
            annotation whose image_id it does not hold, or a file_name another part already
            used (the same shard merged twice, or shards that overlap).
    """
    images: list[dict] = []
    annotations: list[dict] = []
    seen_files: dict[str, int] = {}
    for part_index, part in enumerate(parts):
        where = f"merge_coco part {part_index}"
        categories = part.get("categories", [])
        if [(c.get("id"), c.get("name")) for c in categories] != [(CATEGORY["id"], "object")]:
            raise CocoError(
                f"{where}: categories must be exactly [{CATEGORY}], got {categories}; "
                "build every shard with build_coco."
            )
        new_image_id: dict[int, int] = {}
        for image in part.get("images", []):
            if image["id"] in new_image_id:
                raise CocoError(
                    f"{where}: image id {image['id']} appears twice; ids must be unique"
                )
            if image["file_name"] in seen_files:
                raise CocoError(
                    f"{where}: file_name {image['file_name']!r} is already used by part "
                    f"{seen_files[image['file_name']]}; shards must not overlap."
                )
            seen_files[image["file_name"]] = part_index
            new_image_id[image["id"]] = len(images) + 1
            images.append({**image, "id": len(images) + 1})
        for ann in part.get("annotations", []):
            if ann["image_id"] not in new_image_id:
                raise CocoError(
                    f"{where}: annotation {ann.get('id')} refers to image_id {ann['image_id']}, "
                    "which that part does not hold."
                )
            annotations.append(
                {**ann, "id": len(annotations) + 1, "image_id": new_image_id[ann["image_id"]]}
            )
    return build_coco(images, annotations, info)


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write `obj` as compact JSON to `path` so readers see the old file or the new one, never half.

    The text is serialised before any file is opened, written to a temporary name in the same
    folder (so the rename stays on one file system), fsynced, and renamed over `path`.

    Raises:
        CocoError: `obj` cannot be serialised (numpy scalars, bytes, NaN, ...); `path` is
            left as it was.
        OSError: the folder does not exist or is not writable.
    """
    try:
        common_files.write_json_atomic(path, obj, indent=None, compact=True, newline=False)
    except (TypeError, ValueError) as exc:
        raise CocoError(
            f"cannot write {path}: {exc}. Convert numpy values to Python int/float/list, "
            "bytes to str, and NaN to None first."
        ) from exc
