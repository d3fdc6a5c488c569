"""Singulated layouts: a heap's objects resting apart on the table, all in view.

A push can at best separate a heap's objects. How well the scorer segments the objects lying
alone is therefore the ceiling of every pushing policy's score (the M ceiling eval-maskrg
reports): a scorer that misses a part lying alone cannot reward the push that isolated it.

Layout heap h draws its objects as a dataset scene does (datagen.min_objects..max_objects, at
most max_instances of a type). A heap of 24-32 parts does not fit the workspace apart, so its
objects are dealt over the fewest layouts a grid holds (`LayoutWorker.plan`); eval-maskrg puts
the heap's score back together from its layouts. In a layout each object drops from just above
the table with a uniformly random orientation onto a cell of a jittered square grid (cells
wide enough that bounding circles keep `gap_m` apart, shuffled), so it comes to rest in a pose
of its own with a random yaw. A layout in which an object rolled out of the workspace or into
another, or that did not come to rest, is laid out again from the next derived seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from datagen import physics
from datagen.errors import SimulationError
from datagen.generate import HeapWorker
from datagen.layouts_config import LayoutsConfig
from datagen.scene import activate, park_all

LAYOUT_STREAM = (
    2**32 - 2
)  # SeedSequence([seed, LAYOUT_STREAM, index, attempt]); scenes: [seed, i, a]
DROP_HEIGHT_M = 0.002  # above the table, under the bounding sphere: a short tumble to rest


def layout_rng(seed: int, heap: int, *stream: int) -> np.random.Generator:
    """Heap `heap`'s objects (no `stream`), or the placement of one of its layouts (stream:
    part, attempt)."""
    return np.random.default_rng(np.random.SeedSequence([seed, LAYOUT_STREAM, heap, *stream]))


@dataclass(frozen=True)
class PlannedLayout:
    heap: int  # the heap whose objects this layout shows
    part: int  # which of the heap's layouts
    heap_objects: int  # objects in the whole heap
    instances: tuple[int, ...]  # the ones laid out here


def grid_capacity(largest_radius_m: float, side_m: float, gap_m: float) -> int:
    """How many objects of this bounding radius a square grid over `side_m` holds."""
    per_row = int(side_m // (2 * largest_radius_m + gap_m))
    return per_row * per_row


def grid_positions(
    radii_m: Sequence[float], side_m: float, gap_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Centres (n x 2, m) on a square grid over [-side_m / 2, side_m / 2]^2: shuffled cells of
    side 2 * max(radius) + gap_m, each centre jittered within its cell so that neighbouring
    bounding circles stay at least gap_m apart."""
    n = len(radii_m)
    cell = 2 * max(radii_m) + gap_m
    per_row = int(side_m // cell)
    if per_row * per_row < n:
        raise SimulationError(
            f"{n} objects do not fit a {per_row}x{per_row} grid of {cell * 100:.1f} cm cells on "
            f"the {side_m:.3f} m workspace; lower datagen.max_objects or layouts.gap_m"
        )
    cells = rng.permutation(per_row * per_row)[:n]
    rows, cols = np.divmod(cells, per_row)
    start = -per_row * cell / 2 + cell / 2
    centres = np.stack([start + cols * cell, start + rows * cell], axis=1)
    slack = np.maximum(cell / 2 - np.asarray(radii_m) - gap_m / 2, 0.0)
    return centres + rng.uniform(-1, 1, size=(n, 2)) * slack[:, None]


def objects_touching(worker: HeapWorker) -> bool:
    """Whether any two objects are in contact."""
    data, lookup = worker.data, worker.scene.geom_to_instance
    for contact in data.contact[: data.ncon]:
        a, b = lookup[contact.geom1], lookup[contact.geom2]
        if a and b and a != b:
            return True
    return False


class LayoutWorker(HeapWorker):
    """A HeapWorker whose heaps are singulated layouts: making, describing and writing a
    layout is making, describing and writing a scene (its scene file records its poses; its
    `seed` entry is [seed, index, attempt] of the layout stream, LAYOUT_STREAM)."""

    layouts: LayoutsConfig = LayoutsConfig()
    planned: tuple[PlannedLayout, ...] = ()  # scene index -> layout (set by `plan`)

    def capacity(self) -> int:
        largest = max(a.bounding_radius_m for a in self.scene.assets)
        return grid_capacity(largest, self.cfg.workspace_size_m, self.layouts.gap_m)

    def plan(self, seed: int, heaps: int) -> tuple[PlannedLayout, ...]:
        """Every layout of `heaps` random heaps, drawn as dataset scenes draw theirs."""
        drawn = []
        for heap in range(heaps):
            rng = layout_rng(seed, heap)
            n = int(rng.integers(self.cfg.min_objects, self.cfg.max_objects + 1))
            drawn.append(physics.choose_instances(self.scene, n, rng))
        return self.plan_heaps(drawn)

    def plan_heaps(self, heaps: Sequence[Sequence[int]]) -> tuple[PlannedLayout, ...]:
        """Every layout of the given heaps (instance indices of this worker's scene, e.g. of a
        benchmark heap file), in scene-index order: heap h's objects dealt round the fewest
        layouts the grid holds."""
        cap = self.capacity()
        planned = []
        for heap, instances in enumerate(heaps):
            n = len(instances)
            parts = -(-n // cap)
            planned += [PlannedLayout(heap, p, n, tuple(instances[p::parts])) for p in range(parts)]
        self.planned = tuple(planned)
        return self.planned

    def max_attempts(self) -> int:
        return self.layouts.max_attempts

    def attempt_heap(self, seed: int, index: int, attempt: int) -> physics.HeapResult:
        """Attempt `attempt` of layout `index` of the plan."""
        layout = self.planned[index]
        return self.singulate(layout.instances, layout_rng(seed, layout.heap, layout.part, attempt))

    def failure_hint(self, index: int) -> str:
        return (
            f"layout {index} failed its checks: raise layouts.gap_m (objects rolled into each "
            "other) or layouts.max_attempts"
        )

    def singulate(self, instances: Sequence[int], rng: np.random.Generator) -> physics.HeapResult:
        """Drop `instances` apart on the table, let them come to rest, and check the layout."""
        scene, data, params = self.scene, self.data, self.params
        radii = [scene.assets[scene.instances[i].asset_index].bounding_radius_m for i in instances]
        xy = grid_positions(radii, self.cfg.workspace_size_m, self.layouts.gap_m, rng)
        park_all(scene, data)
        for index, (x, y), radius in zip(instances, xy, radii, strict=True):
            pos = np.array([x, y, radius + DROP_HEIGHT_M])
            activate(scene, data, index, pos, physics.random_quaternion(rng))
        mujoco.mj_forward(scene.model, data)
        self.active = list(instances)
        result = physics.finish_heap(scene, data, instances, params, 0)
        if result.ok and objects_touching(self):
            return physics.HeapResult(
                result.instances, False, "touching", result.steps, 0.0, result.settled
            )
        return result
