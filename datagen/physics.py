"""Dropping objects one by one onto the table and letting them settle, with stability checks."""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import NamedTuple

import mujoco
import numpy as np

from common.config_fields import params_from_config
from datagen.scene import (
    CompiledScene,
    activate,
    park_all,
    sleep_enabled,
    sleep_set,
    wake_all,
)

# SettleParams field -> its DatagenConfig key, where the names differ.
_SETTLE_KEYS = {
    "linear_velocity_m_s": "settle_linear_velocity_m_s",
    "angular_velocity_rad_s": "settle_angular_velocity_rad_s",
    "max_steps_per_drop": "settle_max_steps",
    "final_max_steps": "final_settle_max_steps",
}

SETTLE_CHECK_EVERY = 10  # steps between velocity checks: checking costs about as much as a step


@dataclass(frozen=True)
class SettleParams:
    """Named tolerances of the drop-and-settle loop (all from DatagenConfig)."""

    linear_velocity_m_s: float
    angular_velocity_rad_s: float
    max_steps_per_drop: int
    final_max_steps: int
    drop_clearance_m: float
    drop_region_m: float
    max_penetration_m: float
    early_reject_drops: int
    rest_window_s: float
    rest_max_drift_m: float
    rest_max_turn_deg: float
    rest_noslip_iterations: int
    rest_check_s: float
    rest_check_max_move_m: float
    rest_check_max_turn_deg: float
    rest_check_sleep_tolerance: float
    rest_check_tries: int

    @classmethod
    def from_config(cls, cfg) -> SettleParams:
        return params_from_config(cls, cfg, _SETTLE_KEYS)


@dataclass(frozen=True)
class HeapResult:
    """Outcome of one heap simulation."""

    instances: tuple[int, ...]  # instance indices in drop order
    ok: bool
    reason: str  # "" when ok; else nan / outside_workspace / penetration / unsettled / creeping
    steps: int  # physics steps, the rest checks' (simulated on copies of the heap) included
    max_penetration_m: float
    settled: bool


def random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed rotation as a unit quaternion (w, x, y, z)."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _speeds(
    scene: CompiledScene, data: mujoco.MjData, active: Sequence[int]
) -> tuple[float, float]:
    """Largest linear (m/s) and angular (rad/s) speed over the active instances."""
    adr = np.array([scene.instances[i].qvel_adr for i in active])
    vel = data.qvel[adr[:, None] + np.arange(6)]
    return float(np.linalg.norm(vel[:, :3], axis=1).max()), float(
        np.linalg.norm(vel[:, 3:], axis=1).max()
    )


def settle(
    scene: CompiledScene,
    data: mujoco.MjData,
    active: Sequence[int],
    params: SettleParams,
    max_steps: int,
) -> tuple[int, bool]:
    """Step until every active instance is below both speed tolerances (checked every
    SETTLE_CHECK_EVERY steps) or `max_steps` is reached. Returns (steps taken, settled)."""
    steps = 0
    while steps < max_steps:
        for _ in range(SETTLE_CHECK_EVERY):
            mujoco.mj_step(scene.model, data)
        steps += SETTLE_CHECK_EVERY
        if not np.all(np.isfinite(data.qvel)):
            return steps, False
        lin, ang = _speeds(scene, data, active)
        if lin < params.linear_velocity_m_s and ang < params.angular_velocity_rad_s:
            return steps, True
    return steps, False


def max_penetration(data: mujoco.MjData) -> float:
    """Deepest contact penetration in metres (0 when nothing interpenetrates)."""
    if data.ncon == 0:
        return 0.0
    return float(max(0.0, -data.contact.dist[: data.ncon].min()))


def heap_top(scene: CompiledScene, data: mujoco.MjData, active: Sequence[int]) -> float:
    """Highest point of any active object's bounding sphere (m); 0 for an empty table."""
    if not active:
        return 0.0
    z = [
        data.xpos[scene.instances[i].body_id, 2]
        + scene.assets[scene.instances[i].asset_index].bounding_radius_m
        for i in active
    ]
    return float(max(z))


def drop_and_settle(
    scene: CompiledScene,
    data: mujoco.MjData,
    instances: Sequence[int],
    params: SettleParams,
    rng: np.random.Generator,
) -> HeapResult:
    """Drop `instances` one by one with random orientations over the drop region, settling after
    each, then settle the whole heap and check it (finite state, inside the workspace, penetration
    within the limit, at rest)."""
    park_all(scene, data)
    mujoco.mj_forward(scene.model, data)
    half_region = params.drop_region_m / 2.0
    active: list[int] = []
    total_steps = 0
    outside: list[set[int]] = []  # after each drop: the instances outside the workspace
    for index in instances:
        radius = scene.assets[scene.instances[index].asset_index].bounding_radius_m
        xy = rng.uniform(-half_region, half_region, size=2)
        z = heap_top(scene, data, active) + radius + params.drop_clearance_m
        activate(scene, data, index, np.array([xy[0], xy[1], z]), random_quaternion(rng))
        active.append(index)
        mujoco.mj_forward(scene.model, data)
        steps, settled = settle(scene, data, active, params, params.max_steps_per_drop)
        total_steps += steps
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            return HeapResult(tuple(active), False, "nan", total_steps, float("nan"), False)
        if params.early_reject_drops <= 0:
            continue
        # Only a drop that settled counts: an object still rolling may come back.
        outside.append(set(outside_workspace(scene, data, active)) if settled else set())
        if stays_outside(outside, params.early_reject_drops):
            pen = max_penetration(data)
            return HeapResult(tuple(active), False, "outside_workspace", total_steps, pen, False)
    return finish_heap(scene, data, active, params, total_steps)


