"""The heap simulator the dataset writer (datagen.generate) and the push environment
(pushdqn.env) both run: one compiled scene with its MjData, renderer and settle tolerances.

A heap is a list of active instances (instance-table indices, in drop or record order). It is
made by dropping (a seeded random heap, or given instances) or by placing recorded poses; a
capture labels heap object k as k + 1; `poses()` is the heap's pose record (datagen.poses).

Scene i's randomness comes only from SeedSequence([seed, i, attempt]) and the model is compiled
identically in every process, so a heap does not depend on which process made it or in what order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from datagen import physics
from datagen.config import DatagenConfig
from datagen.errors import SimulationError
from datagen.objects import ObjectAsset
from datagen.poses import PlacedPose, pose_entry
from datagen.render import Frame, SceneRenderer
from datagen.scene import (
    CameraSpec,
    SpecHook,
    activate,
    compile_scene,
    park_all,
    pose_of,
    set_sleep,
)

# What get/set of the simulation state covers: everything mj_step reads, warm starts included,
# so a restored heap continues exactly as the original would have.
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# MuJoCo's state vectors leave out who sleeps, and a sleeping body moves differently from an
# awake one: the snapshot carries the sleep state (the source, tree_asleep, and what MuJoCo
# derives from it) after the integration state.
CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
SLEEP_ARRAYS = ("tree_asleep", "tree_awake", "body_awake", "body_awake_ind", "parent_awake_ind")
SLEEP_ARRAYS += ("dof_awake_ind",)
SLEEP_COUNTS = ("ntree_awake", "nbody_awake", "nparent_awake", "nv_awake")


def scene_rng(seed: int, index: int, attempt: int) -> np.random.Generator:
    """The generator of scene `index`'s attempt `attempt`: a function of these three alone."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, attempt]))


def camera_of(cfg: DatagenConfig) -> CameraSpec:
    return CameraSpec(cfg.camera_height_m, cfg.camera_fov_deg, cfg.image_size, cfg.image_size)


def relabel(
    table_labels: np.ndarray, n_instances: int, active: Sequence[int], ids: Sequence[int]
) -> np.ndarray:
    """Renderer labels (instance-table index + 1, 0 = no object) -> heap labels: instance
    active[k] becomes ids[k]; an instance outside the heap becomes 0."""
    lookup = np.zeros(n_instances + 1, np.int32)
    for index, label in zip(active, ids, strict=True):
        lookup[index + 1] = label
    return lookup[table_labels]


@dataclass(frozen=True)
class DroppedHeap:
    """A random heap that passed the stability checks, and what it took."""

    result: physics.HeapResult
    attempt: int  # the accepted attempt: its generator was scene_rng(seed, index, attempt)
    rejected: list[dict]  # {"attempt", "reason"} of each attempt before it
    steps: int  # physics steps of every attempt, the rejected ones included


