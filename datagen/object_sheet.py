"""Looking at a decomposed object set: a contact sheet PNG and a rerun recording.

`show_object_set` writes a contact sheet PNG of an object set's convex hulls (`contact_sheet`)
and a rerun recording of its visual meshes beside their hulls (`record_object_set`).

Everything is written to files: no viewer is spawned and nothing goes over the network, so the
functions work on a headless machine. Open a recording with `rerun FILE.rrd`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from common.figures import save_figure
from datagen.drawing import close_recording, distinct_colour, open_recording, rerun_mesh
from datagen.errors import ObjectSetError
from datagen.objects import ObjectAsset, load_assets

SHEET_CELL_IN = 2.5  # one contact-sheet cell, in inches at SHEET_DPI
SHEET_DPI = 100
SHEET_TITLE_BAND_IN = 0.4  # room for the sheet title above the grid
SHEET_CAPTION_FRACTION = 0.18  # top part of a cell kept for its two caption lines
SHEET_LIGHT_AZIM_DEG, SHEET_LIGHT_ALT_DEG = 300.0, 50.0  # light from upper left: tells faces apart
ISO_ELEV_DEG = math.degrees(math.atan(1.0 / math.sqrt(2.0)))  # looks along a cube diagonal
ISO_AZIM_DEG = 45.0
VISUAL_COLOUR_RGB = (170, 170, 180)
OBJECT_SPACING_RADII = 3.0  # grid pitch of the object-set recording, in bounding radii


def sheet_grid(n_objects: int) -> tuple[int, int]:
    """(rows, columns) of a contact sheet for `n_objects`: as square as possible."""
    cols = max(1, math.ceil(math.sqrt(n_objects)))
    return max(1, math.ceil(n_objects / cols)), cols


def sheet_size_px(n_objects: int, title: str = "") -> tuple[int, int]:
    """(width, height) in pixels of the PNG `contact_sheet` writes."""
    rows, cols = sheet_grid(n_objects)
    band = SHEET_TITLE_BAND_IN if title else 0.0
    return round(cols * SHEET_CELL_IN * SHEET_DPI), round((rows * SHEET_CELL_IN + band) * SHEET_DPI)


def _mass_text(mass_kg: float) -> str:
    grams = mass_kg * 1000.0
    return f"{grams:.1f} g" if grams < 10 else f"{grams:.0f} g"


def _hull_faces(asset: ObjectAsset) -> tuple[np.ndarray, list[tuple[float, float, float]]]:
    """Every hull triangle (T, 3, 3) with its hull's colour; the visual mesh, grey, when the
    asset has no hulls."""
    if not asset.hulls:
        grey = tuple(c / 255 for c in VISUAL_COLOUR_RGB)
        return asset.visual_vertices[asset.visual_faces], [grey] * len(asset.visual_faces)
    triangles, colours = [], []
    for h, (vertices, faces) in enumerate(asset.hulls):
        triangles.append(np.asarray(vertices)[np.asarray(faces)])
        colours += [tuple(c / 255 for c in distinct_colour(h))] * len(faces)
    return np.concatenate(triangles), colours


def trimesh_edges(asset: ObjectAsset) -> np.ndarray:
    """The visual mesh's unique edges as (E, 2, 3) segments."""
    faces = np.asarray(asset.visual_faces)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.asarray(asset.visual_vertices)[np.unique(edges, axis=0)]


def _hull_count_text(n: int) -> str:
    return f"{n} hull" if n == 1 else f"{n} hulls"


def _cell_title(asset: ObjectAsset, extent_m: float) -> str:
    proxy = "" if asset.visual_closed else " of the proxy"
    return (
        f"{asset.name}\n{_hull_count_text(len(asset.hulls))}{proxy}, "
        f"{_mass_text(asset.mass_kg)}, {extent_m * 1000:.0f} mm"
    )


