"""The repair ladder of mesh import (datagen.mesh_repair) on the meshes people hand over, all
generated here: each imports with the expected repair and a volume within a stated tolerance of
the truth, or is rejected with the named reason. Then an imported set with open surfaces is
decomposed from its proxies and renders in a MuJoCo scene."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import PIL.Image
import pytest
import trimesh

from datagen import mesh_import, object_sets, objects
from datagen.mesh_repair import VOXELS, close_holes, remesh, repair
from datagen.objects import DecompositionParams
from datagen.objects_config import ObjectsConfig

MM = 0.001
BOX_MM = (40.0, 30.0, 20.0)
BOX_M3 = math.prod(BOX_MM) * MM**3
# Meshes are stored as binary PLY with float32 vertices: ~1e-7 relative.
EXACT = 1e-5
# The remesh keeps every cell the surface touches: half a cell too much all round, +7 % for a
# 40 x 30 x 20 mm box at 64 cells across (measured: 1.069).
REMESH_RTOL = 0.10


def _box(offset_mm=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    box = trimesh.creation.box(BOX_MM)
    box.apply_translation(offset_mm)
    return box


def _tube(radius_mm=10.0, height_mm=30.0, sections=32) -> trimesh.Trimesh:
    """A cylinder's side wall without its caps: an open, convex shell."""
    cyl = trimesh.creation.cylinder(radius_mm, height_mm, sections=sections)
    side = cyl.faces[np.abs(cyl.face_normals[:, 2]) < 0.5]
    tube = trimesh.Trimesh(cyl.vertices, side, process=False)
    tube.remove_unreferenced_vertices()
    return tube


def _prism_mm3(radius_mm=10.0, height_mm=30.0, sections=32) -> float:
    return 0.5 * sections * radius_mm**2 * math.sin(2 * math.pi / sections) * height_mm


def _import(folder: Path, tmp_path: Path, **kwargs) -> mesh_import.ImportReport:
    return mesh_import.import_folder(folder, "foreign", tmp_path / "objects", **kwargs)


def _proxy_volume_m3(tmp_path: Path, name: str) -> float:
    obj_set = object_sets.load_set("foreign", tmp_path / "objects")
    spec = next(s for s in obj_set.objects if s.name == name)
    return float(object_sets.load_meshes(obj_set, spec)[1].volume)


@pytest.fixture
def foreign(tmp_path) -> Path:
    """The issue's list of awkward files, in millimetres."""
    src = tmp_path / "src"
    src.mkdir()
    box = _box()
    # A box with one face (two triangles) removed: a quad hole.
    trimesh.Trimesh(box.vertices, box.faces[2:], process=False).export(src / "open_box.obj")
    # An open piece (a tube) beside a closed one, as two objects of one OBJ file.
    scene = trimesh.Scene()
    scene.add_geometry(_tube(), geom_name="tube")
    scene.add_geometry(_box((60.0, 0.0, 0.0)), geom_name="block")
    scene.export(src / "tube_and_box.obj")
    # Triangle soup: every face its own three vertices.
    soup = box.vertices[box.faces].reshape(-1, 3)
    trimesh.Trimesh(soup, np.arange(len(soup)).reshape(-1, 3), process=False).export(
        src / "soup.ply"
    )
    # A self-intersecting union of two boxes, overlapping by half.
    trimesh.util.concatenate([box, _box((20.0, 0.0, 0.0))]).export(src / "overlap.obj")
    # A GLB scene with two nodes, one moved by its node transform.
    glb = trimesh.Scene()
    glb.add_geometry(_box(), node_name="a", geom_name="a")
    glb.add_geometry(_box(), node_name="b", geom_name="b", transform=_shift(0.0, 50.0, 0.0))
    glb.export(src / "two_nodes.glb")
    # A PLY scan with vertex normals and colours.
    ball = trimesh.creation.icosphere(subdivisions=2, radius=15.0)
    ball.visual.vertex_colors = np.tile([200, 120, 40, 255], (len(ball.vertices), 1))
    ball.export(src / "scan.ply", vertex_normal=True)
    # A textured GLB: a closed box whose vertices are split at every UV seam (one set per face).
    seams = box.vertices[box.faces].reshape(-1, 3)
    uv = np.random.default_rng(0).random((len(seams), 2))
    texture = trimesh.visual.TextureVisuals(uv=uv, image=PIL.Image.new("RGB", (8, 8)))
    trimesh.Trimesh(
        seams, np.arange(len(seams)).reshape(-1, 3), visual=texture, process=False
    ).export(src / "textured.glb")
    # OBJ with quads (faces of four vertices), written by hand.
    (src / "quads.obj").write_text(_quad_box_obj(BOX_MM))
    # Rejected: an empty file and NaN coordinates.
    (src / "empty.obj").write_bytes(b"")
    (src / "nan.obj").write_text("v nan 0 0\nv 40 0 0\nv 0 40 0\nv 0 0 40\nf 1 2 3\nf 1 3 4\n")
    return src


