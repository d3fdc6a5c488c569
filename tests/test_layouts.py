"""Singulated layouts (the `layouts` stage): objects resting apart on the table, all in view,
reproducible from their seed, and written as a dataset folder that validates."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from datagen import writer
from datagen.errors import SimulationError
from datagen.layouts import LayoutWorker, grid_capacity, grid_positions, objects_touching
from datagen.layouts_config import LayoutsConfig
from datagen.layouts_stage import generation_settings
from datagen.stage import RUN_PLACE_KEYS
from tests.conftest import maskrg_dataset_overrides, tiny_datagen_config


@pytest.mark.parametrize("seed", range(5))
def test_grid_positions_keep_bounding_circles_apart_and_inside(seed):
    rng = np.random.default_rng(seed)
    radii = rng.uniform(0.01, 0.04, size=20)
    gap, side = 0.01, 0.448
    xy = grid_positions(radii, side, gap, rng)
    distance = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    allowed = radii[:, None] + radii[None] + gap
    off_diagonal = ~np.eye(len(radii), dtype=bool)
    assert np.all(distance[off_diagonal] >= allowed[off_diagonal] - 1e-12)
    assert np.all(np.abs(xy) + radii[:, None] <= side / 2 + 1e-12)


def test_too_many_objects_for_the_grid_is_a_clear_error():
    assert grid_capacity(0.05, 0.448, 0.01) == 16  # 11 cm cells: 4 per row
    with pytest.raises(SimulationError, match="do not fit"):
        grid_positions([0.05] * 17, 0.448, 0.01, np.random.default_rng(0))


@pytest.fixture(scope="module")
def layout_worker(blocks_assets):
    worker = LayoutWorker(blocks_assets, tiny_datagen_config(image_size=128), seed=0)
    worker.layouts = LayoutsConfig(count=3)
    worker.plan(seed=0, heaps=3)
    yield worker
    worker.close()


def test_a_heap_too_large_for_one_layout_is_dealt_over_several(blocks_assets):
    # 20 blocks per heap, with gaps wide enough that a layout holds 9 at most.
    cfg = tiny_datagen_config(min_objects=20, max_objects=20)
    worker = LayoutWorker(blocks_assets, cfg, seed=0)
    try:
        worker.layouts = LayoutsConfig(count=2, gap_m=0.1)
        cap = worker.capacity()
        planned = worker.plan(seed=0, heaps=2)
        assert 0 < cap < 20 and len(planned) == 2 * -(-20 // cap)
        for heap in (0, 1):
            parts = [p for p in planned if p.heap == heap]
            together = [i for p in parts for i in p.instances]
            assert sorted(together) == sorted(set(together)) and len(together) == 20
            assert all(len(p.instances) <= cap and p.heap_objects == 20 for p in parts)
        assert worker.plan(seed=0, heaps=2) == planned  # from the seed alone
    finally:
        worker.close()


def test_a_layout_rests_apart_in_view_and_every_object_is_seen_whole(layout_worker):
    worker = layout_worker
    heap = worker.random_heap(seed=0, index=0)
    assert heap.result.ok and not objects_touching(worker)
    n = len(worker.active)
    assert worker.cfg.min_objects <= n <= worker.cfg.max_objects
    half = worker.cfg.workspace_size_m / 2
    xy = np.array([worker.data.xpos[worker.scene.instances[i].body_id, :2] for i in worker.active])
    assert np.all(np.abs(xy) < half)
    assert float(np.abs(worker.data.qvel).max()) < 0.05  # at rest
    frame = worker.capture(rgb=False)
    assert set(np.unique(frame.instance_ids)) == set(range(n + 1))  # each one visible


def test_a_layout_is_reproducible_from_its_seed(layout_worker):
    layout_worker.random_heap(seed=0, index=1)
    first = np.array([p["position_m"] for p in layout_worker.poses()])
    layout_worker.random_heap(seed=0, index=2)
    layout_worker.random_heap(seed=0, index=1)
    again = np.array([p["position_m"] for p in layout_worker.poses()])
    np.testing.assert_array_equal(first, again)


def test_the_layouts_stage_writes_a_valid_dataset_with_every_layout_in_test(tmp_path):
    from pipelines import config as config_mod
    from pipelines import runner
    from pipelines.stages import STAGES

    overrides = [*maskrg_dataset_overrides(tmp_path), "layouts.count=3"]
    cfg = config_mod.load_config("smoke", overrides=overrides)
    plan = runner.run_stage(STAGES, cfg, "layouts", echo=lambda _: None)
    dataset = plan[-1].run_dir / writer.DATASET_DIR
    report = writer.validate_dataset(dataset)
    assert report.ok, report.summary()
    heaps = json.loads((dataset / "layout_heaps.json").read_text())
    assert heaps["heaps"] == 3 and {e["heap"] for e in heaps["layouts"]} == {0, 1, 2}
    assert report.counts["test"]["images"] == len(heaps["layouts"]) >= 3
    assert report.counts["train"]["images"] == report.counts["val"]["images"] == 0
    meta = json.loads((dataset / "dataset.json").read_text())
    assert meta["layouts"]["count"] == 3 and meta["config"]["split_fractions"] == [0.0, 0.0, 1.0]
    # A second run finds the finished run and makes nothing.
    again = runner.run_stage(STAGES, cfg, "layouts", echo=lambda _: None)
    assert again[-1].run_dir == plan[-1].run_dir and again[-1].state == "complete"


def test_where_scenes_are_made_does_not_name_them_but_what_they_show_does(tmp_path):
    from pushdqn.eval_ceiling import layouts_key

    heap = tmp_path / "heap.json"
    heap.write_text("{}")
    cfg = tiny_datagen_config(image_size=128)
    elsewhere = dataclasses.replace(cfg, workers=7, executor="ray", ray_address="ray://head:10001")
    larger = dataclasses.replace(cfg, image_size=256)
    settings = generation_settings(cfg)
    assert not settings.keys() & set(RUN_PLACE_KEYS)
    assert settings["split_fractions"] == list(cfg.split_fractions)  # plain JSON values
    assert generation_settings(elsewhere) == settings != generation_settings(larger)

    def key(datagen):
        return layouts_key([heap], tmp_path / "objects-run", datagen, LayoutsConfig(count=3))

    assert key(elsewhere) == key(cfg) != key(larger)
