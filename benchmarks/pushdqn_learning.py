"""What a Push-DQN run learned: greedy against exploratory pushes per window of iterations, the
episodes' success rate, the Fig. 3 failure-rate curve, and Fig. 3's test (the failure rate of
the last 2,000 iterations against the first 2,000, with 95 % intervals: `fig3_change`, also at
lower thresholds on M), from the run's logs, and the wall time it trained (`training_time`, from
its stage log). `--until N` reads only the first N iterations (to
compare runs over the same span) and then draws no figures.

    .venv/bin/python benchmarks/pushdqn_learning.py --run data/runs/train-pushdqn/<run>
        [--window 500] [--until N] [--out benchmarks/results/pushdqn_learning_cpu.json]

Writes learning.png and failure_rate_lower.png (Fig. 3 at lower thresholds on M) and refreshes
failure_rate.png beside the logs; prints the JSON. Works on a run still in progress. Nothing is
asserted; the figures go into the README.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402

from common.machine import machine  # noqa: E402
from common.runlog import read_jsonl  # noqa: E402
from pipelines.cache import write_json_atomic  # noqa: E402
from pushdqn.learning import (  # noqa: E402
    learning_summary,
    plot_learning,
    plot_lower_threshold_failures,
    training_time,
)
from pushdqn.plots import plot_failure_rate  # noqa: E402
from pushdqn.train import EPISODES_LOG, FAILURE_WINDOW, ITERATIONS_LOG  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a train-pushdqn run folder")
    parser.add_argument("--window", type=int, default=500, help="iterations per window")
    parser.add_argument("--until", type=int, default=None, help="only the first N iterations")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    iterations = read_jsonl(args.run / ITERATIONS_LOG)
    episodes = read_jsonl(args.run / EPISODES_LOG)
    if not iterations:
        raise SystemExit(f"{args.run / ITERATIONS_LOG} is missing or empty: is it a train run?")
    if args.until is not None:
        iterations = [r for r in iterations if r["iteration"] <= args.until]
        episodes = [e for e in episodes if e["iteration"] <= args.until]
    lock = (
        json.loads((args.run / "lock.json").read_text())
        if (args.run / "lock.json").exists()
        else {}
    )
    summary = {
        "run": str(args.run),
        "fingerprint": lock.get("fingerprint"),
        "code_version": lock.get("code_version"),
        "machine": machine(),
        **learning_summary(iterations, episodes, args.window),
    }
    log = args.run / "log.txt"
    if args.until is None and log.is_file():
        summary["training_time"] = training_time(log.read_text("utf-8").splitlines())
    if args.until is not None:
        summary["until"] = args.until
    else:
        _plot(args.run, summary, iterations, episodes)
    print(json.dumps(summary, indent=2))
    if args.out:
        write_json_atomic(args.out, summary)


def _plot(run: Path, summary: dict, iterations: list[dict], episodes: list[dict]) -> None:
    plot_learning(summary, run / "learning.png")
    plot_failure_rate(episodes, FAILURE_WINDOW, run / "failure_rate.png")
    plot_lower_threshold_failures(
        iterations, episodes, FAILURE_WINDOW, run / "failure_rate_lower.png"
    )


if __name__ == "__main__":
    main()
