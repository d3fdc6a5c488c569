"""Object sets (datagen.object_sets), mesh import and repair (datagen.mesh_import), and cached
convex decomposition (datagen.objects).

coacd only runs on the `blocks` set (about 1 s in all) and on `l_bracket` at a low resolution;
every other decomposition here is a cache hit.
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from datagen import mesh_import, object_sets, objects, objects_stage
from datagen.errors import MeshError, ObjectSetError
from datagen.mesh_repair import repair
from datagen.objects import DecompositionParams
from datagen.objects_config import ObjectsConfig

# The default (config) decomposition parameters: what the `objects` stage uses for the blocks.
BLOCK_PARAMS = DecompositionParams.from_config(ObjectsConfig())
# l_bracket at a low resolution: ~1 s of coacd instead of ~20 s, same hull quality (~1% error).
L_BRACKET_PARAMS = replace(BLOCK_PARAMS, sample_resolution=500, preprocess_resolution=30)

# A hull is re-hulled after coacd, so it must be its own convex hull up to float round-off.
CONVEXITY_RTOL = 1e-9
# Union of the hulls vs the mesh volume. Boxes and the prism come out exact; the round blocks
# lose ~3.8% (a 48-segment circle decimated to max_hull_vertices=32) and the non-convex arch
# ~2.5%; l_bracket ~1%. 5% leaves room for coacd version drift, not for a broken decomposition.
BLOCK_VOLUME_RTOL = 0.05
L_BRACKET_VOLUME_RTOL = 0.05
# Mass is density * volume computed from the same mesh: only round-off may differ.
MASS_RTOL = 1e-9
# Only float round-off should remain after centring a mesh at its centre of mass.
COM_TOLERANCE_M = 1e-9
# Imported meshes are stored as binary PLY with float32 vertices: ~1e-7 relative.
IMPORT_RTOL = 1e-6

BOX_MM = 40.0
MM = 0.001  # metres per millimetre: the --scale of a millimetre file


# --------------------------------------------------------------------------- helpers / fixtures


def _volume_error(hulls, mesh: trimesh.Trimesh) -> float:
    return abs(objects.union_volume(hulls) - mesh.volume) / mesh.volume


@pytest.fixture(scope="module")
def blocks_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("coacd_cache")


@pytest.fixture(scope="module")
def blocks_decomposed(blocks_cache):
    """name -> (mesh, hulls, cache_hit) for every block, decomposed into `blocks_cache`."""
    obj_set = object_sets.load_set("blocks", blocks_cache / "objects")
    out = {}
    for spec in obj_set.objects:
        mesh = object_sets.load_mesh(obj_set, spec)
        hulls, hit = objects.decompose(mesh, BLOCK_PARAMS, blocks_cache)
        out[spec.name] = (mesh, hulls, hit)
    return out


@pytest.fixture(scope="module")
def l_bracket_decomposed(tmp_path_factory):
    obj_set = object_sets.load_set("parts", Path("unused"))
    (spec,) = [s for s in obj_set.objects if s.name == "l_bracket"]
    mesh = object_sets.load_mesh(obj_set, spec)
    hulls, _ = objects.decompose(mesh, L_BRACKET_PARAMS, tmp_path_factory.mktemp("l_bracket"))
    return mesh, hulls


@pytest.fixture(scope="module")
def blocks_run(blocks_decomposed, blocks_cache, tmp_path_factory):
    """decompose_set on blocks with the cache already filled: must not run coacd again."""
    out_dir = tmp_path_factory.mktemp("objects_run")

    def no_coacd(*args, **kwargs):
        raise AssertionError("coacd ran although every block is in the cache")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(objects, "_run_coacd", no_coacd)
        index = objects.decompose_set(
            object_sets.load_set("blocks", blocks_cache / "objects"),
            BLOCK_PARAMS,
            cache_dir=blocks_cache,
            out_dir=out_dir,
            workers=1,
        )
    return out_dir, index


def _box_mm(size_mm: float = BOX_MM, offset_mm=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    box = trimesh.creation.box((size_mm, size_mm, size_mm))
    box.apply_translation(offset_mm)
    return box


def _obj_text(meshes: list[trimesh.Trimesh]) -> str:
    """An OBJ file with one `o` object per mesh (a genuinely multi-piece file)."""
    lines, base = [], 1
    for k, mesh in enumerate(meshes):
        lines.append(f"o piece{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in mesh.faces]
        base += len(mesh.vertices)
    return "\n".join(lines) + "\n"


def _write_good_files(folder: Path) -> dict[str, float]:
    """Good millimetre meshes in every supported format; returns name -> volume in m^3."""
    folder.mkdir(parents=True, exist_ok=True)
    box = _box_mm()
    box.export(folder / "box.obj")
    trimesh.creation.cylinder(radius=15.0, height=30.0, sections=32).export(folder / "cyl.stl")
    ball = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    ball.export(folder / "ball.ply")
    box.export(folder / "gbox.glb")
    box.export(folder / "obox.off")
    box_m3 = (BOX_MM * MM) ** 3
    return {
        "box": box_m3,
        "cyl": trimesh.creation.cylinder(radius=15.0, height=30.0, sections=32).volume * MM**3,
        "ball": ball.volume * MM**3,
        "gbox": box_m3,
        "obox": box_m3,
    }


@pytest.fixture
def import_dir(tmp_path) -> tuple[Path, dict[str, float]]:
    """A folder of good, repairable and bad millimetre meshes; returns (folder, good volumes)."""
    src = tmp_path / "src"
    volumes = _write_good_files(src)
    small = _box_mm(20.0, offset_mm=(50.0, 0.0, 0.0))
    small.invert()  # an inside-out piece: repair must add its volume, not subtract it
    (src / "two.obj").write_text(_obj_text([_box_mm(), small]))
    volumes["two"] = (BOX_MM * MM) ** 3 + (20.0 * MM) ** 3
    box = _box_mm()
    # Two triangles gone: a quad hole, which repair fills.
    trimesh.Trimesh(box.vertices, box.faces[:-2], process=False).export(src / "holed.stl")
    volumes["holed"] = (BOX_MM * MM) ** 3
    (src / "empty.obj").write_bytes(b"")
    (src / "nan.obj").write_text(
        "v nan 0 0\nv 40 0 0\nv 0 40 0\nv 0 0 40\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n"
    )
    trimesh.Trimesh([[0, 0, 0], [40, 0, 0], [0, 40, 0]], [[0, 1, 2]]).export(src / "tri.stl")
    xs, ys = np.meshgrid(np.linspace(0, 40, 5), np.linspace(0, 40, 5))
    grid = trimesh.Trimesh(
        np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]),
        [
            f
            for i in range(4)
            for j in range(4)
            for f in (
                (i * 5 + j, i * 5 + j + 1, i * 5 + j + 5),
                (i * 5 + j + 1, i * 5 + j + 6, i * 5 + j + 5),
            )
        ],
    )
    grid.export(src / "grid.ply")
    (src / "notes.txt").write_text("not a mesh: ignored by suffix")
    return src, volumes


GOOD = {"ball", "box", "cyl", "gbox", "obox", "two", "holed"}
SHEETS = {"tri", "grid"}  # open flat surfaces: imported with a one-voxel-thick proxy
BAD = {"empty.obj", "nan.obj"}


# --------------------------------------------------------------------------- built-in sets


def test_builtin_sets() -> None:
    parts = object_sets.load_set("parts", Path("nowhere"))
    blocks = object_sets.load_set("blocks", Path("nowhere"))
    assert len(parts.objects) == 18
    assert len(blocks.objects) == 8
    assert parts.builtin and blocks.builtin
    assert all(s.source.startswith("builtin:parts/") for s in parts.objects)
    assert objects.set_input_hashes(ObjectsConfig(set="blocks", objects_root="nowhere")) == {}


@pytest.mark.parametrize("set_name", ["parts", "blocks"])
def test_builtin_meshes_are_centred_at_their_com(set_name: str) -> None:
    obj_set = object_sets.load_set(set_name, Path("nowhere"))
    for spec in obj_set.objects:
        mesh = object_sets.load_mesh(obj_set, spec)
        assert mesh.is_volume, spec.name
        assert np.linalg.norm(mesh.center_mass) < COM_TOLERANCE_M, spec.name


# --------------------------------------------------------------------------- decomposition


def _check_hulls(hulls, max_vertices: int, label: str) -> None:
    assert hulls, label
    for v, f in hulls:
        assert v.dtype == np.float64 and f.dtype == np.int32
        assert np.all(np.isfinite(v))
        hull = trimesh.Trimesh(v, f, process=False)
        assert hull.is_watertight, label
        assert hull.volume > 0, label
        assert hull.volume == pytest.approx(hull.convex_hull.volume, rel=CONVEXITY_RTOL), label
        assert len(v) <= max_vertices, f"{label}: {len(v)} hull vertices > {max_vertices}"


def test_block_hulls_are_convex_and_cover_the_mesh(blocks_decomposed) -> None:
    assert len(blocks_decomposed) == 8
    for name, (mesh, hulls, hit) in blocks_decomposed.items():
        assert not hit, name
        _check_hulls(hulls, BLOCK_PARAMS.max_hull_vertices, name)
        assert _volume_error(hulls, mesh) <= BLOCK_VOLUME_RTOL, name
    # The arch is non-convex: it must take several hulls, and they must beat its convex hull.
    arch_mesh, arch_hulls, _ = blocks_decomposed["arch"]
    assert len(arch_hulls) > 1
    assert arch_mesh.volume / arch_mesh.convex_hull.volume < 1 - BLOCK_VOLUME_RTOL
    # A box is its own convex hull: one exact hull.
    cube_mesh, cube_hulls, _ = blocks_decomposed["cube"]
    assert len(cube_hulls) == 1
    assert _volume_error(cube_hulls, cube_mesh) < 1e-6


def test_l_bracket_decomposition(l_bracket_decomposed) -> None:
    mesh, hulls = l_bracket_decomposed
    _check_hulls(hulls, L_BRACKET_PARAMS.max_hull_vertices, "l_bracket")
    assert len(hulls) > 1  # non-convex
    assert _volume_error(hulls, mesh) <= L_BRACKET_VOLUME_RTOL


def test_max_hull_vertices_is_respected(tmp_path) -> None:
    obj_set = object_sets.load_set("blocks", tmp_path)
    (spec,) = [s for s in obj_set.objects if s.name == "cylinder_short"]
    mesh = object_sets.load_mesh(obj_set, spec)
    params = replace(BLOCK_PARAMS, max_hull_vertices=12)
    hulls, _ = objects.decompose(mesh, params, tmp_path)
    _check_hulls(hulls, 12, "cylinder_short @ 12 vertices")


def _hull_vertex_counts(model) -> list[int]:
    """Vertices of the convex hull MuJoCo built for every collision mesh (mesh_graph holds
    numvert first at each mesh's graph address)."""
    import mujoco

    counts = []
    for m in range(model.nmesh):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, m)
        if "_hull" in name and model.mesh_graphadr[m] >= 0:
            counts.append(int(model.mesh_graph[model.mesh_graphadr[m]]))
    return counts


