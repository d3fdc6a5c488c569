"""Headless OpenGL backend selection. It must run before `mujoco` is first imported, which is why
datagen/__init__.py calls it at import rather than SceneRenderer when it first makes a renderer.

MuJoCo reads MUJOCO_GL once, when `import mujoco` imports mujoco/rendering/classic/gl_context.py,
and picks its GLContext class then; a value set afterwards is ignored. Checked with mujoco 4.1:
importing mujoco with MUJOCO_GL unset, then setting MUJOCO_GL=egl and creating a Renderer, still
uses GLFW, which fails headless ("an OpenGL platform library has not been loaded"). Every datagen
module that imports mujoco is imported through the package, so the package's import is early
enough for datagen itself; code outside it that imports mujoco must import datagen first
(tests/conftest.py and the scripts do). A renderer that fails because mujoco came first says so
(`mujoco_backend`).
"""

from __future__ import annotations

import ctypes.util
import os
import sys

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


def mujoco_backend() -> str:
    """The backend mujoco took from MUJOCO_GL when it was imported ("egl", "osmesa", "glfw"...;
    "not imported" before that): what a renderer will use, whatever MUJOCO_GL says now."""
    mujoco = sys.modules.get("mujoco")
    if mujoco is None:
        return "not imported"
    context = getattr(mujoco, "GLContext", None)  # the class gl_context.py picked at import
    return getattr(context, "__module__", "none").removeprefix("mujoco.")
