"""Push actions: a heightmap cell and one of 16 directions (22.5 degrees apart).

Direction k points at angle k * 22.5 degrees from the table's +x axis towards +y. In heightmap
cells (row down = table -y, column right = table +x, see pushdqn.heightmap) one step along
direction k is (d_row, d_col) = (-sin, cos) of that angle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

N_DIRECTIONS = 16


@dataclass(frozen=True)
class Push:
    """Start the push at cell (row, col) and move along direction `direction`."""

    row: int
    col: int
    direction: int

    def __post_init__(self) -> None:
        if not 0 <= self.direction < N_DIRECTIONS:
            raise ValueError(f"direction must be in [0, {N_DIRECTIONS}), got {self.direction}")

    def as_array(self) -> np.ndarray:
        """The gymnasium action: [direction, row, col]."""
        return np.array([self.direction, self.row, self.col], np.int64)

    @classmethod
    def from_array(cls, action: np.ndarray) -> Push:
        direction, row, col = (int(v) for v in np.asarray(action).ravel())
        return cls(row, col, direction)


def direction_angle_rad(direction: int) -> float:
    return direction * 2.0 * math.pi / N_DIRECTIONS


def table_step(direction: int) -> tuple[float, float]:
    """Unit vector (dx, dy) on the table."""
    a = direction_angle_rad(direction)
    return math.cos(a), math.sin(a)


def cell_step(direction: int) -> tuple[float, float]:
    """Unit vector (d_row, d_col) in heightmap cells."""
    a = direction_angle_rad(direction)
    return -math.sin(a), math.cos(a)


class Policy(Protocol):
    """What every pushing policy offers (the baselines, and the DQN)."""

    name: str

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        """A push for an observation with at least "height_m" (H x W float32, metres above
        the table) and "colour" (H x W x 3 uint8) heightmaps."""
        ...

    def start_episode(self) -> None:
        """Forget the last episode (called before its first push; the baselines keep nothing)."""
        ...