def test_max_hull_vertices_reaches_mujoco(tmp_path) -> None:
    # objects.max_hull_vertices is MuJoCo's maxhullvert as well as coacd's limit: a cylinder
    # decomposed with 48 vertices per hull must keep them in the compiled scene, not be cut
    # down to MuJoCo's default of 32 by whoever compiles the scene.
    from datagen.config import DatagenConfig
    from datagen.generate import HeapWorker

    full = object_sets.load_set("blocks", tmp_path)
    one = object_sets.ObjectSet(
        "one", tuple(s for s in full.objects if s.name == "cylinder_tall"), None
    )
    params = replace(BLOCK_PARAMS, max_hull_vertices=48)
    objects.decompose_set(one, params, tmp_path / "cache", tmp_path / "run", workers=1)
    assets = objects.load_assets(tmp_path / "run")
    assert assets[0].max_hull_vertices == 48
    assert max(len(v) for v, _ in assets[0].hulls) > 32  # coacd kept more than MuJoCo's default
    worker = HeapWorker(assets, DatagenConfig(image_size=64), seed=0)
    try:
        counts = _hull_vertex_counts(worker.scene.model)
    finally:
        worker.close()
    assert counts and max(counts) == max(len(v) for v, _ in assets[0].hulls)


def test_union_volume_counts_overlaps_once() -> None:
    a = _box_mm(2.0)
    b = _box_mm(2.0, offset_mm=(1.0, 0.0, 0.0))  # overlaps a in half its volume
    hulls = [(a.vertices, a.faces), (b.vertices, b.faces)]
    assert objects.union_volume(hulls) == pytest.approx(12.0, rel=1e-12)


