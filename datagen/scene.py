"""Scene description -> MjSpec -> MjModel: the table, the top-view camera and the parked objects.

One model is compiled per worker with every candidate object instance present but "parked"
(collisions off, gravity compensated, far from the workspace); a scene activates the instances it
drops. Measured here: ~10% faster than compiling a model per scene, and the model, hence the
physics, is identical in every worker.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import mujoco
import numpy as np

from datagen.objects import ObjectAsset

HULL_GROUP = 3  # collision hulls: not drawn (MuJoCo draws geom groups 0-2 by default)
VISUAL_GROUP = 0
CONTACT_SOLREF = (0.01, 1.0)  # time constant 0.01 s, critical damping: measured good for clutter
PARK_DISTANCE_M = 50.0  # parked bodies sit this far away, outside every camera view
TABLE_HALF_SIZE_M = 1.0  # the rendered table plane extends well beyond the workspace

# Adds a caller's own bodies (a tool, say) to the scene's spec before it is compiled: the scene
# itself holds only the table, the light, the camera and the objects.
SpecHook = Callable[[mujoco.MjSpec], None]


@dataclass(frozen=True)
class CameraSpec:
    """A top-view pinhole camera looking straight down at the workspace centre."""

    height_m: float
    fov_deg: float  # vertical = horizontal (square pixels, square image)
    width: int
    height: int

    @property
    def focal_px(self) -> float:
        return (self.height / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)

    def intrinsics(self) -> np.ndarray:
        """3x3 K in the OpenCV convention (x right, y down, pixel centres at integer + 0.5)."""
        f = self.focal_px
        return np.array([[f, 0.0, self.width / 2.0], [0.0, f, self.height / 2.0], [0.0, 0.0, 1.0]])

    def camera_to_world(self) -> np.ndarray:
        """4x4 pose of the OpenCV camera frame (z forward = down, y down the image = -world y)."""
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = (0.0, 0.0, self.height_m)
        return pose

    def to_json(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "fov_deg": self.fov_deg,
            "height_m": self.height_m,
            "K": self.intrinsics().tolist(),
            "camera_to_world": self.camera_to_world().tolist(),
            "convention": "OpenCV pinhole; depth is planar z in metres",
        }


@dataclass(frozen=True)
class Instance:
    """One candidate object instance of the compiled model."""

    asset_index: int
    copy: int
    body: str  # the body's name (body_name): how pose records name the instance
    body_id: int
    qpos_adr: int
    qvel_adr: int
    hull_geoms: tuple[int, ...]
    visual_geom: int


@dataclass
class CompiledScene:
    """A compiled model with its instance table (what physics and render need)."""

    model: mujoco.MjModel
    assets: tuple[ObjectAsset, ...]
    instances: tuple[Instance, ...]
    camera: CameraSpec
    camera_id: int
    workspace_size_m: float
    hull_contype: np.ndarray  # compile-time values, restored when an instance is activated
    hull_conaffinity: np.ndarray
    geom_to_instance: np.ndarray  # geom id -> instance index + 1 (0: not an object)

    def instances_of(self, asset_index: int) -> list[int]:
        return [i for i, inst in enumerate(self.instances) if inst.asset_index == asset_index]


def type_colour(index: int) -> tuple[float, float, float, float]:
    """A distinct flat colour per object type (golden-angle hues), for the optional RGB image."""
    hue = (index * 0.618033988749895) % 1.0
    r, g, b = (0.5 + 0.4 * math.cos(2 * math.pi * (hue + k / 3.0)) for k in range(3))
    return (r, g, b, 1.0)


def body_name(asset_name: str, copy: int) -> str:
    """The name of copy `copy` of an asset's body (pose records name instances by it)."""
    return f"{asset_name}_{copy}"


def _copies(assets: Sequence[ObjectAsset], copies: Sequence[int] | None) -> list[int]:
    return list(copies) if copies is not None else [a.max_instances for a in assets]


def _add_mesh(
    spec: mujoco.MjSpec,
    name: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    maxhullvert: int,
    closed: bool = True,
):
    faces = np.asarray(faces, np.int32)
    if not closed:
        # The renderer culls back faces, so an open surface would vanish wherever the camera
        # sees its inside (a bowl from above): give it both sides.
        faces = np.concatenate([faces, faces[:, ::-1]])
    mesh = spec.add_mesh()
    mesh.name = name
    mesh.uservert = np.asarray(vertices, np.float64).ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    mesh.maxhullvert = maxhullvert
    if not closed:  # an open surface has no volume for MuJoCo to compute (a visual mesh only)
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    return mesh


