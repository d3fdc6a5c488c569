"""Data-parallel Mask-RG training (maskrg.processes, torch DDP over gloo on CPU): the same ROI
samples whatever the process, the single-process losses on two processes, rank 0 alone writes,
and a stopped or SIGKILLed two-process run resumes to the uninterrupted losses."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from maskrg import train as train_mod
from maskrg.checkpoint import load_checkpoint
from maskrg.config import MaskRGConfig
from maskrg.sampling import KeyedSampler
from tests.test_maskrg_train import (
    LOG,
    TINY,
    TINY_OVERRIDES,
    _losses,
    assert_same_losses,
    kill_and_resume_stage,
)

# fp32: bf16 rounds a batch of one and a batch of two differently.
SINGLE = replace(TINY, precision="fp32")
TWO = replace(SINGLE, processes=2)


def test_keyed_sampling_depends_on_the_image_not_its_place_in_the_batch():
    sampler = KeyedSampler(batch_size_per_image=8, positive_fraction=0.25, seed=0, stream=1)
    a = torch.tensor([1, 0, 0, 1, 1, 1, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0])
    b = torch.tensor([0] * 10 + [1])
    sampler.keys = [(0, 7), (0, 9)]
    (pos_a, pos_b), (neg_a, neg_b) = sampler([a, b])
    sampler.keys = [(0, 9), (0, 7)]
    (pos_b2, pos_a2), (neg_b2, neg_a2) = sampler([b, a])
    assert torch.equal(pos_a, pos_a2) and torch.equal(neg_a, neg_a2)
    assert torch.equal(pos_b, pos_b2) and torch.equal(neg_b, neg_b2)
    # torchvision's counts: 2 of a's 5 positives (8 * 0.25), 6 negatives; b has only 1 positive.
    assert int(pos_a.sum()) == 2 and int(neg_a.sum()) == 6 and int(pos_b.sum()) == 1
    assert bool((a[pos_a.bool()] >= 1).all()) and bool((a[neg_a.bool()] == 0).all())
    assert not bool((pos_a.bool() & neg_a.bool()).any())
    sampler.keys = [(1, 7), (1, 9)]  # another epoch draws again (6 of 10: 210 possible sets)
    assert not torch.equal(sampler([a, b])[1][0], neg_a)


def test_keyed_sampling_needs_the_batch_keys():
    sampler = KeyedSampler(8, 0.25, seed=0, stream=1)
    with pytest.raises(RuntimeError, match="set keys"):
        sampler([torch.zeros(4, dtype=torch.int64)])


def test_processes_must_divide_the_batch():
    with pytest.raises(ValueError, match="divide batch_size"):
        MaskRGConfig(batch_size=3, processes=2)


@pytest.fixture(scope="module")
def single(maskrg_dataset, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("single")
    train_mod.train(maskrg_dataset, run_dir, SINGLE, seed=0, log=LOG)
    return run_dir


@pytest.fixture(scope="module")
def two(maskrg_dataset, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("two")
    result = train_mod.train(maskrg_dataset, run_dir, TWO, seed=0, log=LOG)
    assert result.iterations == 8
    return run_dir


def test_two_processes_train_with_the_losses_of_one(single, two):
    one, dp = _losses(single), _losses(two)
    assert [r["iteration"] for r in dp] == list(range(1, 9))  # rank 0 alone writes the log
    first = one[0]
    for key in ("loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg"):
        # Every image samples as many anchors and ROIs: the mean over ranks is the batch mean.
        assert dp[0][key] == pytest.approx(first[key], rel=1e-4), key
    # The mask loss averages over positive ROIs, whose count differs between images: the mean
    # of two per-image means is near, not equal to, their pooled mean.
    assert dp[0]["loss_mask"] == pytest.approx(first["loss_mask"], rel=2e-2)
    for a, b in zip(dp[:3], one[:3], strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=2e-2), a["iteration"]


def test_rank_zero_alone_writes_checkpoints_and_the_others_log_to_a_file(two):
    assert (two / "rank1.log").is_file()
    state = load_checkpoint(two / "checkpoints" / "last.pt")
    assert state["iteration"] == 8 and state["config"]["processes"] == 2
    assert not any(k.startswith("module.") for k in state["model"])  # the bare network
    assert len((two / "val_log.jsonl").read_text().splitlines()) == 2  # after each epoch


def test_a_stopped_two_process_run_resumes_with_the_uninterrupted_losses(
    maskrg_dataset, two, tmp_path
):
    train_mod.train(maskrg_dataset, tmp_path, TWO, seed=0, log=LOG, stop_after_iters=3)
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == 3
    result = train_mod.train(maskrg_dataset, tmp_path, TWO, seed=0, log=LOG)
    assert result.iterations == 8
    assert_same_losses(tmp_path, two, iterations=8)


def test_a_killed_two_process_stage_resumes_with_the_uninterrupted_losses(
    maskrg_dataset, two, tmp_path
):
    overrides = TINY_OVERRIDES + ["maskrg.precision=fp32", "maskrg.processes=2"]
    kill_and_resume_stage(maskrg_dataset, overrides, tmp_path, two)
