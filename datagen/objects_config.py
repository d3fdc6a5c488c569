"""Typed config of the `objects` stage (coacd decomposition of an object set).

Its own module, so that the objects stage's code fingerprint does not follow the datagen
settings: editing a physics setting must not re-decompose every object set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common.config_fields import documented, require_within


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
    objects_root: str = documented(
        "data/objects", "folder holding imported object sets (one sub-folder each)"
    )
    coacd_threshold: float = documented(
        0.05, "coacd concavity threshold (lower: more, tighter hulls)"
    )
    max_convex_hulls: int = documented(16, "most convex hulls per object (-1: no limit)")
    max_hull_vertices: int = documented(
        32, "most vertices per hull (MuJoCo's maxhullvert; collision cost grows with it)"
    )
    preprocess_resolution: int = documented(50, "coacd manifold pre-processing voxel resolution")
    sample_resolution: int = documented(2000, "coacd surface sampling resolution")
    coacd_seed: int = documented(0, "coacd's random seed (decomposition is deterministic given it)")
    workers: int = documented(0, "parallel decomposition processes (0: one per CPU core)")

    def __post_init__(self) -> None:
        require_within(self, "coacd_threshold", 0.01, 1)
        if self.max_convex_hulls == 0 or self.max_convex_hulls < -1:
            raise ValueError(f"max_convex_hulls must be -1 or >= 1, got {self.max_convex_hulls}")
        require_within(self, "max_hull_vertices", 4, 256)
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0 (0: all cores), got {self.workers}")