class HeapSim:
    """One compiled heap scene, its simulation state and its renderer (creating one costs
    ~100 ms of GL setup: make one per process and close it when done)."""

    def __init__(
        self, assets: Sequence[ObjectAsset], cfg: DatagenConfig, extend: SpecHook | None = None
    ) -> None:
        self.cfg = cfg
        self.scene = compile_scene(
            assets, camera_of(cfg), cfg.workspace_size_m, cfg.timestep_s, extend=extend
        )
        model = self.scene.model
        model.opt.cone = CONES[cfg.friction_cone]
        model.opt.impratio = cfg.impratio
        hulls = [g for inst in self.scene.instances for g in inst.hull_geoms]
        model.geom_condim[hulls] = cfg.contact_condim  # a contact takes the larger of its pair's
        model.geom_solimp[:, :2] = cfg.contact_solimp  # every geom: a contact mixes its pair's
        set_sleep(model, cfg.sleep_tolerance if cfg.sleep else None)
        self.data = mujoco.MjData(self.scene.model)
        self.renderer = SceneRenderer(self.scene)
        self.params = physics.SettleParams.from_config(cfg)
        self.active: list[int] = []  # the heap's instances, in drop or record order

    def close(self) -> None:
        self.renderer.close()

    # ------------------------------------------------------------------ making a heap

    def drop(self, instances: Sequence[int], rng: np.random.Generator) -> physics.HeapResult:
        """Drop `instances` one by one and settle them (physics.drop_and_settle); they are the
        heap afterwards, whether or not it passed the stability checks."""
        result = physics.drop_and_settle(self.scene, self.data, instances, self.params, rng)
        self.active = list(result.instances)
        return result

    def random_heap(self, seed: int, index: int) -> DroppedHeap:
        """Drop heap `index` of stream `seed`, attempt after attempt (each with a fresh derived
        generator) until one passes the stability checks."""
        rejected: list[dict] = []
        steps = 0
        for attempt in range(self.max_attempts()):
            result = self.attempt_heap(seed, index, attempt)
            steps += result.steps
            if result.ok:
                return DroppedHeap(result, attempt, rejected, steps)
            rejected.append({"attempt": attempt, "reason": result.reason})
        reasons = ", ".join(r["reason"] for r in rejected)
        creep = (
            "; for heaps rejected as creeping, raise datagen.rest_check_max_move_m or "
            "datagen.rest_check_max_turn_deg (datagen.rest_check_s=0 turns the check off)"
            if any(r["reason"] == "creeping" for r in rejected)
            else ""
        )
        raise SimulationError(
            f"{self.failure_hint(index)}{creep} (all {self.max_attempts()} attempts failed: "
            f"{reasons})"
        )

    def max_attempts(self) -> int:
        return self.cfg.max_scene_attempts

    def attempt_heap(self, seed: int, index: int, attempt: int) -> physics.HeapResult:
        """Attempt `attempt` of heap `index`: cfg.min_objects to cfg.max_objects instances."""
        rng = scene_rng(seed, index, attempt)
        n = int(rng.integers(self.cfg.min_objects, self.cfg.max_objects + 1))
        return self.drop(physics.choose_instances(self.scene, n, rng), rng)

    def failure_hint(self, index: int) -> str:
        return (
            f"scene {index} failed the stability checks: lower datagen.max_objects, enlarge "
            "datagen.workspace_size_m relative to datagen.drop_region_m, raise "
            "datagen.final_settle_max_steps, or raise datagen.max_scene_attempts"
        )

    def place(self, poses: Sequence[PlacedPose]) -> None:
        """Make the heap these poses, at rest, without simulating (a recorded heap renders the
        same every time)."""
        park_all(self.scene, self.data)
        for index, pos, quat in poses:
            activate(self.scene, self.data, index, pos, quat)
        mujoco.mj_forward(self.scene.model, self.data)
        self.active = [pose.index for pose in poses]

    # ------------------------------------------------------------------ reading it

    def capture(self, rgb: bool, ids: Sequence[int] | None = None) -> Frame:
        """Depth, labels (heap object k is ids[k], default k + 1; 0 = table) and optional RGB."""
        frame = self.renderer.capture(self.data, rgb=rgb)
        if ids is None:
            ids = range(1, len(self.active) + 1)
        labels = relabel(frame.instance_ids, len(self.scene.instances), self.active, ids)
        return Frame(depth_m=frame.depth_m, instance_ids=labels, rgb=frame.rgb)

    def poses(self) -> list[dict[str, Any]]:
        """The heap's pose record (datagen.poses), in heap order."""
        return [pose_entry(self.scene, self.data, index) for index in self.active]

    # ------------------------------------------------------------------ state

    def get_state(self) -> np.ndarray:
        """The full simulation state (see STATE_SPEC) followed by the sleep state (see
        SLEEP_ARRAYS); the heap is `active`."""
        model, data = self.scene.model, self.data
        state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        sleep = [getattr(data, name) for name in SLEEP_ARRAYS]
        counts = np.array([getattr(data, name) for name in SLEEP_COUNTS])
        return np.concatenate([state, *sleep, counts]).astype(np.float64)

    def _set_sleep_state(self, values: np.ndarray) -> None:
        data, start = self.data, 0
        for name in SLEEP_ARRAYS:
            array = getattr(data, name)
            array[:] = values[start : start + array.size].astype(np.int32)
            start += array.size
        for name, value in zip(SLEEP_COUNTS, values[start:], strict=True):
            setattr(data, name, int(value))

    def set_state(self, state: np.ndarray, active: Sequence[int]) -> None:
        """Restore a get_state() snapshot of the heap `active`."""
        model, data = self.scene.model, self.data
        state, sleep = np.split(np.asarray(state), [mujoco.mj_stateSize(model, STATE_SPEC)])
        # Which instances collide and feel gravity lives in the model, not in the state: park
        # everything, then bring the heap's instances back at their snapshot poses.
        park_all(self.scene, data)
        mujoco.mj_setState(model, data, state, STATE_SPEC)
        self.active = list(active)
        for index in self.active:  # collisions and gravity back on, poses untouched
            pos, quat = pose_of(self.scene, data, index)
            adr = self.scene.instances[index].qvel_adr
            vel = data.qvel[adr : adr + 6].copy()
            activate(self.scene, data, index, pos, quat)
            data.qvel[adr : adr + 6] = vel
        # park_all's reset and activate touched the state: set it again, exactly.
        mujoco.mj_setState(model, data, state, STATE_SPEC)
        # MuJoCo skips the kinematics of sleeping bodies: compute every body's pose while all are
        # awake, then put the sleepers back to sleep.
        mujoco.mj_forward(model, data)
        self._set_sleep_state(sleep)
        mujoco.mj_forward(model, data)
