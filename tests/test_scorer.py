"""Eq. 1 on hand-made masks: found, missing, below threshold, duplicates, out of view, empty."""

from __future__ import annotations

import numpy as np
import pytest

from maskrg.inference import Prediction
from maskrg.scorer import eq1_match, mask_iou_matrix, segmentation_score

H = W = 40


def _scene() -> np.ndarray:
    """Three disjoint objects: ids 3 (10x10), 5 (10x20) and 9 (5x5)."""
    ids = np.zeros((H, W), np.int32)
    ids[0:10, 0:10] = 3
    ids[20:30, 0:20] = 5
    ids[30:35, 30:35] = 9
    return ids


def _pred(masks: list[np.ndarray], scores: list[float]) -> Prediction:
    if not masks:
        return Prediction(
            np.zeros(0, np.float32), np.zeros((0, 4), np.float32), np.zeros((0, H, W), bool)
        )
    return Prediction(
        np.array(scores, np.float32), np.zeros((len(masks), 4), np.float32), np.stack(masks)
    )


def _exact(ids: np.ndarray, k: int) -> np.ndarray:
    return ids == k


def test_everything_found_scores_the_mean_iou():
    ids = _scene()
    shrunk = _exact(ids, 5).copy()
    shrunk[20:30, 18:20] = False  # 180 of 200 pixels: IoU 0.9
    pred = _pred([_exact(ids, 3), shrunk, _exact(ids, 9)], [0.99, 0.95, 0.9])
    s = segmentation_score(pred, ids, n_objects=3, confidence_threshold=0.8, iou_threshold=0.8)
    assert (s.n_true, s.n_false_neg) == (3, 0)
    assert s.ious == pytest.approx((1.0, 0.9, 1.0))
    assert s.score == pytest.approx((1.0 + 0.9 + 1.0) / 3)
    assert s.matches == ((3, 0), (5, 1), (9, 2))


def test_a_missing_object_costs_its_iou_and_the_penalty():
    ids = _scene()
    pred = _pred([_exact(ids, 3), _exact(ids, 5)], [0.99, 0.95])
    s = segmentation_score(pred, ids, 3, 0.8, 0.8)
    assert (s.n_true, s.n_false_neg) == (2, 1)
    assert s.score == pytest.approx(2.0 / 3 - 0.02)


def test_iou_at_or_below_the_threshold_is_not_a_true_detection():
    ids = _scene()
    half = _exact(ids, 5).copy()
    half[20:30, 10:20] = False  # IoU 0.5
    pred = _pred([_exact(ids, 3), half, _exact(ids, 9)], [0.99, 0.99, 0.99])
    s = segmentation_score(pred, ids, 3, 0.8, 0.85)
    assert s.n_true == 2 and s.ious[1] == 0.0
    assert s.score == pytest.approx(2.0 / 3 - 0.02)
    # The IoU threshold is strict: exactly 0.5 with a 0.5 threshold does not count either.
    assert segmentation_score(pred, ids, 3, 0.8, 0.5).n_true == 2


def test_low_confidence_predictions_do_not_count():
    ids = _scene()
    pred = _pred([_exact(ids, 3), _exact(ids, 5), _exact(ids, 9)], [0.99, 0.79, 0.5])
    s = segmentation_score(pred, ids, 3, 0.8, 0.8)
    assert s.n_true == 1 and s.matches == ((3, 0),)


def test_a_duplicate_prediction_is_not_counted_twice():
    ids = _scene()
    slightly_off = _exact(ids, 3).copy()
    slightly_off[9, :] = False  # IoU 0.9
    pred = _pred([slightly_off, _exact(ids, 3)], [0.99, 0.9])
    s = segmentation_score(pred, ids, 3, 0.8, 0.8)
    assert s.n_true == 1
    assert s.matches == ((3, 1),)  # the better mask wins, whatever its confidence rank
    assert s.score == pytest.approx(1.0 / 3 - 0.02 * 2)


