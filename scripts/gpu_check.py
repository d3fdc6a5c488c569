"""The prepared GPU check: datagen with EGL, a few hundred iterations of the paper's Mask-RG, an
evaluation, and one JSON with what was measured. Meant to finish within 10 minutes on one GPU.

    python scripts/gpu_check.py [--out gpu_check.json] [--scenes 400] [--epochs 5]
    python scripts/gpu_check.py --tiny        # the same steps at smoke size, on any machine

`scripts/gpu_check.sh` installs from the lock first (or from a wheel folder on a machine with no
index) and then runs this. Every step is the ordinary `pipelines run` command on the `paper`
preset with a smaller dataset, in a fresh run root (nothing shared with other runs): datagen's
scenes/hour with every core and EGL, train-maskrg's images/s and loss decrease (R50-FPN at
1024^2, batch 5, bf16 where the GPU has it), eval-maskrg's segm AP and inference time. Figures
are reported as measured; a step that fails is recorded with its error and the later steps that
need it are skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common.files import write_json_atomic
from common.machine import machine

ROOT = Path(__file__).resolve().parents[1]


def _gpu() -> dict:
    try:
        import torch
    except ImportError:
        return {"available": False, "reason": "torch is not installed"}
    if not torch.cuda.is_available():
        return {"available": False, "torch": torch.__version__}
    props = torch.cuda.get_device_properties(0)
    return {
        "available": True,
        "name": props.name,
        "memory_gib": round(props.total_memory / 2**30, 1),
        "bf16": torch.cuda.is_bf16_supported(),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
    }


def _step(name: str, args: list[str], log_dir: Path, timeout_s: float) -> dict:
    """One `pipelines` command; its wall time, return code and log file."""
    log = log_dir / f"{name}.log"
    t0 = time.perf_counter()
    with open(log, "wb") as out:
        # Its own process group: a step past its limit is stopped with its pool workers.
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipelines.cli", *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            start_new_session=True,
        )
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            rc = "timeout"
    result = {"wall_s": round(time.perf_counter() - t0, 1), "returncode": rc, "log": str(log)}
    if rc != 0:
        result["log_tail"] = log.read_text(errors="replace")[-2000:]
    return result


def _run_dir(sets: list[str], stage: str) -> Path:
    from pipelines import config as config_mod
    from pipelines import runner
    from pipelines.stages import STAGES

    return runner.plan_stage(STAGES, config_mod.load_config("paper", overrides=sets), stage)[
        -1
    ].run_dir


def datagen_figures(run_dir: Path) -> dict:
    timings = sorted(run_dir.glob("timings_*.json"))
    t = json.loads(timings[-1].read_text()) if timings else {}
    scenes = max(1.0, float(t.get("scenes_made", 0)))
    return {
        "scenes": t.get("scenes_made"),
        "workers": t.get("workers"),
        "scenes_per_hour": t.get("scenes_per_hour"),
        "physics_s_per_scene": round(t.get("physics_s", 0.0) / scenes, 4),
        "render_s_per_scene": round(t.get("render_s", 0.0) / scenes, 4),
    }


def training_figures(run_dir: Path) -> dict:
    records = [json.loads(line) for line in (run_dir / "train_log.jsonl").read_text().splitlines()]
    rates = sorted(r["images_per_s"] for r in records if "images_per_s" in r)
    window = max(1, min(50, len(records) // 4))
    first = sum(r["loss"] for r in records[:window]) / window
    last = sum(r["loss"] for r in records[-window:]) / window
    lock = json.loads((run_dir / "lock.json").read_text())
    return {
        "iterations": len(records),
        "images_per_s_median": rates[len(rates) // 2] if rates else None,
        f"loss_first_{window}": round(first, 4),
        f"loss_last_{window}": round(last, 4),
        "loss_decrease": round(first - last, 4),
        "duration_s": lock.get("duration_s"),
    }


def eval_figures(run_dir: Path) -> dict:
    metrics = json.loads((run_dir / "metrics.json").read_text())
    segm = metrics["coco"]["segm"]["pycocotools"]
    inference = metrics["inference_ms"]
    return {
        "segm_AP": segm["AP"],
        "segm_AP50": segm["AP50"],
        "inference_ms_mean": inference["mean"],
        "inference_device": inference["device"],
        "inference_precision": inference["precision"],
        "n_images": metrics["n_images"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "gpu_check.json")
    parser.add_argument("--scenes", type=int, default=None, help="dataset size (400; 80 %% train)")
    parser.add_argument(
        "--epochs", type=int, default=None, help="5: 400 scenes make 320 iterations"
    )
    parser.add_argument("--tiny", action="store_true", help="smoke-sized: checks the script")
    parser.add_argument("--run-root", type=Path, default=None, help="default: a temporary folder")
    args = parser.parse_args()

    scenes = args.scenes or (40 if args.tiny else 400)
    epochs = args.epochs or (2 if args.tiny else 5)
    started = time.perf_counter()
    root = args.run_root or Path(tempfile.mkdtemp(prefix="gpu_check_"))
    log_dir = root / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    sets = [
        f"run_root={root / 'runs'}",
        f"cache_root={root / 'cache'}",
        f"datagen.scenes={scenes}",
        "datagen.workers=0",  # every core
        f"maskrg.epochs={epochs}",
        f"maskrg.val_every_epochs={epochs}",
        "maskrg.val_max_images=20",
        "layouts.count=4",
        "maskrg_eval.overlays=1",
    ]
    if args.tiny:  # the chain's steps at the smoke preset's scale, to check the script itself
        sets += [
            "objects.coacd_threshold=0.1",
            "objects.max_convex_hulls=8",
            "objects.preprocess_resolution=30",
            "objects.sample_resolution=1000",
            "datagen.image_size=128",
            "datagen.shard_size=5",
            "maskrg.batch_size=2",
            "maskrg.warmup_iters=2",
            "maskrg.model.backbone=resnet18_fpn",
            "maskrg.model.norm=group",
            "maskrg.model.rpn_pre_nms_top_n_train=100",
            "maskrg.model.rpn_post_nms_top_n_train=100",
            "maskrg.model.rpn_pre_nms_top_n_test=100",
            "maskrg.model.rpn_post_nms_top_n_test=100",
            "maskrg.model.box_batch_size_per_image=64",
        ]
    set_args = [a for s in sets for a in ("--set", s)]
    report: dict = {
        "benchmark": "gpu_check",
        "machine": machine(),
        "gpu": _gpu(),
        "egl": os.environ.get("MUJOCO_GL"),
        "overrides": sets,
        "steps": {},
    }
    # (step, stage, time limit in s, what to read from its run): about 10 minutes at most.
    plan = [
        ("objects", "objects", 120, lambda _: {}),  # coacd on every core
        ("datagen", "datagen", 150, datagen_figures),
        ("train", "train-maskrg", 240, training_figures),
        ("eval", "eval-maskrg", 90, eval_figures),
    ]
    for name, stage, timeout_s, figures in plan:
        limit_s = timeout_s * (20 if args.tiny else 1)  # --tiny runs on slow CPUs
        step = _step(name, ["run", stage, "--preset", "paper", *set_args], log_dir, limit_s)
        if step["returncode"] == 0:
            step |= figures(_run_dir(sets, stage))
        report["steps"][name] = step
        write_json_atomic(args.out, report)  # what is measured so far survives a later failure
        if step["returncode"] != 0:
            break
    report["total_wall_s"] = round(time.perf_counter() - started, 1)
    report["ok"] = all(s["returncode"] == 0 for s in report["steps"].values()) and len(
        report["steps"]
    ) == len(plan)
    write_json_atomic(args.out, report)
    print(json.dumps(report, indent=1))
    sys.exit(0 if report["ok"] else 1)


if __name__ == "__main__":
    main()
