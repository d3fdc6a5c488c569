"""The stage graph: fingerprints, plans, and running a stage with its missing upstream stages.

A run of stage S lives in `<run_root>/<S>/<fingerprint[:16]>/`. Its `lock.json` says what it is
(stage, full fingerprint, resolved config, upstream fingerprints, code version) and how it went
(status running / complete / failed / interrupted, times). A run is complete only when its lock
says so; anything else is partial and the next `pipelines run` resumes it in place through the
stage's own checkpoints (the runner calls the stage again on the same folder).
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import os
import shutil
import socket
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pipelines import cache, code
from pipelines.config import to_plain
from pipelines.errors import StageError
from pipelines.extent import extended_state, extent_of, longer_message

log = logging.getLogger("pipelines")

FINGERPRINT_DIR_CHARS = 16  # 64 bits of the digest name the folder; the lock holds all of it


@dataclass
class StageContext:
    """What a stage's run function receives."""

    stage: str
    config: Any  # the root config (frozen)
    run_dir: Path  # the stage's own output folder; resume state lives here
    upstream: dict[str, Path]  # upstream stage name -> its completed run folder
    cache_dir: Path  # content-addressed cache shared by all runs
    log: logging.Logger
    _last_progress: float = 0.0

    def report_progress(self, done: int, total: int, unit: str, force: bool = False) -> None:
        """Record progress for `pipelines status` (written at most once a second)."""
        now = time.monotonic()
        if not force and now - self._last_progress < 1.0 and done < total:
            return
        self._last_progress = now
        cache.write_json_atomic(
            self.run_dir / "progress.json",
            {"done": done, "total": total, "unit": unit},
            indent=None,
        )


@dataclass(frozen=True)
class Stage:
    """One node of the stage graph."""

    name: str
    description: str
    upstream: tuple[str, ...] = ()
    config_keys: tuple[str, ...] = ()  # top-level config fields the stage reads (fingerprinted)
    # "section.key"s that change how a stage runs but not what it outputs (e.g. worker counts):
    # left out of the fingerprint, so a run resumes whatever their value.
    unfingerprinted: tuple[str, ...] = ()
    # Numeric "section.key"s a finished run can be continued to (training iterations): left out
    # of the fingerprint, so asking for more resumes the same folder and the stage continues from
    # its checkpoint; asking for less than a finished run reached is refused. Their values are
    # part of the run's `identity`, which downstream stages are fingerprinted with.
    extendable: tuple[str, ...] = ()
    # Third-party distributions whose installed version can change what the stage writes
    # (geometry, physics, rendering, training numerics): fingerprinted and recorded in the lock,
    # so an upgrade that changes outputs never reuses a run made before it.
    packages: tuple[str, ...] = ()
    # "module:function", imported only when the stage runs; its code (pipelines.code: the
    # function and every toolkit module it imports) is fingerprinted. A callable (tests, a
    # stage defined in a script) has no code fingerprint.
    entry: str | Callable[[StageContext], None] = ""
    # The config the upstream stages are resolved with (e.g. datagen names its object set).
    upstream_config: Callable[[Any], Any] | None = None
    # Upstream runs that depend on the config: {name: (stage, config)}, e.g. one `objects` run
    # per object set the benchmark heaps are made of. Planned, built and recorded in the lock
    # like `upstream`; the stage finds each run folder as ctx.upstream[name].
    config_upstream: Callable[[Any], Mapping[str, tuple[str, Any]]] | None = None
    # Extra content the fingerprint covers (e.g. hashes of a user's imported meshes).
    inputs: Callable[[Any], Mapping[str, Any]] | None = None
    # "module:function(run_dir, lock, upstream_dirs, replace)" writing a document that describes
    # a complete run from its files (the dataset card). Not fingerprinted: a better card never
    # reruns a stage. Called when a run completes, and for a complete run (replace=False: the
    # function keeps a card it already wrote).
    card: str = ""

    def __post_init__(self) -> None:
        if not self.entry:
            raise ValueError(f"stage '{self.name}' has no entry (module:function or a callable)")
        for key in self.extendable:
            section, _, name = key.partition(".")
            if section not in self.config_keys or not name or "." in name:
                raise ValueError(
                    f"stage '{self.name}': extendable key {key!r} must be 'section.key' with "
                    f"the section among its config_keys {self.config_keys}"
                )

    def resolve_entry(self) -> Callable[[StageContext], None]:
        if callable(self.entry):
            return self.entry
        module, _, func = self.entry.partition(":")
        return getattr(importlib.import_module(module), func)

    def code(self) -> dict[str, str]:
        """The version of the code the stage runs (empty for a callable entry)."""
        return code.code_version(self.entry) if isinstance(self.entry, str) else {}


