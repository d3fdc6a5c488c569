"""The committed benchmark heaps: their frozen meshes, reloading, and what a geometry drift does.

The heaps load from frozen copies of their object sets' meshes (data/benchmark/objects), so a
geometry library that tessellates differently cannot change the benchmark; a drift of the
procedural sets themselves is caught here, naming the shapes.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from datagen import object_sets, objects, shapes
from datagen.errors import ObjectSetError
from datagen.frozen import GEOMETRY_DISTRIBUTIONS, freeze_set, frozen_drift
from datagen.generate import HeapWorker
from datagen.objects_config import ObjectsConfig
from pipelines import cache
from pushdqn.heaps import HeapError, frozen_set_name, load_heap
from tests.conftest import BENCHMARK_OBJECTS, tiny_datagen_config

BENCHMARK = BENCHMARK_OBJECTS.parent


def _heap_files() -> list[Path]:
    return sorted(BENCHMARK.glob("**/task*/heap_*.json"))


def _frozen_sets() -> list[object_sets.ObjectSet]:
    return [
        object_sets.load_set(manifest.parent.name, BENCHMARK_OBJECTS)
        for manifest in sorted(BENCHMARK_OBJECTS.glob(f"*/{object_sets.MANIFEST}"))
    ]


def test_there_are_ten_heaps_per_task_with_the_papers_counts():
    for task, n_objects, n_types in ((1, 28, 15), (2, 30, 8)):
        files = sorted((BENCHMARK / f"task{task}").glob("heap_*.json"))
        assert len(files) >= 10
        for f in files:
            doc = json.loads(f.read_text())
            assert doc["n_objects"] == n_objects == len(doc["objects"])
            assert len({o["name"] for o in doc["objects"]}) == n_types


def test_every_heap_is_made_of_its_frozen_meshes():
    frozen = {s.name: {spec.name: spec.mesh_sha256 for spec in s.objects} for s in _frozen_sets()}
    assert _heap_files()
    for path in _heap_files():
        doc = json.loads(path.read_text())
        meshes = frozen[frozen_set_name(doc["object_set"])]
        for obj in doc["objects"]:
            assert obj["asset_hash"] == meshes[obj["name"]], f"{path}: {obj['body']}"


def test_the_procedural_sets_still_build_the_frozen_meshes(tmp_path):
    drift = {s.name: frozen_drift(s, tmp_path) for s in _frozen_sets()}
    drift = {name: changed for name, changed in drift.items() if changed}
    if drift:
        installed = cache.package_versions(GEOMETRY_DISTRIBUTIONS)
        made_with = json.loads(
            (BENCHMARK_OBJECTS / next(iter(drift)) / "manifest.json").read_text()
        )
        pytest.fail(
            f"the installed geometry libraries {installed} no longer build these shapes as the "
            f"benchmark's frozen copies (made with {made_with['frozen_with']}): {drift}. The "
            "benchmark still loads its frozen copies, but datasets and training heaps of these "
            "sets now differ from them. Install the lock (`make install`), or if the upgrade is "
            "deliberate, remake the heaps and their frozen meshes with "
            "`python scripts/make_benchmark_heaps.py --freeze` and say so in the README."
        )


def test_a_changed_shape_is_named_and_the_heaps_still_load(monkeypatch, tmp_path, worker):
    # What a geometry library upgrade does to the procedural cylinders, simulated (on top of
    # whatever the installed libraries already changed, which the test above reports).
    frozen = object_sets.load_set("benchmark-blocks", BENCHMARK_OBJECTS)
    before = {d.split()[0] for d in frozen_drift(frozen, tmp_path)}
    real = shapes.build_shape

    def retessellated(set_name, shape):
        mesh = real(set_name, shape)
        if shape.startswith("cylinder"):
            mesh.vertices = mesh.vertices * 1.0001
        return mesh

    monkeypatch.setattr(shapes, "build_shape", retessellated)
    drift = {d.split()[0] for d in frozen_drift(frozen, tmp_path)}
    assert drift == before | {"cylinder_short", "cylinder_tall"}
    load_heap(BENCHMARK / "task2" / "heap_00.json", worker.scene)  # the frozen copies: unchanged


def test_freezing_keeps_every_mesh_exactly(tmp_path):
    builtin = object_sets.load_set("blocks", tmp_path)
    freeze_set(builtin, tmp_path / "frozen", "frozen-blocks", {"manifold3d": "x"})
    frozen = object_sets.load_set("frozen-blocks", tmp_path / "frozen")
    assert [s.name for s in frozen.objects] == [s.name for s in builtin.objects]
    manifest = json.loads(
        (tmp_path / "frozen" / "frozen-blocks" / object_sets.MANIFEST).read_text()
    )
    assert manifest["frozen_from"] == "blocks" and manifest["frozen_with"] == {"manifold3d": "x"}
    for a, b in zip(builtin.objects, frozen.objects, strict=True):
        ma, mb = object_sets.load_mesh(builtin, a), object_sets.load_mesh(frozen, b)
        assert np.array_equal(ma.vertices, mb.vertices) and np.array_equal(ma.faces, mb.faces)
        assert object_sets.mesh_hash(mb) == b.mesh_sha256 == object_sets.mesh_hash(ma)
        assert b.density_kg_m3 == a.density_kg_m3 and b.max_instances == a.max_instances
    # Its files are fingerprint inputs of the `objects` stage, like any imported set's.
    cfg = ObjectsConfig(set="frozen-blocks", objects_root=str(tmp_path / "frozen"))
    assert set(objects.set_input_hashes(cfg)) == {
        "manifest.json",
        *(s.source for s in frozen.objects),
    }


@pytest.mark.parametrize("bad_name", ["blocks", "a b", "../up"])
def test_a_frozen_set_needs_a_new_plain_name(tmp_path, bad_name):
    builtin = object_sets.load_set("blocks", tmp_path)
    with pytest.raises(ObjectSetError, match="bad frozen set name"):
        freeze_set(builtin, tmp_path / "frozen", bad_name, {})
    assert not (tmp_path / "frozen").exists()


def test_an_edited_frozen_mesh_is_refused(tmp_path):
    shutil.copytree(BENCHMARK_OBJECTS / "benchmark-blocks", tmp_path / "benchmark-blocks")
    frozen = object_sets.load_set("benchmark-blocks", tmp_path)
    cube = next(s for s in frozen.objects if s.name == "cube")
    path = tmp_path / "benchmark-blocks" / cube.source
    with np.load(path) as data:
        vertices, faces = data["vertices"] * 1.01, data["faces"]
    np.savez_compressed(path, vertices=vertices, faces=faces)
    with pytest.raises(ObjectSetError, match="does not hold the geometry its manifest records"):
        object_sets.load_mesh(frozen, cube)
    path.unlink()
    with pytest.raises(ObjectSetError, match="git checkout"):
        object_sets.load_mesh(frozen, cube)


@pytest.fixture(scope="module")
def worker(frozen_blocks_assets):
    w = HeapWorker(frozen_blocks_assets, tiny_datagen_config(image_size=256), seed=0)
    yield w
    w.close()


def test_task2_heaps_reload_to_the_same_depth(worker):
    """A heap posed after another renders as it did the first time: posing leaves nothing of
    the last heap behind, and the file's poses resolve to the same scene either way."""
    paths = sorted((BENCHMARK / "task2").glob("heap_*.json"))[:3]
    first = {}
    for path in paths:
        objects_ = json.loads(path.read_text())["objects"]
        entries = [{**o, "instance_id": k + 1} for k, o in enumerate(objects_)]
        first[path] = worker.pose_scene(entries)
        assert len(np.unique(first[path].instance_ids)) > 20  # most of the 30 blocks are visible
    for path in reversed(paths):
        worker.place(load_heap(path, worker.scene))  # asset hashes match the frozen meshes
        again = worker.capture(rgb=False)
        np.testing.assert_array_equal(again.depth_m, first[path].depth_m)
        np.testing.assert_array_equal(again.instance_ids, first[path].instance_ids)
    # The heaps differ, so a pose that did not change the scene would have been caught.
    a, b = (first[p].depth_m for p in paths[:2])
    assert np.mean(np.abs(a - b) > 1e-3) > 0.1


def test_a_heap_of_other_meshes_is_refused(worker, tmp_path):
    doc = json.loads((BENCHMARK / "task2" / "heap_00.json").read_text())
    doc["objects"][0]["asset_hash"] = "0" * 64
    (tmp_path / "h.json").write_text(json.dumps(doc))
    with pytest.raises(HeapError, match="asset hash"):
        load_heap(tmp_path / "h.json", worker.scene)
