"""COCO output: round trips through pycocotools and faster-coco-eval, merging, validation."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
from collections.abc import Callable
from pathlib import Path

import faster_coco_eval
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from datagen.coco import (
    InstanceAnnotation,
    annotate_instances,
    annotation_entry,
    build_coco,
    decode_mask,
    image_entry,
    merge_coco,
    write_json_atomic,
)
from datagen.coco_rules import CATEGORY, CocoError, _rle_run_lengths, validate_coco

# ------------------------------------------------------------------------------ scenes

Shape = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (rows, cols) grids -> bool mask


def _rect(r0: int, r1: int, c0: int, c1: int) -> Shape:
    return lambda rr, cc: (rr >= r0) & (rr < r1) & (cc >= c0) & (cc < c1)


def _disc(row: float, col: float, radius: float, hole: float = 0.0) -> Shape:
    def shape(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
        d2 = (rr - row) ** 2 + (cc - col) ** 2
        return (d2 < radius**2) & (d2 >= hole**2)

    return shape


# Painted in list order, so later objects occlude earlier ones (a top-down view of a heap).
# Scene A touches the first and the last pixel (RLE edge cases), has a ring (several runs per
# column) and an object painted over completely (listed in object_names, never visible).
SCENE_A = (
    (64, 80),
    [
        (1, "l_bracket", _rect(0, 30, 0, 50)),
        (4, "hidden_pin", _rect(30, 40, 55, 70)),
        (2, "disc", _disc(25, 35, 12)),
        (3, "block", _rect(20, 64, 45, 80)),
        (5, "ring", _disc(35, 15, 10, hole=4)),
    ],
)
SCENE_B = (
    (48, 40),
    [
        (1, "block", _rect(5, 40, 3, 30)),
        (2, "disc", _disc(24, 20, 9)),
        (3, "l_bracket", _rect(30, 48, 20, 40)),
    ],
)


def _paint(scene) -> tuple[np.ndarray, dict[int, str], dict[int, int]]:
    """Label image, object names and unoccluded pixel counts of a scene."""
    (height, width), objects = scene
    rows, cols = np.mgrid[:height, :width]
    label = np.zeros((height, width), dtype=np.int32)
    full_areas = {}
    for instance_id, _, shape in objects:
        mask = shape(rows, cols)
        label[mask] = instance_id
        full_areas[instance_id] = int(mask.sum())
    names = {instance_id: name for instance_id, name, _ in objects}
    return label, names, full_areas


def _expected_bbox(mask: np.ndarray) -> list[float]:
    rows, cols = np.nonzero(mask)
    return [
        float(cols.min()),
        float(rows.min()),
        float(cols.max() - cols.min() + 1),
        float(rows.max() - rows.min() + 1),
    ]


def _shard(scenes: list, first_file_index: int) -> tuple[dict, dict[str, np.ndarray]]:
    """A COCO dict for some scenes, numbered from 1 as a datagen worker would write it."""
    images, annotations, labels = [], [], {}
    for offset, scene in enumerate(scenes):
        label, names, full_areas = _paint(scene)
        file_name = f"depth/{first_file_index + offset:06d}.png"
        image_id = len(images) + 1
        images.append(image_entry(image_id, file_name, *label.shape, depth_scale_m=1e-4))
        for ann in annotate_instances(label, names, full_areas):
            annotations.append(annotation_entry(ann, len(annotations) + 1, image_id))
        labels[file_name] = label
    return build_coco(images, annotations, info={"shard_first": first_file_index}), labels


@pytest.fixture
def dataset(tmp_path: Path) -> tuple[dict, Path, dict[str, np.ndarray]]:
    """A merged, valid two-shard COCO dict, its dataset root (with depth files), label images."""
    shard_0, labels_0 = _shard([SCENE_A, SCENE_B], first_file_index=0)
    shard_1, labels_1 = _shard([SCENE_B, SCENE_A], first_file_index=2)
    coco = merge_coco([shard_0, shard_1], info={"name": "test"})
    for file_name in (*labels_0, *labels_1):
        (tmp_path / file_name).parent.mkdir(exist_ok=True)
        (tmp_path / file_name).write_bytes(b"")
    return coco, tmp_path, {**labels_0, **labels_1}


def _quiet(fn: Callable, *args, **kwargs):
    """Call fn with its stdout swallowed (pycocotools prints progress)."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