def outside_workspace(
    scene: CompiledScene, data: mujoco.MjData, active: Sequence[int]
) -> tuple[int, ...]:
    """The `active` instances whose centre lies outside the workspace square."""
    half = scene.workspace_size_m / 2.0
    return tuple(
        i for i in active if np.any(np.abs(data.xpos[scene.instances[i].body_id, :2]) > half)
    )


def stays_outside(outside: Sequence[set[int]], drops: int) -> bool:
    """Whether some object was outside the workspace after each of the last `drops` drops. An
    object at rest outside stays there (none came back in 100 paper heaps): the attempt is
    rejected then instead of after the rest are dropped. A deep contact is not rejected early:
    while its two bodies sleep it cannot resolve, yet the final settle, everything awake, often
    does (early rejection on it cut short 5 of 100 heaps that would have passed)."""
    return len(outside) >= drops and bool(set.intersection(*outside[-drops:]))


def finish_heap(
    scene: CompiledScene,
    data: mujoco.MjData,
    active: Sequence[int],
    params: SettleParams,
    steps_so_far: int,
) -> HeapResult:
    """The end of every heap and layout: the final settle, the rest proof (when
    rest_window_s > 0), the stability checks on every contact and the rest check (when
    rest_check_s > 0). A heap that fails the check settles on from where the check left it (a
    slow fall may have ended there) and is proved and checked again, rest_check_tries checks in
    all; one that still moves is rejected as creeping."""
    steps, settled = settle(scene, data, active, params, params.final_max_steps)
    total_steps = steps_so_far + steps
    tries = max(1, params.rest_check_tries)
    # With sleeping off every body stays awake in the check too.
    tolerance = (params.rest_check_sleep_tolerance or None) if sleep_enabled(scene.model) else None
    for attempt in range(tries):
        if settled and params.rest_window_s > 0:
            steps, settled = prove_rest(scene, data, active, params, params.final_max_steps)
            total_steps += steps
        wake_all(scene.model, data)  # every contact of the final state, sleeping bodies' too
        result = check_heap(scene, data, tuple(active), params, total_steps, settled)
        if not result.ok:
            # After a failed check, a heap that does not come to rest again creeps.
            creeps = attempt > 0 and result.reason == "unsettled"
            return replace(result, reason="creeping") if creeps else result
        if params.rest_check_s <= 0:
            return result
        motion = awake_motion(scene, data, active, params.rest_check_s, tolerance)
        total_steps += motion.steps
        if not np.isfinite(motion.move_m):
            return replace(result, ok=False, reason="nan", steps=total_steps)
        if (
            motion.move_m < params.rest_check_max_move_m
            and motion.turn_deg < params.rest_check_max_turn_deg
        ):
            return replace(result, steps=total_steps)
        if attempt + 1 < tries:  # settle on from where the check left the heap
            mujoco.mj_copyData(data, scene.model, motion.data)
            if params.rest_window_s <= 0:  # no proof to settle in: the speed tolerances
                steps, settled = settle(scene, data, active, params, params.final_max_steps)
                total_steps += steps
    return replace(result, ok=False, reason="creeping", steps=total_steps)


class Motion(NamedTuple):
    """What awake_motion measured: the largest move (m) and turn (degrees) of any heap object,
    the steps simulated, and the simulation after them (a copy: the heap itself is unchanged)."""

    move_m: float
    turn_deg: float
    steps: int
    data: mujoco.MjData


def awake_motion(
    scene: CompiledScene,
    data: mujoco.MjData,
    active: Sequence[int],
    seconds: float,
    sleep_tolerance: float | None = None,
) -> Motion:
    """The largest move and turn of any `active` instance in `seconds` of simulation that starts
    with every body awake. It runs on a copy of `data`: the heap itself is left exactly as it
    was. This is the rest check: the proof watches a heap under sleeping, which hides a slow
    creep of round parts on soft contacts (about 1 degree/s) that goes on once everything is
    awake, as in a push.

    With `sleep_tolerance` (m/s) a group of touching bodies may fall asleep again in the check
    once all of them stay below it (a heap that still sleeps moves less than tolerance x time);
    None keeps every body awake throughout (`benchmarks/datagen.py --vary
    rest_check_sleep_tolerance=0` compares the two)."""
    model = scene.model
    trial = copy.copy(data)
    steps = max(1, round(seconds / model.opt.timestep))
    before = heap_poses(scene, trial, active)
    with sleep_set(model, None):
        mujoco.mj_forward(model, trial)  # wakes every body
    with sleep_set(model, sleep_tolerance):
        for _ in range(steps):
            mujoco.mj_step(model, trial)
    if not np.all(np.isfinite(trial.qpos)):
        return Motion(float("inf"), float("inf"), steps, trial)
    move, turn = largest_motion(before, heap_poses(scene, trial, active))
    return Motion(move, turn, steps, trial)


