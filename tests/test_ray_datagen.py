"""Datagen on Ray (datagen.executor = "ray", a local Ray of 2 CPUs): the dataset is
byte-identical to the local pool's, a killed driver resumes at the unfinished shards, and a
shard's error surfaces with its scene. The kill test comes first: it stops every Ray on the
machine afterwards."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from datagen import writer
from datagen.errors import SimulationError
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES
from tests.test_datagen import _config, _dataset_files, _run_dir, kill_after_first_shard

ray = pytest.importorskip("ray", reason="the ray extra: pip install 'push-to-see[ray]'")


def test_a_killed_ray_driver_resumes_byte_identical(tmp_path):
    _, overrides = _config(tmp_path / "killed", scenes=10, executor="ray", workers=2)
    cfg = config_mod.load_config("smoke", overrides=overrides)
    runner.run_stage(STAGES, cfg, "objects", echo=lambda _: None)
    cmd = [sys.executable, "-m", "pipelines.cli", "run", "datagen", "--preset", "smoke"]
    cmd += [a for o in overrides for a in ("--set", o)]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    shards = runner.plan_stage(STAGES, cfg, "datagen")[-1].run_dir / "shards"
    # Its own session: the kill takes the driver and the local Ray it started.
    kill_after_first_shard(
        cmd, shards, tmp_path / "killed.log", 180.0, env=env, start_new_session=True
    )
    # Whatever of that Ray outlived its driver (Ray may detach its daemons) goes too.
    subprocess.run(
        [str(Path(sys.executable).parent / "ray"), "stop", "--force"],
        check=False,
        capture_output=True,
    )
    planned = runner.plan_stage(STAGES, cfg, "datagen")[-1]
    assert planned.state == "partial"

    resumed = _run_dir(cfg)  # this process: a fresh local Ray
    ray.shutdown()
    lock = json.loads((resumed / "lock.json").read_text())
    assert lock["status"] == "complete" and lock["attempts"] == 2
    assert "resumed 1 time(s)" in (resumed / writer.DATASET_DIR / "README.md").read_text()
    uninterrupted, _ = _config(tmp_path / "whole", scenes=10)
    assert _dataset_files(resumed) == _dataset_files(_run_dir(uninterrupted))
    assert (resumed / writer.DATASET_DIR / "dataset.json").is_file()


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (starting one takes seconds); the stage joins it."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_a_ray_run_is_byte_identical_to_the_local_pool(local_ray, tmp_path):
    local, _ = _config(tmp_path / "local", scenes=8)
    on_ray, _ = _config(tmp_path / "ray", scenes=8, executor="ray", workers=2)
    ray_run = _run_dir(on_ray)
    (timings,) = ray_run.glob("timings_*.json")
    assert json.loads(timings.read_text())["executor"] == "ray"
    assert json.loads(timings.read_text())["workers"] == 2  # Ray actors
    assert _dataset_files(ray_run) == _dataset_files(_run_dir(local))
    # Where it ran is not what it is: the same fingerprint, so the same run folder name.
    assert ray_run.name == _run_dir(local).name


def test_a_shard_error_names_its_scene(local_ray, tmp_path):
    # No resting contact is as shallow as 1 nm: every attempt is rejected.
    cfg, _ = _config(
        tmp_path, scenes=2, executor="ray", max_penetration_m=1e-9, max_scene_attempts=1
    )
    with pytest.raises(SimulationError, match=r"scene [01] failed the stability checks"):
        _run_dir(cfg)
