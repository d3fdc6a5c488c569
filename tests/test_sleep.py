"""Sleeping bodies (datagen.sleep): heaps are truly at rest (the rest check rejects a heap that
creeps once everything wakes), penetration is measured between sleeping bodies too, a snapshot
keeps who sleeps, and a push wakes what it touches."""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import pytest

from datagen import physics
from datagen.poses import PlacedPose
from datagen.scene import pose_of, sleep_set, wake_all
from datagen.sim import HeapSim
from pushdqn.actions import Push
from tests.conftest import tiny_datagen_config

REST_S = 1.0
MAX_DRIFT_M = 1e-3  # the bound: a heap at rest moves less than 1 mm ...
MAX_TURN_DEG = 1.0  # ... and turns less than 1 degree in a second of awake simulation


SLEEPING = {"sleep": True, "rest_window_s": 0.25}


@pytest.fixture(scope="module")
def sim(blocks_assets):
    s = HeapSim(blocks_assets, tiny_datagen_config(image_size=96, **SLEEPING))
    yield s
    s.close()


def _instances(scene, name: str) -> list[int]:
    return [
        i for i, inst in enumerate(scene.instances) if scene.assets[inst.asset_index].name == name
    ]


def _asleep(sim_or_env, index: int) -> bool:
    scene, data = sim_or_env.scene, sim_or_env.data
    return bool(data.tree_asleep[scene.model.body_treeid[scene.instances[index].body_id]] >= 0)


def _step(model, data, seconds: float) -> None:
    for _ in range(round(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)


def _turn_deg(q0: np.ndarray, q1: np.ndarray) -> float:
    return float(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))))


@pytest.mark.parametrize("index", [0, 1, 2])
def test_a_heap_made_with_sleeping_is_at_rest_when_everything_wakes(sim, index):
    assert sim.cfg.sleep
    heap = sim.random_heap(seed=3, index=index)
    model, data = sim.scene.model, sim.data
    before = [pose_of(sim.scene, data, i) for i in sim.active]
    with sleep_set(model, None):  # all awake
        wake_all(model, data)
        _step(model, data, REST_S)
    after = [pose_of(sim.scene, data, i) for i in sim.active]
    drift = max(
        float(np.linalg.norm(p1 - p0)) for (p0, _), (p1, _) in zip(before, after, strict=True)
    )
    turn = max(_turn_deg(q0, q1) for (_, q0), (_, q1) in zip(before, after, strict=True))
    assert heap.result.ok
    assert drift < MAX_DRIFT_M and turn < MAX_TURN_DEG, (drift, turn)


def test_penetration_between_sleeping_bodies_is_measured_and_rejects_the_heap(sim):
    first, second = _instances(sim.scene, "cube")[:2]
    sim.place([_pose(first, (0.0, 0.0)), _pose(second, (0.08, 0.0))])
    model, data = sim.scene.model, sim.data
    _step(model, data, 0.5)
    assert _asleep(sim, first) and _asleep(sim, second)
    # Push the second cube 5 mm into the first while both sleep: the final check, made with
    # every body awake, measures it and rejects the heap.
    data.qpos[sim.scene.instances[second].qpos_adr] = 0.045
    wake_all(model, data)
    assert physics.max_penetration(data) == pytest.approx(0.005, abs=0.0015)
    result = physics.check_heap(sim.scene, data, (first, second), sim.params, 0, True)
    assert (result.ok, result.reason) == (False, "penetration")


def _pose(index: int, xy: tuple[float, float], z_m: float = 0.025) -> PlacedPose:
    """An upright 5 cm cube resting at `z_m` (its centre)."""
    return PlacedPose(index, np.array([*xy, z_m]), np.array([1.0, 0.0, 0.0, 0.0]))


def test_parked_bodies_sleep_when_sleeping_is_on(blocks_assets):
    cfg = tiny_datagen_config()
    assert cfg.sleep and cfg.rest_window_s > 0  # the defaults
    for sleep in (False, True):
        heap_sim = HeapSim(blocks_assets, dataclasses.replace(cfg, sleep=sleep))
        try:
            heap_sim.random_heap(seed=3, index=0)
            _step(heap_sim.scene.model, heap_sim.data, 0.2)
            parked = set(range(len(heap_sim.scene.instances))) - set(heap_sim.active)
            asleep = {i for i in parked if _asleep(heap_sim, i)}
            # Parked bodies are gravity-compensated: still, they sleep (all of them) when allowed.
            assert asleep == (parked if sleep else set())
        finally:
            heap_sim.close()