@contextmanager
def noslip(model: mujoco.MjModel, iterations: int) -> Iterator[None]:
    """Inside the block MuJoCo runs `iterations` noslip solver iterations per step (a
    post-processing of the contact forces that removes the slip soft contacts allow); the
    model's setting returns after it."""
    saved = model.opt.noslip_iterations
    model.opt.noslip_iterations = iterations
    try:
        yield
    finally:
        model.opt.noslip_iterations = saved


def heap_poses(scene: CompiledScene, data: mujoco.MjData, active: Sequence[int]) -> np.ndarray:
    """The poses (x, y, z, qw, qx, qy, qz) of the `active` instances, one row each."""
    adr = np.array([scene.instances[i].qpos_adr for i in active])
    return data.qpos[adr[:, None] + np.arange(7)].copy()


def largest_motion(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """Largest displacement (m) and rotation (degrees) between two pose arrays (n x 7)."""
    drift = float(np.linalg.norm(after[:, :3] - before[:, :3], axis=1).max())
    cos_half = np.clip(np.abs(np.sum(after[:, 3:] * before[:, 3:], axis=1)), 0.0, 1.0)
    return drift, float(np.degrees(2.0 * np.arccos(cos_half)).max())


def prove_rest(
    scene: CompiledScene,
    data: mujoco.MjData,
    active: Sequence[int],
    params: SettleParams,
    max_steps: int,
) -> tuple[int, bool]:
    """Watch the heap over windows of rest_window_s until one in which no object moves more
    than rest_max_drift_m nor turns more than rest_max_turn_deg, or `max_steps` run out. Speed
    tolerances alone accept a heap still creeping; this is the proof a dataset's heap is at rest.
    Every object starts the proof awake and may fall asleep again in it (an object only sleeps
    after staying below the sleep tolerance), as fast again as a proof with every object kept
    awake and with the same rest figures. The proof runs rest_noslip_iterations noslip
    iterations per step: without them round parts kept creeping about 1 degree/s after any
    proof (benchmarks/datagen.py measures a second of awake simulation after it).
    Returns (steps taken, at rest)."""
    model = scene.model
    window = max(1, round(params.rest_window_s / model.opt.timestep))
    steps = 0
    wake_all(model, data)
    with noslip(model, params.rest_noslip_iterations):
        while steps + window <= max_steps:
            before = heap_poses(scene, data, active)
            for _ in range(window):
                mujoco.mj_step(model, data)
            steps += window
            if not np.all(np.isfinite(data.qpos)):
                return steps, False
            drift, turn = largest_motion(before, heap_poses(scene, data, active))
            if drift <= params.rest_max_drift_m and turn <= params.rest_max_turn_deg:
                return steps, True
    return steps, False


def check_heap(
    scene: CompiledScene,
    data: mujoco.MjData,
    active: tuple[int, ...],
    params: SettleParams,
    steps: int,
    settled: bool,
) -> HeapResult:
    """The stability checks of a finished heap (call wake_all first: penetration is measured on
    every contact): finite state, inside the workspace, penetration within the limit, at rest."""
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        return HeapResult(active, False, "nan", steps, float("nan"), settled)
    pen = max_penetration(data)
    if outside_workspace(scene, data, active):
        return HeapResult(active, False, "outside_workspace", steps, pen, settled)
    if pen > params.max_penetration_m:
        return HeapResult(active, False, "penetration", steps, pen, settled)
    if not settled:
        return HeapResult(active, False, "unsettled", steps, pen, settled)
    return HeapResult(active, True, "", steps, pen, settled)


def choose_instances(scene: CompiledScene, n_objects: int, rng: np.random.Generator) -> list[int]:
    """`n_objects` instances with at most each type's max_instances copies: each pick draws a
    type uniformly among those with a copy left."""
    free = {k: scene.instances_of(k) for k in range(len(scene.assets))}
    capacity = sum(len(v) for v in free.values())
    if n_objects > capacity:
        from datagen.errors import SimulationError

        raise SimulationError(
            f"a scene of {n_objects} objects needs more instances than the set allows ({capacity}: "
            "sum of max_instances); lower datagen.max_objects or raise max_instances in the manifest"
        )
    chosen = []
    for _ in range(n_objects):
        types = sorted(k for k, v in free.items() if v)
        k = types[int(rng.integers(len(types)))]
        chosen.append(free[k].pop(0))
    return chosen