def test_decompose_cache(tmp_path, monkeypatch) -> None:
    obj_set = object_sets.load_set("blocks", tmp_path)
    (spec,) = [s for s in obj_set.objects if s.name == "triangle_prism"]
    mesh = object_sets.load_mesh(obj_set, spec)
    calls = []
    real_run = objects._run_coacd

    def counting_run(*args):
        calls.append(args[2])
        return real_run(*args)

    monkeypatch.setattr(objects, "_run_coacd", counting_run)
    first, hit = objects.decompose(mesh, BLOCK_PARAMS, tmp_path)
    assert not hit and len(calls) == 1
    cache_files = sorted((tmp_path / "coacd").glob("*.npz"))
    assert len(cache_files) == 1

    def no_coacd(*args):
        raise AssertionError("coacd ran on a cache hit")

    monkeypatch.setattr(objects, "_run_coacd", no_coacd)
    second, hit = objects.decompose(mesh.copy(), BLOCK_PARAMS, tmp_path)
    assert hit
    assert len(second) == len(first)
    for (v1, f1), (v2, f2) in zip(first, second, strict=True):
        assert np.array_equal(v1, v2) and v1.dtype == v2.dtype
        assert np.array_equal(f1, f2) and f1.dtype == f2.dtype

    # Other parameters, or another mesh: a miss, and a cache file of its own.
    monkeypatch.setattr(objects, "_run_coacd", counting_run)
    _, hit = objects.decompose(mesh, replace(BLOCK_PARAMS, threshold=0.1), tmp_path)
    assert not hit and len(calls) == 2
    moved = mesh.copy()
    moved.apply_scale(1.5)
    _, hit = objects.decompose(moved, BLOCK_PARAMS, tmp_path)
    assert not hit and len(calls) == 3
    assert len(list((tmp_path / "coacd").glob("*.npz"))) == 3
    assert not list((tmp_path / "coacd").glob(".*"))  # no temporary file left behind


