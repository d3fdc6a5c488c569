"""Deterministic procedural meshes for the two built-in object sets.

``parts`` stands in for the INRIA industrial-parts set used by Push-to-See:
18 textureless, mostly non-convex metal and plastic parts, 3-10 cm in their
largest extent, seven of them flat (at most 1 cm thick) with small depth
features (bosses, ribs, countersinks) that make depth-only segmentation hard.
``blocks`` are the 8 toy-block shapes of the VPG block set.

Every shape is built with manifold3d (2D cross-sections, extrusions,
revolutions and exact booleans), which guarantees a closed, consistently
oriented result, and is then handed over as a ``trimesh.Trimesh`` in metres,
translated so that its centre of mass (uniform density) is at the origin.
Nothing here is random: a shape has the same vertices and faces on every call.

Builders are written in millimetres (the unit parts are drawn in) and
converted to metres once, in ``_finish``. Each mesh stays under
``MAX_FACES`` triangles because it goes on to convex decomposition and MuJoCo.
"""

from __future__ import annotations

import difflib
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold

from datagen.errors import ObjectSetError

__all__ = [
    "BLOCKS",
    "BUILTIN_SETS",
    "MAX_FACES",
    "PARTS",
    "ShapeBuildError",
    "ShapeSpec",
    "UnknownShapeError",
    "build_shape",
]

M_PER_MM = 1e-3
MAX_FACES = 3000
"""Triangle budget per mesh: keeps convex decomposition and MuJoCo compile fast."""

# Circle resolutions. Large round outlines are what the depth camera sees, so they
# get the most segments; small holes barely show at 1024 px and get the fewest.
_SEGMENTS_LARGE = 48
_SEGMENTS_MEDIUM = 32
_SEGMENTS_SMALL = 20

# Cutting tools overshoot the faces they cut through, so that no cut face is
# exactly coplanar with a face of the part (which would leave zero-thickness skins).
_OVERSHOOT_MM = 1.0

# How far from the origin a finished mesh's centre of mass may be (float round-off only).
_COM_TOLERANCE_M = 1e-9


class UnknownShapeError(ObjectSetError, KeyError):
    """An object set or shape name that is not built in (a failed registry look-up)."""

    def __str__(self) -> str:
        # KeyError would repr() the message and show it in quotes.
        return str(self.args[0]) if self.args else ""


class ShapeBuildError(RuntimeError):
    """A builder produced a mesh that is not a valid closed solid (a bug in this module)."""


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


def _polygon(points_mm: Sequence[tuple[float, float]]) -> CrossSection:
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


def _rect(x0: float, y0: float, x1: float, y1: float) -> CrossSection:
    return CrossSection.square((x1 - x0, y1 - y0)).translate((x0, y0))


def _circle(radius_mm: float, segments: int, x: float = 0.0, y: float = 0.0) -> CrossSection:
    return CrossSection.circle(radius_mm, segments).translate((x, y))


def _obround(x0: float, x1: float, y: float, width_mm: float, segments: int) -> CrossSection:
    """A slot along x from centre x0 to centre x1, with round ends."""
    r = width_mm / 2
    return (_circle(r, segments, x0, y) + _circle(r, segments, x1, y)).hull()


def _extrude_xz(profile: CrossSection, length_y_mm: float) -> Manifold:
    """Extrude a profile drawn in the (x, z) plane along +y, over y in [0, length]."""
    # rotate (90, 0, 0) maps local y -> world z and local z -> world -y.
    return profile.extrude(length_y_mm).rotate((90.0, 0.0, 0.0)).translate((0.0, length_y_mm, 0.0))


def _cylinder_z(
    radius_mm: float, z0: float, z1: float, segments: int, x: float = 0.0, y: float = 0.0
) -> Manifold:
    return Manifold.cylinder(z1 - z0, radius_mm, -1.0, segments).translate((x, y, z0))


