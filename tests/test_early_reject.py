"""Early rejection (datagen.early_reject_drops): an attempt the finished heap's check would reject
is rejected as soon as the same fault has lasted that many drops, on an awake copy of the heap,
and only then."""

from __future__ import annotations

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


def _drop(sim: HeapSim) -> physics.HeapResult:
    instances = physics.choose_instances(sim.scene, N_DROPS, np.random.default_rng(0))
    return physics.drop_and_settle(sim.scene, sim.data, instances, sim.params, scene_rng(0, 0, 0))


def test_a_contact_too_deep_for_k_drops_rejects_the_attempt_after_the_kth(blocks_assets):
    # No resting contact is as shallow as 1 nm: every drop leaves a fault.
    late = _sim(blocks_assets, max_penetration_m=1e-9, early_reject_drops=0)
    early = _sim(blocks_assets, max_penetration_m=1e-9, early_reject_drops=2)
    try:
        full, cut = _drop(late), _drop(early)
    finally:
        late.close()
        early.close()
    assert (full.ok, full.reason, len(full.instances)) == (False, "penetration", N_DROPS)
    assert (cut.ok, cut.reason, len(cut.instances)) == (False, "penetration", 2)
    assert cut.instances == full.instances[:2]  # the same drops, cut short
    assert 0 < cut.steps < full.steps
    assert cut.max_penetration_m > 1e-9


@pytest.mark.parametrize(
    "faults, rejected_after",
    [
        (["", "penetration", "", "penetration", "penetration"], None),  # never 3 in a row
        (["penetration", "penetration", "outside_workspace", "outside_workspace", ""], None),
        (["", "outside_workspace", "outside_workspace", "outside_workspace", ""], 4),
    ],
)
def test_only_the_same_fault_k_drops_in_a_row_rejects(
    blocks_assets, monkeypatch, faults, rejected_after
):
    sim = _sim(blocks_assets, early_reject_drops=3)
    seen = iter(faults)

    def scripted(scene, data, active, params, steps):
        reason = next(seen)
        return physics.HeapResult(tuple(active), not reason, reason, steps, 0.0, True)

    monkeypatch.setattr(physics, "early_check", scripted)
    try:
        result = _drop(sim)
    finally:
        sim.close()
    if rejected_after is None:
        assert result.ok, result.reason  # the finished heap's own check passed it
        assert len(result.instances) == N_DROPS
    else:
        assert (result.reason, len(result.instances)) == ("outside_workspace", rejected_after)


def test_the_early_check_finds_an_object_outside_and_leaves_the_heap_as_it_was(blocks_assets):
    sim = _sim(blocks_assets)
    try:
        cube = next(
            i
            for i, inst in enumerate(sim.scene.instances)
            if sim.scene.assets[inst.asset_index].name == "cube"
        )
        outside_m = sim.scene.workspace_size_m / 2 + 0.05
        pose = PlacedPose(cube, np.array([outside_m, 0.0, 0.025]), np.array([1.0, 0, 0, 0]))
        sim.place([pose])
        for _ in range(200):  # long enough for the cube to fall asleep
            mujoco.mj_step(sim.scene.model, sim.data)
        tree = sim.scene.model.body_treeid[sim.scene.instances[cube].body_id]
        assert sim.data.tree_asleep[tree] >= 0  # it sleeps ...
        asleep, qpos = sim.data.tree_asleep.copy(), sim.data.qpos.copy()
        result = physics.early_check(sim.scene, sim.data, [cube], sim.params, 7)
        assert (result.ok, result.reason, result.steps) == (False, "outside_workspace", 7)
        np.testing.assert_array_equal(sim.data.qpos, qpos)
        np.testing.assert_array_equal(sim.data.tree_asleep, asleep)  # ... and still does
    finally:
        sim.close()
