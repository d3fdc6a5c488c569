"""The mask rules of benchmarks/maskrg_masks.py: a threshold on the mask probabilities, and the
disjoint rule that gives each contested pixel to one detection (score times probability)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "maskrg_masks.py"


@pytest.fixture(scope="module")
def rule_class():
    saved = list(sys.path)  # the script drops its own folder from sys.path on import
    spec = importlib.util.spec_from_file_location("maskrg_masks_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path[:] = saved
    yield module.Rule
    del sys.modules[spec.name]


def test_parse_reads_threshold_and_mode(rule_class):
    assert rule_class.parse("0.25:disjoint") == rule_class(0.25, True)
    assert rule_class.parse("0.5") == rule_class(0.5, False)
    assert rule_class.parse("0.5").name == "0.5"
    with pytest.raises(SystemExit, match="THRESHOLD:disjoint"):
        rule_class.parse("0.5:argmax")


def test_threshold_rule_keeps_overlaps(rule_class):
    probs = np.array([[[0.9, 0.3]], [[0.6, 0.2]]])  # 2 detections, 1 x 2 image
    masks = rule_class(0.25, False).masks(probs, np.array([0.9, 0.8]), 0.5)
    assert masks.tolist() == [[[True, True]], [[True, False]]]


def test_disjoint_rule_gives_a_contested_pixel_to_the_higher_score_times_probability(rule_class):
    # pixel 0: 0.9 * 0.6 = 0.54 against 0.8 * 0.9 = 0.72 -> detection 1; pixel 1: only detection 0
    probs = np.array([[[0.6, 0.7]], [[0.9, 0.1]]])
    masks = rule_class(0.5, True).masks(probs, np.array([0.9, 0.8]), 0.5)
    assert masks.tolist() == [[[False, True]], [[True, False]]]


def test_detections_below_the_compete_score_neither_take_nor_lose_pixels(rule_class):
    probs = np.array([[[0.6, 0.6]], [[0.99, 0.99]], [[0.9, 0.2]]])
    scores = np.array([0.9, 0.3, 0.8])  # detection 1 is below 0.5: it keeps its mask as it is
    masks = rule_class(0.5, True).masks(probs, scores, 0.5)
    assert masks[1].all()
    assert masks[0].tolist() == [[False, True]] and masks[2].tolist() == [[True, False]]
