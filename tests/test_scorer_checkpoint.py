"""A Mask-RG trained elsewhere: `pushdqn.scorer_checkpoint` (Push-DQN's scorer) and
`maskrg_eval.checkpoint_file` (the report's model) replace the config's train-maskrg run in the
stage graph, and the checkpoint's content is fingerprinted."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipelines.config import load_config
from pipelines.errors import StageError
from pipelines.runner import plan_stage
from pipelines.stages import STAGES
from pushdqn.scoring import scorer_checkpoint


def _plan(tmp_path: Path, stage: str, *overrides: str) -> dict:
    cfg = load_config("smoke", overrides=[f"run_root={tmp_path / 'runs'}", *overrides])
    return {p.name: p for p in plan_stage(STAGES, cfg, stage)}


@pytest.mark.parametrize("stage", ["train-pushdqn", "eval-pushdqn"])
def test_a_named_checkpoint_replaces_the_scorer_stages_and_its_bytes_are_fingerprinted(
    tmp_path, stage
):
    own = _plan(tmp_path, stage)
    assert {"datagen", "train-maskrg"} <= set(own)  # by default the config trains its scorer
    checkpoint = tmp_path / "elsewhere.pt"
    checkpoint.write_bytes(b"weights v1")
    named = _plan(tmp_path, stage, f"pushdqn.scorer_checkpoint={checkpoint}")
    assert "train-maskrg" not in named and "datagen" not in named
    assert "train-maskrg" not in named[stage].upstream
    checkpoint.write_bytes(b"weights v2")  # retrained in place: another run
    again = _plan(tmp_path, stage, f"pushdqn.scorer_checkpoint={checkpoint}")
    assert again[stage].fingerprint != named[stage].fingerprint
    assert again[stage].fingerprint != own[stage].fingerprint


def test_a_missing_checkpoint_is_refused_at_planning_naming_the_key(tmp_path):
    with pytest.raises(StageError, match=r"pushdqn\.scorer_checkpoint: no file at .*missing\.pt"):
        _plan(tmp_path, "train-pushdqn", f"pushdqn.scorer_checkpoint={tmp_path / 'missing.pt'}")


def test_the_stages_score_with_the_named_checkpoint_or_their_upstream_run(tmp_path):
    cfg = load_config("smoke")
    upstream = {"train-maskrg": tmp_path / "run"}
    assert scorer_checkpoint(cfg.pushdqn, upstream) == tmp_path / "run/checkpoints/best.pt"
    named = load_config("smoke", overrides=["pushdqn.scorer_checkpoint=/x/best.pt"])
    assert scorer_checkpoint(named.pushdqn, {}) == Path("/x/best.pt")


def test_eval_maskrg_evaluates_a_named_checkpoint_without_training_one(tmp_path):
    own = _plan(tmp_path, "eval-maskrg")
    assert "train-maskrg" in own["eval-maskrg"].upstream
    checkpoint = tmp_path / "cluster.pt"
    checkpoint.write_bytes(b"weights v1")
    named = _plan(tmp_path, "eval-maskrg", f"maskrg_eval.checkpoint_file={checkpoint}")
    assert "train-maskrg" not in named  # the dataset and layouts are still this config's
    assert {"datagen", "layouts"} <= set(named["eval-maskrg"].upstream)
    checkpoint.write_bytes(b"weights v2")
    again = _plan(tmp_path, "eval-maskrg", f"maskrg_eval.checkpoint_file={checkpoint}")
    assert again["eval-maskrg"].fingerprint != named["eval-maskrg"].fingerprint
    with pytest.raises(StageError, match=r"maskrg_eval\.checkpoint_file: no file at"):
        _plan(tmp_path, "eval-maskrg", f"maskrg_eval.checkpoint_file={tmp_path / 'no.pt'}")
