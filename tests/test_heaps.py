"""The committed benchmark heaps load with our own decomposition and render identically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from datagen.generate import HeapWorker
from pushdqn.heaps import HeapError, load_heap
from tests.conftest import tiny_datagen_config

BENCHMARK = Path(__file__).resolve().parents[1] / "data" / "benchmark"


def test_there_are_ten_heaps_per_task_with_the_papers_counts():
    for task, n_objects, n_types in ((1, 28, 15), (2, 30, 8)):
        files = sorted((BENCHMARK / f"task{task}").glob("heap_*.json"))
        assert len(files) >= 10
        for f in files:
            doc = json.loads(f.read_text())
            assert doc["n_objects"] == n_objects == len(doc["objects"])
            assert len({o["name"] for o in doc["objects"]}) == n_types


@pytest.fixture(scope="module")
def worker(blocks_assets):
    w = HeapWorker(blocks_assets, tiny_datagen_config(image_size=256), seed=0)
    yield w
    w.close()


def test_task2_heaps_reload_to_the_same_depth(worker):
    for path in sorted((BENCHMARK / "task2").glob("heap_*.json"))[:3]:
        objects = json.loads(path.read_text())["objects"]
        load_heap(path, worker.scene)  # asset hashes match our decomposition of `blocks`
        entries = [{**o, "instance_id": k + 1} for k, o in enumerate(objects)]
        first, second = worker.pose_scene(entries), worker.pose_scene(entries)
        assert np.abs(first.depth_m - second.depth_m).max() < 1e-3
        assert len(np.unique(first.instance_ids)) > 20  # most of the 30 blocks are visible


def test_a_heap_of_other_meshes_is_refused(worker, tmp_path):
    doc = json.loads((BENCHMARK / "task2" / "heap_00.json").read_text())
    doc["objects"][0]["asset_hash"] = "0" * 64
    (tmp_path / "h.json").write_text(json.dumps(doc))
    with pytest.raises(HeapError, match="asset hash"):
        load_heap(tmp_path / "h.json", worker.scene)
