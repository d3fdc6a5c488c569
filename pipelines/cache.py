"""Fingerprints, package versions, JSON reading and run locks.

A stage's fingerprint is the sha256 of canonical JSON over its name, its resolved config keys,
its upstream fingerprints, extra input hashes, the code version of the packages it runs and the
installed versions of the third-party packages that shape its outputs, so a completed run can be
found again and reused exactly when nothing it depends on changed.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.metadata
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from common.files import write_json_atomic
from pipelines.errors import StageError


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the same data always gives the same text."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    )


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def fingerprint(
    stage: str,
    config: Mapping[str, Any],
    upstream: Mapping[str, str],
    code: Mapping[str, Any],
    inputs: Mapping[str, Any] | None = None,
    packages: Mapping[str, str] | None = None,
) -> str:
    """sha256 hex digest identifying one stage run (see module docstring)."""
    payload = {
        "stage": stage,
        "config": config,
        "upstream": dict(upstream),
        "code": dict(code),
        "inputs": dict(inputs or {}),
        "packages": dict(packages or {}),
    }
    return sha256_text(canonical_json(payload))


def package_versions(distributions: Iterable[str]) -> dict[str, str]:
    """The installed version of each distribution (e.g. {"mujoco": "4.1.0"}); "not installed"
    for one that is missing, so a stage that never imports it still plans."""
    versions = {}
    for name in distributions:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


# --------------------------------------------------------------------------- atomic files


def read_json(path: Path) -> Any | None:
    """The JSON in `path`, or None when the file does not exist."""
    try:
        return json.loads(Path(path).read_text("utf-8"))
    except FileNotFoundError:
        return None


# --------------------------------------------------------------------------- run locks


def is_locked(run_dir: Path) -> bool:
    """Whether a live process holds the run folder's lock (the kernel frees it on death, so
    unlike a recorded pid this cannot be fooled by pid reuse)."""
    path = Path(run_dir) / ".runlock"
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing drops the probe's own lock, if it got one
    return False


@contextmanager
def exclusive_run(run_dir: Path, stage: str) -> Iterator[None]:
    """Hold an advisory lock on a run folder so two processes never run the same stage run.
    The kernel drops the lock when the process dies, even by kill -9."""
    run_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(run_dir / ".runlock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StageError(
                f"stage '{stage}' is already running in another process ({run_dir}), or a "
                "downstream stage is reading the run. Wait for it to finish, or stop it, then "
                "run again."
            ) from None
        yield
    finally:
        os.close(fd)


@contextmanager
def shared_use(run_dirs: Iterable[Path]) -> Iterator[None]:
    """Hold a shared lock on the upstream run folders a stage reads, so that no other process
    reruns (--force) or continues (extendable keys) one of them under it: exclusive_run is
    refused while any reader holds its folder. Readers do not exclude each other."""
    fds: list[int] = []
    try:
        for run_dir in run_dirs:
            fd = os.open(Path(run_dir) / ".runlock", os.O_RDWR | os.O_CREAT, 0o644)
            fds.append(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StageError(
                    f"{run_dir} is being run in another process; wait for it to finish"
                ) from None
        yield
    finally:
        for fd in fds:
            os.close(fd)


__all__ = ["canonical_json", "fingerprint", "package_versions", "read_json", "write_json_atomic"]
