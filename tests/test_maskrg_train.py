"""Mask-RG training: finite losses, overfitting a fixed batch, exact resume, non-finite losses,
checkpoints, and the stage through the pipeline runner."""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from maskrg import train as train_mod
from maskrg.checkpoint import load_checkpoint, load_model
from maskrg.config import MaskRGConfig, ModelConfig
from maskrg.data import (
    DepthCocoDataset,
    Preprocessing,
    collate,
    preprocessing_for,
    read_dataset_meta,
)
from maskrg.errors import CheckpointError, TrainingError
from maskrg.model import build_model

LOG = logging.getLogger("test")
# Small enough for a CPU test: R18, few proposals and ROIs, a one-layer mask head.
TINY_MODEL = ModelConfig(
    backbone="resnet18_fpn",
    norm="group",
    anchor_sizes=(8, 16, 32, 64, 128),
    rpn_pre_nms_top_n_train=200,
    rpn_post_nms_top_n_train=200,
    rpn_pre_nms_top_n_test=100,
    rpn_post_nms_top_n_test=100,
    box_batch_size_per_image=32,
    mask_head_layers=1,
)
TINY = MaskRGConfig(
    model=TINY_MODEL,
    epochs=2,
    batch_size=2,
    lr=0.01,
    warmup_iters=2,
    checkpoint_every_iters=3,
    log_every_iters=1,
    loader_workers=0,
    threads=2,
    val_max_images=2,
)


def _losses(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]


def assert_same_losses(resumed_dir: Path, full_dir: Path, iterations: int) -> None:
    """A resumed run's log has every iteration once, with the uninterrupted run's exact losses."""
    resumed, full = _losses(resumed_dir), _losses(full_dir)
    assert [r["iteration"] for r in resumed] == list(range(1, iterations + 1))
    for a, b in zip(resumed, full, strict=True):
        assert a["loss"] == b["loss"], f"iteration {a['iteration']}: {a['loss']} != {b['loss']}"


def test_lr_warms_up_linearly_then_stays_or_decays():
    cfg = replace(TINY, warmup_iters=10)
    assert train_mod.lr_factor(0, cfg, 100) == pytest.approx(1e-3)
    assert train_mod.lr_factor(5, cfg, 100) == pytest.approx(0.5 * 1e-3 + 0.5)
    assert train_mod.lr_factor(10, cfg, 100) == 1.0 == train_mod.lr_factor(99, cfg, 100)
    cosine = replace(cfg, lr_schedule="cosine")
    assert train_mod.lr_factor(55, cosine, 100) == pytest.approx(0.5)
    assert train_mod.lr_factor(100, cosine, 100) == pytest.approx(0.0)


@pytest.fixture(scope="module")
def uninterrupted(maskrg_dataset, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("train_full")
    result = train_mod.train(maskrg_dataset, run_dir, TINY, seed=0, log=LOG)
    assert result.iterations == 8  # 8 training images, batch 2, 2 epochs
    return run_dir


def test_training_writes_finite_losses_checkpoints_logs_and_curves(uninterrupted, maskrg_dataset):
    records = _losses(uninterrupted)
    assert [r["iteration"] for r in records] == list(range(1, 9))
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in records)
    assert {"loss_mask", "loss_classifier", "loss_objectness", "lr"} <= set(records[0])
    val = [json.loads(line) for line in (uninterrupted / "val_log.jsonl").read_text().splitlines()]
    assert [v["epoch"] for v in val] == [0, 1]
    assert {"AP", "AR100"} <= set(val[0]["segm"]) and "AP" in val[0]["bbox"]
    assert (uninterrupted / "curves.png").stat().st_size > 0
    state = load_checkpoint(uninterrupted / "checkpoints" / "last.pt")
    assert state["iteration"] == 8 and state["epoch"] == 2
    assert {"model", "optimizer", "scheduler", "rng", "preprocessing", "config", "best"} <= set(
        state
    )
    assert state["preprocessing"] == _expected_preprocessing(maskrg_dataset).to_dict()


