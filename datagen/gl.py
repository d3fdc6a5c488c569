"""Headless OpenGL backend selection (must run before mujoco is first imported)."""

from __future__ import annotations

import ctypes.util
import os

GL_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}


def choose_gl_backend() -> str:
    """MUJOCO_GL when set, else EGL when libEGL is present, else OSMesa (both gave identical
    images here). Returns the backend name."""
    chosen = os.environ.get("MUJOCO_GL")
    if not chosen:
        if ctypes.util.find_library("EGL"):
            chosen = "egl"
        elif ctypes.util.find_library("OSMesa"):
            chosen = "osmesa"
        else:
            chosen = "egl"  # the first render fails with install instructions
        os.environ["MUJOCO_GL"] = chosen
    if chosen in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    return chosen