# --------------------------------------------------------------------------- decompose_set / assets


def test_decompose_set_writes_index_and_assets(blocks_run, blocks_decomposed) -> None:
    out_dir, index = blocks_run
    on_disk = json.loads((out_dir / "objects.json").read_text("utf-8"))
    assert on_disk == index
    assert index["set"] == "blocks"
    assert index["params"] == {
        k: getattr(BLOCK_PARAMS, k) for k in DecompositionParams.__dataclass_fields__
    }
    names = [e["name"] for e in index["objects"]]
    assert names == list(blocks_decomposed)
    assert sorted(p.name for p in (out_dir / "assets").iterdir()) == sorted(
        f"{n}.npz" for n in names
    )
    for entry in index["objects"]:
        _, hulls, _ = blocks_decomposed[entry["name"]]
        assert entry["cache_hit"] is True  # the fixture filled the cache
        assert entry["hull_count"] == len(hulls)
        assert entry["hull_vertex_max"] <= BLOCK_PARAMS.max_hull_vertices
        assert entry["volume_m3"] > 0 and entry["mass_kg"] > 0
        assert 0 <= entry["volume_error"] <= BLOCK_VOLUME_RTOL
    assert index["totals"]["objects"] == 8
    assert index["totals"]["hulls"] == sum(e["hull_count"] for e in index["objects"])


def test_load_assets_round_trip(blocks_run, blocks_decomposed) -> None:
    out_dir, index = blocks_run
    assets = objects.load_assets(out_dir)
    densities = {s.name: s.density_kg_m3 for s in object_sets.load_set("blocks", out_dir).objects}
    assert [a.name for a in assets] == [e["name"] for e in index["objects"]]
    for asset in assets:
        mesh, hulls, _ = blocks_decomposed[asset.name]
        assert len(asset.hulls) == len(hulls)
        for (v1, f1), (v2, f2) in zip(asset.hulls, hulls, strict=True):
            assert np.array_equal(v1, v2) and np.array_equal(f1, f2)
        assert np.array_equal(asset.visual_vertices, mesh.vertices)
        assert np.array_equal(asset.visual_faces, mesh.faces)
        assert asset.volume_m3 == pytest.approx(mesh.volume, rel=MASS_RTOL)
        assert asset.mass_kg == pytest.approx(
            densities[asset.name] * asset.volume_m3, rel=MASS_RTOL
        )
        inertia = asset.inertia_kg_m2
        assert inertia.shape == (3, 3)
        assert np.allclose(inertia, inertia.T, rtol=0, atol=1e-12 * np.abs(inertia).max())
        assert np.all(np.linalg.eigvalsh(inertia) > 0)
        assert asset.bounding_radius_m == pytest.approx(np.linalg.norm(mesh.vertices, axis=1).max())
        assert asset.asset_hash == object_sets.mesh_hash(mesh)


def test_load_assets_missing_index(tmp_path) -> None:
    with pytest.raises(ObjectSetError, match="pipelines run objects"):
        objects.load_assets(tmp_path)


