"""The dataset card: written by every datagen run, true to the dataset, its code runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

from datagen import card, writer
from pipelines import code, runner
from pipelines.config import load_config
from pipelines.stages import STAGES
from tests.conftest import maskrg_dataset_overrides


def _card(dataset: Path) -> str:
    return (dataset / card.CARD).read_text(encoding="utf-8")


def test_a_datagen_run_writes_a_card_that_matches_its_dataset(maskrg_dataset):
    text = _card(maskrg_dataset)
    meta = json.loads((maskrg_dataset / "dataset.json").read_text())
    stats = json.loads((maskrg_dataset / "stats.json").read_text())
    for split in writer.SPLITS:
        row = f"| {split} | {meta['counts'][split]['images']:,} | "
        assert row + f"{meta['counts'][split]['annotations']:,} |" in text
    for obj in meta["object_set"]["objects"]:
        assert f"| {obj['name']} | `{obj['asset_hash'][:16]}` |" in text
    assert f"depth_scale_m = {meta['depth_scale_m']:g}" in text
    assert f"fx = fy = {meta['camera']['K'][0][0]:.3f}" in text
    assert f"mean {stats['objects_per_scene']['mean']:.2f}" in text
    assert "| `datagen.min_objects` | `5` |" in text  # the run's own settings, not defaults
    assert "built in, generated procedurally" in text and "## Licence" in text
    assert writer.validate_dataset(maskrg_dataset).ok  # the card is not mistaken for data


def test_the_cards_loading_code_runs_on_its_dataset(maskrg_dataset, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", _card(maskrg_dataset), flags=re.S)
    assert len(blocks) == 2
    monkeypatch.chdir(maskrg_dataset)
    coco_ns: dict = {}
    exec(blocks[0], coco_ns)  # pycocotools
    assert coco_ns["depth_m"].shape == (128, 128) and 0.5 < coco_ns["depth_m"].max() < 0.8
    assert len(coco_ns["masks"]) == len(coco_ns["anns"]) > 0
    torch_ns: dict = {}
    exec(blocks[1], torch_ns)  # torchvision
    assert tuple(torch_ns["depth"].shape) == (1, 128, 128)
    assert len(torch_ns["targets"]) == len(coco_ns["anns"])  # the same first image


def test_the_card_is_not_in_the_datagen_fingerprint_and_old_runs_get_one(tmp_path):
    # A better card must never regenerate a dataset: its module is outside the stage's code.
    assert "datagen.card" not in code.entry_closure(STAGES["datagen"].entry)
    cfg = load_config("smoke", overrides=maskrg_dataset_overrides(tmp_path) + ["datagen.scenes=4"])
    run_dir = runner.run_stage(STAGES, cfg, "datagen", echo=lambda _: None)[-1].run_dir
    path = run_dir / writer.DATASET_DIR / card.CARD
    written = path.read_text()
    path.unlink()  # a dataset made before cards existed
    lock_before = (run_dir / "lock.json").read_bytes()
    echoed: list[str] = []
    runner.run_stage(STAGES, cfg, "datagen", echo=echoed.append)
    assert echoed[-1].startswith("skip datagen")  # not regenerated ...
    assert (run_dir / "lock.json").read_bytes() == lock_before
    assert path.read_text() == written  # ... and given its card
    path.write_text("edited by hand")
    runner.run_stage(STAGES, cfg, "datagen", echo=lambda _: None)
    assert path.read_text() == "edited by hand"  # a complete run's card is kept
