"""Typed configs of the datagen package's two stages: `objects` and `datagen`.

Defaults are the paper's setup; the `cpu` and `smoke` presets override some of them. Each field's
`help` metadata is its documentation (printed by `pipelines config STAGE`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Literal, TypeVar

T = TypeVar("T")


def _help(default, text: str):
    return field(default=default, metadata={"help": text})


def _require_within(cfg, name: str, low: float, high: float) -> None:
    """Raise a ValueError naming the field when cfg.<name> is outside [low, high]."""
    value = getattr(cfg, name)
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")


def params_from_config(cls: type[T], cfg, renamed: Mapping[str, str]) -> T:
    """The dataclass `cls` (a stage's parameter record) filled from a config section: each field
    from the config field of the same name, or of the name `renamed` maps it to."""
    return cls(**{f.name: getattr(cfg, renamed.get(f.name, f.name)) for f in fields(cls)})


@dataclass(frozen=True)
class ObjectsConfig:
    """Which object set to decompose, and how (coacd)."""

    # Not a user setting: one object-set key per consumer, so none is silently overwritten.
    set: str = field(
        default="parts",
        metadata={
            "help": "the object set this run decomposes",
            "chosen_by": (
                "each consumer names its object set: datagen.objects (the dataset's) and "
                "pushdqn.objects (Push-DQN's training heaps); the benchmark heaps name theirs. "
                "`pipelines run objects` decomposes datagen.objects' set, e.g. "
                "`pipelines run objects --set datagen.objects=blocks`"
            ),
        },
    )
    objects_root: str = _help(
        "data/objects", "folder holding imported object sets (one sub-folder each)"
    )
    coacd_threshold: float = _help(0.05, "coacd concavity threshold (lower: more, tighter hulls)")
    max_convex_hulls: int = _help(16, "most convex hulls per object (-1: no limit)")
    max_hull_vertices: int = _help(
        32, "most vertices per hull (MuJoCo's maxhullvert; collision cost grows with it)"
    )
    preprocess_resolution: int = _help(50, "coacd manifold pre-processing voxel resolution")
    sample_resolution: int = _help(2000, "coacd surface sampling resolution")
    coacd_seed: int = _help(0, "coacd's random seed (decomposition is deterministic given it)")
    workers: int = _help(0, "parallel decomposition processes (0: one per CPU core)")

    def __post_init__(self) -> None:
        _require_within(self, "coacd_threshold", 0.01, 1)
        if self.max_convex_hulls == 0 or self.max_convex_hulls < -1:
            raise ValueError(f"max_convex_hulls must be -1 or >= 1, got {self.max_convex_hulls}")
        _require_within(self, "max_hull_vertices", 4, 256)
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0 (0: all cores), got {self.workers}")


@dataclass(frozen=True)
class DatagenConfig:
    """Heap generation, rendering and dataset writing."""

    scenes: int = _help(12_500, "number of scenes in the dataset (the paper: 12,500)")
    objects: str = _help(
        "parts", "object set the heaps are made of (the objects stage decomposes it)"
    )
    image_size: int = _help(1024, "depth image width and height in pixels")
    min_objects: int = _help(24, "fewest objects dropped into a scene")
    max_objects: int = _help(32, "most objects dropped into a scene")
    workers: int = _help(0, "scene-generating processes (0: one per CPU core)")
    shard_size: int = _help(50, "scenes per shard (the unit of resume)")
    split_fractions: tuple[float, float, float] = _help(
        (0.8, 0.1, 0.1), "train, val, test fractions of the scenes (deterministic split)"
    )
    write_rgb: bool = _help(False, "also write a flat-shaded colour image per scene")
    depth_scale_m: float = _help(1e-4, "metres per unit of the uint16 depth PNGs (1e-4: 0.1 mm)")
    # Workspace and camera.
    workspace_size_m: float = _help(0.448, "side of the square workspace (VPG's 0.448 m)")
    drop_region_m: float = _help(0.22, "side of the centred square over which objects are dropped")
    camera_height_m: float = _help(0.75, "height of the top-view camera above the table")
    camera_fov_deg: float = _help(35.0, "vertical (= horizontal) field of view of the camera")
    # Physics (measured settings, design section 6).
    timestep_s: float = _help(0.005, "physics timestep")
    drop_clearance_m: float = _help(
        0.02, "gap between a dropped object's bounding sphere and the heap top"
    )
    settle_linear_velocity_m_s: float = _help(0.02, "an object is settled below this speed")
    settle_angular_velocity_rad_s: float = _help(0.5, "... and below this angular speed")
    settle_max_steps: int = _help(600, "most physics steps spent settling after each drop")
    final_settle_max_steps: int = _help(1500, "most physics steps of the final settle")
    max_penetration_m: float = _help(
        0.001, "a scene whose deepest contact penetration exceeds this is rejected (1 mm)"
    )
    max_scene_attempts: int = _help(
        8, "attempts (fresh derived seeds) before a scene is a hard error"
    )
    friction_cone: Literal["elliptic", "pyramidal"] = _help(
        "elliptic",
        "MuJoCo's friction cone (with pyramidal cones and impratio 1, heaps of parts kept creeping)",
    )
    impratio: float = _help(
        50.0, "friction-to-normal impedance ratio (MuJoCo opt.impratio; higher: less slip)"
    )
    rest_window_s: float = _help(
        0.25,
        "watch a finished heap this long, every object awake, to prove it is at rest (0: off)",
    )
    rest_max_drift_m: float = _help(
        2e-4, "... no object may move more than this in the window (else it settles on)"
    )
    rest_max_turn_deg: float = _help(0.2, "... nor turn more than this")
    sleep: bool = _help(
        True,
        "let resting objects sleep (MuJoCo island sleeping): a settled object costs nothing until "
        "something touches it; false simulates every object every step",
    )
    sleep_tolerance: float = _help(
        0.001,
        "an object may sleep below this speed (MuJoCo's opt.sleep_tolerance: m/s, rotations "
        "weighted by the object's size)",
    )

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ValueError(f"scenes must be >= 1, got {self.scenes}")
        _require_within(self, "image_size", 16, 4096)
        _require_within(self, "sleep_tolerance", 1e-6, 0.1)
        _require_within(self, "impratio", 1.0, 1000.0)
        _require_within(self, "rest_window_s", 0.0, 5.0)
        _require_within(self, "rest_max_drift_m", 1e-6, 0.01)
        _require_within(self, "rest_max_turn_deg", 1e-3, 10.0)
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
        _require_within(self, "depth_scale_m", 1e-5, 1e-2)
        _require_within(self, "camera_fov_deg", 1, 120)
        if self.timestep_s <= 0 or self.timestep_s > 0.02:
            raise ValueError(f"timestep_s must be in (0, 0.02], got {self.timestep_s}")
