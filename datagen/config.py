"""Typed config of the `datagen` stage (the `objects` stage's is datagen.objects_config).

Defaults are the paper's setup; the `cpu` and `smoke` presets override some of them. Each field's
`help` metadata is its documentation (printed by `pipelines config STAGE`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.config_fields import documented, require_within

# The physics settings of the generator before the physics-speed work (pyramidal cones, sliding
# friction only, every body awake, no rest proof): the benchmarks measure today's against them,
# and `--set datagen.KEY=VALUE` with them reproduces a dataset made then.
PHYSICS_BEFORE_SPEED_WORK = {
    "friction_cone": "pyramidal",
    "impratio": 1.0,
    "contact_condim": 3,
    "sleep": False,
    "rest_window_s": 0.0,
    "rest_check_s": 0.0,
    "early_reject_drops": 0,
}


@dataclass(frozen=True)
class DatagenConfig:
    """Heap generation, rendering and dataset writing."""

    scenes: int = documented(12_500, "number of scenes in the dataset (the paper: 12,500)")
    objects: str = documented(
        "parts", "object set the heaps are made of (the objects stage decomposes it)"
    )
    image_size: int = documented(1024, "depth image width and height in pixels")
    min_objects: int = documented(24, "fewest objects dropped into a scene")
    max_objects: int = documented(32, "most objects dropped into a scene")
    workers: int = documented(
        0, "scene-generating processes (0: one per CPU core; with Ray: the cluster's CPUs)"
    )
    executor: Literal["local", "ray"] = documented(
        "local",
        "where shards run: local (a process pool on this machine) or ray (Ray tasks on "
        "datagen.ray_address; the run folder must be on storage every node sees)",
    )
    ray_address: str = documented(
        "", "the Ray cluster to join (empty: RAY_ADDRESS, else a local Ray on this machine)"
    )
    shard_size: int = documented(50, "scenes per shard (the unit of resume)")
    split_fractions: tuple[float, float, float] = documented(
        (0.8, 0.1, 0.1), "train, val, test fractions of the scenes (deterministic split)"
    )
    write_rgb: bool = documented(False, "also write a flat-shaded colour image per scene")
    depth_scale_m: float = documented(
        1e-4, "metres per unit of the uint16 depth PNGs (1e-4: 0.1 mm)"
    )
    # Workspace and camera.
    workspace_size_m: float = documented(0.448, "side of the square workspace (VPG's 0.448 m)")
    drop_region_m: float = documented(
        0.22, "side of the centred square over which objects are dropped"
    )
    camera_height_m: float = documented(0.75, "height of the top-view camera above the table")
    camera_fov_deg: float = documented(35.0, "vertical (= horizontal) field of view of the camera")
    # Physics (measured settings, design section 6).
    timestep_s: float = documented(0.005, "physics timestep")
    drop_clearance_m: float = documented(
        0.02, "gap between a dropped object's bounding sphere and the heap top"
    )
    settle_linear_velocity_m_s: float = documented(0.02, "an object is settled below this speed")
    settle_angular_velocity_rad_s: float = documented(0.5, "... and below this angular speed")
    settle_max_steps: int = documented(600, "most physics steps spent settling after each drop")
    final_settle_max_steps: int = documented(1500, "most physics steps of the final settle")
    max_penetration_m: float = documented(
        0.001, "a scene whose deepest contact penetration exceeds this is rejected (1 mm)"
    )
    early_reject_drops: int = documented(
        2,
        "reject an attempt as soon as an object has lain outside the workspace after this many "
        "settled drops in a row (it stays there), instead of dropping the rest first; 0-64, 0: "
        "only the finished heap is checked. Attempts are redrawn from the next derived seed "
        "either way: the same heaps, made faster (benchmarks/results/"
        "datagen_early_reject_2vcpu_1024_100.json)",
    )
    max_scene_attempts: int = documented(
        32,
        "attempts (fresh derived seeds) before a scene is a hard error (up to 40% of first "
        "attempts are rejected on parts heaps: 8 failed in a row once in 2,000 scenes)",
    )
    friction_cone: Literal["elliptic", "pyramidal"] = documented(
        "elliptic",
        "MuJoCo's friction cone (with pyramidal cones and impratio 1, heaps of parts kept creeping)",
    )
    impratio: float = documented(
        50.0, "friction-to-normal impedance ratio (MuJoCo opt.impratio; higher: less slip)"
    )
    contact_condim: int = documented(
        4,
        "friction dimensions of an object's contacts (MuJoCo condim): 3 sliding only; 4 adds "
        "torsional friction (with 3, resting washers and pulleys kept spinning in place); 6 adds "
        "rolling friction",
    )
    rest_window_s: float = documented(
        0.25,
        "watch a finished heap this long, every object awake, to prove it is at rest (0: off)",
    )
    rest_max_drift_m: float = documented(
        2e-4, "... no object may move more than this in the window (else it settles on)"
    )
    rest_max_turn_deg: float = documented(0.2, "... nor turn more than this")
    rest_noslip_iterations: int = documented(
        0,
        "MuJoCo noslip solver iterations in the rest proof (0: off). Soft contacts let round parts "
        "creep about 1 degree/s after any proof; on 40 paper heaps 10 iterations left 1 heap over "
        "the 1 mm / 1 degree rest bound instead of 3, for 27% more physics and 15 rejected "
        "attempts instead of 9 (benchmarks/results/datagen_final_noslip_2vcpu_1024.json)",
    )
    rest_check_s: float = documented(
        1.0,
        "after the proof, simulate a copy of the heap this long, starting with every body awake; "
        "a heap in which an object moves or turns as far as one of the two bounds below fails "
        "the check; the heap kept is the one before a passed check (0: off)",
    )
    rest_check_max_move_m: float = documented(1e-3, "... no object may move this far in it")
    rest_check_max_turn_deg: float = documented(1.0, "... nor turn this far")
    rest_check_sleep_tolerance: float = documented(
        1e-4,
        "in the rest check, touching bodies may fall asleep again once all of them stay below "
        "this speed (m/s; a sleeping heap moves less than about this times the check's length); "
        "0 keeps every body awake throughout. On 40 paper heaps both made the same rejections "
        "(benchmarks/results/datagen_rest_check_2vcpu_1024.json)",
    )
    rest_check_tries: int = documented(
        2,
        "rest checks a heap gets: after a failed one it settles on from where the check left it "
        "and is proved and checked again; still moving after the last, it is rejected",
    )
    contact_solimp: tuple[float, float] = documented(
        (0.9, 0.95),
        "MuJoCo solimp (dmin, dmax) of every contact: the impedance a contact reaches at zero "
        "and at full penetration (MuJoCo's default). Harder (0.95, 0.99) made 28 rejected "
        "attempts on 40 paper heaps instead of 15 (both with noslip in the proof), at 1.4x the "
        "physics",
    )
    sleep: bool = documented(
        True,
        "let resting objects sleep (MuJoCo island sleeping): a settled object costs nothing until "
        "something touches it; false simulates every object every step",
    )
    sleep_tolerance: float = documented(
        0.001,
        "an object may sleep below this speed (MuJoCo's opt.sleep_tolerance: m/s, rotations "
        "weighted by the object's size)",
    )

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ValueError(f"scenes must be >= 1, got {self.scenes}")
        require_within(self, "image_size", 16, 4096)
        require_within(self, "sleep_tolerance", 1e-6, 0.1)
        require_within(self, "impratio", 1.0, 1000.0)
        if self.contact_condim not in (3, 4, 6):
            raise ValueError(f"contact_condim must be 3, 4 or 6, got {self.contact_condim}")
        require_within(self, "rest_window_s", 0.0, 5.0)
        require_within(self, "rest_max_drift_m", 1e-6, 0.01)
        require_within(self, "rest_max_turn_deg", 1e-3, 10.0)
        require_within(self, "rest_noslip_iterations", 0, 100)
        require_within(self, "rest_check_s", 0.0, 10.0)
        require_within(self, "rest_check_max_move_m", 1e-6, 0.1)
        require_within(self, "rest_check_max_turn_deg", 1e-3, 90.0)
        require_within(self, "rest_check_sleep_tolerance", 0.0, 1e-2)
        require_within(self, "rest_check_tries", 1, 10)
        require_within(self, "early_reject_drops", 0, 64)
        dmin, dmax = self.contact_solimp
        if not 0.0 < dmin <= dmax < 1.0:
            raise ValueError(
                f"contact_solimp must be (dmin, dmax) with 0 < dmin <= dmax < 1, got "
                f"{self.contact_solimp}"
            )
        if not 1 <= self.min_objects <= self.max_objects:
            raise ValueError(
                f"need 1 <= min_objects <= max_objects, got {self.min_objects} and {self.max_objects}"
            )
        if self.workers < 0 or self.shard_size < 1:
            raise ValueError("workers must be >= 0 (0: all cores) and shard_size >= 1")
        if (
            len(self.split_fractions) != 3
            or min(self.split_fractions) < 0
            or (abs(sum(self.split_fractions) - 1.0) > 1e-6)
        ):
            raise ValueError(
                f"split_fractions must be 3 non-negative numbers summing to 1, got {self.split_fractions}"
            )
        if not 0 < self.drop_region_m <= self.workspace_size_m:
            raise ValueError("drop_region_m must be in (0, workspace_size_m]")
        require_within(self, "depth_scale_m", 1e-5, 1e-2)
        require_within(self, "camera_fov_deg", 1, 120)
        if self.timestep_s <= 0 or self.timestep_s > 0.02:
            raise ValueError(f"timestep_s must be in (0, 0.02], got {self.timestep_s}")
