"""How a scene's masks are made from mask probabilities (maskrg.masks): the threshold, the
disjoint rule that gives each contested pixel to one detection (score times probability), its
settings in every config that scores scenes, and that none of it is part of training."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maskrg.masks import DISJOINT_MIN_SCORE, MaskRule, binarise

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "maskrg_masks.py"


def _binarise(probs, scores, probability, disjoint) -> np.ndarray:
    rule = MaskRule(probability, disjoint, 0.0)
    return binarise(torch.tensor(probs), torch.tensor(scores), rule).numpy()


def test_threshold_rule_keeps_overlaps():
    probs = [[[0.9, 0.3]], [[0.6, 0.2]]]  # 2 detections, 1 x 2 image
    masks = _binarise(probs, [0.9, 0.8], 0.25, False)
    assert masks.tolist() == [[[True, True]], [[True, False]]]


def test_disjoint_rule_gives_a_contested_pixel_to_the_higher_score_times_probability():
    # pixel 0: 0.9 * 0.6 = 0.54 against 0.8 * 0.9 = 0.72 -> detection 1; pixel 1: only detection 0
    probs = [[[0.6, 0.7]], [[0.9, 0.1]]]
    masks = _binarise(probs, [0.9, 0.8], 0.5, True)
    assert masks.tolist() == [[[False, True]], [[True, False]]]


def test_detections_below_the_compete_score_neither_take_nor_lose_pixels():
    probs = [[[0.6, 0.6]], [[0.9, 0.2]], [[0.99, 0.99]]]
    scores = [0.9, 0.8, 0.3]  # sorted; detection 2 is below 0.5: it keeps its mask as it is
    assert scores[2] < DISJOINT_MIN_SCORE <= scores[1]
    masks = _binarise(probs, scores, 0.5, True)
    assert masks[2].all()
    assert masks[0].tolist() == [[False, True]] and masks[1].tolist() == [[True, False]]


def test_disjoint_masks_partition_the_union_and_match_the_argmax():
    rng = np.random.default_rng(0)
    probs = rng.random((6, 40, 40)).astype(np.float32)
    scores = np.sort(rng.uniform(0.55, 1.0, 6))[::-1].astype(np.float32)
    overlapping = _binarise(probs, scores, 0.25, False)
    disjoint = _binarise(probs, scores, 0.25, True)
    assert (disjoint.sum(0) <= 1).all()  # no pixel in two masks
    np.testing.assert_array_equal(disjoint.any(0), overlapping.any(0))  # and none lost
    claim = np.where(overlapping, probs * scores[:, None, None], -1.0)
    winner = claim.argmax(0)
    for k in range(6):
        np.testing.assert_array_equal(disjoint[k], overlapping[k] & (winner == k))


def test_bad_settings_name_the_key():
    from maskrg.eval_config import MaskRGEvalConfig
    from pushdqn.config import PushDQNConfig
    from pushdqn.eval_config import PushDQNEvalConfig

    with pytest.raises(ValueError, match="mask_probability 1.5: a mask probability threshold"):
        MaskRGEvalConfig(mask_probability=1.5)
    for make in (PushDQNConfig, PushDQNEvalConfig):
        with pytest.raises(ValueError, match="scorer_mask_probability 0.0: a mask probability"):
            make(scorer_mask_probability=0.0)


def test_every_config_that_scores_scenes_makes_the_same_masks_by_default():
    from maskrg.eval_config import MaskRGEvalConfig
    from pushdqn.config import PushDQNConfig
    from pushdqn.eval_config import PushDQNEvalConfig

    rules = {
        MaskRGEvalConfig().mask_rule,
        PushDQNConfig().scorer_mask_rule,
        PushDQNEvalConfig().scorer_mask_rule,
    }
    assert rules == {MaskRule()}
    set_apart = PushDQNEvalConfig(scorer_mask_probability=0.5, scorer_disjoint_masks=False)
    assert set_apart.scorer_mask_rule == MaskRule(0.5, False)


def test_the_rule_is_not_part_of_training():
    # Tuning how masks are made changes no weight, so it must not change train-maskrg's
    # fingerprint (which covers the modules its entry imports) and retrain the model.
    from pipelines.code import entry_closure

    closure = entry_closure("maskrg.stage:run_train")
    assert "maskrg.inference" in closure  # the check sees the training's own imports
    assert not {"maskrg.masks", "maskrg.eval_config", "maskrg.scorer"} & set(closure)


def test_the_benchmark_parses_rules():
    saved = list(sys.path)  # the script drops its own folder from sys.path on import
    spec = importlib.util.spec_from_file_location("maskrg_masks_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path[:] = saved
    rule = module.parse_rule("0.25:disjoint")
    assert (rule.probability, rule.disjoint) == (0.25, True)
    assert module.rule_name(module.parse_rule("0.5")) == "0.5"
    with pytest.raises(SystemExit, match="THRESHOLD:disjoint"):
        module.parse_rule("0.5:argmax")
