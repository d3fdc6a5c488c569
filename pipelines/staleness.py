"""Why a stage cannot reuse its latest complete run: what `pipelines status` prints under it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipelines import cache
from pipelines.runner import PlannedStage, config_section


def _flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"datagen": {"scenes": 20}} -> {"datagen.scenes": 20}"""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        flat.update(_flatten(value, f"{name}.") if isinstance(value, dict) else {name: value})
    return flat


def _latest_complete_lock(planned: PlannedStage) -> tuple[Path, dict] | None:
    """The most recently finished complete run of the same stage in another folder."""
    found = []
    for lock_path in planned.run_dir.parent.glob("*/lock.json"):
        if lock_path.parent == planned.run_dir:
            continue
        lock = cache.read_json(lock_path)
        if lock and lock.get("status") == "complete" and lock.get("stage") == planned.name:
            found.append((str(lock.get("ended_at", "")), lock_path.parent, lock))
    if not found:
        return None
    _, run_dir, lock = max(found, key=lambda item: item[0])
    return run_dir, lock


def stale_reasons(planned: PlannedStage) -> tuple[Path, list[str]] | None:
    """Why a stage that is not complete cannot reuse its latest complete run: that run's folder
    and what differs between it and the plan (package versions, config keys, upstream runs, code,
    inputs). None when the stage is complete, has a run of its own fingerprint that went less or
    further than asked (its extendable keys), or has no complete run to compare with."""
    if planned.state in ("complete", "shorter", "longer"):
        return None  # the run is there; only how far it went differs (see describe)
    previous = _latest_complete_lock(planned)
    if previous is None:
        return None
    run_dir, lock = previous
    reasons = []
    old_packages = lock.get("packages")
    if old_packages is None:
        if planned.packages:
            reasons.append("package versions not recorded (made by an older toolkit)")
    else:
        for name in sorted(set(old_packages) | set(planned.packages)):
            old, new = old_packages.get(name, "-"), planned.packages.get(name, "-")
            if old != new:
                reasons.append(f"{name} {old} -> {new}")
    skip = set(planned.stage.unfingerprinted + planned.stage.extendable)
    old_config = _flatten(lock.get("config", {}))
    new_config = _flatten(config_section(planned.config, planned.stage.config_keys))
    for key in sorted(set(old_config) | set(new_config)):
        if key not in skip and old_config.get(key) != new_config.get(key):
            reasons.append(f"{key} {old_config.get(key)!r} -> {new_config.get(key)!r}")
    for up, fp in planned.upstream.items():
        if lock.get("upstream", {}).get(up) != fp:
            reasons.append(f"upstream {up} is another run")
    old_code = lock.get("code_version", {})
    changed = sorted(
        m for m in set(old_code) | set(planned.code) if old_code.get(m) != planned.code.get(m)
    )
    if changed:
        reasons.append(f"code changed: {', '.join(changed)}")
    old_inputs = lock.get("inputs")
    if old_inputs is not None:
        for key in sorted(set(old_inputs) | set(planned.inputs)):
            if old_inputs.get(key) != planned.inputs.get(key):
                reasons.append(f"input {key} changed")
    return run_dir, reasons


def status_record(planned: PlannedStage, stale: tuple[Path, list[str]] | None) -> dict[str, Any]:
    """One stage of `pipelines status --json`."""
    return {
        "stage": planned.name,
        "state": planned.state,
        "fingerprint": planned.fingerprint,
        "identity": planned.identity,  # what downstream stages are fingerprinted with
        "extent": planned.extent or None,  # the extendable keys asked for
        "run_dir": str(planned.run_dir),
        "progress": planned.progress,
        "packages": planned.packages,
        "stale": {"latest_run": str(stale[0]), "differs_in": stale[1]} if stale else None,
    }