def _expected_preprocessing(dataset_dir: Path) -> Preprocessing:
    """The config's depth encoding with the dataset's camera (height and pixel footprint)."""
    camera = read_dataset_meta(dataset_dir)["camera"]
    prep = preprocessing_for("depth", TINY.depth_near_m, TINY.depth_far_m, 0.1, camera)
    assert prep.table_depth_m == camera["height_m"] > 0
    return prep


def test_a_checkpoint_loads_as_a_frozen_model_with_its_preprocessing(uninterrupted, maskrg_dataset):
    model, prep, meta = load_model(uninterrupted / "checkpoints" / "best.pt")
    assert not model.training and not any(p.requires_grad for p in model.parameters())
    assert prep == _expected_preprocessing(maskrg_dataset)
    # best.pt is the validation with the highest segm AP (the first of equals).
    val = [json.loads(line) for line in (uninterrupted / "val_log.jsonl").read_text().splitlines()]
    top = max(v["segm"]["AP"] for v in val)
    first_top = next(v for v in val if v["segm"]["AP"] == top)
    assert meta["best"]["value"] == top and meta["best"]["iteration"] == first_top["iteration"]
    assert meta["iteration"] == meta["best"]["iteration"]


def test_stopped_run_resumes_with_the_uninterrupted_losses(maskrg_dataset, uninterrupted, tmp_path):
    # Stop right after the iteration-3 checkpoint (mid-epoch 0), then run again to the end.
    train_mod.train(maskrg_dataset, tmp_path, TINY, seed=0, log=LOG, stop_after_iters=3)
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == 3
    torch.manual_seed(12345)  # whatever the process did since: the checkpoint's RNG wins
    result = train_mod.train(maskrg_dataset, tmp_path, TINY, seed=0, log=LOG)
    assert result.iterations == 8
    assert_same_losses(tmp_path, uninterrupted, iterations=8)


def test_a_run_resumes_only_in_the_precision_it_began_with(maskrg_dataset, tmp_path):
    # 'auto' resolves by the machine (bf16 with AMX, fp32 on an AVX2-only EPYC): a run moved
    # between them must not switch halfway, and its checkpoint must survive the refusal.
    train_mod.train(
        maskrg_dataset,
        tmp_path,
        replace(TINY, precision="fp32"),
        seed=0,
        log=LOG,
        stop_after_iters=3,
    )
    last = tmp_path / "checkpoints" / "last.pt"
    assert load_checkpoint(last)["precision"] == "fp32"
    before = last.read_bytes()
    with pytest.raises(TrainingError, match=r"began in fp32.*pipelines run train-maskrg --force"):
        train_mod.train(maskrg_dataset, tmp_path, replace(TINY, precision="bf16"), seed=0, log=LOG)
    assert last.read_bytes() == before


def test_log_lines_after_the_checkpoint_are_dropped_on_resume(maskrg_dataset, tmp_path):
    train_mod.train(maskrg_dataset, tmp_path, TINY, seed=0, log=LOG, stop_after_iters=3)
    # A kill between checkpoints leaves log lines the resumed run will write again.
    with (tmp_path / "train_log.jsonl").open("a") as f:
        f.write(json.dumps({"iteration": 4, "loss": 123.0}) + "\n")
    train_mod.train(maskrg_dataset, tmp_path, TINY, seed=0, log=LOG, stop_after_iters=4)
    records = _losses(tmp_path)
    assert [r["iteration"] for r in records] == [1, 2, 3, 4] and records[-1]["loss"] != 123.0


def test_a_fixed_batch_is_overfitted(maskrg_dataset):
    ds = DepthCocoDataset(maskrg_dataset, "train", Preprocessing(0.45, 0.8))
    images, targets = collate([ds[0], ds[1]])
    torch.manual_seed(0)
    model = build_model(TINY_MODEL, 128)
    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9)
    losses = []
    for _ in range(30):
        loss = sum(model(images, targets).values())
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimizer.step()
        losses.append(float(loss))
    assert sum(losses[-3:]) / 3 < 0.5 * sum(losses[:3]) / 3, losses


