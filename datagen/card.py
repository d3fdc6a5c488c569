"""The dataset card: `dataset/README.md`, so a dataset handed to a colleague explains itself.

The card is written from the finished run's own files (dataset.json, stats.json, the locks of
the run and of its objects run, the object set's manifest) and says what the dataset is, how it
was made, its counts and statistics, the depth encoding and camera, the COCO conventions, how to
load it and its licence. It describes a run and is not part of it: it is not in the datagen
stage's code fingerprint (a better card never regenerates 12,500 scenes), and `pipelines run`
adds one to a finished dataset that has none.
"""

from __future__ import annotations

import json
from pathlib import Path

from common.files import write_text_atomic
from common.machine import source_commit
from datagen.object_sets import MANIFEST
from datagen.shapes import BUILTIN_SETS
from datagen.writer import DATASET_DIR, SPLITS

CARD = "README.md"
_PARTS = ("depth", "rgb", "scenes", "annotations")  # the dataset's folders, sized in the card


def write_card(
    run_dir: Path, lock: dict, upstream: dict[str, Path], replace: bool = True
) -> Path | None:
    """Write `run_dir`/dataset/README.md (atomically; kept as it is when it exists and not
    `replace`) and return its path. `upstream` holds the run's `objects` run folder. A run
    with no dataset.json has nothing to describe (`pipelines validate` says what is wrong)."""
    dataset_dir = run_dir / DATASET_DIR
    path = dataset_dir / CARD
    if not (dataset_dir / "dataset.json").is_file():
        return None
    if replace or not path.is_file():
        write_text_atomic(path, card_text(dataset_dir, lock, upstream.get("objects")))
    return path