def _draw_cell(ax, asset: ObjectAsset) -> float:  # ax: mpl_toolkits.mplot3d.Axes3D
    """Draw an object's hulls into a 3D axes; returns the object's largest extent in metres."""
    from matplotlib.colors import LightSource
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    triangles, colours = _hull_faces(asset)
    # One collection for all hulls: matplotlib depth-sorts faces within a collection only.
    # Shaded by a light, else a one-hull box seen isometrically is one flat hexagon.
    ax.add_collection3d(
        Poly3DCollection(
            triangles,
            facecolors=colours,
            edgecolors=(0, 0, 0, 0.35),
            linewidths=0.3,
            shade=True,
            lightsource=LightSource(azdeg=SHEET_LIGHT_AZIM_DEG, altdeg=SHEET_LIGHT_ALT_DEG),
        )
    )
    if not asset.visual_closed:
        # An open surface with a closed proxy: its edges drawn over the proxy's hulls.
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        surface = trimesh_edges(asset)
        ax.add_collection3d(Line3DCollection(surface, colors=(0, 0, 0, 0.8), linewidths=0.4))
    points = triangles.reshape(-1, 3)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    half = max(float(np.ptp(points, axis=0).max()) / 2, 1e-6)
    for axis, c in zip(("x", "y", "z"), centre, strict=True):
        getattr(ax, f"set_{axis}lim")(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_proj_type("ortho")
    ax.view_init(elev=ISO_ELEV_DEG, azim=ISO_AZIM_DEG)
    ax.set_axis_off()
    return 2 * half


def contact_sheet(assets: Sequence[ObjectAsset], out_png: Path, title: str = "") -> Path:
    """Write a grid PNG, one cell per object: its convex hulls in distinct colours (isometric
    orthographic view, equal aspect), titled with name, hull count, mass in grams and largest
    extent. The PNG is `sheet_size_px(len(assets), title)` pixels.

    Raises:
        ObjectSetError: `assets` is empty.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not assets:
        raise ObjectSetError("contact_sheet needs at least one object; the object set is empty")
    rows, cols = sheet_grid(len(assets))
    width_px, height_px = sheet_size_px(len(assets), title)
    # A bare Figure on the Agg canvas: no pyplot global state, no GUI backend.
    fig = Figure(figsize=(width_px / SHEET_DPI, height_px / SHEET_DPI), dpi=SHEET_DPI)
    FigureCanvasAgg(fig)
    band = SHEET_TITLE_BAND_IN * SHEET_DPI / height_px if title else 0.0
    if title:
        fig.text(0.5, 1.0 - band / 2, title, ha="center", va="center", fontsize=11)
    # Cells placed by hand: a 3D axes' title would spill into the row above.
    cell_w, cell_h = 1.0 / cols, (1.0 - band) / rows
    for k, asset in enumerate(assets):
        row, col = divmod(k, cols)
        top = 1.0 - band - row * cell_h
        ax = fig.add_axes(
            (col * cell_w, top - cell_h, cell_w, cell_h * (1 - SHEET_CAPTION_FRACTION)),
            projection="3d",
        )
        extent_m = _draw_cell(ax, asset)
        fig.text(
            (col + 0.5) * cell_w,
            top - 0.02 * cell_h,
            _cell_title(asset, extent_m),
            ha="center",
            va="top",
            fontsize=8,
        )
    return save_figure(fig, Path(out_png), dpi=SHEET_DPI, tight=False)


def _log_object(
    rec: rr.RecordingStream, base: str, asset: ObjectAsset, pitch: float, dot_radius: float
) -> None:
    """One object at entity `base`: its grey visual mesh, its hulls (each its own colour) one
    pitch to the right, and a caption on a dot of `dot_radius` below."""
    rec.log(
        f"{base}/visual",
        rerun_mesh(asset.visual_vertices, asset.visual_faces, VISUAL_COLOUR_RGB),
        static=True,
    )
    rec.log(f"{base}/hulls", rr.Transform3D(translation=[pitch, 0.0, 0.0]), static=True)
    for h, (vertices, faces) in enumerate(asset.hulls):
        rec.log(
            f"{base}/hulls/{h:02d}", rerun_mesh(vertices, faces, distinct_colour(h)), static=True
        )
    caption = f"{asset.name}: {_hull_count_text(len(asset.hulls))}, {_mass_text(asset.mass_kg)}"
    rec.log(
        f"{base}/label",
        rr.Points3D([[pitch / 2, -pitch / 2, 0.0]], labels=[caption], radii=dot_radius),
        static=True,
    )


def record_object_set(assets: Sequence[ObjectAsset], out_rrd: Path) -> Path:
    """Write a rerun recording of an object set on a grid: each object's visual mesh (grey)
    with its convex hulls (each its own colour) beside it, and a label below."""
    out_rrd = Path(out_rrd)
    out_rrd.parent.mkdir(parents=True, exist_ok=True)
    radius = max((a.bounding_radius_m for a in assets), default=0.05) or 0.05
    pitch = OBJECT_SPACING_RADII * radius
    _, cols = sheet_grid(len(assets))
    rec = open_recording("push_to_see_objects", "object-set", out_rrd)
    try:
        rec.log("objects", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for k, asset in enumerate(assets):
            row, col = divmod(k, cols)
            base = f"objects/{k:03d}_{asset.name}"
            # Two pitches per column: the visual mesh on the left, its hulls on the right.
            rec.log(
                base, rr.Transform3D(translation=[2 * col * pitch, -row * pitch, 0.0]), static=True
            )
            _log_object(rec, base, asset, pitch, radius / 50)
    finally:
        close_recording(rec)
    return out_rrd


def show_object_set(name: str, objects_run_dir: Path, out_png: Path) -> list[Path]:
    """Write the contact sheet of the object set decomposed in `objects_run_dir` to `out_png`
    and its rerun recording beside it (same stem, .rrd). Returns both paths.

    Raises:
        ObjectSetError: the run folder is incomplete, or it holds another set than `name`.
    """
    objects_run_dir = Path(objects_run_dir)
    out_png = Path(out_png)
    index_path = objects_run_dir / "objects.json"
    assets = load_assets(objects_run_dir)  # raises ObjectSetError when the run is incomplete
    made_from = json.loads(index_path.read_text("utf-8")).get("set", name)
    if made_from != name:
        raise ObjectSetError(
            f"{objects_run_dir} holds object set '{made_from}', not '{name}'; pass the run folder "
            f"of '{name}' (run `pipelines run objects --set objects.set={name}`)."
        )
    sheet = contact_sheet(assets, out_png, title=f"object set '{name}': {len(assets)} objects")
    recording = record_object_set(assets, out_png.with_suffix(".rrd"))
    return [sheet, recording]