def test_non_finite_loss_stops_with_the_loss_dict(maskrg_dataset, tmp_path, monkeypatch):
    real_build = train_mod.build_model

    def poisoned(cfg, size):
        model = real_build(cfg, size)
        forward = model.forward

        def nan_mask_loss(images, targets=None):
            out = forward(images, targets)
            if model.training:
                out["loss_mask"] = out["loss_mask"] * float("nan")
            return out

        model.forward = nan_mask_loss
        return model

    monkeypatch.setattr(train_mod, "build_model", poisoned)
    with pytest.raises(TrainingError, match=r"non-finite loss at iteration 1 .*'loss_mask': nan"):
        train_mod.train(maskrg_dataset, tmp_path, TINY, seed=0, log=LOG)


def test_a_foreign_file_is_not_a_checkpoint(tmp_path):
    torch.save({"weights": 1}, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="not a Mask-RG checkpoint"):
        load_checkpoint(tmp_path / "x.pt")
    (tmp_path / "cut.pt").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")
    with pytest.raises(CheckpointError, match="pipelines run train-maskrg"):
        load_checkpoint(tmp_path / "missing.pt")


# --------------------------------------------------------------------------- through the stage

TINY_OVERRIDES = [
    "maskrg.model.backbone=resnet18_fpn",
    "maskrg.model.norm=group",
    "maskrg.model.anchor_sizes=[8, 16, 32, 64, 128]",
    "maskrg.model.rpn_pre_nms_top_n_train=200",
    "maskrg.model.rpn_post_nms_top_n_train=200",
    "maskrg.model.rpn_pre_nms_top_n_test=100",
    "maskrg.model.rpn_post_nms_top_n_test=100",
    "maskrg.model.box_batch_size_per_image=32",
    "maskrg.model.mask_head_layers=1",
    "maskrg.epochs=2",
    "maskrg.batch_size=2",
    "maskrg.lr=0.01",
    "maskrg.lr_schedule=constant",
    "maskrg.warmup_iters=2",
    "maskrg.checkpoint_every_iters=3",
    "maskrg.log_every_iters=1",
    "maskrg.loader_workers=0",
    "maskrg.threads=2",
    "maskrg.val_max_images=2",
]


def test_tiny_overrides_are_the_tiny_config():
    from pipelines import config as config_mod

    # On top of the smoke preset, which the stage test runs with (its datagen settings).
    assert config_mod.load_config("smoke", overrides=TINY_OVERRIDES).maskrg == TINY


def test_stage_killed_after_a_checkpoint_resumes_exactly_and_then_is_cached(
    maskrg_dataset, uninterrupted, tmp_path
):
    import subprocess

    cmd, env = kill_and_resume_stage(maskrg_dataset, TINY_OVERRIDES, tmp_path, uninterrupted)
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 0 and "skip train-maskrg" in again.stdout + again.stderr


def kill_and_resume_stage(
    maskrg_dataset: Path, overrides: list[str], tmp_path: Path, uninterrupted: Path
) -> tuple[list[str], dict]:
    """Kill the stage after iteration 4 (kill_stage_after_iteration_4), run it again, and check
    that it resumed from the iteration-3 checkpoint to `uninterrupted`'s exact losses. Returns
    the command and its environment."""
    import subprocess

    run_dir, cmd, env = kill_stage_after_iteration_4(maskrg_dataset, overrides, tmp_path)
    assert load_checkpoint(run_dir / "checkpoints" / "last.pt")["iteration"] == 3
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "resuming from" in done.stdout + done.stderr
    assert_same_losses(run_dir, uninterrupted, iterations=8)
    return cmd, env


