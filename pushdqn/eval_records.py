"""The benchmark folder on disk: one JSON record per finished episode, and benchmark.json, the
identity of the benchmark whose episodes the folder holds.

A record is written last and atomically, so a record that reads back means a finished episode;
one that does not (missing, or cut short) is run again. Resuming into a folder whose identity
differs is refused: it would mix two benchmarks' episodes in one table. Policies are the one
part that may grow: a policy added to the list runs only its own episodes beside the ones there
(the baselines of Table I run once while trained networks come and go).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.files import write_json_atomic
from pushdqn.errors import BenchmarkError
from pushdqn.eval_plan import Copies, Job

IDENTITY_FILE = "benchmark.json"
POLICIES = "policies"  # in the identity: policy slug -> its checkpoint's sha256 (None: none)


def write_json(path: Path, obj: Any) -> None:
    """A record as one line of JSON (NaN allowed: a metric can be undefined)."""
    write_json_atomic(path, obj, indent=None, allow_nan=True)


def read_record(path: Path) -> dict | None:
    """The JSON in `path`, or None when it is missing or unreadable (a write cut short)."""
    try:
        return json.loads(Path(path).read_text("utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def pending(jobs: list[Job], out_dir: Path) -> list[Job]:
    """The jobs without a readable record in out_dir."""
    return [job for job in jobs if read_record(job.path(out_dir)) is None]


def collect(jobs: list[Job], copies: Copies, out_dir: Path) -> list[dict]:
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


def check_identity(out_dir: Path, identity: Mapping[str, Any]) -> None:
    """Write out_dir/benchmark.json, or check that the episodes already there were made with the
    same scorer, heaps and settings (resuming would otherwise mix two benchmarks) and that each
    policy already there has the same checkpoint; new policies are added to the file."""
    path = Path(out_dir) / IDENTITY_FILE
    plain = json.loads(json.dumps(identity, default=str))
    before = read_record(path)
    has_episodes = (Path(out_dir) / "episodes").exists()
    if before is None and has_episodes:
        raise BenchmarkError(
            f"{out_dir} holds episodes but no {IDENTITY_FILE}: it is not a benchmark folder "
            "this version can resume; use another --out or delete the folder"
        )
    if before is None or not has_episodes:  # nothing made yet that another identity could mix
        write_json(path, plain)
        return
    if isinstance(before.get("heaps"), dict):
        # Files written before POLICIES held the checkpoints also listed each dqn:PATH here.
        before["heaps"] = {k: v for k, v in before["heaps"].items() if not k.startswith("dqn")}
    keys = (plain.keys() | before.keys()) - {POLICIES}
    changed = sorted(k for k in keys if plain.get(k) != before.get(k))
    if changed:
        raise BenchmarkError(
            f"{out_dir} holds episodes of another benchmark (different {', '.join(changed)}); "
            "resuming would mix the two. Use another --out, or delete the folder to start over"
        )
    old, new = before.get(POLICIES, {}), plain.get(POLICIES, {})
    retrained = sorted(slug for slug in old.keys() & new.keys() if old[slug] != new[slug])
    if retrained:
        raise BenchmarkError(
            f"{out_dir} holds episodes of {', '.join(retrained)} made with another checkpoint; "
            "resuming would mix the two networks. Use another --out, or delete "
            f"{Path(out_dir) / 'episodes'}/<policy> to run that policy again"
        )
    if new.keys() - old.keys():
        write_json(path, {**plain, POLICIES: {**old, **new}})
