"""Atomic file output and file hashing: one implementation for every package.

A write goes to a temporary name in the target's folder, is flushed to disk (fsync) and renamed
over the target, so a reader sees the old file or the new one, never half of one, even after
kill -9 or a power cut; the folder is synced too where the file system allows, so the rename
itself survives. A write that fails leaves the target as it was and no temporary file behind (a kill -9 can
leave one, named `.<stem>.<random>.tmp<suffix>`, which is never mistaken for the target).
JSON has one writer here, in the format the caller asks for (readable with an indent, or
compact); PNG and npz encoding stay with their callers.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside `path` to write to (for writers that take a file name:
    np.savez, torch.save, savefig); it ends with `path`'s suffix, since those pick their format
    from it. Renamed over `path` when the block ends normally; removed when it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}"
    )
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(
    path: Path,
    obj: Any,
    indent: int | None = 2,
    compact: bool = False,
    newline: bool = True,
    allow_nan: bool = False,
) -> None:
    """`obj` as JSON, atomically. Serialised before any file is touched, so a value that cannot
    be written (numpy scalars, bytes, NaN unless allowed) raises TypeError or ValueError and
    leaves `path` as it was. `compact` drops every optional space (datasets' COCO files)."""
    separators = (",", ":") if compact else None
    text = json.dumps(obj, indent=indent, separators=separators, allow_nan=allow_nan)
    write_text_atomic(path, text + ("\n" if newline else ""))


def file_sha256(path: Path) -> str:
    """sha256 hex digest of a file's bytes, read in blocks (checkpoints can be large)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _sync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # some file systems cannot open a folder for syncing
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = [
    "atomic_path",
    "file_sha256",
    "write_bytes_atomic",
    "write_text_atomic",
]