class StageRegistry:
    """A named, acyclic set of stages."""

    def __init__(self, stages: Iterable[Stage]):
        self.stages: dict[str, Stage] = {}
        for stage in stages:
            if stage.name in self.stages:
                raise ValueError(f"stage '{stage.name}' registered twice")
            for up in stage.upstream:
                if up not in self.stages:
                    raise ValueError(f"stage '{stage.name}' names unknown or later upstream '{up}'")
            self.stages[stage.name] = stage

    def __getitem__(self, name: str) -> Stage:
        try:
            return self.stages[name]
        except KeyError:
            import difflib

            ranked = difflib.get_close_matches(name, self.stages, n=len(self.stages), cutoff=0.0)
            raise StageError(f"unknown stage '{name}'. Stages: {', '.join(ranked)}.") from None

    def __iter__(self):
        return iter(self.stages.values())


@dataclass(frozen=True)
class PlannedStage:
    stage: Stage
    fingerprint: str
    run_dir: Path
    config: Any  # the config this stage is resolved with
    upstream: dict[str, str]  # upstream name -> fingerprint
    # missing / partial / failed / interrupted / complete; for a complete run with extendable
    # keys also shorter (to be continued) / longer (went past what is asked: refused)
    state: str
    progress: dict | None = None
    lock: dict | None = None
    code: dict[str, str] = dataclasses.field(default_factory=dict)  # module -> source sha256
    inputs: dict[str, Any] = dataclasses.field(default_factory=dict)
    packages: dict[str, str] = dataclasses.field(default_factory=dict)  # distribution -> version
    extent: dict[str, Any] = dataclasses.field(default_factory=dict)  # extendable key -> value

    @property
    def name(self) -> str:
        return self.stage.name

    @property
    def identity(self) -> str:
        """What downstream stages are fingerprinted with: the run's fingerprint and, for a stage
        with extendable keys, their values (a run trained on is a new result in the same folder)."""
        if not self.extent:
            return self.fingerprint
        return cache.sha256_text(cache.canonical_json([self.fingerprint, self.extent]))


def config_section(config: Any, keys: Iterable[str], skip: Iterable[str] = ()) -> dict[str, Any]:
    section = {key: to_plain(getattr(config, key)) for key in keys}
    for dotted in skip:
        top, _, name = dotted.partition(".")
        if isinstance(section.get(top), dict):
            section[top].pop(name, None)
    return section


def _state_of(run_dir: Path, fingerprint: str) -> tuple[str, dict | None, dict | None]:
    lock = cache.read_json(run_dir / "lock.json")
    progress = cache.read_json(run_dir / "progress.json")
    if lock is None:
        return ("partial" if run_dir.exists() else "missing"), None, progress
    if lock.get("fingerprint") != fingerprint:  # a 64-bit prefix collision: never reuse it
        raise StageError(f"{run_dir} holds another run (fingerprint {lock.get('fingerprint')}).")
    status = lock.get("status")
    if status == "complete":
        return "complete", lock, progress
    if status == "running" and not cache.is_locked(run_dir):
        status = "partial"  # its process died (kill -9, power loss) without saying so
    return status, lock, progress


