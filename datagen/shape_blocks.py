"""The builders of the `blocks` set (millimetres): the 8 toy-block shapes of the VPG block set.

Each builder returns a manifold3d solid in millimetres; `datagen.shapes` registers it with its
description and material, and `datagen.shape_tools.finish` turns it into the mesh.
"""

from __future__ import annotations

from collections.abc import Callable

from manifold3d import Manifold

from datagen.shape_tools import (
    OVERSHOOT_MM,
    SEGMENTS_LARGE,
    circle,
    cylinder_z,
    extrude_xz,
    polygon,
    rect,
)


def box_mm(x: float, y: float, z: float) -> Callable[[], Manifold]:
    def build() -> Manifold:
        return Manifold.cube((x, y, z), True)

    return build


def upright_cylinder_mm(diameter: float, height: float) -> Callable[[], Manifold]:
    def build() -> Manifold:
        # 48 is a multiple of 4: polygon vertices land on both axes, so the bounding box
        # matches the nominal diameter exactly.
        return cylinder_z(diameter / 2, 0.0, height, SEGMENTS_LARGE)

    return build


def triangle_prism_mm() -> Manifold:
    base, height, depth = 93.0, 49.0, 50.0
    profile = polygon([(-base / 2, 0), (base / 2, 0), (0, height)])
    return extrude_xz(profile, depth)


def arch_mm() -> Manifold:
    length, depth, height = 100.0, 50.0, 50.0
    tunnel_r, tunnel_wall_h = 20.0, 15.0
    tunnel = rect(-tunnel_r, -OVERSHOOT_MM, tunnel_r, tunnel_wall_h) + circle(
        tunnel_r, SEGMENTS_LARGE, 0.0, tunnel_wall_h
    )
    profile = rect(-length / 2, 0.0, length / 2, height) - tunnel
    return extrude_xz(profile, depth)