# ------------------------------------------------------------------------------ annotating


def test_annotations_round_trip_through_pycocotools(tmp_path: Path) -> None:
    label, names, full_areas = _paint(SCENE_A)
    anns = annotate_instances(label, names, full_areas)
    assert [a.instance_id for a in anns] == [1, 2, 3, 5]  # 4 is painted over: no annotation

    images = [image_entry(1, "depth/000000.png", *label.shape)]
    entries = [annotation_entry(a, i + 1, 1) for i, a in enumerate(anns)]
    path = tmp_path / "train.json"
    write_json_atomic(path, build_coco(images, entries))

    coco = _quiet(COCO, str(path))
    loaded = coco.loadAnns(coco.getAnnIds(imgIds=[1]))
    assert len(loaded) == len(anns)
    for ann in loaded:
        expected = label == ann["instance_id"]
        assert ann["segmentation"]["size"] == [64, 80]
        assert isinstance(ann["segmentation"]["counts"], str)
        np.testing.assert_array_equal(coco.annToMask(ann), expected)
        assert ann["area"] == int(expected.sum())
        assert ann["bbox"] == _expected_bbox(expected)
        assert ann["object_name"] == names[ann["instance_id"]]
        assert ann["visible_fraction"] == pytest.approx(
            expected.sum() / full_areas[ann["instance_id"]]
        )
        assert (ann["category_id"], ann["iscrowd"]) == (1, 0)
    assert coco.loadCats(coco.getCatIds()) == [CATEGORY]
    assert loaded[0]["visible_fraction"] < 1.0  # the bracket is partly covered


def test_decode_mask_inverts_annotate_instances() -> None:
    label, names, _ = _paint(SCENE_A)
    for ann in annotate_instances(label, names):
        mask = decode_mask(ann.rle)
        assert mask.dtype == bool
        np.testing.assert_array_equal(mask, label == ann.instance_id)


def test_visible_fraction_unknown_becomes_null() -> None:
    label, names, _ = _paint(SCENE_B)
    anns = annotate_instances(label, names)
    assert all(math.isnan(a.visible_fraction) for a in anns)
    assert annotation_entry(anns[0], 1, 1)["visible_fraction"] is None


