"""Shared fixtures: the decomposed `blocks` set and its frozen benchmark copy (cheap: ~1 s of coacd
each) and tiny datagen configs."""

from __future__ import annotations

from pathlib import Path

import pytest

import datagen  # noqa: F401  (chooses the GL backend before anything imports mujoco)
from common.gl_and_torch import import_triton_before_gl
from datagen import object_sets, objects
from datagen.config import DatagenConfig
from datagen.objects_config import ObjectsConfig

# The session renders and runs torch in one process (see common/gl_and_torch.py).
import_triton_before_gl()


@pytest.fixture(scope="session")
def blocks_run(tmp_path_factory) -> Path:
    """An objects-stage output folder for the built-in `blocks` set."""
    root = tmp_path_factory.mktemp("blocks")
    cfg = ObjectsConfig(set="blocks")
    obj_set = object_sets.load_set("blocks", root / "objects")
    objects.decompose_set(
        obj_set,
        objects.DecompositionParams.from_config(cfg),
        root / "cache",
        root / "run",
        workers=1,
    )
    return root / "run"


@pytest.fixture(scope="session")
def blocks_assets(blocks_run):
    return objects.load_assets(blocks_run)


BENCHMARK_OBJECTS = Path(__file__).resolve().parents[1] / "data" / "benchmark" / "objects"


@pytest.fixture(scope="session")
def frozen_blocks_run(tmp_path_factory) -> Path:
    """An objects-stage output folder for the frozen `blocks` meshes the benchmark heaps load
    from (data/benchmark/objects/benchmark-blocks): the geometry the heaps were made with,
    whatever the installed geometry libraries build today."""
    root = tmp_path_factory.mktemp("frozen_blocks")
    obj_set = object_sets.load_set("benchmark-blocks", BENCHMARK_OBJECTS)
    params = objects.DecompositionParams.from_config(ObjectsConfig())
    objects.decompose_set(obj_set, params, root / "cache", root / "run", workers=1)
    return root / "run"


@pytest.fixture(scope="session")
def frozen_blocks_assets(frozen_blocks_run):
    return objects.load_assets(frozen_blocks_run)


def tiny_datagen_config(**changes) -> DatagenConfig:
    """A datagen config small enough for tests: 96x96 images, 5-7 blocks per scene."""
    base = dict(
        scenes=6,
        objects="blocks",
        image_size=96,
        min_objects=5,
        max_objects=7,
        shard_size=2,
        workers=1,
    )
    base.update(changes)
    return DatagenConfig(**base)


def tiny_env(assets, score_fn, image_size: int, **env_config):
    """A push environment over `assets` on a tiny_datagen_config camera of `image_size`, scored
    by `score_fn`, with the EnvConfig fields given (4-6 objects unless said otherwise)."""
    from pushdqn.env import EnvConfig, PushEnv

    env_config = {"min_objects": 4, "max_objects": 6, **env_config}
    return PushEnv(
        assets, tiny_datagen_config(image_size=image_size), score_fn, EnvConfig(**env_config)
    )


def maskrg_dataset_overrides(root: Path) -> list[str]:
    """A pipeline config for a small blocks dataset Mask-RG tests train on: 16 scenes of 128^2
    with 5-8 blocks, split 8 / 4 / 4."""
    return [
        f"run_root={root / 'runs'}",
        f"cache_root={root / 'cache'}",
        "datagen.objects=blocks",
        "datagen.scenes=16",
        "datagen.image_size=128",
        "datagen.min_objects=5",
        "datagen.max_objects=8",
        "datagen.shard_size=8",
        "datagen.workers=1",
        "datagen.split_fractions=[0.5, 0.25, 0.25]",
    ]


@pytest.fixture(scope="session")
def maskrg_dataset(tmp_path_factory) -> Path:
    """The `dataset` folder of a completed small datagen run (see maskrg_dataset_overrides)."""
    from pipelines import config as config_mod
    from pipelines import runner
    from pipelines.stages import STAGES

    root = tmp_path_factory.mktemp("maskrg_data")
    cfg = config_mod.load_config("smoke", overrides=maskrg_dataset_overrides(root))
    plan = runner.run_stage(STAGES, cfg, "datagen", echo=lambda _: None)
    return plan[-1].run_dir / "dataset"


def untrained_maskrg_checkpoint(path: Path) -> Path:
    """A Mask-RG checkpoint of an untrained R18 at 64 x 64 (50 proposals, one mask-head layer)."""
    from dataclasses import replace

    from maskrg.checkpoint import model_meta, save_checkpoint
    from maskrg.config import ModelConfig
    from maskrg.data import Preprocessing
    from maskrg.model import build_model

    cfg = replace(
        ModelConfig(),
        backbone="resnet18_fpn",
        rpn_pre_nms_top_n_test=50,
        rpn_post_nms_top_n_test=50,
        mask_head_layers=1,
    )
    model = build_model(cfg, 64)
    save_checkpoint(
        path, {**model_meta(cfg, 64, Preprocessing(0.45, 0.8)), "model": model.state_dict()}
    )
    return path
