"""Fixed heaps as plain JSON files (like VPG's test cases, readable and diffable):

    {"format": "push-to-see-heap/1", "task": ..., "object_set": ..., "seed": ..., "n_objects": ...,
     "objects": [{"body": "hex_nut_2", "name": "hex_nut", "asset_hash": "...",
                  "position_m": [x, y, z], "quaternion_wxyz": [w, x, y, z]}, ...]}

Loading places every object at its settled pose without simulating, so a heap renders the same
depth image every time. Asset hashes are checked: a heap made with other meshes or another
decomposition is refused, with what to do.

A heap of set S is loaded with the frozen copy of S's meshes, the object set `benchmark-S`
committed beside the heaps (`datagen.objects.freeze_set`), not with S as the installed geometry
libraries build it today.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np

from common.files import write_text_atomic
from datagen.scene import CompiledScene, pose_of

FORMAT = "push-to-see-heap/1"
FROZEN_PREFIX = "benchmark-"


def frozen_set_name(object_set: str) -> str:
    """The frozen object set the heaps of `object_set` load from."""
    return f"{FROZEN_PREFIX}{object_set}"


class HeapError(ValueError):
    """A heap file is missing, malformed, or made with other objects."""


def heap_document(scene: CompiledScene, data: mujoco.MjData, active: list[int], **meta) -> dict:
    objects = []
    for index in active:
        inst = scene.instances[index]
        asset = scene.assets[inst.asset_index]
        pos, quat = pose_of(scene, data, index)
        objects.append(
            {
                "body": f"{asset.name}_{inst.copy}",
                "name": asset.name,
                "asset_hash": asset.asset_hash,
                "position_m": [float(v) for v in pos],
                "quaternion_wxyz": [float(v) for v in quat],
            }
        )
    return {"format": FORMAT, **meta, "n_objects": len(objects), "objects": objects}


def save_heap(path: Path, document: dict) -> None:
    write_text_atomic(Path(path), json.dumps(document, indent=1) + "\n")


def load_heap(path: Path, scene: CompiledScene) -> list[tuple[int, np.ndarray, np.ndarray]]:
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
    by_body = {
        f"{scene.assets[inst.asset_index].name}_{inst.copy}": i
        for i, inst in enumerate(scene.instances)
    }
    placed = []
    for obj in doc["objects"]:
        index = by_body.get(obj["body"])
        if index is None:
            raise HeapError(
                f"{path}: object {obj['body']} is not in this object set; load the heap "
                f"with the set it was made from ({doc.get('object_set')})"
            )
        asset = scene.assets[scene.instances[index].asset_index]
        if asset.asset_hash != obj["asset_hash"]:
            raise HeapError(
                f"{path}: {obj['name']} has asset hash {asset.asset_hash[:12]}, the heap "
                f"was made with {obj['asset_hash'][:12]}: other meshes or decomposition "
                "settings. Decompose the set as the heap's maker did, or remake the heaps."
            )
        placed.append((index, np.array(obj["position_m"]), np.array(obj["quaternion_wxyz"])))
    return placed