@pytest.mark.parametrize(
    ("label", "names", "expected"),
    [
        (np.zeros((4, 4), np.float32), {1: "a"}, "integer array"),
        (np.zeros((2, 4, 4), np.int32), {1: "a"}, "2-D"),
        (np.full((4, 4), -1, np.int32), {1: "a"}, "negative"),
        (np.full((4, 4), 7, np.int32), {1: "a"}, "[7]"),
        (np.zeros((4, 4), np.int32), {0: "floor"}, ">= 1"),
    ],
    ids=["float", "3d", "negative", "unlisted-id", "background-key"],
)
def test_annotate_rejects_bad_input(label: np.ndarray, names: dict, expected: str) -> None:
    with pytest.raises(CocoError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        annotate_instances(label, names)


def test_annotate_accepts_any_memory_layout() -> None:
    label, names, full_areas = _paint(SCENE_A)
    c_order = annotate_instances(label, names, full_areas)
    assert annotate_instances(np.asfortranarray(label), names, full_areas) == c_order
    assert annotate_instances(label.astype(np.uint16), names, full_areas) == c_order


def test_rle_run_lengths_match_masks() -> None:
    rng = np.random.default_rng(0)
    masks = [
        np.zeros((3, 5), bool),
        np.ones((3, 5), bool),
        np.eye(1, 1, dtype=bool),
        rng.random((40, 37)) < 0.5,
        # a few pixels in a large image: long runs (multi-char counts, negative deltas)
        np.isin(np.arange(300 * 300).reshape(300, 300), [0, 1, 5000, 89_999]),
    ]
    for mask in masks:
        rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
        runs = _rle_run_lengths(rle["counts"].decode("ascii"))
        flat = mask.ravel(order="F")
        values = np.repeat(np.arange(runs.size) % 2, runs)  # runs alternate 0s and 1s
        np.testing.assert_array_equal(values, flat)
    assert _rle_run_lengths("0a") is None  # ends inside a multi-char count
    assert _rle_run_lengths("é") is None


# ------------------------------------------------------------------------------ evaluating


def _results(coco_dict: dict, iou_type: str) -> list[dict]:
    """Each ground-truth annotation as a detection with score 1."""
    key = "segmentation" if iou_type == "segm" else "bbox"
    return [
        {"image_id": a["image_id"], "category_id": 1, "score": 1.0, key: copy.deepcopy(a[key])}
        for a in coco_dict["annotations"]
    ]


@pytest.mark.parametrize("iou_type", ["segm", "bbox"])
def test_ground_truth_as_predictions_scores_ap_1(dataset, tmp_path: Path, iou_type: str) -> None:
    coco_dict, _, _ = dataset
    path = tmp_path / "val.json"
    write_json_atomic(path, coco_dict)

    gt = _quiet(COCO, str(path))
    evaluator = COCOeval(gt, _quiet(gt.loadRes, _results(coco_dict, iou_type)), iou_type)
    _quiet(evaluator.evaluate)
    _quiet(evaluator.accumulate)
    _quiet(evaluator.summarize)
    assert evaluator.stats[0] == pytest.approx(1.0)

    fast_gt = faster_coco_eval.COCO(str(path))
    fast = faster_coco_eval.COCOeval_faster(
        fast_gt, fast_gt.loadRes(_results(coco_dict, iou_type)), iou_type, print_function=print
    )
    _quiet(fast.evaluate)
    _quiet(fast.accumulate)
    _quiet(fast.summarize)
    assert fast.stats[0] == pytest.approx(1.0)


def test_faster_coco_eval_decodes_the_same_masks(dataset, tmp_path: Path) -> None:
    coco_dict, _, labels = dataset
    path = tmp_path / "val.json"
    write_json_atomic(path, coco_dict)
    fast = faster_coco_eval.COCO(str(path))
    for ann in fast.loadAnns(fast.getAnnIds()):
        label = labels[fast.loadImgs([ann["image_id"]])[0]["file_name"]]
        np.testing.assert_array_equal(fast.annToMask(ann), label == ann["instance_id"])


# ------------------------------------------------------------------------------ merging


def test_merge_renumbers_and_keeps_links(dataset, tmp_path: Path) -> None:
    coco_dict, root, labels = dataset
    assert [im["id"] for im in coco_dict["images"]] == [1, 2, 3, 4]
    n_anns = len(coco_dict["annotations"])
    assert [a["id"] for a in coco_dict["annotations"]] == list(range(1, n_anns + 1))
    assert [im["file_name"] for im in coco_dict["images"]] == sorted(labels)  # order kept
    assert coco_dict["info"] == {"name": "test"}
    assert validate_coco(coco_dict, image_root=root).ok

    path = tmp_path / "merged.json"
    write_json_atomic(path, coco_dict)
    coco = _quiet(COCO, str(path))
    n_checked = 0
    for image in coco.loadImgs(coco.getImgIds()):
        label = labels[image["file_name"]]
        assert (image["height"], image["width"]) == label.shape
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[image["id"]]))
        assert sorted(a["instance_id"] for a in anns) == sorted(set(np.unique(label)) - {0})
        for ann in anns:
            np.testing.assert_array_equal(coco.annToMask(ann), label == ann["instance_id"])
            n_checked += 1
    assert n_checked == n_anns


def test_merge_leaves_parts_alone_and_is_deterministic() -> None:
    parts = [_shard([SCENE_A], 0)[0], _shard([SCENE_B], 1)[0]]
    before = copy.deepcopy(parts)
    merged = merge_coco(parts)
    assert parts == before
    assert merge_coco(parts) == merged
    assert merged["info"] == {}


