"""The scorer ablation table: eval-maskrg runs side by side, from their run folders.

    .venv/bin/python benchmarks/maskrg_ablation.py \\
        --run "cpu recipe=data/runs/eval-maskrg/<run>" --run "crops 256=data/runs/eval-maskrg/<run>" \\
        [--out benchmarks/results/maskrg_ablation_cpu.json]

Each row: what its training changed against the first row's (the train-maskrg run's resolved
`maskrg` config, key by key), training time and images per second (train_log.jsonl), segm AP,
AP75 and recall at IoU 0.85 (overall and for objects more than 80% visible), the M ceiling per
condition, and inference time. Reads what the runs wrote; trains and measures nothing itself.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402

from common.files import write_json_atomic  # noqa: E402
from common.machine import machine  # noqa: E402

MOSTLY_VISIBLE = "[0.8, 1.0]"  # the recall table's top visible-fraction bucket


def _json(path: Path) -> dict:
    return json.loads(path.read_text("utf-8"))


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _training(train_dir: Path) -> dict:
    lines = (train_dir / "train_log.jsonl").read_text("utf-8").splitlines()
    records = [json.loads(line) for line in lines]
    rates = [r["images_per_s"] for r in records if "images_per_s" in r]
    lock = _json(train_dir / "lock.json")
    return {
        "iterations": records[-1]["iteration"] if records else 0,
        "images_per_s_median": sorted(rates)[len(rates) // 2] if rates else None,
        "wall_s": lock.get("duration_s"),
        "fingerprint": lock["fingerprint"],
    }


def row(name: str, eval_dir: Path, runs_root: Path) -> dict:
    metrics = _json(eval_dir / "metrics.json")
    lock = _json(eval_dir / "lock.json")
    train_dir = runs_root / "train-maskrg" / lock["upstream"]["train-maskrg"][:16]
    train_lock = _json(train_dir / "lock.json")
    segm = metrics["coco"]["segm"]["pycocotools"]
    recall = metrics["recall"]
    visible = next((r for r in recall["by_visible_fraction"] if r["key"] == MOSTLY_VISIBLE), None)
    ceiling = metrics.get("m_ceiling") or {}
    return {
        "name": name,
        "eval_run": str(eval_dir),
        "maskrg": _flat(train_lock["config"]["maskrg"]),
        "training": _training(train_dir),
        # The mask cut at the table the evaluation applied (0: not cut; reports before it: 0).
        "foreground_min_height_m": (metrics.get("inference_ms") or {}).get(
            "foreground_min_height_m", 0.0
        ),
        "segm_AP": segm["AP"],
        "segm_AP75": segm["AP75"],
        "recall_at_0.85": recall["overall"]["recall"].get("0.85"),
        "recall_at_0.85_over_80pct_visible": visible["recall"].get("0.85") if visible else None,
        "m_ceiling": [
            {k: c[k] for k in ("name", "mean_M", "min_M", "share_above", "share_above_success")}
            for c in ceiling.get("conditions", [])
        ],
        "inference_ms_mean": (metrics.get("inference_ms") or {}).get("mean"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="append", required=True, metavar="NAME=EVAL_RUN_DIR")
    parser.add_argument("--runs-root", type=Path, default=Path("data/runs"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    for spec in args.run:
        name, _, folder = spec.partition("=")
        rows.append(row(name, Path(folder), args.runs_root))
    base = rows[0]["maskrg"]
    for r in rows:
        r["changes"] = {k: v for k, v in r["maskrg"].items() if base.get(k) != v}
    report = {"benchmark": "maskrg_ablation", "machine": machine(), "rows": rows}
    print(json.dumps([{k: r[k] for k in r if k != "maskrg"} for r in rows], indent=2))
    if args.out:
        write_json_atomic(args.out, report)


if __name__ == "__main__":
    main()