def plan_stage(registry: StageRegistry, config: Any, name: str) -> list[PlannedStage]:
    """The target stage and all its upstream stages in run order, each with its state."""
    order: list[PlannedStage] = []
    seen: dict[tuple[str, str], PlannedStage] = {}

    def visit(stage_name: str, cfg: Any) -> PlannedStage:
        stage = registry[stage_name]
        up_cfg = stage.upstream_config(cfg) if stage.upstream_config else cfg
        upstream = {up: visit(up, up_cfg).identity for up in stage.upstream}
        if stage.config_upstream:
            for up_name, (up, extra_cfg) in stage.config_upstream(cfg).items():
                upstream[up_name] = visit(up, extra_cfg).identity
        code_versions = stage.code()
        inputs = dict(stage.inputs(cfg)) if stage.inputs else {}
        packages = cache.package_versions(stage.packages)
        skip = stage.unfingerprinted + stage.extendable
        section = config_section(cfg, stage.config_keys, skip)
        fp = cache.fingerprint(stage.name, section, upstream, code_versions, inputs, packages)
        extent = extent_of(stage.name, stage.extendable, cfg)
        key = (stage.name, fp)
        if key in seen:
            if seen[key].extent != extent:
                raise StageError(
                    f"one plan asks for {stage.name} run {seen[key].run_dir} with "
                    f"{seen[key].extent} and with {extent}: run them one at a time"
                )
            return seen[key]
        run_dir = Path(cfg.run_root) / stage.name / fp[:FINGERPRINT_DIR_CHARS]
        state, lock, progress = _state_of(run_dir, fp)
        if state == "complete" and extent:
            state = extended_state(lock, extent)
        planned = PlannedStage(
            stage,
            fp,
            run_dir,
            cfg,
            upstream,
            state,
            progress,
            lock,
            code_versions,
            inputs,
            packages,
            extent,
        )
        seen[key] = planned
        order.append(planned)
        return planned

    visit(name, config)
    return order


def describe(planned: PlannedStage) -> str:
    """One line for a planned stage's state."""
    text = f"{planned.name:<14} {planned.state:<11} {planned.run_dir}"
    if planned.state != "complete" and planned.progress:
        p = planned.progress
        text += f"  ({p['done']}/{p['total']} {p['unit']})"
    if planned.state in ("shorter", "longer"):
        text += "  asked: " + ", ".join(f"{k}={v}" for k, v in planned.extent.items())
    return text


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _write_lock(planned: PlannedStage, **fields: Any) -> dict:
    lock = {
        "stage": planned.name,
        "fingerprint": planned.fingerprint,
        "config": config_section(planned.config, planned.stage.config_keys),
        "upstream": planned.upstream,
        "code_version": planned.code,
        "packages": planned.packages,
        "inputs": planned.inputs,
        **({"identity": planned.identity, "extent": planned.extent} if planned.extent else {}),
        **fields,
    }
    cache.write_json_atomic(planned.run_dir / "lock.json", lock)
    return lock


def _clear_run_dir(run_dir: Path) -> None:
    """Empty a run folder for --force, keeping the lock file we hold."""
    for child in run_dir.iterdir():
        if child.name == ".runlock":
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


