"""How a built-in shape is made: millimetre construction helpers (manifold3d cross-sections,
extrusions, cylinders, drills) and the finishing step that turns a builder's solid into a
checked mesh in metres.

Every shape is built with manifold3d (2D cross-sections, extrusions, revolutions and exact
booleans), which guarantees a closed, consistently oriented result, and is then handed over as
a ``trimesh.Trimesh`` in metres, translated so that its centre of mass (uniform density) is at
the origin. Builders (`datagen.shape_parts`, `datagen.shape_blocks`) are written in millimetres
(the unit parts are drawn in) and converted to metres once, in `finish`. Each mesh stays under
``MAX_FACES`` triangles because it goes on to convex decomposition and MuJoCo.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold

M_PER_MM = 1e-3
MAX_FACES = 3000
"""Triangle budget per mesh: keeps convex decomposition and MuJoCo compile fast."""

# Circle resolutions. Large round outlines are what the depth camera sees, so they
# get the most segments; small holes barely show at 1024 px and get the fewest.
SEGMENTS_LARGE = 48
SEGMENTS_MEDIUM = 32
SEGMENTS_SMALL = 20

# Cutting tools overshoot the faces they cut through, so that no cut face is
# exactly coplanar with a face of the part (which would leave zero-thickness skins).
OVERSHOOT_MM = 1.0

# How far from the origin a finished mesh's centre of mass may be (float round-off only).
_COM_TOLERANCE_M = 1e-9


class ShapeBuildError(RuntimeError):
    """A builder produced a mesh that is not a valid closed solid (a bug in the builder)."""


@dataclass(frozen=True)
class ShapeSpec:
    """One built-in shape.

    Attributes:
        name: registry key, e.g. ``"l_bracket"``.
        description: one human-readable line.
        density_kg_m3: density of the material the part is usually made of, in kg/m^3.
        build: returns the finished mesh (metres, centred on its centre of mass).
    """

    name: str
    description: str
    density_kg_m3: float
    build: Callable[[], trimesh.Trimesh]

    def __post_init__(self) -> None:
        if not self.density_kg_m3 > 0:
            raise ValueError(
                f"shape {self.name!r}: density_kg_m3 must be positive, got {self.density_kg_m3}"
            )


# ---------------------------------------------------------------------------
# Small geometry helpers (millimetres)
# ---------------------------------------------------------------------------


def polygon(points_mm: Sequence[tuple[float, float]]) -> CrossSection:
    """A simple polygon, accepted in either orientation.

    manifold3d's default fill rule keeps only counter-clockwise regions, so a
    clockwise outline is reversed instead of silently vanishing.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    x, y = pts[:, 0], pts[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    if signed_area < 0:
        pts = pts[::-1]
    return CrossSection([pts])


def rect(x0: float, y0: float, x1: float, y1: float) -> CrossSection:
    return CrossSection.square((x1 - x0, y1 - y0)).translate((x0, y0))


def circle(radius_mm: float, segments: int, x: float = 0.0, y: float = 0.0) -> CrossSection:
    return CrossSection.circle(radius_mm, segments).translate((x, y))


def obround(x0: float, x1: float, y: float, width_mm: float, segments: int) -> CrossSection:
    """A slot along x from centre x0 to centre x1, with round ends."""
    r = width_mm / 2
    return (circle(r, segments, x0, y) + circle(r, segments, x1, y)).hull()


def extrude_xz(profile: CrossSection, length_y_mm: float) -> Manifold:
    """Extrude a profile drawn in the (x, z) plane along +y, over y in [0, length]."""
    # rotate (90, 0, 0) maps local y -> world z and local z -> world -y.
    return profile.extrude(length_y_mm).rotate((90.0, 0.0, 0.0)).translate((0.0, length_y_mm, 0.0))


def cylinder_z(
    radius_mm: float, z0: float, z1: float, segments: int, x: float = 0.0, y: float = 0.0
) -> Manifold:
    return Manifold.cylinder(z1 - z0, radius_mm, -1.0, segments).translate((x, y, z0))


def cylinder_x(
    radius_mm: float,
    x0: float,
    x1: float,
    segments: int,
    y: float = 0.0,
    z: float = 0.0,
    phase_deg: float = 0.0,
) -> Manifold:
    # rotate (0, 90, 0) maps local z -> world x; phase_deg turns the facets about the axis.
    cylinder = Manifold.cylinder(x1 - x0, radius_mm, -1.0, segments).rotate((0.0, 0.0, phase_deg))
    return cylinder.rotate((0.0, 90.0, 0.0)).translate((x0, y, z))


def cylinder_y(
    radius_mm: float, y0: float, y1: float, segments: int, x: float = 0.0, z: float = 0.0
) -> Manifold:
    # rotate (-90, 0, 0) maps local z -> world y.
    cylinder = Manifold.cylinder(y1 - y0, radius_mm, -1.0, segments)
    return cylinder.rotate((-90.0, 0.0, 0.0)).translate((x, y0, z))


def through_hole_z(x: float, y: float, z0: float, z1: float, diameter_mm: float) -> Manifold:
    """A vertical drill that passes through the faces at z0 and z1."""
    return cylinder_z(diameter_mm / 2, z0 - OVERSHOOT_MM, z1 + OVERSHOOT_MM, SEGMENTS_SMALL, x, y)


def countersunk_hole_z(
    x: float, y: float, z0: float, z1: float, diameter_mm: float, sink_diameter_mm: float
) -> Manifold:
    """A through hole with a 90-degree countersink opening at the top face z1."""
    hole_r = diameter_mm / 2
    sink_r = sink_diameter_mm / 2
    # The cone starts inside the drill (radius hole_r / 2) and ends above the face, so it
    # crosses both the drill wall and the top face rather than touching them.
    cone_r_low = hole_r / 2
    cone_r_high = sink_r + OVERSHOOT_MM
    cone_z_low = z1 - (sink_r - cone_r_low)
    cone = Manifold.cylinder(
        cone_r_high - cone_r_low, cone_r_low, cone_r_high, SEGMENTS_SMALL
    ).translate((x, y, cone_z_low))
    return through_hole_z(x, y, z0, z1, diameter_mm) + cone


def union(solids: Sequence[Manifold]) -> Manifold:
    return Manifold.batch_boolean(list(solids), manifold3d.OpType.Add)


def points_on_circle(
    count: int, radius_mm: float, phase_rad: float = 0.0
) -> list[tuple[float, float]]:
    """(x, y) of `count` points evenly spaced on a circle, the first at angle `phase_rad`."""
    angles = np.arange(count) * (2 * math.pi / count) + phase_rad
    return [(radius_mm * math.cos(a), radius_mm * math.sin(a)) for a in angles]


# ---------------------------------------------------------------------------
# Finishing
# ---------------------------------------------------------------------------


def _manifold_arrays(solid: Manifold) -> tuple[np.ndarray, np.ndarray]:
    # to_mesh64 keeps double precision; older manifold3d only has the float32 to_mesh.
    mesh = solid.to_mesh64() if hasattr(solid, "to_mesh64") else solid.to_mesh()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    return vertices, faces


def _check_mesh(mesh: trimesh.Trimesh, name: str) -> None:
    problems = []
    if not np.all(np.isfinite(mesh.vertices)):
        problems.append("non-finite vertices")
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    if not mesh.volume > 0:
        problems.append(f"volume {mesh.volume:.3g} m^3 is not positive")
    if not np.linalg.norm(mesh.center_mass) < _COM_TOLERANCE_M:
        problems.append(f"centre of mass {mesh.center_mass} m is not at the origin")
    if len(mesh.faces) > MAX_FACES:
        problems.append(f"{len(mesh.faces)} faces, over the budget of {MAX_FACES}")
    if problems:
        raise ShapeBuildError(f"shape {name!r}: " + ", ".join(problems))


def finish(build_mm: Callable[[], Manifold], name: str) -> trimesh.Trimesh:
    """Turn a builder's manifold (mm) into a checked mesh in metres, centred on its mass."""
    solid = build_mm()
    if solid.status() != manifold3d.Error.NoError:
        raise ShapeBuildError(f"shape {name!r}: manifold3d reported {solid.status()}")
    vertices_mm, faces = _manifold_arrays(solid)
    # process=True merges duplicate vertices; manifold output rarely has any.
    mesh = trimesh.Trimesh(vertices_mm * M_PER_MM, faces, process=True)
    mesh.apply_translation(-mesh.center_mass)
    _check_mesh(mesh, name)
    return mesh


def shape_spec(
    name: str, description: str, density_kg_m3: float, build_mm: Callable[[], Manifold]
) -> ShapeSpec:
    return ShapeSpec(name, description, density_kg_m3, functools.partial(finish, build_mm, name))