def _shift(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def _quad_box_obj(size) -> str:
    sx, sy, sz = (s / 2 for s in size)
    corners = [(x, y, z) for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)]
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners]
    return "\n".join(lines + [f"f {a} {b} {c} {d}" for a, b, c, d in quads]) + "\n"


def test_each_awkward_file_imports_with_its_repair_or_is_rejected_by_name(foreign, tmp_path):
    report = _import(foreign, tmp_path, scale=MM)
    rejected = {Path(f).name: reason for f, reason in report.rejected}
    assert set(rejected) == {"empty.obj", "nan.obj"}
    assert "empty" in rejected["empty.obj"] and "NaN" in rejected["nan.obj"]
    repairs = report.repairs
    assert set(repairs) == {
        "open_box", "tube_and_box", "soup", "overlap", "two_nodes", "scan", "quads", "textured"
    }  # fmt: skip
    steps = {name: " | ".join(r["steps"]) for name, r in repairs.items()}
    assert repairs["open_box"]["rung"] == "clean" and "filled small holes" in steps["open_box"]
    assert repairs["soup"]["rung"] == "clean" and "merged" in steps["soup"]
    assert repairs["tube_and_box"]["rung"] == "pieces"
    assert "replaced by its convex hull" in steps["tube_and_box"]
    assert "overlaps counted once" in steps["overlap"] and repairs["overlap"]["proxy"]
    # A closed surface, textured or not, is closed after cleaning: its own proxy.
    for name in ("open_box", "soup", "quads", "scan", "two_nodes", "textured"):
        assert not repairs[name]["proxy"] and repairs[name]["rung"] == "clean", name

    truth_m3 = {
        "open_box": BOX_M3,
        "soup": BOX_M3,
        "textured": BOX_M3,
        "quads": BOX_M3,
        "two_nodes": 2 * BOX_M3,  # the second node moved clear of the first
        "overlap": 1.5 * BOX_M3,  # overlaps counted once
        "tube_and_box": BOX_M3 + _prism_mm3() * MM**3,
        "scan": trimesh.creation.icosphere(subdivisions=2, radius=15.0).volume * MM**3,
    }
    for name, volume in truth_m3.items():
        assert _proxy_volume_m3(tmp_path, name) == pytest.approx(volume, rel=EXACT), name
        assert repairs[name]["proxy_volume_m3"] == pytest.approx(volume, rel=EXACT), name
    obj_set = object_sets.load_set("foreign", tmp_path / "objects")
    nodes = object_sets.load_mesh(
        obj_set, next(s for s in obj_set.objects if s.name == "two_nodes")
    )
    assert nodes.extents == pytest.approx([40 * MM, 80 * MM, 20 * MM], rel=EXACT)


