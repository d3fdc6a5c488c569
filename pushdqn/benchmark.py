"""The interactive-segmentation benchmark: Algorithm 1 over the fixed heaps, per policy and cell.

An episode: load a benchmark heap, score it, then push with the policy (epsilon 0, no training)
until M exceeds the condition's success threshold or 30 pushes are spent. Every finished episode
is written to its own JSON file (atomically, after its strip and recording), so an interrupted
evaluation resumes with the episodes it has and runs only the missing ones; the report is built
from those files. Episodes run in parallel worker processes, each with its own environments.

Run folder:
    episodes/<policy>/<task>_cond<C>/ep<NNN>.json  one record per episode run
    episodes.jsonl     every episode counted (copies of a deterministic policy's episodes included)
    summary.json       pushdqn.metrics.summarize of them
    table1.md, table1.json, fig5_*.png, fig6_*.png, fig4_strip.png   (pushdqn.report)
    strips/<policy>.npz, recordings/<policy>_ep<N>.rrd

Seeds: episode k of a cell gets SeedSequence([seed, EVAL_STREAM, task, condition, k]); the same
seed for every policy, so the stochastic baselines face the same heap order.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.files import atomic_path, file_sha256, write_text_atomic
from pushdqn.actions import Policy, Push
from pushdqn.config import CONDITIONS
from pushdqn.eval_config import PushDQNEvalConfig, parse_cell

EVAL_STREAM = 11  # SeedSequence stream of evaluation episodes (training uses 1 and 7)
RECALL_IOU = 0.85  # Fig. 5 reports mean recall at IoU 0.85 whatever the condition
STRIP_SIDE_PX = 256  # strip frames are downscaled to this side
BASELINE_LABELS = {
    "heuristic": "Heuristic (highest point)",
    "random": "Random",
    "vpg-heuristic": "VPG push heuristic",
}


class BenchmarkError(RuntimeError):
    """A benchmark that cannot run as configured (missing heaps, unknown policy, ...)."""


# --------------------------------------------------------------------------- policies


@dataclass(frozen=True)
class PolicySpec:
    spec: str  # as configured: heuristic, random, vpg-heuristic, dqn, dqn:PATH
    slug: str  # folder and table name
    label: str
    checkpoint: Path | None  # the Q-network of a dqn policy

    @property
    def deterministic(self) -> bool:
        # Greedy over a Q-map: the same heap gives the same episode. The baselines draw at random.
        return self.checkpoint is not None


def policy_spec(spec: str, dqn_checkpoint: Path | None = None) -> PolicySpec:
    """Resolve a policy name; `dqn` means `dqn_checkpoint` (the train-pushdqn run's network)."""
    from pushdqn.baselines import BASELINES

    if spec in BASELINES:
        return PolicySpec(spec, spec, BASELINE_LABELS.get(spec, spec), None)
    if spec == "dqn":
        if dqn_checkpoint is None:
            raise BenchmarkError(
                "policy 'dqn' needs a trained Q-network: run it through `pipelines run "
                "eval-pushdqn` (which trains one) or name one as 'dqn:PATH/TO/last.pt'"
            )
        return PolicySpec(spec, "dqn", "Push-DQN", Path(dqn_checkpoint))
    if spec.startswith("dqn:"):
        path = Path(spec[4:]).expanduser()
        check_q_checkpoint(path, spec)
        # Named by content: a retrained or overwritten last.pt gets a folder of its own.
        slug = f"dqn-{file_sha256(path)[:8]}"
        return PolicySpec(spec, slug, f"Push-DQN ({path.parent.parent.name})", path)
    names = ", ".join([*BASELINES, "dqn", "dqn:CHECKPOINT"])
    raise BenchmarkError(f"unknown policy {spec!r}: use one of {names}")


def check_q_checkpoint(path: Path, spec: str) -> None:
    """Fail here, not in a worker: the file must be a train-pushdqn checkpoint."""
    import torch

    if not path.is_file():
        raise BenchmarkError(f"policy {spec!r}: no Q-network checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say which and what to use instead
        raise BenchmarkError(f"policy {spec!r}: {path} cannot be read ({exc})") from None
    if not isinstance(state, dict) or not {"net", "trunk"} <= set(state):
        raise BenchmarkError(
            f"policy {spec!r}: {path} is not a train-pushdqn checkpoint (no 'net' and 'trunk'); "
            "use data/runs/train-pushdqn/<run>/checkpoints/last.pt"
        )


class QPolicy:
    """Push-DQN at evaluation: the greedy push of the Q-map (epsilon 0)."""

    def __init__(self, checkpoint: Path, device: str = "auto", name: str = "dqn") -> None:
        import torch

        from common.torch_runtime import resolve_device, resolve_precision
        from pushdqn.policy import PushQNet

        self.name = name
        self.device = resolve_device(device)
        state = torch.load(checkpoint, map_location=self.device, weights_only=False)
        # The precision it acted with in training (bf16 and fp32 can pick different argmaxes).
        trained = state.get("config", {}).get("precision", "auto")
        self.precision = resolve_precision(trained, self.device)
        self.net = PushQNet(state["trunk"]).to(self.device)
        self.net.load_state_dict(state["net"])
        self.net.eval()
        self.trained_iterations = int(state.get("iteration", 0))

    def act(self, observation: Mapping[str, np.ndarray], rng: np.random.Generator) -> Push:
        import torch

        from common.torch_runtime import autocast
        from pushdqn.train import greedy_push

        colour = torch.from_numpy(np.ascontiguousarray(observation["colour"]))[None]
        height = torch.from_numpy(np.ascontiguousarray(observation["height_m"]))[None]
        with torch.no_grad(), autocast(self.device, self.precision):
            q = self.net(colour.to(self.device), height.to(self.device))[0]
        return greedy_push(q.float())


def make_policy(spec: PolicySpec, device: str = "auto") -> Policy:
    from pushdqn.baselines import BASELINES

    if spec.checkpoint is not None:
        return QPolicy(spec.checkpoint, device, spec.slug)
    return BASELINES[spec.spec]


# --------------------------------------------------------------------------- environments


@dataclass(frozen=True)
class EnvFactory:
    """Builds the environment of an (object set, condition) in any process (it pickles): the
    Mask-RG scorer at the condition's thresholds, the camera at the scorer's training size."""

    scorer_checkpoint: Path
    objects_dirs: Mapping[str, Path]  # object set name -> its `objects` run folder
    datagen: Any  # DatagenConfig (physics, workspace, renderer)
    max_pushes: int
    scorer_proposals: int = 300
    camera_px: int = 0  # 0: the scorer's training size (as in training, pushdqn.camera_px)
    device: str = "auto"

    def __call__(self, object_set: str, condition: int):
        from datagen.objects import load_assets
        from pushdqn.scoring import ScoredEnvSpec, make_scored_env

        if object_set not in self.objects_dirs:
            raise BenchmarkError(
                f"no object set {object_set!r} for the heaps: have {sorted(self.objects_dirs)}"
            )
        mask, success = CONDITIONS[condition]
        spec = ScoredEnvSpec(
            scorer_checkpoint=self.scorer_checkpoint,
            confidence=mask,
            iou=mask,
            success_threshold=success,
            max_pushes=self.max_pushes,
            scorer_proposals=self.scorer_proposals,
            camera_px=self.camera_px,
            device=self.device,
        )
        return make_scored_env(load_assets(Path(self.objects_dirs[object_set])), self.datagen, spec)


# --------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class Job:
    policy: PolicySpec
    cell: str
    episode: int
    heap: Path
    seed: int
    record: bool  # write a rerun recording
    strip: tuple[int, ...]  # pushes kept for the Fig. 4 strip (empty: none)

    @property
    def task_condition(self) -> tuple[int, int]:
        return parse_cell(self.cell)

    def path(self, out_dir: Path) -> Path:
        task, condition = self.task_condition
        return episode_path(out_dir, self.policy.slug, task, condition, self.episode)


def episode_path(out_dir: Path, slug: str, task: int, condition: int, episode: int) -> Path:
    return (
        Path(out_dir) / "episodes" / slug / f"task{task}_cond{condition}" / f"ep{episode:03d}.json"
    )


def episode_seed(seed: int, task: int, condition: int, episode: int) -> int:
    state = np.random.SeedSequence([seed, EVAL_STREAM, task, condition, episode]).generate_state(1)
    return int(state[0])


def task_heaps(heaps_dir: Path, task: int, limit: int = 0) -> list[Path]:
    folder = Path(heaps_dir) / f"task{task}"
    heaps = sorted(folder.glob("heap_*.json"))
    if not heaps:
        raise BenchmarkError(
            f"no benchmark heaps in {folder}: make them with `python scripts/"
            "make_benchmark_heaps.py` or point pushdqn_eval.heaps_dir at a folder of taskT/heap_*.json"
        )
    return heaps[:limit] if limit else heaps


def heap_object_set(heap: Path) -> str:
    return json.loads(Path(heap).read_text("utf-8"))["object_set"]


def plan(
    cfg: PushDQNEvalConfig, policies: list[PolicySpec], seed: int
) -> tuple[list[Job], dict[tuple[str, str, int], int]]:
    """The episodes to run and, for deterministic policies, which run episode each counted
    episode copies: copies[(slug, cell, episode)] = source episode."""
    jobs, copies = [], {}
    # Cell by cell: a worker keeps one environment (a cell's object set and thresholds).
    for cell in cfg.cells:
        task, condition = parse_cell(cell)
        heaps = task_heaps(Path(cfg.heaps_dir), task, cfg.heaps)
        for policy in policies:
            for episode in range(cfg.episodes):
                source = episode
                if policy.deterministic and cfg.dedupe_deterministic:
                    source = episode % len(heaps)
                copies[(policy.slug, cell, episode)] = source
                if source != episode:
                    continue
                in_strip_cell = cell == cfg.figure_cell
                jobs.append(
                    Job(
                        policy,
                        cell,
                        episode,
                        heaps[episode % len(heaps)],
                        episode_seed(seed, task, condition, episode),
                        record=in_strip_cell and episode < cfg.recordings,
                        strip=cfg.strip_pushes if in_strip_cell and episode == 0 else (),
                    )
                )
    return jobs, copies


def recall_at(score: Any, iou: float = RECALL_IOU) -> float:
    """Objects matched with IoU above `iou`, over all objects dropped (the benchmark's mAR)."""
    n = int(score.n_objects)
    return sum(v > iou for v in score.ious) / n if n else 1.0


def _step_record(push: int, score: Any) -> dict:
    return {
        "push": push,
        "score": float(score.score),
        "n_objects": int(score.n_objects),
        "n_true": int(score.n_true),
        "n_false_neg": int(score.n_false_neg),
        "recall_85": recall_at(score),
    }


def run_episode(
    env,
    policy: Policy,
    heap: Path,
    seed: int,
    max_pushes: int,
    on_step: Callable[[int, dict, dict, Push | None], None] = lambda *a: None,
    steps: list[dict] | None = None,
) -> tuple[list[dict], bool]:
    """Algorithm 1 on one heap: (per-push records, success). on_step(push, obs, info, action)
    sees every state, the initial one (push 0, action None) included. The records are appended
    to `steps` as they happen, so a caller keeps them when a push raises."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed, options={"heap": heap})
    steps = [] if steps is None else steps
    steps.append(_step_record(0, env.last_score))
    on_step(0, obs, info, None)
    success = bool(info["already_solved"])
    while not success and len(steps) <= max_pushes:
        push = policy.act(obs, rng)
        obs, reward, terminated, truncated, info = env.step(push.as_array())
        steps.append(
            _step_record(len(steps), env.last_score)
            | {
                "action": push.as_array().tolist(),
                "reward": float(reward),
                "changed_pixels": int(info["changed_pixels"]),
            }
        )
        on_step(len(steps) - 1, obs, info, push)
        success = bool(terminated)
        if truncated:
            break
    return steps, success


class _Observers:
    """The strip frames and the rerun recording of one episode (both optional)."""

    def __init__(self, env, job: Job, out_dir: Path) -> None:
        self.env, self.job, self.frames = env, job, []
        self.rec = None
        if job.record:
            import rerun as rr

            path = Path(out_dir) / "recordings" / f"{job.policy.slug}_ep{job.episode:03d}.rrd"
            path.parent.mkdir(parents=True, exist_ok=True)
            self.rec = rr.RecordingStream("push-to-see-benchmark", recording_id=path.stem)
            self.rec.save(path)
        self.last = None

    def __call__(self, push: int, obs: dict, info: dict, action: Push | None) -> None:
        if self.rec is None and not self.job.strip:
            return
        from pushdqn.play import Snapshot, log_step

        prediction = getattr(self.env.score_fn, "last_prediction", None)
        snap = Snapshot(
            push, info["depth_m"], info["instance_ids"], prediction, self.env.last_score
        )
        if self.rec is not None:
            log_step(self.rec, self.env, obs, snap, action)
        if self.job.strip:
            self.last = snap
            if push in self.job.strip:
                self.frames.append(snap)

    def close(self, out_dir: Path) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
        if self.job.strip and self.last is not None:
            if not self.frames or self.frames[-1].step != self.last.step:
                self.frames.append(self.last)  # the episode ended between strip pushes
            save_strip(Path(out_dir) / "strips" / f"{self.job.policy.slug}.npz", self.frames)


def save_strip(path: Path, snaps: list) -> None:
    import cv2

    from pushdqn.play import overlay

    images = []
    for snap in snaps:
        rgb = (overlay(snap) * 255).astype(np.uint8)
        images.append(cv2.resize(rgb, (STRIP_SIDE_PX, STRIP_SIDE_PX), interpolation=cv2.INTER_AREA))
    with atomic_path(path) as tmp:
        np.savez_compressed(
            tmp,
            images=np.stack(images),
            pushes=np.array([s.step for s in snaps]),
            scores=np.array([float(s.score.score) for s in snaps]),
            false_negatives=np.array([int(s.score.n_false_neg) for s in snaps]),
        )


def execute(job: Job, env, policy: Policy, out_dir: Path, max_pushes: int) -> dict:
    """Run one job and write its record (last, so a record on disk means a finished episode)."""
    from datagen.errors import SimulationError

    task, condition = job.task_condition
    observers = _Observers(env, job, out_dir)
    started = time.perf_counter()
    steps: list[dict] = []
    error = None
    try:
        steps, success = run_episode(env, policy, job.heap, job.seed, max_pushes, observers, steps)
    except SimulationError as exc:
        if not steps:  # the heap itself did not load stably: nothing to blame a policy for
            raise
        # An unstable push is the policy's failure, recorded as such: raising would stop the
        # whole benchmark, and on resume the same seeded episode would fail the same way.
        success, error = False, str(exc)
    observers.close(out_dir)
    record = {
        "policy": job.policy.slug,
        "policy_label": job.policy.label,
        "cell": job.cell,
        "task": task,
        "condition": condition,
        "episode": job.episode,
        "source_episode": job.episode,
        "heap": job.heap.stem,
        "seed": job.seed,
        "success": success,
        "pushes": len(steps) - 1,
        "max_pushes": max_pushes,
        "success_threshold": CONDITIONS[condition][1],
        "deterministic": job.policy.deterministic,
        "error": error,
        "seconds": round(time.perf_counter() - started, 2),
        "steps": steps,
    }
    _write_json(job.path(out_dir), record)
    return record


def _write_json(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj) + "\n")


def read_record(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


# --------------------------------------------------------------------------- workers


class _Worker:
    """A process's environments (the latest one kept: jobs come grouped by cell) and policies."""

    def __init__(self, make_env: Callable[[str, int], Any], device: str, threads: int) -> None:
        if threads:
            import torch

            torch.set_num_threads(threads)
        # Import torch and torchvision before any GL context exists: triton loaded after Mesa's
        # llvmpipe context segfaults (see pipelines/__init__).
        import torchvision  # noqa: F401

        self.make_env, self.device = make_env, device
        self.env_key, self.env = None, None
        self.policies: dict[str, Policy] = {}

    def run(self, job: Job, out_dir: Path, max_pushes: int) -> dict:
        key = (heap_object_set(job.heap), job.task_condition[1])
        if key != self.env_key:
            if self.env is not None:
                self.env.close()
            self.env, self.env_key = self.make_env(*key), key
        if job.policy.slug not in self.policies:
            self.policies[job.policy.slug] = make_policy(job.policy, self.device)
        return execute(job, self.env, self.policies[job.policy.slug], out_dir, max_pushes)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


_WORKER: _Worker | None = None


def _init_worker(make_env, device: str, threads: int) -> None:
    global _WORKER
    _WORKER = _Worker(make_env, device, threads)


def _run_in_worker(args: tuple[Job, Path, int]) -> dict:
    assert _WORKER is not None
    return _WORKER.run(*args)


def _summary_line(record: dict) -> str:
    first, last = record["steps"][0], record["steps"][-1]
    verdict = "success" if record["success"] else "failure"
    return (
        f"{record['policy']} {record['cell']} episode {record['episode']} ({record['heap']}): "
        f"{verdict} after {record['pushes']} pushes, M {first['score']:.3f} -> {last['score']:.3f}"
    )


def run_jobs(
    jobs: list[Job],
    make_env: Callable[[str, int], Any],
    out_dir: Path,
    cfg: PushDQNEvalConfig,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
) -> None:
    """Run the jobs without a record on disk, in cfg.workers processes."""
    pending = [j for j in jobs if read_record(j.path(out_dir)) is None]
    done = len(jobs) - len(pending)
    if done:
        log.info("resuming: %d of %d episodes already done", done, len(jobs))
    progress(done, len(jobs))
    if not pending:
        return
    workers = min(cfg.workers, len(pending))
    threads = cfg.threads or max(1, (os.cpu_count() or 1) // workers)
    started = time.perf_counter()

    def finished(record: dict) -> None:
        nonlocal done
        done += 1
        rate = (done - (len(jobs) - len(pending))) / (time.perf_counter() - started) * 3600
        log.info("%s [%d/%d, %.0f episodes/h]", _summary_line(record), done, len(jobs), rate)
        progress(done, len(jobs))

    args = [(job, Path(out_dir), cfg.max_pushes) for job in pending]
    if workers == 1:
        worker = _Worker(make_env, cfg.device, threads)
        try:
            for a in args:
                finished(worker.run(*a))
        finally:
            worker.close()
        return
    context = multiprocessing.get_context("spawn")  # fresh processes: no inherited GL or torch
    with context.Pool(
        workers, initializer=_init_worker, initargs=(make_env, cfg.device, threads)
    ) as pool:
        for record in pool.imap(_run_in_worker, args):
            finished(record)


# --------------------------------------------------------------------------- the evaluation


def collect(
    jobs: list[Job], copies: Mapping[tuple[str, str, int], int], out_dir: Path
) -> list[dict]:
    """Every counted episode, in plan order: run episodes as recorded, copies of a deterministic
    policy's episodes with their own episode number and source_episode naming the original."""
    by_key = {}
    for job in jobs:
        record = read_record(job.path(out_dir))
        if record is None:
            raise BenchmarkError(f"episode record {job.path(out_dir)} is missing or unreadable")
        by_key[(job.policy.slug, job.cell, job.episode)] = record
    records = []
    for (slug, cell, episode), source in copies.items():
        record = dict(by_key[(slug, cell, source)])
        record.update(episode=episode, source_episode=source)
        records.append(record)
    return records


IDENTITY_FILE = "benchmark.json"


def check_identity(out_dir: Path, identity: Mapping[str, Any]) -> None:
    """Write out_dir/benchmark.json, or check that the episodes already there were made with the
    same scorer, policies, heaps and settings (resuming would otherwise mix two benchmarks)."""
    path = Path(out_dir) / IDENTITY_FILE
    plain = json.loads(json.dumps(identity, default=str))
    before = read_record(path)
    if before is None:
        if (Path(out_dir) / "episodes").exists():
            raise BenchmarkError(
                f"{out_dir} holds episodes but no {IDENTITY_FILE}: it is not a benchmark folder "
                "this version can resume; use another --out or delete the folder"
            )
        _write_json(path, plain)
        return
    changed = sorted(k for k in plain.keys() | before.keys() if plain.get(k) != before.get(k))
    if changed:
        raise BenchmarkError(
            f"{out_dir} holds episodes of another benchmark (different {', '.join(changed)}); "
            "resuming would mix the two. Use another --out, or delete the folder to start over"
        )


def evaluate(
    cfg: PushDQNEvalConfig,
    policies: list[PolicySpec],
    make_env: Callable[[str, int], Any],
    out_dir: Path,
    seed: int,
    log: logging.Logger,
    progress: Callable[[int, int], None] = lambda done, total: None,
    identity: Mapping[str, Any] | None = None,
) -> dict:
    """Run (or resume) the benchmark into out_dir and write its report; returns the summary.
    `identity` (what the episodes depend on: scorer, checkpoints, heaps, settings) is kept in
    benchmark.json; resuming into a folder made with another identity is refused."""
    from pushdqn import metrics, report

    out_dir = Path(out_dir)
    slugs = [p.slug for p in policies]
    if len(set(slugs)) != len(slugs):
        raise BenchmarkError(f"policies {[p.spec for p in policies]} name one policy twice")
    check_identity(out_dir, {"seed": seed, **(identity or {})})
    jobs, copies = plan(cfg, policies, seed)
    log.info(
        "%d episodes to count (%d policies x %d cells x %d), %d to run",
        len(copies),
        len(policies),
        len(cfg.cells),
        cfg.episodes,
        len(jobs),
    )
    run_jobs(jobs, make_env, out_dir, cfg, log, progress)
    records = collect(jobs, copies, out_dir)
    write_text_atomic(out_dir / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in records))
    summary = metrics.summarize(records)
    _write_json(out_dir / "summary.json", summary)
    report.write_table(summary, out_dir)
    report.plot_curves(summary, out_dir)
    strips = []
    for policy in policies:
        path = out_dir / "strips" / f"{policy.slug}.npz"
        if path.is_file():
            with np.load(path) as z:
                frames = [
                    report.StripFrame(int(p), img, float(s), int(f))
                    for p, img, s, f in zip(
                        z["pushes"], z["images"], z["scores"], z["false_negatives"], strict=True
                    )
                ]
            strips.append((policy.label, frames))
    if strips:
        task, condition = parse_cell(cfg.figure_cell)
        report.plot_strip(
            strips,
            out_dir / "fig4_strip.png",
            f"Task {task}, Condition {condition}: episode 0 of each policy (misses in red)",
        )
    return summary
