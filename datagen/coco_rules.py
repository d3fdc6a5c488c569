"""The COCO rules our datasets keep, and `validate_coco`, which checks a document against them.

The rules (design.md section 4) exist because each one has broken a published tool:
ids start at 1 and are unique, a single category ``{"id": 1, "name": "object"}``,
``iscrowd`` 0, ``segmentation`` a compressed RLE whose ``counts`` is a str and whose ``size``
is ``[h, w]``, ``area`` the mask's pixel count, ``bbox`` ``[x, y, w, h]`` floats, and no
annotation for an object without a visible pixel. Extra keys (object name, instance id,
visible fraction) ride along in each entry; COCO tools ignore them.

`datagen.coco` builds documents that keep the rules; this module reads them back (with its own
bounds-checked RLE parser, since pycocotools trusts its input) and reports every broken rule.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as mask_utils

from datagen.errors import DatagenError


class CocoError(DatagenError, ValueError):
    """A COCO dict, label image or annotation breaks a rule; the message says which and how."""


CATEGORY: dict[str, Any] = {"id": 1, "name": "object", "supercategory": "object"}
REQUIRED_IMAGE_KEYS = ("id", "file_name", "height", "width")

_BBOX_TOLERANCE_PX = 1e-6  # toBbox returns whole pixels; the slack only absorbs float printing
_MAX_RLE_CHARS_PER_COUNT = 12  # 12 x 5 bits = 60 bits, beyond any real image's pixel count


# --------------------------------------------------------------------------- validating


@dataclass(frozen=True)
class ValidationReport:
    """What `validate_coco` found."""

    n_images: int
    n_annotations: int
    problems: tuple[str, ...]
    """One line per broken rule (empty when valid); capped, with a last line counting the rest."""

    @property
    def ok(self) -> bool:
        """True when no rule is broken."""
        return not self.problems

    def raise_for_problems(self, source: str) -> None:
        """Raise a `CocoError` listing the problems, naming `source` (e.g. the file checked)."""
        if self.problems:
            listed = "\n  ".join(self.problems)
            raise CocoError(f"{source} breaks COCO rules:\n  {listed}")


class _Problems:
    """Collects problem lines up to a cap and counts the rest."""

    def __init__(self, max_problems: int) -> None:
        self.max_problems = max_problems
        self.lines: list[str] = []
        self.n_dropped = 0

    def add(self, line: str) -> None:
        if len(self.lines) < self.max_problems:
            self.lines.append(line)
        else:
            self.n_dropped += 1

    def as_tuple(self) -> tuple[str, ...]:
        tail = [f"... and {self.n_dropped} more problems not listed"] if self.n_dropped else []
        return tuple(self.lines + tail)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _rle_run_lengths(counts: str) -> np.ndarray | None:
    """Run lengths of a compressed COCO RLE string, or None when the string is malformed.

    pycocotools decodes without bounds checks, so a string whose runs do not add up to
    h * w must be caught before anything decodes it. Format: 5 bits per char (offset 48),
    0x20 = more chars follow, 0x10 in a value's last char = negative; from the fourth value
    on, each is stored as the difference to the value two places before.
    """
    try:
        raw = counts.encode("ascii")
    except UnicodeEncodeError:
        return None
    codes = np.frombuffer(raw, dtype=np.uint8).astype(np.int64) - 48
    if codes.size == 0:
        return np.zeros(0, dtype=np.int64)
    if codes.min() < 0 or codes.max() > 63 or codes[-1] & 0x20:
        return None
    ends = np.flatnonzero((codes & 0x20) == 0)
    starts = np.concatenate(([0], ends[:-1] + 1))
    n_chars = ends - starts + 1
    if n_chars.max() > _MAX_RLE_CHARS_PER_COUNT:
        return None
    position = np.arange(codes.size) - np.repeat(starts, n_chars)
    values = np.add.reduceat((codes & 0x1F) << (5 * position), starts)
    values -= np.where(codes[ends] & 0x10, np.int64(1) << (5 * n_chars), 0)
    runs = values.copy()
    runs[1::2] = np.cumsum(values[1::2])
    runs[2::2] = np.cumsum(values[2::2])
    return runs


def _check_images(coco: dict, image_root: Path | None, problems: _Problems) -> dict[int, dict]:
    """Check image entries; return the valid-id ones by id for the annotation checks."""
    by_id: dict[int, dict] = {}
    seen_files: set[str] = set()
    for index, image in enumerate(coco["images"]):
        if not isinstance(image, dict):
            problems.add(f"image #{index}: must be a dict, got {type(image).__name__}")
            continue
        name = f"image #{index} (id {image.get('id')!r}, {image.get('file_name')!r})"
        missing = [k for k in REQUIRED_IMAGE_KEYS if k not in image]
        if missing:
            problems.add(f"{name}: lacks {missing}; every image needs id, file_name, height, width")
        image_id = image.get("id")
        if "id" in image and (not _is_int(image_id) or image_id < 1):
            problems.add(f"{name}: id must be an int >= 1 (ids start at 1)")
        if _is_int(image_id):  # an id below 1 still links its annotations: report it once
            if image_id in by_id:
                problems.add(f"{name}: duplicate image id {image_id} (image ids must be unique)")
            else:
                by_id[image_id] = image
        for key in ("height", "width"):
            if key in image and (not _is_int(image[key]) or image[key] < 1):
                problems.add(f"{name}: {key} must be an int >= 1, got {image[key]!r}")
        file_name = image.get("file_name")
        if "file_name" in image and not isinstance(file_name, str):
            problems.add(f"{name}: file_name must be a str")
        elif isinstance(file_name, str):
            if file_name in seen_files:
                problems.add(f"{name}: duplicate file_name (each image names its own depth file)")
            seen_files.add(file_name)
            if image_root is not None and not (Path(image_root) / file_name).is_file():
                problems.add(f"{name}: image file {Path(image_root) / file_name} does not exist")
    if by_id and min(by_id) != 1:
        problems.add(f"image ids must start at 1; the smallest is {min(by_id)}")
    return by_id


def _check_annotation(ann: dict, images: Mapping[int, dict], problems: _Problems) -> None:
    """Check one annotation's fields and, when its RLE is sound, its area and bbox."""
    name = f"annotation id {ann.get('id')!r} (image_id {ann.get('image_id')!r})"
    if ann.get("category_id") != CATEGORY["id"]:
        problems.add(f"{name}: category_id must be 1, got {ann.get('category_id')!r}")
    if ann.get("iscrowd") != 0:
        problems.add(f"{name}: iscrowd must be 0, got {ann.get('iscrowd')!r}")
    image_id = ann.get("image_id")
    image = images.get(image_id) if _is_int(image_id) else None
    if image is None:
        problems.add(f"{name}: image_id refers to no image in 'images'")

    rle = ann.get("segmentation")
    if not isinstance(rle, dict) or set(rle) != {"size", "counts"}:
        problems.add(f"{name}: segmentation must be a compressed RLE dict {{size, counts}}")
        return
    if not isinstance(rle["counts"], str):
        problems.add(
            f"{name}: segmentation counts must be a str (compressed RLE), got "
            f"{type(rle['counts']).__name__}; store mask.encode(...)['counts'].decode('ascii')"
        )
        return
    size = rle["size"]
    if image is not None and size != [image.get("height"), image.get("width")]:
        problems.add(
            f"{name}: segmentation size {size!r} must be [h, w] of its image "
            f"[{image.get('height')!r}, {image.get('width')!r}]"
        )
        return
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(s) and s >= 1 for s in size)):
        problems.add(f"{name}: segmentation size must be [h, w] with positive ints, got {size!r}")
        return
    runs = _rle_run_lengths(rle["counts"])
    n_pixels = size[0] * size[1]
    if runs is None or runs.min(initial=0) < 0 or runs.sum() != n_pixels:
        covered = "unreadable" if runs is None else f"{int(runs.sum())} pixels"
        problems.add(
            f"{name}: segmentation counts do not cover the {size[0]}x{size[1]} = {n_pixels} pixels "
            f"of its size ({covered}); re-encode the mask"
        )
        return

    true_area = int(mask_utils.area(rle))
    area = ann.get("area")
    if not _is_int(area):
        problems.add(f"{name}: area must be an int pixel count, got {area!r}")
    elif area != true_area:
        problems.add(f"{name}: area {area} != mask pixel count {true_area}")
    if true_area == 0:
        problems.add(f"{name}: empty mask (area must be > 0; hidden objects get no annotation)")
    bbox = ann.get("bbox")
    if not (isinstance(bbox, list) and len(bbox) == 4 and all(isinstance(v, float) for v in bbox)):
        problems.add(f"{name}: bbox must be a list of 4 floats [x, y, w, h], got {bbox!r}")
        return
    true_bbox = [float(v) for v in mask_utils.toBbox(rle)]
    if max(abs(a - b) for a, b in zip(bbox, true_bbox, strict=True)) > _BBOX_TOLERANCE_PX:
        problems.add(f"{name}: bbox {bbox} != mask bbox {true_bbox} [x, y, w, h]")


