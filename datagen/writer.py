"""The dataset on disk (design section 4): per-scene files, per-shard COCO, the final merge,
and validation.

    dataset/
      dataset.json          name, seed, config, object set, camera, depth_scale, counts
      depth/000000.png      uint16 depth, depth_scale metres per unit, 0 = no return
      rgb/000000.png        optional
      scenes/000000.json    objects, asset hashes, settled poses (enough to re-render)
      annotations/{train,val,test}.json
      stats.json            objects per scene, visible fractions, rejected attempts and why
    shards/shard_00000.json per-shard COCO + stats; its existence marks the shard finished

Every file is written to a temporary name and renamed, so a killed run leaves whole files only.
Nothing here records wall-clock times: a resumed run ends byte-identical to an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from common.files import write_bytes_atomic
from datagen import coco
from datagen.config import DatagenConfig
from datagen.errors import DatasetError
from datagen.render import Frame

SPLITS = ("train", "val", "test")
DATASET_DIR = "dataset"  # inside a datagen run folder, beside shards/
SPLIT_STREAM = (
    2**32 - 1
)  # SeedSequence([seed, SPLIT_STREAM]) draws the split; scenes use [seed, i, a]
VISIBLE_HISTOGRAM_BINS = 10
UINT16_MAX = 65535


@dataclass
class SceneRecord:
    index: int
    seed: list[int]  # [seed, index, attempt]
    objects: list[dict]  # instance_id, name, body, asset_hash, position_m, quaternion_wxyz, ...
    rejected_attempts: list[dict] = field(default_factory=list)
    physics_steps: int = 0
    max_penetration_m: float = 0.0


@dataclass(frozen=True)
class Shard:
    index: int
    scene_indices: tuple[int, ...]


def plan_shards(n_scenes: int, shard_size: int) -> list[Shard]:
    return [
        Shard(k, tuple(range(start, min(start + shard_size, n_scenes))))
        for k, start in enumerate(range(0, n_scenes, shard_size))
    ]


def shard_path(work_dir: Path, shard: Shard) -> Path:
    return Path(work_dir) / "shards" / f"shard_{shard.index:05d}.json"


def scene_stem(index: int) -> str:
    return f"{index:06d}"


def _write_png_atomic(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DatasetError(f"PNG encoding failed for {path}")
    write_bytes_atomic(path, buf.tobytes())


def encode_depth(depth_m: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Metres -> uint16 units of depth_scale_m; 0 marks no return (non-finite or out of range)."""
    units = np.round(depth_m.astype(np.float64) / depth_scale_m)
    valid = np.isfinite(units) & (units > 0) & (units <= UINT16_MAX)
    return np.where(valid, units, 0).astype(np.uint16)


