"""The dataset generator against a PyBullet implementation of the same work, in one run.

    pip install pybullet==3.2.7   # not a toolkit dependency: only this benchmark uses it
    taskset -c 0 .venv/bin/python benchmarks/pybullet_datagen.py [--scenes 20] [--image-size 1024]
        [--out benchmarks/results/datagen_vs_pybullet_1core.json]

Both make the same number of scenes from the same decomposed objects (the paper preset's `parts`
set) under the same rules: 24-32 objects dropped one by one at random orientations over the
drop region from the heap top plus the clearance, a 5 ms step, settling until every dropped
object is below 0.02 m/s and 0.5 rad/s (checked every 10 steps, 600 steps at most per drop,
1,500 at the end), rejection on 1 mm penetration or an object outside the workspace (early
too: an object outside after `early_reject_drops` settled drops in a row rejects the attempt
there); then a
top-view depth image and instance masks at the image size, COCO RLE of every visible object,
the 16-bit depth PNG and the annotations written to disk. The toolkit runs its defaults (which
add sleeping bodies and a rest proof), PyBullet its defaults (50 solver iterations) with
TinyRenderer, the renderer a PyBullet user without a display has. Run it on one core
(`taskset -c 0`): the figure is a same-run ratio, nothing is asserted.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# `datagen` package: drop that entry before importing the toolkit.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import datagen  # noqa: E402, F401  (GL backend before mujoco)
from common.files import write_json_atomic  # noqa: E402
from common.machine import machine  # noqa: E402
from datagen import coco, writer  # noqa: E402
from datagen.config import DatagenConfig  # noqa: E402
from datagen.generate import HeapWorker  # noqa: E402
from datagen.objects import ObjectAsset, load_assets  # noqa: E402
from datagen.physics import random_quaternion, stays_outside  # noqa: E402
from datagen.sim import scene_rng  # noqa: E402
from pipelines import config as config_mod  # noqa: E402
from pipelines import runner  # noqa: E402
from pipelines.stages import STAGES  # noqa: E402

SETTLE_CHECK_EVERY = 10


class BulletHeaps:
    """The generator's drop-settle-check-render loop written for PyBullet (DIRECT mode)."""

    def __init__(self, assets: list[ObjectAsset], cfg: DatagenConfig, mesh_dir: Path) -> None:
        import pybullet

        self.pb = pybullet
        self.cfg = cfg
        self.mesh_dir = mesh_dir
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=cfg.timestep_s, physicsClientId=self.client
        )
        plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=self.client)
        pybullet.createMultiBody(0, plane, physicsClientId=self.client)
        self.assets = assets
        self.radius_m: dict[int, float] = {}  # body id -> bounding radius of its type
        self.steps = 0  # physics steps taken, rejected attempts included
        self.unsettled = 0  # settles that ran out of steps (per drop and final)
        # Shapes are made once per type; bodies once per scene (createMultiBody reuses shapes).
        self.shapes = [self._shapes(a) for a in assets]
        self.view = pybullet.computeViewMatrix([0, 0, cfg.camera_height_m], [0, 0, 0], [0, 1, 0])
        self.near, self.far = 0.05, 2.0 * cfg.camera_height_m + 1.0
        self.projection = pybullet.computeProjectionMatrixFOV(
            cfg.camera_fov_deg, 1.0, self.near, self.far
        )

    def _shapes(self, asset: ObjectAsset) -> tuple[int, int, np.ndarray, np.ndarray]:
        pb = self.pb
        # A compound of convex meshes only loads from files: one OBJ per hull.
        files = []
        for h, (vertices, faces) in enumerate(asset.hulls):
            path = self.mesh_dir / f"{asset.name}_hull{h}.obj"
            lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in np.asarray(vertices)]
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces)]
            path.write_text("\n".join(lines) + "\n")
            files.append(str(path))
        collision = pb.createCollisionShapeArray(
            shapeTypes=[pb.GEOM_MESH] * len(files),
            fileNames=files,
            physicsClientId=self.client,
        )
        visual = pb.createVisualShape(
            pb.GEOM_MESH,
            vertices=asset.visual_vertices.tolist(),
            indices=asset.visual_faces.ravel().tolist(),
            physicsClientId=self.client,
        )
        # PyBullet takes the inertia as principal moments in a rotated inertial frame.
        moments, axes = np.linalg.eigh(asset.inertia_kg_m2)
        if np.linalg.det(axes) < 0:
            axes[:, 2] *= -1
        return collision, visual, moments, _xyzw_of(axes)

    def heap(self, seed: int, index: int) -> tuple[list[int], list[str], int]:
        """Attempts until a heap passes; returns its body ids, their type names, rejections."""
        for attempt in range(self.cfg.max_scene_attempts):
            rng = scene_rng(seed, index, attempt)
            n = int(rng.integers(self.cfg.min_objects, self.cfg.max_objects + 1))
            kinds = self._choose(n, rng)
            bodies, ok = self._drop(kinds, rng)
            if ok:
                return bodies, [self.assets[k].name for k in kinds], attempt
            self.clear(bodies)
        raise RuntimeError(f"scene {index}: no attempt passed")

    def _choose(self, n: int, rng: np.random.Generator) -> list[int]:
        left = {k: a.max_instances for k, a in enumerate(self.assets)}
        kinds = []
        for _ in range(n):
            types = sorted(k for k, c in left.items() if c)
            k = types[int(rng.integers(len(types)))]
            left[k] -= 1
            kinds.append(k)
        return kinds

    def _drop(self, kinds: list[int], rng: np.random.Generator) -> tuple[list[int], bool]:
        pb, cfg, cid = self.pb, self.cfg, self.client
        half = cfg.drop_region_m / 2
        bodies: list[int] = []
        outside: list[set[int]] = []
        for k in kinds:
            asset = self.assets[k]
            collision, visual, moments, inertial_quat = self.shapes[k]
            xy = rng.uniform(-half, half, size=2)
            z = self._top(bodies) + asset.bounding_radius_m + cfg.drop_clearance_m
            w, x, y, zq = random_quaternion(rng)
            body = pb.createMultiBody(
                asset.mass_kg,
                collision,
                visual,
                basePosition=[xy[0], xy[1], z],
                baseOrientation=[x, y, zq, w],
                baseInertialFrameOrientation=inertial_quat,
                physicsClientId=cid,
            )
            pb.changeDynamics(
                body,
                -1,
                lateralFriction=asset.friction,
                localInertiaDiagonal=moments.tolist(),
                physicsClientId=cid,
            )
            self.radius_m[body] = asset.bounding_radius_m
            bodies.append(body)
            settled = self._settle(bodies, cfg.settle_max_steps)
            if cfg.early_reject_drops > 0:  # the toolkit's early rejection, the same rule
                outside.append(set(self._outside(bodies)) if settled else set())
                if stays_outside(outside, cfg.early_reject_drops):
                    return bodies, False
        self._settle(bodies, cfg.final_settle_max_steps)
        return bodies, self._valid(bodies)

    def _top(self, bodies: list[int]) -> float:
        """Highest point of any dropped body's bounding sphere (m); 0 for an empty table."""
        pose = self.pb.getBasePositionAndOrientation
        return max(
            (pose(b, physicsClientId=self.client)[0][2] + self.radius_m[b] for b in bodies),
            default=0.0,
        )

    def _settle(self, bodies: list[int], max_steps: int) -> bool:
        pb, cfg = self.pb, self.cfg
        for _ in range(0, max_steps, SETTLE_CHECK_EVERY):
            for _ in range(SETTLE_CHECK_EVERY):
                pb.stepSimulation(physicsClientId=self.client)
            self.steps += SETTLE_CHECK_EVERY
            speeds = [pb.getBaseVelocity(b, physicsClientId=self.client) for b in bodies]
            lin = max(np.linalg.norm(v) for v, _ in speeds)
            ang = max(np.linalg.norm(w) for _, w in speeds)
            if lin < cfg.settle_linear_velocity_m_s and ang < cfg.settle_angular_velocity_rad_s:
                return True
        self.unsettled += 1
        return False

    def _outside(self, bodies: list[int]) -> list[int]:
        """The bodies whose centre lies outside the workspace square."""
        pb, cid = self.pb, self.client
        half = self.cfg.workspace_size_m / 2
        positions = [pb.getBasePositionAndOrientation(b, physicsClientId=cid)[0] for b in bodies]
        return [
            b for b, (x, y, _) in zip(bodies, positions, strict=True) if max(abs(x), abs(y)) > half
        ]

    def _valid(self, bodies: list[int]) -> bool:
        if self._outside(bodies):
            return False
        depth = [c[8] for c in self.pb.getContactPoints(physicsClientId=self.client)]
        return -min(depth, default=0.0) <= self.cfg.max_penetration_m

    def render(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(depth in metres, segmentation: body id or -1) of the top view."""
        pb = self.pb
        _, _, _, depth_buffer, seg = pb.getCameraImage(
            size,
            size,
            self.view,
            self.projection,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        d = np.asarray(depth_buffer, np.float64).reshape(size, size)
        depth_m = self.far * self.near / (self.far - (self.far - self.near) * d)
        return depth_m, np.asarray(seg, np.int32).reshape(size, size)

    def clear(self, bodies: list[int]) -> None:
        for b in bodies:
            self.pb.removeBody(b, physicsClientId=self.client)


def _xyzw_of(rotation: np.ndarray) -> list[float]:
    """The (x, y, z, w) quaternion of a rotation matrix."""
    w = np.sqrt(max(0.0, 1.0 + np.trace(rotation))) / 2
    if w > 1e-6:
        x = (rotation[2, 1] - rotation[1, 2]) / (4 * w)
        y = (rotation[0, 2] - rotation[2, 0]) / (4 * w)
        z = (rotation[1, 0] - rotation[0, 1]) / (4 * w)
        return [float(x), float(y), float(z), float(w)]
    # A half turn: the axis is the eigenvector of eigenvalue 1.
    values, vectors = np.linalg.eig(rotation)
    axis = np.real(vectors[:, np.argmin(np.abs(values - 1))])
    return [*map(float, axis / np.linalg.norm(axis)), 0.0]


def run_bullet(assets: list[ObjectAsset], cfg: DatagenConfig, out: Path) -> dict:
    heaps = BulletHeaps(assets, cfg, out)
    times = {"physics_s": 0.0, "render_s": 0.0, "encode_write_s": 0.0}
    rejected = 0
    wall0 = time.perf_counter()
    for index in range(cfg.scenes):
        t0 = time.perf_counter()
        bodies, names, attempts = heaps.heap(seed=0, index=index)
        rejected += attempts
        t1 = time.perf_counter()
        depth_m, seg = heaps.render(cfg.image_size)
        t2 = time.perf_counter()
        labels = np.zeros_like(seg)
        for k, b in enumerate(bodies):
            labels[seg == b] = k + 1
        anns = coco.annotate_instances(labels, {k + 1: n for k, n in enumerate(names)})
        depth_png = np.clip(np.round(depth_m / cfg.depth_scale_m), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(out / f"{index:06d}.png"), depth_png)
        coco_anns = [{"id": a.instance_id, "segmentation": a.rle, "bbox": a.bbox} for a in anns]
        (out / f"{index:06d}.json").write_text(json.dumps(coco_anns))
        t3 = time.perf_counter()
        heaps.clear(bodies)
        times["physics_s"] += t1 - t0
        times["render_s"] += t2 - t1
        times["encode_write_s"] += t3 - t2
    wall = time.perf_counter() - wall0
    n = cfg.scenes
    return {
        "scenes_per_hour": round(n / wall * 3600, 1),
        "per_scene_s": {k.removesuffix("_s"): round(v / n, 4) for k, v in times.items()},
        "physics_steps_per_scene": round(heaps.steps / n, 1),
        "ms_per_step": round(1000 * times["physics_s"] / max(heaps.steps, 1), 3),
        "settles_out_of_steps": heaps.unsettled,
        "rejected_attempts": rejected,
    }


def run_toolkit(objects_dir: Path, cfg: DatagenConfig, out: Path) -> dict:
    for sub in ("depth", "scenes", "annotations"):
        (out / writer.DATASET_DIR / sub).mkdir(parents=True, exist_ok=True)
    worker = HeapWorker.from_objects_run(objects_dir, cfg, seed=0)
    wall0 = time.perf_counter()
    for shard in writer.plan_shards(cfg.scenes, cfg.shard_size):
        worker.run_shard(shard, out)
    wall = time.perf_counter() - wall0
    worker.close()
    t = worker.times.as_dict()
    n = cfg.scenes
    return {
        "scenes_per_hour": round(n / wall * 3600, 1),
        "per_scene_s": {
            "physics": round(t["physics_s"] / n, 4),
            "render": round(t["render_s"] / n, 4),
            "encode_write": round((t["encode_s"] + t["write_s"]) / n, 4),
        },
        "physics_steps_per_scene": round(t["steps"] / n, 1),
        "ms_per_step": round(1000 * t["physics_s"] / max(t["steps"], 1), 3),
        "rejected_attempts": t["rejected"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--image-size", type=int, default=1024)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()
    try:
        import pybullet
    except ModuleNotFoundError:
        raise SystemExit(
            "this benchmark compares against PyBullet, which the toolkit does not install: "
            "`pip install pybullet==3.2.7` first"
        ) from None

    cfg = config_mod.load_config("paper", overrides=["datagen.objects=parts"])
    plan = runner.run_stage(STAGES, cfg, "objects", echo=lambda _: None)
    objects_dir = plan[-1].run_dir
    dcfg = replace(cfg.datagen, image_size=args.image_size, scenes=args.scenes, shard_size=5)
    with tempfile.TemporaryDirectory() as tmp:
        toolkit = run_toolkit(objects_dir, dcfg, Path(tmp) / "toolkit")
        bullet_out = Path(tmp) / "bullet"
        bullet_out.mkdir()
        bullet = run_bullet(load_assets(objects_dir), dcfg, bullet_out)
    report = {
        "benchmark": "datagen_vs_pybullet",
        "machine": machine(),
        "pybullet": {"version": "3.2.7", "api": pybullet.getAPIVersion()},
        "objects_fingerprint": plan[-1].fingerprint,
        "image_size": args.image_size,
        "scenes": args.scenes,
        "toolkit": toolkit,
        "pybullet_tinyrenderer": bullet,
        "scenes_per_hour_toolkit_vs_pybullet": round(
            toolkit["scenes_per_hour"] / bullet["scenes_per_hour"], 2
        ),
        "physics_toolkit_vs_pybullet": round(
            bullet["per_scene_s"]["physics"] / toolkit["per_scene_s"]["physics"], 2
        ),
    }
    print(json.dumps(report, indent=2))
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
