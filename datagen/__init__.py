"""datagen: object sets, heap simulation, rendering and COCO depth datasets (no torch)."""

from datagen.gl import choose_gl_backend

choose_gl_backend()  # before anything imports mujoco
