"""Baseline policies return valid pushes where the objects are."""

from __future__ import annotations

import numpy as np
import pytest

from pushdqn.actions import N_DIRECTIONS, Push, cell_step, table_step
from pushdqn.baselines import (
    BASELINES,
    OCCUPIED_HEIGHT_M,
    HighestPointHeuristic,
    RandomPush,
    RandomPushBeside,
    VPGPushHeuristic,
)

SIDE = 224


def _heap() -> dict[str, np.ndarray]:
    height = np.zeros((SIDE, SIDE), np.float32)
    height[100:130, 90:140] = 0.03
    height[110:118, 110:118] = 0.06  # the highest point
    return {"height_m": height, "colour": np.zeros((SIDE, SIDE, 3), np.uint8)}


def test_directions_are_22_5_degrees_apart_and_cells_follow_the_table_axes():
    assert table_step(0) == pytest.approx((1.0, 0.0))
    assert table_step(4) == pytest.approx((0.0, 1.0))
    # +x is +column; +y is -row (row 0 is the workspace's +y edge).
    assert cell_step(0) == pytest.approx((0.0, 1.0))
    assert cell_step(4) == pytest.approx((-1.0, 0.0))
    assert cell_step(2) == pytest.approx((-np.sqrt(0.5), np.sqrt(0.5)))
    push = Push(3, 4, 15)
    assert Push.from_array(push.as_array()) == push
    with pytest.raises(ValueError):
        Push(0, 0, N_DIRECTIONS)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_every_baseline_gives_valid_actions(name):
    obs = _heap()
    rng = np.random.default_rng(0)
    for _ in range(20):
        push = BASELINES[name].act(obs, rng)
        assert 0 <= push.row < SIDE and 0 <= push.col < SIDE and 0 <= push.direction < N_DIRECTIONS


def test_heuristic_starts_ten_cells_before_the_highest_point_and_pushes_through_it():
    obs = _heap()
    rng = np.random.default_rng(1)
    for _ in range(32):
        push = HighestPointHeuristic().act(obs, rng)
        d_row, d_col = cell_step(push.direction)
        # Ten cells along the push direction from the start is a highest cell (within rounding).
        r, c = round(push.row + 10 * d_row), round(push.col + 10 * d_col)
        assert obs["height_m"][r - 1 : r + 2, c - 1 : c + 2].max() == pytest.approx(0.06)
    directions = {HighestPointHeuristic().act(obs, rng).direction for _ in range(200)}
    assert len(directions) == N_DIRECTIONS


def test_random_pushes_start_on_occupied_cells():
    obs = _heap()
    rng = np.random.default_rng(2)
    for _ in range(50):
        push = RandomPush().act(obs, rng)
        assert obs["height_m"][push.row, push.col] > 0.005


def test_vpg_heuristic_pushes_into_a_rising_edge():
    height = np.zeros((SIDE, SIDE), np.float32)
    height[:, 150:] = 0.05  # a wall on the +x side: only pushes towards +x face it
    push = VPGPushHeuristic().act({"height_m": height}, np.random.default_rng(3))
    assert push.direction in (0, 1, 15)  # towards +x, within 22.5 degrees
    assert 125 <= push.col < 150  # in front of the wall, within the look-ahead


def test_vpg_heuristic_on_an_empty_table_falls_back_to_random():
    obs = {"height_m": np.zeros((SIDE, SIDE), np.float32)}
    pushes = [VPGPushHeuristic().act(obs, np.random.default_rng(s)) for s in range(4)]
    assert pushes == [RandomPush().act(obs, np.random.default_rng(s)) for s in range(4)]
    assert len(set(pushes)) > 1  # a random push each time, not one fixed fallback


def test_random_beside_starts_on_free_table_just_before_an_object():
    obs = _heap()
    policy = RandomPushBeside()
    rng = np.random.default_rng(5)
    rows, cols = np.indices((SIDE, SIDE))
    radius_cells = 5  # the 1 cm pusher at 2 mm per cell
    for _ in range(50):
        push = policy.act(obs, rng)
        footprint = (rows - push.row) ** 2 + (cols - push.col) ** 2 <= radius_cells**2
        assert obs["height_m"][footprint].max() <= OCCUPIED_HEIGHT_M  # the tip goes low
        d_row, d_col = cell_step(push.direction)
        ahead = [
            obs["height_m"][round(push.row + k * d_row), round(push.col + k * d_col)]
            for k in range(1, policy.reach_cells + 1)
        ]
        assert max(ahead) > OCCUPIED_HEIGHT_M  # and meets the object within a few cells


def test_random_beside_falls_back_to_a_random_push_inside_a_pile():
    obs = _heap()
    obs["height_m"][:] = 0.02  # objects everywhere: no free start
    rng = np.random.default_rng(6)
    assert not RandomPushBeside().starts(obs["height_m"], 3).any()
    pushes = [RandomPushBeside().act(obs, rng) for _ in range(20)]
    assert len({(p.row, p.col) for p in pushes}) > 1  # RandomPush's draw over occupied cells