def test_the_rest_proof_waits_for_a_sliding_cube_to_stop(sim):
    # A cube shoved along the table slides for a few steps, then friction stops it: the proof
    # fails on the windows in which it slides and passes once it rests.
    cube = _instances(sim.scene, "cube")[0]
    sim.place([_pose(cube, (0.0, 0.0))])
    data = sim.data
    adr = sim.scene.instances[cube].qvel_adr
    data.qvel[adr] = 0.3
    params = dataclasses.replace(sim.params, rest_window_s=0.1)  # 20 steps
    _, at_rest = physics.prove_rest(sim.scene, data, [cube], params, max_steps=20)
    assert not at_rest  # it slid in the first window
    steps, at_rest = physics.prove_rest(sim.scene, data, [cube], params, max_steps=1000)
    assert at_rest and steps >= 20
    assert np.abs(data.qvel[adr : adr + 6]).max() < 1e-3


def test_the_rest_check_measures_a_slide_on_a_copy_and_leaves_the_heap_as_it_was(sim):
    cube = _instances(sim.scene, "cube")[0]
    sim.place([_pose(cube, (0.0, 0.0))])
    model, data = sim.scene.model, sim.data
    adr = sim.scene.instances[cube].qvel_adr
    data.qvel[adr] = 0.3  # shoved along +x: friction stops it within a few centimetres
    qpos, qvel, time_s = data.qpos.copy(), data.qvel.copy(), data.time
    flags, tolerance = model.opt.enableflags, model.opt.sleep_tolerance
    awake = physics.awake_motion(sim.scene, data, [cube], seconds=1.0)
    assert awake.steps == round(1.0 / model.opt.timestep)
    # v^2 / (2 mu g) with MuJoCo's default sliding friction 1: 4.6 mm; soft contacts add a little.
    assert 3e-3 < awake.move_m < 10e-3 and awake.turn_deg < 1.0
    assert np.array_equal(data.qpos, qpos) and np.array_equal(data.qvel, qvel)
    assert data.time == time_s
    # Allowed to fall asleep below 0.1 mm/s, the cube sleeps once it has stopped, as far on.
    napping = physics.awake_motion(sim.scene, data, [cube], 1.0, sleep_tolerance=1e-4)
    assert napping.move_m == pytest.approx(awake.move_m, abs=1e-4)
    tree = model.body_treeid[sim.scene.instances[cube].body_id]
    assert napping.data.tree_asleep[tree] >= 0 and awake.data.tree_asleep[tree] < 0
    assert (model.opt.enableflags, model.opt.sleep_tolerance) == (flags, tolerance)
    sim.place([_pose(cube, (0.0, 0.0))])  # the same cube at rest hardly moves
    still = physics.awake_motion(sim.scene, sim.data, [cube], seconds=1.0)
    assert still.move_m < 1e-4 and still.turn_deg < 0.01


def test_a_heap_that_moves_once_everything_is_awake_settles_on_or_is_rejected(sim, monkeypatch):
    # Speed tolerances this loose and no proof accept a sliding cube as settled after the first
    # 10 steps (it still moves at ~0.5 m/s, 13 mm to go): only the rest check sees it move. With
    # one check the heap is rejected as creeping; with two it settles on from where the first
    # left it (the cube has stopped there) and passes the second; without the check it passes
    # where it was.
    cube = _instances(sim.scene, "cube")[0]
    loose = dataclasses.replace(
        sim.params, linear_velocity_m_s=10.0, angular_velocity_rad_s=100.0, rest_window_s=0.0
    )
    checked = []  # the heap each check was handed
    measure = physics.awake_motion
    monkeypatch.setattr(
        physics, "awake_motion", lambda s, d, *a: checked.append(d.qpos.copy()) or measure(s, d, *a)
    )
    check = round(1.0 / sim.scene.model.opt.timestep)
    cases = {  # (check s, tries): ok, reason, steps (settles stop after 10 steps, a check runs 200)
        (1.0, 1): (False, "creeping", 10 + check),
        (1.0, 2): (True, "", 10 + check + 10 + check),
        (0.0, 1): (True, "", 10),
    }
    x_m = {}
    for (check_s, tries), expected in cases.items():
        sim.place([_pose(cube, (0.0, 0.0))])
        sim.data.qvel[sim.scene.instances[cube].qvel_adr] = 1.0
        params = dataclasses.replace(loose, rest_check_s=check_s, rest_check_tries=tries)
        checked.clear()
        result = physics.finish_heap(sim.scene, sim.data, [cube], params, 0)
        assert (result.ok, result.reason, result.steps) == expected
        assert len(checked) == (tries if check_s else 0)
        if result.ok and checked:  # the heap kept is the one its passed check was handed
            assert np.array_equal(sim.data.qpos, checked[-1])
        x_m[check_s, tries] = pose_of(sim.scene, sim.data, cube)[0][0]
    assert x_m[1.0, 1] == pytest.approx(x_m[0.0, 1])  # a rejected heap is left as it was checked
    assert x_m[1.0, 2] - x_m[0.0, 1] > 5e-3  # the heap kept is the one after the slide