def test_merge_rejects_overlapping_or_broken_parts() -> None:
    part, _ = _shard([SCENE_A], 0)
    with pytest.raises(CocoError, match="already used by part 0"):
        merge_coco([part, part])
    orphan = copy.deepcopy(part)
    orphan["annotations"][0]["image_id"] = 9
    with pytest.raises(CocoError, match="part 0: annotation 1 refers to image_id 9"):
        merge_coco([orphan])
    two_categories = copy.deepcopy(part)
    two_categories["categories"].append({"id": 2, "name": "other"})
    with pytest.raises(CocoError, match="categories must be exactly"):
        merge_coco([two_categories])


# ------------------------------------------------------------------------------ validating


def _first_ann(coco: dict) -> dict:
    return coco["annotations"][0]


def _set_ann(key: str, value) -> Callable[[dict, Path], None]:
    return lambda coco, root: _first_ann(coco).__setitem__(key, value)


def _set_rle(key: str, make: Callable[[dict], object]) -> Callable[[dict, Path], None]:
    def mutate(coco: dict, root: Path) -> None:
        rle = _first_ann(coco)["segmentation"]
        rle[key] = make(rle)

    return mutate


def _shift_image_ids(coco: dict, root: Path) -> None:
    for image in coco["images"]:
        image["id"] += 1
    for ann in coco["annotations"]:
        ann["image_id"] += 1


def _empty_mask(coco: dict, root: Path) -> None:
    rle = mask_utils.encode(np.zeros((64, 80), np.uint8, order="F"))
    _first_ann(coco).update(
        segmentation={"size": [64, 80], "counts": rle["counts"].decode()}, area=0
    )


def _counts_of_other_size(rle: dict) -> str:
    other = mask_utils.encode(np.ones((64, 81), np.uint8, order="F"))  # 64 * 81 != 64 * 80
    return other["counts"].decode()


BROKEN = {
    "duplicate-image-id": (
        lambda c, r: c["images"][1].__setitem__("id", 1),
        "image ids must be unique",
    ),
    "duplicate-annotation-id": (
        lambda c, r: c["annotations"][1].__setitem__("id", 1),
        "duplicate annotation id",
    ),
    "image-id-0": (lambda c, r: c["images"][0].__setitem__("id", 0), "ids start at 1"),
    "annotation-id-0": (_set_ann("id", 0), "annotation id 0: id must be an int >= 1"),
    "image-ids-from-2": (_shift_image_ids, "image ids must start at 1"),
    "string-image-id": (
        lambda c, r: c["images"][0].__setitem__("id", "1"),
        "id must be an int",
    ),
    "bytes-counts": (_set_rle("counts", lambda rle: rle["counts"].encode()), "must be a str"),
    "uncompressed-counts": (_set_rle("counts", lambda rle: [5120]), "must be a str"),
    "polygon": (_set_ann("segmentation", [[0.0, 0.0, 5.0, 0.0, 5.0, 5.0]]), "compressed RLE"),
    "wrong-size": (_set_rle("size", lambda rle: [80, 64]), "must be [h, w] of its image"),
    "counts-not-covering-size": (_set_rle("counts", _counts_of_other_size), "do not cover"),
    "wrong-area": (
        lambda c, r: _first_ann(c).__setitem__("area", _first_ann(c)["area"] + 1),
        "!= mask pixel count",
    ),
    "float-area": (
        lambda c, r: _first_ann(c).__setitem__("area", float(_first_ann(c)["area"])),
        "area must be an int",
    ),
    "empty-mask": (_empty_mask, "area must be > 0"),
    "wrong-bbox": (
        lambda c, r: _first_ann(c)["bbox"].__setitem__(0, _first_ann(c)["bbox"][0] + 1.0),
        "!= mask bbox",
    ),
    "int-bbox": (
        lambda c, r: _first_ann(c).__setitem__("bbox", [int(v) for v in _first_ann(c)["bbox"]]),
        "4 floats",
    ),
    "missing-image-file": (
        lambda c, r: (r / c["images"][0]["file_name"]).unlink(),
        "does not exist",
    ),
    "unknown-image-id": (_set_ann("image_id", 99), "refers to no image"),
    "two-categories": (
        lambda c, r: c["categories"].append({"id": 2, "name": "other"}),
        "exactly one category",
    ),
    "wrong-category-name": (
        lambda c, r: c["categories"][0].__setitem__("name", "thing"),
        "exactly one category",
    ),
    "category-id-2": (_set_ann("category_id", 2), "category_id must be 1"),
    "crowd": (_set_ann("iscrowd", 1), "iscrowd must be 0"),
    "image-without-height": (lambda c, r: c["images"][0].pop("height"), "lacks ['height']"),
    "duplicate-file-name": (
        lambda c, r: c["images"][1].__setitem__("file_name", c["images"][0]["file_name"]),
        "duplicate file_name",
    ),
}


