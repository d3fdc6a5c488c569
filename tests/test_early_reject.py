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
    """N_DROPS objects dropped as heap 0 of seed 0 would be."""
    instances = physics.choose_instances(sim.scene, N_DROPS, np.random.default_rng(0))
    return physics.drop_and_settle(sim.scene, sim.data, instances, sim.params, scene_rng(0, 0, 0))


def test_a_contact_too_deep_after_the_first_drop_rejects_the_attempt_there(blocks_assets):
    # No resting contact is as shallow as 1 nm: the first object on the table is a fault.
    late = _sim(blocks_assets, max_penetration_m=1e-9, early_reject_drops=0)
    early = _sim(blocks_assets, max_penetration_m=1e-9, early_reject_drops=1)
    try:
        full, cut = _drop(late), _drop(early)
    finally:
        late.close()
        early.close()
    assert (full.ok, full.reason, len(full.instances)) == (False, "penetration", N_DROPS)
    assert (cut.ok, cut.reason, len(cut.instances)) == (False, "penetration", 1)
    assert cut.instances == full.instances[:1]  # the same drop, the rest not made
    assert 0 < cut.steps < full.steps
    assert cut.max_penetration_m > 1e-9


A, B = (3,), (4,)  # who: one object or another
OUT, DEEP = "outside_workspace", "penetration"
UNSETTLED = None  # a drop whose settle ran out of steps


@pytest.mark.parametrize(
    "faults, rejected_after",
    [
        ([("", ())] * 5, None),
        ([("", ()), (DEEP, A), ("", ()), (DEEP, A), (DEEP, A)], None),  # never 3 in a row
        ([(DEEP, A), (DEEP, A), (OUT, A), (OUT, A), ("", ())], None),  # not the same reason
        ([(DEEP, A), (DEEP, B), (DEEP, A), (DEEP, B), (DEEP, A)], None),  # not the same bodies
        ([(OUT, A), (OUT, A), UNSETTLED, (OUT, A), (OUT, A)], None),  # a drop still moving
        ([("", ()), (OUT, A), (OUT, A), (OUT, A), ("", ())], 4),
    ],
)
def test_only_the_same_fault_k_settled_drops_in_a_row_rejects(
    blocks_assets, monkeypatch, faults, rejected_after
):
    sim = _sim(blocks_assets, early_reject_drops=3)
    seen = iter(faults)
    drop_settles = sim.params.max_steps_per_drop
    real_settle = physics.settle

    def scripted_settle(scene, data, active, params, max_steps):
        steps, settled = real_settle(scene, data, active, params, max_steps)
        if max_steps != drop_settles:  # the final settle and the proof run as they are
            return steps, settled
        fault = next(seen)
        scripted_settle.fault = fault
        return steps, fault is not UNSETTLED

    def scripted_check(scene, data, active, params, steps, scratch=None):
        reason, who = scripted_settle.fault
        result = physics.HeapResult(tuple(active), not reason, reason, steps, 0.0, True)
        return physics.Fault(reason, who, result)

    monkeypatch.setattr(physics, "settle", scripted_settle)
    monkeypatch.setattr(physics, "early_check", scripted_check)
    try:
        result = _drop(sim)
    finally:
        sim.close()
    if rejected_after is None:
        assert result.ok, result.reason  # the finished heap's own check passed it
        assert len(result.instances) == N_DROPS
    else:
        assert (result.ok, result.reason) == (False, OUT)
        assert len(result.instances) == rejected_after


def test_the_early_check_measures_sleeping_bodies_awake_on_a_copy(blocks_assets):
    sim = _sim(blocks_assets)
    try:
        first, second = _cubes(sim)[:2]
        sim.place([_cube_at(first, (0.0, 0.0)), _cube_at(second, (0.08, 0.0))])
        _sleep(sim, [first, second])
        # The second cube 5 mm into the first while both sleep: the heap's contacts are still
        # those of its last step, and only the copy, woken and recomputed, sees the new one.
        sim.data.qpos[sim.scene.instances[second].qpos_adr] = 0.045
        assert physics.max_penetration(sim.data) < 1e-3
        asleep, qpos = sim.data.tree_asleep.copy(), sim.data.qpos.copy()
        fault = physics.early_check(sim.scene, sim.data, [first, second], sim.params, 7)
        bodies = tuple(sorted(sim.scene.instances[i].body_id for i in (first, second)))
        assert (fault.reason, fault.who, fault.result.steps) == (DEEP, bodies, 7)
        assert fault.result.max_penetration_m == pytest.approx(0.005, abs=0.0015)
        np.testing.assert_array_equal(sim.data.qpos, qpos)
        np.testing.assert_array_equal(sim.data.tree_asleep, asleep)
        assert physics.max_penetration(sim.data) < 1e-3  # the heap itself is not recomputed
    finally:
        sim.close()


def _cubes(sim: HeapSim) -> list[int]:
    return [
        i
        for i, inst in enumerate(sim.scene.instances)
        if sim.scene.assets[inst.asset_index].name == "cube"
    ]


def _cube_at(index: int, xy: tuple[float, float]) -> PlacedPose:
    """An upright 5 cm cube resting on the table at `xy`."""
    return PlacedPose(index, np.array([*xy, 0.025]), np.array([1.0, 0.0, 0.0, 0.0]))


def _sleep(sim: HeapSim, instances: list[int]) -> None:
    """Simulate a second (long enough for resting cubes to fall asleep); `instances` sleep."""
    model = sim.scene.model
    for _ in range(200):
        mujoco.mj_step(model, sim.data)
    for index in instances:
        assert sim.data.tree_asleep[model.body_treeid[sim.scene.instances[index].body_id]] >= 0


def test_the_early_check_finds_an_object_outside_and_leaves_the_heap_as_it_was(blocks_assets):
    sim = _sim(blocks_assets)
    try:
        cube = _cubes(sim)[0]
        outside_m = sim.scene.workspace_size_m / 2 + 0.05
        sim.place([_cube_at(cube, (outside_m, 0.0))])
        _sleep(sim, [cube])
        asleep, qpos = sim.data.tree_asleep.copy(), sim.data.qpos.copy()
        fault = physics.early_check(sim.scene, sim.data, [cube], sim.params, 7)
        assert (fault.reason, fault.who, fault.result.ok) == (OUT, (cube,), False)
        np.testing.assert_array_equal(sim.data.qpos, qpos)
        np.testing.assert_array_equal(sim.data.tree_asleep, asleep)  # it still sleeps
    finally:
        sim.close()
