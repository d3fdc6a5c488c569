"""One worker's loop: simulate -> render -> annotate -> write, one shard at a time.

The simulation is datagen.sim's HeapSim (shared with the push environment): scene i is heap i of
the run's seed, so the dataset does not depend on the number of workers, the order in which
shards run, or a resume.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mujoco
import numpy as np

from datagen import coco, writer
from datagen.config import DatagenConfig
from datagen.objects import ObjectAsset, load_assets
from datagen.poses import resolve_poses
from datagen.render import Frame
from datagen.scene import CompiledScene
from datagen.sim import HeapSim

# How to fix a scene file that does not fit the worker's objects (datagen.poses.resolve_poses).
RERENDER_REMEDY = (
    "re-render with the objects run the dataset was made from (dataset.json: "
    "object_set.objects_run)"
)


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


class HeapWorker(HeapSim):
    """One process's dataset maker: a HeapSim that describes, writes and times its scenes."""

    def __init__(self, assets: list[ObjectAsset], cfg: DatagenConfig, seed: int) -> None:
        super().__init__(assets, cfg)
        self.seed = seed
        self.times = PhaseTimes()

    @classmethod
    def from_objects_run(cls, objects_dir: Path, cfg: DatagenConfig, seed: int) -> HeapWorker:
        return cls(load_assets(objects_dir), cfg, seed)

    def make_scene(self, index: int) -> tuple[writer.SceneRecord, Frame]:
        """Simulate, render and describe scene `index` (nothing written yet)."""
        t0 = time.perf_counter()
        heap = self.random_heap(self.seed, index)
        self.times.physics += time.perf_counter() - t0
        self.times.steps += heap.steps
        self.times.rejected += len(heap.rejected)
        self.times.penetrations_m.append(heap.result.max_penetration_m)
        t0 = time.perf_counter()
        frame = self.capture(rgb=self.cfg.write_rgb)  # labels: drop order, 1..n
        self.times.render += time.perf_counter() - t0
        objects = []
        for k, (inst_index, pose) in enumerate(zip(self.active, self.poses(), strict=True)):
            # The scene file's key order (name before body) predates the shared pose entry:
            # keep it, so that datasets stay byte-identical.
            objects.append(
                {
                    "instance_id": k + 1,
                    "name": pose["name"],
                    **pose,
                    "unoccluded_pixels": round(
                        silhouette_area(self.scene, self.data, inst_index), 2
                    ),
                }
            )
        record = writer.SceneRecord(
            index=index,
            seed=[self.seed, index, heap.attempt],
            objects=objects,
            rejected_attempts=heap.rejected,
            physics_steps=heap.result.steps,
            max_penetration_m=heap.result.max_penetration_m,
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
        """Place the listed objects (scene-file entries: pose entries with an instance_id)
        without simulating and capture them, labelled by their instance_id. Re-renders a scene
        file."""
        self.place(resolve_poses(self.scene, objects, "scene file", RERENDER_REMEDY))
        return self.capture(rgb=self.cfg.write_rgb, ids=[o["instance_id"] for o in objects])