def _read(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0


def _human(n_bytes: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:,.1f} {unit}"
    return f"{n_bytes} B"


def card_text(dataset_dir: Path, lock: dict, objects_dir: Path | None) -> str:
    """The card's Markdown for the dataset in `dataset_dir`, made by the run `lock` describes."""
    meta = _read(dataset_dir / "dataset.json")
    stats = _read(dataset_dir / "stats.json")
    objects_lock = _read(objects_dir / "lock.json") if objects_dir else {}
    cfg = meta["config"]
    counts = meta["counts"]
    sections = [
        _summary(meta, cfg, counts),
        _contents(dataset_dir, counts),
        _how_made(meta, cfg, lock, objects_lock),
        _object_set(meta, objects_lock),
        _statistics(stats),
        _depth_and_camera(meta),
        _coco_conventions(cfg),
        _loading(meta),
        _licence(meta),
    ]
    return "\n\n".join(s.strip("\n") for s in sections) + "\n"


def _summary(meta: dict, cfg: dict, counts: dict) -> str:
    size = cfg["image_size"]
    # Generated paragraphs are one line each: Markdown wraps them, hard breaks around inserted
    # values would not.
    return (
        f"# {meta['name']}: a depth-only instance segmentation dataset of cluttered heaps\n\n"
        f"{counts['scenes']:,} top-view depth images ({size}x{size}) of heaps of "
        f"{cfg['min_objects']}-{cfg['max_objects']} textureless objects of the "
        f"`{cfg['objects']}` set, dropped one by one onto a {cfg['workspace_size_m']:g} m "
        "workspace and settled in MuJoCo, with one COCO instance mask per visible object (one "
        f"category, `object`). Made by push-to-see {meta['toolkit_version']} (`pipelines run "
        f"datagen`); every scene is reproducible from the seed ({meta['seed']}) and its index, "
        "and `scenes/NNNNNN.json` holds the settled poses to re-render it."
    )


def _contents(dataset_dir: Path, counts: dict) -> str:
    rows = [
        f"| {split} | {counts[split]['images']:,} | {counts[split]['annotations']:,} |"
        for split in SPLITS
        if split in counts
    ]
    sizes = [
        f"| `{part}/` | {len(list((dataset_dir / part).iterdir())):,} | "
        f"{_human(_size(dataset_dir / part))} |"
        for part in _PARTS
        if (dataset_dir / part).is_dir()
    ]
    sizes += [
        f"| `{name}` | 1 | {_human(_size(dataset_dir / name))} |"
        for name in ("dataset.json", "stats.json")
    ]
    return "\n".join(
        [
            "## Contents",
            "",
            "| split | images | annotations (visible objects) |",
            "|---|---:|---:|",
            *rows,
            "",
            "| part | files | size |",
            "|---|---:|---:|",
            *sizes,
        ]
    )


def _how_made(meta: dict, cfg: dict, lock: dict, objects_lock: dict) -> str:
    packages = ", ".join(f"{k} {v}" for k, v in sorted(lock.get("packages", {}).items()))
    settings = "\n".join(f"| `datagen.{k}` | `{json.dumps(v)}` |" for k, v in sorted(cfg.items()))
    decomposition = objects_lock.get("config", {}).get("objects", {})
    coacd = ", ".join(f"{k} {v}" for k, v in decomposition.items() if k not in ("workers",))
    resumed = max(0, int(lock.get("attempts", 1)) - 1)
    return f"""## How it was made

- Command: `pipelines run datagen` with the settings below and seed {meta["seed"]} (a preset \
and `--set` overrides resolve to exactly these).
- Run: started {lock.get("started_at", "?")}, finished {lock.get("ended_at", "?")}, \
{float(lock.get("duration_s", 0.0)) / 3600:.2f} h in the stage, resumed {resumed} time(s).
- Code: push-to-see {meta["toolkit_version"]}; this card was written at commit \
`{source_commit()}`. The run's own code is pinned by its fingerprint \
(`{lock.get("fingerprint", "?")[:16]}`; `lock.json` holds the sha256 of every module it ran): \
any checkout with the same fingerprint makes the same bytes.
- Packages: {packages or "not recorded"}.
- Decomposition of the objects (coacd, the `objects` stage): {coacd or "not recorded"}.

| setting | value |
|---|---|
{settings}"""


def _object_set(meta: dict, objects_lock: dict) -> str:
    obj_set = meta["object_set"]
    name = obj_set["name"]
    rows = "\n".join(
        f"| {o['name']} | `{o['asset_hash'][:16]}` | {o['mass_kg'] * 1000:.1f} |"
        for o in obj_set["objects"]
    )
    return f"""## Object set

`{name}`: {_origin(name, objects_lock)}. {len(obj_set["objects"])} object types; an asset \
hash covers the visual mesh, the convex decomposition and the physical properties, so two \
datasets with the same hashes were made of the same objects.

| object | asset hash | mass (g) |
|---|---|---:|
{rows}"""


def _origin(name: str, objects_lock: dict) -> str:
    if name in BUILTIN_SETS:
        return "built in, generated procedurally by the toolkit (no third-party meshes)"
    root = objects_lock.get("config", {}).get("objects", {}).get("objects_root")
    manifest = _read(Path(root) / name / MANIFEST) if root else {}
    if "imported_from" in manifest:
        return f"imported with `pipelines objects import` from `{manifest['imported_from']}`"
    if "frozen_from" in manifest:
        return f"frozen meshes of the `{manifest['frozen_from']}` set"
    return f"a user set in `{root}/{name}`" if root else "a user set"


def _statistics(stats: dict) -> str:
    per_scene = stats.get("objects_per_scene", {})
    visible = stats.get("visible_objects_per_scene", {})
    hist = stats.get("visible_fraction_histogram", {})
    edges, counts = hist.get("edges", []), hist.get("counts", [])
    total = max(1, sum(counts))
    bins = "\n".join(
        f"| {lo:.1f}-{hi:.1f} | {c:,} | {100 * c / total:.1f} % |"
        for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True)
    )
    rejected = stats.get("rejected_attempts", {})
    reasons = ", ".join(f"{k} {v:,}" for k, v in sorted(rejected.get("by_reason", {}).items()))
    penetration = stats.get("max_penetration_m", {})
    return f"""## Statistics

- Objects per scene: min {per_scene.get("min")}, mean {per_scene.get("mean", 0):.2f}, max \
{per_scene.get("max")}; visible per scene: mean {visible.get("mean", 0):.2f}; objects hidden \
under others (in the scene files, with no annotation): {stats.get("hidden_objects", 0):,}.
- Rejected heaps, redrawn from the next attempt's seed: {rejected.get("total", 0):,} \
({reasons or "none"}).
- Deepest interpenetration in a kept heap: {1000 * penetration.get("max", 0):.2f} mm (mean of \
the per-scene maxima {1000 * penetration.get("mean", 0):.2f} mm).
- Per-scene figures are in `stats.json`.

Visible fraction (visible pixels / pixels of the object rendered alone in its pose):

| visible fraction | objects | share |
|---|---:|---:|
{bins}"""


