"""Extendable settings: a finished run continued to more (training iterations).

A stage names them (`Stage.extendable`, numeric "section.key"s). They are left out of its
fingerprint, so a run asked for more continues in the same folder from its checkpoint; the
values belong to the run's identity, which downstream stages are fingerprinted with, so whatever
used the shorter run is made anew. A run that went further than asked keeps only its last state
and is refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipelines.errors import StageError


def dotted(tree: Any, key: str) -> Any:
    """The value of "section.key" in a config object or its plain-dict form (None if absent)."""
    for part in key.split("."):
        tree = tree.get(part) if isinstance(tree, dict) else getattr(tree, part, None)
    return tree


def extent_of(stage: str, keys: tuple[str, ...], config: Any) -> dict[str, Any]:
    """{key: value} of a stage's extendable keys in `config`."""
    extent = {key: dotted(config, key) for key in keys}
    for key, value in extent.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise StageError(
                f"stage '{stage}': extendable key {key} is {value!r}, not a number: only a "
                "counted budget (iterations, steps) can be continued; set it to a number"
            )
    return extent


def extended_state(lock: dict, extent: dict[str, Any]) -> str:
    """The state of a complete run of a stage with extendable keys: "complete" when it reached
    what is asked, "shorter" (to be continued) when less, "longer" (refused) when more."""
    reached = {key: dotted(lock.get("config", {}), key) for key in extent}
    if any(reached[k] is None or reached[k] > v for k, v in extent.items()):
        return "longer"
    return "complete" if reached == extent else "shorter"


def longer_message(stage: str, run_dir: Path, lock: dict | None, extent: dict[str, Any]) -> str:
    config = (lock or {}).get("config", {})
    reached = ", ".join(f"{k}={dotted(config, k)}" for k in extent)
    asked = " ".join(f"--set {k}={v}" for k, v in extent.items())
    return (
        f"{run_dir} is a complete {stage} run with {reached}, past the {asked.replace('--set ', '')} "
        f"asked; it keeps only its last state. Ask for as much or more (more continues it), or "
        f"run it anew with what you asked, which loses what it reached: "
        f"`pipelines run {stage} --force {asked}` (with your other options)"
    )
