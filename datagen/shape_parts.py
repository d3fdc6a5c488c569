"""The builders of the `parts` set (millimetres): 18 textureless, mostly non-convex metal and
plastic parts standing in for the INRIA industrial-parts set used by Push-to-See, 3-10 cm in
their largest extent, seven of them flat (at most 1 cm thick) with small depth features (bosses,
ribs, countersinks) that make depth-only segmentation hard.

Each builder returns a manifold3d solid in millimetres; `datagen.shapes` registers it with its
description and material, and `datagen.shape_tools.finish` turns it into the mesh.
"""

from __future__ import annotations

import math

import manifold3d
import numpy as np
from manifold3d import CrossSection, Manifold

from datagen.shape_tools import (
    OVERSHOOT_MM,
    SEGMENTS_LARGE,
    SEGMENTS_MEDIUM,
    SEGMENTS_SMALL,
    circle,
    countersunk_hole_z,
    cylinder_x,
    cylinder_y,
    cylinder_z,
    extrude_xz,
    obround,
    points_on_circle,
    polygon,
    rect,
    through_hole_z,
    union,
)


def l_bracket_mm() -> Manifold:
    thickness, width = 5.0, 30.0
    profile = polygon(
        [(0, 0), (50, 0), (50, thickness), (thickness, thickness), (thickness, 40), (0, 40)]
    )
    body = extrude_xz(profile, width)
    base_hole = through_hole_z(32.0, width / 2, 0.0, thickness, 6.6)
    wall_hole = cylinder_x(
        3.3, -OVERSHOOT_MM, thickness + OVERSHOOT_MM, SEGMENTS_SMALL, y=width / 2, z=27.0
    )
    return body - base_hole - wall_hole


