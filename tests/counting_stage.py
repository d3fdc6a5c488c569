"""A test-only stage: writes N_ITEMS small files one at a time and resumes from those present.

Item i holds sha256(f"{seed}-{i}"), so the output depends on the seed alone and an interrupted run
that resumes must end byte-identical to an uninterrupted one. Run as a script it runs the stage in
its own process, so a test can kill it with SIGKILL halfway:

    python tests/counting_stage.py RUN_ROOT [DELAY_S]
"""

from __future__ import annotations

import hashlib
import sys
import time
from pathlib import Path

if __name__ == "__main__":  # importable from a bare `python tests/counting_stage.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.files import write_bytes_atomic
from pipelines import runner  # noqa: E402
from pipelines.config import Config  # noqa: E402

STAGE = "count"
N_ITEMS = 30
ITEMS_DIR = "items"


def item_bytes(seed: int, index: int) -> bytes:
    """The content of item `index` for `seed`."""
    return hashlib.sha256(f"{seed}-{index}".encode()).hexdigest().encode() + b"\n"


def item_path(run_dir: Path, index: int) -> Path:
    return run_dir / ITEMS_DIR / f"item_{index:03d}.txt"


def write_items(ctx: runner.StageContext, delay_s: float = 0.0) -> None:
    """Write the missing items, each atomically, sleeping `delay_s` before each one."""
    items_dir = ctx.run_dir / ITEMS_DIR
    items_dir.mkdir(parents=True, exist_ok=True)
    # A kill -9 between mkstemp and rename leaves a temporary file; it is no item.
    for stale in items_dir.glob(".*.tmp*"):
        stale.unlink()
    for i in range(N_ITEMS):
        path = item_path(ctx.run_dir, i)
        if path.exists():
            continue
        time.sleep(delay_s)
        write_bytes_atomic(path, item_bytes(ctx.config.seed, i))
        ctx.report_progress(i + 1, N_ITEMS, "items")


def make_registry(delay_s: float = 0.0) -> runner.StageRegistry:
    """A one-stage registry around `write_items`."""

    def entry(ctx: runner.StageContext) -> None:
        write_items(ctx, delay_s)

    return runner.StageRegistry(
        [
            runner.Stage(
                name=STAGE,
                description="test stage: N items, one file each",
                entry=entry,
                config_keys=("seed",),
            )
        ]
    )


def config_for(run_root: Path, seed: int = 0) -> Config:
    return Config(seed=seed, run_root=str(run_root), cache_root=str(Path(run_root) / "cache"))


def main(argv: list[str]) -> int:
    run_root = Path(argv[0])
    delay_s = float(argv[1]) if len(argv) > 1 else 0.0
    runner.run_stage(make_registry(delay_s), config_for(run_root), STAGE)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
