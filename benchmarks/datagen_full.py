"""The main job at full scale: `pipelines run datagen` to the end, watched from outside.

    .venv/bin/python benchmarks/datagen_full.py [--preset paper] [--set KEY=VALUE ...]
        [--out benchmarks/results/datagen_paper_full.json]

Runs the ordinary command in a child process (nothing in the stage is changed or timed from
inside, so the dataset is the one a user gets) and samples, every --sample-s seconds, the resident
memory of the command and of each of its workers. Run it again after an interruption: the stage
resumes at its unfinished shards and this script appends a session to the JSON it wrote (the
number of sessions is the number of resumes plus one). When the dataset is complete it adds:
scenes/hour per shard (from the shard files' times, in the order they finished), the merge time
(from the stage's log), `pipelines validate` time, the time and memory for pycocotools and
faster-coco-eval to load the train split, disk size by part, rejections by reason and the
distributions of objects per scene and visible fractions (from stats.json). Linux only (/proc).
`--report-only` recomputes those figures for a finished run without running anything (no
session is added).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import os
import signal
import subprocess
import time
from datetime import datetime

from common.files import write_json_atomic
from common.machine import machine

PAGE_KIB = os.sysconf("SC_PAGE_SIZE") // 1024
LOG_TIME = "%Y-%m-%d %H:%M:%S,%f"  # the stage log's asctime


def _rss_mib(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE_KIB / 1024
    except (OSError, IndexError, ValueError):
        return None


def _children(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            for task in os.listdir(f"/proc/{parent}/task"):
                with open(f"/proc/{parent}/task/{task}/children") as f:
                    kids = [int(k) for k in f.read().split()]
                found += kids
                todo += kids
        except OSError:
            continue
    return found


def _pipelines(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipelines.cli", *args]


def _status(preset: str, sets: list[str]) -> str:
    cmd = _pipelines("status", "--preset", preset, *[a for s in sets for a in ("--set", s)])
    return subprocess.run(cmd, capture_output=True, text=True).stdout


def run_session(preset: str, sets: list[str], log_path: Path, sample_s: float) -> dict:
    """One `pipelines run datagen` to its end (or its interruption), memory sampled."""
    cmd = _pipelines("run", "datagen", "--preset", preset, *[a for s in sets for a in ("--set", s)])
    started = time.time()
    peaks: dict[int, float] = {}
    roles: dict[int, str] = {}
    series: list[tuple[float, float, float]] = []  # (s since start, parent MiB, workers MiB)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        try:
            while proc.poll() is None:
                parent = _rss_mib(proc.pid) or 0.0
                workers = {c: _rss_mib(c) or 0.0 for c in _children(proc.pid)}
                peaks[proc.pid] = max(peaks.get(proc.pid, 0.0), parent)
                for c, mib in workers.items():
                    peaks[c] = max(peaks.get(c, 0.0), mib)
                    roles.setdefault(c, _role(c))
                series.append(
                    (
                        round(time.time() - started, 1),
                        round(parent, 1),
                        round(sum(workers.values()), 1),
                    )
                )
                time.sleep(sample_s)
        except KeyboardInterrupt:  # Ctrl-C or kill: the command stops too, the session counts
            proc.send_signal(signal.SIGINT)  # the stage marks its run interrupted
            proc.wait()
    children = sorted(
        ({"role": roles[k], "peak_rss_mib": round(v, 1)} for k, v in peaks.items() if k in roles),
        key=lambda c: -c["peak_rss_mib"],
    )
    return {
        "started": datetime.fromtimestamp(started).isoformat(timespec="seconds"),
        "wall_s": round(time.time() - started, 1),
        "returncode": proc.returncode,
        "parent_peak_rss_mib": round(peaks.get(proc.pid, 0.0), 1),
        # spawn_main: a pool worker (datagen's scenes, or the objects stage's coacd).
        "children_peak_rss_mib": children,
        # Memory over the session, thinned to at most ~200 points: growth would show here.
        "rss_series_s_parent_workers_mib": series[:: max(1, len(series) // 200)],
    }


def _timed_subprocess(code: str) -> dict:
    """Run `code` in a fresh interpreter: its wall time and its own peak resident memory (and
    `ok`: whether it left `rc` unset or 0)."""
    report = (
        "import resource\n"
        "print('PEAK_KIB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
        "print('RC', globals().get('rc', 0))"
    )
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\n{report}"], check=True, capture_output=True, text=True
    ).stdout
    wall = time.perf_counter() - t0
    fields = dict(line.split(" ", 1) for line in out.splitlines() if line[:3] in ("PEA", "RC "))
    return {
        "wall_s": round(wall, 2),
        "peak_rss_mib": round(int(fields["PEAK_KIB"]) / 1024, 1),
        "ok": fields["RC"].strip() == "0",
    }


def _role(pid: int) -> str:
    """What a child process is, from its command line (a pool worker, the resource tracker)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().decode(errors="replace").split("\0")
    except OSError:
        return "?"
    text = " ".join(args)
    for marker in ("resource_tracker", "spawn_main", "forkserver"):
        if marker in text:
            return marker
    return Path(args[0]).name if args and args[0] else "?"


def _size_mib(path: Path) -> float:
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    return round(sum(p.stat().st_size for p in files) / 2**20, 1)


def shard_times(run_dir: Path) -> list[float]:
    """When each shard finished (its file's mtime), in order."""
    return sorted(p.stat().st_mtime for p in (run_dir / "shards").glob("shard_*.json"))


