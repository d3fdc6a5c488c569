"""The push environment: gymnasium's checker, a push on an isolated box, an empty push, heaps."""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from datagen.scene import activate, park_all
from pushdqn.actions import Push
from pushdqn.heaps import heap_document, load_heap, save_heap
from tests.conftest import tiny_datagen_config, tiny_env


def _no_score(depth_m, instance_ids, n_objects):
    # A pushdqn.scene_score.ScoreFn with no detections and no masks to draw.
    score = SimpleNamespace(score=0.0, n_true=0, n_false_neg=n_objects)
    return SimpleNamespace(score=score, prediction=None)


@pytest.fixture(scope="module")
def env(blocks_assets):
    e = tiny_env(blocks_assets, _no_score, image_size=256, max_pushes=3)
    yield e
    e.close()


def _cube_heap(env, tmp_path, xy=(0.0, 0.0)):
    cube = next(
        i
        for i, inst in enumerate(env.scene.instances)
        if env.scene.assets[inst.asset_index].name == "cube"
    )
    park_all(env.scene, env.data)
    activate(env.scene, env.data, cube, np.array([*xy, 0.025]), np.array([1.0, 0, 0, 0]))
    mujoco.mj_forward(env.scene.model, env.data)
    path = tmp_path / "cube.json"
    save_heap(path, heap_document(env.scene, env.data, [cube], task="test"))
    return path, cube


def test_gymnasium_env_checker_passes(env):
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)


def test_a_push_moves_an_isolated_cube_by_the_push_length_minus_the_gap(env, tmp_path):
    path, cube = _cube_heap(env, tmp_path)
    env.reset(options={"heap": path})
    # Start 4 cm left of the centre: the 1 cm pusher's edge is 5 mm from the cube's face.
    row, col = env.workspace.world_to_cell(np.array(-0.04), np.array(0.0))
    obs, reward, terminated, truncated, info = env.step(Push(int(row), int(col), 0).as_array())
    pos = env.data.xpos[env.scene.instances[cube].body_id]
    assert pos[0] == pytest.approx(0.1 - 0.005, abs=0.012)
    assert abs(pos[1]) < 0.01
    assert info["change"] and info["changed_pixels"] > 300


def test_a_push_in_empty_space_changes_nothing_and_costs_half_a_point(env, tmp_path):
    path, cube = _cube_heap(env, tmp_path)
    env.reset(options={"heap": path})
    row, col = env.workspace.world_to_cell(np.array(-0.2), np.array(0.15))
    obs, reward, *_, info = env.step(Push(int(row), int(col), 12).as_array())
    assert info["changed_pixels"] == 0 and reward == -0.5


def test_a_saved_heap_reloads_to_the_same_depth(env, tmp_path):
    _, info = env.reset(seed=3)
    doc = heap_document(env.scene, env.data, env.active, task="test")
    save_heap(tmp_path / "h.json", doc)
    for _ in range(2):
        _, again = env.reset(options={"heap": tmp_path / "h.json"})
        assert np.abs(again["depth_m"] - info["depth_m"]).max() < 1e-3
    assert len(load_heap(tmp_path / "h.json", env.scene)) == len(env.active)


def test_playing_a_baseline_writes_the_recording_the_figure_and_the_episode(env, tmp_path):
    from pushdqn.baselines import HighestPointHeuristic
    from pushdqn.play import play

    records = play(env, HighestPointHeuristic(), tmp_path / "play", seed=5, max_pushes=2)
    assert [r["step"] for r in records] == [0, 1, 2]
    for name in ("recording.rrd", "before_after.png", "episode.jsonl"):
        assert (tmp_path / "play" / name).stat().st_size > 0


def test_an_episode_restored_from_its_state_continues_identically(env):
    from pushdqn.baselines import RandomPush

    env.reset(seed=11)
    rng = np.random.default_rng(0)
    obs, *_ = env.step(RandomPush().act({"height_m": env._obs["height_m"]}, rng).as_array())
    state = env.get_state()
    push = RandomPush().act(obs, np.random.default_rng(1)).as_array()
    first = env.step(push)[0]["height_m"]
    restored, _ = env.set_state(state)
    assert np.array_equal(restored["height_m"], obs["height_m"])
    second = env.step(push)[0]["height_m"]
    assert np.array_equal(first, second)


def test_the_pusher_is_pushdqns_body_never_an_object_and_never_drawn(env, blocks_assets):
    from datagen.scene import compile_scene
    from datagen.sim import camera_of
    from pushdqn.pusher import PUSHER_BODY, PUSHER_GROUP, pusher_mocap

    model = env.scene.model
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PUSHER_BODY)
    assert env.pusher == pusher_mocap(model) == model.body_mocapid[body] >= 0
    assert PUSHER_BODY not in {inst.body for inst in env.scene.instances}
    tip = np.flatnonzero(model.geom_bodyid == body)
    assert tip.size == 1 and env.scene.geom_to_instance[tip[0]] == 0
    assert model.geom_group[tip[0]] == PUSHER_GROUP > 2  # MuJoCo draws groups 0-2 only
    cfg = tiny_datagen_config()
    plain = compile_scene(blocks_assets, camera_of(cfg), cfg.workspace_size_m, cfg.timestep_s)
    with pytest.raises(ValueError, match="extend=pushdqn.pusher.add_pusher"):
        pusher_mocap(plain.model)
