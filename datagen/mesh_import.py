"""Importing a folder of mesh files as an object set: loading, repair, units, manifest.

`import_folder` turns every usable mesh file of a folder into one object of a new set under
`<objects_root>/<name>/` (see `datagen.object_sets`): the mesh is repaired (`repair_mesh`),
scaled to metres and stored as `meshes/<object>.ply`; a file that cannot be used is reported
with its reason.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from common.files import write_bytes_atomic
from datagen.errors import MeshError, ObjectSetError
from datagen.object_sets import ObjectSpec, check_new_set_name, write_manifest

log = logging.getLogger("datagen.mesh_import")

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
# Sizes outside this range are almost surely a unit mistake (mm read as m, or the reverse).
MIN_EXTENT_M = 0.005
MAX_EXTENT_M = 0.5


def _load_any(path: Path) -> trimesh.Trimesh:
    """Load a mesh file; a file holding several pieces (a scene, several bodies) becomes one mesh."""
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise MeshError(
            f"{path.name}: cannot be read as a mesh ({type(exc).__name__}: {exc})"
        ) from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = (
            [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        )
        if not geoms:
            raise MeshError(f"{path.name}: the file holds no triangle mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(
            f"{path.name}: the file holds no triangle mesh (got {type(loaded).__name__})"
        )
    return loaded


def repair_mesh(mesh: trimesh.Trimesh, label: str) -> trimesh.Trimesh:
    """Merge vertices, drop degenerate faces, fill small holes, fix winding and normals.
    Raises MeshError (naming `label`) when the mesh is empty, non-finite or cannot be closed."""
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise MeshError(f"{label}: the mesh is empty (no vertices or faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise MeshError(
            f"{label}: {bad} vertices are NaN or infinite; fix the file in a mesh editor"
        )
    mesh = mesh.copy()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    if not mesh.is_watertight:
        raise MeshError(
            f"{label}: the mesh is not closed and its holes are too large to fill; "
            "close it in a mesh editor (e.g. Blender's 'Fill Holes') and import again"
        )
    trimesh.repair.fix_winding(mesh)
    # multibody: orient every closed piece outward on its own; a file of several pieces with one
    # inside-out would otherwise subtract that piece's volume (and mass) instead of adding it.
    # (A closed inner cavity surface thus counts as solid, as it does in the collision hulls.)
    trimesh.repair.fix_normals(mesh, multibody=True)
    if not mesh.is_volume or mesh.volume <= 0:
        raise MeshError(f"{label}: the closed mesh encloses no volume (volume {mesh.volume:.3g})")
    return mesh


@dataclass
class ImportReport:
    imported: list[str] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (file, reason)
    manifest_path: Path | None = None


def _object_name(path: Path, taken: set[str]) -> str:
    base = re.sub(r"[^a-z0-9_]+", "_", path.stem.lower()).strip("_") or "object"
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    return name


def import_folder(
    source_dir: Path,
    name: str,
    objects_root: Path,
    scale: float | None = None,
    target_size_m: float | None = None,
    strict: bool = False,
    density_kg_m3: float = 1200.0,
) -> ImportReport:
    """Turn a folder of mesh files into the object set `name` (one object per file).

    Units: `scale` multiplies the file's coordinates (0.001 for millimetres); `target_size_m`
    scales each object to that largest extent; with neither the files must be in metres. A file
    that cannot be used is reported with its reason (and stops the import when `strict`)."""
    source_dir = Path(source_dir)
    if not source_dir.is_dir():
        raise ObjectSetError(f"import folder {source_dir} does not exist or is not a folder")
    check_new_set_name(name, "set")
    if scale is not None and target_size_m is not None:
        raise ObjectSetError("give --scale or --target-size, not both")
    if (scale is not None and not scale > 0) or (
        target_size_m is not None and not target_size_m > 0
    ):
        raise ObjectSetError(
            f"--scale and --target-size must be positive, got {scale} and {target_size_m}"
        )
    files = sorted(p for p in source_dir.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ObjectSetError(f"{source_dir} holds no mesh files ({', '.join(MESH_SUFFIXES)})")

    set_dir = Path(objects_root) / name
    mesh_dir = set_dir / "meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    report = ImportReport()
    specs: list[ObjectSpec] = []
    for path in files:
        try:
            mesh = repair_mesh(_load_any(path), path.name)
            extent = float(mesh.extents.max())
            factor = (
                target_size_m / extent
                if target_size_m is not None
                else (scale if scale is not None else 1.0)
            )
            if not MIN_EXTENT_M <= extent * factor <= MAX_EXTENT_M:
                raise MeshError(
                    f"{path.name}: largest extent {extent * factor:.4g} m after scaling is outside "
                    f"[{MIN_EXTENT_M}, {MAX_EXTENT_M}] m; pass --scale (0.001 for millimetre files) "
                    "or --target-size METRES"
                )
        except MeshError as exc:
            if strict:
                raise
            report.rejected.append((str(path), str(exc)))
            log.warning("rejected %s", exc)
            continue
        mesh.apply_scale(factor)
        obj_name = _object_name(path, {s.name for s in specs})
        rel = f"meshes/{obj_name}.ply"
        _write_mesh_atomic(mesh, set_dir / rel)
        specs.append(ObjectSpec(name=obj_name, source=rel, density_kg_m3=density_kg_m3))
        report.imported.append(obj_name)
    if specs:
        provenance = {"imported_from": str(source_dir.resolve())}
        report.manifest_path = write_manifest(set_dir, name, specs, provenance)
    return report


def _write_mesh_atomic(mesh: trimesh.Trimesh, path: Path) -> None:
    write_bytes_atomic(path, trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
