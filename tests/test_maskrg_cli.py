"""`pipelines eval-maskrg` and the Mask-RG stages from the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipelines import cli


def test_eval_of_a_missing_checkpoint_is_an_expected_error(tmp_path, capsys, maskrg_dataset):
    code = cli.main(
        [
            "eval-maskrg",
            "--checkpoint",
            str(tmp_path / "nope.pt"),
            "--dataset",
            str(maskrg_dataset),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: checkpoint") and "pipelines run train-maskrg" in err


def test_eval_of_a_run_folder_instead_of_its_dataset_says_which_to_pass(
    tmp_path, capsys, maskrg_dataset
):
    code = cli.main(
        [
            "eval-maskrg",
            "--checkpoint",
            str(tmp_path / "x.pt"),
            "--dataset",
            str(maskrg_dataset.parent),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert code == 2
    assert "did you mean" in capsys.readouterr().err


def test_default_report_folder_names_the_training_and_datagen_runs():
    out = cli.default_eval_dir(
        Path("data/runs/train-maskrg/abc/checkpoints/best.pt"),
        Path("data/runs/datagen/def/dataset"),
    )
    assert out == Path("data/eval/abc-best_on_def")


@pytest.mark.slow
def test_smoke_chain_from_empty_runs_writes_the_report(tmp_path):
    sets = ["--set", f"run_root={tmp_path / 'runs'}", "--set", f"cache_root={tmp_path / 'cache'}"]
    assert cli.main(["run", "eval-maskrg", "--preset", "smoke", *sets]) == 0
    (run_dir,) = (tmp_path / "runs" / "eval-maskrg").iterdir()
    for name in (
        "report.md",
        "metrics.json",
        "predictions.json",
        "pr_curve.png",
        "recall_by_type.png",
    ):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "overlays").glob("worst_*.png"))