def validate_coco(
    coco: dict, image_root: Path | None = None, max_problems: int = 50
) -> ValidationReport:
    """Check a COCO dict against every rule of design.md section 4.

    Checks: image and annotation ids are ints that start at 1 and are unique; exactly one
    category ``{"id": 1, "name": "object"}``; every image has id, file_name (unique),
    height and width (and, with `image_root`, an existing file); every annotation has
    category_id 1, iscrowd 0, an image_id of an existing image, a compressed RLE with str
    counts, size == [h, w] of its image and runs covering exactly h * w pixels, an int area
    equal to the mask's pixel count and > 0, and a bbox of 4 floats equal to the mask's.

    Problems are collected (up to `max_problems`, then counted) rather than raised; use
    `ValidationReport.raise_for_problems` to turn them into a `CocoError`.
    """
    problems = _Problems(max_problems)
    for key in ("images", "annotations", "categories"):
        if not isinstance(coco.get(key), list):
            problems.add(f"top level: '{key}' must be a list; build the dict with build_coco")
    if problems.lines:
        return ValidationReport(0, 0, problems.as_tuple())

    categories = coco["categories"]
    category_keys = [(c.get("id"), c.get("name")) if isinstance(c, dict) else c for c in categories]
    if category_keys != [(CATEGORY["id"], CATEGORY["name"])]:
        problems.add(
            f"categories must be exactly one category {{id 1, name 'object'}}, got {categories}"
        )

    images = _check_images(coco, image_root, problems)
    ann_ids: set[int] = set()
    for index, ann in enumerate(coco["annotations"]):
        if not isinstance(ann, dict):
            problems.add(f"annotation #{index}: must be a dict, got {type(ann).__name__}")
            continue
        ann_id = ann.get("id")
        if not _is_int(ann_id) or ann_id < 1:
            problems.add(f"annotation id {ann_id!r}: id must be an int >= 1 (ids start at 1)")
        elif ann_id in ann_ids:
            problems.add(f"annotation id {ann_id}: duplicate annotation id (ids must be unique)")
        else:
            ann_ids.add(ann_id)
        _check_annotation(ann, images, problems)
    if ann_ids and min(ann_ids) != 1:
        problems.add(f"annotation ids must start at 1; the smallest is {min(ann_ids)}")
    return ValidationReport(len(coco["images"]), len(coco["annotations"]), problems.as_tuple())
