"""Baseline pushing policies, with the interface the DQN has (pushdqn.actions.Policy).

- `HighestPointHeuristic`: the paper's heuristic. Find the highest point of the clutter, pick one
  of the 16 directions at random, start 10 cells from that point on the side opposite the
  direction and push towards (and through) it.
- `RandomPush`: a uniformly random occupied cell and a random direction.
- `RandomPushBeside`: a random direction and a random start on free table (the pusher's whole
  footprint clear) with an object at most 2.4 cm ahead, so that the push moves the object
  instead of passing over it: Push-DQN's exploration.
- `VPGPushHeuristic`: VPG's push heuristic, re-implemented from its description: push where the
  heightmap rises by more than 2 cm within the next 25 cells along the push direction (the
  robot starts just in front of an object's side and pushes into it), smoothed over 25 x 25
  cells; the best such cell over all directions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from pushdqn.actions import N_DIRECTIONS, Push, cell_step
from pushdqn.heightmap import Workspace
from pushdqn.pusher import PUSHER_RADIUS_M

OCCUPIED_HEIGHT_M = 0.005  # a cell higher than this above the table holds an object


class _Stateless:
    def start_episode(self) -> None:
        """A baseline keeps nothing from one push to the next."""


def _random_argmax(values: np.ndarray, rng: np.random.Generator) -> tuple[int, ...]:
    """The index of the maximum, ties broken uniformly at random (argmax would always pick the
    first, biasing every tie towards the top-left corner)."""
    best = np.flatnonzero(values == values.max())
    return np.unravel_index(int(best[rng.integers(len(best))]), values.shape)


def _clip_cell(row: float, col: float, side: int) -> tuple[int, int]:
    return int(np.clip(round(row), 0, side - 1)), int(np.clip(round(col), 0, side - 1))


@dataclass(frozen=True)
class HighestPointHeuristic(_Stateless):
    start_offset_cells: int = 10  # the paper: start 10 pixels before the highest point
    name: str = "heuristic"

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        height = observation["height_m"]
        row, col = _random_argmax(height, rng)
        direction = int(rng.integers(N_DIRECTIONS))
        d_row, d_col = cell_step(direction)
        start = _clip_cell(
            row - self.start_offset_cells * d_row,
            col - self.start_offset_cells * d_col,
            height.shape[0],
        )
        return Push(*start, direction)


@dataclass(frozen=True)
class RandomPush(_Stateless):
    name: str = "random"

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        height = observation["height_m"]
        rows, cols = np.nonzero(height > OCCUPIED_HEIGHT_M)
        if rows.size == 0:  # an empty table: anywhere is as good
            rows, cols = np.indices(height.shape).reshape(2, -1)
        k = int(rng.integers(rows.size))
        return Push(int(rows[k]), int(cols[k]), int(rng.integers(N_DIRECTIONS)))


@dataclass(frozen=True)
class RandomPushBeside(_Stateless):
    reach_cells: int = 12  # an object within this many cells ahead of the start (2.4 cm)
    resolution_m: float = Workspace.resolution_m  # for the pusher's footprint in cells
    name: str = "random-beside"

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        # A push that starts on an object passes over it (the tip starts just above the highest
        # point under its footprint); one that starts beside it, at table height, moves it.
        height = observation["height_m"]
        direction = int(rng.integers(N_DIRECTIONS))
        rows, cols = np.nonzero(self.starts(height, direction))
        if rows.size == 0:  # no free table beside anything (or nothing on it)
            return RandomPush().act(observation, rng)
        k = int(rng.integers(rows.size))
        return Push(int(rows[k]), int(cols[k]), direction)

    def starts(self, height: np.ndarray, direction: int) -> np.ndarray:
        """Cells where the pusher's whole footprint is on empty table and an object lies within
        reach_cells ahead along `direction`."""
        occupied = (height > OCCUPIED_HEIGHT_M).astype(np.uint8)
        radius = int(np.ceil(PUSHER_RADIUS_M / self.resolution_m))
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        free = cv2.dilate(occupied, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0) == 0
        facing = np.zeros(height.shape, bool)
        for cells in range(radius + 1, self.reach_cells + 1):
            facing |= _ahead(occupied, direction, cells) > 0
        return free & facing


def _ahead(height: np.ndarray, direction: int, cells: int) -> np.ndarray:
    """height sampled `cells` along the direction from each cell (0 beyond the map)."""
    d_row, d_col = cell_step(direction)
    shift = np.float32([[1, 0, -cells * d_col], [0, 1, -cells * d_row]])
    return cv2.warpAffine(
        height, shift, height.shape[::-1], flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
    )


@dataclass(frozen=True)
class VPGPushHeuristic(_Stateless):
    look_ahead_cells: int = 25
    rise_m: float = 0.02
    smoothing_cells: int = 25
    name: str = "vpg-heuristic"

    def scores(self, height: np.ndarray) -> np.ndarray:
        """16 x H x W: how much each push start faces a rising edge (0: none)."""
        height = height.astype(np.float32)
        out = np.empty((N_DIRECTIONS, *height.shape), np.float32)
        for k in range(N_DIRECTIONS):
            valid = (_ahead(height, k, self.look_ahead_cells) - height > self.rise_m).astype(
                np.float32
            )
            out[k] = cv2.blur(valid, (self.smoothing_cells, self.smoothing_cells))
        return out

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        scores = self.scores(observation["height_m"])
        if scores.max() <= 0:  # nothing to push against: fall back to a random push
            return RandomPush().act(observation, rng)
        direction, row, col = _random_argmax(scores, rng)
        return Push(int(row), int(col), int(direction))


BASELINES = {
    p.name: p
    for p in (HighestPointHeuristic(), RandomPush(), RandomPushBeside(), VPGPushHeuristic())
}