def _execute(planned: PlannedStage, upstream_dirs: dict[str, Path], force: bool) -> None:
    stage = planned.stage
    entry = stage.resolve_entry()
    with cache.exclusive_run(planned.run_dir, stage.name):
        previous = cache.read_json(planned.run_dir / "lock.json") or {}
        if force:
            _clear_run_dir(planned.run_dir)
            previous = {}
        attempts = int(previous.get("attempts", 0)) + 1
        started = time.time()
        base = dict(
            status="running",
            started_at=previous.get("started_at", _now()),
            attempt_started_at=_now(),
            attempts=attempts,
            pid=os.getpid(),
            host=socket.gethostname(),
        )
        if planned.extent:  # how far each completion went (an extended run is complete again)
            base["completions"] = list(previous.get("completions", []))
        _write_lock(planned, **base)
        handler = logging.FileHandler(planned.run_dir / "log.txt", encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root = logging.getLogger()
        root.addHandler(handler)
        stage_log = logging.getLogger(f"pipelines.stage.{stage.name}")
        if attempts > 1:
            stage_log.info("resuming %s in %s (attempt %d)", stage.name, planned.run_dir, attempts)
        ctx = StageContext(
            stage=stage.name,
            config=planned.config,
            run_dir=planned.run_dir,
            upstream=upstream_dirs,
            cache_dir=Path(planned.config.cache_root),
            log=stage_log,
        )
        try:
            entry(ctx)
        except KeyboardInterrupt:
            _write_lock(planned, **{**base, "status": "interrupted", "ended_at": _now()})
            raise
        except BaseException as exc:
            _write_lock(
                planned,
                **{
                    **base,
                    "status": "failed",
                    "ended_at": _now(),
                    "error": f"{type(exc).__name__}: {exc}",
                },
            )
            raise
        finally:
            root.removeHandler(handler)
            handler.close()
        duration = time.time() - started
        if planned.extent:
            base["completions"].append({"extent": planned.extent, "ended_at": _now()})
        _write_lock(
            planned,
            **{
                **base,
                "status": "complete",
                "ended_at": _now(),
                "duration_s": round(duration + float(previous.get("duration_s", 0.0)), 3),
            },
        )


def run_stage(
    registry: StageRegistry,
    config: Any,
    name: str,
    force: bool = False,
    dry_run: bool = False,
    echo: Callable[[str], None] = print,
) -> list[PlannedStage]:
    """Run `name` and whatever upstream stage is not complete. `force` reruns `name` itself from
    scratch (its upstream stages are reused when complete). Returns the plan as it was found."""
    plan = plan_stage(registry, config, name)
    # Keyed by fingerprint (it names the stage too): one plan can hold two runs of a stage (e.g.
    # two object sets), and each stage must get the upstream run its own fingerprint was made from.
    done_dirs: dict[str, Path] = {}
    for planned in plan:
        is_target = planned.name == name
        rerun = is_target and force
        upstream_dirs = {up: done_dirs[fp] for up, fp in planned.upstream.items()}
        if planned.state == "complete" and not rerun:
            echo(f"skip {planned.name}: complete with the same fingerprint ({planned.run_dir})")
            done_dirs[planned.identity] = planned.run_dir
            if not dry_run:
                _write_card(planned, upstream_dirs, replace=False)
            continue
        if planned.state == "longer" and not rerun:
            message = longer_message(planned.name, planned.run_dir, planned.lock, planned.extent)
            if not dry_run:
                raise StageError(message)
            echo(f"would refuse {planned.name}: {message}")
            done_dirs[planned.identity] = planned.run_dir
            continue
        verb = {"missing": "run", "complete": "rerun (--force)", "shorter": "extend"}.get(
            planned.state, "resume"
        )
        if rerun and planned.state != "complete":
            verb = "rerun (--force)"
        if dry_run:
            echo(f"would {verb} {planned.name} -> {planned.run_dir}")
            done_dirs[planned.identity] = planned.run_dir
            continue
        echo(f"{verb} {planned.name} -> {planned.run_dir}")
        with cache.shared_use(upstream_dirs.values()):
            _execute(planned, upstream_dirs, force=rerun)
        _write_card(planned, upstream_dirs, replace=True)
        done_dirs[planned.identity] = planned.run_dir
    return plan


def _write_card(planned: PlannedStage, upstream_dirs: dict[str, Path], replace: bool) -> None:
    if planned.stage.card:
        module, _, func = planned.stage.card.partition(":")
        lock = cache.read_json(planned.run_dir / "lock.json") or {}
        getattr(importlib.import_module(module), func)(
            planned.run_dir, lock, upstream_dirs, replace
        )


def status(registry: StageRegistry, config: Any) -> list[PlannedStage]:
    """Every stage's state for this config (each resolved with its own upstream chain)."""
    rows: dict[str, PlannedStage] = {}
    for stage in registry:
        for planned in plan_stage(registry, config, stage.name):
            if planned.name == stage.name:
                rows[stage.name] = planned
    return list(rows.values())


def replace_section(config: Any, section: str, **changes: Any) -> Any:
    """`config` with some keys of one section changed (configs are frozen)."""
    return dataclasses.replace(
        config, **{section: dataclasses.replace(getattr(config, section), **changes)}
    )


__all__ = [
    "PlannedStage",
    "Stage",
    "StageContext",
    "StageRegistry",
    "describe",
    "plan_stage",
    "replace_section",
    "run_stage",
    "status",
]
