"""Looking at one dataset scene: an overlay PNG and a rerun recording (`view_scene`).

The overlay shows the depth in grey, each visible instance coloured, outlined and named; the
recording holds the camera, depth, instance labels and the objects at their settled poses.
The scene is read with the dataset's own codecs: `datagen.writer.decode_depth` (NaN where the
camera had no return) and `datagen.coco.decode_mask`.

Everything is written to files: no viewer is spawned and nothing goes over the network, so the
functions work on a headless machine. Open a recording with `rerun FILE.rrd`.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from datagen.coco import decode_mask
from datagen.drawing import close_recording, distinct_colour, open_recording, rerun_mesh, write_png
from datagen.errors import DatagenError, DatasetError
from datagen.objects import ObjectAsset, load_assets
from datagen.writer import SPLITS, decode_depth, scene_stem

log = logging.getLogger("datagen.scene_view")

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
    scene_file = image.get("scene_file", f"scenes/{scene_stem(scene_index)}.json")
    scene = _read_json(dataset_dir / scene_file, f"scene {scene_index}")
    depth_path = dataset_dir / image["file_name"]  # a COCO image's file is its depth PNG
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
    return {int(a["instance_id"]): decode_mask(a["segmentation"]) for a in scene.annotations}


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
            rerun_mesh(asset.visual_vertices, asset.visual_faces, colour),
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


def record_scene(scene: SceneData, out_rrd: Path) -> Path:
    """Write a rerun recording of one scene: camera, depth, segmentation and object poses."""
    masks = instance_masks(scene)
    assets = _scene_assets(scene)
    rec = open_recording(
        "push_to_see_view", f"{scene.meta.get('name', 'dataset')}-scene-{scene.index}", out_rrd
    )
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _log_camera(rec, scene, masks)
        _log_objects(rec, scene, assets)
    finally:
        close_recording(rec)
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
    write_png(png, render_overlay(scene))
    record_scene(scene, out)
    return [out, png]