def test_a_heap_that_fails_the_check_and_then_the_proof_is_rejected_as_creeping(sim, monkeypatch):
    # The first check sees motion; settling on from there, the proof does not come to rest
    # within its cap: that heap creeps (not "unsettled", which names the speed tolerances).
    cube = _instances(sim.scene, "cube")[0]
    sim.place([_pose(cube, (0.0, 0.0))])
    proofs = iter([True, False])
    monkeypatch.setattr(physics, "prove_rest", lambda *a, **k: (10, next(proofs)))
    moving = physics.Motion(0.01, 0.0, 200, copy.copy(sim.data))
    monkeypatch.setattr(physics, "awake_motion", lambda *a: moving)
    params = dataclasses.replace(sim.params, rest_check_tries=2)
    result = physics.finish_heap(sim.scene, sim.data, [cube], params, 0)
    assert (result.ok, result.reason) == (False, "creeping")


def test_a_push_wakes_the_stack_it_touches(blocks_assets, tmp_path):
    from pushdqn.env import EnvConfig, PushEnv
    from pushdqn.heaps import heap_document, save_heap

    datagen_cfg = tiny_datagen_config(image_size=256, **SLEEPING)
    env = PushEnv(blocks_assets, datagen_cfg, _no_score, EnvConfig(4, 6, max_pushes=3))
    try:
        bottom, top = _instances(env.scene, "cube")[:2]
        env.sim.place([_pose(bottom, (0.0, 0.0)), _pose(top, (0.0, 0.0), z_m=0.075)])
        path = tmp_path / "stack.json"
        save_heap(path, heap_document(env.scene, env.data, [bottom, top], task="test"))
        env.reset(options={"heap": path})
        _step(env.scene.model, env.data, 0.5)
        assert _asleep(env, bottom) and _asleep(env, top)
        top_before, _ = pose_of(env.scene, env.data, top)
        # From 4 cm left of the stack along +x: the pusher meets the bottom cube only.
        row, col = env.workspace.world_to_cell(np.array(-0.04), np.array(0.0))
        env.step(Push(int(row), int(col), 0).as_array())
        top_after, _ = pose_of(env.scene, env.data, top)
        assert np.linalg.norm(top_after - top_before) > 0.01  # carried along or knocked off
    finally:
        env.close()


def _no_score(depth_m, instance_ids, n_objects):
    from types import SimpleNamespace

    score = SimpleNamespace(score=0.0, n_true=0, n_false_neg=n_objects)
    return SimpleNamespace(score=score, prediction=None)


def test_object_contacts_get_the_configured_friction_dimensions(blocks_assets):
    # Torsional friction (condim 4) is what stops resting washers and pulleys spinning in place.
    for condim in (3, 4):
        heap_sim = HeapSim(blocks_assets, tiny_datagen_config(contact_condim=condim))
        try:
            hulls = [g for inst in heap_sim.scene.instances for g in inst.hull_geoms]
            assert set(heap_sim.scene.model.geom_condim[hulls].tolist()) == {condim}
            assert heap_sim.random_heap(seed=3, index=0).result.ok
            data = heap_sim.data
            assert data.ncon > 0 and set(data.contact.dim[: data.ncon].tolist()) == {condim}
        finally:
            heap_sim.close()
    with pytest.raises(ValueError, match="contact_condim must be 3, 4 or 6"):
        tiny_datagen_config(contact_condim=5)
