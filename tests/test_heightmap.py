"""Heightmaps from the top camera: a known box's height and footprint, cell geometry, changes."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.generate import HeapWorker
from pushdqn.heightmap import Workspace, changed_pixels, heightmaps, point_cloud
from tests.conftest import tiny_datagen_config

WS = Workspace()  # 0.448 m at 2 mm: 224 x 224


@pytest.fixture(scope="module")
def worker(blocks_assets):
    w = HeapWorker(blocks_assets, tiny_datagen_config(image_size=512), seed=0)
    yield w
    w.close()


def _render_box(worker, centre_xy, yaw_rad=0.0, body="cube_0", half_height=0.025):
    quat = [np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]
    frame = worker.pose_scene(
        [
            {
                "body": body,
                "instance_id": 1,
                "position_m": [*centre_xy, half_height],
                "quaternion_wxyz": quat,
            }
        ]
    )
    cam = worker.scene.camera
    return heightmaps(frame.depth_m, cam.intrinsics(), cam.camera_to_world(), WS)[0]


def test_workspace_cells():
    assert WS.side_px == 224
    assert WS.cell_centre(0, 0) == pytest.approx((-0.223, 0.223))
    row, col = WS.world_to_cell(np.array([-0.223, 0.0]), np.array([0.223, 0.0]))
    assert row.tolist() == [0, 112] and col.tolist() == [0, 112]


def test_point_cloud_of_a_flat_table_is_the_table():
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[2, 3] = 0.75
    pts = point_cloud(np.full((64, 64), 0.75, np.float32), K, pose)
    assert np.allclose(pts[..., 2], 0.0)
    # Image right is +x, image down is -y.
    assert pts[32, 63, 0] > 0 and pts[63, 32, 1] < 0


def test_a_cube_has_its_height_and_footprint(worker):
    centre = (0.04, -0.03)
    hm = _render_box(worker, centre)
    row, col = WS.world_to_cell(np.array(centre[0]), np.array(centre[1]))
    assert hm[row, col] == pytest.approx(0.05, abs=1e-3)
    assert np.abs(hm[:20, :20]).max() < 1e-3  # the table far away
    # A 5 cm square at 2 mm: 25 x 25 cells (a boundary row/column either way).
    top = hm > 0.04
    assert 24**2 <= top.sum() <= 26**2
    rows, cols = np.nonzero(top)
    assert rows.mean() == pytest.approx(float(row), abs=1.0)
    assert cols.mean() == pytest.approx(float(col), abs=1.0)


def test_a_rotated_cuboid_keeps_its_area(worker):
    hm = _render_box(
        worker, (0.0, 0.05), yaw_rad=np.pi / 6, body="cuboid_long_0", half_height=0.0125
    )
    top = hm > 0.02
    # The 10 x 5 cm cuboid lying flat: 50 cm^2 = 1250 cells of 4 mm^2.
    assert top.sum() == pytest.approx(1250, rel=0.05)


def test_changed_pixels_counts_moves_above_one_centimetre():
    before = np.zeros((10, 10), np.float32)
    after = before.copy()
    after[0, :5] = 0.02
    after[1, :5] = 0.005  # below the 1 cm threshold
    assert changed_pixels(before, after) == 5


def _highest_point_per_cell(depth_m, K, pose, workspace, colour):
    """The heightmap's definition, one point at a time: a cell keeps its highest point, of equal
    heights the last in image order."""
    side = workspace.side_px
    points = point_cloud(depth_m, K, pose).reshape(-1, 3)
    height = np.full((side, side), np.nan)
    colour_map = np.zeros((side, side, 3), np.uint8)
    rows, cols = workspace.world_to_cell(points[:, 0], points[:, 1])
    for point, rgb, row, col in zip(points, colour.reshape(-1, 3), rows, cols, strict=True):
        if not (np.isfinite(point[2]) and 0 <= row < side and 0 <= col < side):
            continue
        z = max(point[2], 0.0)
        if not z < height[row, col]:  # NaN (empty) or not lower: this point wins
            height[row, col], colour_map[row, col] = z, rgb
    return height, colour_map


def test_heightmaps_keep_each_cells_highest_point_and_its_colour():
    # Coarse cells and a bumpy, partly flat surface: many points per cell and many equal heights.
    rng = np.random.default_rng(0)
    side_px, f = 64, 80.0
    K = np.array([[f, 0, side_px / 2], [0, f, side_px / 2], [0, 0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (0.0, 0.0, 0.75)
    bumps = np.round(np.clip(rng.normal(0.0, 0.02, (side_px, side_px)), 0, None), 3)
    depth = (0.75 - bumps).astype(np.float32)
    depth[5, 7] = 0.0  # no return
    colour = rng.integers(0, 255, (side_px, side_px, 3), dtype=np.uint8)
    workspace = Workspace(size_m=0.4, resolution_m=0.02)
    height, colour_map = heightmaps(depth, K, pose, workspace, colour)
    expected_height, expected_colour = _highest_point_per_cell(depth, K, pose, workspace, colour)
    filled = np.isfinite(expected_height)
    assert filled.all()  # every cell is seen: the hole filling plays no part here
    np.testing.assert_array_equal(height, expected_height.astype(np.float32))
    np.testing.assert_array_equal(colour_map, expected_colour)
