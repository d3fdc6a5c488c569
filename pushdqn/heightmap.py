"""Heightmaps of the workspace from the top camera's point cloud (VPG's projection).

The workspace is a square of `size_m` (0.448 m) centred on the table origin, cut into cells of
`resolution_m` (2 mm): 224 x 224. A cell holds the height above the table of the highest point
of the camera's point cloud that falls into it, and that point's colour.

Orientation: row 0 is the workspace's +y edge and column 0 its -x edge, so a heightmap looks like
the camera image it came from (the camera's image "down" is world -y). `cell_centre` and
`world_to_cell` convert between cells and table coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Workspace:
    size_m: float = 0.448
    resolution_m: float = 0.002

    @property
    def side_px(self) -> int:
        return int(round(self.size_m / self.resolution_m))

    def cell_centre(self, row: float, col: float) -> tuple[float, float]:
        """Table coordinates (x, y) in metres of a cell's centre."""
        half = self.size_m / 2.0
        return (-half + (col + 0.5) * self.resolution_m, half - (row + 0.5) * self.resolution_m)

    def world_to_cell(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) cell indices of table points (may fall outside [0, side_px))."""
        half = self.size_m / 2.0
        col = np.floor((np.asarray(x_m) + half) / self.resolution_m).astype(np.int64)
        row = np.floor((half - np.asarray(y_m)) / self.resolution_m).astype(np.int64)
        return row, col


def point_cloud(depth_m: np.ndarray, K: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points of a planar depth image (OpenCV intrinsics and pose). Pixels
    without a return (depth 0) give NaN points."""
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    z = np.where(depth_m > 0, depth_m, np.nan).astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    cam = np.stack([x, y, z], axis=-1)
    return cam @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]


def heightmaps(
    depth_m: np.ndarray,
    K: np.ndarray,
    camera_to_world: np.ndarray,
    workspace: Workspace,
    colour: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The height map (side x side float32, metres above the table, >= 0) and, given the
    camera's colour image, the colour map (side x side x 3 uint8) of the highest points.

    A cell no camera ray reaches takes the lowest height among its eight neighbours, or 0: such
    cells are the table behind a tall object's wall (seen from the camera, it hides them) or
    sampling gaps of an image coarser than the cells. The highest neighbour would grow every
    object by a cell on its far side."""
    side = workspace.side_px
    points = point_cloud(depth_m, K, camera_to_world).reshape(-1, 3)
    valid = np.isfinite(points[:, 2])
    row, col = workspace.world_to_cell(points[:, 0], points[:, 1])
    inside = valid & (row >= 0) & (row < side) & (col >= 0) & (col < side)
    flat = (row * side + col)[inside]
    z = np.maximum(points[inside, 2], 0.0)
    # Group the points by cell with one stable sort of the cell numbers (a radix sort while they
    # fit 16 bits, 224 x 224 does), then keep each cell's highest point: of equal heights the
    # last in image order, as a stable sort by (cell, height) would.
    keys = flat.astype(np.uint16 if side * side <= 2**16 else np.uint32)
    order = np.argsort(keys, kind="stable")
    flat_sorted, z_sorted = flat[order], z[order]
    starts = np.flatnonzero(np.r_[True, flat_sorted[1:] != flat_sorted[:-1]])
    cells = flat_sorted[starts]
    height = np.full(side * side, np.nan)
    colour_map = None
    if len(starts):
        cell_max = np.maximum.reduceat(z_sorted, starts)
        height[cells] = cell_max
        if colour is not None:
            counts = np.diff(np.r_[starts, len(z_sorted)])
            at_max = z_sorted == np.repeat(cell_max, counts)
            highest = np.maximum.reduceat(np.where(at_max, np.arange(len(z_sorted)), -1), starts)
            colour_map = np.zeros((side * side, 3), np.uint8)
            colour_map[cells] = colour.reshape(-1, 3)[inside][order[highest]]
    if colour is not None and colour_map is None:
        colour_map = np.zeros((side * side, 3), np.uint8)
    if colour_map is not None:
        colour_map = colour_map.reshape(side, side, 3)
    height = height.reshape(side, side).astype(np.float32)
    holes = np.isnan(height)
    if holes.any():
        lowest = cv2.erode(
            np.where(holes, np.inf, height).astype(np.float32), np.ones((3, 3), np.uint8)
        )
        height[holes] = np.where(np.isfinite(lowest), lowest, 0.0)[holes]
    return height, colour_map


def changed_pixels(before_m: np.ndarray, after_m: np.ndarray, threshold_m: float = 0.01) -> int:
    """Cells whose height changed by more than `threshold_m` (1 cm): the push detected a change
    when this exceeds the environment's pixel threshold."""
    return int(np.count_nonzero(np.abs(after_m - before_m) > threshold_m))