def test_run_objects_stage(blocks_decomposed, blocks_cache, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(objects, "_run_coacd", lambda *a: pytest.fail("coacd ran"))
    progress = []
    ctx = SimpleNamespace(
        config=SimpleNamespace(objects=ObjectsConfig(set="blocks", workers=1)),
        cache_dir=blocks_cache,
        run_dir=tmp_path,
        log=logging.getLogger("test_objects"),
        report_progress=lambda done, total, unit, force=False: progress.append((done, total)),
    )
    objects_stage.run_objects(ctx)
    assert progress[-1] == (8, 8) and len(progress) == 8
    assert len(objects.load_assets(tmp_path)) == 8


# --------------------------------------------------------------------------- import


def test_import_folder(import_dir, tmp_path) -> None:
    src, volumes = import_dir
    root = tmp_path / "objects"
    report = mesh_import.import_folder(src, "mine", root, scale=MM)

    assert sorted(report.imported) == sorted(GOOD | SHEETS)
    rejected = {Path(f).name: reason for f, reason in report.rejected}
    assert set(rejected) == BAD
    for file, reason in rejected.items():
        assert file in reason  # every reason names its file
    assert "NaN" in rejected["nan.obj"] and "empty" in rejected["empty.obj"]
    assert {n for n, r in report.repairs.items() if r["rung"] == "remesh"} == SHEETS

    # manifest.json
    assert report.manifest_path == root / "mine" / "manifest.json"
    manifest = json.loads(report.manifest_path.read_text("utf-8"))
    assert manifest["name"] == "mine"
    assert sorted(o["name"] for o in manifest["objects"]) == sorted(GOOD | SHEETS)
    assert manifest["repairs"] == report.repairs
    for entry in manifest["objects"]:
        assert (root / "mine" / entry["source"]).is_file()
        assert entry["scale"] == 1.0  # meshes are stored in metres
        # A proxy file where the surface is open; the 3-vertex triangle renders as its proxy.
        assert bool(entry["proxy"]) == (entry["name"] == "grid")

    # load_set / load_mesh: sizes in metres, closed, centred, volumes as written
    obj_set = object_sets.load_set("mine", root)
    assert not obj_set.builtin and obj_set.root == root / "mine"
    assert sorted(s.name for s in obj_set.objects) == sorted(GOOD | SHEETS)
    for spec in obj_set.objects:
        if spec.name in SHEETS:
            continue
        mesh = object_sets.load_meshes(obj_set, spec)[1]  # the proxy: the solid
        assert mesh.is_volume, spec.name
        assert np.linalg.norm(mesh.center_mass) < COM_TOLERANCE_M, spec.name
        assert mesh.volume == pytest.approx(volumes[spec.name], rel=IMPORT_RTOL), spec.name
    box = object_sets.load_mesh(obj_set, next(s for s in obj_set.objects if s.name == "box"))
    assert np.allclose(box.extents, BOX_MM * MM, rtol=IMPORT_RTOL)
    two = object_sets.load_mesh(obj_set, next(s for s in obj_set.objects if s.name == "two"))
    assert two.body_count == 2  # the surface as it was; its proxy is the union of the pieces

    # list_sets
    rows = {name: (count, where) for name, count, where in object_sets.list_sets(root)}
    assert rows["mine"][0] == len(GOOD | SHEETS)
    assert rows["parts"][0] == 18 and rows["blocks"][0] == 8


def test_set_input_hashes_follow_the_mesh_files(tmp_path) -> None:
    src = tmp_path / "src"
    _write_good_files(src)
    root = tmp_path / "objects"
    mesh_import.import_folder(src, "mine", root, scale=MM)
    cfg = ObjectsConfig(set="mine", objects_root=str(root))
    before = objects.set_input_hashes(cfg)
    assert set(before) == {"manifest.json"} | {
        f"meshes/{n}.ply" for n in ("ball", "box", "cyl", "gbox", "obox")
    }
    assert objects.set_input_hashes(cfg) == before  # deterministic

    mesh_path = root / "mine" / "meshes" / "box.ply"
    bigger = trimesh.load(mesh_path, force="mesh")
    bigger.apply_scale(1.1)
    bigger.export(mesh_path)
    after = objects.set_input_hashes(cfg)
    assert after["meshes/box.ply"] != before["meshes/box.ply"]
    assert {k: v for k, v in after.items() if k != "meshes/box.ply"} == {
        k: v for k, v in before.items() if k != "meshes/box.ply"
    }


def test_import_strict_stops_at_first_bad_file(tmp_path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    _box_mm().export(src / "a_box.obj")
    (src / "b_empty.obj").write_bytes(b"")
    (src / "c_nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="b_empty.obj"):
        mesh_import.import_folder(src, "strict", tmp_path / "objects", scale=MM, strict=True)
    assert not (tmp_path / "objects" / "strict" / "manifest.json").exists()


def test_import_target_size(tmp_path) -> None:
    src = tmp_path / "src"
    _write_good_files(src)
    root = tmp_path / "objects"
    target_m = 0.05
    report = mesh_import.import_folder(src, "sized", root, target_size_m=target_m)
    assert len(report.imported) == 5 and not report.rejected
    obj_set = object_sets.load_set("sized", root)
    for spec in obj_set.objects:
        mesh = object_sets.load_mesh(obj_set, spec)
        assert mesh.extents.max() == pytest.approx(target_m, rel=IMPORT_RTOL), spec.name


def test_import_millimetres_without_scale_is_rejected(tmp_path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    _box_mm().export(src / "box.obj")
    report = mesh_import.import_folder(src, "mm", tmp_path / "objects")
    assert report.imported == [] and report.manifest_path is None
    ((file, reason),) = report.rejected
    assert Path(file).name == "box.obj"
    assert "--scale" in reason and "0.001" in reason
    with pytest.raises(ObjectSetError, match="unknown object set 'mm'"):
        object_sets.load_set("mm", tmp_path / "objects")


@pytest.mark.parametrize("bad_name", ["parts", "blocks", "a b", "", "../up"])
def test_import_bad_set_name(tmp_path, bad_name: str) -> None:
    src = tmp_path / "src"
    _write_good_files(src)
    with pytest.raises(ObjectSetError, match="bad set name"):
        mesh_import.import_folder(src, bad_name, tmp_path / "objects", scale=MM)


def test_import_argument_errors(tmp_path) -> None:
    src = tmp_path / "src"
    with pytest.raises(ObjectSetError, match="does not exist"):
        mesh_import.import_folder(src, "x", tmp_path / "objects", scale=MM)
    src.mkdir()
    (src / "readme.txt").write_text("no meshes here")
    with pytest.raises(ObjectSetError, match="no mesh files"):
        mesh_import.import_folder(src, "x", tmp_path / "objects", scale=MM)
    _box_mm().export(src / "box.obj")
    with pytest.raises(ObjectSetError, match="not both"):
        mesh_import.import_folder(src, "x", tmp_path / "objects", scale=MM, target_size_m=0.05)


def test_load_set_unknown_name(tmp_path) -> None:
    src = tmp_path / "src"
    _write_good_files(src)
    root = tmp_path / "objects"
    mesh_import.import_folder(src, "mine", root, scale=MM)
    with pytest.raises(ObjectSetError) as info:
        object_sets.load_set("nope", root)
    message = str(info.value)
    assert "'nope'" in message
    for known in ("parts", "blocks", "mine"):
        assert known in message
    assert "pipelines objects import" in message


def test_broken_manifest(tmp_path) -> None:
    root = tmp_path / "objects"
    (root / "broken").mkdir(parents=True)
    (root / "broken" / "manifest.json").write_text("{not json")
    with pytest.raises(ObjectSetError, match="unreadable"):
        object_sets.load_set("broken", root)
    rows = {name: (count, where) for name, count, where in object_sets.list_sets(root)}
    assert rows["broken"][0] == 0 and "BROKEN" in rows["broken"][1]


def test_repair_rejects_and_repairs() -> None:
    box = _box_mm()
    with pytest.raises(MeshError, match="empty"):
        repair(trimesh.Trimesh(), "nothing.obj")
    inverted = box.copy()
    inverted.invert()
    fixed = repair(inverted, "inverted.obj")
    assert fixed.rung == "clean" and fixed.proxy_is_visual
    assert fixed.proxy.volume == pytest.approx(BOX_MM**3)
    assert inverted.volume < 0  # repair works on a copy
    # Two pieces, one inside-out: each piece is turned outward, so the volumes add up.
    small = _box_mm(20.0, offset_mm=(50.0, 0.0, 0.0))
    small.invert()
    for pieces in ([box, small], [inverted, _box_mm(20.0, offset_mm=(50.0, 0.0, 0.0))]):
        fixed = repair(trimesh.util.concatenate(pieces), "two.obj")
        assert fixed.proxy.body_count == 2 and fixed.proxy.is_volume
        assert fixed.proxy.volume == pytest.approx(BOX_MM**3 + 20.0**3)
