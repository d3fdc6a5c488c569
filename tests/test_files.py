"""common.files: atomic writes keep the old file or the new one, never half, and leave no temp."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from common.files import atomic_path, file_sha256, write_bytes_atomic, write_text_atomic


def test_a_write_replaces_the_file_and_leaves_nothing_else(tmp_path):
    path = tmp_path / "sub" / "table.md"
    write_text_atomic(path, "old\n")
    write_text_atomic(path, "new\n")
    assert path.read_text() == "new\n"
    assert [p.name for p in path.parent.iterdir()] == ["table.md"]


def test_a_failing_writer_keeps_the_old_file_and_removes_its_temp(tmp_path):
    path = tmp_path / "state.npz"
    write_bytes_atomic(path, b"old")
    with pytest.raises(RuntimeError, match="killed"):
        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed mid-write")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.npz"]


def test_the_temporary_name_keeps_the_suffix_writers_pick_their_format_from(tmp_path):
    path = tmp_path / "arrays.npz"
    with atomic_path(path) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path and tmp.name.startswith(".")
        np.savez(tmp, a=np.arange(3))  # np.savez appends .npz to any other name
    with np.load(path) as data:
        assert data["a"].tolist() == [0, 1, 2]


def test_file_sha256_is_the_digest_of_the_bytes(tmp_path):
    data = bytes(range(256)) * 5000  # more than one read block
    (tmp_path / "f").write_bytes(data)
    assert file_sha256(tmp_path / "f") == hashlib.sha256(data).hexdigest()
