"""Tests for the built-in procedural shapes (datagen.shapes and the builders it registers)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

from datagen.shape_tools import MAX_FACES, ShapeSpec
from datagen.shapes import BLOCKS, BUILTIN_SETS, PARTS, UnknownShapeError, build_shape

ALL_SHAPES = [(set_name, name) for set_name, shapes in BUILTIN_SETS.items() for name in shapes]

# Nominal VPG block dimensions in metres (any order: compared sorted).
BLOCK_DIMS_M = {
    "cube": (0.05, 0.05, 0.05),
    "cuboid_long": (0.10, 0.05, 0.025),
    "cuboid_tall": (0.05, 0.05, 0.10),
    "plate": (0.025, 0.06, 0.06),
    "triangle_prism": (0.093, 0.05, 0.049),
    "arch": (0.10, 0.05, 0.05),
    "cylinder_short": (0.05, 0.05, 0.025),
    "cylinder_tall": (0.045, 0.045, 0.05),
}
BLOCK_DIM_TOLERANCE_M = 1e-3

PART_EXTENT_RANGE_M = (0.03, 0.10)
FLAT_THICKNESS_M = 0.01
NON_CONVEX_RATIO = 0.9
# Only float round-off should remain after centring; a micrometre would already be a bug.
COM_TOLERANCE_M = 1e-9


@functools.cache
def _mesh(set_name: str, shape_name: str) -> trimesh.Trimesh:
    # Shapes are cached across tests to keep the file fast; tests must not mutate them.
    return build_shape(set_name, shape_name)


def test_set_sizes() -> None:
    assert len(PARTS) == 18
    assert len(BLOCKS) == 8
    assert set(BUILTIN_SETS) == {"parts", "blocks"}
    assert set(BLOCKS) == set(BLOCK_DIMS_M)


def test_specs_are_consistent() -> None:
    for shapes in BUILTIN_SETS.values():
        for key, spec in shapes.items():
            assert isinstance(spec, ShapeSpec)
            assert spec.name == key
            assert spec.description and "\n" not in spec.description
            assert 100.0 < spec.density_kg_m3 < 20_000.0


@pytest.mark.parametrize(("set_name", "shape_name"), ALL_SHAPES)
def test_mesh_is_a_valid_closed_solid(set_name: str, shape_name: str) -> None:
    mesh = _mesh(set_name, shape_name)
    assert np.all(np.isfinite(mesh.vertices))
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    assert np.linalg.norm(mesh.center_mass) < COM_TOLERANCE_M
    assert 0 < len(mesh.faces) < MAX_FACES
    # Vertices are merged: merging again finds nothing left to merge.
    merged = mesh.copy()
    merged.merge_vertices()
    assert len(merged.vertices) == len(mesh.vertices)


@pytest.mark.parametrize("shape_name", list(PARTS))
def test_part_size(shape_name: str) -> None:
    largest_m = float(_mesh("parts", shape_name).extents.max())
    low, high = PART_EXTENT_RANGE_M
    assert low <= largest_m <= high, f"{shape_name}: largest extent {largest_m:.4f} m"


@pytest.mark.parametrize("shape_name", list(BLOCKS))
def test_block_dimensions(shape_name: str) -> None:
    extents_m = np.sort(_mesh("blocks", shape_name).extents)
    nominal_m = np.sort(BLOCK_DIMS_M[shape_name])
    np.testing.assert_allclose(extents_m, nominal_m, atol=BLOCK_DIM_TOLERANCE_M)


def test_most_parts_are_non_convex() -> None:
    ratios = {
        name: _mesh("parts", name).volume / _mesh("parts", name).convex_hull.volume
        for name in PARTS
    }
    non_convex = [name for name, ratio in ratios.items() if ratio < NON_CONVEX_RATIO]
    assert len(non_convex) >= 12, ratios


def test_arch_is_the_non_convex_block() -> None:
    arch = _mesh("blocks", "arch")
    assert arch.volume / arch.convex_hull.volume < NON_CONVEX_RATIO


def test_enough_flat_parts() -> None:
    flat = [name for name in PARTS if _mesh("parts", name).extents.min() <= FLAT_THICKNESS_M]
    assert len(flat) >= 4, flat


def test_through_holes_are_real() -> None:
    # A washer has exactly one hole (genus 1); a flange disc has a bore and 6 bolt holes.
    assert _mesh("parts", "washer").euler_number == 0
    assert _mesh("parts", "flange_disc").euler_number == 2 - 2 * 7


@pytest.mark.parametrize(("set_name", "shape_name"), ALL_SHAPES)
def test_build_is_deterministic(set_name: str, shape_name: str) -> None:
    first = build_shape(set_name, shape_name)
    second = build_shape(set_name, shape_name)
    assert first is not second
    assert np.array_equal(first.vertices, second.vertices)
    assert np.array_equal(first.faces, second.faces)


def test_spec_build_matches_build_shape() -> None:
    mesh = PARTS["hex_nut"].build()
    assert np.array_equal(mesh.vertices, _mesh("parts", "hex_nut").vertices)


def test_unknown_shape_lists_closest_names() -> None:
    with pytest.raises(UnknownShapeError) as info:
        build_shape("parts", "l_braket")
    message = str(info.value)
    assert "l_braket" in message
    assert "l_bracket" in message
    # Closest first: the typo's intended name comes before every other allowed name.
    assert message.index("l_bracket") < min(
        message.index(name) for name in PARTS if name != "l_bracket"
    )


def test_unknown_set_lists_sets() -> None:
    with pytest.raises(UnknownShapeError) as info:
        build_shape("part", "l_bracket")
    message = str(info.value)
    assert "parts" in message and "blocks" in message
    assert message.index("parts") < message.index("blocks")


def test_unknown_shape_error_is_a_datagen_error() -> None:
    from datagen.errors import DatagenError

    with pytest.raises(DatagenError):
        build_shape("blocks", "sphere")