def build_spec(
    assets: Sequence[ObjectAsset],
    camera: CameraSpec,
    workspace_size_m: float,
    timestep_s: float,
    copies: Sequence[int] | None = None,
    extend: SpecHook | None = None,
) -> mujoco.MjSpec:
    """The scene as an MjSpec: plane table, light, camera and `copies[k]` parked instances of
    asset k (default: each asset's max_instances); `extend`, when given, then adds its own
    bodies (they are not object instances)."""
    spec = mujoco.MjSpec()
    spec.modelname = "heap"
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Depth precision depends on the near/far ratio: fix them in metres instead of letting
    # MuJoCo scale them by the (parking-inflated) model extent.
    spec.stat.extent = 1.0
    spec.visual.map.znear = 0.05
    spec.visual.map.zfar = 2.0 * camera.height_m + 1.0
    spec.visual.global_.offwidth = max(camera.width, 640)
    spec.visual.global_.offheight = max(camera.height, 480)

    world = spec.worldbody
    table = world.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_PLANE
    table.size = [TABLE_HALF_SIZE_M, TABLE_HALF_SIZE_M, 0.01]
    table.rgba = [0.55, 0.55, 0.55, 1.0]
    table.solref = list(CONTACT_SOLREF)
    light = world.add_light()
    light.pos = [0.0, 0.0, 2.0]
    light.dir = [0.0, 0.0, -1.0]
    cam = world.add_camera()
    cam.name = "top"
    cam.pos = [0.0, 0.0, camera.height_m]
    cam.fovy = camera.fov_deg  # identity orientation looks down -z with image up = +y

    copies = _copies(assets, copies)
    slot = 0
    for k, asset in enumerate(assets):
        hull_names = []
        for h, (v, f) in enumerate(asset.hulls):
            hull_names.append(f"{asset.name}_hull{h}")
            _add_mesh(spec, hull_names[-1], v, f, asset.max_hull_vertices)
        _add_mesh(
            spec,
            f"{asset.name}_visual",
            asset.visual_vertices,
            asset.visual_faces,
            asset.max_hull_vertices,
            closed=asset.visual_closed,
        )
        for c in range(copies[k]):
            body = world.add_body()
            body.name = body_name(asset.name, c)
            body.pos = [PARK_DISTANCE_M + 0.5 * slot, PARK_DISTANCE_M, 0.0]
            slot += 1
            body.explicitinertial = True
            body.mass = asset.mass_kg
            body.ipos = [0.0, 0.0, 0.0]
            i = asset.inertia_kg_m2
            body.fullinertia = [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]
            body.add_freejoint()
            # Compiled parked: MuJoCo only computes gravity compensation in a model compiled with
            # some (ngravcomp > 0), so park_all's gravcomp = 1 keeps parked bodies still (and
            # asleep, with sleeping on) instead of falling for ever out of sight.
            body.gravcomp = 1.0
            for h, hull_name in enumerate(hull_names):
                geom = body.add_geom()
                geom.name = f"{body.name}_hull{h}"
                geom.type = mujoco.mjtGeom.mjGEOM_MESH
                geom.meshname = hull_name
                geom.group = HULL_GROUP
                geom.friction = [asset.friction, 0.005, 0.0001]
                geom.solref = list(CONTACT_SOLREF)
                geom.rgba = [0.8, 0.3, 0.3, 0.5]
            vis = body.add_geom()
            vis.name = f"{body.name}_visual"
            vis.type = mujoco.mjtGeom.mjGEOM_MESH
            vis.meshname = f"{asset.name}_visual"
            vis.group = VISUAL_GROUP
            vis.contype = 0
            vis.conaffinity = 0
            vis.rgba = list(type_colour(k))
    if extend is not None:
        extend(spec)
    return spec


def compile_scene(
    assets: Sequence[ObjectAsset],
    camera: CameraSpec,
    workspace_size_m: float,
    timestep_s: float,
    copies: Sequence[int] | None = None,
    extend: SpecHook | None = None,
) -> CompiledScene:
    """Compile the scene once; the returned instances start parked (see `park_all`). The
    instance table lists the object bodies in body-id order; bodies `extend` added are left out."""
    spec = build_spec(assets, camera, workspace_size_m, timestep_s, copies, extend)
    model = spec.compile()
    counts = _copies(assets, copies)
    objects = {
        body_name(asset.name, c): (k, c) for k, asset in enumerate(assets) for c in range(counts[k])
    }
    instances = []
    geom_to_instance = np.zeros(model.ngeom, np.int32)
    for body_id in range(1, model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body_id)
        if name not in objects:
            continue  # added by `extend`
        asset_index, copy = objects[name]
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body_id]
        hulls = tuple(g for g in geoms if model.geom_group[g] == HULL_GROUP)
        visual = next(g for g in geoms if model.geom_group[g] == VISUAL_GROUP)
        jnt = model.body_jntadr[body_id]
        instances.append(
            Instance(
                asset_index=asset_index,
                copy=copy,
                body=name,
                body_id=body_id,
                qpos_adr=int(model.jnt_qposadr[jnt]),
                qvel_adr=int(model.jnt_dofadr[jnt]),
                hull_geoms=hulls,
                visual_geom=visual,
            )
        )
        geom_to_instance[list(geoms)] = len(instances)
    return CompiledScene(
        model=model,
        assets=tuple(assets),
        instances=tuple(instances),
        camera=camera,
        camera_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top"),
        workspace_size_m=workspace_size_m,
        hull_contype=model.geom_contype.copy(),
        hull_conaffinity=model.geom_conaffinity.copy(),
        geom_to_instance=geom_to_instance,
    )


