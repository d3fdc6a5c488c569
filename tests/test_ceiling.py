"""The M ceiling (maskrg.ceiling): Eq. 1 on singulated layouts, per condition, with the object
types the scorer misses; and its section of the eval-maskrg report."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from maskrg.ceiling import ceiling_of_predictions, label_image
from maskrg.data import DepthCocoDataset, Preprocessing
from maskrg.inference import Prediction
from maskrg.matching import scene_object_count

PREP = Preprocessing(0.45, 0.8)
CONDITIONS = ((0.80, 0.85), (0.85, 0.90))


def _ground_truth_predictions(ds: DepthCocoDataset, score: float, skip_type: str = "") -> list:
    """Each image's ground-truth masks as a prediction with confidence `score`, leaving out the
    objects of `skip_type`."""
    preds = []
    for index, image in enumerate(ds.images):
        anns = ds.annotations[image["id"]]
        keep = [k for k, a in enumerate(anns) if a["object_name"] != skip_type]
        masks = ds.masks(index)[keep].astype(bool)
        preds.append(
            Prediction(np.full(len(keep), score, np.float32), np.zeros((len(keep), 4)), masks)
        )
    return preds


def _expected_m(ds: DepthCocoDataset, skip_type: str = "") -> list[float]:
    expected = []
    for image in ds.images:
        n = scene_object_count(ds.root, image)
        found = sum(a["object_name"] != skip_type for a in ds.annotations[image["id"]])
        expected.append(found / n - 0.02 * (n - found))
    return expected


@pytest.fixture(scope="module")
def layouts(maskrg_dataset):
    return DepthCocoDataset(maskrg_dataset, "test", PREP)


def test_label_image_numbers_masks_from_one():
    masks = np.zeros((2, 3, 3), np.uint8)
    masks[0, 0, 0] = masks[1, 2, 2] = 1
    np.testing.assert_array_equal(label_image(masks), [[1, 0, 0], [0, 0, 0], [0, 0, 2]])


def test_perfect_masks_reach_eq1_of_the_visible_objects(layouts):
    section = ceiling_of_predictions(layouts, _ground_truth_predictions(layouts, 0.99), CONDITIONS)
    expected = np.array(_expected_m(layouts))
    assert section["layouts"] == len(layouts)
    for condition in section["conditions"]:
        assert condition["mean_M"] == pytest.approx(expected.mean(), abs=1e-4)
        assert condition["share_above_success"] == pytest.approx(
            (expected > condition["success"]).mean()
        )
        assert all(v["missed"] == 0 for v in condition["missed_by_type"].values())


def test_a_type_the_scorer_misses_is_named_and_lowers_m(layouts):
    names = [a["object_name"] for anns in layouts.annotations.values() for a in anns]
    missing = max(set(names), key=names.count)
    preds = _ground_truth_predictions(layouts, 0.99, skip_type=missing)
    section = ceiling_of_predictions(layouts, preds, CONDITIONS)
    condition = section["conditions"][0]
    assert condition["mean_M"] == pytest.approx(np.mean(_expected_m(layouts, missing)), abs=1e-4)
    worst_type, worst = next(iter(condition["missed_by_type"].items()))
    assert worst_type == missing and worst["missed"] == worst["objects"] == names.count(missing)


def test_a_heaps_layouts_are_scored_together(layouts, tmp_path):
    # Images 0 and 1 show one heap: its M is Eq. 1 over both (IoU sums and misses added up).
    root = tmp_path / "layouts"
    shutil.copytree(layouts.root, root)
    sizes = [scene_object_count(root, im) for im in layouts.images]
    heap_of = [0, 0, *range(1, len(sizes) - 1)]
    heap_size = [sizes[0] + sizes[1], *sizes[2:]]
    entries = [
        {"scene_index": im["scene_index"], "heap": h, "part": 0, "heap_objects": heap_size[h]}
        for im, h in zip(layouts.images, heap_of, strict=True)
    ]
    doc = {"heaps": len(heap_size), "layouts": entries}
    (root / "layout_heaps.json").write_text(json.dumps(doc))
    grouped = DepthCocoDataset(root, "test", PREP)
    preds = _ground_truth_predictions(grouped, 0.99)
    section = ceiling_of_predictions(grouped, preds, CONDITIONS)
    assert section["heaps"] == len(layouts) - 1 and section["layouts"] == len(layouts)
    visible = [len(grouped.annotations[im["id"]]) for im in grouped.images]
    n0 = sizes[0] + sizes[1]
    per_heap = [(visible[0] + visible[1]) / n0 - 0.02 * (n0 - visible[0] - visible[1])]
    per_heap += [v / n - 0.02 * (n - v) for v, n in zip(visible[2:], sizes[2:], strict=True)]
    assert section["conditions"][0]["mean_M"] == pytest.approx(np.mean(per_heap), abs=1e-4)


def test_detections_below_a_conditions_threshold_do_not_count(layouts):
    # Confidence 0.82: a true detection at threshold 0.80, nothing at 0.85.
    section = ceiling_of_predictions(layouts, _ground_truth_predictions(layouts, 0.82), CONDITIONS)
    low, high = section["conditions"]
    assert low["mean_M"] == pytest.approx(np.mean(_expected_m(layouts)), abs=1e-4)
    everything_missed = [-0.02 * scene_object_count(layouts.root, im) for im in layouts.images]
    assert high["mean_M"] == pytest.approx(np.mean(everything_missed), abs=1e-4)
