"""The eval-maskrg report: matching, recall tables and COCO stats on predictions made from the
ground truth (exact and perturbed), and every file of a report from a tiny untrained checkpoint."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from pycocotools import mask as mask_utils

from maskrg import cocoeval
from maskrg import evaluate as ev
from maskrg.checkpoint import model_meta, save_checkpoint
from maskrg.cocoeval import BACKENDS
from maskrg.config import ModelConfig
from maskrg.data import DepthCocoDataset, Preprocessing
from maskrg.eval_coco import coco_gt
from maskrg.eval_config import MaskRGEvalConfig
from maskrg.eval_report import fmt_stat
from maskrg.matching import coco_greedy_assign, coco_greedy_match, ranking_iou
from maskrg.model import build_model
from maskrg.recall import iou_key, visible_bucket

LOG = logging.getLogger("test_maskrg_eval")
PREP = Preprocessing(0.45, 0.8)
SECTIONS = (
    "Summary",
    "COCO segm",
    "COCO bbox",
    "Backends agree",
    "Recall by object type",
    "Recall by visible fraction",
    "Recall by objects per scene",
    "Precision-recall",
    "Best and worst scenes",
    "Inference time",
    "Model",
)


@pytest.fixture(scope="module")
def test_split(maskrg_dataset) -> DepthCocoDataset:
    return DepthCocoDataset(maskrg_dataset, "test", PREP)


def _entry(image_id: int, rle: dict, score: float) -> dict:
    x, y, w, h = (float(v) for v in mask_utils.toBbox(rle))
    return {
        "image_id": image_id,
        "category_id": 1,
        "segmentation": rle,
        "bbox": [x, y, w, h],
        "score": score,
    }


def _rle(mask: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def _all_recalls(metrics: dict) -> list[float | None]:
    rec = metrics["recall"]
    rows = [
        rec["overall"],
        *rec["by_type"],
        *rec["by_visible_fraction"],
        *rec["by_objects_per_scene"],
    ]
    return [v for r in rows if r["n_gt"] for v in r["recall"].values()]


# ---------------------------------------------------------------------------- (a) exact GT


def test_ground_truth_as_predictions_is_perfect(test_split, tmp_path):
    results = [
        {**_entry(image_id, a["segmentation"], 1.0), "bbox": list(a["bbox"])}
        for image_id, anns in test_split.annotations.items()
        for a in anns
    ]
    cfg = MaskRGEvalConfig(overlays=0)
    metrics = ev.evaluate_predictions(test_split, results, tmp_path, cfg, LOG)
    for iou_type in ("segm", "bbox"):
        for backend in BACKENDS:
            stats = metrics["coco"][iou_type][backend]
            assert stats["AP"] == pytest.approx(1.0), (iou_type, backend)
            assert stats["AR100"] == pytest.approx(1.0), (iou_type, backend)
    assert metrics["agreement"]["agree"]
    assert metrics["n_gt"] == len(results) > 0
    assert all(v == 1.0 for v in _all_recalls(metrics))
    assert all(
        q["recall"] == 1.0 and q["mean_iou"] == pytest.approx(1.0) for q in metrics["per_image"]
    )
    assert sum(r["n_gt"] for r in metrics["recall"]["by_visible_fraction"]) == metrics["n_gt"]
    assert json.loads((tmp_path / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    assert "**yes**" in (tmp_path / "report.md").read_text()


def test_disagreement_is_reported(test_split, tmp_path, monkeypatch, caplog):
    """A disagreement is never hidden: forced by a negative tolerance, it is logged and reported."""
    anns = test_split.annotations[test_split.images[0]["id"]]
    results = [_entry(test_split.images[0]["id"], a["segmentation"], 0.9) for a in anns]
    monkeypatch.setattr(cocoeval, "AGREEMENT_TOLERANCE", -1.0)
    with caplog.at_level(logging.WARNING, logger=LOG.name):
        metrics = ev.evaluate_predictions(
            test_split, results, tmp_path, MaskRGEvalConfig(overlays=0), LOG
        )
    assert not metrics["agreement"]["agree"]
    assert "disagree" in caplog.text
    assert "**no**" in (tmp_path / "report.md").read_text()


def test_no_detections_still_writes_the_report(test_split, tmp_path):
    metrics = ev.evaluate_predictions(test_split, [], tmp_path, MaskRGEvalConfig(overlays=1), LOG)
    assert metrics["coco"]["segm"]["pycocotools"]["AP"] == 0.0
    assert set(_all_recalls(metrics)) == {0.0}
    assert (tmp_path / "pr_curve.png").is_file() and (tmp_path / "report.md").is_file()
    assert len(list((tmp_path / "overlays").glob("*.png"))) == 2


# ------------------------------------------------------------------------------- (b) match


def test_match_is_one_to_one():
    ious = np.array([[0.9, 0.0], [0.9, 0.0]])  # a duplicate of the first detection
    assert coco_greedy_match(ious, np.array([0.9, 0.8]), 0.5, 0.0).tolist() == [True, False]
    assert coco_greedy_assign(ious, np.array([0.9, 0.8]), 0.5, 0.0).tolist() == [0, -1]


def test_match_respects_the_threshold():
    ious = np.array([[0.75, 0.6]])
    assert coco_greedy_match(ious, np.array([1.0]), 0.5, 0.0).tolist() == [True, False]
    # >=, as COCO
    assert coco_greedy_match(ious, np.array([1.0]), 0.75, 0.0).tolist() == [True, False]
    assert coco_greedy_match(ious, np.array([1.0]), 0.8, 0.0).tolist() == [False, False]
    assert coco_greedy_match(np.array([[0.6]]), np.array([1.0]), 0.5, 0.0).tolist() == [True]


def test_match_goes_in_score_order():
    # A covers both objects, B only the first: who goes first decides whether both are found.
    ious = np.array([[0.8, 0.6], [0.7, 0.0]])
    assert coco_greedy_match(ious, np.array([0.9, 0.1]), 0.5, 0.0).tolist() == [True, False]
    assert coco_greedy_match(ious, np.array([0.1, 0.9]), 0.5, 0.0).tolist() == [True, True]
    assert coco_greedy_assign(ious, np.array([0.1, 0.9]), 0.5, 0.0).tolist() == [1, 0]


def test_match_respects_min_score():
    ious = np.array([[0.9, 0.0], [0.0, 0.9]])
    scores = np.array([0.8, 0.2])
    assert coco_greedy_match(ious, scores, 0.5, 0.3).tolist() == [True, False]
    assert coco_greedy_match(ious, scores, 0.5, 0.2).tolist() == [True, True]
    assert coco_greedy_match(ious, scores, 0.5, 0.9).tolist() == [False, False]


def test_match_edge_cases():
    assert coco_greedy_match(np.zeros((0, 3)), np.zeros(0), 0.5, 0.0).tolist() == [False] * 3
    assert coco_greedy_match(np.zeros((2, 0)), np.ones(2), 0.5, 0.0).tolist() == []
    with pytest.raises(ValueError):
        coco_greedy_match(np.zeros((2, 1)), np.ones(3), 0.5, 0.0)


def test_small_helpers():
    assert [visible_bucket(v) for v in (0.0, 0.2, 0.6, 0.79, 1.0, None)] == [
        "[0.0, 0.2)",
        "[0.2, 0.4)",
        "[0.6, 0.8)",
        "[0.6, 0.8)",
        "[0.8, 1.0]",
        "unknown",
    ]
    assert fmt_stat(-1.0) == "n/a" and fmt_stat(0.5) == "0.500"
    timing = ev.timing_summary([100.0, 1.0, 2.0, 3.0])
    assert timing["n"] == 3 and timing["mean"] == 2.0 and timing["max"] == 3.0
    assert timing["warmup_ms"] == 100.0
    assert ev.timing_summary([5.0])["mean"] == 5.0  # one image: nothing else to time
    assert ranking_iou((0.85, 0.5, 0.75)) == 0.75


# ---------------------------------------------------------------------------- (c) perturbed


def test_perturbed_predictions_give_the_expected_recall(test_split, tmp_path):
    """Every 4th object dropped, every 3rd kept one eroded by a pixel: an eroded mask lies inside
    its object, so its IoU is its area ratio, and the expected recall is known exactly."""
    rng = np.random.default_rng(0)
    results, expected_iou, n = [], [], 0
    for index, image in enumerate(test_split.images):
        for mask in test_split.masks(index):
            n += 1
            if n % 4 == 0:
                expected_iou.append(0.0)
                continue
            if n % 3 == 0:
                eroded = cv2.erode(mask, np.ones((3, 3), np.uint8))
                expected_iou.append(eroded.sum() / mask.sum())
                mask = eroded
            else:
                expected_iou.append(1.0)
            results.append(_entry(image["id"], _rle(mask), float(rng.uniform(0.1, 1.0))))
    cfg = MaskRGEvalConfig(overlays=1)
    metrics = ev.evaluate_predictions(test_split, results, tmp_path, cfg, LOG)

    expected_iou = np.array(expected_iou)
    assert metrics["n_gt"] == len(expected_iou)
    for t in cfg.recall_ious:
        want = float((expected_iou >= t).mean())
        assert metrics["recall"]["overall"]["recall"][iou_key(t)] == pytest.approx(want), t
        by_type = metrics["recall"]["by_type"]
        total = sum(r["n_gt"] * r["recall"][iou_key(t)] for r in by_type)
        assert total == pytest.approx(want * len(expected_iou))
    assert metrics["recall"]["overall"]["recall"]["0.5"] < 1.0
    for iou_type in ("segm", "bbox"):
        assert metrics["agreement"][iou_type] <= 1e-3
    assert 0.0 < metrics["coco"]["segm"]["pycocotools"]["AP"] < 1.0
    assert len(list((tmp_path / "overlays").glob("best_*.png"))) == 1
    assert len(list((tmp_path / "overlays").glob("worst_*.png"))) == 1


# ---------------------------------------------------------------------- (d) from a checkpoint


def _tiny_checkpoint(path: Path) -> Path:
    cfg = ModelConfig(
        backbone="resnet18_fpn",
        box_batch_size_per_image=32,
        rpn_pre_nms_top_n_test=100,
        rpn_post_nms_top_n_test=100,
        mask_head_layers=1,
    )
    torch.manual_seed(0)
    model = build_model(cfg, 128)
    save_checkpoint(
        path,
        {
            **model_meta(cfg, 128, PREP),
            "model": model.state_dict(),
            "epoch": 0,
            "iteration": 0,
            "best": {"metric": "segm AP", "value": 0.0, "iteration": 0},
            "config": {},
            "dataset": {"name": "untrained", "path": ""},
        },
    )
    return path


def test_report_of_a_checkpoint_has_every_section_and_figure(maskrg_dataset, tmp_path):
    checkpoint = _tiny_checkpoint(tmp_path / "tiny.pt")
    cfg = MaskRGEvalConfig(
        max_images=3, overlays=1, score_threshold=0.0, threads=1, device="cpu", precision="fp32"
    )
    threads = torch.get_num_threads()
    try:
        metrics = ev.evaluate_checkpoint(checkpoint, maskrg_dataset, tmp_path / "out", cfg, LOG)
    finally:
        torch.set_num_threads(threads)
    out = tmp_path / "out"
    report = (out / "report.md").read_text()
    for heading in SECTIONS:
        assert f"\n## {heading}\n" in report, heading
    for name in ("pr_curve.png", "recall_by_type.png"):
        assert (out / name).stat().st_size > 0, name
    for kind in ("best", "worst"):
        (png,) = (out / "overlays").glob(f"{kind}_*.png")
        assert f"]({png.relative_to(out)})" in report
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    # predictions.json is the COCO result list the stats came from: every entry decodes to its
    # image's size, and pycocotools run on the file alone gives the report's segm stats.
    predictions = json.loads((out / "predictions.json").read_text())
    dataset = DepthCocoDataset(maskrg_dataset, "test", PREP, max_images=3)
    sizes = {im["id"]: (im["height"], im["width"]) for im in dataset.images}
    assert predictions and {p["image_id"] for p in predictions} <= set(sizes)
    for p in predictions:
        assert mask_utils.decode(p["segmentation"]).shape == sizes[p["image_id"]]
    again = cocoeval.evaluate(coco_gt(dataset), predictions, "segm", "pycocotools")
    assert again.stats == metrics["coco"]["segm"]["pycocotools"]
    assert metrics["n_images"] == 3 and metrics["inference_ms"]["n"] == 2  # warm-up left out
    assert metrics["checkpoint_meta"]["epoch"] == 0
    assert metrics["checkpoint_meta"]["model_config"]["backbone"] == "resnet18_fpn"
    assert not list(out.glob(".*.tmp*"))


def test_the_mask_cut_must_be_a_height_in_metres():
    assert MaskRGEvalConfig().foreground_min_height_m == 0.0005  # on by default, as the scorer
    assert MaskRGEvalConfig(foreground_min_height_m=0.0).foreground_min_height_m == 0.0
    for bad in (-0.001, 0.5):  # 0.5: millimetres read as metres
        with pytest.raises(ValueError, match="foreground_min_height_m .* metres in"):
            MaskRGEvalConfig(foreground_min_height_m=bad)
