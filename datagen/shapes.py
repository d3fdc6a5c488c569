"""The catalogue of built-in shapes: the two procedural object sets, `parts` and `blocks`, and
`build_shape`, which builds one of them by name.

``parts`` stands in for the INRIA industrial-parts set used by Push-to-See (18 parts, built in
`datagen.shape_parts`); ``blocks`` are the 8 toy-block shapes of the VPG block set
(`datagen.shape_blocks`). Each entry names its builder, one line of description and the density
of its material; `datagen.shape_tools` says how every shape is built and finished. Nothing here
is random: a shape has the same vertices and faces on every call.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence

import trimesh

from datagen import shape_blocks as blocks
from datagen import shape_parts as parts
from datagen.errors import ObjectSetError
from datagen.shape_tools import ShapeSpec, shape_spec

__all__ = [
    "BLOCKS",
    "BUILTIN_SETS",
    "PARTS",
    "UnknownShapeError",
    "build_shape",
]


class UnknownShapeError(ObjectSetError, KeyError):
    """An object set or shape name that is not built in (a failed registry look-up)."""

    def __str__(self) -> str:
        # KeyError would repr() the message and show it in quotes.
        return str(self.args[0]) if self.args else ""


_STEEL_KG_M3 = 7850.0
_ALUMINIUM_KG_M3 = 2700.0
_CAST_IRON_KG_M3 = 7200.0
_NYLON_KG_M3 = 1150.0
_PVC_KG_M3 = 1400.0
_WOOD_KG_M3 = 700.0

PARTS: dict[str, ShapeSpec] = {
    s.name: s
    for s in (
        shape_spec(
            "l_bracket",
            "steel L bracket 50x40x30 mm, 5 mm thick, one hole per leg",
            _STEEL_KG_M3,
            parts.l_bracket_mm,
        ),
        shape_spec(
            "u_channel",
            "aluminium U channel 40x25 mm, 70 mm long, two holes in the base",
            _ALUMINIUM_KG_M3,
            parts.u_channel_mm,
        ),
        shape_spec(
            "t_profile",
            "aluminium T profile 40x35 mm, 60 mm long",
            _ALUMINIUM_KG_M3,
            parts.t_profile_mm,
        ),
        shape_spec(
            "flanged_tube",
            "steel tube 20 mm OD, 50 mm long, 45 mm flange with 4 bolt holes",
            _STEEL_KG_M3,
            parts.flanged_tube_mm,
        ),
        shape_spec(
            "hex_nut",
            "M20 hex nut, 30 mm across flats, chamfered both sides",
            _STEEL_KG_M3,
            parts.hex_nut_mm,
        ),
        shape_spec(
            "washer", "M20 plain washer 37 mm OD, 3 mm thick (flat)", _STEEL_KG_M3, parts.washer_mm
        ),
        shape_spec(
            "spur_gear",
            "nylon spur gear, 14 teeth, module 3, keyed bore, 8 mm thick (flat)",
            _NYLON_KG_M3,
            parts.spur_gear_mm,
        ),
        shape_spec(
            "spring_clip",
            "steel C clip 40 mm OD with a 70-degree opening, 6 mm wide (flat)",
            _STEEL_KG_M3,
            parts.spring_clip_mm,
        ),
        shape_spec(
            "pipe_elbow",
            "PVC 90-degree pipe elbow, 22 mm OD, with straight stubs",
            _PVC_KG_M3,
            parts.pipe_elbow_mm,
        ),
        shape_spec(
            "stepped_block",
            "aluminium block with three 10 mm steps and two drilled holes",
            _ALUMINIUM_KG_M3,
            parts.stepped_block_mm,
        ),
        shape_spec(
            "angle_plate_with_ribs",
            "aluminium L-shaped corner plate 70x50x4 mm with 3 mm ribs, countersunk (flat)",
            _ALUMINIUM_KG_M3,
            parts.angle_plate_with_ribs_mm,
        ),
        shape_spec(
            "slotted_plate",
            "steel plate 80x40x5 mm, two slots, two countersunk holes (flat)",
            _STEEL_KG_M3,
            parts.slotted_plate_mm,
        ),
        shape_spec(
            "flange_disc",
            "cast-iron flange disc 60 mm, 6 bolt holes, 3 mm boss (flat)",
            _CAST_IRON_KG_M3,
            parts.flange_disc_mm,
        ),
        shape_spec(
            "hinge_leaf",
            "steel hinge leaf 50x28x3 mm with three knuckles (flat)",
            _STEEL_KG_M3,
            parts.hinge_leaf_mm,
        ),
        shape_spec(
            "pulley",
            "aluminium V-belt pulley 50 mm, recessed web, long hub",
            _ALUMINIUM_KG_M3,
            parts.pulley_mm,
        ),
        shape_spec(
            "i_beam_segment",
            "aluminium I beam 40x30 mm, 70 mm long",
            _ALUMINIUM_KG_M3,
            parts.i_beam_segment_mm,
        ),
        shape_spec(
            "cross_connector",
            "PVC four-way tube cross, 18 mm OD, 50 mm across",
            _PVC_KG_M3,
            parts.cross_connector_mm,
        ),
        shape_spec(
            "shaft_with_collar",
            "steel shaft 10x80 mm with a collar, set-screw hole and flat",
            _STEEL_KG_M3,
            parts.shaft_with_collar_mm,
        ),
    )
}

BLOCKS: dict[str, ShapeSpec] = {
    s.name: s
    for s in (
        shape_spec("cube", "cube 50 mm", _WOOD_KG_M3, blocks.box_mm(50.0, 50.0, 50.0)),
        shape_spec(
            "cuboid_long", "cuboid 100x50x25 mm", _WOOD_KG_M3, blocks.box_mm(100.0, 50.0, 25.0)
        ),
        shape_spec(
            "cuboid_tall", "cuboid 50x50x100 mm", _WOOD_KG_M3, blocks.box_mm(50.0, 50.0, 100.0)
        ),
        shape_spec(
            "plate",
            "square plate 60x60 mm, 25 mm thick",
            _WOOD_KG_M3,
            blocks.box_mm(60.0, 60.0, 25.0),
        ),
        shape_spec(
            "triangle_prism",
            "isosceles triangular prism, base 93 mm, height 49 mm, 50 deep",
            _WOOD_KG_M3,
            blocks.triangle_prism_mm,
        ),
        shape_spec(
            "arch",
            "arch 100x50x50 mm with a round-topped tunnel 40 mm wide",
            _WOOD_KG_M3,
            blocks.arch_mm,
        ),
        shape_spec(
            "cylinder_short",
            "cylinder 50 mm diameter, 25 mm high",
            _WOOD_KG_M3,
            blocks.upright_cylinder_mm(50.0, 25.0),
        ),
        shape_spec(
            "cylinder_tall",
            "cylinder 45 mm diameter, 50 mm high",
            _WOOD_KG_M3,
            blocks.upright_cylinder_mm(45.0, 50.0),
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
        ShapeBuildError: a builder produced an invalid solid (a bug in that builder).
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
