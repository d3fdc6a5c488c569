"""Fixed heaps as plain JSON files (like VPG's test cases, readable and diffable):

    {"format": "push-to-see-heap/1", "task": ..., "object_set": ..., "seed": ..., "n_objects": ...,
     "objects": [{"body": "hex_nut_2", "name": "hex_nut", "asset_hash": "...",
                  "position_m": [x, y, z], "quaternion_wxyz": [w, x, y, z]}, ...]}

Every object is a pose entry (datagen.poses), as in dataset scene files. Loading places every
object at its settled pose without simulating, so a heap renders the same depth image every time.
Asset hashes are checked: a heap made with other meshes or another decomposition is refused, with
what to do.

A heap of set S is loaded with the frozen copy of S's meshes, the object set `benchmark-S`
committed beside the heaps (`datagen.frozen.freeze_set`), not with S as the installed geometry
libraries build it today.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco

from common.files import write_text_atomic
from datagen.poses import PlacedPose, PoseError, pose_entry, resolve_poses
from datagen.scene import CompiledScene

FORMAT = "push-to-see-heap/1"
FROZEN_PREFIX = "benchmark-"


def frozen_set_name(object_set: str) -> str:
    """The frozen object set the heaps of `object_set` load from."""
    return f"{FROZEN_PREFIX}{object_set}"


class HeapError(ValueError):
    """A heap file is missing, malformed, or made with other objects."""


def heap_document(scene: CompiledScene, data: mujoco.MjData, active: list[int], **meta) -> dict:
    """The heap file of instances `active` in their current poses, with `meta` (task, seed...)."""
    objects = [pose_entry(scene, data, index) for index in active]
    return {"format": FORMAT, **meta, "n_objects": len(objects), "objects": objects}


def save_heap(path: Path, document: dict) -> None:
    write_text_atomic(Path(path), json.dumps(document, indent=1) + "\n")


def load_heap(path: Path, scene: CompiledScene) -> list[PlacedPose]:
    """(instance index, position, quaternion) per object of the heap file, in file order."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise HeapError(
            f"heap file {path} does not exist; make the benchmark heaps with "
            "`python scripts/make_benchmark_heaps.py`"
        ) from None
    except json.JSONDecodeError as exc:
        raise HeapError(f"heap file {path} is not valid JSON ({exc})") from None
    if doc.get("format") != FORMAT:
        raise HeapError(
            f"{path} is not a heap file (format {doc.get('format')!r}, expected {FORMAT!r})"
        )
    remedy = (
        f"load the heap with the set it was made from ({doc.get('object_set')}), decomposed as "
        "the heap's maker did, or remake the heaps (scripts/make_benchmark_heaps.py)"
    )
    try:
        return resolve_poses(scene, doc["objects"], str(path), remedy)
    except PoseError as exc:
        raise HeapError(str(exc)) from None