def test_validate_accepts_good_data(dataset) -> None:
    coco, root, _ = dataset
    report = validate_coco(coco, image_root=root)
    assert report.ok, report.problems
    assert (report.n_images, report.n_annotations) == (4, len(coco["annotations"]))
    report.raise_for_problems("val.json")  # no-op when valid


@pytest.mark.parametrize(("mutate", "expected"), BROKEN.values(), ids=BROKEN.keys())
def test_validate_reports_each_broken_rule(dataset, mutate, expected: str) -> None:
    coco, root, _ = dataset
    broken = copy.deepcopy(coco)
    mutate(broken, root)
    report = validate_coco(broken, image_root=root)
    assert not report.ok
    assert any(expected in problem for problem in report.problems), report.problems
    with pytest.raises(CocoError, match="broken.json breaks COCO rules"):
        report.raise_for_problems("broken.json")


def test_validate_caps_the_problem_list(dataset) -> None:
    coco, _, _ = dataset
    for ann in coco["annotations"]:
        ann["iscrowd"] = 1
    report = validate_coco(coco, max_problems=2)
    assert len(report.problems) == 3
    assert report.problems[-1] == f"... and {len(coco['annotations']) - 2} more problems not listed"


def test_validate_reports_missing_sections() -> None:
    report = validate_coco({"images": []})
    assert not report.ok
    assert any("'annotations' must be a list" in p for p in report.problems)


# ------------------------------------------------------------------------------ building


def test_entries_reject_ids_below_1() -> None:
    ann = InstanceAnnotation(1, "a", {"size": [1, 1], "counts": "01"}, 1, (0.0, 0.0, 1.0, 1.0), 1)
    with pytest.raises(CocoError, match="start at 1"):
        image_entry(0, "depth/000000.png", 4, 4)
    with pytest.raises(CocoError, match="start at 1"):
        annotation_entry(ann, 0, 1)
    with pytest.raises(CocoError, match="overwrite required keys"):
        image_entry(1, "depth/000000.png", 4, 4, **{"id": 3})


# ------------------------------------------------------------------------------ writing


def test_write_json_atomic_writes_compact_json_and_no_temp_file(tmp_path: Path) -> None:
    path = tmp_path / "train.json"
    obj = {"a": [1, 2.5, None], "b": {"c": "d"}}
    write_json_atomic(path, obj)
    write_json_atomic(path, obj)  # replacing an existing file works too
    assert path.read_text() == '{"a":[1,2.5,null],"b":{"c":"d"}}'
    assert json.loads(path.read_text()) == obj
    assert list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize(
    "bad", [object(), np.int64(3), b"bytes", math.nan], ids=["object", "numpy", "bytes", "nan"]
)
def test_write_json_atomic_keeps_old_file_when_serialising_fails(tmp_path: Path, bad) -> None:
    path = tmp_path / "train.json"
    path.write_text('{"old":true}')
    with pytest.raises(CocoError, match="cannot write"):
        write_json_atomic(path, {"images": [], "bad": bad})
    assert path.read_text() == '{"old":true}'
    assert list(tmp_path.iterdir()) == [path]


def test_write_json_atomic_keeps_old_file_when_writing_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "train.json"
    path.write_text('{"old":true}')

    def disk_full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space left"):
        write_json_atomic(path, {"new": True})
    assert path.read_text() == '{"old":true}'
    assert list(tmp_path.iterdir()) == [path]