def test_an_object_out_of_view_is_a_false_negative():
    ids = _scene()  # three visible, but four were dropped: one was pushed off the table
    pred = _pred([_exact(ids, 3), _exact(ids, 5), _exact(ids, 9)], [0.99] * 3)
    s = segmentation_score(pred, ids, 4, 0.8, 0.8)
    assert (s.n_true, s.n_false_neg) == (3, 1)
    assert s.score == pytest.approx(3.0 / 4 - 0.02)
    assert s.recall() == pytest.approx(0.75)


def test_no_predictions_scores_minus_the_full_penalty():
    s = segmentation_score(_pred([], []), _scene(), 3, 0.8, 0.8)
    assert (s.n_true, s.n_false_neg) == (0, 3)
    assert s.score == pytest.approx(-0.06)
    assert s.ious == (0.0, 0.0, 0.0)


def test_more_visible_objects_than_dropped_is_an_error():
    with pytest.raises(ValueError, match="objects dropped"):
        segmentation_score(_pred([], []), _scene(), 2, 0.8, 0.8)


def test_mask_iou_matrix_against_the_definition():
    ids = _scene()
    rng = np.random.default_rng(0)
    masks = rng.random((4, H, W)) < 0.3
    ious, gt_ids = mask_iou_matrix(masks, ids)
    assert gt_ids.tolist() == [3, 5, 9]
    for k in range(4):
        for g, gid in enumerate(gt_ids):
            gt = ids == gid
            expected = (masks[k] & gt).sum() / (masks[k] | gt).sum()
            assert ious[k, g] == pytest.approx(expected)


def test_matching_uses_each_side_once():
    ious = np.array([[0.9, 0.6], [0.95, 0.2], [0.1, 0.7]])
    assert sorted(eq1_match(ious, 0.5)) == [(1, 0), (2, 1)]


def test_the_scorer_runs_a_checkpoint_on_a_depth_image(tmp_path):
    from maskrg.scorer import Scorer
    from tests.conftest import untrained_maskrg_checkpoint

    untrained_maskrg_checkpoint(tmp_path / "m.pt")
    ids = np.zeros((64, 64), np.int32)
    ids[10:30, 10:30] = 1
    depth = np.where(ids > 0, 0.70, 0.75).astype(np.float32)
    # At confidence 0 every detection the model makes counts.
    scorer = Scorer(
        tmp_path / "m.pt", confidence_threshold=0.0, iou_threshold=0.85, precision="fp32"
    )
    scored = scorer(depth, ids, n_objects=2)
    pred = scored.prediction  # the masks the score came from travel with it (the env's info)
    assert len(pred.scores) > 0 and pred.masks.shape == (len(pred.scores), 64, 64)
    assert scored.score == segmentation_score(pred, ids, 2, 0.0, 0.85)
    # The model's own score threshold drops exactly the detections below it, before the mask
    # head: the same detections above the threshold are left.
    t = float(np.median(pred.scores))
    strict = Scorer(tmp_path / "m.pt", confidence_threshold=t, iou_threshold=0.85, precision="fp32")
    kept = strict.predict(depth)
    above = pred.scores > t
    assert 0 < len(kept.scores) == int(above.sum()) < len(pred.scores)
    np.testing.assert_allclose(kept.scores, pred.scores[above], atol=1e-5)


