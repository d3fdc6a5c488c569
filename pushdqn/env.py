"""The push environment: MuJoCo heaps from datagen, a kinematic pusher, heightmaps, Eq. 1 and 2.

`reset(seed=s)` drops a random heap of 28-34 objects (datagen's drop-and-settle, seeded by s);
`reset(options={"heap": path})` loads a fixed benchmark heap (pushdqn.heaps), which renders
the same initial depth every time. An action is a heightmap cell and one of 16 directions
(pushdqn.actions): the pusher (pushdqn.pusher, a 2 cm wide cylinder never drawn) comes down over
the cell to just above the highest point under its footprint (at least 5 mm above the table),
pushes 0.1 m straight along the direction (shortened to stay inside the workspace), lifts, and
the heap settles with datagen's criteria. Then the scene is captured, the heightmaps are
projected and the scorer gives M (Eq. 1); the reward is Eq. 2, with a change when more than
`change_pixels` heightmap cells moved by more than 1 cm.

The observation is the colour and height heightmaps; `info` carries M, n_true, n_false_neg,
the change count, the ground-truth instance ids at camera resolution (what the scorer used) and
the scorer's prediction (its masks, for drawing; None from a scorer without any). The time spent
in physics, rendering and scoring is in `timings`, not `info`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from datagen import physics
from datagen.config import DatagenConfig
from datagen.errors import SimulationError
from datagen.objects import ObjectAsset
from datagen.sim import HeapSim
from pushdqn.actions import N_DIRECTIONS, Push, table_step
from pushdqn.heightmap import Workspace, changed_pixels, heightmaps
from pushdqn.pusher import (
    PUSHER_HALF_LENGTH_M,
    PUSHER_PARK_M,
    PUSHER_RADIUS_M,
    add_pusher,
    pusher_mocap,
)
from pushdqn.reward import NO_CHANGE_REWARD, REWARD_SCALE, push_reward
from pushdqn.scene_score import SceneScore, ScoreFn

TEXTURELESS_RGBA = (0.7, 0.7, 0.7, 1.0)  # every object the same colour, as in the paper
MAX_HEIGHT_M = 1.0  # heightmaps are clipped here (a heap is a few cm high)
HEAP_SEED = 0  # reset(seed=s) drops heap s of datagen's random heaps of this seed


@dataclass(frozen=True)
class EnvConfig:
    min_objects: int = 28
    max_objects: int = 34
    max_pushes: int = 30
    success_threshold: float = 0.85  # M above this ends the episode with a success
    push_length_m: float = 0.1
    push_speed_m_s: float = 0.1
    approach_height_m: float = 0.1  # the pusher comes down from this far above its push height
    tip_clearance_m: float = 0.002  # above the highest point under the pusher's footprint
    min_tip_height_m: float = 0.005  # ... and never closer to the table than this
    change_threshold_m: float = 0.01  # a heightmap cell "changed" when it moved more than this
    change_pixels: int = 300  # a push changed the scene when more cells than this changed
    reward_scale: float = REWARD_SCALE  # Eq. 2: r = sign(dM) (reward_scale dM)^2 ...
    no_change_reward: float = NO_CHANGE_REWARD  # ... or this when the push changed nothing
    resolution_m: float = 0.002
    colour_by_type: bool = False  # flat colour per object type instead of textureless grey


@dataclass(frozen=True)
class PushTrace:
    start_m: tuple[float, float]
    end_m: tuple[float, float]
    tip_height_m: float
    steps: int


class PushEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(
        self,
        assets: list[ObjectAsset],
        datagen_cfg: DatagenConfig,
        score_fn: ScoreFn,
        cfg: EnvConfig = EnvConfig(),
    ) -> None:
        self.cfg = cfg
        heap_cfg = replace(datagen_cfg, min_objects=cfg.min_objects, max_objects=cfg.max_objects)
        self.sim = HeapSim(assets, heap_cfg, extend=add_pusher)
        self.scene, self.data = self.sim.scene, self.sim.data
        self.pusher = pusher_mocap(self.scene.model)
        self.score_fn = score_fn
        self.workspace = Workspace(datagen_cfg.workspace_size_m, cfg.resolution_m)
        side = self.workspace.side_px
        self.observation_space = gym.spaces.Dict(
            {
                "colour": gym.spaces.Box(0, 255, (side, side, 3), np.uint8),
                "height_m": gym.spaces.Box(0.0, MAX_HEIGHT_M, (side, side), np.float32),
            }
        )
        self.action_space = gym.spaces.MultiDiscrete([N_DIRECTIONS, side, side])
        if not cfg.colour_by_type:
            model = self.scene.model
            for inst in self.scene.instances:
                model.geom_rgba[inst.visual_geom] = TEXTURELESS_RGBA
        self.pushes = 0
        self._obs: dict[str, np.ndarray] = {}
        self._score: Any = None
        # Seconds spent in the last step's phases (kept out of `info`, which must be
        # deterministic for a given seed and action).
        self.timings: dict[str, float] = {}
        self.last_trace: PushTrace | None = None

    # ------------------------------------------------------------------ episode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "heap" in options:
            from pushdqn.heaps import load_heap

            self.sim.place(load_heap(Path(options["heap"]), self.scene))
        else:
            index = int(self.np_random.integers(2**31 - 1)) if seed is None else int(seed)
            self.sim.random_heap(HEAP_SEED, index)
        self.pushes = 0
        obs, info = self._observe()
        info["already_solved"] = bool(self._score.score > self.cfg.success_threshold)
        return obs, info

    def step(self, action):
        push = Push.from_array(action)
        before_height = self._obs["height_m"]
        before_score = float(self._score.score)
        t0 = time.perf_counter()
        trace = self._execute(push)
        self.last_trace = trace
        physics_s = time.perf_counter() - t0
        obs, info = self._observe()
        self.pushes += 1
        changed = changed_pixels(before_height, obs["height_m"], self.cfg.change_threshold_m)
        is_change = changed > self.cfg.change_pixels
        reward = push_reward(
            before_score,
            float(self._score.score),
            is_change,
            self.cfg.reward_scale,
            self.cfg.no_change_reward,
        )
        terminated = bool(self._score.score > self.cfg.success_threshold)
        truncated = not terminated and self.pushes >= self.cfg.max_pushes
        info.update(
            changed_pixels=changed,
            change=is_change,
            score_before=before_score,
            push=push,
            trace=trace,
            pushes=self.pushes,
        )
        self.timings["physics_s"] = physics_s
        return obs, float(reward), terminated, truncated, info

    def close(self) -> None:
        self.sim.close()

    def get_state(self) -> dict:
        """Everything to continue this episode exactly: the full MuJoCo integration state
        (warm starts included), the heap's instances and the push count."""
        return {"mujoco": self.sim.get_state(), "active": list(self.active), "pushes": self.pushes}

    def set_state(self, state: dict) -> tuple[dict[str, np.ndarray], dict]:
        """Restore a get_state() snapshot; returns the observation and info of that state."""
        self.sim.set_state(state["mujoco"], state["active"])
        self.pushes = int(state["pushes"])
        return self._observe()

    @property
    def active(self) -> list[int]:
        """The heap's instances (instance-table indices), in heap order: object k is k + 1."""
        return self.sim.active

    @property
    def last_score(self) -> SceneScore:
        """The scorer's result for the current state (SegScore for the Mask-RG scorer)."""
        return self._score

    # ------------------------------------------------------------------ internals

    def _observe(self) -> tuple[dict[str, np.ndarray], dict]:
        t0 = time.perf_counter()
        frame = self.sim.capture(rgb=True)
        cam = self.scene.camera
        height, colour = heightmaps(
            frame.depth_m, cam.intrinsics(), cam.camera_to_world(), self.workspace, frame.rgb
        )
        height = np.minimum(height, MAX_HEIGHT_M)
        ids = frame.instance_ids  # the heap's objects are 1..n, in heap order
        render_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        scored = self.score_fn(frame.depth_m, ids, len(self.active))
        self._score = scored.score
        score_s = time.perf_counter() - t0
        self._obs = {"colour": colour, "height_m": height}
        info = {
            "score": float(self._score.score),
            "n_true": int(self._score.n_true),
            "n_false_neg": int(self._score.n_false_neg),
            "n_objects": len(self.active),
            "instance_ids": ids,
            "depth_m": frame.depth_m,
            # Deterministic like the rest of info (one depth image, one prediction); not kept
            # past the step by training or replay, which store observations only.
            "prediction": scored.prediction,
        }
        self.timings = {"render_s": render_s, "score_s": score_s}
        return {k: v.copy() for k, v in self._obs.items()}, info

    def push_path(self, push: Push) -> tuple[np.ndarray, np.ndarray, float]:
        """Start and end (x, y) in metres and the tip height of a push, from the heightmap."""
        ws = self.workspace
        start = np.array(ws.cell_centre(push.row, push.col))
        direction = np.array(table_step(push.direction))
        # Shorten the push so that it ends inside the workspace square.
        half = ws.size_m / 2.0
        length = self.cfg.push_length_m
        for axis in range(2):
            if direction[axis] > 1e-9:
                length = min(length, (half - start[axis]) / direction[axis])
            elif direction[axis] < -1e-9:
                length = min(length, (-half - start[axis]) / direction[axis])
        end = start + max(0.0, length) * direction
        # The highest point under the pusher's footprint at the start.
        rows, cols = np.indices(self._obs["height_m"].shape)
        r_cells = PUSHER_RADIUS_M / ws.resolution_m
        under = (rows - push.row) ** 2 + (cols - push.col) ** 2 <= r_cells**2
        top = float(self._obs["height_m"][under].max())
        tip = max(self.cfg.min_tip_height_m, top + self.cfg.tip_clearance_m)
        return start, end, tip

    def _execute(self, push: Push) -> PushTrace:
        """Approach from above, push, lift, park the pusher, settle the heap."""
        start, end, tip = self.push_path(push)
        model, data, mocap = self.scene.model, self.data, self.pusher
        centre_z = tip + PUSHER_HALF_LENGTH_M
        step_m = self.cfg.push_speed_m_s * model.opt.timestep
        high = centre_z + self.cfg.approach_height_m
        waypoints = [
            (np.array([*start, high]), np.array([*start, centre_z])),  # come down
            (np.array([*start, centre_z]), np.array([*end, centre_z])),  # push
            (np.array([*end, centre_z]), np.array([*end, high])),  # lift
        ]
        data.mocap_pos[mocap] = waypoints[0][0]
        steps = 0
        for a, b in waypoints:
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
            for i in range(1, n + 1):
                data.mocap_pos[mocap] = a + (b - a) * (i / n)
                mujoco.mj_step(model, data)
            steps += n
        data.mocap_pos[mocap] = PUSHER_PARK_M
        settled_steps, _ = physics.settle(
            self.scene, data, self.active, self.sim.params, self.sim.params.final_max_steps
        )
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
            raise SimulationError(
                f"the simulation became unstable during {push} (non-finite state). Lower "
                "env push_speed_m_s or datagen.timestep_s; reset the environment to go on."
            )
        mujoco.mj_forward(model, data)
        return PushTrace(tuple(start), tuple(end), tip, steps + settled_steps)