def park_all(scene: CompiledScene, data: mujoco.MjData) -> None:
    """Reset the simulation and park every instance: no collisions, gravity compensated, still."""
    model = scene.model
    mujoco.mj_resetData(model, data)  # also clears solver warm-starts: scenes stay independent
    for inst in scene.instances:
        model.geom_contype[list(inst.hull_geoms)] = 0
        model.geom_conaffinity[list(inst.hull_geoms)] = 0
        model.body_gravcomp[inst.body_id] = 1.0


def sleep_enabled(model: mujoco.MjModel) -> bool:
    return bool(model.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP))


def set_sleep(model: mujoco.MjModel, tolerance: float | None) -> None:
    """Turn MuJoCo's island sleeping on at `tolerance` (opt.sleep_tolerance), or off (None)."""
    if tolerance is None:
        model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    else:
        model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        model.opt.sleep_tolerance = tolerance


def wake(scene: CompiledScene, data: mujoco.MjData, index: int) -> None:
    """Wake instance `index` (and the sleeping island it belongs to) if it sleeps. MuJoCo wakes
    a sleeping body on contact with an awake one or on an applied force, not when its pose is
    set by hand: a vanishing applied force (1e-300 N, removed before any step) makes the next
    mj_forward wake it and update its sleep bookkeeping."""
    inst = scene.instances[index]
    if data.tree_asleep[scene.model.body_treeid[inst.body_id]] < 0:
        return  # awake (always, with sleeping off)
    data.qfrc_applied[inst.qvel_adr] = 1e-300
    mujoco.mj_forward(scene.model, data)
    data.qfrc_applied[inst.qvel_adr] = 0.0


@contextmanager
def sleep_set(model: mujoco.MjModel, tolerance: float | None) -> Iterator[None]:
    """Inside the block sleeping is on at `tolerance`, or off (None: MuJoCo wakes all sleeping
    bodies at the next mj_forward or mj_step); the model's sleep setting returns after it."""
    flags, saved = model.opt.enableflags, model.opt.sleep_tolerance
    set_sleep(model, tolerance)
    try:
        yield
    finally:
        model.opt.enableflags, model.opt.sleep_tolerance = flags, saved


def wake_all(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Wake every body and recompute the derived state (mj_forward), so that contacts between
    sleeping bodies, which MuJoCo does not collide, are all present (e.g. to measure
    penetration). With sleeping off this is just mj_forward."""
    with sleep_set(model, None):
        mujoco.mj_forward(model, data)


def activate(
    scene: CompiledScene, data: mujoco.MjData, index: int, pos: np.ndarray, quat: np.ndarray
) -> None:
    """Bring instance `index` into the world at `pos` (m) with orientation `quat` (w, x, y, z),
    at rest and awake."""
    model = scene.model
    inst = scene.instances[index]
    wake(scene, data, index)
    hulls = list(inst.hull_geoms)
    model.geom_contype[hulls] = scene.hull_contype[hulls]
    model.geom_conaffinity[hulls] = scene.hull_conaffinity[hulls]
    model.body_gravcomp[inst.body_id] = 0.0
    data.qpos[inst.qpos_adr : inst.qpos_adr + 3] = pos
    data.qpos[inst.qpos_adr + 3 : inst.qpos_adr + 7] = quat
    data.qvel[inst.qvel_adr : inst.qvel_adr + 6] = 0.0


def set_pose(
    scene: CompiledScene, data: mujoco.MjData, index: int, pos: np.ndarray, quat: np.ndarray
) -> None:
    inst = scene.instances[index]
    data.qpos[inst.qpos_adr : inst.qpos_adr + 3] = pos
    data.qpos[inst.qpos_adr + 3 : inst.qpos_adr + 7] = quat


def pose_of(scene: CompiledScene, data: mujoco.MjData, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion w, x, y, z (4,)) of instance `index`."""
    inst = scene.instances[index]
    q = data.qpos[inst.qpos_adr : inst.qpos_adr + 7]
    return q[:3].copy(), q[3:].copy()
