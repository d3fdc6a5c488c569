"""Heap generation and datasets: closed-form physics and camera geometry, masks, COCO round
trips, re-rendering from scene files, determinism across worker counts, resume after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from datagen import coco, physics, writer
from datagen.generate import HeapWorker
from datagen.scene import pose_of
from datagen.sim import scene_rng
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES
from tests.conftest import tiny_datagen_config

CUBE_HALF_M = 0.025
DEPTH_TOLERANCE_M = 1e-3  # the bound for depth against geometry


@pytest.fixture(scope="module")
def worker(blocks_assets):
    w = HeapWorker(blocks_assets, tiny_datagen_config(image_size=256), seed=0)
    yield w
    w.close()


def _instance_of(worker: HeapWorker, name: str, copy: int = 0) -> int:
    return next(
        i
        for i, inst in enumerate(worker.scene.instances)
        if worker.scene.assets[inst.asset_index].name == name and inst.copy == copy
    )


def test_cube_dropped_on_table_rests_at_half_height(worker):
    cube = _instance_of(worker, "cube")
    result = physics.drop_and_settle(
        worker.scene, worker.data, [cube], worker.params, scene_rng(0, 0, 0)
    )
    assert result.ok, result.reason
    pos, quat = pose_of(worker.scene, worker.data, cube)
    assert pos[2] == pytest.approx(CUBE_HALF_M, abs=1e-3)
    # It lies on a face: one body axis is vertical.
    rot = worker.data.xmat[worker.scene.instances[cube].body_id].reshape(3, 3)
    assert np.max(np.abs(rot[2, :])) == pytest.approx(1.0, abs=1e-3)
    assert result.max_penetration_m < 1e-3


def _pixel_of(worker: HeapWorker, xyz) -> tuple[int, int]:
    cam = worker.scene.camera
    depth = cam.height_m - xyz[2]
    u = cam.focal_px * xyz[0] / depth + cam.width / 2.0
    v = -cam.focal_px * xyz[1] / depth + cam.height / 2.0
    return int(np.floor(v)), int(np.floor(u))


def test_depth_of_box_top_matches_geometry(worker):
    centre = np.array([0.04, -0.03, CUBE_HALF_M])
    frame = worker.pose_scene(
        [
            {
                "body": "cube_0",
                "instance_id": 1,
                "position_m": centre.tolist(),
                "quaternion_wxyz": [1, 0, 0, 0],
            }
        ]
    )
    row, col = _pixel_of(worker, centre + [0, 0, CUBE_HALF_M])
    cam = worker.scene.camera
    assert frame.depth_m[row, col] == pytest.approx(
        cam.height_m - 2 * CUBE_HALF_M, abs=DEPTH_TOLERANCE_M
    )
    assert frame.instance_ids[row, col] == 1
    # The table far from the cube is at the camera height, and unlabelled.
    assert frame.depth_m[5, 5] == pytest.approx(cam.height_m, abs=DEPTH_TOLERANCE_M)
    assert frame.instance_ids[5, 5] == 0
    # The cube's top face projects to a square of side f * 0.05 / (h - 0.05) pixels.
    side_px = cam.focal_px * 2 * CUBE_HALF_M / (cam.height_m - 2 * CUBE_HALF_M)
    assert np.sum(frame.instance_ids == 1) == pytest.approx(side_px**2, rel=0.08)


def test_masks_are_where_each_object_is_the_nearest_surface(worker):
    record, frame = worker.make_scene(3)
    names = {o["instance_id"]: o["name"] for o in record.objects}
    anns = coco.annotate_instances(frame.instance_ids, names)
    table = worker.scene.camera.height_m
    for ann in anns:
        mask = mask_utils.decode(ann.rle).astype(bool)
        np.testing.assert_array_equal(mask, frame.instance_ids == ann.instance_id)
        # An object is never behind the table; its side faces may reach down to it, its
        # bulk is above it.
        assert np.all(frame.depth_m[mask] <= table + DEPTH_TOLERANCE_M)
        assert np.median(frame.depth_m[mask]) < table - 5e-3
    # Unlabelled pixels are the table itself.
    background = frame.instance_ids == 0
    np.testing.assert_allclose(frame.depth_m[background], table, atol=DEPTH_TOLERANCE_M)


def test_hidden_object_gets_no_annotation_but_stays_in_scene_file(worker, tmp_path):
    objects = [
        {
            "body": "cube_0",
            "instance_id": 1,
            "position_m": [0.0, 0.0, CUBE_HALF_M],
            "quaternion_wxyz": [1, 0, 0, 0],
        },
        # Below the table plane: in the scene, invisible from above.
        {
            "body": "cube_1",
            "instance_id": 2,
            "position_m": [0.1, 0.1, -0.2],
            "quaternion_wxyz": [1, 0, 0, 0],
        },
    ]
    frame = worker.pose_scene(objects)
    record = writer.SceneRecord(
        index=0, seed=[0, 0, 0], objects=[{**o, "name": "cube"} for o in objects]
    )
    anns = coco.annotate_instances(frame.instance_ids, {1: "cube", 2: "cube"})
    dataset = tmp_path / "dataset"
    for sub in ("depth", "scenes"):
        (dataset / sub).mkdir(parents=True)
    image, entries = writer.write_scene(dataset, record, frame, anns, worker.cfg)
    assert [e["instance_id"] for e in entries] == [1]
    scene = json.loads((dataset / "scenes" / "000000.json").read_text())
    assert [o["instance_id"] for o in scene["objects"]] == [1, 2]
    assert scene["objects"][1]["visible_pixels"] == 0


def test_depth_png_round_trip_within_half_a_unit():
    depth = np.array([[0.7, 0.69995], [np.nan, 7.0]], np.float32)  # 7 m exceeds uint16 at 0.1 mm
    png = writer.encode_depth(depth, 1e-4)
    assert png.dtype == np.uint16 and png[1, 0] == 0 and png[1, 1] == 0
    back = writer.decode_depth(png, 1e-4)
    np.testing.assert_allclose(back[0], depth[0], atol=0.5e-4 + 1e-7)
    assert np.isnan(back[1]).all()


# --------------------------------------------------------------------------- the stage


def kill_after_first_shard(
    cmd: list[str], shards: Path, log: Path, timeout_s: float = 120.0, **popen
) -> None:
    """Run `cmd` and SIGKILL it (its whole process group when popen has start_new_session)
    as soon as its first shard file exists."""
    with open(log, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=err, stderr=err, **popen)
        deadline = time.monotonic() + timeout_s
        while not (shards / "shard_00000.json").exists():
            assert proc.poll() is None, f"the run ended before it was killed:\n{log.read_text()}"
            assert time.monotonic() < deadline, "no shard finished in time"
            time.sleep(0.01)
        if popen.get("start_new_session"):
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()


def _config(tmp_path: Path, **datagen):
    overrides = [
        f"run_root={tmp_path / 'runs'}",
        f"cache_root={tmp_path / 'cache'}",
        "datagen.objects=blocks",
        "datagen.scenes=6",
        "datagen.image_size=96",
        "datagen.min_objects=5",
        "datagen.max_objects=7",
        "datagen.shard_size=2",
        "datagen.workers=1",
    ] + [f"datagen.{k}={v}" for k, v in datagen.items()]
    return config_mod.load_config("smoke", overrides=overrides), overrides


def _run_dir(cfg) -> Path:
    plan = runner.run_stage(STAGES, cfg, "datagen", echo=lambda _: None)
    return plan[-1].run_dir


def _dataset_files(run_dir: Path) -> dict[str, bytes]:
    """Every data file of the dataset; the card (README.md) describes the run, with its times,
    and is not data."""
    root = run_dir / writer.DATASET_DIR
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "README.md"
    }


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    cfg, _ = _config(tmp_path_factory.mktemp("ds"))
    return _run_dir(cfg)


def test_stage_writes_a_valid_dataset(small_dataset):
    dataset = small_dataset / writer.DATASET_DIR
    report = writer.validate_dataset(dataset)
    assert report.ok, report.summary()
    meta = json.loads((dataset / "dataset.json").read_text())
    assert meta["counts"]["scenes"] == 6
    assert sum(meta["counts"][s]["images"] for s in writer.SPLITS) == 6
    stats = json.loads((dataset / "stats.json").read_text())
    assert 5 <= stats["objects_per_scene"]["min"] <= stats["objects_per_scene"]["max"] <= 7
    assert len(list((dataset / "depth").glob("*.png"))) == 6


def test_coco_splits_load_and_ground_truth_scores_ap_one(small_dataset):
    from faster_coco_eval import COCO as FastCOCO
    from faster_coco_eval import COCOeval_faster

    path = small_dataset / writer.DATASET_DIR / "annotations" / "train.json"
    gt = COCO(str(path))
    assert min(gt.getImgIds()) == 1 and min(gt.getAnnIds()) == 1

    def results() -> list[dict]:  # fresh each time: loadRes adds keys to what it is given
        return [
            {
                "image_id": a["image_id"],
                "category_id": 1,
                "segmentation": dict(a["segmentation"]),
                "score": 1.0,
            }
            for a in gt.dataset["annotations"]
        ]

    ev = COCOeval(gt, gt.loadRes(results()), "segm")
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0)
    fast_gt = FastCOCO(str(path))
    fast = COCOeval_faster(fast_gt, fast_gt.loadRes(results()), "segm")
    fast.evaluate()
    fast.accumulate()
    fast.summarize()
    assert fast.stats[0] == pytest.approx(1.0)


def test_rerendering_a_scene_file_gives_the_same_depth(small_dataset):
    dataset = small_dataset / writer.DATASET_DIR
    meta = json.loads((dataset / "dataset.json").read_text())
    cfg = tiny_datagen_config(image_size=96)
    objects_dir = small_dataset.parents[1] / "objects" / meta["object_set"]["objects_run"]
    w = HeapWorker.from_objects_run(objects_dir, cfg, seed=0)
    try:
        scene = json.loads((dataset / "scenes" / "000004.json").read_text())
        frame = w.pose_scene(scene["objects"])
    finally:
        w.close()
    stored = cv2.imread(str(dataset / scene["depth_file"]), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(writer.encode_depth(frame.depth_m, meta["depth_scale_m"]), stored)


def test_dataset_is_identical_with_one_and_two_workers(small_dataset, tmp_path):
    cfg, _ = _config(tmp_path, workers=2)
    two = _run_dir(cfg)
    assert _dataset_files(two) == _dataset_files(small_dataset)


def test_killed_run_resumes_byte_identical(tmp_path):
    _, overrides = _config(tmp_path / "killed", scenes=10)
    cfg = config_mod.load_config("smoke", overrides=overrides)
    # Warm the objects stage so the killed process spends its time in datagen.
    runner.run_stage(STAGES, cfg, "objects", echo=lambda _: None)
    cmd = [sys.executable, "-m", "pipelines.cli", "run", "datagen", "--preset", "smoke"]
    cmd += [a for o in overrides for a in ("--set", o)]
    shards = runner.plan_stage(STAGES, cfg, "datagen")[-1].run_dir / "shards"
    kill_after_first_shard(cmd, shards, tmp_path / "killed.log")
    planned = runner.plan_stage(STAGES, cfg, "datagen")[-1]
    assert planned.state == "partial"
    assert not (planned.run_dir / writer.DATASET_DIR / "dataset.json").exists()

    resumed = _run_dir(cfg)
    lock = json.loads((resumed / "lock.json").read_text())
    assert lock["status"] == "complete" and lock["attempts"] == 2
    assert "resumed 1 time(s)" in (resumed / writer.DATASET_DIR / "README.md").read_text()
    uninterrupted, _ = _config(tmp_path / "whole", scenes=10)
    assert _dataset_files(resumed) == _dataset_files(_run_dir(uninterrupted))


def test_optional_rgb_is_written_with_the_scene(worker, tmp_path):
    cfg = tiny_datagen_config(image_size=256, write_rgb=True)
    record, frame = worker.make_scene(1)
    frame_rgb = worker.renderer.capture(worker.data, rgb=True)
    assert frame_rgb.rgb.shape == (256, 256, 3) and frame_rgb.rgb.dtype == np.uint8
    # Objects have flat type colours that differ from the grey table.
    labelled = frame_rgb.instance_ids > 0
    assert np.abs(frame_rgb.rgb[labelled].astype(int) - frame_rgb.rgb[~labelled].mean(0)).max() > 30
    dataset = tmp_path / "dataset"
    for sub in ("depth", "scenes", "rgb"):
        (dataset / sub).mkdir(parents=True)
    anns = coco.annotate_instances(
        frame.instance_ids, {o["instance_id"]: o["name"] for o in record.objects}
    )
    image, _ = writer.write_scene(dataset, record, frame_rgb, anns, cfg)
    stored = cv2.imread(str(dataset / image["rgb_file"]), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(stored[..., ::-1], frame_rgb.rgb)


@pytest.mark.parametrize("body", ["arch_0", "cylinder_tall_0", "triangle_prism_0"])
def test_unoccluded_silhouette_matches_a_render_of_the_object_alone(worker, body):
    from datagen.generate import silhouette_area

    quat = [0.8, 0.3, -0.4, 0.33]
    obj = {
        "body": body,
        "instance_id": 1,
        "position_m": [0.05, 0.02, 0.04],
        "quaternion_wxyz": quat,
    }
    frame = worker.pose_scene([obj])
    index = _instance_of(worker, body.rsplit("_", 1)[0])
    rendered = np.count_nonzero(frame.instance_ids == 1)
    assert silhouette_area(worker.scene, worker.data, index) == pytest.approx(rendered, rel=0.03)


# --------------------------------------------------------------------------- the simulator core


def test_pose_entries_round_trip_through_the_resolver(worker):
    from datagen.poses import resolve_poses

    worker.random_heap(seed=0, index=2)
    heap, entries = list(worker.active), worker.poses()
    assert [e["body"] for e in entries] == [worker.scene.instances[i].body for i in heap]
    placed = resolve_poses(worker.scene, entries, "test record", "no fix needed")
    assert [p.index for p in placed] == heap
    worker.place(placed)
    assert worker.active == heap
    assert worker.poses() == entries  # placing a record reproduces it exactly


def test_the_resolver_refuses_other_objects_and_other_meshes(worker):
    from datagen.poses import PoseError, pose_entry, resolve_poses

    entry = pose_entry(worker.scene, worker.data, _instance_of(worker, "cube"))
    with pytest.raises(PoseError, match="^rec: object teapot_0 is not in this object set; fix it"):
        resolve_poses(worker.scene, [{**entry, "body": "teapot_0"}], "rec", "fix it")
    with pytest.raises(PoseError, match="cube has asset hash .* made with 000000000000.*; fix it"):
        resolve_poses(worker.scene, [{**entry, "asset_hash": "0" * 64}], "rec", "fix it")
    with pytest.raises(PoseError, match="entry 0 has no position_m"):
        resolve_poses(worker.scene, [{"body": "cube_0", "quaternion_wxyz": [1, 0, 0, 0]}], "r", "")


def test_scene_file_objects_keep_their_key_order(worker, tmp_path):
    # The pose entry is shared with heap files (body first); scene files list name first. Their
    # bytes must not change: datasets are compared byte for byte across runs and resumes.
    record, frame = worker.make_scene(0)
    names = {o["instance_id"]: o["name"] for o in record.objects}
    anns = coco.annotate_instances(frame.instance_ids, names)
    dataset = tmp_path / "dataset"
    for sub in ("depth", "scenes"):
        (dataset / sub).mkdir(parents=True)
    writer.write_scene(dataset, record, frame, anns, worker.cfg)
    scene = json.loads((dataset / "scenes" / "000000.json").read_text())
    assert list(scene["objects"][0]) == [
        "instance_id",
        "name",
        "body",
        "asset_hash",
        "position_m",
        "quaternion_wxyz",
        "unoccluded_pixels",
        "visible_pixels",
        "visible_fraction",
    ]


def test_capture_labels_the_heap_in_its_order(worker):
    from datagen.sim import relabel

    table = np.array([[0, 1, 2], [3, 4, 4]])  # renderer labels: instance index + 1
    np.testing.assert_array_equal(relabel(table, 4, [3, 0], [1, 2]), [[0, 2, 0], [0, 1, 1]])
    worker.random_heap(seed=0, index=1)
    frame = worker.capture(rgb=False)
    assert set(np.unique(frame.instance_ids)) <= set(range(len(worker.active) + 1))
    raw = worker.renderer.capture(worker.data).instance_ids
    for k, index in enumerate(worker.active):
        np.testing.assert_array_equal(frame.instance_ids == k + 1, raw == index + 1)


def test_the_scene_has_only_objects_unless_extended(blocks_assets):
    import mujoco

    from datagen.scene import compile_scene
    from datagen.sim import camera_of

    cfg = tiny_datagen_config()

    def compile_(extend=None):
        return compile_scene(
            blocks_assets, camera_of(cfg), cfg.workspace_size_m, cfg.timestep_s, extend=extend
        )

    plain = compile_()
    assert plain.model.nbody == 1 + len(plain.instances)  # the world and the objects, nothing else
    assert plain.model.nmocap == 0

    def add_probe(spec):
        probe = spec.worldbody.add_body()
        probe.name = "probe"
        probe.add_geom().size = [0.01, 0.0, 0.0]

    extended = compile_(add_probe)
    assert extended.model.nbody == plain.model.nbody + 1
    assert [i.body for i in extended.instances] == [i.body for i in plain.instances]
    probe = mujoco.mj_name2id(extended.model, mujoco.mjtObj.mjOBJ_BODY, "probe")
    probe_geoms = np.flatnonzero(extended.model.geom_bodyid == probe)
    assert probe_geoms.size == 1 and extended.geom_to_instance[probe_geoms[0]] == 0


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="GLFW may work with a display")
def test_a_renderer_after_a_late_backend_choice_says_why():
    # MuJoCo reads MUJOCO_GL when it is imported: choosing the backend afterwards is too late
    # (datagen/gl.py), and the error says so instead of blaming the GL packages.
    script = (
        "import mujoco, datagen\n"
        "from datagen.errors import RenderError\n"
        "from datagen.render import SceneRenderer\n"
        "from datagen.scene import CameraSpec, compile_scene\n"
        "scene = compile_scene([], CameraSpec(0.7, 45.0, 32, 32), 0.4, 0.002)\n"
        "try:\n"
        "    SceneRenderer(scene)\n"
        "except RenderError as exc:\n"
        "    print(exc)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
    )
    assert "mujoco was imported before MUJOCO_GL" in out.stdout, out.stdout + out.stderr
    assert "Import datagen before anything imports mujoco" in out.stdout
