"""Looking at what the toolkit made: one dataset scene, or one decomposed object set.

`view_scene` writes a rerun recording of a scene (camera, depth, instance labels, object poses)
and an overlay PNG (depth in grey, each visible instance coloured, outlined and named).
`show_object_set` writes a contact sheet PNG of an object set's convex hulls and a rerun
recording of its visual meshes beside their hulls.

Everything is written to files: no viewer is spawned and nothing goes over the network, so the
functions work on a headless machine. Open a recording with `rerun FILE.rrd`.
"""

from __future__ import annotations

import colorsys
import json
import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import trimesh
from pycocotools import mask as mask_utils

from datagen.errors import DatagenError, DatasetError, ObjectSetError
from datagen.objects import ObjectAsset, load_assets
from datagen.writer import SPLITS, decode_depth

log = logging.getLogger("datagen.viz")

# --------------------------------------------------------------------------- constants

GOLDEN_RATIO_CONJUGATE = 0.618033988749895  # hue step that keeps consecutive ids far apart
OVERLAY_MIN_SIDE_PX = 768  # a 256 px scene is blown up 3x so that small labels stay legible
MASK_ALPHA = 0.45  # enough colour to tell instances apart, enough grey to still see the depth
DEPTH_GREY_RANGE = (40, 255)  # far -> dark grey, near -> white; 0 (black) marks no return
FONT = cv2.FONT_HERSHEY_SIMPLEX
LABEL_FONT_SCALE = 0.4
INFO_FONT_SCALE = 0.45
TEXT_MARGIN_PX = 4
LABEL_STEPS = (0, -1, 1, -2, 2)  # label shifts tried, in text lines
OUTLINE_OFFSETS = tuple((dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy)
HIDDEN_COLOUR_RGB = (128, 128, 128)  # meshes of objects without a visible pixel

SHEET_CELL_IN = 2.5  # one contact-sheet cell, in inches at SHEET_DPI
SHEET_DPI = 100
SHEET_TITLE_BAND_IN = 0.4  # room for the sheet title above the grid
SHEET_CAPTION_FRACTION = 0.18  # top part of a cell kept for its two caption lines
SHEET_LIGHT_AZIM_DEG, SHEET_LIGHT_ALT_DEG = 300.0, 50.0  # light from upper left: tells faces apart
ISO_ELEV_DEG = math.degrees(math.atan(1.0 / math.sqrt(2.0)))  # looks along a cube diagonal
ISO_AZIM_DEG = 45.0
VISUAL_COLOUR_RGB = (170, 170, 180)
OBJECT_SPACING_RADII = 3.0  # grid pitch of the object-set recording, in bounding radii


# --------------------------------------------------------------------------- colours


def distinct_colour(index: int) -> tuple[int, int, int]:
    """An RGB colour (0-255) per integer, with hues far apart for consecutive integers."""
    hue = (index * GOLDEN_RATIO_CONJUGATE) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.95)
    return (round(r * 255), round(g * 255), round(b * 255))


def _visual_mesh(asset: ObjectAsset, colour) -> rr.Mesh3D:
    """An object's visual mesh as a rerun Mesh3D with smooth normals."""
    return rr.Mesh3D(
        vertex_positions=asset.visual_vertices.astype(np.float32),
        triangle_indices=asset.visual_faces,
        vertex_normals=_normals(asset.visual_vertices, asset.visual_faces),
        albedo_factor=colour,
    )