def decode_depth(png: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """uint16 units -> float32 metres; 0 (no return) becomes NaN.

    The toolkit's one convention for missing depth in metres is NaN: what the renderer gives and
    what this returns (the viewers read depth through here). Only the network's input differs:
    maskrg.data.load_depth_m keeps the PNG's 0 (maskrg knows no datagen), and the depth
    normalisation maps it to the far plane, like any return beyond depth_far_m."""
    depth = png.astype(np.float32) * np.float32(depth_scale_m)
    depth[png == 0] = np.nan
    return depth


def write_scene(
    dataset_dir: Path,
    record: SceneRecord,
    frame: Frame,
    annotations: Sequence[coco.InstanceAnnotation],
    cfg: DatagenConfig,
) -> tuple[dict, list[dict]]:
    """Write a scene's depth (and RGB) PNG and scene JSON. Returns its COCO image entry and
    annotation entries, numbered within the scene (ids are assigned at the merge)."""
    stem = scene_stem(record.index)
    depth_file = f"depth/{stem}.png"
    _write_png_atomic(dataset_dir / depth_file, encode_depth(frame.depth_m, cfg.depth_scale_m))
    extra: dict = {
        "scene_index": record.index,
        "depth_file": depth_file,
        "scene_file": f"scenes/{stem}.json",
    }
    if frame.rgb is not None:
        extra["rgb_file"] = f"rgb/{stem}.png"
        _write_png_atomic(
            dataset_dir / extra["rgb_file"], cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
        )
    visible = {a.instance_id: a for a in annotations}
    objects = []
    for obj in record.objects:
        ann = visible.get(obj["instance_id"])
        objects.append(
            {
                **obj,
                "visible_pixels": ann.area if ann else 0,
                "visible_fraction": _visible_fraction(ann),
            }
        )
    scene = {
        "index": record.index,
        "seed": record.seed,
        "n_objects": len(objects),
        "objects": objects,
        "rejected_attempts": record.rejected_attempts,
        "physics_steps": record.physics_steps,
        "max_penetration_m": record.max_penetration_m,
        "depth_file": depth_file,
    }
    coco.write_json_atomic(dataset_dir / extra["scene_file"], scene)
    h, w = frame.depth_m.shape
    image = coco.image_entry(1, depth_file, h, w, **extra)
    anns = []
    for k, ann in enumerate(annotations):
        # The silhouette estimate of the unoccluded area can fall a hair below the rendered area.
        ann = dataclasses.replace(ann, visible_fraction=_visible_fraction(ann) or float("nan"))
        anns.append(coco.annotation_entry(ann, k + 1, 1))
    return image, anns


def _visible_fraction(ann: coco.InstanceAnnotation | None) -> float:
    if ann is None:
        return 0.0
    vf = ann.visible_fraction
    return float(min(1.0, vf)) if np.isfinite(vf) else 0.0


def scene_stats(record: SceneRecord, annotations: Sequence[coco.InstanceAnnotation]) -> dict:
    return {
        "index": record.index,
        "n_objects": len(record.objects),
        "n_visible": len(annotations),
        "visible_fractions": [_visible_fraction(a) for a in annotations],
        "rejected": [r["reason"] for r in record.rejected_attempts],
        "max_penetration_m": record.max_penetration_m,
    }


def write_shard(
    work_dir: Path, shard: Shard, scenes: Sequence[tuple[dict, list[dict]]], stats: list[dict]
) -> dict:
    """Write a shard's COCO and stats. `scenes` holds each scene's (image entry, annotation
    entries) with scene-local ids; here they become shard-local (images 1..n, annotations
    1..m). Written last, the file marks the shard as finished."""
    images, annotations = [], []
    for image, scene_anns in scenes:
        images.append({**image, "id": len(images) + 1})
        for ann in scene_anns:
            annotations.append({**ann, "id": len(annotations) + 1, "image_id": len(images)})
    shard_doc = {
        "shard": shard.index,
        "scenes": list(shard.scene_indices),
        "coco": coco.build_coco(images, annotations),
        "stats": stats,
    }
    path = shard_path(work_dir, shard)
    path.parent.mkdir(parents=True, exist_ok=True)
    coco.write_json_atomic(path, shard_doc)
    return shard_doc


def read_shard(work_dir: Path, shard: Shard) -> dict | None:
    """The shard file, or None when the shard has not finished."""
    path = shard_path(work_dir, shard)
    if not path.is_file():
        return None
    doc = json.loads(path.read_text("utf-8"))
    if doc.get("scenes") != list(shard.scene_indices):
        raise DatasetError(
            f"{path} holds scenes {doc.get('scenes')[:3]}..., not shard {shard.index}'s; the run "
            "folder was changed by hand. Rerun with --force."
        )
    return doc


def split_of_scenes(n_scenes: int, seed: int, fractions: Sequence[float]) -> list[str]:
    """A deterministic split name per scene: a seeded permutation cut by the fractions."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, SPLIT_STREAM]))
    order = rng.permutation(n_scenes)
    n_train = int(round(fractions[0] * n_scenes))
    n_val = int(round(fractions[1] * n_scenes))
    names = ["test"] * n_scenes
    for rank, scene in enumerate(order):
        names[scene] = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
    return names


def finalize_dataset(
    dataset_dir: Path, work_dir: Path, shards: Sequence[Shard], seed: int, metadata: dict
) -> dict:
    """Merge the shard files once into the split annotation files, stats.json and dataset.json.
    Returns dataset.json's content."""
    docs = [read_shard(work_dir, shard) for shard in shards]
    missing = [s.index for s, d in zip(shards, docs, strict=True) if d is None]
    if missing:
        raise DatasetError(
            f"shards {missing[:5]} are unfinished; run the stage again to finish them"
        )
    n_scenes = sum(len(s.scene_indices) for s in shards)
    split = split_of_scenes(n_scenes, seed, metadata["config"]["split_fractions"])
    # Re-cut each shard's COCO into one part per split, keeping scene order.
    parts: dict[str, list[dict]] = {name: [] for name in SPLITS}
    for doc in docs:
        by_split: dict[str, tuple[list, list]] = {name: ([], []) for name in SPLITS}
        anns_of = {}
        for ann in doc["coco"]["annotations"]:
            anns_of.setdefault(ann["image_id"], []).append(ann)
        for image in doc["coco"]["images"]:
            imgs, anns = by_split[split[image["scene_index"]]]
            imgs.append(image)
            anns.extend(anns_of.get(image["id"], []))
        for name, (imgs, anns) in by_split.items():
            if imgs:
                parts[name].append(coco.build_coco(imgs, anns))
    counts = {}
    (dataset_dir / "annotations").mkdir(parents=True, exist_ok=True)
    for name in SPLITS:
        merged = coco.merge_coco(
            parts[name], info={"description": f"{metadata['name']} {name}", "split": name}
        )
        coco.write_json_atomic(dataset_dir / "annotations" / f"{name}.json", merged)
        counts[name] = {"images": len(merged["images"]), "annotations": len(merged["annotations"])}

    stats = [row for doc in docs for row in doc["stats"]]
    coco.write_json_atomic(dataset_dir / "stats.json", summarise_stats(stats))
    dataset = {**metadata, "counts": {"scenes": n_scenes, **counts}}
    coco.write_json_atomic(dataset_dir / "dataset.json", dataset)
    return dataset


def summarise_stats(rows: Sequence[dict]) -> dict:
    n_objects = [r["n_objects"] for r in rows]
    n_visible = [r["n_visible"] for r in rows]
    fractions = np.array([f for r in rows for f in r["visible_fractions"]], np.float64)
    hist, edges = np.histogram(fractions, bins=VISIBLE_HISTOGRAM_BINS, range=(0.0, 1.0))
    reasons: dict[str, int] = {}
    for r in rows:
        for reason in r["rejected"]:
            reasons[reason] = reasons.get(reason, 0) + 1
    pen = [r["max_penetration_m"] for r in rows]
    return {
        "scenes": len(rows),
        "objects_per_scene": {
            "min": min(n_objects),
            "max": max(n_objects),
            "mean": float(np.mean(n_objects)),
            "histogram": {str(k): n_objects.count(k) for k in sorted(set(n_objects))},
        },
        "visible_objects_per_scene": {
            "min": min(n_visible),
            "max": max(n_visible),
            "mean": float(np.mean(n_visible)),
        },
        "hidden_objects": int(sum(n_objects) - sum(n_visible)),
        "visible_fraction_histogram": {
            "edges": [float(e) for e in edges],
            "counts": [int(c) for c in hist],
        },
        "rejected_attempts": {
            "total": int(sum(reasons.values())),
            "by_reason": dict(sorted(reasons.items())),
        },
        "max_penetration_m": {"max": float(max(pen)), "mean": float(np.mean(pen))},
        "per_scene": list(rows),
    }


# --------------------------------------------------------------------------- validation


@dataclass
class DatasetReport:
    dataset_dir: Path
    problems: list[str] = field(default_factory=list)
    counts: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        head = f"{self.dataset_dir}: " + ", ".join(
            f"{name} {c['images']} images / {c['annotations']} annotations"
            for name, c in self.counts.items()
        )
        if self.ok:
            return (
                head
                + "\nvalid: every COCO rule holds, every RLE decodes to its area and bbox, every file exists"
            )
        return head + f"\nINVALID ({len(self.problems)} problems):\n  " + "\n  ".join(self.problems)


def validate_dataset(dataset_dir: Path) -> DatasetReport:
    """Check a dataset folder: every split file against the COCO rules (RLE areas and boxes
    included), that every depth, RGB and scene file exists, and that the split counts add up to
    dataset.json's scene count."""
    dataset_dir = Path(dataset_dir)
    report = DatasetReport(dataset_dir)
    meta_path = dataset_dir / "dataset.json"
    if not meta_path.is_file():
        raise DatasetError(
            f"{dataset_dir} is not a dataset (no dataset.json); pass the dataset folder of a datagen "
            "run (data/runs/datagen/<fingerprint>/dataset), or finish the run with `pipelines run datagen`."
        )
    meta = json.loads(meta_path.read_text("utf-8"))
    scene_indices: list[int] = []
    for name in SPLITS:
        path = dataset_dir / "annotations" / f"{name}.json"
        if not path.is_file():
            report.problems.append(f"{path}: missing split file")
            continue
        doc = json.loads(path.read_text("utf-8"))
        result = coco.validate_coco(doc, image_root=dataset_dir)
        report.problems.extend(f"{name}.json: {p}" for p in result.problems)
        report.counts[name] = {"images": result.n_images, "annotations": result.n_annotations}
        for image in doc.get("images", []):
            scene_indices.append(image.get("scene_index"))
            for key in ("scene_file", "rgb_file"):
                if key in image and not (dataset_dir / image[key]).is_file():
                    report.problems.append(
                        f"{name}.json: image {image['id']}: {key} {image[key]} is missing"
                    )
    expected = meta.get("counts", {}).get("scenes")
    if sorted(scene_indices) != list(range(len(scene_indices))) or len(scene_indices) != expected:
        report.problems.append(
            f"split files hold {len(scene_indices)} scenes (indices unique and consecutive: "
            f"{sorted(scene_indices) == list(range(len(scene_indices)))}), dataset.json says {expected}"
        )
    return report
