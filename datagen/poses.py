"""The pose record of a heap: one entry per object, the same in dataset scene files and heap files.

    {"body": "hex_nut_2", "name": "hex_nut", "asset_hash": "...",
     "position_m": [x, y, z], "quaternion_wxyz": [w, x, y, z]}

`body` names the instance of the compiled scene (datagen.scene.body_name), `asset_hash` the
meshes and decomposition it was simulated with, so that a record is only ever placed into a scene
of the same objects. Scene files add their own keys (instance_id, unoccluded_pixels, ...).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import mujoco
import numpy as np

from datagen.errors import DatagenError
from datagen.scene import CompiledScene, pose_of

POSE_KEYS = ("body", "position_m", "quaternion_wxyz")  # what placing an entry needs


class PoseError(DatagenError):
    """A pose record names an object the scene does not have, or was made with other meshes."""


class PlacedPose(NamedTuple):
    """Where one instance of a compiled scene goes."""

    index: int  # into CompiledScene.instances
    position_m: np.ndarray  # (3,)
    quaternion_wxyz: np.ndarray  # (4,)


def pose_entry(scene: CompiledScene, data: mujoco.MjData, index: int) -> dict[str, Any]:
    """The pose record entry of instance `index` in its current state (plain floats, for JSON)."""
    inst = scene.instances[index]
    asset = scene.assets[inst.asset_index]
    pos, quat = pose_of(scene, data, index)
    return {
        "body": inst.body,
        "name": asset.name,
        "asset_hash": asset.asset_hash,
        "position_m": [float(v) for v in pos],
        "quaternion_wxyz": [float(v) for v in quat],
    }


def resolve_poses(
    scene: CompiledScene, entries: Sequence[Mapping[str, Any]], source: str, remedy: str
) -> list[PlacedPose]:
    """The instance and pose of every entry, in entry order. An entry's asset hash, when it has
    one (scene and heap files always do), must be the scene's: other meshes or decomposition
    settings would settle differently. Errors start with `source` (what the record is, e.g. its
    file) and end with `remedy` (how to get a scene it fits)."""
    by_body = {inst.body: i for i, inst in enumerate(scene.instances)}
    placed = []
    for k, entry in enumerate(entries):
        missing = [key for key in POSE_KEYS if key not in entry]
        if missing:
            raise PoseError(
                f"{source}: object entry {k} has no {', '.join(missing)}; a pose entry needs "
                f"{', '.join(POSE_KEYS)} (datagen.poses.pose_entry writes them)"
            )
        index = by_body.get(entry["body"])
        if index is None:
            raise PoseError(f"{source}: object {entry['body']} is not in this object set; {remedy}")
        asset = scene.assets[scene.instances[index].asset_index]
        recorded = entry.get("asset_hash")
        if recorded is not None and recorded != asset.asset_hash:
            raise PoseError(
                f"{source}: {asset.name} has asset hash {asset.asset_hash[:12]}, the record was "
                f"made with {recorded[:12]}: other meshes or decomposition settings; {remedy}"
            )
        placed.append(
            PlacedPose(
                index,
                np.array(entry["position_m"], np.float64),
                np.array(entry["quaternion_wxyz"], np.float64),
            )
        )
    return placed