def _cylinder_x(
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


def _cylinder_y(
    radius_mm: float, y0: float, y1: float, segments: int, x: float = 0.0, z: float = 0.0
) -> Manifold:
    # rotate (-90, 0, 0) maps local z -> world y.
    cylinder = Manifold.cylinder(y1 - y0, radius_mm, -1.0, segments)
    return cylinder.rotate((-90.0, 0.0, 0.0)).translate((x, y0, z))


def _through_hole_z(x: float, y: float, z0: float, z1: float, diameter_mm: float) -> Manifold:
    """A vertical drill that passes through the faces at z0 and z1."""
    return _cylinder_z(
        diameter_mm / 2, z0 - _OVERSHOOT_MM, z1 + _OVERSHOOT_MM, _SEGMENTS_SMALL, x, y
    )


def _countersunk_hole_z(
    x: float, y: float, z0: float, z1: float, diameter_mm: float, sink_diameter_mm: float
) -> Manifold:
    """A through hole with a 90-degree countersink opening at the top face z1."""
    hole_r = diameter_mm / 2
    sink_r = sink_diameter_mm / 2
    # The cone starts inside the drill (radius hole_r / 2) and ends above the face, so it
    # crosses both the drill wall and the top face rather than touching them.
    cone_r_low = hole_r / 2
    cone_r_high = sink_r + _OVERSHOOT_MM
    cone_z_low = z1 - (sink_r - cone_r_low)
    cone = Manifold.cylinder(
        cone_r_high - cone_r_low, cone_r_low, cone_r_high, _SEGMENTS_SMALL
    ).translate((x, y, cone_z_low))
    return _through_hole_z(x, y, z0, z1, diameter_mm) + cone


def _union(solids: Sequence[Manifold]) -> Manifold:
    return Manifold.batch_boolean(list(solids), manifold3d.OpType.Add)


# ---------------------------------------------------------------------------
# parts (millimetres)
# ---------------------------------------------------------------------------


def _l_bracket_mm() -> Manifold:
    thickness, width = 5.0, 30.0
    profile = _polygon(
        [(0, 0), (50, 0), (50, thickness), (thickness, thickness), (thickness, 40), (0, 40)]
    )
    body = _extrude_xz(profile, width)
    base_hole = _through_hole_z(32.0, width / 2, 0.0, thickness, 6.6)
    wall_hole = _cylinder_x(
        3.3, -_OVERSHOOT_MM, thickness + _OVERSHOOT_MM, _SEGMENTS_SMALL, y=width / 2, z=27.0
    )
    return body - base_hole - wall_hole


def _u_channel_mm() -> Manifold:
    width, height, wall, length = 40.0, 25.0, 4.0, 70.0
    profile = _polygon(
        [
            (0, 0),
            (width, 0),
            (width, height),
            (width - wall, height),
            (width - wall, wall),
            (wall, wall),
            (wall, height),
            (0, height),
        ]
    )
    body = _extrude_xz(profile, length)
    holes = [_through_hole_z(width / 2, y, 0.0, wall, 6.6) for y in (18.0, length - 18.0)]
    return body - _union(holes)


def _t_profile_mm() -> Manifold:
    flange_w, flange_t, stem_t, stem_h, length = 40.0, 5.0, 5.0, 30.0, 60.0
    profile = _polygon(
        [
            (-stem_t / 2, 0),
            (stem_t / 2, 0),
            (stem_t / 2, stem_h),
            (flange_w / 2, stem_h),
            (flange_w / 2, stem_h + flange_t),
            (-flange_w / 2, stem_h + flange_t),
            (-flange_w / 2, stem_h),
            (-stem_t / 2, stem_h),
        ]
    )
    return _extrude_xz(profile, length)


def _flanged_tube_mm() -> Manifold:
    bore_r, tube_r, flange_r, flange_t, length = 7.0, 10.0, 22.5, 5.0, 50.0
    profile = _polygon(
        [
            (bore_r, 0),
            (flange_r, 0),
            (flange_r, flange_t),
            (tube_r, flange_t),
            (tube_r, length),
            (bore_r, length),
        ]
    )
    body = profile.revolve(_SEGMENTS_LARGE)
    bolt_circle_r = 16.5
    holes = [
        _through_hole_z(
            bolt_circle_r * math.cos(a), bolt_circle_r * math.sin(a), 0.0, flange_t, 5.5
        )
        for a in np.arange(4) * (math.pi / 2) + math.pi / 4
    ]
    return body - _union(holes)


def _hex_nut_mm() -> Manifold:
    # M20 nut: 30 mm across flats, 16 mm thick, bore at the thread's minor diameter.
    across_flats, thickness, bore_d = 30.0, 16.0, 17.5
    corner_r = across_flats / math.sqrt(3.0)
    hexagon = _polygon(
        [(corner_r * math.cos(a), corner_r * math.sin(a)) for a in np.arange(6) * (math.pi / 3)]
    )
    prism = hexagon.extrude(thickness) - _cylinder_z(
        bore_d / 2, -_OVERSHOOT_MM, thickness + _OVERSHOOT_MM, _SEGMENTS_MEDIUM
    )
    # 30-degree chamfer on both faces: intersect with a double cone of revolution.
    face_r, chamfer_h = across_flats / 2 - 0.5, 3.0
    full_r = corner_r + 0.5
    chamfer = _polygon(
        [
            (0, 0),
            (face_r, 0),
            (full_r, chamfer_h),
            (full_r, thickness - chamfer_h),
            (face_r, thickness),
            (0, thickness),
        ]
    ).revolve(_SEGMENTS_LARGE)
    # Turn the cone by half a facet: unturned, its facet edges pass exactly through the
    # hexagon's corners and the intersection leaves vertices 1e-9 mm apart.
    chamfer = chamfer.rotate((0.0, 0.0, 180.0 / _SEGMENTS_LARGE))
    return prism ^ chamfer


def _washer_mm() -> Manifold:
    # M20 plain washer.
    outline = _circle(37.0 / 2, _SEGMENTS_LARGE) - _circle(21.0 / 2, _SEGMENTS_MEDIUM)
    return outline.extrude(3.0)


def _gear_outline(teeth: int, root_r: float, pitch_r: float, tip_r: float) -> CrossSection:
    """Trapezoidal teeth with a kink at the pitch circle: a cheap stand-in for involutes."""
    pitch_angle = 2 * math.pi / teeth
    # (fraction of the angular pitch, radius) from one root corner of a tooth to the other.
    flank = [
        (-0.34, root_r),
        (-0.25, pitch_r),
        (-0.14, tip_r),
        (0.14, tip_r),
        (0.25, pitch_r),
        (0.34, root_r),
    ]
    points = [
        (r * math.cos((k + f) * pitch_angle), r * math.sin((k + f) * pitch_angle))
        for k in range(teeth)
        for f, r in flank
    ]
    return _polygon(points)


def _spur_gear_mm() -> Manifold:
    # 14 teeth, module 3: pitch diameter 42 mm, tip 48 mm; nylon, 8 mm face width.
    module, teeth, thickness = 3.0, 14, 8.0
    pitch_r = module * teeth / 2
    outline = _gear_outline(teeth, pitch_r - 1.25 * module, pitch_r, pitch_r + module)
    bore = _circle(5.0, _SEGMENTS_MEDIUM) + _rect(0.0, -1.5, 6.5, 1.5)
    lightening = [
        _circle(3.0, _SEGMENTS_SMALL, 11.5 * math.cos(a), 11.5 * math.sin(a))
        for a in np.arange(5) * (2 * math.pi / 5) + math.pi / 5
    ]
    return (outline - bore - CrossSection.batch_boolean(lightening, manifold3d.OpType.Add)).extrude(
        thickness
    )


def _spring_clip_mm() -> Manifold:
    outer_r, inner_r, height, opening_half_deg = 20.0, 16.0, 6.0, 35.0
    # One polygon (outer arc, round tip, inner arc, round tip) rather than a ring minus a
    # wedge plus two discs: the discs would touch both ring circles tangentially and leave
    # slivers a few micrometres long.
    start, stop = math.radians(opening_half_deg), 2 * math.pi - math.radians(opening_half_deg)
    arc_steps = round(_SEGMENTS_LARGE * (stop - start) / (2 * math.pi))
    tip_steps = _SEGMENTS_SMALL // 2
    mid_r, tip_r = (outer_r + inner_r) / 2, (outer_r - inner_r) / 2

    def tip(at: float, turn: float) -> list[tuple[float, float]]:
        # Half circle around the wall's mid-line at angle `at`, excluding its two ends.
        cx, cy = mid_r * math.cos(at), mid_r * math.sin(at)
        return [
            (cx + tip_r * math.cos(at + turn * t), cy + tip_r * math.sin(at + turn * t))
            for t in np.linspace(0.0, math.pi, tip_steps + 1)[1:-1]
        ]

    outer = [
        (outer_r * math.cos(t), outer_r * math.sin(t))
        for t in np.linspace(start, stop, arc_steps + 1)
    ]
    inner = [
        (inner_r * math.cos(t), inner_r * math.sin(t))
        for t in np.linspace(stop, start, arc_steps + 1)
    ]
    outline = outer + tip(stop, 1.0) + inner + tip(start, -1.0)[::-1]
    return _polygon(outline).extrude(height)


def _pipe_elbow_mm() -> Manifold:
    outer_r, inner_r, bend_r, stub_len = 11.0, 8.0, 28.0, 12.0
    annulus = (_circle(outer_r, _SEGMENTS_MEDIUM) - _circle(inner_r, _SEGMENTS_MEDIUM)).translate(
        (bend_r, 0.0)
    )
    # A quarter revolution in 12 steps (the step count is per revolved angle, not per 360).
    bend = annulus.revolve(_SEGMENTS_LARGE // 4, 90.0)
    # The bend starts in the plane y = 0; this stub continues it along -y with the very same
    # cross-section, so the two share their end ring exactly.
    stub_a = annulus.extrude(stub_len).rotate((90.0, 0.0, 0.0))
    # The bend is symmetric about the plane x = y: mirror the stub to the other end.
    stub_b = stub_a.mirror((1.0, -1.0, 0.0))
    return _union([bend, stub_a, stub_b])


def _stepped_block_mm() -> Manifold:
    step_len, step_h, width = 20.0, 10.0, 30.0
    profile = _polygon(
        [
            (0, 0),
            (3 * step_len, 0),
            (3 * step_len, step_h),
            (2 * step_len, step_h),
            (2 * step_len, 2 * step_h),
            (step_len, 2 * step_h),
            (step_len, 3 * step_h),
            (0, 3 * step_h),
        ]
    )
    body = _extrude_xz(profile, width)
    holes = [
        _through_hole_z(2.5 * step_len, width / 2, 0.0, step_h, 8.0),
        _through_hole_z(1.5 * step_len, width / 2, 0.0, 2 * step_h, 6.0),
    ]
    return body - _union(holes)


def _angle_plate_with_ribs_mm() -> Manifold:
    # A flat L-shaped corner plate, 4 mm thick, with a 3 mm stiffening rib along each leg.
    plate_t, rib_h, leg_w, rib_w = 4.0, 3.0, 18.0, 3.0
    plan = _polygon([(0, 0), (70, 0), (70, leg_w), (leg_w, leg_w), (leg_w, 50), (0, 50)])
    plate = plan.extrude(plate_t)
    c = leg_w / 2
    ribs = (
        (
            _rect(3.0, c - rib_w / 2, 55.0, c + rib_w / 2)
            + _rect(c - rib_w / 2, 3.0, c + rib_w / 2, 37.0)
        )
        .extrude(rib_h)
        .translate((0.0, 0.0, plate_t))
    )
    holes = [
        _countersunk_hole_z(63.0, c, 0.0, plate_t, 4.5, 8.5),
        _countersunk_hole_z(c, 44.0, 0.0, plate_t, 4.5, 8.5),
    ]
    return _union([plate, ribs]) - _union(holes)


def _slotted_plate_mm() -> Manifold:
    length, width, thickness, chamfer = 80.0, 40.0, 5.0, 5.0
    plan = _polygon(
        [
            (chamfer, 0),
            (length - chamfer, 0),
            (length, chamfer),
            (length, width - chamfer),
            (length - chamfer, width),
            (chamfer, width),
            (0, width - chamfer),
            (0, chamfer),
        ]
    )
    slots = [_obround(18.0, 62.0, y, 6.0, _SEGMENTS_SMALL) for y in (12.0, width - 12.0)]
    plate = (plan - slots[0] - slots[1]).extrude(thickness)
    holes = [
        _countersunk_hole_z(x, width / 2, 0.0, thickness, 4.5, 9.0) for x in (7.0, length - 7.0)
    ]
    return plate - _union(holes)


def _flange_disc_mm() -> Manifold:
    bore_r, boss_r, disc_r, disc_t, boss_h = 6.0, 13.0, 30.0, 5.0, 3.0
    profile = _polygon(
        [
            (bore_r, 0),
            (disc_r, 0),
            (disc_r, disc_t),
            (boss_r, disc_t),
            (boss_r, disc_t + boss_h),
            (bore_r, disc_t + boss_h),
        ]
    )
    body = profile.revolve(_SEGMENTS_LARGE)
    bolt_circle_r = 22.0
    holes = [
        _through_hole_z(bolt_circle_r * math.cos(a), bolt_circle_r * math.sin(a), 0.0, disc_t, 6.6)
        for a in np.arange(6) * (math.pi / 3)
    ]
    return body - _union(holes)


def _hinge_leaf_mm() -> Manifold:
    leaf_len, leaf_w, leaf_t, knuckle_r, pin_r = 50.0, 28.0, 3.0, 4.0, 1.5
    # The leaf sits on the knuckle's mid-plane, so the part is symmetric in z.
    leaf = _rect(0.0, 0.0, leaf_len, leaf_w).extrude(leaf_t).translate((0.0, 0.0, -leaf_t / 2))
    # Half-facet phase: unturned, a facet vertex sits 0.03 mm from the leaf's faces and the
    # union leaves 0.03 mm edges there.
    knuckle = _cylinder_x(
        knuckle_r, 0.0, leaf_len, _SEGMENTS_MEDIUM, y=leaf_w, phase_deg=180.0 / _SEGMENTS_MEDIUM
    )
    body = _union([leaf, knuckle])
    # Gaps where the mating leaf's knuckles go, with 0.5 mm clearance around them.
    clearance = knuckle_r + 0.5
    gaps = [
        Manifold.cube((10.0, 2 * clearance + _OVERSHOOT_MM, 2 * clearance)).translate(
            (x0, leaf_w - clearance, -clearance)
        )
        for x0 in (10.0, 30.0)
    ]
    pin = _cylinder_x(pin_r, -_OVERSHOOT_MM, leaf_len + _OVERSHOOT_MM, _SEGMENTS_SMALL, y=leaf_w)
    screws = [
        _countersunk_hole_z(x, 11.0, -leaf_t / 2, leaf_t / 2, 3.5, 6.5) for x in (10.0, 25.0, 40.0)
    ]
    return body - _union([*gaps, pin, *screws])


def _pulley_mm() -> Manifold:
    # V-belt pulley: 50 mm rim with a 40-degree groove, recessed web, long hub.
    profile = _polygon(
        [
            (5, -3),
            (9, -3),
            (9, 4),
            (15, 4),
            (15, 0),
            (25, 0),
            (25, 3.5),
            (19.5, 6),
            (19.5, 8),
            (25, 10.5),
            (25, 14),
            (15, 14),
            (15, 10),
            (9, 10),
            (9, 17),
            (5, 17),
        ]
    )
    return profile.revolve(_SEGMENTS_LARGE)


def _i_beam_segment_mm() -> Manifold:
    height, flange_w, flange_t, web_t, length = 40.0, 30.0, 5.0, 4.0, 70.0
    fw, wt = flange_w / 2, web_t / 2
    profile = _polygon(
        [
            (-fw, 0),
            (fw, 0),
            (fw, flange_t),
            (wt, flange_t),
            (wt, height - flange_t),
            (fw, height - flange_t),
            (fw, height),
            (-fw, height),
            (-fw, height - flange_t),
            (-wt, height - flange_t),
            (-wt, flange_t),
            (-fw, flange_t),
        ]
    )
    return _extrude_xz(profile, length)


def _cross_connector_mm() -> Manifold:
    outer_r, inner_r, arm_len = 9.0, 6.0, 25.0
    outer = _union(
        [
            _cylinder_x(outer_r, -arm_len, arm_len, _SEGMENTS_MEDIUM),
            _cylinder_y(outer_r, -arm_len, arm_len, _SEGMENTS_MEDIUM),
        ]
    )
    reach = arm_len + _OVERSHOOT_MM
    inner = _union(
        [
            _cylinder_x(inner_r, -reach, reach, _SEGMENTS_MEDIUM),
            _cylinder_y(inner_r, -reach, reach, _SEGMENTS_MEDIUM),
        ]
    )
    return outer - inner


def _shaft_with_collar_mm() -> Manifold:
    shaft_r, collar_r, length, chamfer = 5.0, 11.0, 80.0, 1.0
    collar_z0, collar_z1 = 25.0, 33.0
    profile = _polygon(
        [
            (0, 0),
            (shaft_r - chamfer, 0),
            (shaft_r, chamfer),
            (shaft_r, collar_z0),
            (collar_r, collar_z0),
            (collar_r, collar_z1),
            (shaft_r, collar_z1),
            (shaft_r, length - chamfer),
            (shaft_r - chamfer, length),
            (0, length),
        ]
    )
    body = profile.revolve(_SEGMENTS_MEDIUM)
    # A flat ("D" cut) on the long end, 1 mm deep, and a set-screw hole in the collar.
    flat = Manifold.cube((2 * shaft_r, 2 * shaft_r + 2, 25.0 + _OVERSHOOT_MM)).translate(
        (shaft_r - 1.0, -shaft_r - 1.0, length - 25.0)
    )
    set_screw = _cylinder_x(
        2.0, shaft_r, collar_r + _OVERSHOOT_MM, _SEGMENTS_SMALL, z=(collar_z0 + collar_z1) / 2
    )
    return body - flat - set_screw


# ---------------------------------------------------------------------------
# blocks (millimetres): the VPG toy blocks
# ---------------------------------------------------------------------------


def _box_mm(x: float, y: float, z: float) -> Callable[[], Manifold]:
    def build() -> Manifold:
        return Manifold.cube((x, y, z), True)

    return build


def _upright_cylinder_mm(diameter: float, height: float) -> Callable[[], Manifold]:
    def build() -> Manifold:
        # 48 is a multiple of 4: polygon vertices land on both axes, so the bounding box
        # matches the nominal diameter exactly.
        return _cylinder_z(diameter / 2, 0.0, height, _SEGMENTS_LARGE)

    return build


def _triangle_prism_mm() -> Manifold:
    base, height, depth = 93.0, 49.0, 50.0
    profile = _polygon([(-base / 2, 0), (base / 2, 0), (0, height)])
    return _extrude_xz(profile, depth)


def _arch_mm() -> Manifold:
    length, depth, height = 100.0, 50.0, 50.0
    tunnel_r, tunnel_wall_h = 20.0, 15.0
    tunnel = _rect(-tunnel_r, -_OVERSHOOT_MM, tunnel_r, tunnel_wall_h) + _circle(
        tunnel_r, _SEGMENTS_LARGE, 0.0, tunnel_wall_h
    )
    profile = _rect(-length / 2, 0.0, length / 2, height) - tunnel
    return _extrude_xz(profile, depth)


# ---------------------------------------------------------------------------
# Finishing and registry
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


def _finish(build_mm: Callable[[], Manifold], name: str) -> trimesh.Trimesh:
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


def _spec(
    name: str, description: str, density_kg_m3: float, build_mm: Callable[[], Manifold]
) -> ShapeSpec:
    return ShapeSpec(name, description, density_kg_m3, functools.partial(_finish, build_mm, name))


_STEEL_KG_M3 = 7850.0
_ALUMINIUM_KG_M3 = 2700.0
_CAST_IRON_KG_M3 = 7200.0
_NYLON_KG_M3 = 1150.0
_PVC_KG_M3 = 1400.0
_WOOD_KG_M3 = 700.0

PARTS: dict[str, ShapeSpec] = {
    s.name: s
    for s in (
        _spec(
            "l_bracket",
            "steel L bracket 50x40x30 mm, 5 mm thick, one hole per leg",
            _STEEL_KG_M3,
            _l_bracket_mm,
        ),
        _spec(
            "u_channel",
            "aluminium U channel 40x25 mm, 70 mm long, two holes in the base",
            _ALUMINIUM_KG_M3,
            _u_channel_mm,
        ),
        _spec(
            "t_profile", "aluminium T profile 40x35 mm, 60 mm long", _ALUMINIUM_KG_M3, _t_profile_mm
        ),
        _spec(
            "flanged_tube",
            "steel tube 20 mm OD, 50 mm long, 45 mm flange with 4 bolt holes",
            _STEEL_KG_M3,
            _flanged_tube_mm,
        ),
        _spec(
            "hex_nut",
            "M20 hex nut, 30 mm across flats, chamfered both sides",
            _STEEL_KG_M3,
            _hex_nut_mm,
        ),
        _spec("washer", "M20 plain washer 37 mm OD, 3 mm thick (flat)", _STEEL_KG_M3, _washer_mm),
        _spec(
            "spur_gear",
            "nylon spur gear, 14 teeth, module 3, keyed bore, 8 mm thick (flat)",
            _NYLON_KG_M3,
            _spur_gear_mm,
        ),
        _spec(
            "spring_clip",
            "steel C clip 40 mm OD with a 70-degree opening, 6 mm wide (flat)",
            _STEEL_KG_M3,
            _spring_clip_mm,
        ),
        _spec(
            "pipe_elbow",
            "PVC 90-degree pipe elbow, 22 mm OD, with straight stubs",
            _PVC_KG_M3,
            _pipe_elbow_mm,
        ),
        _spec(
            "stepped_block",
            "aluminium block with three 10 mm steps and two drilled holes",
            _ALUMINIUM_KG_M3,
            _stepped_block_mm,
        ),
        _spec(
            "angle_plate_with_ribs",
            "aluminium L-shaped corner plate 70x50x4 mm with 3 mm ribs, countersunk (flat)",
            _ALUMINIUM_KG_M3,
            _angle_plate_with_ribs_mm,
        ),
        _spec(
            "slotted_plate",
            "steel plate 80x40x5 mm, two slots, two countersunk holes (flat)",
            _STEEL_KG_M3,
            _slotted_plate_mm,
        ),
        _spec(
            "flange_disc",
            "cast-iron flange disc 60 mm, 6 bolt holes, 3 mm boss (flat)",
            _CAST_IRON_KG_M3,
            _flange_disc_mm,
        ),
        _spec(
            "hinge_leaf",
            "steel hinge leaf 50x28x3 mm with three knuckles (flat)",
            _STEEL_KG_M3,
            _hinge_leaf_mm,
        ),
        _spec(
            "pulley",
            "aluminium V-belt pulley 50 mm, recessed web, long hub",
            _ALUMINIUM_KG_M3,
            _pulley_mm,
        ),
        _spec(
            "i_beam_segment",
            "aluminium I beam 40x30 mm, 70 mm long",
            _ALUMINIUM_KG_M3,
            _i_beam_segment_mm,
        ),
        _spec(
            "cross_connector",
            "PVC four-way tube cross, 18 mm OD, 50 mm across",
            _PVC_KG_M3,
            _cross_connector_mm,
        ),
        _spec(
            "shaft_with_collar",
            "steel shaft 10x80 mm with a collar, set-screw hole and flat",
            _STEEL_KG_M3,
            _shaft_with_collar_mm,
        ),
    )
}

BLOCKS: dict[str, ShapeSpec] = {
    s.name: s
    for s in (
        _spec("cube", "cube 50 mm", _WOOD_KG_M3, _box_mm(50.0, 50.0, 50.0)),
        _spec("cuboid_long", "cuboid 100x50x25 mm", _WOOD_KG_M3, _box_mm(100.0, 50.0, 25.0)),
        _spec("cuboid_tall", "cuboid 50x50x100 mm", _WOOD_KG_M3, _box_mm(50.0, 50.0, 100.0)),
        _spec(
            "plate", "square plate 60x60 mm, 25 mm thick", _WOOD_KG_M3, _box_mm(60.0, 60.0, 25.0)
        ),
        _spec(
            "triangle_prism",
            "isosceles triangular prism, base 93 mm, height 49 mm, 50 deep",
            _WOOD_KG_M3,
            _triangle_prism_mm,
        ),
        _spec(
            "arch", "arch 100x50x50 mm with a round-topped tunnel 40 mm wide", _WOOD_KG_M3, _arch_mm
        ),
        _spec(
            "cylinder_short",
            "cylinder 50 mm diameter, 25 mm high",
            _WOOD_KG_M3,
            _upright_cylinder_mm(50.0, 25.0),
        ),
        _spec(
            "cylinder_tall",
            "cylinder 45 mm diameter, 50 mm high",
            _WOOD_KG_M3,
            _upright_cylinder_mm(45.0, 50.0),
        ),
    )
}

BUILTIN_SETS: dict[str, dict[str, ShapeSpec]] = {"parts": PARTS, "blocks": BLOCKS}


def _by_similarity(name: str, allowed: Sequence[str]) -> list[str]:
    """All allowed names, the closest spelling first."""
    return sorted(
        allowed, key=lambda a: -difflib.SequenceMatcher(None, name.lower(), a.lower()).ratio()
    )


def build_shape(set_name: str, shape_name: str) -> trimesh.Trimesh:
    """Build one built-in shape.

    Args:
        set_name: ``"parts"`` or ``"blocks"``.
        shape_name: a key of that set, e.g. ``"l_bracket"``.

    Returns:
        A new mesh in metres: watertight, outward-facing consistent winding, merged vertices,
        translated so its centre of mass (uniform density) is at the origin. Identical on
        every call.

    Raises:
        UnknownShapeError: the set or shape name is not built in; the message lists the
            allowed names, the closest first.
        ShapeBuildError: a builder produced an invalid solid (a bug in this module).
    """
    shapes = BUILTIN_SETS.get(set_name)
    if shapes is None:
        allowed = ", ".join(_by_similarity(set_name, list(BUILTIN_SETS)))
        raise UnknownShapeError(f"unknown object set {set_name!r}; allowed: {allowed}")
    spec = shapes.get(shape_name)
    if spec is None:
        allowed = ", ".join(_by_similarity(shape_name, list(shapes)))
        raise UnknownShapeError(
            f"unknown shape {shape_name!r} in set {set_name!r}; allowed (closest first): {allowed}"
        )
    return spec.build()