def _depth_and_camera(meta: dict) -> str:
    cam = meta["camera"]
    k = cam["K"]
    return f"""## Depth and camera

- `depth/NNNNNN.png`: {meta["depth_encoding"]}; depth_scale_m = {meta["depth_scale_m"]:g}.
- Camera: {cam["width"]}x{cam["height"]} pixels, vertical field of view \
{cam["fov_deg"]:g} degrees, {cam["height_m"]:g} m above the table, looking straight down; \
{cam["convention"]}: fx = fy = {k[0][0]:.3f}, cx = {k[0][2]:g}, cy = {k[1][2]:g}.
- camera_to_world (world: table top at z = 0, z up): `{json.dumps(cam["camera_to_world"])}`.
- No colour, no texture: the images are depth only (an `rgb/` folder exists only when the run
  set `datagen.write_rgb`)."""


def _coco_conventions(cfg: dict) -> str:
    split = "/".join(f"{100 * f:g}" for f in cfg["split_fractions"])
    return f"""## COCO conventions

- `annotations/{{train,val,test}}.json` are standard COCO instance files: one category (id 1,
  `object`, category-agnostic), `iscrowd` 0, scenes split {split} (train/val/test) by a draw
  from the seed.
- `segmentation` is a compressed RLE of the object's **visible** pixels (pycocotools'
  encoding); `bbox` is `[x, y, width, height]` of that mask in pixels; `area` is its pixel
  count. An object with no visible pixel gets no annotation.
- Extra fields: on an annotation `object_name` (the object type), `instance_id` (its id in the
  scene file) and `visible_fraction`; on an image `scene_index`, `depth_file` and `scene_file`.
  `file_name` is the depth PNG, relative to this folder."""


def _loading(meta: dict) -> str:
    scale = meta["depth_scale_m"]
    return f"""## Loading

With pycocotools, from this folder:

```python
import cv2
from pycocotools.coco import COCO

coco = COCO("annotations/val.json")
image = coco.loadImgs(coco.getImgIds()[0])[0]
depth_m = cv2.imread(image["file_name"], cv2.IMREAD_UNCHANGED) * {scale:g}  # 0 = no return
anns = coco.loadAnns(coco.getAnnIds(imgIds=image["id"]))
masks = [coco.annToMask(a) for a in anns]  # (H, W) uint8 each, visible pixels only
```

With torchvision (its `CocoDetection` opens images as RGB, which would destroy 16-bit depth:
read the PNG yourself):

```python
import cv2
import torch
from torchvision.datasets import CocoDetection


class DepthCoco(CocoDetection):
    def _load_image(self, image_id):
        path = self.coco.loadImgs(image_id)[0]["file_name"]
        depth = cv2.imread(f"{{self.root}}/{{path}}", cv2.IMREAD_UNCHANGED)
        return torch.from_numpy(depth.astype("float32") * {scale:g})[None]  # (1, H, W) metres


dataset = DepthCoco(root=".", annFile="annotations/val.json")
depth, targets = dataset[0]  # targets: the image's COCO annotations
```

The toolkit's own loader (`maskrg.data`) adds the Mask R-CNN targets, the input encoding and
the augmentations: `pipelines run train-maskrg` trains on this folder."""


def _licence(meta: dict) -> str:
    name = meta["object_set"]["name"]
    if name in BUILTIN_SETS:
        terms = (
            "The objects are generated by the toolkit's code, so the data holds no third-party "
            "content; it is offered under CC BY 4.0 (credit the dataset and push-to-see)."
        )
    else:
        terms = (
            "The renders derive from the object meshes of the set above: their licence governs "
            "what may be redistributed. The toolkit adds no terms of its own (CC BY 4.0 where "
            "the meshes allow it)."
        )
    return f"## Licence\n\n{terms} The toolkit itself is MIT-licensed."


__all__ = ["CARD", "card_text", "write_card"]
