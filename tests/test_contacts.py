"""Contact settings of the heap simulation: solimp hardness, noslip in the rest proof, and the
one retry loop of heaps and layouts."""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import pytest

from datagen import physics
from datagen.config import DatagenConfig
from datagen.errors import SimulationError
from datagen.poses import PlacedPose
from datagen.sim import HeapSim
from tests.conftest import tiny_datagen_config


def _cube(sim: HeapSim) -> int:
    return next(
        i
        for i, inst in enumerate(sim.scene.instances)
        if sim.scene.assets[inst.asset_index].name == "cube"
    )


def _resting_penetration_m(assets, solimp: tuple[float, float]) -> float:
    """Penetration of a cube resting on the table after 1 s, every body awake."""
    sim = HeapSim(assets, tiny_datagen_config(sleep=False, contact_solimp=solimp))
    try:
        cube = _cube(sim)
        half = sim.scene.assets[sim.scene.instances[cube].asset_index].bounding_radius_m
        sim.place([PlacedPose(cube, np.array([0.0, 0.0, half]), np.array([1.0, 0, 0, 0]))])
        for _ in range(200):
            mujoco.mj_step(sim.scene.model, sim.data)
        mujoco.mj_forward(sim.scene.model, sim.data)
        return physics.max_penetration(sim.data)
    finally:
        sim.close()


def test_harder_contact_impedance_lets_a_resting_cube_sink_less(blocks_assets):
    soft = _resting_penetration_m(blocks_assets, (0.9, 0.95))
    hard = _resting_penetration_m(blocks_assets, (0.99, 0.999))
    assert 0.0 < hard < 0.5 * soft


def test_the_rest_proof_runs_noslip_and_gives_the_model_back(blocks_assets, monkeypatch):
    sim = HeapSim(blocks_assets, tiny_datagen_config(rest_noslip_iterations=7))
    try:
        cube = _cube(sim)
        sim.place([PlacedPose(cube, np.array([0.0, 0.0, 0.04]), np.array([1.0, 0, 0, 0]))])
        seen: list[int] = []
        step = mujoco.mj_step

        def recording_step(model, data):
            seen.append(int(model.opt.noslip_iterations))
            step(model, data)

        monkeypatch.setattr(physics.mujoco, "mj_step", recording_step)
        params = dataclasses.replace(sim.params, rest_window_s=0.05)
        physics.prove_rest(sim.scene, sim.data, [cube], params, max_steps=100)
        assert seen and set(seen) == {7}
        assert sim.scene.model.opt.noslip_iterations == 0  # the drops run without it
    finally:
        sim.close()


@pytest.mark.parametrize(
    ("changes", "named"),
    [
        ({"contact_solimp": (0.99, 0.9)}, "contact_solimp"),
        ({"contact_solimp": (0.0, 0.9)}, "contact_solimp"),
        ({"rest_noslip_iterations": -1}, "rest_noslip_iterations"),
        ({"rest_check_s": -1.0}, "rest_check_s"),
        ({"rest_check_max_turn_deg": 0.0}, "rest_check_max_turn_deg"),
    ],
)
def test_bad_contact_settings_are_refused_by_name(changes, named):
    with pytest.raises(ValueError, match=named):
        DatagenConfig(**changes)


def _failure_message(sim: HeapSim, index: int) -> str:
    """The SimulationError of heap `index` of seed 0, whose every attempt must fail."""
    try:
        with pytest.raises(SimulationError) as error:
            sim.random_heap(seed=0, index=index)
    finally:
        sim.close()
    return str(error.value)


def test_a_heap_that_never_passes_names_the_scene_the_reasons_and_the_fix(blocks_assets):
    # No resting contact is as shallow as 1 nm: every attempt is rejected for penetration.
    cfg = tiny_datagen_config(max_penetration_m=1e-9, max_scene_attempts=2)
    message = _failure_message(HeapSim(blocks_assets, cfg), index=4)
    assert "scene 4" in message and "all 2 attempts failed: penetration, penetration" in message
    assert "datagen.max_scene_attempts" in message
    assert "creeping" not in message  # the rest check's fix is named only where it rejected


def test_a_heap_rejected_as_creeping_names_the_rest_check_keys(blocks_assets, monkeypatch):
    # Every check sees an object move 1 cm: every attempt creeps, and the message says which keys
    # loosen or turn off the check.
    def moving(scene, data, *args):
        return physics.Motion(0.01, 0.0, 200, copy.copy(data))

    monkeypatch.setattr(physics, "awake_motion", moving)
    message = _failure_message(HeapSim(blocks_assets, tiny_datagen_config(max_scene_attempts=1)), 1)
    assert "all 1 attempts failed: creeping" in message
    assert "datagen.rest_check_max_move_m" in message and "rest_check_s=0" in message