def test_a_millimetre_stl_needs_its_scale(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    _box().export(src / "part_mm.stl")  # STL: triangle soup in millimetres
    report = _import(src, tmp_path)
    ((file, reason),) = report.rejected
    assert "part_mm.stl" in reason and "--scale" in reason and "0.001" in reason
    report = mesh_import.import_folder(src, "scaled", tmp_path / "objects", scale=MM)
    assert report.imported == ["part_mm"] and not report.rejected
    obj_set = object_sets.load_set("scaled", tmp_path / "objects")
    mesh = object_sets.load_mesh(obj_set, obj_set.objects[0])
    assert mesh.volume == pytest.approx(BOX_M3, rel=EXACT)


def test_an_open_non_convex_piece_gets_its_holes_closed():
    torus = trimesh.creation.torus(20.0, 6.0)
    cut = trimesh.Trimesh(torus.vertices, torus.faces[torus.triangles_center[:, 0] < 12.0])
    fixed = repair(cut, "cut_torus.obj")
    assert fixed.rung == "pieces" and any("2 hole(s) closed" in s for s in fixed.steps)
    assert fixed.proxy.is_volume and not fixed.visual.is_watertight
    capped, holes = close_holes(cut)
    assert holes == 2 and capped.is_watertight
    assert capped.volume == pytest.approx(fixed.proxy.volume, rel=1e-6)  # the same caps
    # The cut keeps most of the torus (x < 12 of 26 mm): between half and all of its volume.
    assert 0.5 * torus.volume < fixed.proxy.volume < torus.volume


def test_the_remesh_rung_gives_a_closed_solid_of_about_the_right_volume():
    box = _box()
    proxy, steps = remesh(box, VOXELS)
    assert proxy.is_volume and "voxelised" in steps[0]
    assert proxy.volume == pytest.approx(box.volume, rel=REMESH_RTOL)
    assert proxy.volume > box.volume  # never smaller: every touched cell counts
    # A flat sheet has no inside: one cell thick.
    xs, ys = np.meshgrid(np.linspace(0, 40, 5), np.linspace(0, 40, 5))
    quads = [
        (i * 5 + j, i * 5 + j + 1, i * 5 + j + 6, i * 5 + j + 5) for i in range(4) for j in range(4)
    ]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    sheet = trimesh.Trimesh(np.column_stack([xs.ravel(), ys.ravel(), np.zeros(25)]), faces)
    fixed = repair(sheet, "sheet.ply")
    assert fixed.rung == "remesh" and fixed.proxy.is_volume
    cell = 40.0 / VOXELS
    assert fixed.proxy.volume == pytest.approx(40.0 * 40.0 * cell, rel=0.25)


def test_an_imported_open_surface_decomposes_from_its_proxy_and_renders(tmp_path):
    from datagen.poses import PlacedPose
    from datagen.scene import build_spec
    from datagen.sim import HeapSim, camera_of
    from tests.conftest import tiny_datagen_config

    src = tmp_path / "src"
    src.mkdir()
    bowl = trimesh.creation.icosphere(3, 20.0)
    bowl = trimesh.Trimesh(bowl.vertices, bowl.faces[bowl.triangles_center[:, 2] < -5.0])
    bowl.export(src / "cap.ply")  # an open bowl: the lower cap of a sphere, opening upwards
    report = _import(src, tmp_path, scale=MM)
    assert report.repairs["cap"]["rung"] == "pieces" and report.repairs["cap"]["proxy"]
    obj_set = object_sets.load_set("foreign", tmp_path / "objects")
    params = DecompositionParams.from_config(ObjectsConfig())
    index = objects.decompose_set(obj_set, params, tmp_path / "cache", tmp_path / "run", 1)
    (entry,) = index["objects"]
    assert entry["visual_closed"] is False
    # Mass and volume are the proxy's (the cap's convex hull), not the open surface's.
    assert entry["volume_m3"] == pytest.approx(report.repairs["cap"]["proxy_volume_m3"], rel=EXACT)
    (asset,) = objects.load_assets(tmp_path / "run")
    assert asset.mass_kg == pytest.approx(asset.volume_m3 * 1200.0, rel=1e-9)
    cfg = tiny_datagen_config()
    model = build_spec([asset], camera_of(cfg), cfg.workspace_size_m, cfg.timestep_s).compile()
    assert model.nmesh == len(asset.hulls) + 1
    # Rendered from above, where the camera looks into the bowl (its inside, a back face),
    # it stands above the table where its label is, and nowhere else.
    sim = HeapSim([asset], cfg)
    try:
        sim.place([PlacedPose(0, np.array([0.0, 0.0, 0.03]), np.array([1.0, 0.0, 0.0, 0.0]))])
        frame = sim.capture(rgb=False)
    finally:
        sim.close()
    on_cap = frame.instance_ids == 1
    table_m = float(np.median(frame.depth_m[~on_cap]))
    assert on_cap.sum() > 20 and (frame.depth_m[on_cap] < table_m - 0.005).all()
    assert np.abs(frame.depth_m[~on_cap] - table_m).max() < 1e-3
    # The contact sheet draws the open surface's edges over its proxy's hulls.
    from datagen import object_sheet

    assert "of the proxy" in object_sheet._cell_title(asset, 0.04)
    sheet = object_sheet.contact_sheet([asset], tmp_path / "sheet.png")
    assert sheet.stat().st_size > 1000


def test_freezing_an_imported_set_keeps_its_surface_and_its_proxy_exactly(tmp_path):
    from datagen.frozen import freeze_set

    src = tmp_path / "src"
    src.mkdir()
    bowl = trimesh.creation.icosphere(3, 20.0)
    trimesh.Trimesh(bowl.vertices, bowl.faces[bowl.triangles_center[:, 2] < -5.0]).export(
        src / "cap.ply"
    )
    _box().export(src / "box.stl")  # closed: no proxy
    _import(src, tmp_path, scale=MM)
    imported = object_sets.load_set("foreign", tmp_path / "objects")
    freeze_set(imported, tmp_path / "frozen", "frozen-foreign", {"manifold3d": "x"})
    frozen = object_sets.load_set("frozen-foreign", tmp_path / "frozen")
    by_name = {s.name: s for s in frozen.objects}
    assert bool(by_name["cap"].proxy) and not by_name["box"].proxy
    for spec in imported.objects:
        (mesh, proxy), (f_mesh, f_proxy) = (
            object_sets.load_meshes(imported, spec),
            object_sets.load_meshes(frozen, by_name[spec.name]),
        )
        assert np.array_equal(mesh.vertices, f_mesh.vertices)
        assert np.array_equal(mesh.faces, f_mesh.faces)
        assert np.array_equal(proxy.vertices, f_proxy.vertices)
        assert np.array_equal(proxy.faces, f_proxy.faces)
        assert (f_proxy is f_mesh) == (proxy is mesh)
    # The frozen proxy is a fingerprint input of the `objects` stage, as the surface is.
    hashes = objects.set_input_hashes(
        ObjectsConfig(set="frozen-foreign", objects_root=str(tmp_path / "frozen"))
    )
    assert by_name["cap"].proxy in hashes and by_name["cap"].source in hashes
