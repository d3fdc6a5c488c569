"""The repair ladder of imported meshes: a closed collision proxy for any usable surface.

Rendering takes any surface; mass, inertia and the convex decomposition need a closed one with
a volume. Each rung is tried only when the one before fails, and what it did is recorded:

1. clean: merge vertices, drop degenerate and repeated faces, fill small (3-4 edge) holes;
   several closed pieces are united (overlaps counted once).
2. pieces: per connected piece, keep a closed one; replace an open one by its convex hull when
   the piece lies on that hull (within HULL_TOLERANCE of its size: an open convex shell), or
   else close each of its holes with a fan of triangles; the pieces are then united.
3. remesh: voxelise the whole surface at `voxels` cells across its largest extent, fill the
   inside, and extract a watertight surface of that volume (manifold3d's level set).

What no rung can use (no vertices, NaN or infinite coordinates, no area) is a MeshError naming
the file, the reason and the fix. The visual mesh, what the camera sees, stays the file's
cleaned surface; the proxy replaces it only for mass, inertia and decomposition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from datagen.errors import MeshError

# An open piece whose vertices all lie within this fraction of its largest extent of its convex
# hull's surface is a convex shell: its hull is the closed solid it bounds.
HULL_TOLERANCE = 0.02
VOXELS = 64  # cells across the largest extent for the remesh rung


@dataclass(frozen=True)
class Repaired:
    visual: trimesh.Trimesh  # the rendered surface (cleaned)
    proxy: trimesh.Trimesh  # closed, positive volume: mass, inertia, decomposition
    rung: str  # "clean", "pieces" or "remesh"
    steps: tuple[str, ...]  # what was done, for the report

    @property
    def proxy_is_visual(self) -> bool:
        return self.proxy is self.visual


class _NotClosed(Exception):
    """A rung could not make a closed proxy; the next rung is tried."""


def repair(mesh: trimesh.Trimesh, label: str, voxels: int = VOXELS) -> Repaired:
    """The first rung of the ladder that gives a closed proxy with a positive volume."""
    visual, steps = clean(mesh, label)
    for rung, attempt in (("clean", _closed_whole), ("pieces", _closed_pieces)):
        try:
            proxy, more = attempt(visual)
        except _NotClosed as why:
            steps.append(f"{rung}: {why}")
            continue
        return Repaired(visual, proxy, rung, tuple(steps + more))
    proxy, more = remesh(visual, voxels)
    if len(visual.vertices) < 4:  # MuJoCo renders no mesh of fewer vertices
        return Repaired(proxy, proxy, "remesh", tuple(steps + more + ["the proxy is rendered"]))
    return Repaired(visual, proxy, "remesh", tuple(steps + more))


def clean(mesh: trimesh.Trimesh, label: str) -> tuple[trimesh.Trimesh, list[str]]:
    """The file's surface without duplicate vertices, degenerate or repeated faces; a MeshError
    for a surface nothing can use."""
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise MeshError(f"{label}: the mesh is empty (no vertices or faces); export it again")
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise MeshError(
            f"{label}: {bad} vertices are NaN or infinite; fix the file in a mesh editor"
        )
    steps = []
    # Geometry only (the objects are textureless): with texture coordinates kept, vertices at a
    # UV seam would not merge and a closed textured mesh would read as open patches.
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    n_vertices, n_faces = len(mesh.vertices), len(mesh.faces)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise MeshError(f"{label}: the mesh has no area (every face is degenerate)")
    if len(mesh.vertices) < n_vertices:
        steps.append(f"merged {n_vertices - len(mesh.vertices)} duplicate vertices")
    if len(mesh.faces) < n_faces:
        steps.append(f"dropped {n_faces - len(mesh.faces)} degenerate or repeated faces")
    if not mesh.is_watertight:
        before = _boundary_edges(mesh).shape[0]
        trimesh.repair.fill_holes(mesh)
        after = _boundary_edges(mesh).shape[0]
        if after < before:
            steps.append(f"filled small holes ({before - after} of {before} open edges)")
    trimesh.repair.fix_winding(mesh)
    return mesh, steps


def _closed_whole(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, list[str]]:
    if not mesh.is_watertight:
        raise _NotClosed(f"{_boundary_edges(mesh).shape[0]} open edges left")
    # Every closed piece turned outward on its own: one inside-out piece of several would
    # otherwise subtract its volume (and mass) instead of adding it.
    trimesh.repair.fix_normals(mesh, multibody=True)
    pieces = mesh.split(only_watertight=False)
    if len(pieces) > 1:
        union, steps, overlapping = _united(pieces, [f"united {len(pieces)} closed pieces"])
        if overlapping:  # the union is the solid; apart, the pieces are their own proxy
            return union, steps
    if not mesh.is_volume or mesh.volume <= 0:
        raise _NotClosed(f"the closed surface encloses no volume ({mesh.volume:.3g})")
    return mesh, []  # the surface is its own proxy


def _closed_pieces(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, list[str]]:
    pieces = mesh.split(only_watertight=False)
    closed, steps = [], []
    for k, piece in enumerate(pieces):
        if piece.is_watertight:
            closed.append(piece)
            continue
        hull = _hull_or_none(piece)
        size = float(piece.extents.max())
        depth = depth_below_hull(hull, np.asarray(piece.vertices)) if hull else np.inf
        if hull is not None and depth <= HULL_TOLERANCE * size:
            closed.append(hull)
            steps.append(
                f"piece {k}: open, replaced by its convex hull (within {100 * depth / size:.1f}% "
                "of it)"
            )
            continue
        capped, holes = close_holes(piece)
        if not capped.is_watertight or not capped.is_volume or capped.volume <= 0:
            raise _NotClosed(f"piece {k} could be neither hulled nor closed")
        closed.append(capped)
        steps.append(f"piece {k}: open, {holes} hole(s) closed")
    proxy, steps, _ = _united(
        closed, steps + [f"united {len(closed)} pieces"] if len(closed) > 1 else steps
    )
    return proxy, steps


def _united(
    pieces: list[trimesh.Trimesh], steps: list[str]
) -> tuple[trimesh.Trimesh, list[str], bool]:
    """One closed mesh of closed pieces (manifold3d union: overlaps count once), the steps, and
    whether any pieces overlapped."""
    import manifold3d

    solids = []
    for piece in pieces:
        piece = piece.copy()
        trimesh.repair.fix_normals(piece)
        mesh = manifold3d.Mesh(
            vert_properties=np.asarray(piece.vertices, np.float32),
            tri_verts=np.asarray(piece.faces, np.uint32),
        )
        solid = manifold3d.Manifold(mesh)
        if solid.status() != manifold3d.Error.NoError:
            raise _NotClosed(f"a piece is not a manifold solid ({solid.status().name})")
        solids.append(solid)
    union = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).to_mesh()
    proxy = trimesh.Trimesh(
        np.asarray(union.vert_properties)[:, :3], union.tri_verts, process=False
    )
    if not proxy.is_volume or proxy.volume <= 0:
        raise _NotClosed("the united pieces enclose no volume")
    summed = sum(abs(p.volume) for p in pieces)
    overlapping = proxy.volume < 0.999 * summed
    if overlapping:
        steps = steps + [f"overlaps counted once: {proxy.volume / summed:.3f} of the pieces' sum"]
    return proxy, steps, overlapping


def close_holes(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """`mesh` with every boundary loop closed by a fan of triangles about the loop's centroid
    (winding follows the surface), and the number of loops closed."""
    edges = _boundary_edges(mesh)
    if len(edges) == 0:
        return mesh, 0
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.vertices)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    loops = component[edges[:, 0]]
    vertices, faces = [np.asarray(mesh.vertices)], [np.asarray(mesh.faces)]
    for i, loop in enumerate(np.unique(loops)):
        ring = edges[loops == loop]
        centre = n + i
        vertices.append(mesh.vertices[np.unique(ring)].mean(axis=0, keepdims=True))
        # A boundary edge a->b runs along its face; the cap's face runs b->a.
        faces.append(np.column_stack([ring[:, 1], ring[:, 0], np.full(len(ring), centre)]))
    capped = trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=False)
    trimesh.repair.fix_normals(capped)
    return capped, len(np.unique(loops))


def remesh(mesh: trimesh.Trimesh, voxels: int) -> tuple[trimesh.Trimesh, list[str]]:
    """A watertight surface of the solid the mesh's surface bounds, voxelised at `voxels`
    cells across its largest extent: every cell the surface touches or encloses (so the solid
    is up to half a cell larger all round; a sheet becomes one cell thick), united as boxes,
    one per run of cells along x (manifold3d)."""
    import manifold3d

    pitch = float(mesh.extents.max()) / voxels
    grid = mesh.voxelized(pitch).fill()
    occupied = np.asarray(grid.matrix, bool)
    corner = np.asarray(grid.transform)[:3, 3] - pitch / 2  # the first cell's lower corner
    boxes = []
    for j, k in zip(*np.nonzero(occupied.any(axis=0)), strict=True):
        edges = np.diff(np.concatenate([[0], occupied[:, j, k].astype(np.int8), [0]]))
        for start, stop in zip(
            np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True
        ):
            box = manifold3d.Manifold.cube([(stop - start) * pitch, pitch, pitch])
            boxes.append(box.translate(list(corner + pitch * np.array([start, j, k]))))
    if not boxes:
        raise MeshError("the surface covers no voxel; it may be far smaller than its extent")
    solid = manifold3d.Manifold.batch_boolean(boxes, manifold3d.OpType.Add).to_mesh()
    # Unmerged: where two cells meet along an edge only, manifold3d keeps two vertices at one
    # place, and merging them would make that edge non-manifold.
    proxy = trimesh.Trimesh(
        np.asarray(solid.vert_properties)[:, :3], solid.tri_verts, process=False
    )
    if not proxy.is_volume or proxy.volume <= 0:
        raise MeshError("the voxelised surface encloses no volume; give the mesh thickness")
    return proxy, [
        f"remesh: voxelised in cells of 1/{voxels} of the largest extent, filled: "
        f"{int(occupied.sum())} cells"
    ]


def _hull_or_none(piece: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """The piece's convex hull, or None when its points span no volume (a flat piece)."""
    if len(piece.vertices) < 4:
        return None
    try:
        hull = piece.convex_hull
    except Exception:  # qhull's errors for flat or degenerate input
        return None
    return hull if hull.volume > 1e-12 * float(piece.extents.max()) ** 3 else None


def depth_below_hull(hull: trimesh.Trimesh, points: np.ndarray) -> float:
    """The largest distance of `points` (inside it) below a convex hull's surface: each point's
    distance to its nearest facet plane (0 for points on the hull)."""
    normals = np.asarray(hull.face_normals)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(hull.triangles[:, 0]))
    below = offsets[None, :] - points @ normals.T  # >= 0 for every facet of a point inside
    return float(max(0.0, below.min(axis=1).max()))


def _boundary_edges(mesh: trimesh.Trimesh) -> np.ndarray:
    """Directed edges (as their faces run) used by one face only."""
    once = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
    return np.asarray(mesh.edges[once]).reshape(-1, 2)
