"""Importing a folder of mesh files as an object set: loading, repair, units, manifest.

`import_folder` turns every usable mesh file of a folder into one object of a new set under
`<objects_root>/<name>/` (see `datagen.object_sets`): the file's pieces are merged into one
mesh (scene node transforms applied), repaired by the ladder of `datagen.mesh_repair`, scaled to
metres and stored as `meshes/<object>.ply`, with `meshes/<object>_proxy.ply` beside it when the
collision proxy is not the surface itself. What each rung did is recorded per object in the
manifest's `repairs` and in the report; a file that cannot be used is reported with its reason.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import trimesh

from common.files import write_bytes_atomic
from datagen.errors import MeshError, ObjectSetError
from datagen.mesh_repair import Repaired, repair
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
            raise MeshError(
                f"{path.name}: the file holds no triangle mesh (an empty or failed export?); "
                "export the object again as a mesh"
            )
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(
            f"{path.name}: the file holds no triangle mesh (got {type(loaded).__name__})"
        )
    return loaded


@dataclass
class ImportReport:
    imported: list[str] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (file, reason)
    manifest_path: Path | None = None
    repairs: dict[str, dict] = field(default_factory=dict)  # object -> repair_record


def repair_record(path: Path, repaired: Repaired, factor: float) -> dict:
    """What the ladder did to one file, in metres after scaling (the manifest's `repairs`)."""
    visual, proxy = repaired.visual, repaired.proxy
    return {
        "file": path.name,
        "rung": repaired.rung,
        "steps": list(repaired.steps),
        "pieces": int(len(visual.split(only_watertight=False))),
        "visual_closed": bool(visual.is_watertight),
        "visual_volume_m3": float(visual.volume) * factor**3 if visual.is_volume else None,
        "proxy_volume_m3": float(proxy.volume) * factor**3,
        "proxy": not repaired.proxy_is_visual,
    }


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
            repaired = repair(_load_any(path), path.name)
            mesh = repaired.visual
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
        obj_name = _object_name(path, {s.name for s in specs})
        report.repairs[obj_name] = repair_record(path, repaired, factor)
        rel, proxy_rel = f"meshes/{obj_name}.ply", ""
        _write_mesh_atomic(mesh.copy().apply_scale(factor), set_dir / rel)
        if not repaired.proxy_is_visual:
            proxy_rel = f"meshes/{obj_name}_proxy.ply"
            _write_mesh_atomic(repaired.proxy.copy().apply_scale(factor), set_dir / proxy_rel)
        specs.append(
            ObjectSpec(name=obj_name, source=rel, density_kg_m3=density_kg_m3, proxy=proxy_rel)
        )
        report.imported.append(obj_name)
        if repaired.steps:
            log.info("%s: %s (%s)", path.name, repaired.rung, "; ".join(repaired.steps))
    if specs:
        provenance = {"imported_from": str(source_dir.resolve()), "repairs": report.repairs}
        report.manifest_path = write_manifest(set_dir, name, specs, provenance)
    return report


def _write_mesh_atomic(mesh: trimesh.Trimesh, path: Path) -> None:
    write_bytes_atomic(path, trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