def u_channel_mm() -> Manifold:
    width, height, wall, length = 40.0, 25.0, 4.0, 70.0
    profile = polygon(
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
    body = extrude_xz(profile, length)
    holes = [through_hole_z(width / 2, y, 0.0, wall, 6.6) for y in (18.0, length - 18.0)]
    return body - union(holes)


def t_profile_mm() -> Manifold:
    flange_w, flange_t, stem_t, stem_h, length = 40.0, 5.0, 5.0, 30.0, 60.0
    profile = polygon(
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
    return extrude_xz(profile, length)


def _flanged_hub(
    bore_r: float,
    hub_r: float,
    height: float,
    flange_r: float,
    flange_t: float,
    n_holes: int,
    hole_circle_r: float,
    hole_d: float,
    phase_rad: float = 0.0,
) -> Manifold:
    """A bored hub (out to hub_r, `height` tall) standing on a flange (out to flange_r,
    flange_t thick) drilled with `n_holes` bolt holes: one revolved profile serves a flanged
    tube (a tall hub) and a flange disc (a low boss)."""
    profile = polygon(
        [
            (bore_r, 0),
            (flange_r, 0),
            (flange_r, flange_t),
            (hub_r, flange_t),
            (hub_r, height),
            (bore_r, height),
        ]
    )
    body = profile.revolve(SEGMENTS_LARGE)
    centres = points_on_circle(n_holes, hole_circle_r, phase_rad)
    holes = [through_hole_z(x, y, 0.0, flange_t, hole_d) for x, y in centres]
    return body - union(holes)


def flanged_tube_mm() -> Manifold:
    return _flanged_hub(
        bore_r=7.0,
        hub_r=10.0,
        height=50.0,
        flange_r=22.5,
        flange_t=5.0,
        n_holes=4,
        hole_circle_r=16.5,
        hole_d=5.5,
        phase_rad=math.pi / 4,
    )


def hex_nut_mm() -> Manifold:
    # M20 nut: 30 mm across flats, 16 mm thick, bore at the thread's minor diameter.
    across_flats, thickness, bore_d = 30.0, 16.0, 17.5
    corner_r = across_flats / math.sqrt(3.0)
    hexagon = polygon(points_on_circle(6, corner_r))
    prism = hexagon.extrude(thickness) - cylinder_z(
        bore_d / 2, -OVERSHOOT_MM, thickness + OVERSHOOT_MM, SEGMENTS_MEDIUM
    )
    # 30-degree chamfer on both faces: intersect with a double cone of revolution.
    face_r, chamfer_h = across_flats / 2 - 0.5, 3.0
    full_r = corner_r + 0.5
    chamfer = polygon(
        [
            (0, 0),
            (face_r, 0),
            (full_r, chamfer_h),
            (full_r, thickness - chamfer_h),
            (face_r, thickness),
            (0, thickness),
        ]
    ).revolve(SEGMENTS_LARGE)
    # Turn the cone by half a facet: unturned, its facet edges pass exactly through the
    # hexagon's corners and the intersection leaves vertices 1e-9 mm apart.
    chamfer = chamfer.rotate((0.0, 0.0, 180.0 / SEGMENTS_LARGE))
    return prism ^ chamfer


def washer_mm() -> Manifold:
    # M20 plain washer.
    outline = circle(37.0 / 2, SEGMENTS_LARGE) - circle(21.0 / 2, SEGMENTS_MEDIUM)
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
    return polygon(points)


def spur_gear_mm() -> Manifold:
    # 14 teeth, module 3: pitch diameter 42 mm, tip 48 mm; nylon, 8 mm face width.
    module, teeth, thickness = 3.0, 14, 8.0
    pitch_r = module * teeth / 2
    outline = _gear_outline(teeth, pitch_r - 1.25 * module, pitch_r, pitch_r + module)
    bore = circle(5.0, SEGMENTS_MEDIUM) + rect(0.0, -1.5, 6.5, 1.5)
    lightening = [
        circle(3.0, SEGMENTS_SMALL, x, y) for x, y in points_on_circle(5, 11.5, math.pi / 5)
    ]
    return (outline - bore - CrossSection.batch_boolean(lightening, manifold3d.OpType.Add)).extrude(
        thickness
    )


def spring_clip_mm() -> Manifold:
    outer_r, inner_r, height, opening_half_deg = 20.0, 16.0, 6.0, 35.0
    # One polygon (outer arc, round tip, inner arc, round tip) rather than a ring minus a
    # wedge plus two discs: the discs would touch both ring circles tangentially and leave
    # slivers a few micrometres long.
    start, stop = math.radians(opening_half_deg), 2 * math.pi - math.radians(opening_half_deg)
    arc_steps = round(SEGMENTS_LARGE * (stop - start) / (2 * math.pi))
    tip_steps = SEGMENTS_SMALL // 2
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
    return polygon(outline).extrude(height)


def pipe_elbow_mm() -> Manifold:
    outer_r, inner_r, bend_r, stub_len = 11.0, 8.0, 28.0, 12.0
    annulus = (circle(outer_r, SEGMENTS_MEDIUM) - circle(inner_r, SEGMENTS_MEDIUM)).translate(
        (bend_r, 0.0)
    )
    # A quarter revolution in 12 steps (the step count is per revolved angle, not per 360).
    bend = annulus.revolve(SEGMENTS_LARGE // 4, 90.0)
    # The bend starts in the plane y = 0; this stub continues it along -y with the very same
    # cross-section, so the two share their end ring exactly.
    stub_a = annulus.extrude(stub_len).rotate((90.0, 0.0, 0.0))
    # The bend is symmetric about the plane x = y: mirror the stub to the other end.
    stub_b = stub_a.mirror((1.0, -1.0, 0.0))
    return union([bend, stub_a, stub_b])


def stepped_block_mm() -> Manifold:
    step_len, step_h, width = 20.0, 10.0, 30.0
    profile = polygon(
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
    body = extrude_xz(profile, width)
    holes = [
        through_hole_z(2.5 * step_len, width / 2, 0.0, step_h, 8.0),
        through_hole_z(1.5 * step_len, width / 2, 0.0, 2 * step_h, 6.0),
    ]
    return body - union(holes)


def angle_plate_with_ribs_mm() -> Manifold:
    # A flat L-shaped corner plate, 4 mm thick, with a 3 mm stiffening rib along each leg.
    plate_t, rib_h, leg_w, rib_w = 4.0, 3.0, 18.0, 3.0
    plan = polygon([(0, 0), (70, 0), (70, leg_w), (leg_w, leg_w), (leg_w, 50), (0, 50)])
    plate = plan.extrude(plate_t)
    c = leg_w / 2
    ribs = (
        (
            rect(3.0, c - rib_w / 2, 55.0, c + rib_w / 2)
            + rect(c - rib_w / 2, 3.0, c + rib_w / 2, 37.0)
        )
        .extrude(rib_h)
        .translate((0.0, 0.0, plate_t))
    )
    holes = [
        countersunk_hole_z(63.0, c, 0.0, plate_t, 4.5, 8.5),
        countersunk_hole_z(c, 44.0, 0.0, plate_t, 4.5, 8.5),
    ]
    return union([plate, ribs]) - union(holes)


def slotted_plate_mm() -> Manifold:
    length, width, thickness, chamfer = 80.0, 40.0, 5.0, 5.0
    plan = polygon(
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
    slots = [obround(18.0, 62.0, y, 6.0, SEGMENTS_SMALL) for y in (12.0, width - 12.0)]
    plate = (plan - slots[0] - slots[1]).extrude(thickness)
    holes = [
        countersunk_hole_z(x, width / 2, 0.0, thickness, 4.5, 9.0) for x in (7.0, length - 7.0)
    ]
    return plate - union(holes)


def flange_disc_mm() -> Manifold:
    disc_t, boss_h = 5.0, 3.0
    return _flanged_hub(
        bore_r=6.0,
        hub_r=13.0,
        height=disc_t + boss_h,
        flange_r=30.0,
        flange_t=disc_t,
        n_holes=6,
        hole_circle_r=22.0,
        hole_d=6.6,
    )


def hinge_leaf_mm() -> Manifold:
    leaf_len, leaf_w, leaf_t, knuckle_r, pin_r = 50.0, 28.0, 3.0, 4.0, 1.5
    # The leaf sits on the knuckle's mid-plane, so the part is symmetric in z.
    leaf = rect(0.0, 0.0, leaf_len, leaf_w).extrude(leaf_t).translate((0.0, 0.0, -leaf_t / 2))
    # Half-facet phase: unturned, a facet vertex sits 0.03 mm from the leaf's faces and the
    # union leaves 0.03 mm edges there.
    knuckle = cylinder_x(
        knuckle_r, 0.0, leaf_len, SEGMENTS_MEDIUM, y=leaf_w, phase_deg=180.0 / SEGMENTS_MEDIUM
    )
    body = union([leaf, knuckle])
    # Gaps where the mating leaf's knuckles go, with 0.5 mm clearance around them.
    clearance = knuckle_r + 0.5
    gaps = [
        Manifold.cube((10.0, 2 * clearance + OVERSHOOT_MM, 2 * clearance)).translate(
            (x0, leaf_w - clearance, -clearance)
        )
        for x0 in (10.0, 30.0)
    ]
    pin = cylinder_x(pin_r, -OVERSHOOT_MM, leaf_len + OVERSHOOT_MM, SEGMENTS_SMALL, y=leaf_w)
    screws = [
        countersunk_hole_z(x, 11.0, -leaf_t / 2, leaf_t / 2, 3.5, 6.5) for x in (10.0, 25.0, 40.0)
    ]
    return body - union([*gaps, pin, *screws])


def pulley_mm() -> Manifold:
    # V-belt pulley: 50 mm rim with a 40-degree groove, recessed web, long hub.
    profile = polygon(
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
    return profile.revolve(SEGMENTS_LARGE)


def i_beam_segment_mm() -> Manifold:
    height, flange_w, flange_t, web_t, length = 40.0, 30.0, 5.0, 4.0, 70.0
    fw, wt = flange_w / 2, web_t / 2
    profile = polygon(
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
    return extrude_xz(profile, length)


def cross_connector_mm() -> Manifold:
    outer_r, inner_r, arm_len = 9.0, 6.0, 25.0
    outer = union(
        [
            cylinder_x(outer_r, -arm_len, arm_len, SEGMENTS_MEDIUM),
            cylinder_y(outer_r, -arm_len, arm_len, SEGMENTS_MEDIUM),
        ]
    )
    reach = arm_len + OVERSHOOT_MM
    inner = union(
        [
            cylinder_x(inner_r, -reach, reach, SEGMENTS_MEDIUM),
            cylinder_y(inner_r, -reach, reach, SEGMENTS_MEDIUM),
        ]
    )
    return outer - inner


def shaft_with_collar_mm() -> Manifold:
    shaft_r, collar_r, length, chamfer = 5.0, 11.0, 80.0, 1.0
    collar_z0, collar_z1 = 25.0, 33.0
    profile = polygon(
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
    body = profile.revolve(SEGMENTS_MEDIUM)
    # A flat ("D" cut) on the long end, 1 mm deep, and a set-screw hole in the collar.
    flat = Manifold.cube((2 * shaft_r, 2 * shaft_r + 2, 25.0 + OVERSHOOT_MM)).translate(
        (shaft_r - 1.0, -shaft_r - 1.0, length - 25.0)
    )
    set_screw = cylinder_x(
        2.0, shaft_r, collar_r + OVERSHOOT_MM, SEGMENTS_SMALL, z=(collar_z0 + collar_z1) / 2
    )
    return body - flat - set_screw
