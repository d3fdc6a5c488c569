"""The M ceiling of each Table I cell for one or more scorers, without running any episode.

    .venv/bin/python benchmarks/cell_ceilings.py --checkpoint RUN/checkpoints/best.pt
        [--preset cpu] [--set KEY=VALUE] [--work DIR] [--out benchmarks/results/cell_ceilings.json]

What eval-pushdqn prints under each cell (pushdqn.eval_ceiling): the cell's benchmark heaps laid
out apart with the benchmark's camera and physics, scored by the scorer at the cell's thresholds
and with the benchmark's proposals. The layouts are made once under --work (default
data/eval/cell_ceilings), in a folder named after the camera size and everything else they
depend on (pushdqn.eval_ceiling.layouts_key), and reused by any scorer and any later call that
matches. Nothing is asserted; the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import dataclasses
import json
import logging
import time

import datagen  # noqa: F401  (GL backend before mujoco)
from common.files import write_json_atomic
from common.machine import machine
from pipelines import config as config_mod
from pipelines import runner
from pipelines.stages import STAGES, frozen_objects_config
from pushdqn.eval_ceiling import measure_cell_ceilings
from pushdqn.eval_plan import heap_object_sets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, nargs="+", required=True)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--work", type=Path, default=Path("data/eval/cell_ceilings"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("cell_ceilings")

    cfg = config_mod.load_config(args.preset, overrides=args.set)
    objects_dirs = {}
    for name in heap_object_sets(cfg.pushdqn_eval):  # the frozen meshes, as eval-pushdqn's
        objects_cfg = frozen_objects_config(cfg, name)
        result = runner.run_stage(STAGES, objects_cfg, "objects", echo=lambda _: None)
        objects_dirs[name] = result[-1].run_dir
    report = {
        "benchmark": "cell_ceilings",
        "machine": machine(),
        "preset": args.preset,
        "overrides": args.set,
        "cells": list(cfg.pushdqn_eval.cells),
        "scorer_proposals": cfg.pushdqn_eval.scorer_proposals,
        "scorer_mask_rule": dataclasses.asdict(cfg.pushdqn_eval.scorer_mask_rule),
        "scorers": {},
    }
    for checkpoint in args.checkpoint:
        t0 = time.perf_counter()
        ceilings = measure_cell_ceilings(cfg, objects_dirs, checkpoint, args.work, log)
        report["scorers"][str(checkpoint)] = {
            "wall_s": round(time.perf_counter() - t0, 1),
            "cells": ceilings,
        }
        if args.out:
            write_json_atomic(args.out, report)
    short = {
        ck: {
            cell: {k: c[k] for k in ("mean_M", "min_M", "share_above", "share_above_success")}
            for cell, c in s["cells"].items()
        }
        for ck, s in report["scorers"].items()
    }
    print(json.dumps(short, indent=1))


if __name__ == "__main__":
    main()