def _normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals, so that rerun shades the meshes instead of drawing flat silhouettes."""
    return np.asarray(trimesh.Trimesh(vertices, faces, process=False).vertex_normals, np.float32)


# --------------------------------------------------------------------------- reading a scene


@dataclass(frozen=True)
class SceneData:
    """One scene as read from a dataset folder."""

    dataset_dir: Path
    index: int
    split: str
    image: dict  # the COCO image entry
    annotations: list[dict]  # the COCO annotations of the image, in file order
    objects: list[dict]  # the scene file's objects (visible or not)
    depth_m: np.ndarray  # (H, W) float32 metres, NaN = no return
    meta: dict  # dataset.json

    def label(self, instance_id: int) -> str:
        names = {o["instance_id"]: o["name"] for o in self.objects}
        return f"{names.get(instance_id, '?')}#{instance_id}"

    @property
    def hidden_objects(self) -> list[dict]:
        """Objects of the scene file without an annotation (no visible pixel)."""
        visible = {a["instance_id"] for a in self.annotations}
        return [o for o in self.objects if o["instance_id"] not in visible]


def _read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise DatasetError(
            f"{path} is missing ({what}); pass the dataset folder of a finished datagen run "
            "(<run_root>/datagen/<fingerprint>/dataset), or finish it with `pipelines run datagen`."
        ) from None
    except ValueError as exc:
        raise DatasetError(
            f"{path} ({what}) is not valid JSON ({exc}); rerun the stage with --force."
        ) from exc


def _find_image(dataset_dir: Path, scene_index: int) -> tuple[str, dict, list[dict]]:
    """(split, image entry, its annotations) of the scene, searching every split file."""
    known: list[int] = []
    for split in SPLITS:
        path = dataset_dir / "annotations" / f"{split}.json"
        if not path.is_file():
            continue
        doc = _read_json(path, f"{split} annotations")
        for image in doc.get("images", []):
            if image.get("scene_index") == scene_index:
                anns = [a for a in doc.get("annotations", []) if a["image_id"] == image["id"]]
                return split, image, anns
            known.append(image.get("scene_index"))
    if not known:
        raise DatasetError(
            f"{dataset_dir / 'annotations'} holds no split file with images; the dataset is "
            "unfinished: run `pipelines run datagen` to finish it."
        )
    valid = sorted(k for k in known if isinstance(k, int))
    span = (
        f"{valid[0]}..{valid[-1]}" if valid == list(range(valid[0], valid[-1] + 1)) else str(valid)
    )
    raise DatasetError(
        f"scene {scene_index} is in none of {dataset_dir}'s split files; valid scene indices are "
        f"{span} ({len(valid)} scenes). Pass one of them with --scene."
    )


def load_scene(dataset_dir: Path, scene_index: int) -> SceneData:
    """Read one scene of a dataset folder: its COCO entries, scene file and depth in metres.

    Raises:
        DatasetError: the folder is not a dataset, the scene index is unknown (the message gives
            the valid range), or a file of the scene is missing or unreadable.
    """
    dataset_dir = Path(dataset_dir)
    meta = _read_json(dataset_dir / "dataset.json", "dataset metadata")
    split, image, anns = _find_image(dataset_dir, scene_index)
    scene_file = image.get("scene_file", f"scenes/{scene_index:06d}.json")
    scene = _read_json(dataset_dir / scene_file, f"scene {scene_index}")
    depth_path = dataset_dir / image.get("depth_file", image["file_name"])
    png = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if png is None or png.dtype != np.uint16 or png.ndim != 2:
        raise DatasetError(
            f"{depth_path} is missing or not a single-channel uint16 depth PNG; rerun the "
            "datagen stage with --force to rewrite it."
        )
    return SceneData(
        dataset_dir=dataset_dir,
        index=scene_index,
        split=split,
        image=image,
        annotations=anns,
        objects=list(scene.get("objects", [])),
        depth_m=decode_depth(png, float(meta["depth_scale_m"])),
        meta=meta,
    )


def instance_masks(scene: SceneData) -> dict[int, np.ndarray]:
    """instance id -> (H, W) bool mask of every annotated instance, decoded from its RLE."""
    masks = {}
    with warnings.catch_warnings():
        # pycocotools' decode trips a harmless numpy 2 "copy keyword" DeprecationWarning.
        warnings.simplefilter("ignore", DeprecationWarning)
        for ann in scene.annotations:
            masks[int(ann["instance_id"])] = mask_utils.decode(ann["segmentation"]).astype(bool)
    return masks


def label_image(masks: dict[int, np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uint16 image: 0 background, k where instance k is visible."""
    labels = np.zeros(shape, np.uint16)
    for instance_id, mask in masks.items():
        labels[mask] = instance_id
    return labels


