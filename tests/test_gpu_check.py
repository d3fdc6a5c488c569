"""The prepared GPU check runs its steps end to end (at smoke size, on the CPU) and reports them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_check_tiny_runs_every_step_and_reports_its_figures(tmp_path):
    out = tmp_path / "gpu_check.json"
    result = subprocess.run(
        [
            sys.executable,
            "scripts/gpu_check.py",
            "--tiny",
            "--out",
            str(out),
            "--run-root",
            str(tmp_path / "root"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    report = json.loads(out.read_text())
    assert result.returncode == 0 and report["ok"], json.dumps(report["steps"], indent=1)
    steps = report["steps"]
    assert list(steps) == ["objects", "datagen", "train", "eval"]
    assert steps["datagen"]["scenes"] == 40 and steps["datagen"]["scenes_per_hour"] > 0
    assert steps["train"]["iterations"] == 32  # 32 train images, batch 2, 2 epochs
    assert steps["train"]["images_per_s_median"] > 0
    assert 0.0 <= steps["eval"]["segm_AP"] <= 1.0 and steps["eval"]["n_images"] == 4
    assert report["machine"]["cpu_model"] and "available" in report["gpu"]
