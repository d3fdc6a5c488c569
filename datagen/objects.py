"""The `objects` stage's work: convex decomposition (coacd, cached) of an object set into the
assets scenes are built from.

Every object of a set (`datagen.object_sets`) is decomposed into convex hulls for MuJoCo
collision; results are cached in `<cache_root>/coacd/` by a hash of the mesh and the
parameters, so the second decomposition of the same mesh costs nothing. `decompose_set` writes
the stage's output, `objects.json` and `assets/<name>.npz`, which `load_assets` reads back as
`ObjectAsset`s; `set_input_hashes` says what of an imported set the stage fingerprints.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from common.config_fields import params_from_config
from common.files import atomic_path, file_sha256, write_json_atomic
from datagen.errors import MeshError, ObjectSetError
from datagen.object_sets import MANIFEST, ObjectSet, ObjectSpec, load_meshes, load_set, mesh_hash

CACHE_VERSION = 1  # bump when the cached decomposition format changes


def set_input_hashes(objects_config) -> dict[str, str]:
    """Content hashes an imported set adds to the `objects` fingerprint (built-in sets are covered
    by the code hash)."""
    obj_set = load_set(objects_config.set, Path(objects_config.objects_root))
    if obj_set.builtin:
        return {}
    hashes = {MANIFEST: file_sha256(obj_set.root / MANIFEST)}
    for spec in obj_set.objects:
        for source in (spec.source, spec.proxy):
            if source:
                hashes[source] = file_sha256(obj_set.root / source)
    return hashes


# --------------------------------------------------------------------------- decomposition


@dataclass(frozen=True)
class DecompositionParams:
    threshold: float
    max_convex_hulls: int
    max_hull_vertices: int
    preprocess_resolution: int
    sample_resolution: int
    seed: int

    @classmethod
    def from_config(cls, cfg) -> DecompositionParams:
        """From an `ObjectsConfig`; its coacd-specific names are prefixed with coacd_."""
        return params_from_config(cls, cfg, {"threshold": "coacd_threshold", "seed": "coacd_seed"})


Hull = tuple[np.ndarray, np.ndarray]  # (vertices (V, 3) float64 metres, faces (F, 3) int32)


def _cache_key(mesh: trimesh.Trimesh, params: DecompositionParams) -> str:
    text = json.dumps(
        {"mesh": mesh_hash(mesh), "params": asdict(params), "v": CACHE_VERSION}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _run_coacd(vertices: np.ndarray, faces: np.ndarray, params: DecompositionParams) -> list[Hull]:
    import coacd

    coacd.set_log_level("off")
    parts = coacd.run_coacd(
        coacd.Mesh(vertices, faces),
        threshold=params.threshold,
        max_convex_hull=params.max_convex_hulls,
        preprocess_resolution=params.preprocess_resolution,
        resolution=params.sample_resolution,
        decimate=True,
        max_ch_vertex=params.max_hull_vertices,
        seed=params.seed,
    )
    hulls = []
    for v, f in parts:
        # Re-hull: guarantees a closed convex mesh with consistent winding whatever coacd returns.
        hull = trimesh.Trimesh(np.asarray(v, dtype=np.float64), np.asarray(f)).convex_hull
        if hull.volume > 0:
            hulls.append((np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int32)))
    return hulls


def decompose(
    mesh: trimesh.Trimesh, params: DecompositionParams, cache_dir: Path
) -> tuple[list[Hull], bool]:
    """Convex hulls of `mesh`, from the cache when this mesh was decomposed with these parameters
    before. Returns (hulls, cache_hit)."""
    path = Path(cache_dir) / "coacd" / f"{_cache_key(mesh, params)}.npz"
    if path.is_file():
        with np.load(path) as data:
            n = int(data["n_hulls"])
            return [(data[f"v{i}"], data[f"f{i}"]) for i in range(n)], True
    hulls = _run_coacd(np.asarray(mesh.vertices), np.asarray(mesh.faces), params)
    if not hulls:
        raise MeshError("coacd returned no hull with positive volume; check the mesh")
    arrays: dict[str, np.ndarray] = {"n_hulls": np.array(len(hulls))}
    for i, (v, f) in enumerate(hulls):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    with atomic_path(path) as tmp:
        np.savez(tmp, **arrays)
    return hulls, False


def union_volume(hulls: Sequence[Hull]) -> float:
    """Volume of the union of convex hulls (overlaps counted once), through manifold3d."""
    import manifold3d

    solids = [manifold3d.Manifold.hull_points(np.asarray(v, np.float64)) for v, _ in hulls]
    return float(manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).volume())


# --------------------------------------------------------------------------- assets


@dataclass(frozen=True)
class ObjectAsset:
    """A decomposed object, ready for scene building (everything in metres / kg, about the COM)."""

    name: str
    visual_vertices: np.ndarray  # (V, 3) float64
    visual_faces: np.ndarray  # (F, 3) int32
    hulls: tuple[Hull, ...]
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3, 3) about the centre of mass, in the object frame
    volume_m3: float
    friction: float
    max_instances: int
    bounding_radius_m: float  # of the visual mesh and the hulls about the centre of mass
    asset_hash: str  # of the visual mesh (and of the proxy, when the object has one)
    # MuJoCo's maxhullvert for the hulls: the decomposition's own limit travels with its hulls,
    # so every scene built from them collides with what `objects.max_hull_vertices` asked for.
    max_hull_vertices: int
    # An open visual surface (an imported scan or sheet, with a closed proxy for the physics):
    # MuJoCo must not compute a volume for it (scene.py gives it shell inertia).
    visual_closed: bool = True


def build_asset(
    spec: ObjectSpec,
    mesh: trimesh.Trimesh,
    hulls: Sequence[Hull],
    max_hull_vertices: int,
    proxy: trimesh.Trimesh | None = None,
) -> ObjectAsset:
    """The asset of `mesh` (what is rendered); mass, inertia and volume come from `proxy`, the
    closed solid it stands for (the mesh itself when None)."""
    solid = (proxy if proxy is not None else mesh).copy()
    solid.density = spec.density_kg_m3
    asset_hash = mesh_hash(mesh)
    if proxy is not None and proxy is not mesh:
        asset_hash = hashlib.sha256(f"{asset_hash}+{mesh_hash(proxy)}".encode()).hexdigest()
    points = [np.asarray(mesh.vertices)] + [np.asarray(v) for v, _ in hulls]
    return ObjectAsset(
        name=spec.name,
        visual_vertices=np.asarray(mesh.vertices, np.float64),
        visual_faces=np.asarray(mesh.faces, np.int32),
        hulls=tuple(hulls),
        mass_kg=float(solid.mass),
        inertia_kg_m2=np.asarray(solid.moment_inertia, np.float64),
        volume_m3=float(solid.volume),
        friction=spec.friction,
        max_instances=spec.max_instances,
        bounding_radius_m=_bounding_radius(mesh, proxy, points),
        asset_hash=asset_hash,
        max_hull_vertices=max_hull_vertices,
        visual_closed=proxy is None or proxy is mesh or bool(mesh.is_watertight),
    )


def _bounding_radius(mesh, proxy, points: list[np.ndarray]) -> float:
    if proxy is None or proxy is mesh:  # as before proxies: the visual mesh's radius
        return float(np.linalg.norm(mesh.vertices, axis=1).max())
    return float(max(np.linalg.norm(p, axis=1).max() for p in points))


def save_asset(asset: ObjectAsset, path: Path) -> None:
    arrays = {
        "visual_vertices": asset.visual_vertices,
        "visual_faces": asset.visual_faces,
        "inertia_kg_m2": asset.inertia_kg_m2,
        "n_hulls": np.array(len(asset.hulls)),
    }
    for i, (v, f) in enumerate(asset.hulls):
        arrays[f"hull{i}_v"], arrays[f"hull{i}_f"] = v, f
    with atomic_path(path) as tmp:
        np.savez(tmp, **arrays)


def load_assets(objects_run_dir: Path) -> list[ObjectAsset]:
    """The decomposed objects written by the `objects` stage into `objects_run_dir`."""
    index_path = Path(objects_run_dir) / "objects.json"
    try:
        index = json.loads(index_path.read_text("utf-8"))
    except FileNotFoundError:
        raise ObjectSetError(
            f"{index_path} is missing: run `pipelines run objects` first (or point at a complete run)."
        ) from None
    max_hull_vertices = int(index["params"]["max_hull_vertices"])
    assets = []
    for entry in index["objects"]:
        with np.load(Path(objects_run_dir) / entry["asset_file"]) as data:
            n = int(data["n_hulls"])
            hulls = tuple((data[f"hull{i}_v"], data[f"hull{i}_f"]) for i in range(n))
            assets.append(
                ObjectAsset(
                    name=entry["name"],
                    visual_vertices=data["visual_vertices"],
                    visual_faces=data["visual_faces"],
                    hulls=hulls,
                    mass_kg=entry["mass_kg"],
                    inertia_kg_m2=data["inertia_kg_m2"],
                    volume_m3=entry["volume_m3"],
                    friction=entry["friction"],
                    max_instances=entry["max_instances"],
                    bounding_radius_m=entry["bounding_radius_m"],
                    asset_hash=entry["asset_hash"],
                    max_hull_vertices=max_hull_vertices,
                    visual_closed=entry.get("visual_closed", True),
                )
            )
    return assets


# --------------------------------------------------------------------------- the stage's work


def _decompose_one(job: tuple[ObjectSet, ObjectSpec, DecompositionParams, str]) -> dict:
    obj_set, spec, params, cache_dir = job
    import time

    t0 = time.perf_counter()
    mesh, proxy = load_meshes(obj_set, spec)
    hulls, hit = decompose(proxy, params, Path(cache_dir))
    seconds = time.perf_counter() - t0
    asset = build_asset(spec, mesh, hulls, params.max_hull_vertices, proxy)
    united = union_volume(hulls)
    return {
        "asset": asset,
        "cache_hit": hit,
        "seconds": seconds,
        "hull_volume_sum_m3": float(sum(trimesh.Trimesh(v, f).volume for v, f in hulls)),
        "union_volume_m3": united,
        "volume_error": abs(united - asset.volume_m3) / asset.volume_m3,
        "convex_hull_ratio": asset.volume_m3 / float(proxy.convex_hull.volume),
    }


def decompose_set(
    obj_set: ObjectSet,
    params: DecompositionParams,
    cache_dir: Path,
    out_dir: Path,
    workers: int,
    progress=None,
) -> dict:
    """Decompose every object of a set in parallel and write `objects.json` + `assets/*.npz`.
    Returns the index written to objects.json."""
    jobs = [(obj_set, spec, params, str(cache_dir)) for spec in obj_set.objects]
    n_workers = min(len(jobs), workers or os.cpu_count() or 1)
    results: list[dict] = []
    if n_workers > 1:
        # spawn: coacd and trimesh hold native state that a fork of a busy parent may corrupt.
        with multiprocessing.get_context("spawn").Pool(n_workers) as pool:
            for result in pool.imap(_decompose_one, jobs):
                results.append(result)
                if progress:
                    progress(len(results), len(jobs))
    else:
        for job in jobs:
            results.append(_decompose_one(job))
            if progress:
                progress(len(results), len(jobs))

    entries = []
    for r in results:
        asset: ObjectAsset = r["asset"]
        asset_file = f"assets/{asset.name}.npz"
        save_asset(asset, Path(out_dir) / asset_file)
        entries.append(
            {
                "name": asset.name,
                "asset_file": asset_file,
                "asset_hash": asset.asset_hash,
                "hull_count": len(asset.hulls),
                "hull_vertex_max": int(max(len(v) for v, _ in asset.hulls)),
                "volume_m3": asset.volume_m3,
                "mass_kg": asset.mass_kg,
                "friction": asset.friction,
                "max_instances": asset.max_instances,
                "bounding_radius_m": asset.bounding_radius_m,
                "extents_m": [float(x) for x in np.ptp(asset.visual_vertices, axis=0)],
                "union_volume_m3": r["union_volume_m3"],
                "hull_volume_sum_m3": r["hull_volume_sum_m3"],
                "volume_error": r["volume_error"],
                "convex_hull_ratio": r["convex_hull_ratio"],
                "decompose_seconds": round(r["seconds"], 3),
                "cache_hit": r["cache_hit"],
                "visual_closed": asset.visual_closed,
            }
        )
    index = {
        "set": obj_set.name,
        "source": "built-in" if obj_set.builtin else str(obj_set.root),
        "params": asdict(params),
        "objects": entries,
        "totals": {
            "objects": len(entries),
            "hulls": int(sum(e["hull_count"] for e in entries)),
            "max_volume_error": float(max(e["volume_error"] for e in entries)),
            "decompose_seconds": round(sum(e["decompose_seconds"] for e in entries), 3),
        },
    }
    write_json_atomic(Path(out_dir) / "objects.json", index)
    return index


def summarise(index: dict) -> Iterable[str]:
    """Readable lines about a decomposed set."""
    t = index["totals"]
    yield (
        f"set '{index['set']}': {t['objects']} objects, {t['hulls']} hulls, "
        f"max union-volume error {t['max_volume_error']:.1%}, {t['decompose_seconds']:.1f} s decomposing"
    )
    for e in index["objects"]:
        cached = "  (cached)" if e["cache_hit"] else ""
        yield (
            f"  {e['name']:<22} {e['hull_count']:>3} hulls  err {e['volume_error']:6.1%}  "
            f"{e['mass_kg'] * 1000:7.1f} g  {e['decompose_seconds']:6.2f} s{cached}"
        )


__all__ = [
    "DecompositionParams",
    "ObjectAsset",
    "build_asset",
    "decompose",
    "decompose_set",
    "load_assets",
    "save_asset",
    "set_input_hashes",
    "summarise",
    "union_volume",
]