def shard_rates(run_dir: Path, shard_size: int, window: int = 10) -> list[dict]:
    """Scenes/hour over each run of `window` consecutive finished shards (in the order they
    finished), so that shards finishing together on several workers do not read as
    instantaneous; a gap longer than an hour is an interruption and starts a new segment."""
    times = shard_times(run_dir)
    rows, start = [], 0
    for i in range(1, len(times) + 1):
        interrupted = i < len(times) and times[i] - times[i - 1] > 3600
        if i - start == window or interrupted or i == len(times):
            n = i - start
            span = times[i - 1] - times[start - 1] if start > 0 else None
            if span and n:
                rows.append(
                    {
                        "shards": [start, i - 1],
                        "seconds": round(span, 1),
                        "scenes_per_hour": round(n * shard_size / span * 3600, 1),
                    }
                )
            start = i
            if interrupted:
                rows.append({"interrupted_after_shard": i - 1})
    return rows


def rates_by_tenth(run_dir: Path, shard_size: int) -> list[float]:
    """Scenes/hour in each tenth of the run's shards (in finishing order), from the end of the
    tenth before (the first tenth starts at the first shard)."""
    times = shard_times(run_dir)
    cuts = [round(k * (len(times) - 1) / 10) for k in range(11)]
    return [
        round((b - a) * shard_size / max(times[b] - times[a], 1e-9) * 3600, 1)
        for a, b in zip(cuts[:-1], cuts[1:], strict=True)
    ]


def merge_and_validate_seconds(run_dir: Path) -> float | None:
    """From the last shard file to the stage's validation summary in its log: the final merge
    plus the validation that follows it (timed alone below, so the merge is the difference)."""
    last_shard = max((p.stat().st_mtime for p in (run_dir / "shards").glob("*.json")), default=0)
    summary = None
    for line in (run_dir / "log.txt").read_text().splitlines():
        if (
            " images / " in line and line[:4].isdigit()
        ):  # "<asctime> INFO ...: <dir>: train N images / ..."
            summary = datetime.strptime(line[:23], LOG_TIME).timestamp()
    return None if summary is None else round(summary - last_shard, 1)


def finished_dataset(run_dir: Path, shard_size: int) -> dict:
    dataset = run_dir / "dataset"
    train = dataset / "annotations" / "train.json"
    stats = json.loads((dataset / "stats.json").read_text())
    validate = _timed_subprocess(
        f"from pipelines.cli import main\nrc = main(['validate', {str(dataset)!r}])"
    )
    return {
        "scenes_per_hour_per_10_shards": shard_rates(run_dir, shard_size),
        "scenes_per_hour_by_tenth_of_the_run": rates_by_tenth(run_dir, shard_size),
        "merge_and_validate_s_from_log": merge_and_validate_seconds(run_dir),
        "validate": validate,
        "load_train_pycocotools": _timed_subprocess(
            f"from pycocotools.coco import COCO; COCO({str(train)!r})"
        ),
        "load_train_faster_coco_eval": _timed_subprocess(
            f"from faster_coco_eval import COCO; COCO({str(train)!r})"
        ),
        "disk_mib": {
            part: _size_mib(dataset / part)
            for part in ("depth", "scenes", "annotations", "stats.json", "dataset.json")
            if (dataset / part).exists()
        }
        | {
            f"annotations/{p.name}": _size_mib(p)
            for p in sorted((dataset / "annotations").glob("*.json"))
        },
        "rejected_attempts": stats["rejected_attempts"],
        "objects_per_scene": stats["objects_per_scene"],
        "visible_objects_per_scene": stats["visible_objects_per_scene"],
        "hidden_objects": stats["hidden_objects"],
        "visible_fraction_histogram": stats["visible_fraction_histogram"],
        "max_penetration_m": stats["max_penetration_m"],
        "lock": {
            k: v
            for k, v in json.loads((run_dir / "lock.json").read_text()).items()
            if k in ("fingerprint", "attempts", "started_at", "ended_at", "duration_s")
        },
    }


def _interrupt(*_) -> None:
    raise KeyboardInterrupt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--sample-s", type=float, default=5.0)
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/datagen_paper_full.json")
    )
    parser.add_argument("--log", type=Path, default=Path("datagen_full.log"))
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="recompute the finished dataset's figures in --out without running (no session)",
    )
    args = parser.parse_args()

    from pipelines import config as config_mod
    from pipelines import runner
    from pipelines.stages import STAGES

    cfg = config_mod.load_config(args.preset, overrides=args.set)
    run_dir = runner.plan_stage(STAGES, cfg, "datagen")[-1].run_dir
    report = json.loads(args.out.read_text()) if args.out.is_file() else {}
    if args.report_only and report.get("run_dir"):
        run_dir = Path(report["run_dir"])  # the run it describes, whatever the code is now
    if report.get("run_dir") not in (None, str(run_dir)):
        sys.exit(f"{args.out} describes another run ({report['run_dir']}): pass another --out")
    if args.report_only:  # the run's machine and sessions stay as they were
        report["dataset"] = finished_dataset(run_dir, cfg.datagen.shard_size)
        write_json_atomic(args.out, report)
        print(json.dumps(report["dataset"], indent=1)[:4000])
        return
    report.update(
        benchmark="datagen_full",
        preset=args.preset,
        overrides=args.set,
        run_dir=str(run_dir),
        machine=machine(),
    )
    sessions = report.setdefault("sessions", [])
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` counts as an interruption, like Ctrl-C
    status_before = _status(args.preset, args.set)
    session = run_session(args.preset, args.set, args.log, args.sample_s)
    session |= {"status_before": status_before, "status_after": _status(args.preset, args.set)}
    sessions.append(session)
    report["resumes"] = len(sessions) - 1
    if session["returncode"] == 0:
        report["dataset"] = finished_dataset(run_dir, cfg.datagen.shard_size)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, report)
    print(json.dumps({k: v for k, v in report.items() if k != "sessions"}, indent=1)[:4000])


if __name__ == "__main__":
    main()
