"""Frozen object sets: exact copies of a set's meshes, and the check that its source still
builds them.

The benchmark heaps load from frozen copies of their object sets (`freeze_set`), so a geometry
library that tessellates differently next year cannot change them; `frozen_drift` names the
objects whose source no longer gives the frozen geometry. A frozen set is an ordinary set on
disk (see `datagen.object_sets`): its manifest names `meshes/<object>.npz` files and records
each mesh's `mesh_hash`, checked whenever the mesh is loaded.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from datagen.object_sets import (
    FROZEN_SUFFIX,
    MANIFEST,
    ObjectSet,
    check_new_set_name,
    load_mesh,
    load_meshes,
    load_set,
    mesh_hash,
    save_frozen_mesh,
    write_manifest,
)

# What shapes the built-in geometry (recorded in a frozen set's manifest, to say what made it).
GEOMETRY_DISTRIBUTIONS = ("manifold3d", "trimesh", "numpy")


def freeze_set(
    obj_set: ObjectSet, objects_root: Path, name: str, frozen_with: Mapping[str, str]
) -> Path:
    """Write the exact geometry of every object of `obj_set` as the frozen set `name` under
    `objects_root` (meshes/<object>.npz and manifest.json, each written atomically); returns the
    manifest's path. `frozen_with` (what made the meshes: the versions of
    GEOMETRY_DISTRIBUTIONS) is recorded in the manifest. Loading the frozen set gives meshes
    with the same `mesh_hash` (the heaps' asset hashes) whatever trimesh and manifold3d versions
    are installed then."""
    check_new_set_name(name, "frozen set")
    set_dir = Path(objects_root) / name
    specs = []
    for spec in obj_set.objects:
        mesh, proxy = load_meshes(obj_set, spec)
        rel = f"meshes/{spec.name}{FROZEN_SUFFIX}"
        save_frozen_mesh(mesh, set_dir / rel)
        proxy_rel = ""
        if proxy is not mesh:
            proxy_rel = f"meshes/{spec.name}_proxy{FROZEN_SUFFIX}"
            save_frozen_mesh(proxy, set_dir / proxy_rel)
        specs.append(
            replace(spec, source=rel, proxy=proxy_rel, scale=1.0, mesh_sha256=mesh_hash(mesh))
        )
    provenance = {"frozen_from": obj_set.name, "frozen_with": dict(frozen_with)}
    return write_manifest(set_dir, name, specs, provenance)


def frozen_drift(frozen: ObjectSet, objects_root: Path) -> list[str]:
    """The objects of a frozen set whose geometry the set it was frozen from no longer gives
    (built-in shapes regenerated with the installed geometry libraries), each with both hashes."""
    manifest = json.loads((frozen.root / MANIFEST).read_text("utf-8"))
    source = load_set(manifest["frozen_from"], objects_root)
    by_name = {s.name: s for s in source.objects}
    drift = []
    for spec in frozen.objects:
        if spec.name not in by_name:
            drift.append(f"{spec.name} (no longer in set '{source.name}')")
            continue
        now = mesh_hash(load_mesh(source, by_name[spec.name]))
        if now != spec.mesh_sha256:
            drift.append(f"{spec.name} (frozen {spec.mesh_sha256[:12]}, now {now[:12]})")
    return drift