def kill_stage_after_iteration_4(
    maskrg_dataset: Path, overrides: list[str], tmp_path: Path
) -> tuple[Path, list[str], dict]:
    """`pipelines run train-maskrg` (smoke preset, `overrides`) SIGKILLed with every process it
    started once iteration 4 is logged: the iteration-3 checkpoint is on disk, 4 is not saved.
    Returns (its run folder, the command, its environment)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import maskrg_dataset_overrides

    root = maskrg_dataset.parents[3]  # <root>/runs/datagen/<fp>/dataset
    sets = [a for o in maskrg_dataset_overrides(root) + overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "pipelines.cli", "run", "train-maskrg", "--preset", "smoke", *sets]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    out = (tmp_path / "first.log").open("w")  # a file, not a pipe nobody reads while it runs
    proc = subprocess.Popen(
        cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    run_dirs = root / "runs" / "train-maskrg"
    before = set(run_dirs.glob("*")) if run_dirs.is_dir() else set()
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        logs = [p / "train_log.jsonl" for p in set(run_dirs.glob("*")) - before]
        if any(log.is_file() and len(log.read_text().splitlines()) >= 4 for log in logs):
            break
        time.sleep(0.05)
    assert proc.poll() is None, (tmp_path / "first.log").read_text()
    os.killpg(proc.pid, signal.SIGKILL)  # the stage and, when data-parallel, its other ranks
    proc.wait()
    (run_dir,) = [p for p in set(run_dirs.iterdir()) - before if p.is_dir()]
    return run_dir, cmd, env


def test_a_one_pixel_object_gives_a_finite_box_loss_under_bf16():
    # A 1-pixel ground truth at (403, 403) of a 512 image, resized to 256: its box is
    # [201.5, 202], which bf16 (spacing 1 there) rounds to zero height. With box coding in bf16
    # that gave an infinite log-ratio target and a NaN box loss (seen in the cpu preset).
    masks = torch.zeros(2, 512, 512, dtype=torch.uint8)
    masks[0, 403, 403] = 1
    masks[1, 100:160, 200:290] = 1
    target = {
        "boxes": torch.tensor([[403.0, 403.0, 404.0, 404.0], [200.0, 100.0, 290.0, 160.0]]),
        "labels": torch.ones(2, dtype=torch.int64),
        "masks": masks,
    }
    torch.manual_seed(0)
    model = build_model(replace(TINY_MODEL, image_size=256), 512)
    model.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        losses = model([torch.zeros(3, 512, 512)], [target])
    assert all(torch.isfinite(v).item() for v in losses.values()), losses


def test_native_crops_with_height_slopes_train_and_score_whole_images(maskrg_dataset, tmp_path):
    # 64x64 crops of the 128x128 scenes at native scale, the height-and-slopes input and a
    # float32 first convolution: training runs, and the model predicts on whole images.
    model_cfg = replace(TINY_MODEL, image_size=0, first_conv_fp32=True)
    cfg = replace(
        TINY,
        model=model_cfg,
        epochs=1,
        max_train_images=4,
        input_encoding="height_slopes",
        train_crop_px=64,
        precision="bf16",
    )
    train_mod.train(maskrg_dataset, tmp_path, cfg, seed=0, log=LOG)
    records = _losses(tmp_path)
    assert len(records) == 2 and all(torch.isfinite(torch.tensor(r["loss"])) for r in records)
    model, prep, _ = load_model(tmp_path / "checkpoints" / "last.pt")
    assert prep.encoding == "height_slopes" and prep.pixel_size_m > 0
    dataset = DepthCocoDataset(maskrg_dataset, "test", prep)
    image, _ = dataset[0]
    assert image.shape == (3, 128, 128) and not torch.equal(image[1], image[0])
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        (out,) = model([image])
    assert out["masks"].shape[-2:] == (128, 128)  # whole image, at its own size


def test_crops_need_the_native_scale():
    replace(TINY, train_crop_px=64)  # TINY_MODEL sees native images (image_size 0)
    with pytest.raises(ValueError, match="image_size=0"):
        replace(TINY, model=replace(TINY_MODEL, image_size=256), train_crop_px=64)
