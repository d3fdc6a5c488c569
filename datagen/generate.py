"""One worker's loop: populate -> settle -> render -> annotate -> write, one shard at a time.

Scene i's randomness comes only from SeedSequence([seed, i, attempt]) and the model is compiled
identically in every worker, so the dataset does not depend on the number of workers, the order
in which shards run, or a resume.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mujoco
import numpy as np

from datagen import coco, physics, writer
from datagen.config import DatagenConfig
from datagen.errors import SimulationError
from datagen.objects import ObjectAsset, load_assets
from datagen.render import Frame, SceneRenderer
from datagen.scene import CameraSpec, CompiledScene, compile_scene, pose_of


def scene_rng(seed: int, index: int, attempt: int) -> np.random.Generator:
    """The generator of scene `index`'s attempt `attempt`: a function of these three alone."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, attempt]))


def camera_of(cfg: DatagenConfig) -> CameraSpec:
    return CameraSpec(cfg.camera_height_m, cfg.camera_fov_deg, cfg.image_size, cfg.image_size)


@dataclass
class PhaseTimes:
    """Seconds spent per phase (summed over scenes)."""

    physics: float = 0.0
    render: float = 0.0
    encode: float = 0.0
    write: float = 0.0
    scenes: int = 0
    rejected: int = 0
    steps: int = 0
    penetrations_m: list[float] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "physics_s": self.physics,
            "render_s": self.render,
            "encode_s": self.encode,
            "write_s": self.write,
            "scenes": self.scenes,
            "rejected": self.rejected,
            "steps": self.steps,
            "max_penetration_m": max(self.penetrations_m, default=0.0),
            "mean_penetration_m": float(np.mean(self.penetrations_m))
            if self.penetrations_m
            else 0.0,
        }


SILHOUETTE_SUPERSAMPLE = 4  # cv2 fills boundary pixels too; at 4x that bias is ~1% of the area


def silhouette_area(scene: CompiledScene, data: mujoco.MjData, index: int) -> float:
    """Pixels instance `index` would cover if nothing occluded it: its visual mesh projected
    through the camera and rasterised at 4x4 supersampling over its own bounding box (cheaper
    than one extra render per object). Measured within ~1% of the renderer's own count."""
    inst = scene.instances[index]
    asset = scene.assets[inst.asset_index]
    world = (
        asset.visual_vertices @ data.xmat[inst.body_id].reshape(3, 3).T + data.xpos[inst.body_id]
    )
    cam = scene.camera
    depth = cam.height_m - world[:, 2]
    f = cam.focal_px
    ss = SILHOUETTE_SUPERSAMPLE
    # OpenCV camera: x right = +X, y down = -Y. Sub-pixel centres sit at integer + 0.5.
    u = (f * world[:, 0] / depth + cam.width / 2.0) * ss - 0.5
    v = (-f * world[:, 1] / depth + cam.height / 2.0) * ss - 0.5
    lo = np.maximum(np.floor([u.min(), v.min()]).astype(int), 0)
    hi = np.minimum(np.ceil([u.max(), v.max()]).astype(int) + 1, [cam.width * ss, cam.height * ss])
    if np.any(hi <= lo):
        return 0.0  # entirely outside the image
    shift = 4  # fixed-point bits of cv2's rasteriser
    pts = np.round((np.stack([u, v], axis=1) - lo) * (1 << shift)).astype(np.int32)
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    # One fillConvexPoly per triangle: fillPoly on all of them at once applies an even-odd rule,
    # so overlapping front and back faces would cancel out.
    for triangle in pts[asset.visual_faces]:
        cv2.fillConvexPoly(mask, triangle, 1, lineType=cv2.LINE_8, shift=shift)
    return float(np.count_nonzero(mask)) / (ss * ss)


