"""Top-view capture: planar depth in metres and per-instance labels from one segmentation render."""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from datagen.errors import RenderError
from datagen.gl import GL_PACKAGES, mujoco_backend
from datagen.scene import CompiledScene


@dataclass(frozen=True)
class Frame:
    """One capture of the scene."""

    depth_m: np.ndarray  # (H, W) float32, planar z-depth in metres
    instance_ids: np.ndarray  # (H, W) int32, 0 = table/background, k = instance index + 1
    rgb: np.ndarray | None  # (H, W, 3) uint8, when asked for


class SceneRenderer:
    """One MuJoCo Renderer per worker (creating one costs ~100 ms; close it when done)."""

    def __init__(self, scene: CompiledScene):
        self.scene = scene
        cam = scene.camera
        try:
            self._renderer = mujoco.Renderer(scene.model, height=cam.height, width=cam.width)
        except Exception as exc:  # the GL stack raises several types
            backend = os.environ.get("MUJOCO_GL", "?")
            in_use = mujoco_backend()
            if backend in GL_PACKAGES and in_use != backend:
                raise RenderError(
                    f"cannot create an OpenGL context ({exc}): mujoco was imported before "
                    f"MUJOCO_GL={backend} was set and uses {in_use}. Import datagen before "
                    "anything imports mujoco (datagen/gl.py), or set MUJOCO_GL yourself."
                ) from exc
            raise RenderError(
                f"cannot create an OpenGL context with MUJOCO_GL={backend} ({exc}). Install the "
                f"headless GL packages (apt-get install {GL_PACKAGES.get(backend, GL_PACKAGES['egl'])}) "
                "or try MUJOCO_GL=osmesa (apt-get install libosmesa6)."
            ) from exc

    def capture(self, data: mujoco.MjData, rgb: bool = False) -> Frame:
        r = self._renderer
        r.update_scene(data, camera=self.scene.camera_id)
        r.enable_depth_rendering()
        depth = np.array(r.render(), dtype=np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        # Channel 0 is the object id, channel 1 its type; compare ints, never mjtObj enums
        # element-wise (that costs ~300 ms per image).
        geom_ids = seg[..., 0]
        is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        lookup = self.scene.geom_to_instance
        labels = np.where(
            is_geom & (geom_ids >= 0), lookup[np.clip(geom_ids, 0, len(lookup) - 1)], 0
        )
        colour = np.array(r.render(), dtype=np.uint8) if rgb else None
        return Frame(depth_m=depth, instance_ids=labels.astype(np.int32), rgb=colour)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