# --------------------------------------------------------------------------- overlay PNG


def overlay_scale(height: int, width: int) -> int:
    """The integer factor the overlay enlarges a (height, width) scene by."""
    return max(1, math.ceil(OVERLAY_MIN_SIDE_PX / max(height, width)))


def depth_to_grey(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint8: depth normalised over its own finite range, near bright, no return black."""
    finite = np.isfinite(depth_m)
    grey = np.zeros(depth_m.shape, np.uint8)
    if not finite.any():
        return grey
    near, far = float(depth_m[finite].min()), float(depth_m[finite].max())
    lo, hi = DEPTH_GREY_RANGE
    if far - near <= 0:
        grey[finite] = hi
        return grey
    t = (far - depth_m[finite]) / (far - near)
    grey[finite] = np.round(lo + t * (hi - lo)).astype(np.uint8)
    return grey


def _label_anchor(mask: np.ndarray) -> tuple[int, int]:
    """(x, y) for a mask's label: its centroid, or for a concave mask whose centroid falls
    outside it, the pixel farthest inside it."""
    ys, xs = np.nonzero(mask)
    cx, cy = int(round(xs.mean())), int(round(ys.mean()))
    if mask[cy, cx]:
        return cx, cy
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
    y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(x), int(y)


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 in pixels


def _text_box(
    shape: tuple[int, ...], text: str, x: int, y: int, scale: float, centred: bool
) -> tuple[tuple[int, int], Box]:
    """The putText origin of `text` at (x, y) (its centre, or its top-left corner), moved inside
    the image, and the box it covers."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    if centred:
        x, y = x - tw // 2, y + th // 2
    else:
        y += th
    h, w = shape[:2]
    x = min(max(x, TEXT_MARGIN_PX), max(TEXT_MARGIN_PX, w - tw - TEXT_MARGIN_PX))
    y = min(max(y, th + TEXT_MARGIN_PX), h - base - TEXT_MARGIN_PX)
    return (x, y), (x - 1, y - th - 1, x + tw + 1, y + base + 1)


def _overlaps(a: Box, b: Box) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _free_text_box(
    shape: tuple[int, ...], text: str, anchor: tuple[int, int], scale: float, taken: list[Box]
) -> tuple[tuple[int, int], Box]:
    """Where to centre a label near `anchor`: the first of a few line-height steps up or down
    that overlaps no label already placed (in a heap, neighbouring centroids are close)."""
    line = cv2.getTextSize(text, FONT, scale, 1)[0][1] + 3
    first = None
    for step in LABEL_STEPS:
        origin, box = _text_box(
            shape, text, anchor[0], anchor[1] + step * line, scale, centred=True
        )
        first = first or (origin, box)
        if not any(_overlaps(box, other) for other in taken):
            return origin, box
    return first


def _draw_text(image: np.ndarray, text: str, origin: tuple[int, int], scale: float) -> None:
    """White text with a black outline, legible on any colour."""
    x, y = origin
    # The outline is the thin text shifted around, not thick text: OpenCV widens the glyph
    # advance with the thickness, which would smear the outline to the right.
    for dx, dy in OUTLINE_OFFSETS:
        cv2.putText(image, text, (x + dx, y + dy), FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, text, (x, y), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def _fit_line(text: str, width_px: int, scale: float) -> str:
    """`text` cut (with an ellipsis) to fit `width_px`."""
    while (
        len(text) > 4
        and cv2.getTextSize(text, FONT, scale, 1)[0][0] > width_px - 2 * TEXT_MARGIN_PX
    ):
        text = text[:-5] + "..."
    return text


def _enlarge(mask: np.ndarray, factor: int) -> np.ndarray:
    """A bool mask blown up by an integer factor, each pixel a factor x factor block."""
    return np.kron(mask, np.ones((factor, factor), bool))


def render_overlay(scene: SceneData) -> np.ndarray:
    """The overlay as a BGR uint8 image, `overlay_scale` times the scene's size: grey depth,
    each annotated instance blended in its colour and outlined, named "name#id" at its centroid,
    a header line and a "hidden: n" line listing objects without a visible pixel."""
    h, w = scene.depth_m.shape
    s = overlay_scale(h, w)
    grey = depth_to_grey(scene.depth_m)
    image = cv2.cvtColor(
        cv2.resize(grey, (w * s, h * s), interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR
    )
    big_masks = {iid: _enlarge(m, s) for iid, m in instance_masks(scene).items()}
    # Blend every mask first, then draw all outlines and labels, so no fill covers a label.
    for iid, mask in big_masks.items():
        bgr = np.array(distinct_colour(iid)[::-1], np.float32)
        image[mask] = np.round((1 - MASK_ALPHA) * image[mask] + MASK_ALPHA * bgr).astype(np.uint8)
    for iid, mask in big_masks.items():
        contours, _ = cv2.findContours(
            mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(image, contours, -1, distinct_colour(iid)[::-1], 2, cv2.LINE_AA)
    # Small masks choose first: a large one leaves more room to move its label within it.
    taken: list[Box] = []
    for iid in sorted(big_masks, key=lambda k: int(big_masks[k].sum())):
        if big_masks[iid].any():
            text = scene.label(iid)
            origin, box = _free_text_box(
                image.shape, text, _label_anchor(big_masks[iid]), LABEL_FONT_SCALE, taken
            )
            _draw_text(image, text, origin, LABEL_FONT_SCALE)
            taken.append(box)

    finite = scene.depth_m[np.isfinite(scene.depth_m)]
    depth_text = f"depth {finite.min():.3f}-{finite.max():.3f} m" if finite.size else "no depth"
    header = (
        f"scene {scene.index} ({scene.split}): {len(scene.annotations)} of "
        f"{len(scene.objects)} objects visible, {depth_text}"
    )
    hidden = scene.hidden_objects
    footer = f"hidden: {len(hidden)}"
    if hidden:
        footer += " (" + ", ".join(f"{o['name']}#{o['instance_id']}" for o in hidden) + ")"
    for text, y in ((header, 0), (footer, h * s)):
        text = _fit_line(text, w * s, INFO_FONT_SCALE)
        origin, _ = _text_box(image.shape, text, 0, y, INFO_FONT_SCALE, centred=False)
        _draw_text(image, text, origin, INFO_FONT_SCALE)
    return image


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DatagenError(f"PNG encoding failed for {path}")
    path.write_bytes(buf.tobytes())


# --------------------------------------------------------------------------- scene recording


def _objects_run_dir(scene: SceneData) -> Path | None:
    """Where the dataset's objects run should be: <run_root>/objects/<name>, with run_root three
    levels above the dataset folder (<run_root>/datagen/<fingerprint>/dataset); None when the
    dataset names no objects run or sits too high for a run root."""
    name = scene.meta.get("object_set", {}).get("objects_run")
    parents = scene.dataset_dir.resolve().parents
    if not name or len(parents) < 3:
        return None
    return parents[2] / "objects" / str(name)


def _scene_assets(scene: SceneData) -> dict[str, ObjectAsset]:
    """The scene's object assets by name, or {} (with a warning) when the objects run that
    made the dataset is not found."""
    run_dir = _objects_run_dir(scene)
    if run_dir is None or not (run_dir / "objects.json").is_file():
        log.warning(
            "objects run %s not found: logging object centres as points instead of meshes. "
            "Keep the dataset at <run_root>/datagen/<fingerprint>/dataset beside "
            "<run_root>/objects/, or rerun `pipelines run objects` with the dataset's config.",
            run_dir or "(dataset.json names none)",
        )
        return {}
    return {a.name: a for a in load_assets(run_dir)}


def _log_camera(rec: rr.RecordingStream, scene: SceneData, masks: dict[int, np.ndarray]) -> None:
    camera = scene.meta["camera"]
    pose = np.asarray(camera["camera_to_world"], np.float64)
    h, w = scene.depth_m.shape
    rec.log(
        "world/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True
    )
    rec.log(
        "world/camera/image",
        rr.Pinhole(
            image_from_camera=np.asarray(camera["K"], np.float64),
            resolution=[w, h],
            camera_xyz=rr.ViewCoordinates.RDF,  # the dataset's camera frame is OpenCV's
        ),
        static=True,
    )
    # rerun reads 0 as "no depth", the dataset's NaN.
    depth = np.nan_to_num(scene.depth_m, nan=0.0).astype(np.float32)
    rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0), static=True)
    infos = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
    infos += [
        rr.AnnotationInfo(
            id=o["instance_id"],
            label=scene.label(o["instance_id"]),
            color=distinct_colour(o["instance_id"]),
        )
        for o in scene.objects
    ]
    rec.log(
        "world/camera/image/segmentation",
        rr.AnnotationContext(infos),
        rr.SegmentationImage(label_image(masks, (h, w))),
        static=True,
    )
    rgb_file = scene.image.get("rgb_file")
    if rgb_file:
        bgr = cv2.imread(str(scene.dataset_dir / rgb_file), cv2.IMREAD_COLOR)
        if bgr is not None:
            rec.log("world/camera/image/rgb", rr.Image(bgr[:, :, ::-1]), static=True)


def _log_objects(rec: rr.RecordingStream, scene: SceneData, assets: dict[str, ObjectAsset]) -> None:
    """Each object's visual mesh at its settled pose; objects without a matching asset (no
    objects run, or an asset hash that differs) become labelled points at their centres."""
    visible = {a["instance_id"] for a in scene.annotations}
    as_points: list[dict] = []
    for obj in scene.objects:
        asset = assets.get(obj["name"])
        if asset is None or asset.asset_hash != obj.get("asset_hash", asset.asset_hash):
            as_points.append(obj)
            continue
        iid = obj["instance_id"]
        w, x, y, z = obj["quaternion_wxyz"]  # the scene file is w-first, rerun is x-first
        colour = distinct_colour(iid) if iid in visible else HIDDEN_COLOUR_RGB
        rec.log(
            f"world/objects/{iid:03d}_{obj['name']}",
            rr.Transform3D(
                translation=obj["position_m"], quaternion=rr.Quaternion(xyzw=[x, y, z, w])
            ),
            _visual_mesh(asset, colour),
            static=True,
        )
    if assets and as_points:
        log.warning(
            "objects %s have no matching asset in the objects run (name or asset hash differs); "
            "logged as points",
            sorted({o["name"] for o in as_points}),
        )
    if as_points:
        rec.log(
            "world/object_centres",
            rr.Points3D(
                [o["position_m"] for o in as_points],
                labels=[scene.label(o["instance_id"]) for o in as_points],
                colors=[distinct_colour(o["instance_id"]) for o in as_points],
                radii=0.004,  # metres: a dot about the size of a small part
            ),
            static=True,
        )


def _open_recording(application_id: str, recording_id: str, out: Path) -> rr.RecordingStream:
    """A recording that streams to `out` only (never a viewer, never the network)."""
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.save(out)
    return rec


def _close_recording(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()  # writes the file's footer and closes it


def record_scene(scene: SceneData, out_rrd: Path) -> Path:
    """Write a rerun recording of one scene: camera, depth, segmentation and object poses."""
    masks = instance_masks(scene)
    assets = _scene_assets(scene)
    rec = _open_recording(
        "push_to_see_view", f"{scene.meta.get('name', 'dataset')}-scene-{scene.index}", out_rrd
    )
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _log_camera(rec, scene, masks)
        _log_objects(rec, scene, assets)
    finally:
        _close_recording(rec)
    return out_rrd


def view_scene(dataset_dir: Path, scene_index: int, out: Path | None = None) -> list[Path]:
    """Write `out` (default <dataset_dir>/views/scene_<index>.rrd), a rerun recording of the
    scene, and an overlay PNG beside it (same stem, .png). Returns the written paths.

    Raises:
        DatasetError: the scene index is unknown (the message gives the valid range), or the
            dataset folder or one of the scene's files is missing.
        DatagenError: `out` does not end in .rrd.
    """
    dataset_dir = Path(dataset_dir)
    out = Path(out) if out is not None else dataset_dir / "views" / f"scene_{scene_index}.rrd"
    if out.suffix != ".rrd":
        raise DatagenError(f"the recording path {out} must end in .rrd (the PNG goes beside it)")
    scene = load_scene(dataset_dir, scene_index)
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    _write_png(png, render_overlay(scene))
    record_scene(scene, out)
    return [out, png]


# --------------------------------------------------------------------------- object sets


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


def _hull_count_text(n: int) -> str:
    return f"{n} hull" if n == 1 else f"{n} hulls"


def _cell_title(asset: ObjectAsset, extent_m: float) -> str:
    return (
        f"{asset.name}\n{_hull_count_text(len(asset.hulls))}, {_mass_text(asset.mass_kg)}, "
        f"{extent_m * 1000:.0f} mm"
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
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=SHEET_DPI, format="png")
    return out_png


def record_object_set(assets: Sequence[ObjectAsset], out_rrd: Path) -> Path:
    """Write a rerun recording of an object set on a grid: each object's visual mesh (grey)
    with its convex hulls (each its own colour) beside it, and a label below."""
    out_rrd = Path(out_rrd)
    out_rrd.parent.mkdir(parents=True, exist_ok=True)
    radius = max((a.bounding_radius_m for a in assets), default=0.05) or 0.05
    pitch = OBJECT_SPACING_RADII * radius
    _, cols = sheet_grid(len(assets))
    rec = _open_recording("push_to_see_objects", "object-set", out_rrd)
    try:
        rec.log("objects", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for k, asset in enumerate(assets):
            row, col = divmod(k, cols)
            base = f"objects/{k:03d}_{asset.name}"
            # Two pitches per column: the visual mesh on the left, its hulls on the right.
            rec.log(
                base, rr.Transform3D(translation=[2 * col * pitch, -row * pitch, 0.0]), static=True
            )
            rec.log(
                f"{base}/visual",
                _visual_mesh(asset, VISUAL_COLOUR_RGB),
                static=True,
            )
            rec.log(f"{base}/hulls", rr.Transform3D(translation=[pitch, 0.0, 0.0]), static=True)
            for h, (vertices, faces) in enumerate(asset.hulls):
                rec.log(
                    f"{base}/hulls/{h:02d}",
                    rr.Mesh3D(
                        vertex_positions=np.asarray(vertices, np.float32),
                        triangle_indices=np.asarray(faces),
                        vertex_normals=_normals(np.asarray(vertices), np.asarray(faces)),
                        albedo_factor=distinct_colour(h),
                    ),
                    static=True,
                )
            caption = (
                f"{asset.name}: {_hull_count_text(len(asset.hulls))}, {_mass_text(asset.mass_kg)}"
            )
            rec.log(
                f"{base}/label",
                rr.Points3D(
                    [[pitch / 2, -pitch / 2, 0.0]],
                    labels=[caption],
                    radii=radius / 50,
                ),
                static=True,
            )
    finally:
        _close_recording(rec)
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