class HeapWorker:
    """Everything one process needs to make scenes: the compiled model, its data, a renderer."""

    def __init__(
        self,
        assets: list[ObjectAsset],
        cfg: DatagenConfig,
        seed: int,
        pusher: bool = False,
    ):
        self.cfg = cfg
        self.seed = seed
        self.scene = compile_scene(
            assets,
            camera_of(cfg),
            cfg.workspace_size_m,
            cfg.timestep_s,
            pusher=pusher,
        )
        self.data = mujoco.MjData(self.scene.model)
        self.renderer = SceneRenderer(self.scene)
        self.params = physics.SettleParams.from_config(cfg)
        self.times = PhaseTimes()

    @classmethod
    def from_objects_run(cls, objects_dir: Path, cfg: DatagenConfig, seed: int) -> HeapWorker:
        return cls(load_assets(objects_dir), cfg, seed)

    def close(self) -> None:
        self.renderer.close()

    def simulate(self, index: int) -> tuple[physics.HeapResult, list[dict], int]:
        """Simulate scene `index` until an attempt passes the stability checks.
        Returns (result, rejected attempts, attempt number used)."""
        rejected: list[dict] = []
        for attempt in range(self.cfg.max_scene_attempts):
            rng = scene_rng(self.seed, index, attempt)
            n = int(rng.integers(self.cfg.min_objects, self.cfg.max_objects + 1))
            chosen = physics.choose_instances(self.scene, n, rng)
            t0 = time.perf_counter()
            result = physics.drop_and_settle(self.scene, self.data, chosen, self.params, rng)
            self.times.physics += time.perf_counter() - t0
            self.times.steps += result.steps
            if result.ok:
                self.times.penetrations_m.append(result.max_penetration_m)
                return result, rejected, attempt
            self.times.rejected += 1
            rejected.append({"attempt": attempt, "reason": result.reason})
        reasons = ", ".join(r["reason"] for r in rejected)
        raise SimulationError(
            f"scene {index}: all {self.cfg.max_scene_attempts} attempts failed the stability checks "
            f"({reasons}). Lower datagen.max_objects, enlarge datagen.workspace_size_m relative to "
            "datagen.drop_region_m, raise datagen.final_settle_max_steps, or raise "
            "datagen.max_scene_attempts."
        )

    def make_scene(self, index: int) -> tuple[writer.SceneRecord, Frame]:
        """Simulate, render and describe scene `index` (nothing written yet)."""
        result, rejected, attempt = self.simulate(index)
        t0 = time.perf_counter()
        frame = self.renderer.capture(self.data, rgb=self.cfg.write_rgb)
        self.times.render += time.perf_counter() - t0
        objects = []
        for k, inst_index in enumerate(result.instances):
            inst = self.scene.instances[inst_index]
            asset = self.scene.assets[inst.asset_index]
            pos, quat = pose_of(self.scene, self.data, inst_index)
            objects.append(
                {
                    "instance_id": k + 1,
                    "name": asset.name,
                    "body": f"{asset.name}_{inst.copy}",
                    "asset_hash": asset.asset_hash,
                    "position_m": [float(x) for x in pos],
                    "quaternion_wxyz": [float(x) for x in quat],
                    "unoccluded_pixels": round(
                        silhouette_area(self.scene, self.data, inst_index), 2
                    ),
                }
            )
        # Renderer labels are instance-table indices + 1; relabel to drop order (1..n).
        relabel = np.zeros(len(self.scene.instances) + 1, np.int32)
        for k, inst_index in enumerate(result.instances):
            relabel[inst_index + 1] = k + 1
        frame = Frame(
            depth_m=frame.depth_m, instance_ids=relabel[frame.instance_ids], rgb=frame.rgb
        )
        record = writer.SceneRecord(
            index=index,
            seed=[self.seed, index, attempt],
            objects=objects,
            rejected_attempts=rejected,
            physics_steps=result.steps,
            max_penetration_m=result.max_penetration_m,
        )
        return record, frame

    def run_shard(self, shard: writer.Shard, run_dir: Path) -> dict:
        """Make and write every scene of a shard, then its shard file (the resume marker)."""
        dataset_dir = Path(run_dir) / writer.DATASET_DIR
        scenes, stats = [], []
        for index in shard.scene_indices:
            record, frame = self.make_scene(index)
            t0 = time.perf_counter()
            names = {o["instance_id"]: o["name"] for o in record.objects}
            full = {o["instance_id"]: o["unoccluded_pixels"] for o in record.objects}
            anns = coco.annotate_instances(frame.instance_ids, names, full)
            self.times.encode += time.perf_counter() - t0
            t0 = time.perf_counter()
            image, scene_anns = writer.write_scene(dataset_dir, record, frame, anns, self.cfg)
            self.times.write += time.perf_counter() - t0
            scenes.append((image, scene_anns))
            stats.append(writer.scene_stats(record, anns))
            self.times.scenes += 1
        return writer.write_shard(run_dir, shard, scenes, stats)

    def pose_scene(self, objects: list[dict]) -> Frame:
        """Place the listed objects (scene-file entries: body, position_m, quaternion_wxyz) without
        simulating and capture them, labelled by their instance_id. Re-renders a scene file."""
        from datagen.scene import activate, park_all

        park_all(self.scene, self.data)
        by_body = {
            f"{self.scene.assets[inst.asset_index].name}_{inst.copy}": i
            for i, inst in enumerate(self.scene.instances)
        }
        relabel = np.zeros(len(self.scene.instances) + 1, np.int32)
        for obj in objects:
            if obj["body"] not in by_body:
                raise SimulationError(
                    f"scene object {obj['body']} is not in this object set; re-render with the "
                    "objects run the dataset was made from (dataset.json: object_set.objects_run)"
                )
            index = by_body[obj["body"]]
            activate(
                self.scene,
                self.data,
                index,
                np.array(obj["position_m"]),
                np.array(obj["quaternion_wxyz"]),
            )
            relabel[index + 1] = obj["instance_id"]
        mujoco.mj_forward(self.scene.model, self.data)
        frame = self.renderer.capture(self.data, rgb=self.cfg.write_rgb)
        return Frame(depth_m=frame.depth_m, instance_ids=relabel[frame.instance_ids], rgb=frame.rgb)
