"""What machine a benchmark ran on, for its JSON: speeds differ 2-3x between our machines (a Xeon
with AVX-512 and AMX-bf16, an EPYC with AVX2 only), so only figures of one run on one machine
compare, and every result says which CPU made it."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

# The CPU features that change our speeds: vector width and bf16 hardware (torch's autocast).
CPU_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_model_and_flags() -> tuple[str, list[str]]:
    """The CPU's model name and which of CPU_FLAGS it has (Linux /proc/cpuinfo)."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return model, []
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name":
            model = value.strip()
        elif key.strip() == "flags":
            flags = set(value.split())
            break
    return model, [f for f in CPU_FLAGS if f in flags]


def machine() -> dict:
    model, flags = cpu_model_and_flags()
    return {
        "cpu_model": model,
        "cpu_flags": flags,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "commit": source_commit(),
    }


RESULTS_PATHSPEC = ":(exclude)benchmarks/results"


def source_commit() -> str:
    """The git commit the toolkit runs from, with "+changes" when the tree has uncommitted edits
    ("unknown" outside a git checkout): a benchmark's figures belong to exactly this code.
    Results under benchmarks/results/ are outputs, not code: a benchmark that wrote one does not
    mark the next one's commit as changed."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", RESULTS_PATHSPEC],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+changes" if dirty else "")
