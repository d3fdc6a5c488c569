"""Short Push-DQN runs that compare training settings (reward scale, change threshold, replay,
target network, learning rate) against the preset's own, before a long run is spent on one.

    .venv/bin/python benchmarks/pushdqn_variants.py --preset cpu --iterations 1500 \\
        --variant eq2 \\
        --variant scale20 pushdqn.reward_scale=20 \\
        --variant target pushdqn.target_network=true \\
        [--dry-run] [--out benchmarks/results/pushdqn_variants_cpu.json]

Each variant is the preset plus its `--set` values, trained for `--iterations` by the
train-pushdqn stage into its own run folder (so an interrupted comparison resumes, and a variant
already trained is reused). A run that went further (the preset's own long run is the first
variant here: `pushdqn.iterations` is not in the fingerprint) is read up to `--iterations`,
which is what a run of that length logged. The variants share the seed, hence the heaps.

For each variant, from its logs (`pushdqn.learning.short_run_digest`; nothing in it depends on
the reward's scale): greedy pushes that changed the scene and their mean dM, greedy pushes that
changed nothing, successes, and the gain of M per episode over the second half; and the first
variant's figures subtracted, with the standard error of the difference. Runs one variant after
another: each is a training run, so nothing else should share the machine. Nothing is asserted;
the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import datagen  # noqa: E402, F401  (GL backend before mujoco)
from common.files import write_json_atomic  # noqa: E402
from common.machine import machine  # noqa: E402
from common.runlog import read_jsonl  # noqa: E402
from pipelines import config as config_mod  # noqa: E402
from pipelines import runner  # noqa: E402
from pipelines.stages import STAGES  # noqa: E402
from pushdqn.learning import digest_difference, short_run_digest  # noqa: E402
from pushdqn.train import EPISODES_LOG, ITERATIONS_LOG  # noqa: E402

STAGE = "train-pushdqn"


def parse_variants(raw: list[list[str]]) -> list[tuple[str, list[str]]]:
    variants = [(v[0], v[1:]) for v in raw]
    names = [name for name, _ in variants]
    if len(set(names)) != len(names):
        raise SystemExit(f"variant names must differ, got {names}")
    for name, sets in variants:
        if "=" in name:
            raise SystemExit(f"--variant takes a name first, then KEY=VALUE settings; got {name!r}")
        if any(s.startswith("pushdqn.iterations=") for s in sets):
            raise SystemExit("set the length with --iterations, not pushdqn.iterations")
    return variants


def train_variant(
    preset: str, sets: list[str], iterations: int, dry_run: bool
) -> tuple[Path, bool]:
    """Train (or resume) the variant's run to `iterations`; its folder, and False when a run
    already had them (nothing trained)."""
    cfg = config_mod.load_config(preset, overrides=[*sets, f"pushdqn.iterations={iterations}"])
    target = runner.plan_stage(STAGES, cfg, STAGE)[-1]
    done = (target.progress or {}).get("done", 0)
    if target.state == "longer" or (target.state != "complete" and done >= iterations):
        print(f"  {target.run_dir} has {done} iterations: reading its first {iterations}")
        return target.run_dir, False
    if dry_run:
        runner.run_stage(STAGES, cfg, STAGE, dry_run=True)
    else:
        runner.run_stage(STAGES, cfg, STAGE)
    return target.run_dir, target.state != "complete"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--iterations", type=int, default=1500, help="iterations per variant")
    parser.add_argument(
        "--variant",
        nargs="+",
        action="append",
        required=True,
        metavar="NAME [KEY=VALUE ...]",
        help="a name and its settings (repeatable; the first is the reference)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="say what would train, train nothing"
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    variants = parse_variants(args.variant)
    rows = []
    for name, sets in variants:
        print(f"variant {name}: {' '.join(sets) or '(the preset)'}")
        start = time.perf_counter()
        run_dir, trained = train_variant(args.preset, sets, args.iterations, args.dry_run)
        seconds = time.perf_counter() - start
        if args.dry_run:
            continue
        iterations = [
            r for r in read_jsonl(run_dir / ITERATIONS_LOG) if r["iteration"] <= args.iterations
        ]
        episodes = [
            e for e in read_jsonl(run_dir / EPISODES_LOG) if e["iteration"] <= args.iterations
        ]
        digest = short_run_digest(iterations, episodes)
        rows.append(
            {
                "name": name,
                "settings": sets,
                "run": str(run_dir),
                "trained_here": trained,
                "seconds_here": seconds,
                **digest,
            }
        )
    if args.dry_run:
        return
    for row in rows[1:]:
        row["minus_" + rows[0]["name"]] = digest_difference(rows[0], row)
    result = {
        "preset": args.preset,
        "iterations": args.iterations,
        "machine": machine(),
        "variants": rows,
    }
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
