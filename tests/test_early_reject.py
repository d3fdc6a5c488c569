"""Early rejection (datagen.early_reject_drops): an attempt in which an object has lain outside
the workspace after that many settled drops in a row is rejected there, and only then."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from datagen import physics
from datagen.poses import PlacedPose
from datagen.sim import HeapSim, scene_rng
from tests.conftest import tiny_datagen_config

N_DROPS = 5


def _sim(blocks_assets, **changes) -> HeapSim:
    return HeapSim(blocks_assets, tiny_datagen_config(sleep=True, **changes))


def _drop(sim: HeapSim, scene=None) -> physics.HeapResult:
    """N_DROPS objects dropped as heap 0 of seed 0 would be (into `scene`, default sim's)."""
    scene = scene or sim.scene
    instances = physics.choose_instances(scene, N_DROPS, np.random.default_rng(0))
    return physics.drop_and_settle(scene, sim.data, instances, sim.params, scene_rng(0, 0, 0))


def test_an_object_outside_after_k_drops_rejects_the_attempt_after_the_kth(blocks_assets):
    # In a 1 mm workspace every object lands outside it; each drop adds one more.
    late = _sim(blocks_assets, early_reject_drops=0)
    early = _sim(blocks_assets, early_reject_drops=2)
    try:
        full = _drop(late, dataclasses.replace(late.scene, workspace_size_m=0.001))
        cut = _drop(early, dataclasses.replace(early.scene, workspace_size_m=0.001))
    finally:
        late.close()
        early.close()
    assert (full.ok, full.reason, len(full.instances)) == (False, "outside_workspace", N_DROPS)
    assert (cut.ok, cut.reason, len(cut.instances)) == (False, "outside_workspace", 2)
    assert cut.instances == full.instances[:2]  # the same drops, the rest not made
    assert 0 < cut.steps < full.steps


A, B = 3, 4  # two objects
UNSETTLED = None  # a drop whose settle ran out of steps


@pytest.mark.parametrize(
    "outside, rejected_after",
    [
        ([set()] * 5, None),
        ([set(), {A}, set(), {A}, {A}], None),  # never 3 drops in a row
        ([{A}, {B}, {A}, {B}, {A}], None),  # not the same object
        ([{A}, {A}, UNSETTLED, {A}, {A}], None),  # a drop still moving breaks the run
        ([set(), {A}, {A, B}, {A}, set()], 4),
    ],
)
def test_only_an_object_outside_k_settled_drops_in_a_row_rejects(
    blocks_assets, monkeypatch, outside, rejected_after
):
    sim = _sim(blocks_assets, early_reject_drops=3)
    seen = iter(outside)
    drop_settles = sim.params.max_steps_per_drop
    real_settle = physics.settle

    def scripted_settle(scene, data, active, params, max_steps):
        steps, settled = real_settle(scene, data, active, params, max_steps)
        if max_steps != drop_settles:  # the final settle and the proof run as they are, and
            scripted_settle.outside = set()  # the finished heap's check sees nothing outside
            return steps, settled
        scripted_settle.outside = next(seen)
        return steps, scripted_settle.outside is not UNSETTLED

    def scripted_outside(scene, data, active):
        return tuple(scripted_settle.outside or ())

    monkeypatch.setattr(physics, "settle", scripted_settle)
    monkeypatch.setattr(physics, "outside_workspace", scripted_outside)
    try:
        result = _drop(sim)
    finally:
        sim.close()
    if rejected_after is None:
        assert result.ok, result.reason  # the finished heap's own check passed it
        assert len(result.instances) == N_DROPS
    else:
        assert (result.ok, result.reason) == (False, "outside_workspace")
        assert len(result.instances) == rejected_after


def test_a_sleeping_object_outside_the_workspace_is_found(blocks_assets):
    sim = _sim(blocks_assets)
    try:
        model, scene = sim.scene.model, sim.scene
        cubes = [
            i
            for i, inst in enumerate(scene.instances)
            if scene.assets[inst.asset_index].name == "cube"
        ]
        outside_m = scene.workspace_size_m / 2 + 0.05
        sim.place([_cube_at(cubes[0], (outside_m, 0.0)), _cube_at(cubes[1], (0.0, 0.0))])
        for _ in range(200):  # a second: long enough for resting cubes to fall asleep
            mujoco.mj_step(model, sim.data)
        assert sim.data.tree_asleep[model.body_treeid[scene.instances[cubes[0]].body_id]] >= 0
        assert physics.outside_workspace(scene, sim.data, cubes[:2]) == (cubes[0],)
    finally:
        sim.close()


def _cube_at(index: int, xy: tuple[float, float]) -> PlacedPose:
    """An upright 5 cm cube resting on the table at `xy`."""
    return PlacedPose(index, np.array([*xy, 0.025]), np.array([1.0, 0.0, 0.0, 0.0]))
