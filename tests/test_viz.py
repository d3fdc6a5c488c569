"""The viewers: datagen.scene_view (scene overlay and recording) and datagen.object_sheet
(object-set contact sheet and recording).

Everything runs on a tiny dataset (three 64 x 64 scenes of rectangles) and a tiny object set
(a cube split into two box hulls) built here by hand, so no stage has to run.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from datagen import coco, object_sheet, scene_view
from datagen.errors import DatasetError, ObjectSetError
from datagen.objects import ObjectAsset, save_asset
from datagen.scene import CameraSpec
from datagen.writer import encode_depth

SIZE = 64
DEPTH_SCALE_M = 0.0001
TABLE_DEPTH_M = 0.75
OBJECTS_RUN = "tinyobjects"
# Per scene: (instance id, name, (row0, row1, col0, col1), depth in metres); each scene also
# holds a "cube" #9 that is listed in its scene file but painted nowhere (hidden).
RECTS = (
    (1, "cube", (8, 30, 6, 30), 0.72),
    (2, "slab", (36, 58, 30, 60), 0.73),
)
HIDDEN = (9, "cube")
SPLIT_OF_SCENE = ("train", "val", "train")


# --------------------------------------------------------------------------- fixtures


def _box_asset(name: str) -> ObjectAsset:
    """A 40 mm cube whose collision shape is two 20 x 40 x 40 mm boxes side by side."""
    visual = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    hulls = []
    for dx in (-0.01, 0.01):
        half = trimesh.creation.box(extents=(0.02, 0.04, 0.04))
        half.apply_translation((dx, 0.0, 0.0))
        hulls.append((np.asarray(half.vertices), np.asarray(half.faces, np.int32)))
    return ObjectAsset(
        name=name,
        visual_vertices=np.asarray(visual.vertices),
        visual_faces=np.asarray(visual.faces, np.int32),
        hulls=tuple(hulls),
        mass_kg=0.0768,
        inertia_kg_m2=np.eye(3) * 2e-5,
        volume_m3=6.4e-5,
        friction=0.6,
        max_instances=4,
        bounding_radius_m=0.0346,
        asset_hash=f"hash-{name}",
        max_hull_vertices=32,
    )


def _write_objects_run(run_dir: Path, assets: list[ObjectAsset], set_name: str = "tiny") -> None:
    """The files `load_assets` reads: objects.json and assets/<name>.npz."""
    entries = []
    for asset in assets:
        save_asset(asset, run_dir / "assets" / f"{asset.name}.npz")
        entries.append(
            {
                "name": asset.name,
                "asset_file": f"assets/{asset.name}.npz",
                "asset_hash": asset.asset_hash,
                "mass_kg": asset.mass_kg,
                "volume_m3": asset.volume_m3,
                "friction": asset.friction,
                "max_instances": asset.max_instances,
                "bounding_radius_m": asset.bounding_radius_m,
            }
        )
    index = {"set": set_name, "params": {"max_hull_vertices": 32}, "objects": entries}
    coco.write_json_atomic(run_dir / "objects.json", index)


def _scene_objects() -> list[dict]:
    objects = []
    for iid, name, (r0, r1, c0, c1), depth in RECTS:
        # Rough world position under the top camera; only its finiteness matters here.
        x = ((c0 + c1) / 2 - SIZE / 2) * 0.001
        y = -((r0 + r1) / 2 - SIZE / 2) * 0.001
        objects.append((iid, name, [x, y, TABLE_DEPTH_M - depth]))
    objects.append((HIDDEN[0], HIDDEN[1], [0.0, 0.0, 0.01]))
    return [
        {
            "instance_id": iid,
            "name": name,
            "body": f"{name}_{iid}",
            "asset_hash": f"hash-{name}",
            "position_m": pos,
            "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
        }
        for iid, name, pos in objects
    ]


def _write_scene(dataset_dir: Path, index: int) -> tuple[dict, list[coco.InstanceAnnotation]]:
    labels = np.zeros((SIZE, SIZE), np.int32)
    depth_m = np.full((SIZE, SIZE), TABLE_DEPTH_M)
    for iid, _, (r0, r1, c0, c1), depth in RECTS:
        labels[r0:r1, c0:c1] = iid
        depth_m[r0:r1, c0:c1] = depth
    depth_m[0, 0] = np.nan  # one pixel without a return
    stem = f"{index:06d}"
    cv2.imwrite(str(dataset_dir / "depth" / f"{stem}.png"), encode_depth(depth_m, DEPTH_SCALE_M))
    objects = _scene_objects()
    scene = {"index": index, "objects": objects}
    coco.write_json_atomic(dataset_dir / "scenes" / f"{stem}.json", scene)
    names = {o["instance_id"]: o["name"] for o in objects}
    image = coco.image_entry(
        1,
        f"depth/{stem}.png",
        SIZE,
        SIZE,
        scene_index=index,
        depth_file=f"depth/{stem}.png",
        scene_file=f"scenes/{stem}.json",
    )
    return image, coco.annotate_instances(labels, names)


def _make_dataset(run_root: Path) -> Path:
    """A three-scene dataset at <run_root>/datagen/<fp>/dataset, laid out as datagen does."""
    dataset_dir = run_root / "datagen" / "0123456789abcdef" / "dataset"
    for sub in ("depth", "scenes", "annotations"):
        (dataset_dir / sub).mkdir(parents=True)
    splits: dict[str, tuple[list, list]] = {name: ([], []) for name in ("train", "val", "test")}
    for index, split in enumerate(SPLIT_OF_SCENE):
        image, anns = _write_scene(dataset_dir, index)
        images, entries = splits[split]
        image_id = len(images) + 1
        images.append({**image, "id": image_id})
        for ann in anns:
            entries.append(coco.annotation_entry(ann, len(entries) + 1, image_id))
    for split, (images, entries) in splits.items():
        coco.write_json_atomic(
            dataset_dir / "annotations" / f"{split}.json", coco.build_coco(images, entries)
        )
    camera = CameraSpec(height_m=TABLE_DEPTH_M, fov_deg=35.0, width=SIZE, height=SIZE)
    meta = {
        "name": "tiny",
        "object_set": {"name": "tiny", "objects_run": OBJECTS_RUN},
        "camera": camera.to_json(),
        "depth_scale_m": DEPTH_SCALE_M,
        "counts": {"scenes": len(SPLIT_OF_SCENE)},
    }
    coco.write_json_atomic(dataset_dir / "dataset.json", meta)
    return dataset_dir


@pytest.fixture
def dataset_dir(tmp_path: Path) -> Path:
    return _make_dataset(tmp_path / "runs")


# --------------------------------------------------------------------------- view_scene


def _is_grey(pixel: np.ndarray) -> bool:
    return int(pixel.max()) - int(pixel.min()) <= 1


def test_view_scene_writes_overlay_and_recording(dataset_dir: Path, tmp_path: Path, caplog):
    out = tmp_path / "views" / "scene2.rrd"
    with caplog.at_level(logging.WARNING, logger="datagen.scene_view"):
        paths = scene_view.view_scene(dataset_dir, 2, out)
    assert paths == [out, out.with_suffix(".png")]
    assert out.stat().st_size > 0
    # No objects run beside the dataset: centres as points, and a warning that says so.
    assert "not found" in caplog.text and "points" in caplog.text

    overlay = cv2.imread(str(paths[1]), cv2.IMREAD_COLOR)
    s = scene_view.overlay_scale(SIZE, SIZE)
    assert overlay.shape == (SIZE * s, SIZE * s, 3)
    assert len(np.unique(overlay.reshape(-1, 3), axis=0)) > 10
    # Two pixels in from a rectangle's corner: inside the mask, clear of outline and label.
    table = overlay[32 * s + s // 2, 2 * s + s // 2]
    assert _is_grey(table)
    inside = []
    for _, _, (r0, _, c0, _), _ in RECTS:
        pixel = overlay[(r0 + 2) * s + s // 2, (c0 + 2) * s + s // 2]
        assert not _is_grey(pixel) and np.abs(pixel.astype(int) - table).max() > 20
        inside.append(tuple(pixel))
    assert inside[0] != inside[1]  # each instance its own colour


def test_view_scene_defaults_beside_the_dataset(dataset_dir: Path):
    paths = scene_view.view_scene(dataset_dir, 1)
    assert paths == [dataset_dir / "views" / "scene_1.rrd", dataset_dir / "views" / "scene_1.png"]
    assert all(p.stat().st_size > 0 for p in paths)


def test_view_scene_logs_meshes_when_the_objects_run_is_there(dataset_dir: Path, caplog):
    run_root = dataset_dir.parents[2]
    _write_objects_run(run_root / "objects" / OBJECTS_RUN, [_box_asset("cube"), _box_asset("slab")])
    with caplog.at_level(logging.WARNING, logger="datagen.scene_view"):
        rrd, _ = scene_view.view_scene(dataset_dir, 0)
    assert caplog.text == ""
    assert rrd.stat().st_size > 0


def test_scene_reading_finds_the_split_and_hidden_objects(dataset_dir: Path):
    scene = scene_view.load_scene(dataset_dir, 1)
    assert scene.split == "val"
    assert sorted(a["instance_id"] for a in scene.annotations) == [1, 2]
    assert [o["instance_id"] for o in scene.hidden_objects] == [HIDDEN[0]]
    assert np.isnan(scene.depth_m[0, 0])
    assert scene.depth_m[10, 10] == pytest.approx(0.72, abs=DEPTH_SCALE_M)
    labels = scene_view.label_image(scene_view.instance_masks(scene), scene.depth_m.shape)
    assert labels[10, 10] == 1 and labels[40, 40] == 2 and labels[0, 63] == 0


def test_unknown_scene_index_names_the_valid_range(dataset_dir: Path):
    with pytest.raises(DatasetError, match=r"0\.\.2"):
        scene_view.view_scene(dataset_dir, 7)


def test_not_a_dataset_says_how_to_fix(tmp_path: Path):
    with pytest.raises(DatasetError, match="dataset.json"):
        scene_view.view_scene(tmp_path, 0)


def test_depth_to_grey_maps_near_bright_far_dark_and_nan_black():
    depth = np.array([[0.70, 0.75, np.nan]], np.float32)
    grey = scene_view.depth_to_grey(depth)
    assert grey[0, 0] == scene_view.DEPTH_GREY_RANGE[1]
    assert grey[0, 1] == scene_view.DEPTH_GREY_RANGE[0]
    assert grey[0, 2] == 0


# --------------------------------------------------------------------------- object sets


def test_contact_sheet_has_one_cell_per_object(tmp_path: Path):
    assets = [_box_asset("cube"), _box_asset("slab")]
    out = object_sheet.contact_sheet(assets, tmp_path / "sheet.png", title="tiny")
    sheet = cv2.imread(str(out), cv2.IMREAD_COLOR)
    rows, cols = object_sheet.sheet_grid(2)
    assert (rows, cols) == (1, 2)
    cell_px = object_sheet.SHEET_CELL_IN * object_sheet.SHEET_DPI
    band_px = object_sheet.SHEET_TITLE_BAND_IN * object_sheet.SHEET_DPI
    assert sheet.shape == (round(rows * cell_px + band_px), round(cols * cell_px), 3)
    # Both halves hold a drawing: coloured (not white, not grey) pixels.
    for half in (sheet[:, : sheet.shape[1] // 2], sheet[:, sheet.shape[1] // 2 :]):
        spread = half.max(axis=2).astype(int) - half.min(axis=2)
        assert (spread > 60).sum() > 500


def test_contact_sheet_refuses_an_empty_set(tmp_path: Path):
    with pytest.raises(ObjectSetError, match="at least one"):
        object_sheet.contact_sheet([], tmp_path / "sheet.png")


def test_show_object_set_writes_png_and_recording(tmp_path: Path):
    run_dir = tmp_path / "objects_run"
    _write_objects_run(run_dir, [_box_asset("cube"), _box_asset("slab"), _box_asset("brick")])
    png, rrd = object_sheet.show_object_set("tiny", run_dir, tmp_path / "out" / "tiny_objects.png")
    assert png == tmp_path / "out" / "tiny_objects.png" and rrd == png.with_suffix(".rrd")
    assert cv2.imread(str(png)).shape[:2] == object_sheet.sheet_size_px(3, "x")[::-1]
    assert rrd.stat().st_size > 0
    with pytest.raises(ObjectSetError, match="holds object set 'tiny'"):
        object_sheet.show_object_set("parts", run_dir, tmp_path / "parts.png")


def test_sheet_grid_is_near_square():
    assert object_sheet.sheet_grid(1) == (1, 1)
    assert object_sheet.sheet_grid(3) == (2, 2)
    assert object_sheet.sheet_grid(18) == (4, 5)
    rows, cols = object_sheet.sheet_grid(26)
    assert rows * cols >= 26 and abs(rows - cols) <= 1
