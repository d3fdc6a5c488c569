"""JSON-lines run logs shared by the training loops: append a record, read them back, and cut a
log back to a checkpoint's iteration when a run resumes (the lines after it are redone)."""

from __future__ import annotations

import json
from pathlib import Path

from common.files import write_text_atomic


def append_jsonl(path: Path, record: dict) -> None:
    with Path(path).open("a", encoding="utf-8") as f:
        f.write(json.dumps(record) + "\n")


def read_jsonl(path: Path) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text("utf-8").splitlines() if line.strip()]


def cut_jsonl(path: Path, iteration: int, key: str = "iteration") -> None:
    """Keep only the records with record[key] <= iteration (written atomically)."""
    path = Path(path)
    if not path.is_file():
        return
    kept = [r for r in read_jsonl(path) if r[key] <= iteration]
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in kept))