def test_masks_are_cut_to_the_pixels_above_the_table():
    from maskrg.masks import keep_above_table

    depth = np.full((H, W), 0.75, np.float32)  # the table, 0.75 m below the camera
    depth[5:15, 5:15] = 0.74  # a part 10 mm high
    depth[5:15, 15:20] = 0.7498  # 0.2 mm: a film, table for the cut
    depth[0, 0] = np.nan  # a missing return
    spill = np.zeros((H, W), bool)
    spill[0:20, 0:20] = True  # the part, the film, the table around it and the missing pixel
    pred = _pred([spill, np.zeros((H, W), bool)], [0.9, 0.8])
    cut = keep_above_table(pred, depth, 0.75, 0.0005)
    expected = np.zeros((H, W), bool)
    expected[5:15, 5:15] = True
    np.testing.assert_array_equal(cut.masks[0], expected)
    assert not cut.masks[1].any() and (cut.scores == pred.scores).all()
    assert (cut.boxes == pred.boxes).all()
    # Off, or with a checkpoint that records no table depth: the masks as predicted.
    for table_m, height_m in ((0.75, 0.0), (0.0, 0.0005)):
        np.testing.assert_array_equal(
            keep_above_table(pred, depth, table_m, height_m).masks, pred.masks
        )
    # A part that spills onto the table scores as the exact mask once cut.
    ids = np.where(expected, 1, 0).astype(np.int32)
    spilt = segmentation_score(pred, ids, 1, 0.5, 0.85)
    assert spilt.n_true == 0  # IoU 100 / 400
    assert segmentation_score(cut, ids, 1, 0.5, 0.85).score == pytest.approx(1.0)


def test_the_scorer_cuts_its_masks_above_the_table(tmp_path):

    from maskrg.checkpoint import load_checkpoint, save_checkpoint
    from maskrg.masks import MaskRule
    from maskrg.scorer import Scorer
    from tests.conftest import untrained_maskrg_checkpoint

    path = untrained_maskrg_checkpoint(tmp_path / "m.pt")
    state = load_checkpoint(path)  # give the checkpoint a table: 0.75 m below the camera
    state["preprocessing"] = {**state["preprocessing"], "table_depth_m": 0.75}
    save_checkpoint(path, state)
    depth = np.full((64, 64), 0.75, np.float32)
    depth[10:30, 10:30] = 0.70
    uncut = MaskRule(min_height_m=0.0)
    raw = Scorer(path, 0.0, 0.85, precision="fp32", mask_rule=uncut).predict(depth)
    cut = Scorer(path, 0.0, 0.85, precision="fp32").predict(depth)  # the default cut
    above = np.zeros((64, 64), bool)
    above[10:30, 10:30] = True
    assert len(raw) > 0 and raw.masks[:, ~above].any()  # the untrained masks spill everywhere
    np.testing.assert_array_equal(cut.masks, raw.masks & above)


def test_the_cut_needs_a_table_and_the_scorers_camera():
    from types import SimpleNamespace

    from maskrg.data import Preprocessing
    from maskrg.masks import MaskRule
    from pushdqn.config import PushDQNConfig
    from pushdqn.errors import PushDQNError
    from pushdqn.eval_config import PushDQNEvalConfig
    from pushdqn.scoring import check_scorer_camera

    rule = MaskRule(min_height_m=0.0005)
    assert rule.for_checkpoint(Preprocessing(0.45, 0.8, table_depth_m=0.75)) == rule
    assert rule.for_checkpoint(Preprocessing(0.45, 0.8)).min_height_m == 0.0  # no table: no cut
    for make in (PushDQNConfig, PushDQNEvalConfig):
        with pytest.raises(ValueError, match="scorer_foreground_min_height_m 0.5: use metres"):
            make(scorer_foreground_min_height_m=0.5)  # millimetres read as metres
    scorer = SimpleNamespace(preprocessing=SimpleNamespace(table_depth_m=0.75), mask_rule=rule)
    check_scorer_camera(scorer, 0.75)
    with pytest.raises(PushDQNError, match="datagen.camera_height_m=0.75"):
        check_scorer_camera(scorer, 0.80)  # a cut 5 cm off would remove every thin part
    uncut = MaskRule(min_height_m=0.0)
    check_scorer_camera(SimpleNamespace(**{**vars(scorer), "mask_rule": uncut}), 0.8)
